//! An object in the store as a [`ReadAt`]: each read is one ranged GET. For the blocking
//! readers of `vrgps-storage` (previews, exports), called off the async threads.

use bytes::Bytes;
use vrgps_storage::{ReadAt, StorageError};

use crate::store::EpisodeStore;

/// An episode's object, read by ranges.
pub struct RemoteEpisode {
    store: EpisodeStore,
    key: String,
    size: u64,
    runtime: tokio::runtime::Handle,
}

impl RemoteEpisode {
    /// The object at `key` (its size asked once), read on `runtime`. Not on an async
    /// thread: every read blocks until its range arrives.
    pub fn open(
        store: &EpisodeStore,
        key: &str,
        runtime: tokio::runtime::Handle,
    ) -> Result<RemoteEpisode, crate::StoreError> {
        let size = runtime.block_on(store.size(key))?;
        Ok(RemoteEpisode { store: store.clone(), key: key.to_owned(), size, runtime })
    }
}

impl ReadAt for RemoteEpisode {
    fn size(&self) -> Result<u64, StorageError> {
        Ok(self.size)
    }

    fn read_at(&self, offset: u64, len: usize) -> Result<Bytes, StorageError> {
        let end = offset.saturating_add(len as u64);
        if end > self.size {
            return Err(StorageError::Unreadable {
                path: self.name(),
                reason: format!("a read to {end} past the object's {} bytes", self.size),
            });
        }
        let bytes = self
            .runtime
            .block_on(self.store.read_range(&self.key, offset..end))
            .map_err(|e| StorageError::Unreadable { path: self.name(), reason: e.to_string() })?;
        if bytes.len() != len {
            return Err(StorageError::Unreadable {
                path: self.name(),
                reason: format!("{} bytes where {len} were asked for", bytes.len()),
            });
        }
        Ok(bytes)
    }

    fn name(&self) -> String {
        format!("{}/{}", self.store.url().trim_end_matches('/'), self.key)
    }
}
