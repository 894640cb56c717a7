//! Episode store errors.

/// What went wrong with the episode store.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// `[store]` cannot be used as written.
    #[error("store {url}: {reason}")]
    Config {
        /// The store's URL.
        url: String,
        /// Why.
        reason: String,
    },
    /// The object store refused or failed an operation.
    #[error("store {url}: {operation} {key}: {reason}")]
    Remote {
        /// The store's URL.
        url: String,
        /// What was being done.
        operation: &'static str,
        /// The object.
        key: String,
        /// What it said (with its causes).
        reason: String,
        /// The store no longer knows the multipart upload (start it again).
        upload_gone: bool,
    },
    /// An uploaded object (or its local file) is not the catalog's episode.
    #[error("store {key}: {found}, where the catalog has {expected}")]
    Mismatch {
        /// The object.
        key: String,
        /// The catalog's.
        expected: String,
        /// The object's.
        found: String,
    },
    /// A local episode file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The catalog failed.
    #[error(transparent)]
    Catalog(#[from] vrgps_storage::StorageError),
}

impl StoreError {
    pub(crate) fn io(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> StoreError + '_ {
        move |source| StoreError::Io { path: path.display().to_string(), source }
    }
}

/// An error with its causes, in one line (reqwest hides "connection refused" in its source).
pub(crate) fn with_causes(e: &dyn std::error::Error) -> String {
    let mut out = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        let more = c.to_string();
        if !out.contains(&more) {
            out.push_str(": ");
            out.push_str(&more);
        }
        cause = c.source();
    }
    out
}
