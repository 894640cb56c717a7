//! The labelling rewrite (`amend_take`) keeps the episode writer's guarantees: one
//! frame's records (its images and its index) in one chunk, the labels and segmentation
//! added for it in the chunk right after, chunks closed before they pass 4 MiB, and every
//! message in log-time order; so a torn copy of a rewritten episode recovers whole frames
//! only. Where the splice cannot prove that of its input, the full rewrite gives the same
//! messages.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use vrgps_storage::{ExtraChannel, WriterOptions};

mod common;

const FOUR_MIB: u64 = 4 << 20;

/// Labels and a mask-sized channel at every frame's time, as the labeller adds them; the
/// number of frames.
fn label(path: &Path) -> usize {
    labelled(path).out
}

/// [`label`], with how the file was rewritten.
fn labelled(path: &Path) -> vrgps_storage::Amended<usize> {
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
}

/// A message: log time, topic, publish time, data.
type Stored = (u64, String, u64, Vec<u8>);

/// Every message of a file, sorted, and whether the file reads in log-time order.
fn messages_of(path: &Path) -> (Vec<Stored>, bool) {
    let bytes = std::fs::read(path).expect("read");
    let mut all: Vec<Stored> = mcap::MessageStream::new(&bytes)
        .expect("stream")
        .map(|m| {
            let m = m.expect("message");
            (m.log_time, m.channel.topic.clone(), m.publish_time, m.data.into_owned())
        })
        .collect();
    let in_order = all.windows(2).all(|w| w[0].0 <= w[1].0);
    all.sort();
    (all, in_order)
}

/// Chunks of the file that hold only the added channels (the splice's).
fn added_chunks(path: &Path) -> usize {
    let bytes = std::fs::read(path).expect("read");
    let summary = mcap::Summary::read(&bytes).expect("summary").expect("a summary");
    let added = |id: &u16| {
        summary
            .channels
            .get(id)
            .is_some_and(|c| ["/gps/labels", "/segment/info"].contains(&&*c.topic))
    };
    summary
        .chunk_indexes
        .iter()
        .filter(|c| {
            !c.message_index_offsets.is_empty() && c.message_index_offsets.keys().all(added)
        })
        .count()
}

#[test]
fn the_splice_gives_the_messages_of_the_full_rewrite() {
    let dir = tempfile::tempdir().expect("tempdir");
    let options = WriterOptions::new(std::time::Duration::from_secs(1), true, true);
    let path = common::simulated_take(dir.path(), (212, 120), 3.0, &options);
    // The same take rewritten whole first: its chunks hold several frames each, so its
    // labels cannot go between frames and the full rewrite labels it.
    let whole = dir.path().join("whole.mcap");
    vrgps_storage::recover(&path, &whole).expect("recover");
    assert!(messages_of(&path).1, "the writer wrote every message in log-time order");
    let spliced = labelled(&path);
    let frames = spliced.out;
    assert_eq!(spliced.resorted_because, None);
    let resorted = labelled(&whole);
    assert_eq!(resorted.out, frames);
    let why = resorted.resorted_because.expect("re-sorted");
    assert!(why.contains("falls inside a chunk"), "{why}");
    assert_eq!(added_chunks(&path), frames, "one chunk of labels per frame");
    assert_eq!(added_chunks(&whole), 0);
    let (spliced, spliced_in_order) = messages_of(&path);
    let (rewritten, rewritten_in_order) = messages_of(&whole);
    assert!(spliced_in_order && rewritten_in_order);
    assert_eq!(spliced.len(), rewritten.len());
    assert!(spliced == rewritten, "the two rewrites hold different messages");
    for p in [&path, &whole] {
        let report = vrgps_storage::verify(p).expect("verify");
        assert!(report.problems.is_empty(), "{:?}", report.problems);
    }
}

#[test]
fn a_frame_later_than_the_hold_is_labelled_by_the_full_rewrite_in_order() {
    let dir = tempfile::tempdir().expect("tempdir");
    let options = WriterOptions::new(std::time::Duration::from_secs(1), true, true);
    // Frame 20 arrives 400 ms after its time: the writer has written the poses after it.
    let late = [(20, 400_000_000)];
    let path =
        common::simulated_take_with_late_frames(dir.path(), (212, 120), 3.0, &options, &late);
    let (before, in_order) = messages_of(&path);
    assert!(!in_order, "the late frame was written where it arrived");
    let amended = labelled(&path);
    let frames = amended.out;
    let why = amended.resorted_because.expect("re-sorted");
    assert!(why.contains("not in log-time order") || why.contains("starts before"), "{why}");
    assert_eq!(added_chunks(&path), 0, "not spliced");
    let (after, in_order) = messages_of(&path);
    assert!(in_order);
    assert_eq!(after.len(), before.len() + 2 * frames);
    let report = vrgps_storage::verify(&path).expect("verify");
    assert!(report.problems.is_empty(), "{:?}", report.problems);
}

#[test]
fn a_rewritten_episode_keeps_each_frame_in_one_chunk_and_chunks_under_4_mib() {
    let dir = tempfile::tempdir().expect("tempdir");
    let options = WriterOptions::new(std::time::Duration::from_secs(1), true, true);
    let path = common::simulated_take(dir.path(), (424, 240), 4.0, &options);
    let frames = label(&path);
    // Labelled twice: one set of labels, the first set replaced (its chunks dropped).
    let again = labelled(&path);
    assert_eq!((again.out, again.resorted_because), (frames, None));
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
    let frame_topics = ["/camera/colour_raw", "/camera/depth", "/vrgps/raw/rgbd_frame"];
    let label_topics = ["/gps/labels", "/segment/info"];
    // Frame time → the chunks its labels are in.
    let mut label_chunks_of: BTreeMap<u64, BTreeSet<usize>> = BTreeMap::new();
    for (k, index) in summary.chunk_indexes.iter().enumerate() {
        let mut times = BTreeSet::new();
        for m in summary.stream_chunk(&bytes, index).expect("chunk") {
            let m = m.expect("message");
            if frame_topics.contains(&m.channel.topic.as_str()) {
                chunks_of.entry(m.log_time).or_default().insert(k);
                times.insert(m.log_time);
            }
            if label_topics.contains(&m.channel.topic.as_str()) {
                label_chunks_of.entry(m.log_time).or_default().insert(k);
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
    // Each frame's labels in one chunk, the one right after the frame's (the splice).
    let astray: Vec<_> = chunks_of
        .iter()
        .filter(|(t, c)| {
            let after: BTreeSet<usize> = c.iter().map(|k| k + 1).collect();
            label_chunks_of.get(t) != Some(&after)
        })
        .collect();
    assert!(astray.is_empty(), "labels not in the chunk after their frame's: {astray:?}");

    // Torn copies recover whole frames: as many colour images as depth images and indexes,
    // and the labels of each (but the last frame's, when the cut falls between the two).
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
        for topic in label_topics {
            let labels = count(topic);
            assert!(
                labels == counts[0] || labels + 1 == counts[0],
                "cut at {k}/13: {labels} on {topic} for {} frames",
                counts[0]
            );
        }
    }
}
