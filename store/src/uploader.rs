//! The background uploader of a rig server: each finished, labelled episode of its rigs
//! goes to the object store in parts, is read back and checked against the catalog's
//! SHA-256, and only then counts as uploaded. Every step is in the catalog (the upload's
//! id, each confirmed part), so a server killed mid-upload resumes where it was; a store
//! that fails is tried again with backoff while recording goes on (takes stay local and
//! queue).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use futures_util::StreamExt as _;
use vrgps_storage::{Catalog, UploadItem};

use crate::error::StoreError;
use crate::plan;
use crate::store::{EpisodeStore, local_digests, read_part};

/// What the uploader reports, for `/metrics`.
pub trait UploadObserver: Send + Sync {
    /// An episode's upload was confirmed: its bytes and how long it took.
    fn uploaded(&self, bytes: u64, seconds: f64);
    /// A part went through: its bytes.
    fn part(&self, bytes: u64);
    /// An attempt failed (it will be tried again).
    fn failed(&self);
    /// The rigs' episodes not uploaded yet, and uploaded.
    fn queue(&self, pending: u64, uploaded: u64);
}

/// The uploader of one server's rigs.
pub struct Uploader {
    /// The store.
    pub store: EpisodeStore,
    /// The catalog (its own connection).
    pub catalog: Arc<Mutex<Catalog>>,
    /// Where the episode files are.
    pub data_dir: PathBuf,
    /// The rigs whose episodes this server uploads.
    pub rigs: Vec<String>,
    /// Upload only labelled episodes (the server labels before it uploads).
    pub labelled_only: bool,
    /// Where events go.
    pub observer: Arc<dyn UploadObserver>,
    /// How often the catalog is asked for new work.
    pub poll: Duration,
}

fn now_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| i64::try_from(d.as_nanos()).unwrap_or(i64::MAX))
        .unwrap_or(0)
}

