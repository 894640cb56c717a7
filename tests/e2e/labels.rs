//! Labels through the real server (`vrgps serve`, with `vrgps simulate` as a separate
//! process speaking only the protocol, in real time so the clock exchanges run over the
//! real WebSocket), compared with the simulator's truth on seeds no other test uses.

use crate::common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use common::RunningServer;
use serde_json::Value;

fn vrgps() -> Command {
    Command::new(env!("CARGO_BIN_EXE_vrgps"))
}

/// One real-time take of `class` from `seed` into `server`, with `settings` (TOML) over
/// the simulator's defaults; its truth goes to `truth`.
fn simulate(
    server: &RunningServer,
    class: &str,
    seed: u64,
    takes: u32,
    settings: &str,
    truth: &Path,
) {
    let file = truth.with_extension("toml");
    std::fs::create_dir_all(truth).expect("truth dir");
    std::fs::write(&file, settings).expect("settings");
    let out = vrgps()
        .args(["simulate", "--takes", &takes.to_string(), "--width", "424", "--height", "240"])
        .args(["--class", class])
        .args(["--seed", &seed.to_string()])
        .arg("--sim-config")
        .arg(&file)
        .args(["--server", &server.http.to_string()])
        .args(["--zenoh-connect", &format!("tcp/127.0.0.1:{}", server.zenoh_port)])
        .arg("--truth")
        .arg(truth)
        .env("VRGPS_LOG", "warn")
        .output()
        .expect("run vrgps simulate");
    assert!(
        out.status.success(),
        "simulate failed: {}\nserver log:\n{}",
        String::from_utf8_lossy(&out.stderr),
        server.log()
    );
}

/// Waits until `count` takes are labelled; their (id, file, part class, label summary).
fn labelled(server: &RunningServer, count: usize) -> Vec<(String, PathBuf, String, Value)> {
    let data = server.data_path();
    let deadline = Instant::now() + Duration::from_secs(180);
    loop {
        let rows: Vec<(String, String, String, String)> =
            rusqlite::Connection::open(data.join("catalog.sqlite"))
                .and_then(|db| {
                    let mut q = db.prepare(
                        "SELECT id, file_path, part_class, summary FROM episodes \
                 JOIN episode_labels ON episode_id = id \
                 WHERE labelled_ns IS NOT NULL ORDER BY started_ns",
                    )?;
                    q.query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?)))?
                        .collect::<Result<Vec<_>, _>>()
                })
                .unwrap_or_default();
        if rows.len() >= count {
            return rows
                .into_iter()
                .map(|(id, file, class, summary)| {
                    (id, data.join(file), class, serde_json::from_str(&summary).expect("summary"))
                })
                .collect();
        }
        assert!(
            Instant::now() < deadline,
            "{} of {count} takes labelled:\n{}",
            rows.len(),
            server.log()
        );
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// The `/gps/labels` messages of an episode file, by camera frame number.
fn labels_in(file: &Path) -> BTreeMap<u64, Value> {
    let bytes = std::fs::read(file).expect("episode");
    mcap::MessageStream::new(&bytes)
        .expect("mcap")
        .map(|m| m.expect("message"))
        .filter(|m| m.channel.topic == "/gps/labels")
        .map(|m| {
            let label: Value = serde_json::from_slice(&m.data).expect("label json");
            (label["frame_number"].as_u64().expect("frame number"), label)
        })
        .collect()
}

/// The simulator's truth: the session header and the recorded frames by frame number.
fn truth_in(dir: &Path) -> (Value, BTreeMap<u64, Value>) {
    let session: Value =
        serde_json::from_slice(&std::fs::read(dir.join("session.json")).expect("session.json"))
            .expect("json");
    let frames = std::fs::read_to_string(dir.join("frames.jsonl"))
        .expect("frames.jsonl")
        .lines()
        .map(|l| serde_json::from_str::<Value>(l).expect("json line"))
        .filter(|f| f["dropped"] == false)
        .map(|f| (f["frame_number"].as_u64().expect("frame number"), f))
        .collect();
    (session, frames)
}

fn point(v: &Value) -> Option<[f64; 3]> {
    let a = v.as_array()?;
    Some([a.first()?.as_f64()?, a.get(1)?.as_f64()?, a.get(2)?.as_f64()?])
}

fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

