//! The object store an episode store is: its settings, the S3 client, the start-up check,
//! an episode's upload (multipart, resumable) and its verification.

use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use bytes::Bytes;
use futures_util::{StreamExt as _, TryStreamExt as _};
use object_store::aws::{AmazonS3, AmazonS3Builder};
use object_store::multipart::{MultipartStore, PartId};
use object_store::path::Path as Key;
use object_store::{
    Attribute, Attributes, ClientOptions, ObjectStore, ObjectStoreExt as _, PutMultipartOptions,
    PutPayload, RetryConfig,
};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::error::{StoreError, with_causes};

/// `[store]`: where finished episodes go beyond the rig's disk.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StoreSettings {
    /// Empty: episodes stay in the data directory only. Otherwise `s3://BUCKET/PREFIX`.
    #[serde(default)]
    pub url: String,
    /// The S3 endpoint, `https://HOST:PORT` (else `AWS_ENDPOINT_URL`, else AWS). `http://`
    /// only on loopback.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub endpoint: Option<String>,
    /// The region (S3-compatible servers mostly ignore it).
    pub region: String,
    /// A PEM file of CA certificates the endpoint's certificate may chain to (a lab's own).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ca: Option<PathBuf>,
    /// Accept an `http://` endpoint off loopback (a private network, such as a compose
    /// file's); episodes and credentials' signatures then cross it in clear.
    #[serde(default)]
    pub allow_http: bool,
    /// Remove an episode's local file once its upload is confirmed.
    pub remove_local_after_upload: bool,
    /// Part size of an upload, MiB (at least 5).
    pub part_mib: u64,
    /// Parts of one upload in flight at once.
    pub parts_in_flight: usize,
    /// A failed episode is tried again after 1 s, doubling up to this, seconds.
    pub retry_max_s: u64,
    /// Each request's timeout, seconds (a part of `part_mib` must go through in it).
    pub request_timeout_s: u64,
}

impl Default for StoreSettings {
    fn default() -> StoreSettings {
        StoreSettings {
            url: String::new(),
            endpoint: None,
            region: "us-east-1".into(),
            ca: None,
            allow_http: false,
            remove_local_after_upload: false,
            part_mib: 8,
            parts_in_flight: 4,
            retry_max_s: 300,
            request_timeout_s: 60,
        }
    }
}

/// An object store of episodes: `s3://bucket/prefix` on an S3-compatible server.
#[derive(Debug, Clone)]
pub struct EpisodeStore {
    s3: Arc<AmazonS3>,
    url: String,
    prefix: String,
    settings: StoreSettings,
}

/// Whether `endpoint`'s host is loopback.
fn loopback(endpoint: &str) -> bool {
    let rest = endpoint.split_once("://").map_or(endpoint, |(_, r)| r);
    let host_port = rest.split('/').next().unwrap_or_default();
    let host = if let Some(v6) = host_port.strip_prefix('[') {
        v6.split(']').next().unwrap_or_default()
    } else {
        host_port.rsplit_once(':').map_or(host_port, |(h, _)| h)
    };
    host == "localhost" || host.parse::<std::net::IpAddr>().is_ok_and(|ip| ip.is_loopback())
}

impl EpisodeStore {
    /// The store `settings` name, or `None` when episodes stay local. Credentials come from
    /// the environment (`AWS_ACCESS_KEY_ID`, `AWS_SECRET_ACCESS_KEY`, …).
    pub fn open(settings: &StoreSettings) -> Result<Option<EpisodeStore>, StoreError> {
        EpisodeStore::open_with(settings, None)
    }

