//! The uploader against a real S3-compatible server (`s3s-fs`) and a real catalog:
//! uploads verified (the objects hashed here against the catalog's SHA-256, a corrupt part
//! caught by the object's ETag), resumed after a kill, through a store that goes away and
//! comes back, and the start-up check's errors.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use sha2::{Digest, Sha256};
use vrgps_storage::{Catalog, EpisodeFacts, EpisodeStats, Finished, LabelRecord};
use vrgps_store::{EpisodeStore, StoreSettings, UploadObserver, Uploader};
use vrgps_testkit::{ACCESS_KEY, S3Server, SECRET_KEY};

const BUCKET: &str = "episodes";

#[derive(Default)]
struct Counts {
    uploaded: AtomicU64,
    part_bytes: AtomicU64,
    failed: AtomicU64,
    pending: AtomicU64,
}

impl UploadObserver for Counts {
    fn uploaded(&self, _bytes: u64, _seconds: f64) {
        self.uploaded.fetch_add(1, Ordering::SeqCst);
    }
    fn part(&self, bytes: u64) {
        self.part_bytes.fetch_add(bytes, Ordering::SeqCst);
    }
    fn failed(&self) {
        self.failed.fetch_add(1, Ordering::SeqCst);
    }
    fn queue(&self, pending: u64, _uploaded: u64) {
        self.pending.store(pending, Ordering::SeqCst);
    }
}

fn settings(s3: &S3Server) -> StoreSettings {
    StoreSettings {
        url: format!("s3://{BUCKET}/lab"),
        endpoint: Some(s3.endpoint()),
        part_mib: 5,
        ..StoreSettings::default()
    }
}

fn store(s3: &S3Server) -> EpisodeStore {
    EpisodeStore::open_with(&settings(s3), Some((ACCESS_KEY, SECRET_KEY)))
        .expect("open")
        .expect("a store")
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

/// A data directory with `n` finished, labelled episodes of rig-1, each a file of
/// `bytes` pseudo-random bytes; their ids.
fn episodes(dir: &std::path::Path, n: usize, bytes: usize) -> Vec<String> {
    let mut c = Catalog::open(&vrgps_storage::catalog_path(dir)).expect("catalog");
    let mut ids = Vec::new();
    for i in 0..n {
        let id = format!("rig-1-100-t{i:03}");
        let rel = format!("episodes/rig-1/{id}.mcap");
        let path = dir.join(&rel);
        std::fs::create_dir_all(path.parent().expect("dir")).expect("mkdir");
        let mut state = 0x9e37_79b9_7f4a_7c15u64 ^ i as u64;
        let data: Vec<u8> = (0..bytes)
            .map(|_| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                state as u8
            })
            .collect();
        std::fs::write(&path, &data).expect("write");
        let sha = hex(&Sha256::digest(&data));
        let facts = EpisodeFacts {
            episode_id: id.clone(),
            rig: "rig-1".into(),
            take: i as u32 + 1,
            object_id: "obj".into(),
            part_class: "lid".into(),
            view_index: 0,
            annotator: "ann".into(),
            camera_serial: String::new(),
            headset_device: String::new(),
            started_host_ns: 1_000 + i as i64,
            calibration_id: String::new(),
        };
        c.begin(&facts, &rel).expect("begin");
        let finished = Finished {
            path: path.clone(),
            size_bytes: data.len() as u64,
            sha256: sha.clone(),
            stats: EpisodeStats { frames: 1, messages: 1, first_ns: None, last_ns: None },
        };
        c.finish(&id, "complete", "pinch", &rel, &finished, None).expect("finish");
        let labels = LabelRecord {
            size_bytes: data.len() as u64,
            sha256: &sha,
            summary_json: "{}",
            labelled_ns: 1,
            qa_score: 1.0,
            qa_flags: "",
            dropped_frames: 0,
        };
        c.set_labels(&id, &labels).expect("labels");
        ids.push(id);
    }
    ids
}

fn uploader(s3: &S3Server, dir: &std::path::Path, counts: Arc<Counts>) -> Uploader {
    uploader_with(store(s3), dir, counts)
}

fn uploader_with(store: EpisodeStore, dir: &std::path::Path, counts: Arc<Counts>) -> Uploader {
    let catalog = Catalog::open(&vrgps_storage::catalog_path(dir)).expect("catalog");
    Uploader {
        store,
        catalog: Arc::new(Mutex::new(catalog)),
        data_dir: dir.to_owned(),
        rigs: vec!["rig-1".into()],
        labelled_only: true,
        observer: counts,
        poll: Duration::from_millis(100),
    }
}

/// Runs `uploader` until `done` or `within` passes.
async fn run_until(uploader: Uploader, within: Duration, done: impl Fn() -> bool) {
    let stop = Arc::new(tokio::sync::Notify::new());
    let task = tokio::spawn({
        let stop = stop.clone();
        async move { uploader.run(async move { stop.notified().await }).await }
    });
    let deadline = Instant::now() + within;
    while !done() && Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    stop.notify_one();
    task.await.expect("uploader");
}

