//! One take as an MCAP file: Foxglove channels (protobuf, Foxglove's own schemas) to view
//! it as it is, and every raw protocol message on its own channel to relabel it later.
//!
//! Written as `<id>.mcap.part`, chunked (zstd, CRCs, message indexes), every message in
//! log-time order (each held for [`HOLD`] first), a chunk closed after each frame, and the
//! file synced to the disk at least every `flush_every` less the hold, so a crash (of the
//! process or the machine) loses at most `flush_every`; renamed to `<id>.mcap` when
//! finished.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use foxglove::schemas::{
    CameraCalibration, Color, CompressedImage, FrameTransform, FrameTransforms, LinePrimitive,
    Point3, Pose, PosesInFrame, Quaternion, RawImage, SceneEntity, SceneUpdate, SpherePrimitive,
    Timestamp, Vector3,
};
use serde::Serialize;
use vrgps_geometry::unity;
use vrgps_protocol::{
    AxisPoint, CameraInfo, ColourEncoding, Hand, Hands, HeadsetPose, INDEX_TIP, Message,
    MessageType, PointAction, RgbdFrame, THUMB_TIP, VirtualPoint, encode,
};

use crate::StorageError;
use crate::hash::BackgroundHash;

/// What the raw protocol channels' messages are, in each channel's metadata (`spec`): each
/// is one protocol frame, self-describing (its header names its type and version), so the
/// channels have no schema record (schema id 0, as the MCAP spec allows; an empty schema
/// record is what `mcap doctor` warns of).
pub const RAW_SCHEMA: &str = "vrgps.protocol.Frame (docs/protocol.md)";
/// Message encoding of the raw channels.
pub const RAW_ENCODING: &str = "vrgps-frame";
/// Topic prefix of the raw channels: `/vrgps/raw/<message>`.
pub const RAW_PREFIX: &str = "/vrgps/raw/";

/// Schema of the raw `rgbd_frame` channel: every field of the protocol's `RgbdFrame` but the
/// pixel blobs, as JSON. The pixels are the `/camera/colour` (or `/camera/colour_raw`) and
/// `/camera/depth` messages with the same log time, byte for byte, so the protocol frame
/// can be rebuilt exactly while the images are stored once.
pub const FRAME_INDEX_SCHEMA: &str = "vrgps.RgbdFrameIndex";

const FRAME_INDEX_JSON_SCHEMA: &str = r#"{"type":"object","properties":{
"host_ns":{"type":"integer"},"sensor_timestamp_us":{"type":"number"},
"colour_frame_number":{"type":"integer"},"depth_frame_number":{"type":"integer"},
"colour":{"type":"object","properties":{"encoding":{"type":"string"},"width":{"type":"integer"},"height":{"type":"integer"},"bytes":{"type":"integer"}}},
"depth":{"type":"object","properties":{"encoding":{"type":"string"},"width":{"type":"integer"},"height":{"type":"integer"},"aligned_to_colour":{"type":"boolean"},"bytes":{"type":"integer"}}}}}"#;

fn frame_index(f: &RgbdFrame) -> Vec<u8> {
    let colour = match f.colour.encoding {
        ColourEncoding::Rgb8 => "rgb8",
        ColourEncoding::Jpeg => "jpeg",
    };
    serde_json::to_vec(&serde_json::json!({
        "host_ns": f.host_ns,
        "sensor_timestamp_us": f.sensor_timestamp_us,
        "colour_frame_number": f.colour_frame_number,
        "depth_frame_number": f.depth_frame_number,
        "colour": {"encoding": colour, "width": f.colour.width, "height": f.colour.height,
                   "bytes": f.colour.data.len()},
        "depth": {"encoding": "z16", "width": f.depth.width, "height": f.depth.height,
                  "aligned_to_colour": f.depth.aligned_to_colour, "bytes": f.depth.data.len()},
    }))
    .unwrap_or_default()
}

/// Chunks are closed at about this size (and at least every `flush_every`): Foxglove reads
/// chunks of up to 4 MB well. A frame bigger than this gets a chunk of its own.
pub(crate) const CHUNK_BYTES: usize = 4 << 20;

