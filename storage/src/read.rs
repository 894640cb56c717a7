//! An episode file read back: its facts, attachments and every protocol message, rebuilt
//! from the raw channels (an `RgbdFrame` from its index and its image channels), so a take
//! can be labelled again from its file alone.

use std::collections::BTreeMap;
use std::path::Path;

use bytes::Bytes;
use foxglove::schemas::{CompressedImage, RawImage};
use prost::Message as _;
use vrgps_protocol::{
    ColourEncoding, ColourImage, DepthEncoding, DepthImage, Message, MessageType, RgbdFrame, decode,
};

use mcap::records::{Record, op};

use crate::StorageError;
use crate::check::{ChunkFields, ChunkRecords, Event, Limits, Walker};
use crate::episode::{RAW_PREFIX, topics};

/// What an episode file holds, decoded.
#[derive(Debug, Clone, Default)]
pub struct TakeFile {
    /// The `vrgps.episode` metadata record.
    pub facts: BTreeMap<String, String>,
    /// Attachments by name.
    pub attachments: BTreeMap<String, Vec<u8>>,
    /// Every protocol message with its log time (host clock, ns), in log-time order.
    pub messages: Vec<(i64, Message)>,
}

/// The parts of a frame found so far, by log time.
#[derive(Default)]
pub(crate) struct FrameParts {
    pub(crate) index: Option<serde_json::Value>,
    pub(crate) colour: Option<Bytes>,
    pub(crate) depth: Option<Bytes>,
}

/// Reads an episode file (finished or recovered).
pub fn read_take(path: &Path) -> Result<TakeFile, StorageError> {
    let bytes = std::fs::read(path).map_err(StorageError::io(path))?;
    parse_take(path, &bytes)
}

