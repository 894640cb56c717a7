//! Export speed and memory (`cargo bench --bench export`): a simulated 848×480 dataset of
//! 24 distinct takes (four of each part class, each class's object and views its own),
//! recorded, labelled and segmented by the real `vrgps demo`, then exported twice in this
//! process: a small dataset (the 8 door and drawer takes), then all 24. Prints samples per
//! second and the process's peak resident memory (VmHWM) after each; equal peaks mean
//! memory does not grow with the dataset.

// A bench binary reports on stdout.
#![allow(clippy::print_stdout)]

use std::path::Path;
use std::time::Instant;

#[path = "../tests/e2e/common/mod.rs"]
mod common;

/// What the `vrgps` binary allocates with.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn peak_rss_mib() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

/// Every take accepted.
fn accept_all(data: &Path) {
    let conn = rusqlite::Connection::open(data.join("catalog.sqlite")).expect("catalog");
    conn.execute("UPDATE episodes SET review_state = 'accepted'", []).expect("accept");
}

/// Syncs every file under `dir` to the disk, so an export is not timed against the
/// write-back of the recording that made its input.
fn sync_tree(dir: &Path) {
    for e in std::fs::read_dir(dir).expect("dir").filter_map(Result::ok) {
        let path = e.path();
        if path.is_dir() {
            sync_tree(&path);
        } else if let Ok(f) = std::fs::File::open(&path) {
            let _ = f.sync_all();
        }
    }
}

fn run(data: &Path, out: &Path, label: &str) {
    sync_tree(data);
    let options = vrgps_export::ExportOptions::default();
    let started = Instant::now();
    let report = vrgps_export::export(
        &vrgps_storage::CatalogLocation::in_data_dir(data),
        &vrgps_export::LocalFiles(data),
        out,
        &options,
        &mut |_| {},
    )
    .expect("export");
    let s = started.elapsed().as_secs_f64();
    let m = &report.manifest;
    let bytes: u64 = m.shards.iter().map(|(_, r)| r.bytes).sum();
    println!(
        "{label}: {} episodes, {} samples in {s:.2} s = {:.0} samples/s, {:.0} MB/s written, {} shards; peak RSS {:.0} MiB",
        m.episodes.len(),
        m.samples,
        m.samples as f64 / s,
        bytes as f64 / s / 1e6,
        m.shards.len(),
        peak_rss_mib()
    );
}

fn main() {
    if std::env::args().any(|a| a == "--list") {
        println!("export: bench");
        return;
    }
    let dir = tempfile::tempdir().expect("tempdir");
    let data = dir.path().join("data");
    let started = Instant::now();
    let record = |classes: &[&str], first_seed: usize| {
        for (k, class) in classes.iter().enumerate() {
            let seed = (first_seed + k).to_string();
            common::demo(&data, &["--takes", "4", "--class", class, "--seed", &seed]);
        }
        accept_all(&data);
    };
    record(&["door", "drawer"], 70);
    println!(
        "dataset: 8 distinct takes at 848×480 recorded, labelled and segmented in {:.1} s",
        started.elapsed().as_secs_f64()
    );
    run(&data, &dir.path().join("small"), "small");
    // Free the small export's disk space before the large one.
    let _ = std::fs::remove_dir_all(dir.path().join("small"));
    record(&["lid", "lid-thin", "lid-book", "handle"], 72);
    println!("dataset: 24 distinct takes, four of each part class");
    run(&data, &dir.path().join("large"), "large");
}
