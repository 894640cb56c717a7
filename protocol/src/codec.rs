//! The binary codec: self-delimiting frames of one message each.
//!
//! ```text
//! offset  size  field
//!      0     4  magic "VRGP" (0x56 0x52 0x47 0x50)
//!      4     2  protocol version, u16 LE
//!      6     2  message type id, u16 LE
//!      8     4  payload length in bytes, u32 LE (at most MAX_PAYLOAD_LEN)
//!     12     4  CRC-32 (IEEE, as zlib) of bytes 4..12 followed by the payload, u32 LE
//!     16     n  payload, little-endian fields as documented per message
//! ```
//!
//! Encoding writes each image once into the output buffer; decoding from [`Bytes`] slices
//! image data out of the received buffer without copying it.

use bytes::{Buf, Bytes, BytesMut};

use crate::PROTOCOL_VERSION;
use crate::error::{DecodeError, EncodeError};
use crate::messages::*;
use crate::wire::{Reader, Writer, check_unit};

/// The four bytes every frame starts with.
pub const MAGIC: [u8; 4] = *b"VRGP";
/// Length of the frame header in bytes.
pub const HEADER_LEN: usize = 16;
/// Largest payload accepted, in bytes (a 1280×720 rgb8 + z16 frame is about 4.6 MB).
pub const MAX_PAYLOAD_LEN: usize = 32 * 1024 * 1024;

/// A frame header, readable before the payload has arrived.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameHeader {
    /// Protocol version.
    pub version: u16,
    /// Raw type id (may be unknown).
    pub type_id: u16,
    /// Payload length, bytes.
    pub payload_len: usize,
    /// CRC-32 from the header.
    pub crc: u32,
}

impl FrameHeader {
    /// Reads and checks a header from the first [`HEADER_LEN`] bytes of `buf`.
    ///
    /// Checks magic, version and the length limit; the type id is returned unchecked so
    /// that callers can report it even when it is unknown.
    pub fn parse(buf: &[u8]) -> Result<FrameHeader, DecodeError> {
        // The documented order (docs/protocol.md): magic, then version, then the rest, each
        // judged on the bytes there are, so a short frame with a wrong magic is bad_magic.
        let present = buf.len().min(MAGIC.len());
        if buf[..present] != MAGIC[..present] {
            let mut found = [0u8; 4];
            found[..present].copy_from_slice(&buf[..present]);
            return Err(DecodeError::BadMagic { found });
        }
        if buf.len() >= 6 {
            let version = u16::from_le_bytes([buf[4], buf[5]]);
            if version != PROTOCOL_VERSION {
                return Err(DecodeError::UnsupportedVersion {
                    found: version,
                    supported: PROTOCOL_VERSION,
                });
            }
        }
        if buf.len() < HEADER_LEN {
            return Err(DecodeError::Truncated {
                field: "header",
                offset: 0,
                needed: HEADER_LEN,
                available: buf.len(),
            });
        }
        let version = u16::from_le_bytes([buf[4], buf[5]]);
        let type_id = u16::from_le_bytes([buf[6], buf[7]]);
        let payload_len = u32::from_le_bytes([buf[8], buf[9], buf[10], buf[11]]) as usize;
        if payload_len > MAX_PAYLOAD_LEN {
            return Err(DecodeError::Oversize { length: payload_len, max: MAX_PAYLOAD_LEN });
        }
        let crc = u32::from_le_bytes([buf[12], buf[13], buf[14], buf[15]]);
        Ok(FrameHeader { version, type_id, payload_len, crc })
    }

    /// Total frame length, header included.
    pub fn frame_len(&self) -> usize {
        HEADER_LEN + self.payload_len
    }
}

/// Reads the type id of a frame without validating anything else; 0 if too short.
pub fn peek_type_id(frame: &[u8]) -> u16 {
    match frame.get(6..8) {
        Some(b) => u16::from_le_bytes([b[0], b[1]]),
        None => 0,
    }
}

/// The `request_id` of a frame whose header names a `SessionControl` and whose payload
/// holds the id (offsets 8..12), however malformed the rest; 0 otherwise. A Reject of a
/// malformed command then still names the command it answers.
pub fn peek_request_id(frame: &[u8]) -> u32 {
    let is_control = frame.get(..4) == Some(&MAGIC[..])
        && MessageType::from_id(peek_type_id(frame)) == Some(MessageType::SessionControl);
    match frame.get(HEADER_LEN + 8..HEADER_LEN + 12) {
        Some(b) if is_control => u32::from_le_bytes([b[0], b[1], b[2], b[3]]),
        _ => 0,
    }
}