/// [`read_take`] of a file already in memory (`path` names it in errors). The file must
/// verify whole (every CRC, every length; [`crate::verify`]): a damaged file is
/// [`StorageError::Unreadable`] with the damage, never read in part.
pub(crate) fn parse_take(path: &Path, bytes: &[u8]) -> Result<TakeFile, StorageError> {
    let unreadable =
        |reason: String| StorageError::Unreadable { path: path.display().to_string(), reason };
    // The file's records in file order, its chunks left to decompress below.
    let mut items: Vec<Item<'_>> = Vec::new();
    let mut chunks: Vec<(ChunkFields<'_>, u64)> = Vec::new();
    let walk =
        Walker::new(Limits::default()).deferring_chunks().walk::<String>(bytes, &mut |event| {
            match event {
                Event::Deferred { chunk, offset } => {
                    items.push(Item::Chunk(chunks.len()));
                    chunks.push((chunk, offset));
                }
                Event::Record { opcode, body, in_summary: false } => {
                    items.push(Item::Record(opcode, body));
                }
                Event::Record { .. } | Event::Chunk { .. } => {}
            }
            Ok(())
        });
    let walk = walk.map_err(unreadable)?;
    if !walk.is_clean() {
        let mut damage: Vec<String> =
            walk.damage.iter().map(|d| format!("at {}: {}", d.offset, d.what)).collect();
        if let Some(at) = walk.torn_at {
            damage.push(format!("at {at}: the file ends before its footer"));
        }
        return Err(unreadable(damage.join("; ")));
    }
    let records = decompress(&chunks);
    let raw_kind: BTreeMap<String, MessageType> =
        MessageType::ALL.iter().map(|k| (format!("{RAW_PREFIX}{}", k.name()), *k)).collect();
    let mut take = TakeFile::default();
    let mut frames: BTreeMap<u64, FrameParts> = BTreeMap::new();
    let mut topics: BTreeMap<u16, String> = BTreeMap::new();
    // A record's message data as a view of its chunk's buffer when it lies in one (an
    // image is not copied), else copied.
    let mut record = |opcode: u8, body: &[u8], chunk: Option<&Bytes>| -> Result<(), String> {
        let parsed = match opcode {
            op::CHANNEL | op::MESSAGE | op::METADATA | op::ATTACHMENT => {
                mcap::parse_record(opcode, body).map_err(|e| e.to_string())?
            }
            _ => return Ok(()),
        };
        let (channel_id, at, data) = match parsed {
            Record::Channel(c) => {
                topics.insert(c.id, c.topic);
                return Ok(());
            }
            Record::Metadata(m) if m.name == "vrgps.episode" => {
                take.facts = m.metadata;
                return Ok(());
            }
            Record::Attachment { header, data, .. } => {
                take.attachments.insert(header.name, data.into_owned());
                return Ok(());
            }
            Record::Message { header, data } => (header.channel_id, header.log_time, data),
            _ => return Ok(()),
        };
        let topic =
            topics.get(&channel_id).ok_or(format!("a message on unknown channel {channel_id}"))?;
        let data = share(chunk, &data);
        match raw_kind.get(topic) {
            Some(MessageType::RgbdFrame) => {
                let index = serde_json::from_slice(&data)
                    .map_err(|e| format!("frame index at {at}: {e}"))?;
                frames.entry(at).or_default().index = Some(index);
            }
            Some(_) => {
                let decoded = decode(data).map_err(|e| format!("{topic} at {at}: {e}"))?;
                take.messages.push((at as i64, decoded));
            }
            None => {
                let image = match topic.as_str() {
                    topics::COLOUR => CompressedImage::decode(data).map(|i| i.data),
                    topics::COLOUR_RAW | topics::DEPTH => RawImage::decode(data).map(|i| i.data),
                    _ => return Ok(()),
                }
                .map_err(|e| format!("{topic} at {at}: {e}"))?;
                let parts = frames.entry(at).or_default();
                if topic == topics::DEPTH {
                    parts.depth = Some(image);
                } else {
                    parts.colour = Some(image);
                }
            }
        }
        Ok(())
    };
    for item in items {
        match item {
            Item::Chunk(k) => {
                let offset = chunks[k].1;
                let buffer = records[k].as_ref().map_err(|e| {
                    unreadable(format!("at {offset}: chunk at {offset} dropped: {e}"))
                })?;
                for item in ChunkRecords(buffer, 0) {
                    let (opcode, body) = item.map_err(&unreadable)?;
                    record(opcode, body, Some(buffer)).map_err(&unreadable)?;
                }
            }
            Item::Record(opcode, body) => record(opcode, body, None).map_err(&unreadable)?,
        }
    }
    for (at, parts) in frames {
        if let Some(frame) = rebuild(parts) {
            take.messages.push((at as i64, Message::RgbdFrame(frame)));
        }
    }
    take.messages.sort_by_key(|(t, _)| *t);
    Ok(take)
}

/// One of a file's records in file order, for [`parse_take`].
enum Item<'a> {
    /// The chunk of this index in the list of chunks.
    Chunk(usize),
    /// A record outside chunks.
    Record(u8, &'a [u8]),
}

/// Every chunk's records decompressed and checked, in order, on up to
/// [`DECOMPRESS_THREADS`] threads (each a run of consecutive chunks).
fn decompress(chunks: &[(ChunkFields<'_>, u64)]) -> Vec<Result<Bytes, String>> {
    let threads = std::thread::available_parallelism()
        .map_or(1, std::num::NonZeroUsize::get)
        .clamp(1, DECOMPRESS_THREADS)
        .min(chunks.len().max(1));
    let run = |part: &[(ChunkFields<'_>, u64)]| {
        let mut walker = Walker::new(Limits::default());
        part.iter().map(|(c, _)| walker.chunk_records(c).map(Bytes::from)).collect::<Vec<_>>()
    };
    if threads <= 1 {
        return run(chunks);
    }
    let per = chunks.len().div_ceil(threads);
    std::thread::scope(|scope| {
        let handles: Vec<_> =
            chunks.chunks(per).map(|part| scope.spawn(move || run(part))).collect();
        // A panic in zstd or the checks is a bug; it propagates.
        handles
            .into_iter()
            .flat_map(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)))
            .collect()
    })
}

/// At most this many threads decompress a file's chunks.
const DECOMPRESS_THREADS: usize = 4;

/// `data` as a view of `chunk` when it lies inside it, else a copy.
fn share(chunk: Option<&Bytes>, data: &[u8]) -> Bytes {
    match chunk {
        Some(c)
            if {
                let (inside, end) = (c.as_ptr_range(), data.as_ptr_range());
                inside.start <= end.start && end.end <= inside.end
            } =>
        {
            c.slice_ref(data)
        }
        _ => Bytes::copy_from_slice(data),
    }
}

/// An `RgbdFrame` from its index and images; `None` when a part is missing (a torn tail).
pub(crate) fn rebuild(parts: FrameParts) -> Option<RgbdFrame> {
    let index = parts.index?;
    let int = |v: &serde_json::Value, k: &str| v.get(k).and_then(serde_json::Value::as_i64);
    let (colour, depth) = (index.get("colour")?, index.get("depth")?);
    let encoding = match colour.get("encoding")?.as_str()? {
        "jpeg" => ColourEncoding::Jpeg,
        "rgb8" => ColourEncoding::Rgb8,
        _ => return None,
    };
    Some(RgbdFrame {
        host_ns: int(&index, "host_ns")?,
        sensor_timestamp_us: index.get("sensor_timestamp_us")?.as_f64()?,
        colour_frame_number: index.get("colour_frame_number")?.as_u64()?,
        depth_frame_number: index.get("depth_frame_number")?.as_u64()?,
        colour: ColourImage {
            encoding,
            width: u16::try_from(int(colour, "width")?).ok()?,
            height: u16::try_from(int(colour, "height")?).ok()?,
            data: parts.colour?,
        },
        depth: DepthImage {
            encoding: DepthEncoding::Z16,
            width: u16::try_from(int(depth, "width")?).ok()?,
            height: u16::try_from(int(depth, "height")?).ok()?,
            aligned_to_colour: depth.get("aligned_to_colour")?.as_bool()?,
            data: parts.depth?,
        },
    })
}
