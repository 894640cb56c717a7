//! An episode's frames streamed from its file: each RGB-D frame with its labels and its
//! segmentation, in time order, holding only a few seconds of the file at once (the file
//! is read record by record, never whole), for exports of any size.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};

use bytes::Bytes;
use foxglove::schemas::{CompressedImage, RawImage};
use prost::Message as _;
use vrgps_protocol::{CameraInfo, Message, MessageType, RgbdFrame, decode};

use crate::StorageError;
use crate::episode::{RAW_PREFIX, topics};
use crate::read::{FrameParts, rebuild};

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

/// The frames of an episode file, in time order ([`stream_frames`]).
pub struct FrameStream {
    path: PathBuf,
    reader: mcap::io::MessageReader<BufReader<File>>,
    pending: BTreeMap<u64, Pending>,
    ready: std::collections::VecDeque<StoredFrame>,
    camera: Option<CameraInfo>,
    next_index: u64,
    done: bool,
}

/// Streams the frames of the episode at `path`.
pub fn stream_frames(path: &Path) -> Result<FrameStream, StorageError> {
    let file = File::open(path).map_err(StorageError::io(path))?;
    Ok(FrameStream {
        path: path.to_owned(),
        reader: mcap::io::MessageReader::new(BufReader::with_capacity(1 << 20, file)),
        pending: BTreeMap::new(),
        ready: Default::default(),
        camera: None,
        next_index: 0,
        done: false,
    })
}

impl FrameStream {
    /// The camera's description, once its `CameraInfo` has been read (episode files carry
    /// it before their first frame).
    pub fn camera(&self) -> Option<&CameraInfo> {
        self.camera.as_ref()
    }

    fn unreadable(&self, reason: String) -> StorageError {
        StorageError::Unreadable { path: self.path.display().to_string(), reason }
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

    fn take(&mut self, m: mcap::Message<'static>) -> Result<(), StorageError> {
        let channel = std::sync::Arc::clone(&m.channel);
        let (topic, at) = (channel.topic.as_str(), m.log_time);
        let bad = |e: &dyn std::fmt::Display| format!("{topic} at {at}: {e}");
        // The message's own buffer: decoding from `Bytes` slices the image out of it
        // instead of copying (a frame is megabytes).
        let data = Bytes::from(m.data.into_owned());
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
            match self.reader.next() {
                Some(Ok(m)) => {
                    if let Err(e) = self.take(m) {
                        self.done = true;
                        return Some(Err(e));
                    }
                }
                Some(Err(e)) => {
                    self.done = true;
                    return Some(Err(self.unreadable(e.to_string())));
                }
                None => {
                    self.done = true;
                    self.release(None);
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
