//! The vrgps wire protocol: plain message types and their versioned binary codec.
//!
//! Every stream between the headset, the camera node and the server is a sequence of
//! self-delimiting frames (see [`codec`] and `docs/protocol.md`). This crate is pure data
//! and pure functions: it does no IO, spawns nothing and knows nothing of zenoh or
//! WebSockets, so the same code serves the server, the simulator, tests and fuzzers.
//!
//! Conventions carried by every field's documentation:
//! - headset poses, hand joints and virtual points are in the **Unity world frame**
//!   (left-handed, +x right, +y up, +z forward, metres; quaternions `[x, y, z, w]`);
//!   the conversion to right-handed frames happens in the geometry crate, never here;
//! - `headset_ns` is the headset's monotonic clock, `host_ns` the laptop's wall clock
//!   (Unix epoch, nanoseconds); the two are only compared through the server's clock model.

pub mod codec;
mod error;
pub mod messages;
pub mod samples;
mod wire;

pub use codec::{
    FrameDecoder, FrameHeader, HEADER_LEN, MAGIC, MAX_PAYLOAD_LEN, decode, decode_slice, encode,
    encode_into, encode_raw, encoded_len, peek_request_id,
};
pub use error::{DecodeError, EncodeError};
pub use messages::*;

/// The protocol version this crate speaks; it is written into every frame header.
///
/// Bump it on any change to a payload layout; decoders reject every other version.
pub const PROTOCOL_VERSION: u16 = 1;
