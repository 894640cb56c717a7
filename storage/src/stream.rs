//! An episode's frames streamed from its file: each RGB-D frame with its labels and its
//! segmentation, in time order, holding only a few seconds of the file at once (the file
//! is read chunk by chunk, never whole), for exports of any size.
//!
//! Each chunk is decompressed whole, in one call, into a buffer of its own, and every
//! message (an image is megabytes) is a slice of that buffer, never a copy.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use mcap::records::{Record, op};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};

use bytes::Bytes;
use foxglove::schemas::{CompressedImage, RawImage};
use prost::Message as _;
use vrgps_protocol::{CameraInfo, Message, MessageType, RgbdFrame, decode};

use crate::StorageError;
use crate::episode::{RAW_PREFIX, topics};
use crate::read::{FrameParts, rebuild};
use crate::source::{Chunks, ReadAt, for_each_record, message_parts, read_index};

/// How far behind the newest record a frame may still get parts: the label and
/// segmentation channels are merged in at their frame's log time, so a frame is complete
/// long before this.
const HOLD_NS: u64 = 2_000_000_000;

/// One frame of an episode with what was computed for it.
#[derive(Debug, Clone)]
pub struct StoredFrame {
    /// The frame's index in the episode (0-based, time order): what frame ranges count.
    pub index: u64,
    /// Its log time (host clock, mid-exposure), nanoseconds.
    pub host_ns: i64,
    /// The frame as received.
    pub frame: RgbdFrame,
    /// Its `/gps/labels` message (JSON, `vrgps.GpsLabel`), once labelled.
    pub label: Option<Bytes>,
    /// Its `/segment/info` message (JSON, `vrgps.Segmentation`), once segmented.
    pub segment: Option<Bytes>,
}

#[derive(Default)]
struct Pending {
    parts: FrameParts,
    label: Option<Bytes>,
    segment: Option<Bytes>,
}

/// The largest chunk this reader decompresses (the recorder closes chunks at 4 MB).
const MAX_CHUNK: u64 = 1 << 30;

/// Where a stream's records come from.
enum Input {
    /// A local file, read front to back.
    File { file: File, reader: Box<LinearReader> },
    /// Any [`ReadAt`], chunk by chunk through the MCAP index (neighbours read together,
    /// reads ahead).
    Indexed { chunks: Chunks },
}

/// The frames of an episode file, in time order ([`stream_frames`]).
pub struct FrameStream {
    path: PathBuf,
    input: Input,
    zstd: zstd::bulk::Decompressor<'static>,
    /// Topic by channel id.
    channels: HashMap<u16, Arc<str>>,
    pending: BTreeMap<u64, Pending>,
    ready: std::collections::VecDeque<StoredFrame>,
    camera: Option<CameraInfo>,
    next_index: u64,
    done: bool,
}

/// Streams the frames of the episode at `path`.
pub fn stream_frames(path: &Path) -> Result<FrameStream, StorageError> {
    let file = File::open(path).map_err(StorageError::io(path))?;
    let reader = Box::new(LinearReader::new_with_options(
        LinearReaderOptions::default().with_emit_chunks(true),
    ));
    FrameStream::new(path.to_owned(), Input::File { file, reader }, HashMap::new())
}

/// Streams the frames of the episode in `source` through its MCAP index: the summary, then
/// each chunk with one ranged read (the same frames as [`stream_frames`] gives for the
/// same bytes).
pub fn stream_frames_from(source: Arc<dyn ReadAt>) -> Result<FrameStream, StorageError> {
    let index = read_index(source.as_ref())?;
    let name = PathBuf::from(source.name());
    let chunks = Chunks::new(source, index.chunks);
    FrameStream::new(name, Input::Indexed { chunks }, index.channels)
}

impl FrameStream {
    fn new(
        path: PathBuf,
        input: Input,
        channels: HashMap<u16, Arc<str>>,
    ) -> Result<FrameStream, StorageError> {
        let zstd = zstd::bulk::Decompressor::new().map_err(StorageError::io(&path))?;
        Ok(FrameStream {
            path,
            input,
            zstd,
            channels,
            pending: BTreeMap::new(),
            ready: Default::default(),
            camera: None,
            next_index: 0,
            done: false,
        })
    }