/// Foxglove topics.
pub mod topics {
    /// Colour image (`foxglove.CompressedImage` for JPEG, `foxglove.RawImage` for rgb8).
    pub const COLOUR: &str = "/camera/colour";
    /// Depth image, `foxglove.RawImage` `16UC1` (millimetres unless the depth scale says).
    pub const DEPTH: &str = "/camera/depth";
    /// `foxglove.CameraCalibration` of the colour camera.
    pub const CALIBRATION: &str = "/camera/calibration";
    /// `foxglove.FrameTransforms`: world → headset per pose, and headset → camera.
    pub const TF: &str = "/tf";
    /// `foxglove.PosesInFrame`: the 26 joints of the left hand, world frame.
    pub const LEFT_HAND: &str = "/hands/left";
    /// Same, right hand.
    pub const RIGHT_HAND: &str = "/hands/right";
    /// `foxglove.SceneUpdate`: q1, q2 (red) and p (green), world frame.
    pub const GPS_POINTS: &str = "/gps/points";
    /// Colour as `foxglove.RawImage` `rgb8` (one channel has one schema).
    pub const COLOUR_RAW: &str = "/camera/colour_raw";
    /// The GPS labels of each frame (JSON, schema `vrgps.GpsLabel`), written after the take.
    pub const GPS_LABELS: &str = "/gps/labels";
    /// `foxglove.SceneUpdate` of each frame's labels, camera frame: q1, q2, the axis and p.
    pub const GPS_LABEL_SCENE: &str = "/gps/labels/scene";
    /// `foxglove.CompressedImage` (1-bit PNG): the object mask of each frame, 255 inside.
    pub const SEGMENT_MASK: &str = "/segment/mask";
    /// `foxglove.ImageAnnotations`: the mask's outlines, drawn over the colour image.
    pub const SEGMENT_OUTLINE: &str = "/segment/outline";
    /// `foxglove.PointCloud`: the object's points, camera frame.
    pub const SEGMENT_POINTS: &str = "/segment/points";
    /// Per-frame segmentation facts (JSON, schema `vrgps.Segmentation`).
    pub const SEGMENT_INFO: &str = "/segment/info";
}

/// Frame ids.
pub mod frames {
    /// The headset's tracking space, right-handed (converted from Unity's).
    pub const WORLD: &str = "world";
    /// The headset.
    pub const HEADSET: &str = "headset";
    /// The colour camera (librealsense convention: +x right, +y down, +z forward).
    pub const CAMERA: &str = "camera";
}

/// What is known about an episode when it opens.
#[derive(Debug, Clone, Serialize)]
pub struct EpisodeFacts {
    /// Episode id, also the file stem.
    pub episode_id: String,
    /// Rig id.
    pub rig: String,
    /// Take number on the rig.
    pub take: u32,
    /// Object id.
    pub object_id: String,
    /// Part class name (`lid`, `drawer`, …).
    pub part_class: String,
    /// View index.
    pub view_index: u16,
    /// Annotator (the headset's device id until users exist).
    pub annotator: String,
    /// Camera serial, if known.
    pub camera_serial: String,
    /// Headset device id, if known.
    pub headset_device: String,
    /// Host clock, nanoseconds, when it opened.
    pub started_host_ns: i64,
    /// Calibration id, if any.
    pub calibration_id: String,
}

/// What a finished (or recovered) episode file holds.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct EpisodeStats {
    /// RGB-D frames.
    pub frames: u64,
    /// All raw protocol messages.
    pub messages: u64,
    /// First and last log time, host nanoseconds.
    pub first_ns: Option<i64>,
    /// Last log time.
    pub last_ns: Option<i64>,
}

impl EpisodeStats {
    /// Counts one message on `topic` logged at `log_ns`: raw protocol channels count as
    /// messages, the raw `rgbd_frame` channel as frames too; Foxglove views do not count.
    pub fn count(&mut self, topic: &str, log_ns: i64) {
        let Some(kind) = topic.strip_prefix(RAW_PREFIX) else { return };
        self.add(kind == MessageType::RgbdFrame.name(), log_ns);
    }

    /// Counts one raw protocol message logged at `log_ns` (a frame if `is_frame`).
    fn add(&mut self, is_frame: bool, log_ns: i64) {
        self.messages += 1;
        self.frames += u64::from(is_frame);
        self.first_ns = Some(self.first_ns.map_or(log_ns, |t| t.min(log_ns)));
        self.last_ns = Some(self.last_ns.map_or(log_ns, |t| t.max(log_ns)));
    }
}

