//! The bytes of a sample's files (PNG, NPY) and the two ways shards are stored: a tar file
//! with fixed headers (so equal samples give equal bytes) or a directory.

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};

use xxhash_rust::xxh3::{Xxh3, xxh3_128};

use crate::ExportError;
use crate::sample::Sample;

/// An element type NumPy knows.
pub trait NpyType: Copy {
    /// Its `descr`.
    const DESCR: &'static str;
    /// Bytes per element.
    const SIZE: usize;
    /// Its little-endian bytes into `out` (`SIZE` long).
    fn put(self, out: &mut [u8]);
}

impl NpyType for u8 {
    const DESCR: &'static str = "|u1";
    const SIZE: usize = 1;
    fn put(self, out: &mut [u8]) {
        out[0] = self;
    }
}

impl NpyType for u16 {
    const DESCR: &'static str = "<u2";
    const SIZE: usize = 2;
    fn put(self, out: &mut [u8]) {
        out.copy_from_slice(&self.to_le_bytes());
    }
}

impl NpyType for f32 {
    const DESCR: &'static str = "<f4";
    const SIZE: usize = 4;
    fn put(self, out: &mut [u8]) {
        out.copy_from_slice(&self.to_le_bytes());
    }
}

/// An NPY file (format 1.0, C order) of `values` with `shape`.
pub fn npy<T: NpyType>(values: &[T], shape: &[usize]) -> Vec<u8> {
    npy_filled::<T>(shape, |data| {
        for (dst, v) in data.chunks_exact_mut(T::SIZE).zip(values) {
            v.put(dst);
        }
    })
}

/// An NPY file (format 1.0, C order) of elements `T` with `shape`, whose data bytes
/// (zeroed, little-endian) `fill` writes in place.
pub fn npy_filled<T: NpyType>(shape: &[usize], fill: impl FnOnce(&mut [u8])) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(usize::to_string).collect();
    let count: usize = shape.iter().product();
    let shape =
        if dims.len() == 1 { format!("({},)", dims[0]) } else { format!("({})", dims.join(", ")) };
    let mut header =
        format!("{{'descr': '{}', 'fortran_order': False, 'shape': {shape}, }}", T::DESCR);
    // Magic (6) + version (2) + length (2) + header, a multiple of 64, ending in '\n'.
    let total = (10 + header.len() + 1).div_ceil(64) * 64;
    header.push_str(&" ".repeat(total - 10 - header.len() - 1));
    header.push('\n');
    let mut out = Vec::with_capacity(total + count * T::SIZE);
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.resize(total + count * T::SIZE, 0);
    fill(&mut out[total..]);
    out
}

/// What a finished shard holds.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ShardRecord {
    /// Its name (`train-000000`).
    pub name: String,
    /// Its file (`train-000000.tar`) or directory (`train-000000/`), relative to the export.
    pub path: String,
    /// Samples.
    pub samples: u64,
    /// Bytes of its files.
    pub bytes: u64,
    /// XXH3-128 of the tar file, in hex (`xxhsum -H2` checks it); of a directory, over
    /// each file's name, length and XXH3-128, in name order (`folder_digest`).
    pub xxh3_128: String,
}

/// A shard being written: samples go in one by one, and `finish` makes it visible at its
/// final name at once (a rename), so a shard under its final name is always complete.
pub(crate) struct ShardWriter {
    kind: Kind,
    final_path: PathBuf,
    part_path: PathBuf,
    record: ShardRecord,
}

enum Kind {
    Tar(Box<BlockWriter>),
    /// Each file's name, length and XXH3-128.
    Folder(Vec<(String, u64, u128)>),
}
/// Alignment and size of the blocks a tar shard is written in, and how many full blocks
/// may wait for the disk (a stall of the disk then holds up no worker for 16 MiB).
const ALIGN: usize = 4096;
const BLOCK: usize = 4 << 20;
const BLOCKS_IN_FLIGHT: usize = 4;

/// A block's bytes, aligned to `ALIGN` for `O_DIRECT`.
struct Block {
    /// `BLOCK + ALIGN` bytes; the aligned block starts at `start`.
    storage: Vec<u8>,
    start: usize,
    len: usize,
}

impl Block {
    fn new() -> Block {
        let storage = vec![0u8; BLOCK + ALIGN];
        let start = storage.as_ptr().align_offset(ALIGN);
        Block { storage, start, len: 0 }
    }

    fn bytes(&self) -> &[u8] {
        &self.storage[self.start..self.start + self.len]
    }
}

