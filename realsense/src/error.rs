//! Errors of reading a recording.

/// Why a recording could not be read.
#[derive(Debug, thiserror::Error)]
pub enum RealsenseError {
    /// The file is not an SQLite database with the rosbag2 tables.
    #[error("{path} is not a librealsense .db3 recording: {reason}")]
    NotARecording {
        /// The file.
        path: String,
        /// What was wrong.
        reason: String,
    },
    /// SQLite failed while reading (a truncated or corrupt file).
    #[error("reading {path}: {source}")]
    Sqlite {
        /// The file.
        path: String,
        /// SQLite's error.
        #[source]
        source: rusqlite::Error,
    },
    /// A CDR message ended early or had an impossible length.
    #[error("malformed CDR in {topic} at byte {offset}: {reason}")]
    Cdr {
        /// The topic of the message.
        topic: String,
        /// Byte offset in the message.
        offset: usize,
        /// What was wrong.
        reason: &'static str,
    },
    /// A key=value string lacked a field or had a bad value.
    #[error("{topic}: {reason}")]
    Field {
        /// The topic of the message.
        topic: String,
        /// What was wrong.
        reason: String,
    },
    /// An image could not be decoded or has the wrong size or format.
    #[error("{topic}: image: {reason}")]
    Image {
        /// The topic of the message.
        topic: String,
        /// What was wrong.
        reason: String,
    },
    /// The recording lacks a stream the protocol needs.
    #[error("the recording has no {0} stream")]
    MissingStream(&'static str),
    /// Depth is not registered to colour and nothing relates the two streams.
    #[error(
        "depth is not registered to colour and the recording has no depth-to-colour \
         extrinsics (its streams' tf have different references)"
    )]
    NoExtrinsics,
}
