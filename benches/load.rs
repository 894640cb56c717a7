//! Load (`cargo bench --bench load`): N simulated rigs at real time into one `vrgps serve`
//! (the release binary, its own data directory and ports), each with its own rig id, token
//! and WebSocket, its camera on its own zenoh session, playing takes back to back (a take
//! every 9 s: start pinch at 2.6 s, stop at 8.6 s, each run of the session a new headset
//! connection) for a set time. The rigs' frames are rendered (and JPEG-encoded) once
//! before the clock starts and shared, so the simulator costs next to nothing beside the
//! server it loads: on one 2-core machine the server gets the machine.
//!
//! Per rig it reports frames sent, received (the server's intake), recorded (in episode
//! files) and lost at the server (gaps in the files' frame numbers; the simulator drops
//! none), takes started and finished, labelled, and the labelling backlog (a take's stop to
//! its labels in the catalog); for the server, RSS and CPU every second and the pipeline
//! queue's deepest.
//!
//! Settings from the environment: `VRGPS_LOAD_RIGS` (rig counts, run one after another;
//! default `1,2`), `VRGPS_LOAD_SECONDS` (default 60), `VRGPS_LOAD_SIZE` (default `848x480`),
//! `VRGPS_LOAD_JPEG` (colour JPEG quality, 0 for rgb8; default 90).

#![allow(clippy::print_stdout)]

use std::ffi::OsStr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

#[path = "../tests/e2e/common/mod.rs"]
mod common;

use vrgps_sim::session::{FrameCache, Session, SimConfig};

fn env<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

/// What one rig's takes sent.
#[derive(Default, Clone)]
struct Sent {
    frames: u64,
    controls: u64,
    acks: u64,
    rejects: u64,
    runs: u64,
}

/// The server's resident memory (MiB) and CPU ticks so far.
fn proc_sample(pid: u32) -> Option<(f64, u64)> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let rss_kb: f64 = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))?
        .split_whitespace()
        .next()?
        .parse()
        .ok()?;
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // After the command's closing parenthesis: state is field 3, utime 14, stime 15.
    let rest = stat.rsplit_once(')')?.1;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let ticks = fields.get(11)?.parse::<u64>().ok()? + fields.get(12)?.parse::<u64>().ok()?;
    Some((rss_kb / 1024.0, ticks))
}

/// An episode: state, frames, frames lost at the server, last message and labels (ns).
type Row = (String, i64, i64, Option<i64>, Option<i64>);

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() { 0.0 } else { v.iter().sum::<f64>() / v.len() as f64 }
}

