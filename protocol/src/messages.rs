//! The protocol's messages as plain data, with units, frames and clocks in every doc comment.
//!
//! Vectors are `[f32; 3]` and quaternions `[f32; 4]` in `[x, y, z, w]` order: no geometry
//! library leaks into the wire types. Byte layouts are in [`crate::codec`] and
//! `docs/protocol.md`.

use bytes::Bytes;
use serde::{Deserialize, Serialize};

/// Number of hand joints in the OpenXR `XR_EXT_hand_tracking` skeleton, in OpenXR order
/// (palm 0, wrist 1, thumb metacarpal 2 … thumb tip 5, index metacarpal 6 … index tip 10,
/// middle tip 15, ring tip 20, little tip 25).
pub const JOINT_COUNT: usize = 26;

/// OpenXR joint index of the thumb tip.
pub const THUMB_TIP: usize = 5;
/// OpenXR joint index of the index finger tip.
pub const INDEX_TIP: usize = 10;

/// Longest string the codec accepts, in UTF-8 bytes.
pub const MAX_STRING_LEN: usize = 1024;

/// A frame's payload type, the `type` field of the frame header.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u16)]
pub enum MessageType {
    /// headset → server: [`Hello`].
    Hello = 0x0001,
    /// headset → server: [`HeadsetPose`].
    HeadsetPose = 0x0002,
    /// headset → server: [`Hands`].
    Hands = 0x0003,
    /// headset → server: [`VirtualPoint`].
    VirtualPoint = 0x0004,
    /// headset → server: [`SessionControl`].
    SessionControl = 0x0005,
    /// headset → server: [`ClockPing`].
    ClockPing = 0x0006,
    /// both ways: [`ClockPong`].
    ClockPong = 0x0007,
    /// headset → server: [`Status`].
    Status = 0x0008,
    /// camera node → server: [`CameraInfo`].
    CameraInfo = 0x0101,
    /// camera node → server: [`RgbdFrame`].
    RgbdFrame = 0x0102,
    /// server → headset: [`Ack`].
    Ack = 0x0201,
    /// server → headset: [`RecordingState`].
    RecordingState = 0x0202,
    /// server → any sender: [`Reject`].
    Reject = 0x0203,
}

impl MessageType {
    /// Every message type, in type-id order.
    pub const ALL: [MessageType; 13] = [
        MessageType::Hello,
        MessageType::HeadsetPose,
        MessageType::Hands,
        MessageType::VirtualPoint,
        MessageType::SessionControl,
        MessageType::ClockPing,
        MessageType::ClockPong,
        MessageType::Status,
        MessageType::CameraInfo,
        MessageType::RgbdFrame,
        MessageType::Ack,
        MessageType::RecordingState,
        MessageType::Reject,
    ];

    /// The type id written in the frame header.
    pub fn id(self) -> u16 {
        self as u16
    }

    /// The message type for a header's type id, if it is one this version knows.
    pub fn from_id(id: u16) -> Option<Self> {
        Self::ALL.into_iter().find(|t| t.id() == id)
    }

    /// A stable `snake_case` name, used in metrics labels, zenoh keys and fixtures.
    pub fn name(self) -> &'static str {
        match self {
            MessageType::Hello => "hello",
            MessageType::HeadsetPose => "headset_pose",
            MessageType::Hands => "hands",
            MessageType::VirtualPoint => "virtual_point",
            MessageType::SessionControl => "session_control",
            MessageType::ClockPing => "clock_ping",
            MessageType::ClockPong => "clock_pong",
            MessageType::Status => "status",
            MessageType::CameraInfo => "camera_info",
            MessageType::RgbdFrame => "rgbd_frame",
            MessageType::Ack => "ack",
            MessageType::RecordingState => "recording_state",
            MessageType::Reject => "reject",
        }
    }
}