/// A finished file.
#[derive(Debug, Clone)]
pub struct Finished {
    /// Where it is now.
    pub path: PathBuf,
    /// Bytes.
    pub size_bytes: u64,
    /// SHA-256, hex.
    pub sha256: String,
    /// Counts.
    pub stats: EpisodeStats,
}

struct Channels {
    raw: BTreeMap<MessageType, u16>,
    colour_jpeg: u16,
    colour_raw: u16,
    depth: u16,
    calibration: u16,
    tf: u16,
    left: u16,
    right: u16,
    points: u16,
}

/// Bytes a record adds to a chunk beside its data (about): its opcode, length and header,
/// and its message index entry.
const RECORD_OVERHEAD: usize = 64;

/// Bytes gathered before a write to the file.
const WRITE_BUFFER: usize = 64 << 10;

/// The MCAP writer settings of every episode file, written or recovered: zstd level 1 (or
/// none), and a chunk limit far above [`CHUNK_BYTES`] so that the writer closes chunks itself.
pub(crate) fn mcap_options(zstd: bool) -> mcap::WriteOptions {
    mcap::WriteOptions::new()
        .compression(zstd.then_some(mcap::Compression::Zstd))
        .compression_level(1)
        .chunk_size(Some(4 * CHUNK_BYTES as u64))
        .profile("")
        .library(format!("vrgps {}", env!("CARGO_PKG_VERSION")))
}

/// How an episode is written.
#[derive(Debug, Clone, Copy)]
pub struct WriterOptions {
    /// Close a chunk at least this often.
    pub flush_every: Duration,
    /// The interacting hand is the right one (p is its thumb–index midpoint).
    pub interacting_right: bool,
    /// Compress chunks with zstd (level 1); off trades disk for CPU.
    pub zstd: bool,
    /// The calibration, when known: each `/tf` message then also holds headset → camera,
    /// so the frame tree reaches the images.
    pub camera_from_headset: Option<vrgps_geometry::Iso3>,
    /// Close a chunk before it would grow past this many bytes (a larger message gets a
    /// chunk of its own); [`CHUNK_BYTES`] unless a test wants many small chunks.
    pub chunk_bytes: usize,
}

impl WriterOptions {
    /// Chunks of at most [`CHUNK_BYTES`], closed at least every `flush_every`.
    pub fn new(flush_every: Duration, interacting_right: bool, zstd: bool) -> Self {
        WriterOptions {
            flush_every,
            interacting_right,
            zstd,
            camera_from_headset: None,
            chunk_bytes: CHUNK_BYTES,
        }
    }
}

/// An open episode.
pub struct EpisodeWriter {
    writer: mcap::Writer<BufWriter<File>>,
    part_path: PathBuf,
    final_path: PathBuf,
    channels: Channels,
    sequence: u32,
    last_flush: Instant,
    /// Bytes (about) in the open chunk.
    chunk_bytes: usize,
    /// The chunk limit.
    chunk_limit: usize,
    stats: EpisodeStats,
    q1: Option<[f32; 3]>,
    q2: Option<[f32; 3]>,
    interacting_right: bool,
    /// SHA-256 of the file, computed on another thread as chunks are closed.
    hash: BackgroundHash,
    /// The file again, to sync it and read its length.
    sync: File,
    /// The camera's pose in the headset frame, for `/tf`.
    headset_from_camera: Option<vrgps_geometry::Iso3>,
    /// The publish time of the records being written, when it is not their log time
    /// ([`write_context`](Self::write_context)).
    publish_ns: Option<i64>,
    /// The records of the message being written.
    group: Vec<HeldRecord>,
    /// Messages held to be written in log-time order, by log time and arrival.
    held: BTreeMap<(u64, u64), Held>,
    /// Messages written so far (the tie-break of `held`).
    arrivals: u64,
    /// The latest arrival time seen, host ns.
    latest_arrival_ns: i64,
    /// How long a message is held, host ns.
    hold_ns: i64,
    /// How often the file is synced: `flush_every` less the hold.
    sync_every: Duration,
}

