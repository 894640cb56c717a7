//! Storage errors.

/// What went wrong writing, reading or cataloguing an episode.
#[derive(Debug, thiserror::Error)]
pub enum StorageError {
    /// A file could not be created, written, renamed or read (a full or read-only disk).
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The MCAP library refused a record.
    #[error("mcap {path}: {reason}")]
    Mcap {
        /// The file.
        path: String,
        /// What it said.
        reason: String,
    },
    /// The catalog database failed.
    #[error("catalog: {0}")]
    Catalog(#[from] rusqlite::Error),
    /// The PostgreSQL catalog failed.
    #[error("catalog (PostgreSQL): {}", crate::catalog::postgres_reason(.0))]
    Postgres(#[from] postgres::Error),
    /// A catalog value is not what its column holds (a catalog edited by hand).
    #[error("catalog: {0}")]
    CatalogValue(String),
    /// The catalog cannot be opened as configured (its URL, its password, its server).
    #[error("catalog {url}: {reason}")]
    CatalogConfig {
        /// The catalog's URL (never its password).
        url: String,
        /// Why.
        reason: String,
    },
    /// A file has nothing readable.
    #[error("{path}: nothing readable: {reason}")]
    Unreadable {
        /// The file.
        path: String,
        /// Why.
        reason: String,
    },
    /// A finished file fails verification.
    #[error("{path} fails verification: {problems:?}")]
    Invalid {
        /// The file.
        path: String,
        /// Every problem found.
        problems: Vec<String>,
    },
}

impl StorageError {
    pub(crate) fn io(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> StorageError + '_ {
        move |source| StorageError::Io { path: path.display().to_string(), source }
    }

    pub(crate) fn mcap(
        path: &std::path::Path,
    ) -> impl FnOnce(mcap::McapError) -> StorageError + '_ {
        move |e| StorageError::Mcap { path: path.display().to_string(), reason: with_causes(&e) }
    }
}

/// An error's message with its causes (mcap's I/O error hides "No space left on device" in
/// its source).
fn with_causes(e: &dyn std::error::Error) -> String {
    let mut out = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        out.push_str(": ");
        out.push_str(&c.to_string());
        cause = c.source();
    }
    out
}
