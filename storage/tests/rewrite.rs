//! The labelling rewrite (`amend_take`) keeps the episode writer's guarantees: one
//! frame's records (its images, its index, and the labels and segmentation added for it)
//! in one chunk, and chunks closed before they pass 4 MiB; so a torn copy of a rewritten
//! episode recovers whole frames only.

use std::collections::{BTreeMap, BTreeSet};

use vrgps_storage::{ExtraChannel, WriterOptions};

mod common;

const FOUR_MIB: u64 = 4 << 20;

#[test]
fn a_rewritten_episode_keeps_each_frame_in_one_chunk_and_chunks_under_4_mib() {
    let dir = tempfile::tempdir().expect("tempdir");
    let options = WriterOptions::new(std::time::Duration::from_secs(1), true, true);
    let path = common::simulated_take(dir.path(), (424, 240), 4.0, &options);
    // Labels and a mask-sized channel at every frame's time, as the labeller adds them.
    let amend = |path: &std::path::Path| {
        vrgps_storage::amend_take(path, |take| {
            let times: Vec<u64> = take
                .messages
                .iter()
                .filter(|(_, m)| matches!(m, vrgps_protocol::Message::RgbdFrame(_)))
                .map(|(t, _)| *t as u64)
                .collect();
            let channel = |topic: &str, bytes: usize| ExtraChannel {
                topic: topic.into(),
                schema_name: "x".into(),
                schema_encoding: "jsonschema".into(),
                schema_data: b"{}".to_vec(),
                message_encoding: "json".into(),
                messages: times.iter().map(|t| (*t, vec![b'1'; bytes])).collect(),
            };
            Ok((vec![channel("/gps/labels", 900), channel("/segment/info", 60_000)], times.len()))
        })
        .expect("amend")
        .2
    };
    let frames = amend(&path);
    // Labelled twice: one set of labels, the first set replaced.
    assert_eq!(amend(&path), frames);
    let report = vrgps_storage::verify(&path).expect("verify");
    assert!(report.problems.is_empty(), "{:?}", report.problems);
    assert_eq!(report.channels["/gps/labels"], frames as u64);
    assert_eq!(report.channels["/segment/info"], frames as u64);
    assert!(frames > 100, "{frames} frames");
    let bytes = std::fs::read(&path).expect("read");
    let summary = mcap::Summary::read(&bytes).expect("summary").expect("a summary");
    assert!(summary.chunk_indexes.len() > 10, "{} chunks", summary.chunk_indexes.len());
    // Frame time → the chunks its records are in.
    let mut chunks_of: BTreeMap<u64, BTreeSet<usize>> = BTreeMap::new();
    let frame_topics = [
        "/camera/colour_raw",
        "/camera/depth",
        "/vrgps/raw/rgbd_frame",
        "/gps/labels",
        "/segment/info",
    ];
    for (k, index) in summary.chunk_indexes.iter().enumerate() {
        let mut times = BTreeSet::new();
        for m in summary.stream_chunk(&bytes, index).expect("chunk") {
            let m = m.expect("message");
            if frame_topics.contains(&m.channel.topic.as_str()) {
                chunks_of.entry(m.log_time).or_default().insert(k);
                times.insert(m.log_time);
            }
        }
        assert!(
            index.uncompressed_size <= FOUR_MIB || times.len() <= 1,
            "chunk {k}: {} bytes holding {} frames",
            index.uncompressed_size,
            times.len()
        );
    }
    // In log-time order through the whole file (what `mcap doctor` checks), though the
    // writer's input came in arrival order.
    let times: Vec<u64> =
        mcap::MessageStream::new(&bytes).expect("stream").map(|m| m.expect("m").log_time).collect();
    let back = times.windows(2).filter(|w| w[1] < w[0]).count();
    assert_eq!(back, 0, "{back} messages logged before the one written ahead of them");
    // The raw protocol channels carry self-describing frames: no schema record (id 0), not
    // an empty one (which `mcap doctor` warns of).
    for channel in summary.channels.values() {
        if channel.topic.starts_with("/vrgps/raw/") && channel.topic != "/vrgps/raw/rgbd_frame" {
            assert!(channel.schema.is_none(), "{} has a schema", channel.topic);
            assert_eq!(channel.message_encoding, "vrgps-frame");
        }
    }
    let split: Vec<_> = chunks_of.iter().filter(|(_, c)| c.len() > 1).collect();
    assert!(split.is_empty(), "frames split across chunks: {split:?}");
    assert_eq!(chunks_of.len(), frames);

    // Torn copies recover whole frames: as many colour images as depth images, indexes,
    // labels.
    let torn = dir.path().join("torn.mcap.part");
    let out = dir.path().join("torn.mcap");
    for k in 1..=12 {
        std::fs::write(&torn, &bytes[..bytes.len() * k / 13]).expect("write");
        let _ = std::fs::remove_file(&out);
        let Ok(report) = vrgps_storage::recover(&torn, &out) else { continue };
        assert!(report.lost, "{report:?}");
        let verified = vrgps_storage::verify(&out).expect("verify");
        let count = |t: &str| verified.channels.get(t).copied().unwrap_or(0);
        let counts: Vec<u64> = frame_topics.iter().map(|t| count(t)).collect();
        assert!(counts.iter().all(|c| *c == counts[0]), "cut at {k}/13: {counts:?}");
    }
}