    /// As [`EpisodeStore::open`], with an access key and secret given rather than from the
    /// environment (tests, tools).
    pub fn open_with(
        settings: &StoreSettings,
        credentials: Option<(&str, &str)>,
    ) -> Result<Option<EpisodeStore>, StoreError> {
        if settings.url.is_empty() {
            return Ok(None);
        }
        let refused = |reason: String| StoreError::Config { url: settings.url.clone(), reason };
        let Some(rest) = settings.url.strip_prefix("s3://") else {
            return Err(refused("store.url is s3://BUCKET/PREFIX (or empty)".into()));
        };
        let (bucket, prefix) = rest.split_once('/').unwrap_or((rest, ""));
        if bucket.is_empty() {
            return Err(refused("no bucket in store.url".into()));
        }
        // reqwest's rustls finds the process's provider: ring, as for HTTPS and zenoh
        // (rustls marks ring's provider deprecated for want of post-quantum key exchange;
        // it is the one provider the rest of the process links).
        #[allow(deprecated)]
        let _ = rustls::crypto::ring::default_provider().install_default();
        let mut builder = AmazonS3Builder::from_env()
            .with_bucket_name(bucket)
            .with_region(&settings.region)
            .with_retry(RetryConfig {
                max_retries: 2,
                retry_timeout: Duration::from_secs(20),
                ..RetryConfig::default()
            });
        let endpoint = settings.endpoint.clone().or_else(|| std::env::var("AWS_ENDPOINT_URL").ok());
        let mut options = ClientOptions::new()
            .with_connect_timeout(Duration::from_secs(5))
            .with_timeout(Duration::from_secs(settings.request_timeout_s.max(5)));
        if let Some(endpoint) = &endpoint {
            if endpoint.starts_with("http://") {
                if !loopback(endpoint) && !settings.allow_http {
                    return Err(refused(format!(
                        "endpoint {endpoint}: http:// only on loopback (episodes would cross \
                         the network in clear); use https://, or allow_http = true on a \
                         private network"
                    )));
                }
                options = options.with_allow_http(true);
            }
            builder = builder.with_endpoint(endpoint);
        }
        if let Some((key, secret)) = credentials {
            builder = builder.with_access_key_id(key).with_secret_access_key(secret);
        }
        if let Some(ca) = &settings.ca {
            let pem =
                std::fs::read(ca).map_err(|e| refused(format!("ca {}: {e}", ca.display())))?;
            let certs = object_store::Certificate::from_pem_bundle(&pem)
                .map_err(|e| refused(format!("ca {}: {e}", ca.display())))?;
            for cert in certs {
                options = options.with_root_certificate(cert);
            }
        }
        let s3 =
            builder.with_client_options(options).build().map_err(|e| refused(with_causes(&e)))?;
        Ok(Some(EpisodeStore {
            s3: Arc::new(s3),
            url: settings.url.clone(),
            prefix: prefix.trim_matches('/').to_owned(),
            settings: settings.clone(),
        }))
    }

    /// The settings.
    pub fn settings(&self) -> &StoreSettings {
        &self.settings
    }

    /// The store's URL.
    pub fn url(&self) -> &str {
        &self.url
    }

    /// The object key of a file at `relative` in a data directory.
    pub fn key(&self, relative: &str) -> String {
        let relative = relative.trim_start_matches('/');
        if self.prefix.is_empty() {
            relative.to_owned()
        } else {
            format!("{}/{relative}", self.prefix)
        }
    }

    fn remote(&self, operation: &'static str, key: &str, e: &object_store::Error) -> StoreError {
        StoreError::Remote {
            url: self.url.clone(),
            operation,
            key: key.to_owned(),
            reason: with_causes(e),
            upload_gone: matches!(e, object_store::Error::NotFound { .. }),
        }
    }

    /// Checks at start-up that the store answers and that these credentials may list,
    /// write and delete under the prefix (a probe object, removed again).
    pub async fn check(&self, who: &str) -> Result<(), StoreError> {
        let probe = self.key(&format!(".vrgps-probe/{who}"));
        let key = Key::from(probe.as_str());
        self.s3
            .list_with_delimiter(Some(&Key::from(self.prefix.as_str())))
            .await
            .map_err(|e| self.remote("list", &self.prefix, &e))?;
        self.s3
            .put(&key, PutPayload::from_static(b"vrgps"))
            .await
            .map_err(|e| self.remote("put", &probe, &e))?;
        self.s3.delete(&key).await.map_err(|e| self.remote("delete", &probe, &e))?;
        Ok(())
    }

    /// Starts a multipart upload of `key`, the file's SHA-256 in its metadata.
    pub async fn start_upload(&self, key: &str, sha256: &str) -> Result<String, StoreError> {
        let mut attributes = Attributes::new();
        attributes.insert(Attribute::Metadata("sha256".into()), sha256.to_owned().into());
        let options = PutMultipartOptions { attributes, ..Default::default() };
        self.s3
            .create_multipart_opts(&Key::from(key), options)
            .await
            .map_err(|e| self.remote("start upload", key, &e))
    }

    /// Uploads one part (index from 0); its ETag.
    pub async fn put_part(
        &self,
        key: &str,
        upload: &str,
        index: usize,
        bytes: Bytes,
    ) -> Result<String, StoreError> {
        let id = upload.to_owned();
        self.s3
            .put_part(&Key::from(key), &id, index, PutPayload::from_bytes(bytes))
            .await
            .map(|p| p.content_id)
            .map_err(|e| self.remote("upload part", key, &e))
    }

