//! Reading a take back (`read_take`, which the labeller's rewrite also uses): every frame
//! whole, and a damaged file refused with where it is damaged, never read in part. Its
//! chunks are decompressed on several threads and its images are views of them, so the
//! frames must come back in order and byte for byte.

use vrgps_protocol::Message;
use vrgps_storage::{StorageError, WriterOptions};

mod common;

fn options() -> WriterOptions {
    WriterOptions::new(std::time::Duration::from_secs(1), true, true)
}

fn frames_of(take: &vrgps_storage::TakeFile) -> Vec<&vrgps_protocol::RgbdFrame> {
    take.messages
        .iter()
        .filter_map(|(_, m)| match m {
            Message::RgbdFrame(f) => Some(f),
            _ => None,
        })
        .collect()
}

#[test]
fn a_take_reads_back_every_frame_in_order_as_it_was_sent() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = common::simulated_take(dir.path(), (424, 240), 2.0, &options());
    let take = vrgps_storage::read_take(&path).expect("read");
    let frames = frames_of(&take);
    assert!(frames.len() >= 55, "{} frames in 2 s at 30 fps", frames.len());
    assert!(take.messages.windows(2).all(|w| w[0].0 <= w[1].0), "messages in log-time order");
    assert!(
        frames.windows(2).all(|w| w[0].colour_frame_number < w[1].colour_frame_number),
        "frames in order"
    );
    // The images as the simulator sent them: the same session again, frame by frame.
    let config =
        vrgps_sim::session::SimConfig { width: 424, height: 240, takes: 1, ..Default::default() };
    let mut session = vrgps_sim::session::Session::new(config, 1_800_000_000_000_000_000);
    let (sent, _) = session.received_messages();
    let sent: std::collections::HashMap<u64, &vrgps_protocol::RgbdFrame> = sent
        .iter()
        .filter_map(|(_, m)| match m {
            Message::RgbdFrame(f) => Some((f.colour_frame_number, f)),
            _ => None,
        })
        .collect();
    for f in &frames {
        let s = sent[&f.colour_frame_number];
        assert_eq!(f.depth.data, s.depth.data, "depth of frame {}", f.colour_frame_number);
        assert_eq!(f.colour.data, s.colour.data, "colour of frame {}", f.colour_frame_number);
        assert_eq!(f.host_ns, s.host_ns);
    }
}

#[test]
fn a_damaged_chunk_or_a_torn_file_is_refused_with_where() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = common::simulated_take(dir.path(), (424, 240), 1.0, &options());
    let bytes = std::fs::read(&path).expect("read");
    let summary = mcap::Summary::read(&bytes).expect("summary").expect("a summary");
    // A byte in the middle of a chunk near the end (decompressed on the last thread).
    let chunk = &summary.chunk_indexes[summary.chunk_indexes.len() - 3];
    let at = (chunk.chunk_start_offset + chunk.chunk_length / 2) as usize;
    let mut damaged = bytes.clone();
    damaged[at] ^= 0x5a;
    let damaged_path = dir.path().join("damaged.mcap");
    std::fs::write(&damaged_path, &damaged).expect("write");
    // The data section's CRC finds it first.
    match vrgps_storage::read_take(&damaged_path) {
        Err(StorageError::Unreadable { reason, .. }) => {
            assert!(reason.contains("the data section's CRC"), "{reason}")
        }
        other => panic!("a damaged chunk read as {:?}", other.map(|t| t.messages.len())),
    }
    // Without it (a writer may leave it 0), the chunk's own check does. The data end
    // record (opcode, length, CRC) ends where the summary starts.
    let footer = bytes.len() - 8 - 29;
    let summary_start =
        u64::from_le_bytes(bytes[footer + 9..footer + 17].try_into().expect("8 bytes")) as usize;
    damaged[summary_start - 4..summary_start].copy_from_slice(&[0; 4]);
    std::fs::write(&damaged_path, &damaged).expect("write");
    match vrgps_storage::read_take(&damaged_path) {
        Err(StorageError::Unreadable { reason, .. }) => assert!(
            reason.contains(&format!("chunk at {} dropped", chunk.chunk_start_offset)),
            "{reason}"
        ),
        other => panic!("a damaged chunk read as {:?}", other.map(|t| t.messages.len())),
    }
    let torn_path = dir.path().join("torn.mcap");
    std::fs::write(&torn_path, &bytes[..bytes.len() * 2 / 3]).expect("write");
    match vrgps_storage::read_take(&torn_path) {
        Err(StorageError::Unreadable { reason, .. }) => {
            assert!(reason.contains("ends before its footer"), "{reason}")
        }
        other => panic!("a torn file read as {:?}", other.map(|t| t.messages.len())),
    }
}