fn uploaded_rows(dir: &std::path::Path) -> Vec<(String, Option<String>)> {
    let c = Catalog::open(&vrgps_storage::catalog_path(dir)).expect("catalog");
    c.episodes()
        .expect("rows")
        .into_iter()
        .map(|e| (e.id.clone(), c.object_key(&e.id).expect("key")))
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_episode_is_uploaded_once_and_its_object_hashes_to_the_catalogs_sha256() {
    let s3 = S3Server::start(BUCKET);
    let dir = tempfile::tempdir().expect("tempdir");
    let ids = episodes(dir.path(), 3, 12 << 20);
    store(&s3).check("test").await.expect("the start-up check passes");
    let counts = Arc::new(Counts::default());
    run_until(uploader(&s3, dir.path(), counts.clone()), Duration::from_secs(60), || {
        counts.uploaded.load(Ordering::SeqCst) == 3
    })
    .await;
    assert_eq!(counts.uploaded.load(Ordering::SeqCst), 3);
    let c = Catalog::open(&vrgps_storage::catalog_path(dir.path())).expect("catalog");
    for id in &ids {
        let row = c.episode(id).expect("db").expect("row");
        let key = c.object_key(id).expect("db").expect("uploaded");
        assert_eq!(key, format!("lab/episodes/rig-1/{id}.mcap"));
        // The server's own file of the object, hashed here.
        let stored = std::fs::read(s3.object_file(BUCKET, &key)).expect("object");
        assert_eq!(Some(hex(&Sha256::digest(&stored))), row.sha256, "{id}");
        assert!(dir.path().join(&row.file_path).exists(), "kept locally by default");
    }
    let objects = s3.objects(BUCKET);
    assert_eq!(objects.len(), 3, "one object per episode: {objects:?}");
    assert_eq!(c.upload_counts(&["rig-1".into()]).expect("counts").pending, 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_upload_killed_after_its_first_part_resumes_with_the_rest() {
    let s3 = S3Server::start(BUCKET);
    let dir = tempfile::tempdir().expect("tempdir");
    let ids = episodes(dir.path(), 1, 16 << 20);
    let id = &ids[0];
    // A server that died after one part: the upload's id and that part are in the catalog.
    let store = store(&s3);
    let key = store.key(&format!("episodes/rig-1/{id}.mcap"));
    let mut c = Catalog::open(&vrgps_storage::catalog_path(dir.path())).expect("catalog");
    let item = c.upload_queue(&["rig-1".into()], true, 10).expect("queue").remove(0);
    let upload = store.start_upload(&key, &item.sha256).await.expect("start");
    c.upload_started(id, &upload).expect("record");
    let bytes = std::fs::read(dir.path().join(&item.file_path)).expect("file");
    let first = bytes::Bytes::copy_from_slice(&bytes[..5 << 20]);
    let etag = store.put_part(&key, &upload, 0, first).await.expect("part 0");
    c.upload_part(id, 0, &etag).expect("record part");
    drop(c);
    // The restarted server's uploader sends only the rest.
    let counts = Arc::new(Counts::default());
    run_until(uploader(&s3, dir.path(), counts.clone()), Duration::from_secs(60), || {
        counts.uploaded.load(Ordering::SeqCst) == 1
    })
    .await;
    assert_eq!(counts.uploaded.load(Ordering::SeqCst), 1);
    assert_eq!(counts.part_bytes.load(Ordering::SeqCst), (16 << 20) - (5 << 20), "resumed");
    let stored = std::fs::read(s3.object_file(BUCKET, &key)).expect("object");
    assert_eq!(hex(&Sha256::digest(&stored)), item.sha256);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_part_that_is_not_the_files_bytes_is_caught_and_the_upload_made_again() {
    let s3 = S3Server::start(BUCKET);
    let dir = tempfile::tempdir().expect("tempdir");
    let ids = episodes(dir.path(), 1, 12 << 20);
    let id = &ids[0];
    // An earlier run's first part, one byte off (a disk or a bug), recorded as sent.
    let store = store(&s3);
    let key = store.key(&format!("episodes/rig-1/{id}.mcap"));
    let mut c = Catalog::open(&vrgps_storage::catalog_path(dir.path())).expect("catalog");
    let item = c.upload_queue(&["rig-1".into()], true, 10).expect("queue").remove(0);
    let upload = store.start_upload(&key, &item.sha256).await.expect("start");
    c.upload_started(id, &upload).expect("record");
    let mut bad =
        std::fs::read(dir.path().join(&item.file_path)).expect("file")[..5 << 20].to_vec();
    bad[1000] ^= 0x40;
    let etag = store.put_part(&key, &upload, 0, bytes::Bytes::from(bad)).await.expect("part 0");
    c.upload_part(id, 0, &etag).expect("record part");
    drop(c);
    let counts = Arc::new(Counts::default());
    run_until(uploader(&s3, dir.path(), counts.clone()), Duration::from_secs(60), || {
        counts.uploaded.load(Ordering::SeqCst) == 1
    })
    .await;
    assert!(counts.failed.load(Ordering::SeqCst) >= 1, "the assembled object was refused");
    assert_eq!(counts.uploaded.load(Ordering::SeqCst), 1, "then uploaded again, whole");
    let stored = std::fs::read(s3.object_file(BUCKET, &key)).expect("object");
    assert_eq!(hex(&Sha256::digest(&stored)), item.sha256);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_store_that_goes_away_is_tried_again_and_nothing_is_lost_or_doubled() {
    let mut s3 = S3Server::start(BUCKET);
    let dir = tempfile::tempdir().expect("tempdir");
    let ids = episodes(dir.path(), 2, 6 << 20);
    s3.stop();
    let counts = Arc::new(Counts::default());
    // While the store is down: attempts fail, the episodes stay local and queued.
    run_until(uploader(&s3, dir.path(), counts.clone()), Duration::from_secs(4), || {
        counts.failed.load(Ordering::SeqCst) >= 2
    })
    .await;
    assert!(counts.failed.load(Ordering::SeqCst) >= 2);
    assert_eq!(counts.uploaded.load(Ordering::SeqCst), 0);
    assert!(uploaded_rows(dir.path()).iter().all(|(_, key)| key.is_none()));
    {
        let c = Catalog::open(&vrgps_storage::catalog_path(dir.path())).expect("catalog");
        let q = c.upload_queue(&["rig-1".into()], true, 10).expect("queue");
        assert_eq!(q.len(), 2);
        assert!(q.iter().all(|i| i.attempts >= 1), "{q:?}");
    }
    s3.resume();
    run_until(uploader(&s3, dir.path(), counts.clone()), Duration::from_secs(60), || {
        counts.uploaded.load(Ordering::SeqCst) == 2
    })
    .await;
    assert_eq!(counts.uploaded.load(Ordering::SeqCst), 2);
    assert_eq!(s3.objects(BUCKET).len(), ids.len(), "{:?}", s3.objects(BUCKET));
    // Nothing more to do: a further run uploads nothing twice.
    let again = Arc::new(Counts::default());
    run_until(uploader(&s3, dir.path(), again.clone()), Duration::from_millis(600), || false).await;
    assert_eq!(again.uploaded.load(Ordering::SeqCst) + again.part_bytes.load(Ordering::SeqCst), 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_confirmed_upload_removes_the_local_copy_only_when_asked() {
    let s3 = S3Server::start(BUCKET);
    let dir = tempfile::tempdir().expect("tempdir");
    let ids = episodes(dir.path(), 1, 1 << 20);
    let remove = StoreSettings { remove_local_after_upload: true, ..settings(&s3) };
    let store = EpisodeStore::open_with(&remove, Some((ACCESS_KEY, SECRET_KEY)))
        .expect("open")
        .expect("store");
    let counts = Arc::new(Counts::default());
    run_until(uploader_with(store, dir.path(), counts.clone()), Duration::from_secs(30), || {
        counts.uploaded.load(Ordering::SeqCst) == 1
    })
    .await;
    let path = dir.path().join(format!("episodes/rig-1/{}.mcap", ids[0]));
    assert!(!path.exists(), "removed once confirmed");
    let c = Catalog::open(&vrgps_storage::catalog_path(dir.path())).expect("catalog");
    assert_eq!(c.upload_counts(&["rig-1".into()]).expect("counts").local_removed, 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_configuration_is_one_clear_error_at_start_up() {
    let s3 = S3Server::start(BUCKET);
    // A key the server does not accept: no permission on the bucket.
    let wrong = EpisodeStore::open_with(&settings(&s3), Some((ACCESS_KEY, "not-the-secret")))
        .expect("open")
        .expect("store");
    let e = wrong.check("test").await.expect_err("refused").to_string();
    assert!(e.contains("lab") && (e.contains("403") || e.contains("ignature")), "{e}");
    // A bucket that is not there.
    let missing = StoreSettings { url: "s3://nope/lab".into(), ..settings(&s3) };
    let e = EpisodeStore::open_with(&missing, Some((ACCESS_KEY, SECRET_KEY)))
        .expect("open")
        .expect("store")
        .check("test")
        .await
        .expect_err("no bucket")
        .to_string();
    assert!(e.contains("nope") || e.contains("NoSuchBucket") || e.contains("not found"), "{e}");
    // Nothing listening.
    let port = vrgps_testkit::free_port();
    let away =
        StoreSettings { endpoint: Some(format!("http://127.0.0.1:{port}")), ..settings(&s3) };
    let started = Instant::now();
    let e = EpisodeStore::open_with(&away, Some((ACCESS_KEY, SECRET_KEY)))
        .expect("open")
        .expect("store")
        .check("test")
        .await
        .expect_err("unreachable")
        .to_string();
    assert!(e.to_lowercase().contains("connect"), "{e}");
    eprintln!("unreachable endpoint reported in {:?}: {e}", started.elapsed());
}