/// How long the writer holds a message before writing it, so that a frame (logged at
/// mid-exposure, arriving 15–50 ms later) goes before the poses logged after it: every
/// message is then written in log-time order, and the labelling rewrite can copy the
/// chunks whole ([`crate::splice`]). A frame later than this is written when it arrives,
/// out of order, and that take's rewrite re-sorts every message instead. Never more than
/// half of `flush_every`: what a crash can lose stays within `flush_every`.
pub(crate) const HOLD: Duration = Duration::from_millis(150);

/// One record of a held message.
struct HeldRecord {
    channel: u16,
    log_ns: u64,
    publish_ns: u64,
    data: Vec<u8>,
}

/// One message's records, held.
struct Held {
    records: Vec<HeldRecord>,
    /// Bytes they add to a chunk (about).
    size: usize,
    /// They are a frame's: the chunk is closed after them, so that a chunk ends at a frame
    /// time (where the labelling rewrite puts that frame's labels).
    is_frame: bool,
}

/// q1 and q2 (red, joined by the axis line) and p (green) in `frame_id`, metres.
pub(crate) fn gps_scene(
    t: i64,
    frame_id: &str,
    q1: Option<[f64; 3]>,
    q2: Option<[f64; 3]>,
    p: Option<[f64; 3]>,
) -> SceneUpdate {
    let vector = |v: [f64; 3]| Vector3 { x: v[0], y: v[1], z: v[2] };
    let sphere = |at: [f64; 3], (r, g, b): (f64, f64, f64)| SpherePrimitive {
        pose: Some(Pose {
            position: Some(vector(at)),
            orientation: Some(Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 }),
        }),
        size: Some(Vector3 { x: 0.02, y: 0.02, z: 0.02 }),
        color: Some(Color { r, g, b, a: 1.0 }),
    };
    let red = (0.9, 0.1, 0.1);
    let spheres = [
        q1.map(|q| sphere(q, red)),
        q2.map(|q| sphere(q, red)),
        p.map(|p| sphere(p, (0.1, 0.8, 0.2))),
    ]
    .into_iter()
    .flatten()
    .collect();
    let lines = match (q1, q2) {
        (Some(a), Some(b)) => vec![LinePrimitive {
            r#type: 0, // line strip
            pose: Some(Pose {
                position: Some(Vector3 { x: 0.0, y: 0.0, z: 0.0 }),
                orientation: Some(Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 }),
            }),
            thickness: 0.005,
            scale_invariant: false,
            points: vec![
                Point3 { x: a[0], y: a[1], z: a[2] },
                Point3 { x: b[0], y: b[1], z: b[2] },
            ],
            color: Some(Color { r: red.0, g: red.1, b: red.2, a: 1.0 }),
            colors: Vec::new(),
            indices: Vec::new(),
        }],
        _ => Vec::new(),
    };
    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![SceneEntity {
            timestamp: stamp(t),
            frame_id: frame_id.into(),
            id: "gps".into(),
            frame_locked: false,
            spheres,
            lines,
            ..SceneEntity::default()
        }],
    }
}

pub(crate) fn stamp(host_ns: i64) -> Option<Timestamp> {
    let ns = host_ns.max(0) as u64;
    Some(Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32))
}

fn add_foxglove<T: foxglove::Encode>(
    w: &mut mcap::Writer<BufWriter<File>>,
    topic: &str,
    path: &Path,
) -> Result<u16, StorageError> {
    let schema = T::get_schema().ok_or_else(|| StorageError::Mcap {
        path: path.display().to_string(),
        reason: format!("no schema for {topic}"),
    })?;
    let schema_id = w
        .add_schema(&schema.name, &schema.encoding, &schema.data)
        .map_err(StorageError::mcap(path))?;
    w.add_channel(schema_id, topic, &T::get_message_encoding(), &BTreeMap::new())
        .map_err(StorageError::mcap(path))
}

