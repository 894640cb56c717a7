//! Decode and encode errors; every variant carries the evidence (offsets, values).

use crate::messages::RejectCode;

/// Why a frame could not be decoded. Offsets are byte offsets from the start of the frame.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    /// The first four bytes are not `VRGP`.
    #[error("bad magic {found:02x?} at offset 0, expected \"VRGP\"")]
    BadMagic {
        /// The bytes found.
        found: [u8; 4],
    },
    /// The header's protocol version is not [`crate::PROTOCOL_VERSION`].
    #[error("unsupported protocol version {found}, this server speaks {supported}")]
    UnsupportedVersion {
        /// Version in the header.
        found: u16,
        /// Version this crate speaks.
        supported: u16,
    },
    /// The header's type id is not a known message type.
    #[error("unknown message type 0x{type_id:04x}")]
    UnknownType {
        /// Type id in the header.
        type_id: u16,
    },
    /// The input ended before a field did.
    #[error("truncated: {field} needs {needed} bytes at offset {offset}, {available} available")]
    Truncated {
        /// The field being read.
        field: &'static str,
        /// Its offset in the frame.
        offset: usize,
        /// Bytes it needs.
        needed: usize,
        /// Bytes left.
        available: usize,
    },
    /// The header declares a payload longer than the limit.
    #[error("payload of {length} bytes exceeds the limit of {max} bytes")]
    Oversize {
        /// Declared payload length.
        length: usize,
        /// The limit.
        max: usize,
    },
    /// The CRC-32 over header and payload does not match.
    #[error("bad checksum: header says 0x{expected:08x}, data gives 0x{computed:08x}")]
    BadChecksum {
        /// Checksum in the header.
        expected: u32,
        /// Checksum of the received bytes.
        computed: u32,
    },
    /// A float field is NaN or infinite.
    #[error("{field} at offset {offset} is not finite ({value})")]
    NonFinite {
        /// The field.
        field: &'static str,
        /// Its offset.
        offset: usize,
        /// The value read.
        value: f64,
    },
    /// A quaternion's norm is outside `1 ± 0.01`.
    #[error("{field} at offset {offset} is not a unit quaternion (norm {norm})")]
    NotUnitQuaternion {
        /// The field.
        field: &'static str,
        /// Its offset.
        offset: usize,
        /// Its norm.
        norm: f32,
    },
    /// An image's byte count does not match its encoding and size, or depth and colour
    /// sizes disagree where they must agree.
    #[error("{field}: expected {expected} bytes, got {actual}")]
    ImageSizeMismatch {
        /// The image.
        field: &'static str,
        /// Bytes its header implies.
        expected: usize,
        /// Bytes present.
        actual: usize,
    },
    /// An enum, flag or range-checked field holds a value it may not.
    #[error("{field} at offset {offset} has invalid value {value}")]
    InvalidValue {
        /// The field.
        field: &'static str,
        /// Its offset.
        offset: usize,
        /// The value read.
        value: f64,
    },
    /// A string is not UTF-8 or is longer than [`crate::MAX_STRING_LEN`].
    #[error("{field} at offset {offset}: {problem}")]
    InvalidString {
        /// The field.
        field: &'static str,
        /// Its offset.
        offset: usize,
        /// What is wrong.
        problem: &'static str,
    },
    /// The payload has bytes left after the last field.
    #[error("{extra} bytes left after the {message} payload")]
    TrailingBytes {
        /// The message type's name.
        message: &'static str,
        /// Bytes left over.
        extra: usize,
    },
}

impl DecodeError {
    /// The reject code sent back to the sender and used as the metrics reason.
    pub fn code(&self) -> RejectCode {
        match self {
            DecodeError::BadMagic { .. } => RejectCode::BadMagic,
            DecodeError::UnsupportedVersion { .. } => RejectCode::UnsupportedVersion,
            DecodeError::UnknownType { .. } => RejectCode::UnknownType,
            DecodeError::Truncated { .. } => RejectCode::Truncated,
            DecodeError::Oversize { .. } => RejectCode::Oversize,
            DecodeError::BadChecksum { .. } => RejectCode::BadChecksum,
            DecodeError::NonFinite { .. } => RejectCode::NonFinite,
            DecodeError::NotUnitQuaternion { .. } => RejectCode::NotUnitQuaternion,
            DecodeError::ImageSizeMismatch { .. } => RejectCode::ImageSizeMismatch,
            DecodeError::InvalidValue { .. } => RejectCode::InvalidValue,
            DecodeError::InvalidString { .. } => RejectCode::InvalidString,
            DecodeError::TrailingBytes { .. } => RejectCode::TrailingBytes,
        }
    }
}

/// Why a message could not be encoded: a value the decoder would refuse.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EncodeError {
    /// A string is longer than [`crate::MAX_STRING_LEN`] bytes.
    #[error("{field} is {len} bytes, longer than the limit of {max}")]
    StringTooLong {
        /// The field.
        field: &'static str,
        /// Its length.
        len: usize,
        /// The limit.
        max: usize,
    },
    /// The payload would exceed [`crate::MAX_PAYLOAD_LEN`].
    #[error("payload of {length} bytes exceeds the limit of {max} bytes")]
    Oversize {
        /// Payload length.
        length: usize,
        /// The limit.
        max: usize,
    },
}
