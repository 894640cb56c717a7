//! Damaged copies of a real episode, judged by the `mcap` crate's own reader with every
//! check it has on (chunk CRCs before any record is yielded, the data section's and the
//! summary's CRCs, attachment CRCs, record lengths bounded by the file's size, nothing
//! after the end magic): `verify` must say "damaged" exactly when that reader does, and
//! `recover` must never panic or abort, never report "nothing lost" for a damaged copy,
//! keep every message of every chunk that lies wholly before the damage, and write only
//! messages equal to the original's, into a file that verifies.
//!
//! `VRGPS_DAMAGE_COPIES` sets the number of copies (200 by default, as CI runs);
//! `VRGPS_DAMAGE_SEED` the seed.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use mcap::records::op;
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use vrgps_storage::WriterOptions;

mod common;

/// Chunks this small give a 3 s take about forty of them.
const CHUNK_BYTES: usize = 160 << 10;

/// A real take: the first 3.5 s of a simulated session at 160x120 through the episode
/// writer, as the recorder writes it.
fn episode(dir: &Path) -> Vec<u8> {
    let options = WriterOptions {
        chunk_bytes: CHUNK_BYTES,
        ..WriterOptions::new(std::time::Duration::from_secs(3600), true, true)
    };
    std::fs::read(common::simulated_take(dir, (160, 120), 3.5, &options)).expect("read")
}

/// Whether the `mcap` crate, with every check on, finds anything wrong with `bytes`.
fn mcap_finds_damage(bytes: &[u8]) -> Option<String> {
    let options = LinearReaderOptions::default()
        .with_prevalidate_chunk_crcs(true)
        .with_validate_data_section_crc(true)
        .with_validate_summary_section_crc(true)
        .with_record_length_limit(bytes.len().max(256 << 20))
        .with_check_finishes_after_end_magic(true);
    let mut reader = LinearReader::new_with_options(options);
    let mut at = 0;
    let mut footer = false;
    while let Some(event) = reader.next_event() {
        match event {
            Err(e) => return Some(e.to_string()),
            Ok(LinearReadEvent::ReadRequest(n)) => {
                let n = n.min(bytes.len() - at);
                reader.insert(n).copy_from_slice(&bytes[at..at + n]);
                reader.notify_read(n);
                at += n;
            }
            Ok(LinearReadEvent::Record { opcode, data }) => {
                if let Err(e) = mcap::parse_record(opcode, data) {
                    return Some(e.to_string());
                }
                footer |= opcode == op::FOOTER;
            }
        }
    }
    (!footer).then(|| "no footer".to_owned())
}

/// A message as compared: topic, log time, publish time, sequence, data.
type Key = (String, u64, u64, u32, Vec<u8>);

fn messages_of(bytes: &[u8]) -> Vec<Key> {
    mcap::MessageStream::new(bytes)
        .expect("stream")
        .map(|m| {
            let m = m.expect("a message");
            (m.channel.topic.clone(), m.log_time, m.publish_time, m.sequence, m.data.into_owned())
        })
        .collect()
}

/// The original's chunks: `(start, end)` offsets and their messages.
fn chunks_of(bytes: &[u8]) -> Vec<(u64, u64, Vec<Key>)> {
    let summary = mcap::Summary::read(bytes).expect("summary").expect("a summary");
    summary
        .chunk_indexes
        .iter()
        .map(|index| {
            let messages = summary
                .stream_chunk(bytes, index)
                .expect("chunk")
                .map(|m| {
                    let m = m.expect("message");
                    let data = m.data.into_owned();
                    (m.channel.topic.clone(), m.log_time, m.publish_time, m.sequence, data)
                })
                .collect();
            (index.chunk_start_offset, index.chunk_start_offset + index.chunk_length, messages)
        })
        .collect()
}

struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}

/// One damaged copy: the bytes and the first offset that differs from the original (for a
/// truncation, its new length).
fn damage(original: &[u8], rng: &mut Rng, kind: usize) -> (Vec<u8>, usize, String) {
    let mut bytes = original.to_vec();
    let len = bytes.len();
    match kind {
        0 => {
            let at = rng.below(len);
            let bit = rng.below(8);
            bytes[at] ^= 1 << bit;
            (bytes, at, format!("bit {bit} of byte {at} flipped"))
        }
        1 => {
            let n = 1 + rng.below(64);
            let at = rng.below(len - n);
            for b in &mut bytes[at..at + n] {
                *b = rng.next() as u8;
            }
            let first = (at..at + n).find(|k| bytes[*k] != original[*k]).unwrap_or(len);
            (bytes, first, format!("{n} bytes at {at} overwritten"))
        }
        _ => {
            let at = rng.below(len);
            bytes.truncate(at);
            (bytes, at, format!("cut at {at}"))
        }
    }
}