impl EpisodeWriter {
    /// Creates `<dir>/<episode_id>.mcap.part` with the metadata record and attachments
    /// (`config.json`, the effective configuration, and `calibration.json` when there is one).
    pub fn create(
        dir: &Path,
        facts: &EpisodeFacts,
        config_json: &str,
        calibration_json: Option<&str>,
        options: &WriterOptions,
    ) -> Result<Self, StorageError> {
        let WriterOptions {
            flush_every,
            interacting_right,
            zstd,
            camera_from_headset,
            chunk_bytes,
        } = *options;
        std::fs::create_dir_all(dir).map_err(StorageError::io(dir))?;
        let final_path = dir.join(format!("{}.mcap", facts.episode_id));
        let part_path = dir.join(format!("{}.mcap.part", facts.episode_id));
        let file = File::create(&part_path).map_err(StorageError::io(&part_path))?;
        let sync = file.try_clone().map_err(StorageError::io(&part_path))?;
        let p = part_path.as_path();
        let hash = BackgroundHash::start(p)?;
        let mut writer = mcap_options(zstd)
            // Small records are gathered; images (larger than this) go straight to the file,
            // without a copy through the buffer.
            .create(BufWriter::with_capacity(WRITE_BUFFER, file))
            .map_err(StorageError::mcap(p))?;
        let frame_index_schema = writer
            .add_schema(FRAME_INDEX_SCHEMA, "jsonschema", FRAME_INDEX_JSON_SCHEMA.as_bytes())
            .map_err(StorageError::mcap(p))?;
        let mut raw = BTreeMap::new();
        for kind in MessageType::ALL {
            let topic = format!("{RAW_PREFIX}{}", kind.name());
            let (schema, encoding, metadata) = if kind == MessageType::RgbdFrame {
                (frame_index_schema, "json", BTreeMap::new())
            } else {
                (0, RAW_ENCODING, BTreeMap::from([("spec".to_owned(), RAW_SCHEMA.to_owned())]))
            };
            let id = writer
                .add_channel(schema, &topic, encoding, &metadata)
                .map_err(StorageError::mcap(p))?;
            raw.insert(kind, id);
        }
        let channels = Channels {
            raw,
            colour_jpeg: add_foxglove::<CompressedImage>(&mut writer, topics::COLOUR, p)?,
            colour_raw: add_foxglove::<RawImage>(&mut writer, topics::COLOUR_RAW, p)?,
            depth: add_foxglove::<RawImage>(&mut writer, topics::DEPTH, p)?,
            calibration: add_foxglove::<CameraCalibration>(&mut writer, topics::CALIBRATION, p)?,
            tf: add_foxglove::<FrameTransforms>(&mut writer, topics::TF, p)?,
            left: add_foxglove::<PosesInFrame>(&mut writer, topics::LEFT_HAND, p)?,
            right: add_foxglove::<PosesInFrame>(&mut writer, topics::RIGHT_HAND, p)?,
            points: add_foxglove::<SceneUpdate>(&mut writer, topics::GPS_POINTS, p)?,
        };
        let mut metadata = BTreeMap::new();
        let facts_json = serde_json::to_value(facts).unwrap_or_default();
        if let Some(map) = facts_json.as_object() {
            for (k, v) in map {
                let text = v.as_str().map_or_else(|| v.to_string(), str::to_owned);
                metadata.insert(k.clone(), text);
            }
        }
        metadata.insert(
            "interacting_hand".into(),
            if interacting_right { "right" } else { "left" }.into(),
        );
        metadata.insert("software_version".into(), env!("CARGO_PKG_VERSION").into());
        metadata.insert("protocol_version".into(), vrgps_protocol::PROTOCOL_VERSION.to_string());
        metadata.insert(
            "frame_conventions".into(),
            "world: the headset's tracking space made right-handed by flipping Unity's y \
             (geometry::unity); camera: librealsense (+x right, +y down, +z forward), metres; \
             raw channels keep the protocol's Unity coordinates"
                .into(),
        );
        writer
            .write_metadata(&mcap::records::Metadata { name: "vrgps.episode".into(), metadata })
            .map_err(StorageError::mcap(p))?;
        let now = facts.started_host_ns.max(0) as u64;
        let attach = |name: &str, media: &str, data: &[u8]| mcap::Attachment {
            log_time: now,
            create_time: now,
            name: name.into(),
            media_type: media.into(),
            data: std::borrow::Cow::Owned(data.to_vec()),
        };
        writer
            .attach(&attach("config.json", "application/json", config_json.as_bytes()))
            .map_err(StorageError::mcap(p))?;
        if let Some(c) = calibration_json {
            writer
                .attach(&attach("calibration.json", "application/json", c.as_bytes()))
                .map_err(StorageError::mcap(p))?;
        }
        let hold = HOLD.min(flush_every / 2);
        Ok(EpisodeWriter {
            writer,
            part_path,
            final_path,
            channels,
            sequence: 0,
            last_flush: Instant::now(),
            chunk_bytes: 0,
            chunk_limit: chunk_bytes.min(CHUNK_BYTES),
            stats: EpisodeStats::default(),
            q1: None,
            q2: None,
            interacting_right,
            hash,
            sync,
            headset_from_camera: camera_from_headset.map(|c| c.inverse()),
            publish_ns: None,
            group: Vec::new(),
            held: BTreeMap::new(),
            arrivals: 0,
            latest_arrival_ns: i64::MIN,
            hold_ns: hold.as_nanos() as i64,
            sync_every: flush_every - hold,
        })
    }