/// One protocol message. JSON form (fixtures): `{"type": "<snake_case>", "body": {...}}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", content = "body", rename_all = "snake_case")]
#[allow(clippy::large_enum_variant)]
pub enum Message {
    /// First message of every headset connection.
    Hello(Hello),
    /// Headset pose, sent every rendered frame.
    HeadsetPose(HeadsetPose),
    /// Both hands' skeletons.
    Hands(Hands),
    /// An axis point placed, moved or removed.
    VirtualPoint(VirtualPoint),
    /// An annotator's command.
    SessionControl(SessionControl),
    /// Clock sync request.
    ClockPing(ClockPing),
    /// Clock sync answer, and the completed exchange reported back.
    ClockPong(ClockPong),
    /// Battery and tracking status.
    Status(Status),
    /// Camera description, sent when the camera node starts and every few seconds.
    CameraInfo(CameraInfo),
    /// One RGB-D frame.
    RgbdFrame(RgbdFrame),
    /// Acknowledges a [`SessionControl`].
    Ack(Ack),
    /// The rig's recording state, pushed to the headset.
    RecordingState(RecordingState),
    /// A message the server refused, with a reason a person can read.
    Reject(Reject),
}

impl Message {
    /// This message's header type.
    pub fn message_type(&self) -> MessageType {
        match self {
            Message::Hello(_) => MessageType::Hello,
            Message::HeadsetPose(_) => MessageType::HeadsetPose,
            Message::Hands(_) => MessageType::Hands,
            Message::VirtualPoint(_) => MessageType::VirtualPoint,
            Message::SessionControl(_) => MessageType::SessionControl,
            Message::ClockPing(_) => MessageType::ClockPing,
            Message::ClockPong(_) => MessageType::ClockPong,
            Message::Status(_) => MessageType::Status,
            Message::CameraInfo(_) => MessageType::CameraInfo,
            Message::RgbdFrame(_) => MessageType::RgbdFrame,
            Message::Ack(_) => MessageType::Ack,
            Message::RecordingState(_) => MessageType::RecordingState,
            Message::Reject(_) => MessageType::Reject,
        }
    }
}

/// How the headset's tracking origin is anchored (Unity `TrackingOriginModeFlags`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u8)]
pub enum TrackingOrigin {
    /// Origin at the headset's position when the app started.
    Device = 0,
    /// Origin on the floor, recentred with the headset.
    Floor = 1,
    /// Origin on the floor of the guardian space; does not shift when the headset is taken off.
    Stage = 2,
}

/// Which hand is used for what.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u8)]
pub enum Handedness {
    /// The left hand.
    Left = 0,
    /// The right hand.
    Right = 1,
}

/// headset → server, first on every connection.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Hello {
    /// The protocol version the headset speaks (must equal the header's).
    pub protocol_version: u16,
    /// A stable id of the headset (Quest serial or install id).
    pub device_id: String,
    /// The headset app's version string.
    pub app_version: String,
    /// Tracking-origin mode of the Unity world frame.
    pub tracking_origin: TrackingOrigin,
    /// The hand that touches the object; the other hand's pinch starts and stops recording.
    pub interacting_hand: Handedness,
}

/// Quality of the headset's 6-DoF tracking.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u8)]
pub enum TrackingState {
    /// No pose; position and rotation are the last known.
    NotTracked = 0,
    /// Orientation only, or degraded position.
    Limited = 1,
    /// Full 6-DoF tracking.
    Tracked = 2,
}

/// headset → server: the headset pose, sent every rendered frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HeadsetPose {
    /// Headset clock, nanoseconds, the time the pose is valid for: for a pose predicted to a
    /// display time (Unity's), that display time, not the time it was read.
    pub headset_ns: i64,
    /// Per-connection sequence number, +1 per pose packet.
    pub seq: u32,
    /// Head position in the Unity world frame, metres.
    pub position: [f32; 3],
    /// Head rotation `[x, y, z, w]` in the Unity world frame (left-handed), unit length.
    pub rotation: [f32; 4],
    /// Tracking quality.
    pub tracking: TrackingState,
    /// The headset believes a take is being recorded; repeated in every packet so the
    /// state survives lost packets.
    pub recording: bool,
}

