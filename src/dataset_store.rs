//! `vrgps export --out s3://BUCKET/PREFIX`: the dataset kept in the lab's object store.
//! Shards are made in a staging folder on this machine; each finished one is uploaded
//! (multipart for a tar shard, an object per file of a folder shard), then its progress
//! record under `PREFIX/.progress/`, and the staged files are removed. The manifest goes
//! last. The objects under the prefix are then the files of a folder export, byte for byte.

use std::path::Path;

use vrgps_export::{Destination, ExportError, ShardRecord};
use vrgps_store::EpisodeStore;

/// Where the plan's fingerprint and the shards' records are kept, under the prefix.
const PROGRESS: &str = ".progress";

/// A dataset prefix in an object store.
pub(crate) struct StoreDestination {
    store: EpisodeStore,
    runtime: tokio::runtime::Handle,
}

impl StoreDestination {
    /// The store at `store`'s URL, its requests run on `runtime`.
    pub(crate) fn new(store: EpisodeStore, runtime: tokio::runtime::Handle) -> StoreDestination {
        StoreDestination { store, runtime }
    }

    fn fail(&self, e: impl std::fmt::Display) -> ExportError {
        ExportError::Destination { name: self.store.url().to_owned(), reason: e.to_string() }
    }

    fn get(&self, relative: &str) -> Result<Option<Vec<u8>>, ExportError> {
        let key = self.store.key(relative);
        let found = self.runtime.block_on(self.store.get(&key)).map_err(|e| self.fail(e))?;
        Ok(found.map(|b| b.to_vec()))
    }

    fn put(&self, relative: &str, bytes: &[u8]) -> Result<(), ExportError> {
        let key = self.store.key(relative);
        let bytes = bytes::Bytes::copy_from_slice(bytes);
        self.runtime.block_on(self.store.put(&key, bytes)).map_err(|e| self.fail(e))
    }

    /// The keys under `relative`, relative to the prefix.
    fn list(&self, relative: &str) -> Result<Vec<String>, ExportError> {
        let base = self.store.key("");
        let keys = self.runtime.block_on(self.store.list(relative)).map_err(|e| self.fail(e))?;
        Ok(keys
            .into_iter()
            .map(|k| k.strip_prefix(&base).unwrap_or(&k).trim_start_matches('/').to_owned())
            .collect())
    }
}

impl Destination for StoreDestination {
    fn name(&self) -> String {
        self.store.url().to_owned()
    }

    fn plan(&self) -> Result<Option<String>, ExportError> {
        let found = self.get(&format!("{PROGRESS}/plan.json"))?;
        Ok(found.map(|b| String::from_utf8_lossy(&b).trim().to_owned()))
    }

    fn foreign(&self, ours: &dyn Fn(&str) -> bool) -> Result<bool, ExportError> {
        Ok(self.list("")?.iter().any(|key| {
            let first = key.split('/').next().unwrap_or_default();
            let shard = first.strip_suffix(".tar").unwrap_or(first);
            // `.vrgps-probe/`: another worker's start-up check, there for a moment.
            first != PROGRESS && first != ".vrgps-probe" && !ours(shard)
        }))
    }

    fn set_plan(&self, fingerprint: &str) -> Result<(), ExportError> {
        self.put(&format!("{PROGRESS}/plan.json"), fingerprint.as_bytes())
    }

    fn record(&self, name: &str) -> Result<Option<Vec<u8>>, ExportError> {
        self.get(&format!("{PROGRESS}/{name}.json"))
    }

    fn whole(&self, record: &ShardRecord) -> Result<bool, ExportError> {
        let bytes = if record.path.ends_with(".tar") {
            let key = self.store.key(&record.path);
            match self.runtime.block_on(self.store.size(&key)) {
                Ok(size) => size,
                Err(vrgps_store::StoreError::Remote { upload_gone: true, .. }) => return Ok(false),
                Err(e) => return Err(self.fail(e)),
            }
        } else {
            let mut bytes = 0u64;
            for key in self.list(&record.path)? {
                let key = self.store.key(&key);
                bytes += self.runtime.block_on(self.store.size(&key)).map_err(|e| self.fail(e))?;
            }
            bytes
        };
        Ok(bytes == record.bytes)
    }

    fn keep(
        &self,
        staging: &Path,
        record: &ShardRecord,
        progress: &[u8],
    ) -> Result<(), ExportError> {
        let path = record.path.as_str();
        let local = staging.join(path);
        let mut files = Vec::new();
        if local.is_dir() {
            let entries = std::fs::read_dir(&local).map_err(io(&local))?;
            for e in entries.filter_map(Result::ok) {
                files.push((format!("{path}/{}", e.file_name().to_string_lossy()), e.path()));
            }
            files.sort();
        } else {
            files.push((path.to_owned(), local.clone()));
        }
        let metadata = [("xxh3-128", record.xxh3_128.as_str())];
        for (relative, file) in &files {
            let key = self.store.key(relative);
            // A tar shard's whole-file hash in its metadata; a folder's files carry the
            // shard's digest (over every file), as the record says.
            self.runtime
                .block_on(self.store.put_file(&key, file, &metadata))
                .map_err(|e| self.fail(e))?;
        }
        self.put(&format!("{PROGRESS}/{}.json", record.name), progress)?;
        let removed = if local.is_dir() {
            std::fs::remove_dir_all(&local)
        } else {
            std::fs::remove_file(&local)
        };
        removed.map_err(io(&local))
    }

    fn manifest(&self, bytes: &[u8]) -> Result<(), ExportError> {
        self.put("manifest.json", bytes)
    }
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> ExportError + '_ {
    move |source| ExportError::Io { path: path.display().to_string(), source }
}
