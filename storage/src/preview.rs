//! What a reviewer's frame preview needs from an episode file, read once through its MCAP
//! index (from a local file or the lab's store): each frame's colour image, its labels
//! (q1, q2, p, camera frame) and its mask outlines, and the camera's intrinsics. Depth is
//! skipped.

use std::collections::BTreeMap;
use std::path::Path;

use bytes::Bytes;
use foxglove::schemas::{CompressedImage, ImageAnnotations, RawImage};
use prost::Message as _;
use vrgps_protocol::{CameraInfo, ColourEncoding, ColourImage, Message, decode};

use crate::StorageError;
use crate::episode::{RAW_PREFIX, topics};
use crate::source::{Chunks, LocalFile, ReadAt, for_each_record, message_parts, read_index};
use crate::stream::decompress_chunk;
use mcap::records::op;

/// One frame of a preview.
#[derive(Debug, Clone, PartialEq)]
pub struct PreviewFrame {
    /// Host time (mid-exposure), nanoseconds.
    pub host_ns: i64,
    /// The camera's colour frame number, once labelled.
    pub frame_number: Option<u64>,
    /// The colour image as stored (JPEG, or rgb8).
    pub colour: ColourImage,
    /// q1, q2 and p, camera frame, metres, where labelled.
    pub q1: Option<[f64; 3]>,
    /// See `q1`.
    pub q2: Option<[f64; 3]>,
    /// See `q1`.
    pub p: Option<[f64; 3]>,
    /// The mask's outlines, pixels.
    pub outlines: Vec<Vec<[f32; 2]>>,
    /// Whether the hand holds the part, and where p comes from (once labelled).
    pub contact: Option<FrameContact>,
}

/// A frame's contact decision and p's source, as `/gps/labels` gives them.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FrameContact {
    /// The interacting hand holds the moving part.
    pub held: bool,
    /// How sure, 0–1.
    pub confidence: f64,
    /// What decided it: `part_motion`, `pinch_only`, `no_hand` or `held_while_lost`.
    pub evidence: String,
    /// Distance from the pinch point to the part's carried contact point, mm.
    pub distance_mm: Option<f64>,
    /// `hand` or `carried`; none without p.
    pub p_source: Option<String>,
    /// Why there is no p (`no_grasp`, `part_not_tracked`, `tracking_inaccurate`,
    /// `no_pose`).
    pub p_missing: Option<String>,
}

impl FrameContact {
    fn of(label: &serde_json::Value) -> Option<FrameContact> {
        let c = label.get("contact")?;
        let text = |v: Option<&serde_json::Value>| v.and_then(|v| v.as_str()).map(str::to_owned);
        Some(FrameContact {
            held: c.get("held")?.as_bool()?,
            confidence: c.get("confidence").and_then(serde_json::Value::as_f64).unwrap_or(0.0),
            evidence: text(c.get("evidence")).unwrap_or_default(),
            distance_mm: c.get("distance_mm").and_then(serde_json::Value::as_f64),
            p_source: text(label.get("p_source")),
            p_missing: text(label.get("p_missing")),
        })
    }
}

/// An episode's preview frames (in time order) and its camera.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Preview {
    /// The frames.
    pub frames: Vec<PreviewFrame>,
    /// The camera's last `CameraInfo`.
    pub camera: Option<CameraInfo>,
}

#[derive(Default)]
struct Parts {
    colour: Option<ColourImage>,
    label: Option<serde_json::Value>,
    outlines: Vec<Vec<[f32; 2]>>,
}

/// Reads the preview of the episode at `path`.
pub fn read_preview(path: &Path) -> Result<Preview, StorageError> {
    read_preview_from(std::sync::Arc::new(LocalFile::open(path)?))
}