/// Joint validity bits (OpenXR `XrSpaceLocationFlags`, low four bits).
pub mod joint_flags {
    /// The position is valid.
    pub const POSITION_VALID: u8 = 0x01;
    /// The orientation is valid (then the rotation must be a unit quaternion).
    pub const ORIENTATION_VALID: u8 = 0x02;
    /// The position is actively tracked, not inferred.
    pub const POSITION_TRACKED: u8 = 0x04;
    /// The orientation is actively tracked, not inferred.
    pub const ORIENTATION_TRACKED: u8 = 0x08;
    /// Every defined bit; the others must be zero.
    pub const ALL: u8 = 0x0f;
}

/// One hand joint.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Joint {
    /// Joint position in the Unity world frame, metres.
    pub position: [f32; 3],
    /// Joint rotation `[x, y, z, w]` in the Unity world frame; unit length when
    /// [`joint_flags::ORIENTATION_VALID`] is set, otherwise any finite value.
    pub rotation: [f32; 4],
    /// Joint radius, metres (≥ 0).
    pub radius_m: f32,
    /// [`joint_flags`] bits.
    pub flags: u8,
}

impl Default for Joint {
    fn default() -> Self {
        Joint { position: [0.0; 3], rotation: [0.0, 0.0, 0.0, 1.0], radius_m: 0.0, flags: 0 }
    }
}

/// One hand's skeleton.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Hand {
    /// The hand is tracked this frame; when false the joints carry no information.
    pub tracked: bool,
    /// Tracking confidence in `[0, 1]`.
    pub confidence: f32,
    /// Thumb–index pinch strength in `[0, 1]` as the runtime reports it.
    pub pinch_strength: f32,
    /// The 26 joints in OpenXR order.
    pub joints: [Joint; JOINT_COUNT],
}

impl Default for Hand {
    fn default() -> Self {
        Hand {
            tracked: false,
            confidence: 0.0,
            pinch_strength: 0.0,
            joints: [Joint::default(); JOINT_COUNT],
        }
    }
}

/// headset → server: both hands at one instant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Hands {
    /// Headset clock, nanoseconds, at which the joints are valid.
    pub headset_ns: i64,
    /// Per-connection sequence number, +1 per hands packet.
    pub seq: u32,
    /// The left hand.
    pub left: Hand,
    /// The right hand.
    pub right: Hand,
}

/// Which axis point.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u8)]
pub enum AxisPoint {
    /// The first axis point, q1.
    Q1 = 1,
    /// The second axis point, q2.
    Q2 = 2,
}

/// What happened to a virtual point.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u8)]
pub enum PointAction {
    /// Placed for the first time.
    Placed = 0,
    /// Moved to a new position.
    Moved = 1,
    /// Removed; the position is the last one.
    Removed = 2,
}

/// headset → server: an axis point placed, moved or removed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VirtualPoint {
    /// Headset clock, nanoseconds.
    pub headset_ns: i64,
    /// q1 or q2.
    pub point: AxisPoint,
    /// What happened.
    pub action: PointAction,
    /// Point position in the Unity world frame, metres.
    pub position: [f32; 3],
}

/// The paper's six part classes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u8)]
pub enum PartClass {
    /// A box lid (revolute).
    Lid = 0,
    /// A thin bar on a hinge, like a lamp arm or stapler (revolute).
    LidThin = 1,
    /// A book or laptop cover (revolute).
    LidBook = 2,
    /// A bucket handle about a horizontal axis (revolute).
    Handle = 3,
    /// A cabinet door on a vertical hinge (revolute).
    Door = 4,
    /// A drawer (prismatic).
    Drawer = 5,
}

impl PartClass {
    /// The six classes, in wire-value order.
    pub const ALL: [PartClass; 6] = [
        PartClass::Lid,
        PartClass::LidThin,
        PartClass::LidBook,
        PartClass::Handle,
        PartClass::Door,
        PartClass::Drawer,
    ];

    /// The paper's name for the class (`lid`, `lid-thin`, `lid-book`, `handle`, `door`, `drawer`).
    pub fn name(self) -> &'static str {
        match self {
            PartClass::Lid => "lid",
            PartClass::LidThin => "lid-thin",
            PartClass::LidBook => "lid-book",
            PartClass::Handle => "handle",
            PartClass::Door => "door",
            PartClass::Drawer => "drawer",
        }
    }

    /// Whether the part translates (drawer) rather than rotates.
    pub fn is_prismatic(self) -> bool {
        self == PartClass::Drawer
    }
}