    /// Completes an upload from its parts' ETags in order; the object's ETag, if the store
    /// gave one.
    pub async fn complete(
        &self,
        key: &str,
        upload: &str,
        etags: Vec<String>,
    ) -> Result<Option<String>, StoreError> {
        let parts = etags.into_iter().map(|content_id| PartId { content_id }).collect();
        self.s3
            .complete_multipart(&Key::from(key), &upload.to_owned(), parts)
            .await
            .map(|done| done.e_tag)
            .map_err(|e| self.remote("complete upload", key, &e))
    }

    /// Abandons an upload (its parts are freed).
    pub async fn abort(&self, key: &str, upload: &str) -> Result<(), StoreError> {
        self.s3
            .abort_multipart(&Key::from(key), &upload.to_owned())
            .await
            .map_err(|e| self.remote("abort upload", key, &e))
    }

    /// The SHA-256 of the object at `key` and its size, read back whole, hex: ranges of
    /// `part_mib` fetched `parts_in_flight` at a time and hashed in order (at most that
    /// many ranges held).
    pub async fn sha256(&self, key: &str) -> Result<(String, u64), StoreError> {
        let size = self.size(key).await?;
        if size == 0 {
            return Ok((hex(&Sha256::digest(b"")), 0));
        }
        let ranges = crate::plan::parts(size, self.settings.part_mib.saturating_mul(1 << 20));
        let mut reads = futures_util::stream::iter(ranges)
            .map(|r| self.read_range(key, r))
            .buffered(self.settings.parts_in_flight.max(1));
        let mut hasher = Sha256::new();
        let mut read = 0u64;
        while let Some(bytes) = reads.next().await {
            let bytes = bytes?;
            read += bytes.len() as u64;
            hasher.update(&bytes);
        }
        Ok((hex(&hasher.finalize()), read))
    }

    /// The size of the object at `key`.
    pub async fn size(&self, key: &str) -> Result<u64, StoreError> {
        let meta = self.s3.head(&Key::from(key)).await.map_err(|e| self.remote("head", key, &e))?;
        Ok(meta.size)
    }

    /// Bytes `range` of the object at `key`.
    pub async fn read_range(&self, key: &str, range: Range<u64>) -> Result<Bytes, StoreError> {
        self.s3
            .get_range(&Key::from(key), range)
            .await
            .map_err(|e| self.remote("read range", key, &e))
    }

    /// Writes `bytes` at `key` in one request (manifests, the benchmark's baseline).
    pub async fn put(&self, key: &str, bytes: Bytes) -> Result<(), StoreError> {
        self.s3
            .put(&Key::from(key), PutPayload::from_bytes(bytes))
            .await
            .map(|_| ())
            .map_err(|e| self.remote("put", key, &e))
    }

    /// Writes the local file at `path` to `key` (one request up to a part's size, else a
    /// multipart upload of `part_mib` parts, `parts_in_flight` at once, abandoned on
    /// failure), with `metadata`; its size. The object appears whole or not at all.
    pub async fn put_file(
        &self,
        key: &str,
        path: &Path,
        metadata: &[(&str, &str)],
    ) -> Result<u64, StoreError> {
        let size = std::fs::metadata(path).map_err(StoreError::io(path))?.len();
        let mut attributes = Attributes::new();
        for (name, value) in metadata {
            attributes
                .insert(Attribute::Metadata((*name).to_owned().into()), (*value).to_owned().into());
        }
        let part_bytes = self.settings.part_mib.saturating_mul(1 << 20);
        if size <= part_bytes {
            let bytes = read_part(path, 0..size)?;
            let options = object_store::PutOptions { attributes, ..Default::default() };
            self.s3
                .put_opts(&Key::from(key), PutPayload::from_bytes(bytes), options)
                .await
                .map_err(|e| self.remote("put", key, &e))?;
            return Ok(size);
        }
        let options = PutMultipartOptions { attributes, ..Default::default() };
        let upload = self
            .s3
            .create_multipart_opts(&Key::from(key), options)
            .await
            .map_err(|e| self.remote("start upload", key, &e))?;
        let ranges = crate::plan::parts(size, part_bytes);
        let etags: Result<Vec<String>, StoreError> = futures_util::stream::iter(ranges)
            .enumerate()
            .map(|(i, range)| {
                let upload = &upload;
                async move {
                    let bytes = read_part(path, range)?;
                    self.put_part(key, upload, i, bytes).await
                }
            })
            .buffered(self.settings.parts_in_flight.max(1))
            .try_collect()
            .await;
        let done = match etags {
            Ok(etags) => self.complete(key, &upload, etags).await.map(|_| ()),
            Err(e) => Err(e),
        };
        if let Err(e) = done {
            let _ = self.abort(key, &upload).await;
            return Err(e);
        }
        Ok(size)
    }

