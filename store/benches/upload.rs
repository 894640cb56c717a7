//! Upload throughput against the same S3-compatible server (`s3s-fs` on loopback, its
//! folder on this disk), side by side in one run: a plain `object_store` put of a file's
//! bytes, object_store's own multipart upload, and the uploader's whole path for the same
//! file (multipart in 8 MiB parts, four in flight, each part recorded in the catalog, the
//! file's SHA-256 and parts' MD5s read beside it, the object's ETag checked against them).
//! A read-back of the object (what verifies an upload on a store whose ETag is no MD5) is
//! timed too. Three rounds, alternating; prints MB/s per round and the ratios.

#![allow(clippy::print_stdout)]

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use sha2::{Digest, Sha256};
use vrgps_storage::{Catalog, EpisodeFacts, EpisodeStats, Finished, LabelRecord};
use vrgps_store::{EpisodeStore, StoreSettings, UploadObserver, Uploader};
use vrgps_testkit::{ACCESS_KEY, S3Server, SECRET_KEY};

const BYTES: usize = 256 << 20;

#[derive(Default)]
struct Done(AtomicU64);

impl UploadObserver for Done {
    fn uploaded(&self, _: u64, _: f64) {
        self.0.fetch_add(1, Ordering::SeqCst);
    }
    fn part(&self, _: u64) {}
    fn failed(&self) {}
    fn queue(&self, _: u64, _: u64) {}
}

fn main() {
    let s3 = S3Server::start("episodes");
    let settings = StoreSettings {
        url: "s3://episodes/bench".into(),
        endpoint: Some(s3.endpoint()),
        ..StoreSettings::default()
    };
    let store = EpisodeStore::open_with(&settings, Some((ACCESS_KEY, SECRET_KEY)))
        .expect("open")
        .expect("store");
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build().expect("rt");
    let dir = tempfile::tempdir().expect("tempdir");
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let data: Vec<u8> = (0..BYTES)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state as u8
        })
        .collect();
    let sha: String = Sha256::digest(&data).iter().map(|b| format!("{b:02x}")).collect();
    let mb = BYTES as f64 / 1e6;
    // object_store's own multipart path, for the multipart protocol's cost on this server.
    let raw = object_store::aws::AmazonS3Builder::new()
        .with_bucket_name("episodes")
        .with_region("us-east-1")
        .with_endpoint(s3.endpoint())
        .with_allow_http(true)
        .with_access_key_id(ACCESS_KEY)
        .with_secret_access_key(SECRET_KEY)
        .build()
        .expect("s3");
    let (mut plain, mut ours, mut readback, mut multipart) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for round in 0..3 {
        // Plain put of the same bytes (read from the same file, as the uploader does).
        let rel = format!("episodes/rig-1/round-{round}.mcap");
        let path = dir.path().join(&rel);
        std::fs::create_dir_all(path.parent().expect("dir")).expect("mkdir");
        std::fs::write(&path, &data).expect("write");
        let t = Instant::now();
        let bytes = bytes::Bytes::from(std::fs::read(&path).expect("read"));
        runtime.block_on(store.put(&format!("bench/plain-{round}"), bytes)).expect("put");
        plain.push(t.elapsed().as_secs_f64());

        // object_store's WriteMultipart: 8 MiB parts, four in flight.
        let t = Instant::now();
        runtime.block_on(async {
            use object_store::ObjectStoreExt as _;
            let bytes = std::fs::read(&path).expect("read");
            let upload = raw
                .put_multipart(&object_store::path::Path::from(format!("bench/multipart-{round}")))
                .await
                .expect("start");
            let mut w = object_store::WriteMultipart::new_with_chunk_size(upload, 8 << 20);
            for chunk in bytes.chunks(8 << 20) {
                w.wait_for_capacity(4).await.expect("capacity");
                w.write(chunk);
            }
            w.finish().await.expect("finish");
        });
        multipart.push(t.elapsed().as_secs_f64());

        // The uploader, on a catalog holding this one episode.
        let mut c = Catalog::open(&dir.path().join(format!("catalog-{round}.sqlite"))).expect("db");
        let id = format!("round-{round}");
        let facts = EpisodeFacts {
            episode_id: id.clone(),
            rig: "rig-1".into(),
            take: 1,
            object_id: "o".into(),
            part_class: "lid".into(),
            view_index: 0,
            annotator: "a".into(),
            camera_serial: String::new(),
            headset_device: String::new(),
            started_host_ns: 1,
            calibration_id: String::new(),
        };
        c.begin(&facts, &rel).expect("begin");
        let finished = Finished {
            path: path.clone(),
            size_bytes: BYTES as u64,
            sha256: sha.clone(),
            stats: EpisodeStats { frames: 1, messages: 1, first_ns: None, last_ns: None },
        };
        c.finish(&id, "complete", "pinch", &rel, &finished, None).expect("finish");
        let labels = LabelRecord {
            size_bytes: BYTES as u64,
            sha256: &sha,
            summary_json: "{}",
            labelled_ns: 1,
            qa_score: 1.0,
            qa_flags: "",
            dropped_frames: 0,
        };
        c.set_labels(&id, &labels).expect("labels");
        let done = Arc::new(Done::default());
        let uploader = Uploader {
            store: store.clone(),
            catalog: Arc::new(Mutex::new(c)),
            data_dir: dir.path().to_owned(),
            rigs: vec!["rig-1".into()],
            labelled_only: true,
            observer: done.clone(),
            poll: Duration::from_millis(5),
        };
        let t = Instant::now();
        runtime.block_on(async {
            let stop = Arc::new(tokio::sync::Notify::new());
            let task = tokio::spawn({
                let stop = stop.clone();
                async move { uploader.run(async move { stop.notified().await }).await }
            });
            while done.0.load(Ordering::SeqCst) == 0 {
                tokio::time::sleep(Duration::from_millis(2)).await;
            }
            let took = t.elapsed().as_secs_f64();
            stop.notify_one();
            task.await.expect("uploader");
            ours.push(took);
        });
        let t = Instant::now();
        let key = store.key(&rel);
        let (got, _) = runtime.block_on(store.sha256(&key)).expect("read back");
        assert_eq!(got, sha);
        readback.push(t.elapsed().as_secs_f64());
        println!(
            "upload/{}MiB round {round}: plain put {:.0} MB/s, object_store multipart {:.0} MB/s, \
             uploader {:.0} MB/s (read-back alone {:.0} MB/s)",
            BYTES >> 20,
            mb / plain[round],
            mb / multipart[round],
            mb / ours[round],
            mb / readback[round]
        );
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (p, o, r) = (median(&mut plain), median(&mut ours), median(&mut readback));
    let m = median(&mut multipart);
    println!(
        "upload/{}MiB median: plain put {:.0} MB/s; object_store multipart {:.0} MB/s ({:.0} % \
         of the put); uploader {:.0} MB/s = {:.0} % of the put, {:.0} % of object_store's \
         multipart; a read-back check would add {:.2} s ({:.0} % of the put with it)",
        BYTES >> 20,
        mb / p,
        mb / m,
        100.0 * p / m,
        mb / o,
        100.0 * p / o,
        100.0 * m / o,
        r,
        100.0 * p / (o + r)
    );
}