fn frame_crc(header_fields: &[u8], payload: &[u8]) -> u32 {
    let mut hasher = crc32fast::Hasher::new();
    hasher.update(header_fields);
    hasher.update(payload);
    hasher.finalize()
}

/// Encodes one message as a new frame.
pub fn encode(msg: &Message) -> Result<Vec<u8>, EncodeError> {
    let mut out = Vec::with_capacity(encoded_len(msg));
    encode_into(msg, &mut out)?;
    Ok(out)
}

/// Upper bound of a message's frame length, for preallocating buffers.
pub fn encoded_len(msg: &Message) -> usize {
    let variable = match msg {
        Message::RgbdFrame(f) => f.colour.data.len() + f.depth.data.len(),
        Message::Hello(h) => h.device_id.len() + h.app_version.len(),
        Message::SessionControl(c) => match &c.command {
            ControlCommand::SelectObject { object_id, .. } => object_id.len(),
            _ => 0,
        },
        Message::CameraInfo(c) => c.serial.len() + c.model.len() + c.firmware.len(),
        Message::RecordingState(r) => r.episode_id.len(),
        Message::Reject(r) => r.reason.len(),
        _ => 0,
    };
    // The largest fixed part of any payload is `Hands` at 1746 bytes.
    HEADER_LEN + 2048 + variable
}

/// Appends one message's frame to `out`; on error `out` is left as it was.
pub fn encode_into(msg: &Message, out: &mut Vec<u8>) -> Result<(), EncodeError> {
    let start = begin_frame(out, msg.message_type().id());
    if let Err(e) = encode_payload(msg, &mut Writer { out: &mut *out }) {
        out.truncate(start);
        return Err(e);
    }
    let payload_len = out.len() - start - HEADER_LEN;
    if payload_len > MAX_PAYLOAD_LEN {
        out.truncate(start);
        return Err(EncodeError::Oversize { length: payload_len, max: MAX_PAYLOAD_LEN });
    }
    finish_frame(out, start);
    Ok(())
}

/// Frames an arbitrary payload under `type_id` with a correct length and checksum, for
/// tests and tools that need frames the encoder would not write (unknown types, bad fields).
pub fn encode_raw(type_id: u16, payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(HEADER_LEN + payload.len());
    begin_frame(&mut out, type_id);
    out.extend_from_slice(payload);
    finish_frame(&mut out, 0);
    out
}

/// Writes a header with length and checksum zeroed; returns the frame's start in `out`.
fn begin_frame(out: &mut Vec<u8>, type_id: u16) -> usize {
    let start = out.len();
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&PROTOCOL_VERSION.to_le_bytes());
    out.extend_from_slice(&type_id.to_le_bytes());
    out.extend_from_slice(&[0; 8]);
    start
}

/// Patches the length and checksum of the frame that starts at `start` and runs to the end.
fn finish_frame(out: &mut [u8], start: usize) {
    let payload_len = (out.len() - start - HEADER_LEN) as u32;
    out[start + 8..start + 12].copy_from_slice(&payload_len.to_le_bytes());
    let crc = frame_crc(&out[start + 4..start + 12], &out[start + HEADER_LEN..]);
    out[start + 12..start + 16].copy_from_slice(&crc.to_le_bytes());
}

fn encode_intrinsics(w: &mut Writer<'_>, i: &Intrinsics) {
    w.u16(i.width);
    w.u16(i.height);
    w.floats(&[i.fx, i.fy, i.cx, i.cy]);
    w.u8(i.model as u8);
    w.floats(&i.coeffs);
}

fn encode_hand(w: &mut Writer<'_>, h: &Hand) {
    w.bool(h.tracked);
    w.f32(h.confidence);
    w.f32(h.pinch_strength);
    for j in &h.joints {
        w.floats(&j.position);
        w.floats(&j.rotation);
        w.f32(j.radius_m);
        w.u8(j.flags);
    }
}

