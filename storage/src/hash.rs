//! SHA-256 of a file, whole ([`hash_file`]) or while it is being written
//! ([`BackgroundHash`]).
//!
//! An episode is hashed on a second thread as it becomes final, so the recording thread
//! never reads its own file back: each closed chunk tells the hasher how far the file is
//! final, and the hasher reads up to there (from the page cache) and hashes it.

use std::fs::File;
use std::io::{Read as _, Seek as _, SeekFrom};
use std::path::Path;
use std::sync::mpsc;
use std::thread::JoinHandle;

use sha2::{Digest as _, Sha256};

use crate::StorageError;

const READ_BLOCK: usize = 1 << 20;

/// Size and SHA-256 (lower-case hex) of a file.
pub fn hash_file(path: &Path) -> Result<(u64, String), StorageError> {
    let mut file = File::open(path).map_err(StorageError::io(path))?;
    let mut hasher = Sha256::new();
    let size = hash_until(&mut file, &mut hasher, 0, u64::MAX).map_err(StorageError::io(path))?;
    Ok((size, hex(hasher)))
}

/// Feeds `file` from `from` up to `until` bytes (or its end) to `hasher`; returns where it
/// stopped.
fn hash_until(file: &mut File, hasher: &mut Sha256, from: u64, until: u64) -> std::io::Result<u64> {
    let mut buf = vec![0u8; READ_BLOCK];
    let mut at = from;
    file.seek(SeekFrom::Start(from))?;
    while at < until {
        let want = (until - at).min(READ_BLOCK as u64) as usize;
        let n = file.read(&mut buf[..want])?;
        if n == 0 {
            break;
        }
        hasher.update(&buf[..n]);
        at += n as u64;
    }
    Ok(at)
}

pub(crate) fn hex(hasher: Sha256) -> String {
    hasher.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

/// Hashes a file that is being appended to, on its own thread.
///
/// The writer calls [`final_up_to`](Self::final_up_to) whenever a prefix of the file will
/// never change again (after each chunk is closed), and [`finish`](Self::finish) with the
/// final length. The file may be renamed meanwhile: the hasher holds it open.
pub(crate) struct BackgroundHash {
    tx: mpsc::Sender<u64>,
    handle: JoinHandle<std::io::Result<(u64, String)>>,
}

impl BackgroundHash {
    /// Opens `path` for reading and starts the hashing thread.
    pub(crate) fn start(path: &Path) -> Result<Self, StorageError> {
        let mut file = File::open(path).map_err(StorageError::io(path))?;
        let (tx, rx) = mpsc::channel::<u64>();
        let handle = std::thread::Builder::new()
            .name("episode-hash".into())
            .spawn(move || {
                let mut hasher = Sha256::new();
                let mut at = 0;
                // Ends when the writer drops its sender, after sending the final length.
                for until in rx {
                    at = hash_until(&mut file, &mut hasher, at, until.max(at))?;
                }
                Ok((at, hex(hasher)))
            })
            .map_err(StorageError::io(path))?;
        Ok(Self { tx, handle })
    }

    /// The first `len` bytes of the file are final.
    pub(crate) fn final_up_to(&self, len: u64) {
        // A send fails only if the thread has stopped on a read error, which `finish` reports.
        let _ = self.tx.send(len);
    }

    /// The file is complete at `len` bytes: its size and SHA-256.
    pub(crate) fn finish(self, len: u64, path: &Path) -> Result<(u64, String), StorageError> {
        self.final_up_to(len);
        drop(self.tx);
        let hashed = self.handle.join().map_err(|_| StorageError::Io {
            path: path.display().to_string(),
            source: std::io::Error::other("the hashing thread panicked"),
        })?;
        let (size, sha256) = hashed.map_err(StorageError::io(path))?;
        if size != len {
            return Err(StorageError::Io {
                path: path.display().to_string(),
                source: std::io::Error::other(format!(
                    "hashed {size} bytes of a {len}-byte file: it was truncated while written"
                )),
            });
        }
        Ok((size, sha256))
    }
}

#[cfg(test)]
mod tests {
    use std::io::Write as _;

    use super::*;

    #[test]
    fn background_hash_of_an_appended_file_equals_the_whole_file_hash() {
        let dir = tempfile::tempdir().expect("tempdir");
        let part = dir.path().join("a.part");
        let mut f = File::create(&part).expect("create");
        let hash = BackgroundHash::start(&part).expect("start");
        let mut len = 0u64;
        for i in 0..50u32 {
            let block: Vec<u8> = (0..(i * 7919 % 300_000)).map(|j| (j ^ i) as u8).collect();
            f.write_all(&block).expect("write");
            len += block.len() as u64;
            if i % 3 == 0 {
                hash.final_up_to(len);
            }
        }
        drop(f);
        let done = dir.path().join("a.bin");
        std::fs::rename(&part, &done).expect("rename");
        let background = hash.finish(len, &done).expect("finish");
        assert_eq!(background, hash_file(&done).expect("hash"));
        assert_eq!(background.0, len);
    }

    #[test]
    fn a_file_shorter_than_said_is_an_error() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("short");
        std::fs::write(&path, b"12345").expect("write");
        let hash = BackgroundHash::start(&path).expect("start");
        let err = hash.finish(10, &path).expect_err("short");
        assert!(err.to_string().contains("hashed 5 bytes of a 10-byte file"), "{err}");
    }

    #[test]
    fn known_digest() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("abc");
        std::fs::write(&path, b"abc").expect("write");
        let (size, sha) = hash_file(&path).expect("hash");
        assert_eq!(size, 3);
        assert_eq!(sha, "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
    }
}