fn run(rigs: usize, seconds: u64, (width, height): (u32, u32), jpeg: u8) {
    let dir = tempfile::tempdir().expect("tempdir");
    let config_path = dir.path().join("load.toml");
    let mut text = String::new();
    for k in 1..=rigs {
        text.push_str(&format!("[rigs.rig-{k}]\ntoken = \"load-token-{k}-0123456789abcdef\"\n"));
    }
    std::fs::write(&config_path, text).expect("config");
    let sim = SimConfig {
        width,
        height,
        takes: 1,
        camera_drop: 0.0,
        colour_jpeg_quality: jpeg,
        ..SimConfig::default()
    };
    // Every frame of the take rendered and encoded once, before the clock starts.
    let cache = FrameCache::default();
    let t = Instant::now();
    let frames_per_take = Session::new(sim.clone(), 0)
        .with_frame_cache(cache.clone())
        .filter(|e| matches!(e.message, vrgps_protocol::Message::RgbdFrame(_)))
        .count();
    let prerender_s = t.elapsed().as_secs_f64();

    let data_dir = tempfile::tempdir_in(dir.path()).expect("data dir");
    let data = data_dir.path().join("data");
    let zenoh_port = common::free_port();
    let endpoint = format!("tcp/127.0.0.1:{zenoh_port}");
    let server = common::RunningServer::start_configured(
        data_dir,
        &data,
        0,
        (&endpoint, zenoh_port),
        &[OsStr::new("--config"), config_path.as_os_str()],
    );
    let pid = server.pid();

    // The server's RSS and CPU once a second, and the pipeline queue's depth.
    let stop = Arc::new(AtomicBool::new(false));
    let samples: Arc<Mutex<Vec<(f64, f64, f64)>>> = Arc::default();
    let deepest = Arc::new(Mutex::new(0.0f64));
    let sampler = {
        let (stop, samples, deepest, http) =
            (stop.clone(), samples.clone(), deepest.clone(), server.http);
        std::thread::spawn(move || {
            let ticks_per_s = 100.0;
            let t0 = Instant::now();
            let mut last = proc_sample(pid).map(|(_, t)| t).unwrap_or(0);
            let mut last_t = t0;
            while !stop.load(Ordering::SeqCst) {
                std::thread::sleep(Duration::from_secs(1));
                let (_, metrics) = common::http_get(http, "/metrics");
                let depth = metrics
                    .lines()
                    .filter(|l| l.starts_with("vrgps_pipeline_queue_depth"))
                    .filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
                    .fold(0.0, f64::max);
                if let Ok(mut d) = deepest.lock() {
                    *d = d.max(depth);
                }
                let Some((rss, ticks)) = proc_sample(pid) else { break };
                let now = Instant::now();
                let cpu = (ticks - last) as f64 / ticks_per_s / (now - last_t).as_secs_f64();
                (last, last_t) = (ticks, now);
                if let Ok(mut s) = samples.lock() {
                    s.push((t0.elapsed().as_secs_f64(), rss, cpu * 100.0));
                }
            }
        })
    };

    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime");
    let started = Instant::now();
    let sent: Vec<Sent> = runtime.block_on(async {
        let tasks: Vec<_> = (1..=rigs)
            .map(|k| {
                let (sim, cache, http) = (sim.clone(), cache.clone(), server.http);
                let endpoint = endpoint.clone();
                tokio::spawn(async move {
                    // Rigs start a little apart, as people do.
                    tokio::time::sleep(Duration::from_millis(700 * (k as u64 - 1))).await;
                    let mut sent = Sent::default();
                    while started.elapsed() < Duration::from_secs(seconds) {
                        let options = vrgps_sim::rig::RigOptions {
                            rig: format!("rig-{k}"),
                            token: format!("load-token-{k}-0123456789abcdef"),
                            server: http,
                            zenoh: vrgps_transport::ZenohSettings {
                                listen: Vec::new(),
                                connect: vec![endpoint.clone()],
                                ..Default::default()
                            },
                            real_time: true,
                            truth_dir: None,
                            headset: true,
                            camera: true,
                        };
                        let session = Session::new(sim.clone(), vrgps_transport::host_now_ns())
                            .with_frame_cache(cache.clone());
                        let report =
                            vrgps_sim::rig::run_session(session, options).await.expect("rig");
                        let count = |k: &str| *report.sent.get(k).unwrap_or(&0);
                        sent.frames += count("rgbd_frame");
                        sent.controls += count("session_control");
                        sent.acks += report.acks;
                        sent.rejects += report.rejects.len() as u64;
                        sent.runs += 1;
                    }
                    sent
                })
            })
            .collect();
        let mut out = Vec::new();
        for t in tasks {
            out.push(t.await.expect("rig task"));
        }
        out
    });
    let played_s = started.elapsed().as_secs_f64();

    // Let labelling finish (or show how far behind it stays).
    let catalog = data.join("catalog.sqlite");
    let unlabelled = || -> i64 {
        let c = rusqlite::Connection::open(&catalog).expect("catalog");
        c.query_row(
            "SELECT COUNT(*) FROM episodes WHERE state IN ('complete', 'incomplete') \
             AND labelled_ns IS NULL",
            [],
            |r| r.get(0),
        )
        .expect("count")
    };
    let t = Instant::now();
    while unlabelled() > 0 && t.elapsed() < Duration::from_secs(300) {
        std::thread::sleep(Duration::from_millis(250));
    }
    stop.store(true, Ordering::SeqCst);
    let _ = sampler.join();
    let (_, metrics) = common::http_get(server.http, "/metrics");

    println!(
        "load: {rigs} rig(s), {width}x{height}, colour {}, {seconds} s (played {played_s:.0} s; \
         {frames_per_take} frames a take, pre-rendered in {prerender_s:.1} s)",
        if jpeg > 0 { format!("JPEG q{jpeg}") } else { "rgb8".into() },
    );
    println!(
        "| rig | takes started / finished / labelled | frames sent / received / recorded / lost at the server | controls / acks / rejects | labelling backlog s: median / max |"
    );
    println!("|---|---|---|---|---|");
    let c = rusqlite::Connection::open(&catalog).expect("catalog");
    let mut all_lost = 0i64;
    for (k, s) in sent.iter().enumerate() {
        let rig = format!("rig-{}", k + 1);
        let rows: Vec<Row> = c
            .prepare(
                "SELECT state, frames, dropped_frames, last_ns, labelled_ns FROM episodes \
                 WHERE rig = ?1",
            )
            .expect("query")
            .query_map([&rig], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?, r.get(4)?)))
            .expect("rows")
            .map(|r| r.expect("row"))
            .collect();
        let finished = rows.iter().filter(|r| r.0 == "complete" || r.0 == "incomplete").count();
        let labelled = rows.iter().filter(|r| r.4.is_some()).count();
        let recorded: i64 = rows.iter().map(|r| r.1).sum();
        let lost: i64 = rows.iter().map(|r| r.2).sum();
        all_lost += lost;
        let mut backlog: Vec<f64> =
            rows.iter().filter_map(|r| Some((r.4? - r.3?) as f64 / 1e9)).collect();
        backlog.sort_by(f64::total_cmp);
        let median = backlog.get(backlog.len() / 2).copied().unwrap_or(f64::NAN);
        let max = backlog.last().copied().unwrap_or(f64::NAN);
        let received = common::metric(
            &metrics,
            &format!(
                "vrgps_messages_received_total{{rig=\"{rig}\",kind=\"rgbd_frame\",transport=\"Zenoh\"}}"
            ),
        );
        println!(
            "| {rig} | {} / {finished} / {labelled} | {} / {received} / {recorded} / {lost} | {} / {} / {} | {median:.1} / {max:.1} |",
            rows.len(),
            s.frames,
            s.controls,
            s.acks,
            s.rejects,
        );
    }
    let samples = samples.lock().map(|s| s.clone()).unwrap_or_default();
    let window = |from: f64, to: f64| -> Vec<(f64, f64)> {
        samples.iter().filter(|s| s.0 >= from && s.0 < to).map(|s| (s.1, s.2)).collect()
    };
    let minute = 60.0f64.min(played_s / 4.0);
    let second = window(minute, 2.0 * minute);
    let last = window(played_s - minute, played_s);
    let rss = |w: &[(f64, f64)]| mean(&w.iter().map(|s| s.0).collect::<Vec<_>>());
    let cpu = |w: &[(f64, f64)]| mean(&w.iter().map(|s| s.1).collect::<Vec<_>>());
    let peak = samples.iter().map(|s| s.1).fold(0.0, f64::max);
    println!(
        "server: RSS {:.0} MiB in the second {:.0} s, {:.0} MiB in the last (x{:.2}), peak {:.0} MiB; \
         CPU {:.0} % of one core (of 200 %) in the last {:.0} s; pipeline queue at most {}; \
         frames lost at the server {all_lost}",
        rss(&second),
        minute,
        rss(&last),
        rss(&last) / rss(&second).max(1e-9),
        peak,
        cpu(&last),
        minute,
        deepest.lock().map(|d| *d).unwrap_or(0.0),
    );
    let rss_line: Vec<String> = samples
        .iter()
        .step_by(10)
        .map(|s| format!("{:.0}s {:.0}MiB {:.0}%", s.0, s.1, s.2))
        .collect();
    println!("server over time (every 10 s): {}", rss_line.join(", "));
    // Every take is finished and labelled: stopping the server loses nothing, and its data
    // directory stays for the next step.
    let (kept, _) = server.kill();
    let data = kept.path().join("data");

    // A take's post-processing (segmentation, labels, quality checks, the file rewritten)
    // on the idle machine: `vrgps relabel` of the first take, three times, against the
    // take's length.
    let (id, first, last): (String, i64, i64) = c
        .query_row(
            "SELECT id, first_ns, last_ns FROM episodes WHERE state = 'complete' ORDER BY id",
            [],
            |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)),
        )
        .expect("a complete take");
    drop(c);
    let take_s = (last - first) as f64 / 1e9;
    let mut runs: Vec<f64> = (0..3)
        .map(|_| {
            let t = Instant::now();
            let out = std::process::Command::new(env!("CARGO_BIN_EXE_vrgps"))
                .args(["relabel", &id, "--data-dir"])
                .arg(&data)
                .env("VRGPS_LOG", "warn")
                .output()
                .expect("relabel");
            assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
            t.elapsed().as_secs_f64()
        })
        .collect();
    runs.sort_by(f64::total_cmp);
    println!(
        "post-processing of one take on the idle machine (`vrgps relabel`, median of 3): \
         {:.2} s for a {take_s:.1} s take = {:.1}x real time",
        runs[1],
        take_s / runs[1]
    );
}

fn main() {
    let rigs: Vec<usize> = std::env::var("VRGPS_LOAD_RIGS")
        .unwrap_or_else(|_| "1,2".into())
        .split(',')
        .filter_map(|v| v.trim().parse().ok())
        .collect();
    let seconds = env("VRGPS_LOAD_SECONDS", 60u64);
    let size = std::env::var("VRGPS_LOAD_SIZE").unwrap_or_else(|_| "848x480".into());
    let (w, h) = size
        .split_once('x')
        .and_then(|(w, h)| Some((w.parse().ok()?, h.parse().ok()?)))
        .unwrap_or((848, 480));
    let jpeg = env("VRGPS_LOAD_JPEG", 90u8);
    for n in rigs {
        run(n, seconds, (w, h), jpeg);
    }
}