fn encode_payload(msg: &Message, w: &mut Writer<'_>) -> Result<(), EncodeError> {
    match msg {
        Message::Hello(m) => {
            w.u16(m.protocol_version);
            w.string("device_id", &m.device_id)?;
            w.string("app_version", &m.app_version)?;
            w.u8(m.tracking_origin as u8);
            w.u8(m.interacting_hand as u8);
        }
        Message::HeadsetPose(m) => {
            w.i64(m.headset_ns);
            w.u32(m.seq);
            w.floats(&m.position);
            w.floats(&m.rotation);
            w.u8(m.tracking as u8);
            w.bool(m.recording);
        }
        Message::Hands(m) => {
            w.i64(m.headset_ns);
            w.u32(m.seq);
            encode_hand(w, &m.left);
            encode_hand(w, &m.right);
        }
        Message::VirtualPoint(m) => {
            w.i64(m.headset_ns);
            w.u8(m.point as u8);
            w.u8(m.action as u8);
            w.floats(&m.position);
        }
        Message::SessionControl(m) => {
            w.i64(m.headset_ns);
            w.u32(m.request_id);
            match &m.command {
                ControlCommand::SelectObject { object_id, part_class } => {
                    w.u8(0);
                    w.string("object_id", object_id)?;
                    w.u8(*part_class as u8);
                }
                ControlCommand::SetView { view_index } => {
                    w.u8(1);
                    w.u16(*view_index);
                }
                ControlCommand::StartRecording => w.u8(2),
                ControlCommand::StopRecording => w.u8(3),
                ControlCommand::DiscardLastTake => w.u8(4),
            }
        }
        Message::ClockPing(m) => {
            w.u32(m.seq);
            w.i64(m.t1_headset_ns);
        }
        Message::ClockPong(m) => {
            w.u32(m.seq);
            w.i64(m.t1_headset_ns);
            w.i64(m.t2_host_ns);
            w.i64(m.t3_host_ns);
            w.i64(m.t4_headset_ns);
        }
        Message::Status(m) => {
            w.i64(m.headset_ns);
            w.f32(m.battery_level);
            w.bool(m.charging);
            w.bool(m.tracking_lost);
            w.u32(m.recentre_count);
        }
        Message::CameraInfo(m) => {
            w.i64(m.host_ns);
            w.string("serial", &m.serial)?;
            w.string("model", &m.model)?;
            w.string("firmware", &m.firmware)?;
            w.u16(m.fps);
            encode_intrinsics(w, &m.colour);
            encode_intrinsics(w, &m.depth);
            w.f32(m.depth_scale_m);
            w.floats(&m.colour_from_depth.rotation);
            w.floats(&m.colour_from_depth.translation_m);
            w.u8(m.time_source as u8);
        }
        Message::RgbdFrame(m) => {
            w.i64(m.host_ns);
            w.f64(m.sensor_timestamp_us);
            w.u64(m.colour_frame_number);
            w.u64(m.depth_frame_number);
            w.u8(m.colour.encoding as u8);
            w.u16(m.colour.width);
            w.u16(m.colour.height);
            w.blob(&m.colour.data)?;
            w.u8(m.depth.encoding as u8);
            w.u16(m.depth.width);
            w.u16(m.depth.height);
            w.bool(m.depth.aligned_to_colour);
            w.blob(&m.depth.data)?;
        }
        Message::Ack(m) => w.u32(m.request_id),
        Message::RecordingState(m) => {
            w.i64(m.host_ns);
            w.u8(m.state as u8);
            w.u32(m.take_count);
            w.string("episode_id", &m.episode_id)?;
        }
        Message::Reject(m) => {
            w.u32(m.request_id);
            w.u16(m.rejected_type);
            w.u16(m.code as u16);
            w.string("reason", &m.reason)?;
        }
    }
    Ok(())
}

/// Decodes exactly one frame held in `frame`; image data are slices of it.
pub fn decode(frame: Bytes) -> Result<Message, DecodeError> {
    let header = FrameHeader::parse(&frame)?;
    let available = frame.len() - HEADER_LEN;
    if available < header.payload_len {
        return Err(DecodeError::Truncated {
            field: "payload",
            offset: HEADER_LEN,
            needed: header.payload_len,
            available,
        });
    }
    if available > header.payload_len {
        return Err(DecodeError::TrailingBytes {
            message: "frame",
            extra: available - header.payload_len,
        });
    }
    let computed = frame_crc(&frame[4..12], &frame[HEADER_LEN..]);
    if computed != header.crc {
        return Err(DecodeError::BadChecksum { expected: header.crc, computed });
    }
    let kind = MessageType::from_id(header.type_id)
        .ok_or(DecodeError::UnknownType { type_id: header.type_id })?;
    let mut r = Reader::new(frame.slice(HEADER_LEN..), HEADER_LEN);
    let msg = decode_payload(kind, &mut r)?;
    if r.remaining() != 0 {
        return Err(DecodeError::TrailingBytes { message: kind.name(), extra: r.remaining() });
    }
    Ok(msg)
}