/// What the disk thread gives back: the file's length and its hash.
type Written = (u64, u128);

/// A tar shard's file, written in whole blocks with `O_DIRECT` where the file system takes
/// it: the disk reads the blocks from these buffers, and nothing is copied into the page
/// cache (that copy cost as much CPU here as encoding the colour PNG). Elsewhere it
/// writes through the page cache. A thread of its own writes and hashes the full blocks,
/// so the shard's writer only copies. The file ends padded with zeros to a whole 4 KiB (a
/// tar may end with any number of zero blocks).
struct BlockWriter {
    current: Block,
    full: Option<SyncSender<Block>>,
    empty: Receiver<Block>,
    disk: Option<std::thread::JoinHandle<std::io::Result<Written>>>,
}

impl BlockWriter {
    fn create(path: &Path) -> std::io::Result<BlockWriter> {
        let (file, direct) = match open_direct(path) {
            Ok(file) => (file, true),
            Err(_) => (File::create(path)?, false),
        };
        let (full_tx, full_rx) = sync_channel::<Block>(BLOCKS_IN_FLIGHT);
        let (empty_tx, empty_rx) = sync_channel::<Block>(BLOCKS_IN_FLIGHT + 1);
        for _ in 0..BLOCKS_IN_FLIGHT {
            let _ = empty_tx.send(Block::new());
        }
        let path = path.to_owned();
        let disk = std::thread::Builder::new()
            .name("export-disk".into())
            .spawn(move || write_blocks(file, direct, &path, &full_rx, &empty_tx))?;
        Ok(BlockWriter {
            current: Block::new(),
            full: Some(full_tx),
            empty: empty_rx,
            disk: Some(disk),
        })
    }

    fn put(&mut self, mut data: &[u8]) -> std::io::Result<()> {
        while !data.is_empty() {
            let b = &mut self.current;
            let n = (BLOCK - b.len).min(data.len());
            let at = b.start + b.len;
            b.storage[at..at + n].copy_from_slice(&data[..n]);
            b.len += n;
            data = &data[n..];
            if b.len == BLOCK {
                self.hand_over()?;
            }
        }
        Ok(())
    }

    /// Gives the current block to the disk thread and takes an empty one.
    fn hand_over(&mut self) -> std::io::Result<()> {
        let next = match self.empty.recv() {
            Ok(mut block) => {
                block.len = 0;
                block
            }
            Err(_) => return Err(self.failure()),
        };
        let full = std::mem::replace(&mut self.current, next);
        let sent = self.full.as_ref().is_some_and(|tx| tx.send(full).is_ok());
        if sent { Ok(()) } else { Err(self.failure()) }
    }

    /// The disk thread's error, once it has stopped.
    fn failure(&mut self) -> std::io::Error {
        self.full = None;
        match self.disk.take().map(std::thread::JoinHandle::join) {
            Some(Ok(Err(e))) => e,
            _ => std::io::Error::other("the shard's disk thread stopped"),
        }
    }

    /// Pads to a whole 4 KiB, writes what is left, and gives the file's length and hash.
    fn finish(mut self) -> std::io::Result<Written> {
        let b = &mut self.current;
        let padded = b.len.div_ceil(ALIGN) * ALIGN;
        b.storage[b.start + b.len..b.start + padded].fill(0);
        b.len = padded;
        if b.len > 0 {
            self.hand_over()?;
        }
        self.full = None;
        match self.disk.take().map(std::thread::JoinHandle::join) {
            Some(Ok(written)) => written,
            _ => Err(std::io::Error::other("the shard's disk thread panicked")),
        }
    }
}

/// The disk thread: writes and hashes the full blocks in order, and hands them back.
fn write_blocks(
    mut file: File,
    mut direct: bool,
    path: &Path,
    full: &Receiver<Block>,
    empty: &SyncSender<Block>,
) -> std::io::Result<Written> {
    let (mut hash, mut bytes) = (Xxh3::new(), 0u64);
    for block in full {
        let data = block.bytes();
        hash.update(data);
        match file.write_all(data) {
            // A file system that opened with O_DIRECT but will not write with it: the
            // rest goes through the page cache.
            Err(e) if direct && e.kind() == std::io::ErrorKind::InvalidInput => {
                use std::io::{Seek, SeekFrom};
                file = File::options().write(true).open(path)?;
                file.seek(SeekFrom::Start(bytes))?;
                file.write_all(data)?;
                direct = false;
            }
            other => other?,
        }
        bytes += data.len() as u64;
        let _ = empty.send(block);
    }
    Ok((bytes, hash.digest128()))
}