/// An annotator's command.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "command", rename_all = "snake_case")]
pub enum ControlCommand {
    /// Choose the object and the part class of the next takes.
    SelectObject {
        /// The object's id (free text chosen by the annotator or a catalogue).
        object_id: String,
        /// The part class.
        part_class: PartClass,
    },
    /// Choose the view index of the next takes.
    SetView {
        /// View index, from 0.
        view_index: u16,
    },
    /// Start recording (sent on the start pinch).
    StartRecording,
    /// Stop recording (sent on the stop pinch).
    StopRecording,
    /// Throw away the last finished take.
    DiscardLastTake,
}

/// headset → server: a command; answered by [`Ack`] or [`Reject`] with the same `request_id`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionControl {
    /// Headset clock, nanoseconds.
    pub headset_ns: i64,
    /// Chosen by the headset, unique per connection; retries reuse it.
    pub request_id: u32,
    /// The command.
    pub command: ControlCommand,
}

/// headset → server (or zenoh query): start of an NTP-style exchange.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClockPing {
    /// Exchange number chosen by the sender.
    pub seq: u32,
    /// T1: headset clock, nanoseconds, when the ping was sent.
    pub t1_headset_ns: i64,
}

/// The four NTP timestamps of one exchange.
///
/// server → headset with `t4_headset_ns = 0`; the headset fills in T4 on receipt and sends
/// the completed record back, so the server's clock model sees every exchange.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClockPong {
    /// The ping's exchange number.
    pub seq: u32,
    /// T1: headset clock, nanoseconds, ping sent.
    pub t1_headset_ns: i64,
    /// T2: host clock, nanoseconds, ping received.
    pub t2_host_ns: i64,
    /// T3: host clock, nanoseconds, pong sent.
    pub t3_host_ns: i64,
    /// T4: headset clock, nanoseconds, pong received; 0 until the headset fills it in.
    pub t4_headset_ns: i64,
}

/// headset → server: battery and tracking status, every few seconds and on change.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Status {
    /// Headset clock, nanoseconds.
    pub headset_ns: i64,
    /// Battery level in `[0, 1]`, or −1 when unknown.
    pub battery_level: f32,
    /// The headset is charging.
    pub charging: bool,
    /// Tracking is lost right now.
    pub tracking_lost: bool,
    /// Number of recentre (tracking-origin reset) events since the app started; the server
    /// sees an event as an increase, which survives lost packets.
    pub recentre_count: u32,
}

/// Lens distortion model (librealsense `rs2_distortion`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u8)]
pub enum DistortionModel {
    /// No distortion; coefficients are zero.
    None = 0,
    /// Brown–Conrady `[k1, k2, p1, p2, k3]`, applied when projecting.
    BrownConrady = 1,
    /// Inverse Brown–Conrady, applied when deprojecting.
    InverseBrownConrady = 2,
    /// librealsense's modified Brown–Conrady.
    ModifiedBrownConrady = 3,
}

/// Pinhole intrinsics of one stream, pixel (0, 0) the centre of the top-left pixel.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Image width, pixels (> 0).
    pub width: u16,
    /// Image height, pixels (> 0).
    pub height: u16,
    /// Focal length x, pixels (> 0).
    pub fx: f32,
    /// Focal length y, pixels (> 0).
    pub fy: f32,
    /// Principal point x, pixels.
    pub cx: f32,
    /// Principal point y, pixels.
    pub cy: f32,
    /// Distortion model.
    pub model: DistortionModel,
    /// Distortion coefficients `[k1, k2, p1, p2, k3]`.
    pub coeffs: [f32; 5],
}

/// A rigid transform `a_from_b` between two camera streams.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Extrinsics {
    /// Rotation matrix, row-major, orthonormal.
    pub rotation: [f32; 9],
    /// Translation, metres.
    pub translation_m: [f32; 3],
}