/// Decodes one frame from a borrowed slice, copying it once.
pub fn decode_slice(frame: &[u8]) -> Result<Message, DecodeError> {
    decode(Bytes::copy_from_slice(frame))
}

fn decode_intrinsics(r: &mut Reader) -> Result<Intrinsics, DecodeError> {
    let offset = r.offset();
    let width = r.u16("intrinsics.width")?;
    let height = r.u16("intrinsics.height")?;
    if width == 0 || height == 0 {
        return Err(DecodeError::InvalidValue { field: "intrinsics.size", offset, value: 0.0 });
    }
    Ok(Intrinsics {
        width,
        height,
        fx: r.f32_positive("intrinsics.fx")?,
        fy: r.f32_positive("intrinsics.fy")?,
        cx: r.f32("intrinsics.cx")?,
        cy: r.f32("intrinsics.cy")?,
        model: r.enum_u8("intrinsics.model", distortion_from)?,
        coeffs: [
            r.f32("intrinsics.coeffs")?,
            r.f32("intrinsics.coeffs")?,
            r.f32("intrinsics.coeffs")?,
            r.f32("intrinsics.coeffs")?,
            r.f32("intrinsics.coeffs")?,
        ],
    })
}

fn decode_hand(r: &mut Reader) -> Result<Hand, DecodeError> {
    let tracked = r.bool("hand.tracked")?;
    let confidence = r.f32_in("hand.confidence", 0.0, 1.0)?;
    let pinch_strength = r.f32_in("hand.pinch_strength", 0.0, 1.0)?;
    let mut joints = [Joint::default(); JOINT_COUNT];
    for joint in &mut joints {
        let position = r.vec3("joint.position")?;
        let rot_offset = r.offset();
        let rotation = r.quat_raw("joint.rotation")?;
        let radius_m = r.f32_in("joint.radius_m", 0.0, 1.0)?;
        let flags_offset = r.offset();
        let flags = r.u8("joint.flags")?;
        if flags & !joint_flags::ALL != 0 {
            return Err(DecodeError::InvalidValue {
                field: "joint.flags",
                offset: flags_offset,
                value: f64::from(flags),
            });
        }
        if flags & joint_flags::ORIENTATION_VALID != 0 {
            check_unit("joint.rotation", rot_offset, rotation)?;
        }
        *joint = Joint { position, rotation, radius_m, flags };
    }
    Ok(Hand { tracked, confidence, pinch_strength, joints })
}

fn image_len(
    field: &'static str,
    width: u16,
    height: u16,
    bytes_per_pixel: usize,
    actual: usize,
) -> Result<(), DecodeError> {
    let expected = usize::from(width) * usize::from(height) * bytes_per_pixel;
    if expected == actual {
        Ok(())
    } else {
        Err(DecodeError::ImageSizeMismatch { field, expected, actual })
    }
}