/// Creates `path` for writing with `O_DIRECT` (Linux).
#[cfg(target_os = "linux")]
fn open_direct(path: &Path) -> std::io::Result<File> {
    use std::os::unix::fs::OpenOptionsExt;
    File::options().write(true).create(true).truncate(true).custom_flags(libc::O_DIRECT).open(path)
}

#[cfg(not(target_os = "linux"))]
fn open_direct(_: &Path) -> std::io::Result<File> {
    Err(std::io::ErrorKind::Unsupported.into())
}

/// The ustar header of a regular file `name` of `size` bytes, with everything else fixed
/// (mode 0644, owner 0, time 0), so equal files give equal bytes.
fn tar_header(name: &str, size: u64) -> std::io::Result<tar::Header> {
    let mut header = tar::Header::new_ustar();
    header.set_path(name)?;
    header.set_size(size);
    header.set_mode(0o644);
    header.set_mtime(0);
    header.set_uid(0);
    header.set_gid(0);
    header.set_entry_type(tar::EntryType::Regular);
    header.set_cksum();
    Ok(header)
}

impl ShardWriter {
    /// Starts shard `name` in `dir` (`<name>.tar.part`, or the directory `<name>.part`).
    pub(crate) fn create(dir: &Path, name: &str, folder: bool) -> Result<ShardWriter, ExportError> {
        let (final_path, part_path) = if folder {
            (dir.join(name), dir.join(format!("{name}.part")))
        } else {
            (dir.join(format!("{name}.tar")), dir.join(format!("{name}.tar.part")))
        };
        remove_any(&part_path)?;
        let kind = if folder {
            std::fs::create_dir_all(&part_path).map_err(ExportError::io(&part_path))?;
            Kind::Folder(Vec::new())
        } else {
            Kind::Tar(Box::new(
                BlockWriter::create(&part_path).map_err(ExportError::io(&part_path))?,
            ))
        };
        let path =
            final_path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        Ok(ShardWriter {
            kind,
            final_path,
            part_path,
            record: ShardRecord { name: name.into(), path, ..Default::default() },
        })
    }

    /// Adds a sample's files.
    pub(crate) fn add(&mut self, sample: &Sample) -> Result<(), ExportError> {
        for (field, bytes) in &sample.files {
            let name = format!("{}.{field}", sample.key);
            match &mut self.kind {
                Kind::Tar(w) => {
                    let pad = (512 - bytes.len() % 512) % 512;
                    tar_header(&name, bytes.len() as u64)
                        .and_then(|h| w.put(h.as_bytes()))
                        .and_then(|()| w.put(bytes))
                        .and_then(|()| w.put(&[0u8; 512][..pad]))
                        .map_err(ExportError::io(&self.part_path))?;
                }
                Kind::Folder(files) => {
                    let path = self.part_path.join(&name);
                    std::fs::write(&path, bytes).map_err(ExportError::io(&path))?;
                    files.push((name, bytes.len() as u64, xxh3_128(bytes)));
                    self.record.bytes += bytes.len() as u64;
                }
            }
        }
        self.record.samples += 1;
        Ok(())
    }

    /// Ends the shard: the rest of its bytes written, and renamed to its final name. It is
    /// not yet synced to the disk: [`sync_shard`] does that, once for all shards at the
    /// end of an export, and [`verify_shard`] tells whether one survived an interruption.
    pub(crate) fn finish(self) -> Result<ShardRecord, ExportError> {
        let ShardWriter { kind, final_path, part_path, mut record } = self;
        match kind {
            Kind::Tar(mut w) => {
                // The end of the archive: two zero blocks.
                let (bytes, digest) = w
                    .put(&[0u8; 1024])
                    .and_then(|()| w.finish())
                    .map_err(ExportError::io(&part_path))?;
                record.bytes = bytes;
                record.xxh3_128 = hex(digest);
            }
            Kind::Folder(mut files) => {
                files.sort_by(|a, b| a.0.cmp(&b.0));
                record.xxh3_128 = hex(folder_digest(&files));
            }
        }
        remove_any(&final_path)?;
        std::fs::rename(&part_path, &final_path).map_err(ExportError::io(&final_path))?;
        Ok(record)
    }
}

/// A digest as `xxhsum -H2` prints it.
fn hex(digest: u128) -> String {
    format!("{digest:032x}")
}