    /// Counts so far.
    pub fn stats(&self) -> &EpisodeStats {
        &self.stats
    }

    /// Adds a record to the message being written.
    fn put(&mut self, channel: u16, log_ns: i64, data: Vec<u8>) {
        let t = log_ns.max(0) as u64;
        let publish_ns = self.publish_ns.map_or(t, |p| p.max(0) as u64);
        self.group.push(HeldRecord { channel, log_ns: t, publish_ns, data });
    }

    fn put_foxglove(
        &mut self,
        channel_id: u16,
        log_ns: i64,
        m: &impl foxglove::Encode,
    ) -> Result<(), StorageError> {
        let mut buf = Vec::with_capacity(m.encoded_len().unwrap_or(0));
        m.encode(&mut buf).map_err(|e| StorageError::Mcap {
            path: self.part_path.display().to_string(),
            reason: e.to_string(),
        })?;
        self.put(channel_id, log_ns, buf);
        Ok(())
    }

    /// Writes one message received at `host_ns` (its raw frame, and its Foxglove views).
    pub fn write(&mut self, host_ns: i64, message: &Message) -> Result<(), StorageError> {
        let log_ns = match message {
            Message::RgbdFrame(f) => f.host_ns,
            _ => host_ns,
        };
        // An RgbdFrame's pixels go once, into the Foxglove image channels (bit for bit);
        // its raw channel holds the rest of it (see `FRAME_INDEX_SCHEMA`).
        let frame = match message {
            Message::RgbdFrame(f) => frame_index(f),
            _ => encode(message).map_err(|e| StorageError::Mcap {
                path: self.part_path.display().to_string(),
                reason: format!("re-encoding a {}: {e}", message.message_type().name()),
            })?,
        };
        // The views first, the raw message last: a frame's index never lacks its images.
        self.group.clear();
        match message {
            Message::RgbdFrame(f) => self.write_rgbd(f)?,
            Message::CameraInfo(info) => self.write_calibration(log_ns, info)?,
            Message::HeadsetPose(pose) => self.write_pose(log_ns, pose)?,
            Message::Hands(hands) => self.write_hands(log_ns, hands)?,
            Message::VirtualPoint(point) => self.place(point),
            _ => {}
        }
        let raw = self.channels.raw[&message.message_type()];
        self.put(raw, log_ns, frame);
        let is_frame = matches!(message, Message::RgbdFrame(_));
        self.stats.add(is_frame, log_ns);
        let records = std::mem::take(&mut self.group);
        let size = records.iter().map(|r| r.data.len() + RECORD_OVERHEAD).sum();
        self.arrivals += 1;
        self.held.insert((log_ns.max(0) as u64, self.arrivals), Held { records, size, is_frame });
        self.latest_arrival_ns = self.latest_arrival_ns.max(host_ns);
        self.release(self.latest_arrival_ns.saturating_sub(self.hold_ns))?;
        if self.last_flush.elapsed() >= self.sync_every {
            self.flush()?;
        }
        Ok(())
    }

    /// Writes the held messages logged up to `upto_ns`, oldest first.
    fn release(&mut self, upto_ns: i64) -> Result<(), StorageError> {
        while let Some(entry) = self.held.first_entry() {
            if entry.key().0 as i64 > upto_ns {
                break;
            }
            let held = entry.remove();
            // All records of one message go into one chunk, so a torn file never holds
            // half a frame: close the chunk first if they would overflow it (mcap's own
            // limit is set far above `CHUNK_BYTES`, so it never splits one).
            if self.chunk_bytes > 0 && self.chunk_bytes + held.size > self.chunk_limit {
                self.close_chunk()?;
            }
            self.chunk_bytes += held.size;
            for r in held.records {
                self.sequence += 1;
                let header = mcap::records::MessageHeader {
                    channel_id: r.channel,
                    sequence: self.sequence,
                    log_time: r.log_ns,
                    publish_time: r.publish_ns,
                };
                self.writer
                    .write_to_known_channel(&header, &r.data)
                    .map_err(StorageError::mcap(&self.part_path))?;
            }
            if held.is_frame {
                self.close_chunk()?;
            }
        }
        Ok(())
    }