    /// The camera's description, once its `CameraInfo` has been read (episode files carry
    /// it before their first frame).
    pub fn camera(&self) -> Option<&CameraInfo> {
        self.camera.as_ref()
    }

    fn unreadable(&self, reason: String) -> StorageError {
        unreadable(&self.path, reason)
    }

    /// Moves the frames older than `before` (all when `None`) to `ready`.
    fn release(&mut self, before: Option<u64>) {
        while let Some(entry) = self.pending.first_entry() {
            if before.is_some_and(|b| *entry.key() >= b) {
                break;
            }
            let (at, p) = entry.remove_entry();
            if let Some(frame) = rebuild(p.parts) {
                self.ready.push_back(StoredFrame {
                    index: self.next_index,
                    host_ns: at as i64,
                    frame,
                    label: p.label,
                    segment: p.segment,
                });
                self.next_index += 1;
            }
        }
    }

    /// Reads on to the next chunk, channel or message record and takes it in; `false` at
    /// the end of the file.
    fn advance(&mut self) -> Result<bool, StorageError> {
        let (file, reader) = match &mut self.input {
            Input::File { file, reader } => (file, reader),
            Input::Indexed { chunks } => {
                let Some(record) = chunks.next() else { return Ok(false) };
                let chunk = decompress_chunk(&mut self.zstd, &record?)
                    .map_err(|reason| unreadable(&self.path, reason))?;
                self.take_chunk(&chunk)?;
                return Ok(true);
            }
        };
        loop {
            let event = match reader.next_event() {
                None => return Ok(false),
                Some(e) => e.map_err(|e| unreadable(&self.path, e.to_string()))?,
            };
            let (opcode, body) = match event {
                LinearReadEvent::ReadRequest(need) => {
                    let buf = reader.insert(need);
                    let read = loop {
                        match file.read(buf) {
                            Ok(n) => break n,
                            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                            Err(e) => return Err(StorageError::io(&self.path)(e)),
                        }
                    };
                    reader.notify_read(read);
                    continue;
                }
                LinearReadEvent::Record { opcode: op::CHUNK, data } => {
                    let chunk = decompress_chunk(&mut self.zstd, data)
                        .map_err(|reason| unreadable(&self.path, reason))?;
                    (op::CHUNK, chunk)
                }
                LinearReadEvent::Record { opcode, data } => match opcode {
                    op::CHANNEL | op::MESSAGE => (opcode, Bytes::copy_from_slice(data)),
                    _ => continue,
                },
            };
            if opcode == op::CHUNK {
                self.take_chunk(&body)?;
            } else {
                self.take_record(opcode, body)?;
            }
            return Ok(true);
        }
    }

    /// Takes in the records of a decompressed chunk.
    fn take_chunk(&mut self, chunk: &Bytes) -> Result<(), StorageError> {
        let path = self.path.clone();
        for_each_record(
            chunk,
            |opcode, body| self.take_record(opcode, body),
            |at| unreadable(&path, format!("a record cut short at {at} in a chunk")),
        )
    }

    /// Takes in a channel (its topic) or a message (its part of a frame).
    fn take_record(&mut self, opcode: u8, body: Bytes) -> Result<(), StorageError> {
        match opcode {
            op::CHANNEL => match mcap::parse_record(opcode, &body) {
                Ok(Record::Channel(c)) => {
                    self.channels.insert(c.id, c.topic.into());
                    Ok(())
                }
                _ => Err(self.unreadable("a malformed channel".into())),
            },
            // A message: channel (2 bytes), sequence (4), log time (8), publish time (8),
            // then its data.
            op::MESSAGE => {
                let Some((channel, at, data)) = message_parts(&body) else {
                    return Err(self.unreadable("a message cut short".into()));
                };
                let Some(topic) = self.channels.get(&channel).cloned() else {
                    return Err(self.unreadable(format!("a message on unknown channel {channel}")));
                };
                self.take(&topic, at, data)
            }
            _ => Ok(()),
        }
    }