fn decode_payload(kind: MessageType, r: &mut Reader) -> Result<Message, DecodeError> {
    Ok(match kind {
        MessageType::Hello => {
            let offset = r.offset();
            let protocol_version = r.u16("protocol_version")?;
            if protocol_version != crate::PROTOCOL_VERSION {
                return Err(DecodeError::InvalidValue {
                    field: "protocol_version",
                    offset,
                    value: f64::from(protocol_version),
                });
            }
            Message::Hello(Hello {
                protocol_version,
                device_id: r.string("device_id")?,
                app_version: r.string("app_version")?,
                tracking_origin: r.enum_u8("tracking_origin", tracking_origin_from)?,
                interacting_hand: r.enum_u8("interacting_hand", handedness_from)?,
            })
        }
        MessageType::HeadsetPose => Message::HeadsetPose(HeadsetPose {
            headset_ns: r.i64("headset_ns")?,
            seq: r.u32("seq")?,
            position: r.vec3("position")?,
            rotation: r.quat("rotation")?,
            tracking: r.enum_u8("tracking", tracking_state_from)?,
            recording: r.bool("recording")?,
        }),
        MessageType::Hands => Message::Hands(Hands {
            headset_ns: r.i64("headset_ns")?,
            seq: r.u32("seq")?,
            left: decode_hand(r)?,
            right: decode_hand(r)?,
        }),
        MessageType::VirtualPoint => Message::VirtualPoint(VirtualPoint {
            headset_ns: r.i64("headset_ns")?,
            point: r.enum_u8("point", axis_point_from)?,
            action: r.enum_u8("action", point_action_from)?,
            position: r.vec3("position")?,
        }),
        MessageType::SessionControl => {
            let headset_ns = r.i64("headset_ns")?;
            let request_id = r.u32("request_id")?;
            let offset = r.offset();
            let command = match r.u8("command")? {
                0 => ControlCommand::SelectObject {
                    object_id: r.string("object_id")?,
                    part_class: r.enum_u8("part_class", part_class_from)?,
                },
                1 => ControlCommand::SetView { view_index: r.u16("view_index")? },
                2 => ControlCommand::StartRecording,
                3 => ControlCommand::StopRecording,
                4 => ControlCommand::DiscardLastTake,
                v => {
                    return Err(DecodeError::InvalidValue {
                        field: "command",
                        offset,
                        value: f64::from(v),
                    });
                }
            };
            Message::SessionControl(SessionControl { headset_ns, request_id, command })
        }
        MessageType::ClockPing => Message::ClockPing(ClockPing {
            seq: r.u32("seq")?,
            t1_headset_ns: r.i64("t1_headset_ns")?,
        }),
        MessageType::ClockPong => Message::ClockPong(ClockPong {
            seq: r.u32("seq")?,
            t1_headset_ns: r.i64("t1_headset_ns")?,
            t2_host_ns: r.i64("t2_host_ns")?,
            t3_host_ns: r.i64("t3_host_ns")?,
            t4_headset_ns: r.i64("t4_headset_ns")?,
        }),
        MessageType::Status => {
            let headset_ns = r.i64("headset_ns")?;
            let offset = r.offset();
            let battery_level = r.f32("battery_level")?;
            if !(battery_level == -1.0 || (0.0..=1.0).contains(&battery_level)) {
                return Err(DecodeError::InvalidValue {
                    field: "battery_level",
                    offset,
                    value: f64::from(battery_level),
                });
            }
            Message::Status(Status {
                headset_ns,
                battery_level,
                charging: r.bool("charging")?,
                tracking_lost: r.bool("tracking_lost")?,
                recentre_count: r.u32("recentre_count")?,
            })
        }
        MessageType::CameraInfo => {
            let host_ns = r.i64("host_ns")?;
            let serial = r.string("serial")?;
            let model = r.string("model")?;
            let firmware = r.string("firmware")?;
            let offset = r.offset();
            let fps = r.u16("fps")?;
            if fps == 0 {
                return Err(DecodeError::InvalidValue { field: "fps", offset, value: 0.0 });
            }
            let colour = decode_intrinsics(r)?;
            let depth = decode_intrinsics(r)?;
            let depth_scale_m = r.f32_positive("depth_scale_m")?;
            let mut rotation = [0.0; 9];
            let offset = r.offset();
            for v in &mut rotation {
                *v = r.f32("colour_from_depth.rotation")?;
            }
            if let Some(det) = not_a_rotation(&rotation) {
                return Err(DecodeError::InvalidValue {
                    field: "colour_from_depth.rotation (not a rotation)",
                    offset,
                    value: det,
                });
            }
            let translation_m = r.vec3("colour_from_depth.translation_m")?;
            Message::CameraInfo(CameraInfo {
                host_ns,
                serial,
                model,
                firmware,
                fps,
                colour,
                depth,
                depth_scale_m,
                colour_from_depth: Extrinsics { rotation, translation_m },
                time_source: r.enum_u8("time_source", time_source_from)?,
            })
        }
        MessageType::RgbdFrame => {
            let host_ns = r.i64("host_ns")?;
            let sensor_timestamp_us = r.f64("sensor_timestamp_us")?;
            let colour_frame_number = r.u64("colour_frame_number")?;
            let depth_frame_number = r.u64("depth_frame_number")?;
            let encoding = r.enum_u8("colour.encoding", colour_encoding_from)?;
            let (width, height) = image_size(r, "colour.size")?;
            let data = r.blob("colour.data")?;
            match encoding {
                ColourEncoding::Rgb8 => image_len("colour.data", width, height, 3, data.len())?,
                ColourEncoding::Jpeg => {
                    // The documented rule: a JPEG file, starting with FF D8 (its SOI marker).
                    if data.len() < 2 || data[0..2] != [0xff, 0xd8] {
                        return Err(DecodeError::ImageSizeMismatch {
                            field: "colour.data (a JPEG must start with FF D8)",
                            expected: 2,
                            actual: data.len(),
                        });
                    }
                }
            }
            let colour = ColourImage { encoding, width, height, data };
            let encoding = r.enum_u8("depth.encoding", depth_encoding_from)?;
            let (width, height) = image_size(r, "depth.size")?;
            let aligned_to_colour = r.bool("depth.aligned_to_colour")?;
            let data = r.blob("depth.data")?;
            image_len("depth.data", width, height, 2, data.len())?;
            if aligned_to_colour && (width, height) != (colour.width, colour.height) {
                return Err(DecodeError::ImageSizeMismatch {
                    field: "aligned depth vs colour pixels",
                    expected: usize::from(colour.width) * usize::from(colour.height),
                    actual: usize::from(width) * usize::from(height),
                });
            }
            let depth = DepthImage { encoding, width, height, aligned_to_colour, data };
            Message::RgbdFrame(RgbdFrame {
                host_ns,
                sensor_timestamp_us,
                colour_frame_number,
                depth_frame_number,
                colour,
                depth,
            })
        }
        MessageType::Ack => Message::Ack(Ack { request_id: r.u32("request_id")? }),
        MessageType::RecordingState => Message::RecordingState(RecordingState {
            host_ns: r.i64("host_ns")?,
            state: r.enum_u8("state", rec_state_from)?,
            take_count: r.u32("take_count")?,
            episode_id: r.string("episode_id")?,
        }),
        MessageType::Reject => {
            let request_id = r.u32("request_id")?;
            let rejected_type = r.u16("rejected_type")?;
            let offset = r.offset();
            let raw = r.u16("code")?;
            let code = RejectCode::from_u16(raw).ok_or(DecodeError::InvalidValue {
                field: "code",
                offset,
                value: f64::from(raw),
            })?;
            Message::Reject(Reject { request_id, rejected_type, code, reason: r.string("reason")? })
        }
    })
}