/// Where an [`RgbdFrame`]'s `host_ns` came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u8)]
pub enum TimeSource {
    /// Sensor timestamp metadata (mid-exposure), mapped to the host clock.
    SensorMidExposure = 0,
    /// librealsense global time (hardware clock fitted to the host clock).
    GlobalTimestamp = 1,
    /// Host arrival time; 15–50 ms late, only for cameras that give nothing better.
    Arrival = 2,
}

/// camera node → server: the camera, when the node starts and every few seconds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraInfo {
    /// Host clock, nanoseconds, when this description was sent.
    pub host_ns: i64,
    /// Camera serial number.
    pub serial: String,
    /// Camera model, e.g. `Intel RealSense D435`.
    pub model: String,
    /// Firmware version.
    pub firmware: String,
    /// Frame rate, frames per second (> 0).
    pub fps: u16,
    /// Colour stream intrinsics; its width and height are the colour resolution.
    pub colour: Intrinsics,
    /// Depth stream intrinsics (equal to `colour` when depth is aligned to colour).
    pub depth: Intrinsics,
    /// Metres per depth unit (> 0; 0.001 on a D435 by default).
    pub depth_scale_m: f32,
    /// `colour_from_depth`: depth-sensor coordinates to colour-sensor coordinates.
    pub colour_from_depth: Extrinsics,
    /// Where frame timestamps come from.
    pub time_source: TimeSource,
}

/// Colour image encoding.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u8)]
pub enum ColourEncoding {
    /// Packed 8-bit RGB, row-major, `width * height * 3` bytes.
    Rgb8 = 1,
    /// A baseline JPEG file.
    Jpeg = 2,
}

/// Depth image encoding.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u8)]
pub enum DepthEncoding {
    /// Unsigned 16-bit little-endian depth units, row-major, `width * height * 2` bytes;
    /// 0 means no depth.
    Z16 = 1,
}

/// A colour image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ColourImage {
    /// Encoding.
    pub encoding: ColourEncoding,
    /// Width, pixels.
    pub width: u16,
    /// Height, pixels.
    pub height: u16,
    /// Encoded pixels (base64 in JSON).
    #[serde(with = "base64_bytes")]
    pub data: Bytes,
}

/// A depth image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DepthImage {
    /// Encoding.
    pub encoding: DepthEncoding,
    /// Width, pixels.
    pub width: u16,
    /// Height, pixels.
    pub height: u16,
    /// Depth is aligned to the colour image (same size, colour intrinsics).
    pub aligned_to_colour: bool,
    /// Encoded depth (base64 in JSON).
    #[serde(with = "base64_bytes")]
    pub data: Bytes,
}

/// camera node → server: one RGB-D frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RgbdFrame {
    /// Host clock, nanoseconds, at mid-exposure of the colour frame.
    pub host_ns: i64,
    /// The sensor's own timestamp, microseconds (as librealsense reports it).
    pub sensor_timestamp_us: f64,
    /// Colour frame number from the camera, for drop counting.
    pub colour_frame_number: u64,
    /// Depth frame number from the camera, for drop counting.
    pub depth_frame_number: u64,
    /// The colour image.
    pub colour: ColourImage,
    /// The depth image.
    pub depth: DepthImage,
}

/// server → headset: a [`SessionControl`] was carried out.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Ack {
    /// The request's id.
    pub request_id: u32,
}

/// A rig's recording state machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u8)]
pub enum RecState {
    /// Nothing chosen yet.
    Idle = 0,
    /// Object, part class and view chosen, q1 and q2 placed: a start pinch records.
    Armed = 1,
    /// Recording a take.
    Recording = 2,
    /// Take stopped; being written.
    Finishing = 3,
}

/// server → headset: the rig's recording state, on every change and every second.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordingState {
    /// Host clock, nanoseconds.
    pub host_ns: i64,
    /// The state.
    pub state: RecState,
    /// Takes recorded in this session so far.
    pub take_count: u32,
    /// The current or last episode's id, empty if none.
    pub episode_id: String,
}

