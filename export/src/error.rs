//! Export errors.

/// What stops an export.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// The catalog or an episode file could not be read.
    #[error(transparent)]
    Storage(#[from] vrgps_storage::StorageError),
    /// A file of the export could not be written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The output directory holds an export made with other options or other episodes.
    #[error(
        "{dir} holds another export (its plan {found} is not this one's {wanted}): use an empty directory or store prefix"
    )]
    OtherExport {
        /// The directory.
        dir: String,
        /// The fingerprint found there.
        found: String,
        /// This export's.
        wanted: String,
    },
    /// Where the export is kept (the lab's object store) failed.
    #[error("{name}: {reason}")]
    Destination {
        /// The destination (`s3://bucket/prefix`).
        name: String,
        /// What failed.
        reason: String,
    },
    /// The options make no sense.
    #[error("invalid export options: {0}")]
    Options(String),
    /// An episode cannot be exported (no camera description, say).
    #[error("episode {episode}: {reason}")]
    Episode {
        /// The episode.
        episode: String,
        /// Why.
        reason: String,
    },
    /// The Rerun SDK refused (`--format rerun`).
    #[error("rerun: {0}")]
    Rerun(String),
    /// A worker thread died.
    #[error("an export worker stopped: {0}")]
    Worker(String),
}

impl ExportError {
    pub(crate) fn io(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> ExportError + '_ {
        move |source| ExportError::Io { path: path.display().to_string(), source }
    }
}