/// An image's width and height, each at least 1 (docs/protocol.md).
fn image_size(r: &mut Reader, field: &'static str) -> Result<(u16, u16), DecodeError> {
    let offset = r.offset();
    let width = r.u16(field)?;
    let height = r.u16(field)?;
    if width == 0 || height == 0 {
        return Err(DecodeError::InvalidValue { field, offset, value: 0.0 });
    }
    Ok((width, height))
}

/// `None` for a rotation (row-major, orthonormal within 1e-3, determinant +1); else its
/// determinant, as the evidence.
fn not_a_rotation(m: &[f32; 9]) -> Option<f64> {
    let at = |r: usize, c: usize| f64::from(m[r * 3 + c]);
    let det = at(0, 0) * (at(1, 1) * at(2, 2) - at(1, 2) * at(2, 1))
        - at(0, 1) * (at(1, 0) * at(2, 2) - at(1, 2) * at(2, 0))
        + at(0, 2) * (at(1, 0) * at(2, 1) - at(1, 1) * at(2, 0));
    let orthonormal = (0..3).all(|i| {
        (0..3).all(|j| {
            let dot: f64 = (0..3).map(|k| at(i, k) * at(j, k)).sum();
            (dot - f64::from(u8::from(i == j))).abs() <= 1e-3
        })
    });
    (!orthonormal || det <= 0.0).then_some(det)
}

