//! Episodes on disk and the catalog.
//!
//! Data directory layout (`data_dir`, `./data` by default):
//!
//! ```text
//! data/
//!   catalog.sqlite            the catalog (WAL: also catalog.sqlite-wal, -shm)
//!   episodes/<rig>/<id>.mcap        a finished episode
//!   episodes/<rig>/<id>.mcap.part   an episode being written (or torn by a crash)
//! ```
//!
//! [`EpisodeWriter`] writes one take; [`Catalog`] indexes them; [`verify`] and [`recover`]
//! check and repair files.

mod audit_chain;
mod catalog;
mod check;
mod episode;
mod error;
mod hash;
mod labels;
mod preview;
mod read;
mod recover;
mod review;
mod segments;
mod source;
mod splice;
mod sql;
mod stream;
mod uploads;

pub use audit_chain::{AuditHead, AuditProblem, AuditReport, credential_digest};
pub use catalog::{
    Catalog, CatalogLocation, EpisodeRow, LabelRecord, PostgresCatalog, StoredCalibration,
};
pub use check::Limits;
pub use episode::{
    EpisodeFacts, EpisodeStats, EpisodeWriter, FRAME_INDEX_SCHEMA, Finished, RAW_ENCODING,
    RAW_PREFIX, RAW_SCHEMA, WriterOptions, frames, topics,
};
pub use error::StorageError;
pub use hash::hash_file;
pub use labels::{GPS_LABEL_SCHEMA, label_channels};
pub use preview::{FrameContact, Preview, PreviewFrame, read_preview, read_preview_from};
pub use read::{TakeFile, read_take};
pub use recover::{
    Amended, ExtraChannel, REQUIRED_TOPICS, RecoverReport, VerifyReport, amend_take, recover,
    recover_with, verify, verify_with,
};
pub use review::{
    AnnotatorDay, AuditEntry, ClassStateCount, Cursor, Decision, EpisodeExtras, EpisodeFilter,
    EpisodeSort, EpisodeSummary, FrameRange, LabellingBacklog, MAX_FLAG_FILTER, MAX_TEXT_FILTER,
    ReasonCount, ReviewError, ReviewState, ReviewStats, Role, User,
};
pub use segments::{SEGMENT_INFO_SCHEMA, SegmentFrame, mask_png, segment_channels};
pub use source::{LocalFile, ReadAt};
pub use stream::{FrameStream, StoredFrame, stream_frames, stream_frames_from};
pub use uploads::{UploadCounts, UploadItem};

/// The catalog's file in a data directory.
pub fn catalog_path(data_dir: &std::path::Path) -> std::path::PathBuf {
    data_dir.join("catalog.sqlite")
}

/// Where a rig's episodes go.
pub fn episodes_dir(data_dir: &std::path::Path, rig: &str) -> std::path::PathBuf {
    data_dir.join("episodes").join(rig)
}