/// The digest of a folder shard: XXH3-128 over each file's name, length and XXH3-128, in
/// name order.
fn folder_digest(files: &[(String, u64, u128)]) -> u128 {
    let mut hash = Xxh3::new();
    for (name, len, file_hash) in files {
        hash.update(&(name.len() as u64).to_le_bytes());
        hash.update(name.as_bytes());
        hash.update(&len.to_le_bytes());
        hash.update(&file_hash.to_le_bytes());
    }
    hash.digest128()
}

/// The length and XXH3-128 of a file, read through.
fn hash_file(path: &Path) -> std::io::Result<(u64, u128)> {
    let mut hash = Xxh3::new();
    let mut file = File::open(path)?;
    let mut buf = vec![0u8; 1 << 20];
    let mut len = 0u64;
    loop {
        let n = std::io::Read::read(&mut file, &mut buf)?;
        if n == 0 {
            return Ok((len, hash.digest128()));
        }
        hash.update(&buf[..n]);
        len += n as u64;
    }
}

/// Whether the shard `record` describes is in `dir` whole: its bytes read back give its
/// length and digest. An interrupted export trusts a finished shard only then (a shard is
/// not synced until the export's end, so a crash of the machine may have lost it).
pub(crate) fn verify_shard(dir: &Path, record: &ShardRecord) -> bool {
    let path = dir.join(&record.path);
    let digest = if path.is_dir() {
        let Ok(entries) = std::fs::read_dir(&path) else { return false };
        let mut files = Vec::new();
        let mut bytes = 0u64;
        for e in entries {
            let Ok(e) = e else { return false };
            let Ok((len, hash)) = hash_file(&e.path()) else { return false };
            bytes += len;
            files.push((e.file_name().to_string_lossy().into_owned(), len, hash));
        }
        files.sort_by(|a, b| a.0.cmp(&b.0));
        (bytes, folder_digest(&files))
    } else {
        match hash_file(&path) {
            Ok(d) => d,
            Err(_) => return false,
        }
    };
    digest.0 == record.bytes && hex(digest.1) == record.xxh3_128
}

/// Syncs the shard `record` describes in `dir` to the disk (a tar file, or a folder's
/// files and the folder).
pub(crate) fn sync_shard(dir: &Path, record: &ShardRecord) -> Result<(), ExportError> {
    let path = dir.join(&record.path);
    let sync = |p: &Path| File::open(p).and_then(|f| f.sync_all()).map_err(ExportError::io(p));
    if path.is_dir() {
        for e in std::fs::read_dir(&path).map_err(ExportError::io(&path))?.filter_map(Result::ok) {
            sync(&e.path())?;
        }
    }
    sync(&path)
}

/// Removes a file or a directory tree, if there.
pub(crate) fn remove_any(path: &Path) -> Result<(), ExportError> {
    let result = match std::fs::symlink_metadata(path) {
        Ok(m) if m.is_dir() => std::fs::remove_dir_all(path),
        Ok(_) => std::fs::remove_file(path),
        Err(_) => Ok(()),
    };
    result.map_err(ExportError::io(path))
}