impl Uploader {
    /// Runs `f` on the catalog off the async threads.
    async fn catalog<T: Send + 'static>(
        &self,
        f: impl FnOnce(&mut Catalog) -> Result<T, vrgps_storage::StorageError> + Send + 'static,
    ) -> Result<T, StoreError> {
        let catalog = self.catalog.clone();
        tokio::task::spawn_blocking(move || {
            let mut c = catalog.lock().map_err(|_| {
                vrgps_storage::StorageError::CatalogValue("the catalog lock is poisoned".into())
            })?;
            f(&mut c)
        })
        .await
        .map_err(|e| {
            StoreError::Catalog(vrgps_storage::StorageError::CatalogValue(format!(
                "catalog task: {e}"
            )))
        })?
        .map_err(StoreError::Catalog)
    }

    /// Uploads until `shutdown` resolves (an upload under way is left to resume).
    pub async fn run(self, shutdown: impl std::future::Future<Output = ()>) {
        tokio::pin!(shutdown);
        let first = Duration::from_secs(1);
        let max = Duration::from_secs(self.store.settings().retry_max_s.max(1));
        let mut retry_at: HashMap<String, Instant> = HashMap::new();
        loop {
            let rigs = self.rigs.clone();
            let labelled_only = self.labelled_only;
            let queue = self.catalog(move |c| c.upload_queue(&rigs, labelled_only, 64)).await;
            self.report_counts().await;
            let queue = match queue {
                Ok(q) => q,
                Err(e) => {
                    tracing::warn!("uploads: {e}");
                    Vec::new()
                }
            };
            for item in queue {
                let now = Instant::now();
                if retry_at.get(&item.id).is_some_and(|at| *at > now) {
                    continue;
                }
                let started = Instant::now();
                let attempt = tokio::select! {
                    r = self.upload(&item) => r,
                    () = &mut shutdown => return,
                };
                match attempt {
                    Ok(bytes) => {
                        retry_at.remove(&item.id);
                        self.observer.uploaded(bytes, started.elapsed().as_secs_f64());
                        tracing::info!(episode = item.id, bytes, "uploaded and verified");
                    }
                    Err(e) => {
                        self.observer.failed();
                        let restart = matches!(
                            &e,
                            StoreError::Mismatch { .. }
                                | StoreError::Remote { upload_gone: true, .. }
                                | StoreError::Remote { operation: "complete upload", .. }
                        );
                        let reason = e.to_string();
                        let id = item.id.clone();
                        let recorded =
                            self.catalog(move |c| c.upload_failed(&id, &reason, restart)).await;
                        if let Err(r) = recorded {
                            tracing::warn!(episode = item.id, "uploads: {r}");
                        }
                        let wait = plan::backoff(item.attempts + 1, first, max);
                        retry_at.insert(item.id.clone(), Instant::now() + wait);
                        tracing::warn!(
                            episode = item.id,
                            retry_in_s = wait.as_secs(),
                            "upload failed: {e}"
                        );
                    }
                }
            }
            self.report_counts().await;
            tokio::select! {
                () = tokio::time::sleep(self.poll) => {}
                () = &mut shutdown => return,
            }
        }
    }

    /// Tells the observer how many episodes wait and how many are uploaded.
    async fn report_counts(&self) {
        let rigs = self.rigs.clone();
        if let Ok(counts) = self.catalog(move |c| c.upload_counts(&rigs)).await {
            self.observer.queue(counts.pending, counts.uploaded);
        }
    }

    /// Uploads one episode (resuming its upload under way), verifies it, records it; the
    /// bytes uploaded.
    async fn upload(&self, item: &UploadItem) -> Result<u64, StoreError> {
        let key = self.store.key(&item.file_path);
        let path = self.data_dir.join(&item.file_path);
        let size = std::fs::metadata(&path).map_err(StoreError::io(&path))?.len();
        if size != item.size_bytes {
            return Err(StoreError::Mismatch {
                key: path.display().to_string(),
                expected: format!("{} bytes", item.size_bytes),
                found: format!("the local file has {size} bytes"),
            });
        }
        let ranges = plan::parts(size, self.store.settings().part_mib.saturating_mul(1 << 20));
        let (upload, done) = match &item.multipart_id {
            Some(upload) => {
                let id = item.id.clone();
                (upload.clone(), self.catalog(move |c| c.upload_parts(&id)).await?)
            }
            None => {
                let upload = self.store.start_upload(&key, &item.sha256).await?;
                let (id, u) = (item.id.clone(), upload.clone());
                self.catalog(move |c| c.upload_started(&id, &u)).await?;
                (upload, Vec::new())
            }
        };
        let mut etags: Vec<Option<String>> = vec![None; ranges.len()];
        for (part, etag) in &done {
            if let Some(slot) = etags.get_mut(*part as usize) {
                *slot = Some(etag.clone());
            }
        }
        // The local file's digests, read beside the parts' upload: its SHA-256 for the
        // catalog's, its parts' MD5s for the ETag the store gives what it assembled.
        let digests = {
            let (file, ranges) = (path.clone(), ranges.clone());
            tokio::task::spawn_blocking(move || local_digests(&file, &ranges))
        };
        let done_parts: Vec<u32> = done.iter().map(|(p, _)| *p).collect();
        let missing = plan::missing(ranges.len(), &done_parts);
        let in_flight = self.store.settings().parts_in_flight.max(1);
        let mut uploads = futures_util::stream::iter(missing)
            .map(|i| self.put_part(item, &key, &upload, &path, i, ranges[i].clone()))
            .buffer_unordered(in_flight);
        while let Some(result) = uploads.next().await {
            let (i, etag) = result?;
            etags[i] = Some(etag);
        }
        drop(uploads);
        let etags: Vec<String> = etags.into_iter().flatten().collect();
        let object_etag = match self.store.complete(&key, &upload, etags).await {
            Ok(etag) => etag,
            Err(e) => {
                let _ = self.store.abort(&key, &upload).await;
                return Err(e);
            }
        };
        let (sha256, md5s) = digests.await.map_err(|e| StoreError::Io {
            path: path.display().to_string(),
            source: std::io::Error::other(e.to_string()),
        })??;
        let mismatch = |found: String| StoreError::Mismatch {
            key: key.clone(),
            expected: format!("SHA-256 {}", item.sha256),
            found,
        };
        if sha256 != item.sha256 {
            // The local file is no longer what was catalogued: neither copy is the episode.
            let _ = self.store.delete(&key).await;
            return Err(mismatch(format!("the local file's SHA-256 is {sha256}")));
        }
        // The store's ETag of the assembled object is a digest of the bytes it holds, where
        // it has the multipart-MD5 shape; else the object is read back and hashed.
        match object_etag.filter(|e| plan::is_multipart_md5_etag(e)) {
            Some(etag) => {
                let expected = plan::multipart_etag(&md5s);
                if etag.trim_matches('"') != expected {
                    let _ = self.store.delete(&key).await;
                    return Err(mismatch(format!(
                        "the object's ETag is {etag}, not the local parts' {expected}"
                    )));
                }
            }
            None => {
                let (stored_sha256, stored) = self.store.sha256(&key).await?;
                if stored_sha256 != item.sha256 || stored != size {
                    let _ = self.store.delete(&key).await;
                    return Err(mismatch(format!(
                        "the object read back has SHA-256 {stored_sha256} ({stored} bytes)"
                    )));
                }
            }
        }
        let (id, k) = (item.id.clone(), key.clone());
        self.catalog(move |c| c.upload_done(&id, &k, now_ns())).await?;
        if self.store.settings().remove_local_after_upload {
            self.remove_local(item, &path).await?;
        }
        Ok(size)
    }

    /// Reads and uploads part `i`, then records it.
    async fn put_part(
        &self,
        item: &UploadItem,
        key: &str,
        upload: &str,
        path: &Path,
        i: usize,
        range: std::ops::Range<u64>,
    ) -> Result<(usize, String), StoreError> {
        let file = path.to_owned();
        let bytes =
            tokio::task::spawn_blocking(move || read_part(&file, range)).await.map_err(|e| {
                StoreError::Io {
                    path: path.display().to_string(),
                    source: std::io::Error::other(e.to_string()),
                }
            })??;
        let len = bytes.len() as u64;
        let etag = self.store.put_part(key, upload, i, bytes).await?;
        self.observer.part(len);
        let (id, e) = (item.id.clone(), etag.clone());
        let part = u32::try_from(i).unwrap_or(u32::MAX);
        self.catalog(move |c| c.upload_part(&id, part, &e)).await?;
        Ok((i, etag))
    }

    /// Removes the local file of a confirmed upload, and says so in the catalog.
    async fn remove_local(&self, item: &UploadItem, path: &Path) -> Result<(), StoreError> {
        match std::fs::remove_file(path) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(StoreError::io(path)(e)),
        }
        let id = item.id.clone();
        self.catalog(move |c| c.local_removed(&id, now_ns())).await
    }
}