    fn take(&mut self, topic: &str, at: u64, data: Bytes) -> Result<(), StorageError> {
        let bad = |e: &dyn std::fmt::Display| format!("{topic} at {at}: {e}");
        let image = |compressed: bool| -> Result<Bytes, String> {
            if compressed {
                CompressedImage::decode(data.clone()).map(|i| i.data).map_err(|e| bad(&e))
            } else {
                RawImage::decode(data.clone()).map(|i| i.data).map_err(|e| bad(&e))
            }
        };
        let raw = topic.strip_prefix(RAW_PREFIX);
        let result = match (topic, raw) {
            (_, Some(name)) if name == MessageType::RgbdFrame.name() => {
                serde_json::from_slice(&data)
                    .map(|index| self.pending.entry(at).or_default().parts.index = Some(index))
                    .map_err(|e| bad(&e))
            }
            (_, Some(name)) if name == MessageType::CameraInfo.name() => {
                match decode(data.clone()) {
                    Ok(Message::CameraInfo(c)) => {
                        self.camera = Some(c);
                        Ok(())
                    }
                    Ok(_) => Ok(()),
                    Err(e) => Err(bad(&e)),
                }
            }
            (topics::COLOUR, _) => image(true).map(|c| {
                self.pending.entry(at).or_default().parts.colour = Some(c);
            }),
            (topics::COLOUR_RAW, _) => image(false).map(|c| {
                self.pending.entry(at).or_default().parts.colour = Some(c);
            }),
            (topics::DEPTH, _) => image(false).map(|d| {
                self.pending.entry(at).or_default().parts.depth = Some(d);
            }),
            (topics::GPS_LABELS, _) => {
                self.pending.entry(at).or_default().label = Some(data.clone());
                Ok(())
            }
            (topics::SEGMENT_INFO, _) => {
                self.pending.entry(at).or_default().segment = Some(data.clone());
                Ok(())
            }
            _ => Ok(()),
        };
        result.map_err(|reason| self.unreadable(reason))?;
        self.release(at.checked_sub(HOLD_NS));
        Ok(())
    }
}

fn unreadable(path: &Path, reason: String) -> StorageError {
    StorageError::Unreadable { path: path.display().to_string(), reason }
}

/// A chunk record's records, decompressed whole into a buffer of their own.
pub(crate) fn decompress_chunk(
    zstd: &mut zstd::bulk::Decompressor<'static>,
    record: &[u8],
) -> Result<Bytes, String> {
    let Ok(Record::Chunk { header, data }) = mcap::parse_record(op::CHUNK, record) else {
        return Err("a malformed chunk".into());
    };
    if header.uncompressed_size > MAX_CHUNK {
        return Err(format!("a chunk of {} bytes", header.uncompressed_size));
    }
    let size = header.uncompressed_size as usize;
    let chunk = match header.compression.as_str() {
        "" => Bytes::copy_from_slice(&data),
        "zstd" => {
            let mut out = Vec::with_capacity(size);
            zstd.decompress_to_buffer(&data, &mut out).map_err(|e| format!("a chunk: {e}"))?;
            Bytes::from(out)
        }
        other => return Err(format!("chunks compressed with {other:?}")),
    };
    if chunk.len() != size {
        return Err(format!("a chunk of {} bytes, not {size}", chunk.len()));
    }
    // 0: no CRC written (MCAP's convention).
    if header.uncompressed_crc != 0 && crc32fast::hash(&chunk) != header.uncompressed_crc {
        return Err("a chunk whose CRC does not match".into());
    }
    Ok(chunk)
}

impl Iterator for FrameStream {
    type Item = Result<StoredFrame, StorageError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if let Some(f) = self.ready.pop_front() {
                return Some(Ok(f));
            }
            if self.done {
                return None;
            }
            match self.advance() {
                Ok(true) => {}
                Ok(false) => {
                    self.done = true;
                    self.release(None);
                }
                Err(e) => {
                    self.done = true;
                    return Some(Err(e));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_file_is_an_io_error() {
        let e = stream_frames(Path::new("/nonexistent/x.mcap")).err();
        assert!(matches!(e, Some(StorageError::Io { .. })), "{e:?}");
    }
}