/// Writes `bytes` to `path` atomically (a temporary file renamed over it), synced to the
/// disk first when `durable`.
pub(crate) fn write_atomic(path: &Path, bytes: &[u8], durable: bool) -> Result<(), ExportError> {
    let tmp = path.with_extension("tmp");
    let mut f = File::create(&tmp).map_err(ExportError::io(&tmp))?;
    f.write_all(bytes)
        .and_then(|()| if durable { f.sync_all() } else { Ok(()) })
        .map_err(ExportError::io(&tmp))?;
    std::fs::rename(&tmp, path).map_err(ExportError::io(path))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn npy_headers_are_aligned_and_say_the_shape() {
        let f = npy::<u16>(&[1, 2, 3, 4, 5, 6], &[2, 3]);
        let header_len = u16::from_le_bytes([f[8], f[9]]) as usize;
        assert_eq!((10 + header_len) % 64, 0);
        let header = std::str::from_utf8(&f[10..10 + header_len]).expect("ascii");
        assert!(
            header.contains("'descr': '<u2'") && header.contains("'shape': (2, 3)"),
            "{header}"
        );
        assert!(header.ends_with('\n'));
        assert_eq!(&f[10 + header_len..10 + header_len + 4], &[1, 0, 2, 0]);
        assert_eq!(f.len(), 10 + header_len + 12);
        let one = npy::<u8>(&[7], &[1]);
        assert!(std::str::from_utf8(&one[10..one.len() - 1]).expect("ascii").contains("(1,)"));
    }

    #[test]
    fn equal_samples_give_equal_tar_bytes() {
        let dir = tempfile::tempdir().expect("tempdir");
        let sample = Sample {
            key: "e_000001".into(),
            files: vec![("json", b"{}".to_vec()), ("xyz.npy", vec![1; 700])],
        };
        let mut records = Vec::new();
        for name in ["a", "b"] {
            let mut w = ShardWriter::create(dir.path(), name, false).expect("create");
            w.add(&sample).expect("add");
            records.push(w.finish().expect("finish"));
        }
        let a = std::fs::read(dir.path().join("a.tar")).expect("a");
        assert_eq!(a, std::fs::read(dir.path().join("b.tar")).expect("b"));
        assert_eq!(records[0].xxh3_128, records[1].xxh3_128);
        assert_eq!(records[0].xxh3_128, hex(xxh3_128(&a)));
        assert_eq!(records[0].bytes, a.len() as u64);
        assert!(!dir.path().join("a.tar.part").exists());
        let mut archive = tar::Archive::new(a.as_slice());
        let names: Vec<String> = archive
            .entries()
            .expect("entries")
            .map(|e| e.expect("entry").path().expect("path").display().to_string())
            .collect();
        assert_eq!(names, ["e_000001.json", "e_000001.xyz.npy"]);
    }

    #[test]
    fn a_damaged_or_missing_shard_fails_its_check() {
        let dir = tempfile::tempdir().expect("tempdir");
        let sample = Sample {
            key: "e_000001".into(),
            files: vec![("json", b"{}".to_vec()), ("xyz.npy", vec![7; 3000])],
        };
        for folder in [false, true] {
            let name = if folder { "f" } else { "t" };
            let mut w = ShardWriter::create(dir.path(), name, folder).expect("create");
            w.add(&sample).expect("add");
            let record = w.finish().expect("finish");
            assert!(verify_shard(dir.path(), &record), "{name}: whole");
            sync_shard(dir.path(), &record).expect("sync");
            // One byte changed, then the file (or a file of the folder) cut short.
            let file = if folder {
                dir.path().join(name).join("e_000001.xyz.npy")
            } else {
                dir.path().join(&record.path)
            };
            let mut bytes = std::fs::read(&file).expect("read");
            bytes[1000] ^= 1;
            std::fs::write(&file, &bytes).expect("write");
            assert!(!verify_shard(dir.path(), &record), "{name}: a byte changed");
            bytes[1000] ^= 1;
            std::fs::write(&file, &bytes[..bytes.len() - 1]).expect("write");
            assert!(!verify_shard(dir.path(), &record), "{name}: cut short");
            remove_any(&dir.path().join(&record.path)).expect("remove");
            assert!(!verify_shard(dir.path(), &record), "{name}: gone");
        }
    }

    #[test]
    fn a_shard_of_several_blocks_reads_back_whole() {
        let dir = tempfile::tempdir().expect("tempdir");
        // Two samples of 5 MB and one odd size: the blocks fill, split files and end padded.
        let big: Vec<u8> = (0..5_000_000u32).map(|i| (i % 251) as u8).collect();
        let samples: Vec<Sample> = (0..3)
            .map(|k| Sample {
                key: format!("e_{k:06}"),
                files: vec![("bin", if k == 2 { big[..12_345].to_vec() } else { big.clone() })],
            })
            .collect();
        let mut w = ShardWriter::create(dir.path(), "s", false).expect("create");
        for sample in &samples {
            w.add(sample).expect("add");
        }
        let record = w.finish().expect("finish");
        assert!(verify_shard(dir.path(), &record));
        let bytes = std::fs::read(dir.path().join("s.tar")).expect("read");
        assert_eq!(record.bytes, bytes.len() as u64);
        assert_eq!(bytes.len() % 4096, 0, "padded to whole 4 KiB");
        assert_eq!(record.xxh3_128, hex(xxh3_128(&bytes)));
        let mut archive = tar::Archive::new(bytes.as_slice());
        let read: Vec<(String, Vec<u8>)> = archive
            .entries()
            .expect("entries")
            .map(|e| {
                let mut e = e.expect("entry");
                let name = e.path().expect("path").display().to_string();
                let mut data = Vec::new();
                std::io::Read::read_to_end(&mut e, &mut data).expect("data");
                (name, data)
            })
            .collect();
        assert_eq!(read.len(), 3);
        for (sample, (name, data)) in samples.iter().zip(&read) {
            assert_eq!(name, &format!("{}.bin", sample.key));
            assert_eq!(data, &sample.files[0].1);
        }
    }
}
