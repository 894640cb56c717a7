//! Reading through the MCAP index (what the hub does with episodes in the lab's store)
//! gives exactly what reading the file front to back gives: the same frames with the same
//! bytes, and the same preview; a source that lies about its size or bytes is an error.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use bytes::Bytes;
use vrgps_storage::{LocalFile, ReadAt, StorageError, WriterOptions};

mod common;

/// A source counting its reads and bytes, as a remote one pays for them.
struct Counting {
    inner: LocalFile,
    reads: AtomicU64,
    bytes: AtomicU64,
}

impl ReadAt for Counting {
    fn size(&self) -> Result<u64, StorageError> {
        self.inner.size()
    }
    fn read_at(&self, offset: u64, len: usize) -> Result<Bytes, StorageError> {
        self.reads.fetch_add(1, Ordering::SeqCst);
        self.bytes.fetch_add(len as u64, Ordering::SeqCst);
        self.inner.read_at(offset, len)
    }
    fn name(&self) -> String {
        self.inner.name()
    }
}

#[test]
fn frames_and_previews_through_the_index_are_those_of_the_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let options = WriterOptions::new(std::time::Duration::from_secs(1), true, true);
    let path = common::simulated_take(dir.path(), (424, 240), 3.0, &options);
    let size = std::fs::metadata(&path).expect("stat").len();
    let linear: Vec<_> =
        vrgps_storage::stream_frames(&path).expect("open").map(|f| f.expect("frame")).collect();
    let source = Arc::new(Counting {
        inner: LocalFile::open(&path).expect("open"),
        reads: AtomicU64::new(0),
        bytes: AtomicU64::new(0),
    });
    let indexed: Vec<_> = vrgps_storage::stream_frames_from(source.clone())
        .expect("open")
        .map(|f| f.expect("frame"))
        .collect();
    assert!(linear.len() > 50, "{} frames", linear.len());
    assert_eq!(linear.len(), indexed.len());
    for (a, b) in linear.iter().zip(&indexed) {
        assert_eq!((a.index, a.host_ns), (b.index, b.host_ns));
        assert_eq!(a.frame, b.frame, "frame {}", a.index);
        assert_eq!((&a.label, &a.segment), (&b.label, &b.segment));
    }
    // Ranged reads: the summary, then neighbouring chunks together in reads of at most
    // 8 MiB; never much more than the file.
    let reads = source.reads.load(Ordering::SeqCst);
    let read = source.bytes.load(Ordering::SeqCst);
    assert!(read <= size + (512 << 10), "{reads} reads, {read} of {size} bytes");
    assert!(reads >= 2 + size / (8 << 20), "{reads} reads of {size} bytes");
    let whole = vrgps_storage::read_preview(&path).expect("preview");
    let through = vrgps_storage::read_preview_from(source.clone()).expect("preview");
    assert_eq!(whole, through);
    assert_eq!(whole.frames.len(), linear.len());
}

/// A source whose bytes are damaged after `at`.
struct Damaged {
    inner: LocalFile,
    at: u64,
}

impl ReadAt for Damaged {
    fn size(&self) -> Result<u64, StorageError> {
        self.inner.size()
    }
    fn read_at(&self, offset: u64, len: usize) -> Result<Bytes, StorageError> {
        let mut b = self.inner.read_at(offset, len)?.to_vec();
        for (i, x) in b.iter_mut().enumerate() {
            if offset + i as u64 >= self.at && offset + (i as u64) < self.at + 64 {
                *x ^= 0x5a;
            }
        }
        Ok(Bytes::from(b))
    }
    fn name(&self) -> String {
        self.inner.name()
    }
}

#[test]
fn a_damaged_chunk_read_through_the_index_is_an_error_not_a_wrong_frame() {
    let dir = tempfile::tempdir().expect("tempdir");
    let options = WriterOptions::new(std::time::Duration::from_secs(1), true, true);
    let path = common::simulated_take(dir.path(), (424, 240), 2.0, &options);
    // Damage inside the first chunk's compressed data (past its 30-odd byte header).
    let first_chunk = 8 + 200;
    let source =
        Arc::new(Damaged { inner: LocalFile::open(&path).expect("open"), at: first_chunk });
    let result: Result<Vec<_>, _> =
        vrgps_storage::stream_frames_from(source).expect("the summary is intact").collect();
    assert!(result.is_err(), "damage is detected");
}