    /// The object at `key`, whole, or `None` when there is none (small objects: records,
    /// manifests).
    pub async fn get(&self, key: &str) -> Result<Option<Bytes>, StoreError> {
        match self.s3.get(&Key::from(key)).await {
            Ok(found) => found.bytes().await.map(Some).map_err(|e| self.remote("get", key, &e)),
            Err(object_store::Error::NotFound { .. }) => Ok(None),
            Err(e) => Err(self.remote("get", key, &e)),
        }
    }

    /// Removes the object at `key`.
    pub async fn delete(&self, key: &str) -> Result<(), StoreError> {
        self.s3.delete(&Key::from(key)).await.map_err(|e| self.remote("delete", key, &e))
    }

    /// The keys under `prefix` (relative to the store's own prefix), sorted.
    pub async fn list(&self, prefix: &str) -> Result<Vec<String>, StoreError> {
        let under = self.key(prefix);
        let mut keys: Vec<String> = self
            .s3
            .list(Some(&Key::from(under.as_str())))
            .map_ok(|m| m.location.to_string())
            .try_collect()
            .await
            .map_err(|e| self.remote("list", &under, &e))?;
        keys.sort();
        Ok(keys)
    }
}

/// Lower-case hex.
pub(crate) fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// The SHA-256 (hex) of the file at `path` and the MD5 of each of its `parts`, in one
/// pass: what the catalog says of the file and what the store says of the object it
/// assembled from those parts, both from the bytes on this disk.
pub(crate) fn local_digests(
    path: &Path,
    parts: &[Range<u64>],
) -> Result<(String, Vec<[u8; 16]>), StoreError> {
    use md5::Digest as _;
    use std::io::Read as _;
    let mut file = std::fs::File::open(path).map_err(StoreError::io(path))?;
    let mut whole = Sha256::new();
    let mut md5s = Vec::with_capacity(parts.len());
    let mut buf = vec![0u8; 1 << 20];
    for range in parts {
        let mut part = md5::Md5::new();
        let mut left = range.end - range.start;
        while left > 0 {
            let n = usize::try_from(left).unwrap_or(usize::MAX).min(buf.len());
            file.read_exact(&mut buf[..n]).map_err(StoreError::io(path))?;
            whole.update(&buf[..n]);
            part.update(&buf[..n]);
            left -= n as u64;
        }
        md5s.push(part.finalize().into());
    }
    Ok((hex(&whole.finalize()), md5s))
}

/// Reads bytes `range` of the file at `path`.
pub(crate) fn read_part(path: &Path, range: Range<u64>) -> Result<Bytes, StoreError> {
    use std::os::unix::fs::FileExt as _;
    let file = std::fs::File::open(path).map_err(StoreError::io(path))?;
    let mut buf = vec![0u8; usize::try_from(range.end - range.start).unwrap_or(0)];
    file.read_exact_at(&mut buf, range.start).map_err(StoreError::io(path))?;
    Ok(Bytes::from(buf))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn http_is_for_loopback_only() {
        assert!(loopback("http://127.0.0.1:9000"));
        assert!(loopback("http://localhost:9000/"));
        assert!(loopback("http://[::1]:9000"));
        assert!(!loopback("http://10.0.0.2:9000"));
        assert!(!loopback("http://store.lab"));
        let settings = StoreSettings {
            url: "s3://episodes/lab".into(),
            endpoint: Some("http://10.0.0.2:9000".into()),
            ..StoreSettings::default()
        };
        let err = EpisodeStore::open(&settings).expect_err("refused");
        assert!(err.to_string().contains("only on loopback"), "{err}");
        assert!(EpisodeStore::open(&StoreSettings::default()).expect("local").is_none());
        let bad = StoreSettings { url: "gs://x".into(), ..StoreSettings::default() };
        assert!(EpisodeStore::open(&bad).is_err());
    }

    #[test]
    fn keys_are_the_data_directorys_paths_under_the_prefix() {
        let settings = StoreSettings {
            url: "s3://episodes/lab-a/".into(),
            endpoint: Some("http://127.0.0.1:1".into()),
            ..StoreSettings::default()
        };
        let store = EpisodeStore::open(&settings).expect("open").expect("store");
        assert_eq!(store.key("episodes/rig-1/x.mcap"), "lab-a/episodes/rig-1/x.mcap");
    }
}