fn quantile(values: &[f64], q: f64) -> f64 {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    v[((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1]
}

/// Every source of error off: the kind world (the hard world's tracker and sensor errors
/// are noise too) with its noise settings at zero.
const NOISE_FREE: &str = "world = \"kind\"\nhand_noise_m = 0.0\nslam_jitter_m = 0.0\n\
slam_jitter_rad = 0.0\nplacement_error_m = 0.0\nwifi_latency_s = [0.005, 0.005]\n\
wifi_loss = 0.0\ncamera_drop = 0.0\n";

/// Without noise, what the real server adds is below 0.1 mm and 0.01°, as the labeller
/// alone gives (`label/tests/accuracy.rs`): the clock exchanges run over the real
/// WebSocket, with loopback's own delays (one-sided, as the server and the rig's reader
/// wake). The fit's stated uncertainty covers its real error at every frame, and its rate
/// the headset's 80 ppm drift within the stated rate bound; where the exchanges span 20 s
/// or more (the third take of a session: the first starts 2.6 s after the app connects,
/// and 8 s of 0.2 ms intervals cannot pin a rate closer than about ±40 ppm), within 5 ppm.
#[test]
fn noise_free_takes_through_the_real_server_are_exact() {
    let server = RunningServer::start();
    let truth_dir = server.data_dir.path().join("truth");
    let runs = [("door", 51u64), ("lid", 52)];
    for (k, (class, seed)) in runs.iter().enumerate() {
        simulate(&server, class, *seed, 3, NOISE_FREE, &truth_dir.join(k.to_string()));
    }
    let takes = labelled(&server, 3 * runs.len());
    let mut pinned = 0;
    for (k, (_, file, class, summary)) in takes.iter().enumerate() {
        let (session, truth) = truth_in(&truth_dir.join((k / 3).to_string()));
        let labels = labels_in(file);
        // The clock: its drift, and its error at every frame against its stated bound.
        let clock = &summary["clock"];
        let drift_ppm = session["clock_drift_ppm"].as_f64().expect("drift");
        let (offset_s, host_start) = (
            session["clock_offset_s"].as_f64().expect("offset"),
            session["host_start_ns"].as_i64().expect("host start"),
        );
        // host − headset falls by drift / (1 + drift) per unit of headset time.
        let true_rate_ppm = -drift_ppm / (1.0 + drift_ppm * 1e-6);
        let rate_ppm = clock["rate_ppm"].as_f64().expect("rate");
        let rate_bound = clock["rate_bound_ppm"].as_f64().expect("rate bound");
        assert!((rate_ppm - true_rate_ppm).abs() <= rate_bound, "{class}: {clock}");
        if clock["span_s"].as_f64().expect("span") >= 20.0 {
            assert!((rate_ppm - true_rate_ppm).abs() < 5.0, "{class}: rate {rate_ppm}: {clock}");
            pinned += 1;
        }
        let bound_ns = clock["uncertainty_ms"].as_f64().expect("bound") * 1e6;
        let (reference, offset) = (
            clock["reference_headset_ns"].as_i64().expect("reference"),
            clock["offset_ns"].as_i64().expect("offset"),
        );
        let mut worst_ns = 0f64;
        // This take's frames (the session's other takes are outside the fit's span).
        for f in labels.keys().filter_map(|n| truth.get(n)) {
            let t_s = f["t_s"].as_f64().expect("t");
            let headset = ((offset_s + t_s * (1.0 + drift_ppm * 1e-6)) * 1e9).round() as i64;
            let fitted =
                headset as f64 + offset as f64 + rate_ppm * 1e-6 * (headset - reference) as f64;
            let host = host_start as f64 + t_s * 1e9;
            worst_ns = worst_ns.max((fitted - host).abs());
        }
        assert!(worst_ns <= bound_ns, "{class}: clock off by {worst_ns} ns, bound {bound_ns} ns");

        // q1, q2 and the axis in every labelled recorded frame; p where the hand has held
        // the part for 0.1 s either side (the simulated hand starts and stops with a step
        // in acceleration that no sampled track follows).
        let contact: Vec<(f64, bool)> =
            truth.values().map(|f| (f["t_s"].as_f64().expect("t"), f["contact"] == true)).collect();
        let steady = |t: f64| contact.iter().filter(|(s, _)| (s - t).abs() <= 0.1).all(|(_, c)| *c);
        let (mut q_mm, mut p_mm, mut axis_deg) = (0f64, 0f64, 0f64);
        let mut compared = (0, 0);
        for (n, label) in &labels {
            let Some(t) = truth.get(n).filter(|t| t["recording"] == true) else { continue };
            let (Some(q1), Some(q2), Some(tq1), Some(tq2)) =
                (point(&label["q1"]), point(&label["q2"]), point(&t["q1"]), point(&t["q2"]))
            else {
                continue;
            };
            compared.0 += 1;
            q_mm = q_mm.max(distance(q1, tq1).max(distance(q2, tq2)) * 1e3);
            let (u, v) = (
                [q2[0] - q1[0], q2[1] - q1[1], q2[2] - q1[2]],
                [tq2[0] - tq1[0], tq2[1] - tq1[1], tq2[2] - tq1[2]],
            );
            let dot = u[0] * v[0] + u[1] * v[1] + u[2] * v[2];
            let cos = dot / (distance(q1, q2) * distance(tq1, tq2));
            axis_deg = axis_deg.max(cos.clamp(-1.0, 1.0).acos().to_degrees());
            if t["contact"] == true
                && steady(t["t_s"].as_f64().expect("t"))
                && let (Some(p), Some(tp)) = (point(&label["p"]), point(&t["p"]))
            {
                compared.1 += 1;
                p_mm = p_mm.max(distance(p, tp) * 1e3);
            }
        }
        eprintln!(
            "{class}: clock rate {rate_ppm:.2} ± {rate_bound:.1} ppm over {:.1} s (truth \
             {true_rate_ppm:.2}), worst error {:.3} ms within its bound {:.3} ms; q {q_mm:.4} \
             mm, p {p_mm:.4} mm, axis {axis_deg:.5}° (maxima over {} and {} frames)",
            clock["span_s"].as_f64().unwrap_or(0.0),
            worst_ns * 1e-6,
            bound_ns * 1e-6,
            compared.0,
            compared.1
        );
        assert!(compared.0 > 150 && compared.1 > 80, "{class}: {compared:?} frames compared");
        assert!(q_mm < 0.1 && p_mm < 0.1 && axis_deg < 0.01, "{class}");
    }
    assert_eq!(pinned, runs.len(), "every third take's exchanges span 20 s");
}

/// A dataset builder's check, on sessions with the simulator's realistic noise and seeds
/// nothing was tuned on: one take of every part class through the real server, accepted
/// through the review API, exported with the defaults, and every exported sample's p
/// against the true part point. p is on the part in every sample, before the grasp and
/// after the release as while the hand holds it; m is null where the hand does not hold
/// the part; every drawer's axis is the one line through the part's centre.
#[test]
fn every_exported_sample_has_p_on_the_part() {
    let server = RunningServer::start();
    let truth_dir = server.data_dir.path().join("truth");
    let classes = ["lid", "lid-thin", "lid-book", "handle", "door", "drawer"];
    for (k, class) in classes.iter().enumerate() {
        simulate(&server, class, 61 + k as u64, 1, "", &truth_dir.join(k.to_string()));
    }
    let takes = labelled(&server, classes.len());
    let out = vrgps()
        .args(["user", "add", "rita", "--role", "reviewer", "--data-dir"])
        .arg(server.data_path())
        .output()
        .expect("vrgps user add");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let token = String::from_utf8_lossy(&out.stdout).trim().to_owned();
    for (id, ..) in &takes {
        let (_, _, body) =
            common::request(server.http, "GET", &format!("/api/v1/episodes/{id}"), &token, &[], "");
        let version: Value = serde_json::from_slice(&body).expect("episode");
        let etag = format!("\"{}\"", version["version"]);
        let (status, _, body) = common::request(
            server.http,
            "POST",
            &format!("/api/v1/episodes/{id}/review"),
            &token,
            &[("Content-Type", "application/json"), ("If-Match", &etag)],
            r#"{"to": "accepted"}"#,
        );
        assert_eq!(status, 200, "{}", String::from_utf8_lossy(&body));
    }
    let dataset = server.data_dir.path().join("dataset");
    let out = vrgps()
        .args(["export", "--format", "folder", "--crop", "160", "--points", "256", "--out"])
        .arg(&dataset)
        .arg("--data-dir")
        .arg(server.data_path())
        .output()
        .expect("vrgps export");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let manifest: Value =
        serde_json::from_slice(&std::fs::read(dataset.join("manifest.json")).expect("manifest"))
            .expect("json");

    // Every sample against its session's truth (one session per class).
    let mut by_class: BTreeMap<String, (Vec<f64>, Vec<f64>, usize)> = BTreeMap::new();
    let (mut drawer_q_mm, mut drawer_along_mm) = (Vec::new(), Vec::new());
    let truths: Vec<BTreeMap<u64, Value>> =
        (0..classes.len()).map(|k| truth_in(&truth_dir.join(k.to_string())).1).collect();
    let mut unflagged_far = Vec::new();
    for shard in std::fs::read_dir(&dataset).expect("dataset") {
        let shard = shard.expect("entry").path();
        if !shard.is_dir() || shard.file_name().is_some_and(|n| n == ".progress") {
            continue;
        }
        for file in std::fs::read_dir(&shard).expect("shard") {
            let file = file.expect("file").path();
            if file.extension().is_none_or(|e| e != "json") {
                continue;
            }
            let s: Value =
                serde_json::from_slice(&std::fs::read(&file).expect("json")).expect("json");
            let class = s["part_class"].as_str().expect("class").to_owned();
            let k = classes.iter().position(|c| *c == class).expect("a class");
            let t = &truths[k][&s["frame_number"].as_u64().expect("frame number")];
            let p = point(&s["gps"]["p"]).expect("p in every default sample");
            let err = distance(p, point(&t["p"]).expect("true p")) * 1e3;
            let entry = by_class.entry(class.clone()).or_default();
            entry.0.push(err);
            let held = s["contact"]["held"] == true;
            if !held {
                entry.1.push(err);
                assert!(s["gps"]["m"].is_null(), "m is null without contact: {s}");
                assert_eq!(s["p_source"], "carried", "{s}");
            } else {
                assert_eq!(s["gps"]["m"], s["gps"]["p"], "{s}");
            }
            entry.2 += usize::from(held == (t["contact"] == true));
            if err > 100.0 && s["frame_flags"].as_array().is_none_or(Vec::is_empty) {
                unflagged_far.push(format!("{class} {} {err:.0} mm", s["key"]));
            }
            if class == "drawer" {
                let (q1, q2) =
                    (point(&s["gps"]["q1"]).expect("q1"), point(&s["gps"]["q2"]).expect("q2"));
                let (tq1, tq2) = (point(&t["q1"]).expect("q1"), point(&t["q2"]).expect("q2"));
                // The axis is a line: how far the labelled one passes from the true one
                // (at the true q1), and how far its q1 sits along it.
                let u = {
                    let d = [tq2[0] - tq1[0], tq2[1] - tq1[1], tq2[2] - tq1[2]];
                    let n = distance(tq1, tq2);
                    [d[0] / n, d[1] / n, d[2] / n]
                };
                let w = [q1[0] - tq1[0], q1[1] - tq1[1], q1[2] - tq1[2]];
                let along = w[0] * u[0] + w[1] * u[1] + w[2] * u[2];
                let across =
                    (w[0] - along * u[0]).hypot(w[1] - along * u[1]).hypot(w[2] - along * u[2]);
                let _ = q2;
                drawer_q_mm.push(across * 1e3);
                drawer_along_mm.push(along.abs() * 1e3);
            }
        }
    }
    eprintln!(
        "| class | samples | p mm (median / p95) | p mm, hand not holding (samples) | contact as the truth |"
    );
    eprintln!("|---|---|---|---|---|");
    for (class, (all, unheld, agree)) in &by_class {
        eprintln!(
            "| {class} | {} | {:.1} / {:.1} | {:.1} / {:.1} ({}) | {:.1} % |",
            all.len(),
            quantile(all, 0.5),
            quantile(all, 0.95),
            quantile(unheld, 0.5),
            quantile(unheld, 0.95),
            unheld.len(),
            100.0 * *agree as f64 / all.len() as f64
        );
    }
    eprintln!(
        "drawer axis offset from the true axis, mm: median {:.1}, p95 {:.1}, max {:.1}, {} of {} \
         over 20 mm; q1 along the axis from the true q1: median {:.1} mm",
        quantile(&drawer_q_mm, 0.5),
        quantile(&drawer_q_mm, 0.95),
        quantile(&drawer_q_mm, 1.0),
        drawer_q_mm.iter().filter(|q| **q > 20.0).count(),
        drawer_q_mm.len(),
        quantile(&drawer_along_mm, 0.5),
    );
    eprintln!("samples {}, skipped {}", manifest["samples"], manifest["skipped"]);
    assert_eq!(by_class.len(), classes.len(), "every class exported: {manifest}");
    for (class, (all, unheld, _)) in &by_class {
        assert!(all.len() > 100, "{class}: {} samples", all.len());
        assert!(unheld.len() * 6 > all.len(), "{class}: samples before and after the hold");
        assert!(quantile(all, 0.5) <= 25.0 && quantile(all, 0.95) <= 50.0, "{class}: p");
        assert!(quantile(unheld, 0.5) <= 25.0 && quantile(unheld, 0.95) <= 50.0, "{class}");
    }
    assert!(unflagged_far.is_empty(), "p more than 100 mm off without a flag: {unflagged_far:?}");
    // A drawer's axis: one line through the part's centre, the centre moved along it by
    // the tracked displacement.
    assert!(
        quantile(&drawer_q_mm, 0.95) <= 20.0,
        "drawer axis p95 {}",
        quantile(&drawer_q_mm, 0.95)
    );
}
