//! A lab's figures (`cargo bench --bench lab`), side by side in one run:
//!
//! - sizing: ten seconds of an 848×480 simulated session written as the recorder writes it
//!   (zstd chunks), its colour as the simulator's rgb8 and re-encoded as JPEG (quality 90,
//!   the camera node's default): disk per hour of takes, and the rig's bandwidth to its
//!   server (the protocol frames' bytes per second);
//! - an export of the same accepted takes read from the local disk and from the lab's
//!   store (`s3s-fs` on loopback, ranged reads through the MCAP index), samples per second
//!   and whether the two datasets are byte-identical.

#![allow(clippy::print_stdout)]

use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

#[path = "../tests/e2e/common/mod.rs"]
mod common;

#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn sizing(dir: &Path) {
    use vrgps_protocol::{ColourEncoding, Message};
    let config =
        vrgps_sim::session::SimConfig { width: 848, height: 480, takes: 1, ..Default::default() };
    let t0 = 1_800_000_000_000_000_000i64;
    let mut session = vrgps_sim::session::Session::new(config, t0);
    let (messages, _) = session.received_messages();
    let end = t0 + 10_000_000_000;
    let window: Vec<_> = messages.into_iter().filter(|(t, _)| *t < end).collect();
    for jpeg in [false, true] {
        let facts = vrgps_storage::EpisodeFacts {
            episode_id: format!("size-{jpeg}"),
            rig: "rig-1".into(),
            take: 1,
            object_id: "o".into(),
            part_class: "lid".into(),
            view_index: 0,
            annotator: "a".into(),
            camera_serial: String::new(),
            headset_device: String::new(),
            started_host_ns: t0,
            calibration_id: String::new(),
        };
        let options =
            vrgps_storage::WriterOptions::new(std::time::Duration::from_secs(1), true, true);
        let mut w = vrgps_storage::EpisodeWriter::create(dir, &facts, "{}", None, &options)
            .expect("create");
        let mut wire = 0usize;
        let mut frames = 0usize;
        for (t, m) in &window {
            let m = match (jpeg, m) {
                (true, Message::RgbdFrame(f)) if f.colour.encoding == ColourEncoding::Rgb8 => {
                    let mut f = f.clone();
                    let mut out = Vec::new();
                    jpeg_encoder::Encoder::new(&mut out, 90)
                        .encode(
                            &f.colour.data,
                            f.colour.width,
                            f.colour.height,
                            jpeg_encoder::ColorType::Rgb,
                        )
                        .expect("jpeg");
                    f.colour.encoding = ColourEncoding::Jpeg;
                    f.colour.data = bytes::Bytes::from(out);
                    Message::RgbdFrame(f)
                }
                (_, m) => m.clone(),
            };
            if matches!(m, Message::RgbdFrame(_)) {
                frames += 1;
            }
            wire += vrgps_protocol::encode(&m).expect("encode").len();
            w.write(*t, &m).expect("write");
        }
        let done = w.finish().expect("finish");
        let name = if jpeg { "jpeg q90" } else { "rgb8" };
        let disk_gb_h = done.size_bytes as f64 / 10.0 * 3600.0 / 1e9;
        println!(
            "sizing/848x480/{name}: {frames} frames in 10 s; disk {:.1} MB/s = {disk_gb_h:.0} GB per \
             hour of takes; wire {:.1} MB/s = {:.0} Mbit/s per rig",
            done.size_bytes as f64 / 10.0 / 1e6,
            wire as f64 / 10.0 / 1e6,
            wire as f64 / 10.0 * 8.0 / 1e6
        );
    }
}

fn export(
    catalog: &vrgps_storage::CatalogLocation,
    files: &dyn vrgps_export::EpisodeFiles,
    out: &Path,
) -> (u64, f64) {
    let options = vrgps_export::ExportOptions::default();
    let started = Instant::now();
    let report = vrgps_export::export(catalog, files, out, &options, &mut |_| {}).expect("export");
    (report.manifest.samples, started.elapsed().as_secs_f64())
}

struct Remote {
    store: vrgps_store::EpisodeStore,
    runtime: tokio::runtime::Handle,
}

impl vrgps_export::EpisodeFiles for Remote {
    fn open(
        &self,
        e: &vrgps_export::SourceEpisode,
    ) -> Result<vrgps_storage::FrameStream, vrgps_export::ExportError> {
        let key = self.store.key(&e.file_path);
        let remote = vrgps_store::RemoteEpisode::open(&self.store, &key, self.runtime.clone())
            .expect("remote episode");
        Ok(vrgps_storage::stream_frames_from(Arc::new(remote))?)
    }
}

fn main() {
    if std::env::args().any(|a| a == "--list") {
        println!("lab: bench");
        return;
    }
    let dir = tempfile::tempdir().expect("tempdir");
    sizing(dir.path());
    let data = dir.path().join("data");
    for (class, seed) in [("door", "80"), ("drawer", "81")] {
        common::demo(&data, &["--takes", "2", "--class", class, "--seed", seed]);
    }
    let conn = rusqlite::Connection::open(data.join("catalog.sqlite")).expect("catalog");
    conn.execute("UPDATE episodes SET review_state = 'accepted'", []).expect("accept");
    let rows: Vec<String> = conn
        .prepare("SELECT file_path FROM episodes")
        .expect("sql")
        .query_map([], |r| r.get(0))
        .expect("rows")
        .collect::<Result<_, _>>()
        .expect("paths");
    drop(conn);
    let s3 = vrgps_testkit::S3Server::start("episodes");
    let settings = vrgps_store::StoreSettings {
        url: "s3://episodes/lab".into(),
        endpoint: Some(s3.endpoint()),
        ..Default::default()
    };
    let store = vrgps_store::EpisodeStore::open_with(
        &settings,
        Some((vrgps_testkit::ACCESS_KEY, vrgps_testkit::SECRET_KEY)),
    )
    .expect("open")
    .expect("store");
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("rt");
    for rel in &rows {
        let bytes = bytes::Bytes::from(std::fs::read(data.join(rel)).expect("episode"));
        runtime.block_on(store.put(&store.key(rel), bytes)).expect("put");
    }
    let catalog = vrgps_storage::CatalogLocation::in_data_dir(&data);
    let remote = Remote { store, runtime: runtime.handle().clone() };
    let mut results = Vec::new();
    for round in 0..2 {
        let local_out = dir.path().join(format!("local-{round}"));
        let (n, s) = export(&catalog, &vrgps_export::LocalFiles(&data), &local_out);
        results.push(("local disk", n, s));
        let store_out = dir.path().join(format!("store-{round}"));
        let (m, t) = export(&catalog, &remote, &store_out);
        results.push(("store", m, t));
        let same = common::files(&local_out) == common::files(&store_out);
        println!(
            "export/4_takes_848x480 round {round}: local disk {n} samples {:.0} samples/s; store \
             {m} samples {:.0} samples/s ({:.0} %); byte-identical: {same}",
            n as f64 / s,
            m as f64 / t,
            100.0 * s / t
        );
        let _ = std::fs::remove_dir_all(&local_out);
        let _ = std::fs::remove_dir_all(&store_out);
    }
}