fn tracking_origin_from(v: u8) -> Option<TrackingOrigin> {
    [TrackingOrigin::Device, TrackingOrigin::Floor, TrackingOrigin::Stage]
        .into_iter()
        .find(|x| *x as u8 == v)
}
fn handedness_from(v: u8) -> Option<Handedness> {
    [Handedness::Left, Handedness::Right].into_iter().find(|x| *x as u8 == v)
}
fn tracking_state_from(v: u8) -> Option<TrackingState> {
    [TrackingState::NotTracked, TrackingState::Limited, TrackingState::Tracked]
        .into_iter()
        .find(|x| *x as u8 == v)
}
fn axis_point_from(v: u8) -> Option<AxisPoint> {
    [AxisPoint::Q1, AxisPoint::Q2].into_iter().find(|x| *x as u8 == v)
}
fn point_action_from(v: u8) -> Option<PointAction> {
    [PointAction::Placed, PointAction::Moved, PointAction::Removed]
        .into_iter()
        .find(|x| *x as u8 == v)
}
fn part_class_from(v: u8) -> Option<PartClass> {
    PartClass::ALL.into_iter().find(|x| *x as u8 == v)
}
fn distortion_from(v: u8) -> Option<DistortionModel> {
    [
        DistortionModel::None,
        DistortionModel::BrownConrady,
        DistortionModel::InverseBrownConrady,
        DistortionModel::ModifiedBrownConrady,
    ]
    .into_iter()
    .find(|x| *x as u8 == v)
}
fn time_source_from(v: u8) -> Option<TimeSource> {
    [TimeSource::SensorMidExposure, TimeSource::GlobalTimestamp, TimeSource::Arrival]
        .into_iter()
        .find(|x| *x as u8 == v)
}
fn colour_encoding_from(v: u8) -> Option<ColourEncoding> {
    [ColourEncoding::Rgb8, ColourEncoding::Jpeg].into_iter().find(|x| *x as u8 == v)
}
fn depth_encoding_from(v: u8) -> Option<DepthEncoding> {
    (v == DepthEncoding::Z16 as u8).then_some(DepthEncoding::Z16)
}
fn rec_state_from(v: u8) -> Option<RecState> {
    [RecState::Idle, RecState::Armed, RecState::Recording, RecState::Finishing]
        .into_iter()
        .find(|x| *x as u8 == v)
}

/// Splits a byte stream into frames: feed bytes with [`FrameDecoder::push`] as they arrive
/// (in any chunking, down to one byte at a time), take messages with [`FrameDecoder::next_message`].
///
/// After a bad header it skips to the next `VRGP` magic; after a bad payload it skips the
/// declared frame. Each error is returned once and decoding carries on.
#[derive(Debug, Default)]
pub struct FrameDecoder {
    buf: BytesMut,
}

impl FrameDecoder {
    /// An empty decoder.
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends received bytes.
    pub fn push(&mut self, bytes: &[u8]) {
        self.buf.extend_from_slice(bytes);
    }

    /// Bytes buffered but not yet decoded.
    pub fn buffered(&self) -> usize {
        self.buf.len()
    }

    /// The next complete message or error, or `None` if more bytes are needed.
    pub fn next_message(&mut self) -> Option<Result<Message, DecodeError>> {
        if self.buf.len() < HEADER_LEN {
            // A wrong first byte is known bad before a whole header has arrived.
            if let Some(bad) = self.buf.iter().zip(MAGIC).position(|(b, m)| *b != m) {
                let found = self.bad_magic_bytes();
                self.skip_to_magic(bad.max(1));
                return Some(Err(DecodeError::BadMagic { found }));
            }
            return None;
        }
        match FrameHeader::parse(&self.buf) {
            Ok(header) => {
                if self.buf.len() < header.frame_len() {
                    self.buf.reserve(header.frame_len() - self.buf.len());
                    return None;
                }
                let frame = self.buf.split_to(header.frame_len()).freeze();
                Some(decode(frame))
            }
            Err(e @ DecodeError::BadMagic { .. }) => {
                self.skip_to_magic(1);
                Some(Err(e))
            }
            Err(e) => {
                // Version or length cannot be trusted: resynchronise on the next magic.
                self.skip_to_magic(4);
                Some(Err(e))
            }
        }
    }

    fn bad_magic_bytes(&self) -> [u8; 4] {
        let mut found = [0u8; 4];
        for (dst, src) in found.iter_mut().zip(self.buf.iter()) {
            *dst = *src;
        }
        found
    }

    /// Drops at least `min` bytes, then everything up to the next possible magic start.
    fn skip_to_magic(&mut self, min: usize) {
        let min = min.min(self.buf.len());
        let rest = &self.buf[min..];
        let next = (0..rest.len())
            .find(|&i| {
                let tail = &rest[i..];
                let n = tail.len().min(4);
                tail[..n] == MAGIC[..n]
            })
            .unwrap_or(rest.len());
        self.buf.advance(min + next);
    }
}