#[test]
fn damaged_copies_are_found_as_the_mcap_reader_finds_them_and_recovered_without_laundering() {
    let dir = tempfile::tempdir().expect("tempdir");
    let original = episode(dir.path());
    assert_eq!(mcap_finds_damage(&original), None, "the original is whole");
    let chunks = chunks_of(&original);
    assert!(chunks.len() >= 20, "{} chunks", chunks.len());
    let all: BTreeSet<Key> = messages_of(&original).into_iter().collect();
    let copies: usize =
        std::env::var("VRGPS_DAMAGE_COPIES").ok().and_then(|v| v.parse().ok()).unwrap_or(200);
    let seed: u64 =
        std::env::var("VRGPS_DAMAGE_SEED").ok().and_then(|v| v.parse().ok()).unwrap_or(19);
    let mut rng = Rng(seed);
    let copy = dir.path().join("copy.mcap.part");
    let out = dir.path().join("copy.mcap");
    let mut outcomes: BTreeMap<&str, usize> = BTreeMap::new();
    // By hand, for another judge: every copy and verify's verdict on it.
    let dump = std::env::var_os("VRGPS_DAMAGE_DUMP").map(std::path::PathBuf::from);
    let mut verdicts = String::new();
    for k in 0..copies {
        let (bytes, first_bad, what) = damage(&original, &mut rng, k % 3);
        let judge = mcap_finds_damage(&bytes);
        std::fs::write(&copy, &bytes).expect("write copy");
        let report = vrgps_storage::verify(&copy).expect("verify reads the copy");
        assert_eq!(
            report.problems.is_empty(),
            judge.is_none(),
            "copy {k} ({what}): the mcap reader says {judge:?}, verify {:?}",
            report.problems
        );
        if let Some(dump) = &dump {
            std::fs::create_dir_all(dump).expect("dump dir");
            std::fs::write(dump.join(format!("{k}.mcap")), &bytes).expect("dump");
            let line = serde_json::json!({"copy": k, "what": what, "first_bad": first_bad,
                "problems": report.problems, "mcap_crate": judge});
            verdicts.push_str(&format!("{line}\n"));
        }
        let _ = std::fs::remove_file(&out);
        let kept_before: BTreeSet<&Key> = chunks
            .iter()
            .filter(|(_, end, _)| *end as usize <= first_bad)
            .flat_map(|(.., m)| m)
            .collect();
        match vrgps_storage::recover(&copy, &out) {
            Ok(r) => {
                assert_eq!(r.lost, judge.is_some(), "copy {k} ({what}): {r:?}");
                let written = std::fs::read(&out).expect("output");
                assert_eq!(
                    mcap_finds_damage(&written),
                    None,
                    "copy {k} ({what}): the recovered file is whole"
                );
                let problems = vrgps_storage::verify(&out).expect("verify").problems;
                let structural: Vec<&String> = problems
                    .iter()
                    .filter(|p| !p.starts_with("no messages on") && *p != "no colour images")
                    .collect();
                assert!(structural.is_empty(), "copy {k} ({what}): the output: {structural:?}");
                let kept: BTreeSet<Key> = messages_of(&written).into_iter().collect();
                assert!(kept.is_subset(&all), "copy {k} ({what}): a message not in the original");
                let missing = kept_before.iter().filter(|m| !kept.contains(**m)).count();
                assert_eq!(missing, 0, "copy {k} ({what}): messages before the damage lost");
                // One frame's records are in one chunk: a frame is kept whole or not at all.
                let count = |topic: &str| kept.iter().filter(|m| m.0 == topic).count();
                assert_eq!(
                    count("/camera/colour_raw"),
                    count("/camera/depth"),
                    "copy {k} ({what})"
                );
                assert_eq!(
                    count("/camera/depth"),
                    count("/vrgps/raw/rgbd_frame"),
                    "copy {k} ({what})"
                );
                *outcomes
                    .entry(if r.lost { "recovered with loss" } else { "whole" })
                    .or_default() += 1;
            }
            Err(e) => {
                assert!(judge.is_some(), "copy {k} ({what}): a whole file unrecoverable: {e}");
                assert!(
                    kept_before.is_empty(),
                    "copy {k} ({what}): {} messages before the damage, yet nothing kept: {e}",
                    kept_before.len()
                );
                *outcomes.entry("nothing readable").or_default() += 1;
            }
        }
    }
    if let Some(dump) = &dump {
        std::fs::write(dump.join("verdicts.jsonl"), verdicts).expect("verdicts");
    }
    eprintln!("{copies} copies of {} chunks (seed {seed}): {outcomes:?}", chunks.len());
}

