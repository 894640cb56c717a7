//! The bytes of a sample's files (PNG, NPY) and the two ways shards are stored: a tar file
//! with fixed headers (so equal samples give equal bytes) or a directory.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

use crate::ExportError;
use crate::plan::hex;
use crate::sample::Sample;

/// An element type NumPy knows.
pub trait NpyType: Copy {
    /// Its `descr`.
    const DESCR: &'static str;
    /// Appends its little-endian bytes.
    fn put(self, out: &mut Vec<u8>);
}

impl NpyType for u8 {
    const DESCR: &'static str = "|u1";
    fn put(self, out: &mut Vec<u8>) {
        out.push(self);
    }
}

impl NpyType for u16 {
    const DESCR: &'static str = "<u2";
    fn put(self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.to_le_bytes());
    }
}

impl NpyType for f32 {
    const DESCR: &'static str = "<f4";
    fn put(self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.to_le_bytes());
    }
}

/// An NPY file (format 1.0, C order) of `values` with `shape`.
pub fn npy<T: NpyType>(values: &[T], shape: &[usize]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(usize::to_string).collect();
    let shape =
        if dims.len() == 1 { format!("({},)", dims[0]) } else { format!("({})", dims.join(", ")) };
    let mut header =
        format!("{{'descr': '{}', 'fortran_order': False, 'shape': {shape}, }}", T::DESCR);
    // Magic (6) + version (2) + length (2) + header, a multiple of 64, ending in '\n'.
    let total = (10 + header.len() + 1).div_ceil(64) * 64;
    header.push_str(&" ".repeat(total - 10 - header.len() - 1));
    header.push('\n');
    let mut out = Vec::with_capacity(total + values.len() * 4);
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    for v in values {
        v.put(&mut out);
    }
    out
}

fn png(pixels: &[u8], width: u32, height: u32, colour: png::ColorType) -> Vec<u8> {
    let mut out = Vec::new();
    let mut encoder = png::Encoder::new(&mut out, width, height);
    encoder.set_color(colour);
    encoder.set_depth(png::BitDepth::Eight);
    encoder.set_compression(png::Compression::Fast);
    // An encoder over a Vec of the right size cannot fail.
    if let Ok(mut w) = encoder.write_header() {
        let _ = w.write_image_data(pixels);
    }
    out
}

/// An 8-bit RGB PNG.
pub fn png_rgb8(pixels: &[u8], width: u32, height: u32) -> Vec<u8> {
    png(pixels, width, height, png::ColorType::Rgb)
}

/// An 8-bit grayscale PNG.
pub fn png_gray8(pixels: &[u8], width: u32, height: u32) -> Vec<u8> {
    png(pixels, width, height, png::ColorType::Grayscale)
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
    /// SHA-256 of the tar file; of a directory, of its files' names and bytes in order.
    pub sha256: String,
}

/// A shard being written: samples go in one by one, and `finish` makes it visible at its
/// final name at once (a rename), so a shard under its final name is always complete.
pub(crate) struct ShardWriter {
    kind: Kind,
    final_path: PathBuf,
    part_path: PathBuf,
    record: ShardRecord,
    hash: Sha256,
}

enum Kind {
    Tar(tar::Builder<BufWriter<HashingFile>>),
    Folder,
}

/// A file that hashes what is written to it.
struct HashingFile {
    file: File,
    hash: Sha256,
    bytes: u64,
}

impl Write for HashingFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.file.write(buf)?;
        self.hash.update(&buf[..n]);
        self.bytes += n as u64;
        Ok(n)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.file.flush()
    }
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
            Kind::Folder
        } else {
            let file = File::create(&part_path).map_err(ExportError::io(&part_path))?;
            let file = HashingFile { file, hash: Sha256::new(), bytes: 0 };
            let mut builder = tar::Builder::new(BufWriter::with_capacity(1 << 20, file));
            builder.mode(tar::HeaderMode::Deterministic);
            Kind::Tar(builder)
        };
        let path =
            final_path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        Ok(ShardWriter {
            kind,
            final_path,
            part_path,
            record: ShardRecord { name: name.into(), path, ..Default::default() },
            hash: Sha256::new(),
        })
    }

    /// Adds a sample's files.
    pub(crate) fn add(&mut self, sample: &Sample) -> Result<(), ExportError> {
        for (field, bytes) in &sample.files {
            let name = format!("{}.{field}", sample.key);
            match &mut self.kind {
                Kind::Tar(builder) => {
                    let mut header = tar::Header::new_ustar();
                    header.set_size(bytes.len() as u64);
                    header.set_mode(0o644);
                    header.set_mtime(0);
                    header.set_uid(0);
                    header.set_gid(0);
                    header.set_entry_type(tar::EntryType::Regular);
                    builder
                        .append_data(&mut header, &name, bytes.as_slice())
                        .map_err(ExportError::io(&self.part_path))?;
                }
                Kind::Folder => {
                    let path = self.part_path.join(&name);
                    std::fs::write(&path, bytes).map_err(ExportError::io(&path))?;
                    self.hash.update(name.as_bytes());
                    self.hash.update((bytes.len() as u64).to_le_bytes());
                    self.hash.update(bytes);
                    self.record.bytes += bytes.len() as u64;
                }
            }
        }
        self.record.samples += 1;
        Ok(())
    }

    /// Syncs the shard, renames it to its final name and returns its record.
    pub(crate) fn finish(self) -> Result<ShardRecord, ExportError> {
        let ShardWriter { kind, final_path, part_path, mut record, hash } = self;
        match kind {
            Kind::Tar(builder) => {
                let file = builder
                    .into_inner()
                    .and_then(|w| w.into_inner().map_err(std::io::IntoInnerError::into_error))
                    .map_err(ExportError::io(&part_path))?;
                file.file.sync_all().map_err(ExportError::io(&part_path))?;
                record.bytes = file.bytes;
                record.sha256 = hex(&file.hash.finalize());
            }
            Kind::Folder => {
                record.sha256 = hex(&hash.finalize());
            }
        }
        remove_any(&final_path)?;
        std::fs::rename(&part_path, &final_path).map_err(ExportError::io(&final_path))?;
        Ok(record)
    }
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

/// Writes `bytes` to `path` atomically (a temporary file renamed over it).
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ExportError> {
    let tmp = path.with_extension("tmp");
    let mut f = File::create(&tmp).map_err(ExportError::io(&tmp))?;
    f.write_all(bytes).and_then(|()| f.sync_all()).map_err(ExportError::io(&tmp))?;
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
        assert_eq!(records[0].sha256, records[1].sha256);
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
}