/// Reads the preview of the episode in `source` through its MCAP index: the summary, then
/// each chunk with one ranged read (a preview never needs the file whole).
pub fn read_preview_from(source: std::sync::Arc<dyn ReadAt>) -> Result<Preview, StorageError> {
    let name = source.name();
    let unreadable = |reason: String| StorageError::Unreadable { path: name.clone(), reason };
    let camera_topic = format!("{RAW_PREFIX}{}", vrgps_protocol::MessageType::CameraInfo.name());
    let mut parts: BTreeMap<u64, Parts> = BTreeMap::new();
    let mut preview = Preview::default();
    let index = read_index(source.as_ref())?;
    let mut zstd = zstd::bulk::Decompressor::new().map_err(|e| unreadable(e.to_string()))?;
    for record in Chunks::new(source.clone(), index.chunks.clone()) {
        let chunk = decompress_chunk(&mut zstd, &record?).map_err(unreadable)?;
        let take = |opcode: u8, body: Bytes| -> Result<(), StorageError> {
            if opcode != op::MESSAGE {
                return Ok(());
            }
            let Some((channel, at, data)) = message_parts(&body) else {
                return Err(unreadable("a message cut short".into()));
            };
            let Some(topic) = index.channels.get(&channel) else {
                return Err(unreadable(format!("a message on unknown channel {channel}")));
            };
            let topic: &str = topic;
            let bad = |e: &dyn std::fmt::Display| unreadable(format!("{topic} at {at}: {e}"));
            match topic {
                topics::COLOUR => {
                    let i = CompressedImage::decode(data).map_err(|e| bad(&e))?;
                    parts.entry(at).or_default().colour = Some(ColourImage {
                        encoding: ColourEncoding::Jpeg,
                        width: 0,
                        height: 0,
                        data: i.data,
                    });
                }
                topics::COLOUR_RAW => {
                    let i = RawImage::decode(data).map_err(|e| bad(&e))?;
                    parts.entry(at).or_default().colour = Some(ColourImage {
                        encoding: ColourEncoding::Rgb8,
                        width: u16::try_from(i.width).unwrap_or(0),
                        height: u16::try_from(i.height).unwrap_or(0),
                        data: i.data,
                    });
                }
                topics::GPS_LABELS => {
                    parts.entry(at).or_default().label =
                        Some(serde_json::from_slice(&data).map_err(|e| bad(&e))?);
                }
                topics::SEGMENT_OUTLINE => {
                    let a = ImageAnnotations::decode(data).map_err(|e| bad(&e))?;
                    parts.entry(at).or_default().outlines = a
                        .points
                        .iter()
                        .map(|p| p.points.iter().map(|q| [q.x as f32, q.y as f32]).collect())
                        .collect();
                }
                t if t == camera_topic => {
                    if let Ok(Message::CameraInfo(c)) = decode(data) {
                        preview.camera = Some(c);
                    }
                }
                _ => {}
            }
            Ok(())
        };
        for_each_record(&chunk, take, |at| unreadable(format!("a record cut short at {at}")))?;
    }
    let (w, h) = preview.camera.as_ref().map_or((0, 0), |c| (c.colour.width, c.colour.height));
    let point = |v: &serde_json::Value, k: &str| -> Option<[f64; 3]> {
        let a = v.get(k)?.as_array()?;
        Some([a.first()?.as_f64()?, a.get(1)?.as_f64()?, a.get(2)?.as_f64()?])
    };
    for (at, p) in parts {
        let Some(mut colour) = p.colour else { continue };
        if colour.encoding == ColourEncoding::Jpeg {
            (colour.width, colour.height) = (w, h);
        }
        let label = p.label.unwrap_or(serde_json::Value::Null);
        preview.frames.push(PreviewFrame {
            host_ns: at as i64,
            frame_number: label.get("frame_number").and_then(serde_json::Value::as_u64),
            colour,
            q1: point(&label, "q1"),
            q2: point(&label, "q2"),
            p: point(&label, "p"),
            outlines: p.outlines,
            contact: FrameContact::of(&label),
        });
    }
    Ok(preview)
}