    /// Writes a message from before the take that the take needs (an axis placement, the
    /// `Hello`, the `CameraInfo`, clock exchanges) at `log_ns`, the start of the take's
    /// timeline, with the time it was received, `received_ns`, as its records' publish
    /// time. Its payload keeps every time of its own.
    pub fn write_context(
        &mut self,
        log_ns: i64,
        received_ns: i64,
        message: &Message,
    ) -> Result<(), StorageError> {
        self.publish_ns = Some(received_ns);
        let result = self.write(log_ns, message);
        self.publish_ns = None;
        result
    }

    /// Closes the current chunk and syncs the file to the disk: everything so far but the
    /// messages still held ([`HOLD`]) survives a crash of this process or of the machine.
    pub fn flush(&mut self) -> Result<(), StorageError> {
        self.close_chunk()?;
        self.sync.sync_data().map_err(StorageError::io(&self.part_path))?;
        self.last_flush = Instant::now();
        Ok(())
    }

    /// Closes the current chunk (it then survives a crash of this process; the periodic
    /// [`flush`](Self::flush) also syncs it to the disk).
    fn close_chunk(&mut self) -> Result<(), StorageError> {
        self.writer.flush().map_err(StorageError::mcap(&self.part_path))?;
        // The closed chunk, its indexes and everything before are final now.
        let len = self.sync.metadata().map_err(StorageError::io(&self.part_path))?.len();
        self.hash.final_up_to(len);
        self.chunk_bytes = 0;
        Ok(())
    }

    fn write_rgbd(&mut self, f: &RgbdFrame) -> Result<(), StorageError> {
        let t = f.host_ns;
        match f.colour.encoding {
            ColourEncoding::Jpeg => {
                let m = CompressedImage {
                    timestamp: stamp(t),
                    frame_id: frames::CAMERA.into(),
                    data: f.colour.data.clone(),
                    format: "jpeg".into(),
                };
                self.put_foxglove(self.channels.colour_jpeg, t, &m)?;
            }
            ColourEncoding::Rgb8 => {
                let m = RawImage {
                    timestamp: stamp(t),
                    frame_id: frames::CAMERA.into(),
                    width: u32::from(f.colour.width),
                    height: u32::from(f.colour.height),
                    encoding: "rgb8".into(),
                    step: u32::from(f.colour.width) * 3,
                    data: f.colour.data.clone(),
                };
                self.put_foxglove(self.channels.colour_raw, t, &m)?;
            }
        }
        let m = RawImage {
            timestamp: stamp(t),
            frame_id: frames::CAMERA.into(),
            width: u32::from(f.depth.width),
            height: u32::from(f.depth.height),
            encoding: "16UC1".into(),
            step: u32::from(f.depth.width) * 2,
            data: f.depth.data.clone(),
        };
        self.put_foxglove(self.channels.depth, t, &m)
    }