/// A chunk's first record's length made enormous, the chunk recompressed with its old CRC
/// (a torn write's garbage, or a hostile file): no allocation is sized from it.
#[test]
fn an_enormous_length_inside_a_chunk_is_damage_not_an_allocation() {
    let dir = tempfile::tempdir().expect("tempdir");
    let original = episode(dir.path());
    let bytes = poison_first_chunk(&original);
    assert!(mcap_finds_damage(&bytes).is_some());
    let copy = dir.path().join("poisoned.mcap.part");
    std::fs::write(&copy, &bytes).expect("write");
    let report = vrgps_storage::verify(&copy).expect("verify");
    assert!(report.problems.iter().any(|p| p.contains("CRC")), "{:?}", report.problems);
    // The first chunk holds every channel; the summary still names them, so the rest of
    // the take is kept.
    let out = dir.path().join("poisoned.mcap");
    let r = vrgps_storage::recover(&copy, &out).expect("the rest is readable");
    assert!(r.lost && r.chunks_dropped == 1, "{r:?}");
    // Without the summary (a torn take's .part), nothing names the channels.
    let torn = &bytes[..bytes.len() * 2 / 3];
    std::fs::write(&copy, torn).expect("write");
    let e = vrgps_storage::recover(&copy, &out).expect_err("nothing provable");
    assert!(e.to_string().contains("nothing readable"), "{e}");
}

/// `original` with its first chunk's first inner record claiming 0x0a00_0000_0000_0013
/// bytes, the chunk recompressed and its CRC left as it was.
fn poison_first_chunk(original: &[u8]) -> Vec<u8> {
    let summary = mcap::Summary::read(original).expect("summary").expect("summary");
    let index = &summary.chunk_indexes[0];
    let start = index.chunk_start_offset as usize;
    let end = start + index.chunk_length as usize;
    let body = &original[start + 9..end];
    let Ok(mcap::records::Record::Chunk { header, data }) = mcap::parse_record(op::CHUNK, body)
    else {
        panic!("a chunk")
    };
    let mut records =
        zstd::bulk::decompress(&data, header.uncompressed_size as usize).expect("zstd");
    records[1..9].copy_from_slice(&0x0a00_0000_0000_0013u64.to_le_bytes());
    let compressed = zstd::bulk::compress(&records, 1).expect("zstd");
    let mut chunk = Vec::new();
    chunk.extend_from_slice(&header.message_start_time.to_le_bytes());
    chunk.extend_from_slice(&header.message_end_time.to_le_bytes());
    chunk.extend_from_slice(&header.uncompressed_size.to_le_bytes());
    chunk.extend_from_slice(&header.uncompressed_crc.to_le_bytes());
    chunk.extend_from_slice(&4u32.to_le_bytes());
    chunk.extend_from_slice(b"zstd");
    chunk.extend_from_slice(&(compressed.len() as u64).to_le_bytes());
    chunk.extend_from_slice(&compressed);
    let mut out = original[..start].to_vec();
    out.push(op::CHUNK);
    out.extend_from_slice(&(chunk.len() as u64).to_le_bytes());
    out.extend_from_slice(&chunk);
    out.extend_from_slice(&original[end..]);
    out
}

/// A take torn before its first chunk closed holds its header, metadata and attachments
/// but no message: nothing usable, never a "recovered" episode of 0 frames.
#[test]
fn a_take_torn_before_its_first_chunk_is_nothing_readable() {
    let dir = tempfile::tempdir().expect("tempdir");
    let original = episode(dir.path());
    let summary = mcap::Summary::read(&original).expect("summary").expect("summary");
    let mut starts: Vec<usize> =
        summary.chunk_indexes.iter().map(|c| c.chunk_start_offset as usize).collect();
    starts.sort_unstable();
    let copy = dir.path().join("early.mcap.part");
    // Before the first chunk (the channels), inside it, and after it (with the metadata and
    // attachments) but before the first chunk of messages.
    for cut in [starts[0], starts[0] + 100, starts[1]] {
        std::fs::write(&copy, &original[..cut]).expect("write");
        let report = vrgps_storage::verify(&copy).expect("verify");
        assert!(report.problems.iter().any(|p| p.contains("torn")), "{:?}", report.problems);
        let e = vrgps_storage::recover(&copy, &dir.path().join("early.mcap")).expect_err("empty");
        assert!(e.to_string().contains("nothing readable"), "{e}");
    }
}

/// A chunk's opcode flipped into a footer's or a data end's: the chunks after it are still
/// found and kept (the walk does not take the stray record for the end of the data).
#[test]
fn a_chunk_whose_opcode_reads_as_the_end_does_not_end_the_walk() {
    let dir = tempfile::tempdir().expect("tempdir");
    let original = episode(dir.path());
    let summary = mcap::Summary::read(&original).expect("summary").expect("summary");
    let total = summary.chunk_indexes.len() as u64;
    let mut starts: Vec<usize> =
        summary.chunk_indexes.iter().map(|c| c.chunk_start_offset as usize).collect();
    starts.sort_unstable();
    let copy = dir.path().join("stray.mcap");
    let out = dir.path().join("stray.recovered.mcap");
    for opcode in [op::FOOTER, op::DATA_END] {
        let mut bytes = original.clone();
        bytes[starts[5]] = opcode;
        std::fs::write(&copy, &bytes).expect("write");
        assert!(!vrgps_storage::verify(&copy).expect("verify").problems.is_empty());
        let r = vrgps_storage::recover(&copy, &out).expect("recover");
        assert!(r.lost, "{r:?}");
        assert_eq!(r.chunks_kept, total - 1, "opcode {opcode}: {r:?}");
    }
}