/// Why a message was refused; stable numbers for the other side's code.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u16)]
pub enum RejectCode {
    /// The frame did not start with the magic bytes.
    BadMagic = 1,
    /// The frame's protocol version is not this server's.
    UnsupportedVersion = 2,
    /// The frame's type id is unknown.
    UnknownType = 3,
    /// The frame or a field ended early.
    Truncated = 4,
    /// The frame is longer than the limit.
    Oversize = 5,
    /// The checksum does not match.
    BadChecksum = 6,
    /// A float is NaN or infinite.
    NonFinite = 7,
    /// A quaternion is far from unit length.
    NotUnitQuaternion = 8,
    /// An image's data does not match its header.
    ImageSizeMismatch = 9,
    /// An enum or flag field has an undefined value.
    InvalidValue = 10,
    /// A string is not UTF-8 or too long.
    InvalidString = 11,
    /// Bytes are left after the payload.
    TrailingBytes = 12,
    /// The message is not allowed here (wrong direction or wrong key).
    NotAllowed = 13,
    /// The rig is unknown or the token is wrong.
    Unauthorized = 14,
    /// The server cannot take it now (pipeline full, storage failed).
    Unavailable = 15,
    /// A command the rig's recording state machine cannot apply in its state (start
    /// before it is armed, discard with no finished take, a start that is the last stop's
    /// gesture seen again).
    WrongState = 16,
}

impl RejectCode {
    /// Every code, in numeric order.
    pub const ALL: [RejectCode; 16] = [
        RejectCode::BadMagic,
        RejectCode::UnsupportedVersion,
        RejectCode::UnknownType,
        RejectCode::Truncated,
        RejectCode::Oversize,
        RejectCode::BadChecksum,
        RejectCode::NonFinite,
        RejectCode::NotUnitQuaternion,
        RejectCode::ImageSizeMismatch,
        RejectCode::InvalidValue,
        RejectCode::InvalidString,
        RejectCode::TrailingBytes,
        RejectCode::NotAllowed,
        RejectCode::Unauthorized,
        RejectCode::Unavailable,
        RejectCode::WrongState,
    ];

    /// The code for a number, if defined.
    pub fn from_u16(value: u16) -> Option<Self> {
        Self::ALL.into_iter().find(|c| *c as u16 == value)
    }

    /// A stable `snake_case` name, used as the metrics `reason` label.
    pub fn name(self) -> &'static str {
        match self {
            RejectCode::BadMagic => "bad_magic",
            RejectCode::UnsupportedVersion => "unsupported_version",
            RejectCode::UnknownType => "unknown_type",
            RejectCode::Truncated => "truncated",
            RejectCode::Oversize => "oversize",
            RejectCode::BadChecksum => "bad_checksum",
            RejectCode::NonFinite => "non_finite",
            RejectCode::NotUnitQuaternion => "not_unit_quaternion",
            RejectCode::ImageSizeMismatch => "image_size_mismatch",
            RejectCode::InvalidValue => "invalid_value",
            RejectCode::InvalidString => "invalid_string",
            RejectCode::TrailingBytes => "trailing_bytes",
            RejectCode::NotAllowed => "not_allowed",
            RejectCode::Unauthorized => "unauthorized",
            RejectCode::Unavailable => "unavailable",
            RejectCode::WrongState => "wrong_state",
        }
    }
}

/// server → sender: a message was refused.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Reject {
    /// The refused request's id for a [`SessionControl`], else 0.
    pub request_id: u32,
    /// The refused frame's type id as read from its header, 0 if unreadable.
    pub rejected_type: u16,
    /// Machine-readable reason.
    pub code: RejectCode,
    /// Human-readable reason, for the headset's panel and the logs.
    pub reason: String,
}

/// Serde helper: [`Bytes`] as a standard base64 string, so fixtures stay readable JSON.
mod base64_bytes {
    use base64::Engine as _;
    use base64::engine::general_purpose::STANDARD;
    use bytes::Bytes;
    use serde::{Deserialize, Deserializer, Serializer};

    pub(super) fn serialize<S: Serializer>(data: &Bytes, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&STANDARD.encode(data))
    }

    pub(super) fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Bytes, D::Error> {
        let text = String::deserialize(d)?;
        STANDARD.decode(text).map(Bytes::from).map_err(serde::de::Error::custom)
    }
}
