//! Export speed and memory (`cargo bench --bench export`): a simulated 848×480 dataset
//! recorded, labelled and segmented by the real `vrgps demo`, its episodes catalogued again
//! under other ids and objects to make a larger dataset, then exported twice in this
//! process: a small dataset (8 takes), then one three times larger. Prints samples per second and the
//! process's peak resident memory (VmHWM) after each; equal peaks mean memory does not
//! grow with the dataset.

// A bench binary reports on stdout.
#![allow(clippy::print_stdout)]

use std::path::Path;
use std::time::Instant;

#[path = "../tests/common/mod.rs"]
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

/// Copies of every catalogued episode, as other objects, until there are `total`; all
/// accepted.
fn replicate(data: &Path, total: usize) {
    let conn = rusqlite::Connection::open(data.join("catalog.sqlite")).expect("catalog");
    let columns: Vec<String> = conn
        .prepare("SELECT name FROM pragma_table_info('episodes')")
        .and_then(|mut s| s.query_map([], |r| r.get(0))?.collect())
        .expect("columns");
    let ids: Vec<String> = conn
        .prepare("SELECT id FROM episodes WHERE state = 'complete' ORDER BY id")
        .and_then(|mut s| s.query_map([], |r| r.get(0))?.collect())
        .expect("ids");
    let select: Vec<String> = columns
        .iter()
        .map(|c| match c.as_str() {
            "id" => "id || '-copy' || ?1".to_owned(),
            "object_id" => "object_id || '-' || ?1".to_owned(),
            "take" => "take + 1000 * ?1".to_owned(),
            "started_ns" => "started_ns + ?1".to_owned(),
            c => c.to_owned(),
        })
        .collect();
    let sql = format!(
        "INSERT INTO episodes ({}) SELECT {} FROM episodes WHERE id = ?2",
        columns.join(", "),
        select.join(", ")
    );
    // `n`, the episodes so far, makes every copy's id, object and take new.
    let mut n = ids.len();
    while n < total {
        for id in &ids {
            if n < total {
                conn.execute(
                    "INSERT INTO objects (id, name, part_class) SELECT o.id || '-' || ?1, o.name, \
                     o.part_class FROM objects o JOIN episodes e ON e.object_id = o.id WHERE e.id = ?2",
                    rusqlite::params![n, id],
                )
                .expect("copy the object");
                conn.execute(&sql, rusqlite::params![n, id]).expect("copy");
                n += 1;
            }
        }
    }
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
    let report = vrgps_export::export(data, out, &options, &mut |_| {}).expect("export");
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
    common::demo(&data, &["--takes", "2", "--class", "door"]);
    println!(
        "dataset: 2 takes at 848×480 recorded, labelled and segmented in {:.1} s",
        started.elapsed().as_secs_f64()
    );
    replicate(&data, 8);
    run(&data, &dir.path().join("small"), "small");
    // Free the small export's disk space before the large one.
    let _ = std::fs::remove_dir_all(dir.path().join("small"));
    replicate(&data, 24);
    run(&data, &dir.path().join("large"), "large");
}