    fn write_calibration(&mut self, t: i64, info: &CameraInfo) -> Result<(), StorageError> {
        let c = &info.colour;
        let (fx, fy, cx, cy) = (f64::from(c.fx), f64::from(c.fy), f64::from(c.cx), f64::from(c.cy));
        let m = CameraCalibration {
            timestamp: stamp(t),
            frame_id: frames::CAMERA.into(),
            width: u32::from(c.width),
            height: u32::from(c.height),
            distortion_model: "plumb_bob".into(),
            d: c.coeffs.iter().map(|v| f64::from(*v)).collect(),
            k: vec![fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
            r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: vec![fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
        };
        self.put_foxglove(self.channels.calibration, t, &m)
    }

    fn write_pose(&mut self, t: i64, pose: &HeadsetPose) -> Result<(), StorageError> {
        let Some(world_from_headset) = unity::pose_from_unity(pose.position, pose.rotation) else {
            return Ok(());
        };
        let tr = world_from_headset.translation.vector;
        let q = world_from_headset.rotation;
        let mut transforms = vec![FrameTransform {
            timestamp: stamp(t),
            parent_frame_id: frames::WORLD.into(),
            child_frame_id: frames::HEADSET.into(),
            translation: Some(Vector3 { x: tr.x, y: tr.y, z: tr.z }),
            rotation: Some(Quaternion { x: q.i, y: q.j, z: q.k, w: q.w }),
        }];
        if let Some(headset_from_camera) = self.headset_from_camera {
            let tr = headset_from_camera.translation.vector;
            let q = headset_from_camera.rotation;
            transforms.push(FrameTransform {
                timestamp: stamp(t),
                parent_frame_id: frames::HEADSET.into(),
                child_frame_id: frames::CAMERA.into(),
                translation: Some(Vector3 { x: tr.x, y: tr.y, z: tr.z }),
                rotation: Some(Quaternion { x: q.i, y: q.j, z: q.k, w: q.w }),
            });
        }
        let m = FrameTransforms { transforms };
        self.put_foxglove(self.channels.tf, t, &m)
    }

    fn write_hands(&mut self, t: i64, hands: &Hands) -> Result<(), StorageError> {
        let poses = |hand: &Hand| -> Vec<Pose> {
            if !hand.tracked {
                return Vec::new();
            }
            hand.joints
                .iter()
                .filter_map(|j| unity::pose_from_unity(j.position, j.rotation))
                .map(|p| {
                    let (v, q) = (p.translation.vector, p.rotation);
                    Pose {
                        position: Some(Vector3 { x: v.x, y: v.y, z: v.z }),
                        orientation: Some(Quaternion { x: q.i, y: q.j, z: q.k, w: q.w }),
                    }
                })
                .collect()
        };
        for (channel, hand) in
            [(self.channels.left, &hands.left), (self.channels.right, &hands.right)]
        {
            let m = PosesInFrame {
                timestamp: stamp(t),
                frame_id: frames::WORLD.into(),
                poses: poses(hand),
            };
            self.put_foxglove(channel, t, &m)?;
        }
        // p: the midpoint of the interacting hand's thumb and index tips.
        let hand = if self.interacting_right { &hands.right } else { &hands.left };
        let p = hand.tracked.then(|| {
            let (a, b) = (hand.joints[THUMB_TIP].position, hand.joints[INDEX_TIP].position);
            [(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0, (a[2] + b[2]) / 2.0]
        });
        self.write_points(t, p)
    }

    fn place(&mut self, point: &VirtualPoint) {
        let value = (point.action != PointAction::Removed).then_some(point.position);
        match point.point {
            AxisPoint::Q1 => self.q1 = value,
            AxisPoint::Q2 => self.q2 = value,
        }
    }

    fn write_points(&mut self, t: i64, p: Option<[f32; 3]>) -> Result<(), StorageError> {
        let world = |q: [f32; 3]| {
            let v = unity::position_from_unity(q);
            [v.x, v.y, v.z]
        };
        let m = gps_scene(t, frames::WORLD, self.q1.map(world), self.q2.map(world), p.map(world));
        self.put_foxglove(self.channels.points, t, &m)
    }

    /// Writes the summary, syncs, renames `.part` to `.mcap`, and hashes the result.
    pub fn finish(mut self) -> Result<Finished, StorageError> {
        self.release(i64::MAX)?;
        self.writer.finish().map_err(StorageError::mcap(&self.part_path))?;
        let file = self.writer.into_inner().into_inner().map_err(|e| StorageError::Io {
            path: self.part_path.display().to_string(),
            source: e.into_error(),
        })?;
        file.sync_all().map_err(StorageError::io(&self.part_path))?;
        let len = file.metadata().map_err(StorageError::io(&self.part_path))?.len();
        drop(file);
        std::fs::rename(&self.part_path, &self.final_path)
            .map_err(StorageError::io(&self.final_path))?;
        let (size_bytes, sha256) = self.hash.finish(len, &self.final_path)?;
        Ok(Finished { path: self.final_path, size_bytes, sha256, stats: self.stats })
    }

    /// Where the file is while it is being written.
    pub fn part_path(&self) -> &Path {
        &self.part_path
    }
}
