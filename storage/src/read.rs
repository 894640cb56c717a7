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

use crate::StorageError;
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

/// [`read_take`] of a file already in memory (`path` names it in errors).
pub(crate) fn parse_take(path: &Path, bytes: &[u8]) -> Result<TakeFile, StorageError> {
    let unreadable =
        |reason: String| StorageError::Unreadable { path: path.display().to_string(), reason };
    let mut take = TakeFile::default();
    if let Ok(Some(summary)) = mcap::Summary::read(bytes) {
        for index in &summary.metadata_indexes {
            if index.name == "vrgps.episode"
                && let Ok(m) = mcap::read::metadata(bytes, index)
            {
                take.facts = m.metadata;
            }
        }
        for index in &summary.attachment_indexes {
            if let Ok(a) = mcap::read::attachment(bytes, index) {
                take.attachments.insert(a.name, a.data.into_owned());
            }
        }
    }
    let raw_kind: BTreeMap<String, MessageType> =
        MessageType::ALL.iter().map(|k| (format!("{RAW_PREFIX}{}", k.name()), *k)).collect();
    let mut frames: BTreeMap<u64, FrameParts> = BTreeMap::new();
    let stream = mcap::MessageStream::new(bytes).map_err(|e| unreadable(e.to_string()))?;
    for message in stream {
        let m = message.map_err(|e| unreadable(e.to_string()))?;
        let topic = m.channel.topic.as_str();
        let at = m.log_time;
        match raw_kind.get(topic) {
            Some(MessageType::RgbdFrame) => {
                let index = serde_json::from_slice(&m.data)
                    .map_err(|e| unreadable(format!("frame index at {at}: {e}")))?;
                frames.entry(at).or_default().index = Some(index);
            }
            Some(_) => {
                let decoded = decode(Bytes::copy_from_slice(&m.data))
                    .map_err(|e| unreadable(format!("{topic} at {at}: {e}")))?;
                take.messages.push((at as i64, decoded));
            }
            None => {
                let image = |data: &[u8]| -> Result<Bytes, StorageError> {
                    match topic {
                        topics::COLOUR => CompressedImage::decode(data).map(|i| i.data),
                        _ => RawImage::decode(data).map(|i| i.data),
                    }
                    .map_err(|e| unreadable(format!("{topic} at {at}: {e}")))
                };
                match topic {
                    topics::COLOUR | topics::COLOUR_RAW => {
                        frames.entry(at).or_default().colour = Some(image(&m.data)?)
                    }
                    topics::DEPTH => frames.entry(at).or_default().depth = Some(image(&m.data)?),
                    _ => {}
                }
            }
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
