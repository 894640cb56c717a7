//! Recording end to end: simulated takes become MCAP episodes that the official Python
//! reader opens with Foxglove's schemas, counted in the catalog; a SIGKILL mid-take loses at
//! most the last second, and the restarted server recovers the torn episode.

use crate::common;

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use common::RunningServer;

fn python() -> std::path::PathBuf {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python");
    assert!(p.exists(), "run scripts/test.sh: it creates .venv");
    p
}

/// Runs `check_episodes.py` on a data directory (and the simulator's truth): one JSON
/// object per episode.
fn check_episodes(data_dir: &Path, truth: Option<&Path>) -> Vec<serde_json::Value> {
    let out = Command::new(python())
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/check_episodes.py"))
        .arg(data_dir)
        .args(truth)
        .output()
        .expect("run check_episodes.py");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "check_episodes: {stderr}");
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("json line"))
        .collect()
}

#[test]
fn three_simulated_takes_are_three_episodes_the_python_reader_opens() {
    let dir = tempfile::tempdir().expect("tempdir");
    let data = dir.path().join("data");
    let out = Command::new(env!("CARGO_BIN_EXE_vrgps"))
        // Real time: the pre-roll is a second of host time, as on a real rig.
        .args(["demo", "--exit", "--takes", "3", "--width", "424", "--height", "240"])
        // Ports of its own: never the defaults a running server (or another test) holds.
        .args(common::demo_ports())
        .arg("--data-dir")
        .arg(&data)
        .arg("--truth")
        .arg(dir.path().join("truth"))
        .env("VRGPS_LOG", "info,zenoh=warn")
        .output()
        .expect("run vrgps demo");
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "demo failed:\n{log}");
    let episodes = check_episodes(&data, Some(&dir.path().join("truth")));
    assert_eq!(episodes.len(), 3, "{episodes:?}\n{log}");
    for e in &episodes {
        assert_eq!(e["state"], "complete", "{e}");
        // Labelled by the server after each take, through the real WebSocket and zenoh, and
        // as accurate as the labeller is on its own (label/tests/accuracy.rs: q 3.4 mm and
        // p 10 mm medians with the simulator's noise; here a little margin for timing).
        assert_eq!(e["labelled"], true, "{e}");
        let errors = &e["label_errors"];
        let q = errors["q_median_mm"].as_f64().expect("q error");
        let p = errors["p_median_mm"].as_f64().expect("p error");
        assert!(q < 6.0 && p < 15.0, "label errors against the truth: {errors}");
        assert!(errors["q_frames"].as_u64() > Some(150), "{errors}");
        // A clean simulated take: at most one quality flag (each costs at least 0.25).
        let score = e["qa_score"].as_f64().expect("a quality score");
        assert!(score > 0.5, "quality {score}, flags {}", e["qa_flags"]);
        // A take is 6 s between the pinches plus 1 s of pre-roll, at 30 fps, less the
        // simulator's 1 % dropped frames.
        let frames = e["frames"].as_u64().expect("frames");
        assert!((170..=240).contains(&frames), "{e}");
        // Segmented by the server too: a mask in nearly every frame, matching the truth
        // (segment/tests/segmentation.rs: medians 0.87-0.97 per class).
        let seg = &e["segmentation"];
        assert!(seg["segmented"].as_u64() >= Some(frames * 9 / 10), "{seg}");
        let iou = seg["median_iou"].as_f64().expect("IoU against the truth");
        assert!(iou > 0.8, "median mask IoU {iou}: {seg}");
    }
    let mut files: Vec<_> = std::fs::read_dir(data.join("episodes/rig-1"))
        .expect("episodes dir")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    files.sort();
    assert_eq!(files.len(), 3, "{files:?}");
    assert!(files.iter().all(|f| f.ends_with(".mcap")), "no .part left: {files:?}");

    // The command-line tools on these files.
    let vrgps = |args: &[&std::ffi::OsStr]| {
        let out = Command::new(env!("CARGO_BIN_EXE_vrgps")).args(args).output().expect("run");
        (out.status.code(), String::from_utf8_lossy(&out.stderr).into_owned())
    };
    let first = data.join("episodes/rig-1").join(&files[0]);
    assert_eq!(vrgps(&["verify".as_ref(), first.as_os_str()]).0, Some(0));
    let bytes = std::fs::read(&first).expect("read");
    let torn = dir.path().join("torn.mcap.part");
    std::fs::write(&torn, &bytes[..bytes.len() / 2]).expect("write");
    assert_eq!(vrgps(&["verify".as_ref(), torn.as_os_str()]).0, Some(1), "a torn file fails");
    let (code, stderr) = vrgps(&["recover".as_ref(), torn.as_os_str()]);
    assert_eq!(code, Some(3), "recovered with loss: {stderr}");
    let recovered = dir.path().join("torn.mcap");
    assert_eq!(vrgps(&["verify".as_ref(), recovered.as_os_str()]).0, Some(0));
    // A flipped bit inside the file: verify finds it (a chunk CRC, or the data section's),
    // and recover keeps what verifies, says so, and never re-signs the damage.
    let mut flipped = bytes.clone();
    flipped[bytes.len() / 3] ^= 0x10;
    let damaged = dir.path().join("flipped.mcap");
    std::fs::write(&damaged, &flipped).expect("write");
    let (code, stderr) = vrgps(&["verify".as_ref(), damaged.as_os_str()]);
    assert_eq!(code, Some(1), "a flipped bit fails verify: {stderr}");
    let mended = dir.path().join("mended.mcap");
    let (code, stderr) =
        vrgps(&["recover".as_ref(), damaged.as_os_str(), "--out".as_ref(), mended.as_os_str()]);
    assert_eq!(code, Some(3), "recovered with loss: {stderr}");
    assert_eq!(vrgps(&["verify".as_ref(), mended.as_os_str()]).0, Some(0));

    // Each take's timeline starts at its pre-roll, not at the context carried from before
    // it (placements, Hello, CameraInfo, clock exchanges), which keeps its arrival time as
    // the publish time.
    for name in &files {
        let bytes = std::fs::read(data.join("episodes/rig-1").join(name)).expect("read");
        let summary = mcap::Summary::read(&bytes).expect("summary").expect("a summary");
        let start = summary.stats.as_ref().expect("statistics").message_start_time;
        let first_image = mcap::MessageStream::new(&bytes)
            .expect("stream")
            .map(|m| m.expect("message"))
            .filter(|m| m.channel.topic == "/camera/colour_raw")
            .map(|m| m.log_time)
            .min()
            .expect("images");
        assert!(start <= first_image, "{name}");
        let lead_ms = (first_image - start) as f64 / 1e6;
        assert!(lead_ms < 100.0, "{name}: the timeline starts {lead_ms} ms before the first image");
    }

    // The catalog counts the camera frames missing from each take (gaps in the frame
    // numbers the file holds), as its quality check does.
    let conn = rusqlite::Connection::open(data.join("catalog.sqlite")).expect("catalog");
    let mut total_dropped = 0;
    for name in &files {
        let bytes = std::fs::read(data.join("episodes/rig-1").join(name)).expect("read");
        let mut numbers: Vec<u64> = mcap::MessageStream::new(&bytes)
            .expect("stream")
            .map(|m| m.expect("message"))
            .filter(|m| m.channel.topic == "/vrgps/raw/rgbd_frame")
            .map(|m| {
                let index: serde_json::Value = serde_json::from_slice(&m.data).expect("json");
                index["colour_frame_number"].as_u64().expect("frame number")
            })
            .collect();
        numbers.sort_unstable();
        let gaps: u64 = numbers.windows(2).map(|w| w[1] - w[0] - 1).sum();
        let id = name.strip_suffix(".mcap").expect("name");
        let stored: u64 = conn
            .query_row("SELECT dropped_frames FROM episodes WHERE id = ?1", [id], |r| r.get(0))
            .expect("row");
        assert_eq!(stored, gaps, "{name}");
        total_dropped += stored;
    }
    assert!(total_dropped > 0, "the simulator drops 1 % of frames");

    let junk = dir.path().join("junk.mcap.part");
    std::fs::write(&junk, b"not an episode").expect("write");
    let (code, stderr) = vrgps(&["recover".as_ref(), junk.as_os_str()]);
    assert_eq!(code, Some(1), "{stderr}");
    assert!(stderr.contains("nothing readable"), "{stderr}");
}

#[test]
fn a_sigkill_mid_take_loses_at_most_the_last_second() {
    let server = RunningServer::start();
    let mut sim = simulator(&server, ["424", "240"]).spawn().expect("start the simulator");
    assert!(server.wait_for_log("take started", Duration::from_secs(30)), "{}", server.log());
    let started = Instant::now();
    std::thread::sleep(Duration::from_millis(3000));
    let recorded_s = started.elapsed().as_secs_f64();
    let (dir, log) = server.kill();
    let _ = sim.kill();
    let _ = sim.wait();
    assert!(!log.contains("episode written"), "killed mid-take:\n{log}");
    let part = std::fs::read_dir(dir.path().join("data/episodes/rig-1"))
        .expect("episodes dir")
        .filter_map(Result::ok)
        .any(|e| e.file_name().to_string_lossy().ends_with(".mcap.part"));
    assert!(part, "the torn take is on disk as .part");

    // Restart on the same data: the torn episode is recovered and catalogued as such.
    let server = RunningServer::start_in(dir);
    assert!(
        server.wait_for_log("torn episode recovered", Duration::from_secs(30)),
        "{}",
        server.log()
    );
    assert!(
        server.wait_for_log("episode labelled", Duration::from_secs(30)),
        "the recovered take is labelled too: {}",
        server.log()
    );
    let episodes = check_episodes(&server.data_path(), None);
    assert_eq!(episodes.len(), 1, "{episodes:?}");
    let e = &episodes[0];
    assert_eq!(e["state"], "recovered", "{e}");
    // At 30 fps: the pre-roll second plus the seconds recorded, less at most one second
    // (the flush interval) and the simulator's drops and latency.
    let frames = e["frames"].as_f64().expect("frames");
    let expected = (1.0 + recorded_s) * 30.0;
    assert!(frames >= expected - 30.0 - 6.0, "{frames} frames of about {expected}: {e}");
    assert!(frames <= expected + 6.0, "{frames} frames of about {expected}: {e}");
}

/// `bytes` (a torn episode) with its first chunk's first record claiming an enormous
/// length, the chunk recompressed and its CRC left as it was: the file that made every
/// start-up abort on an allocation.
fn poison_first_chunk(bytes: &[u8]) -> Vec<u8> {
    let mut at = 8;
    loop {
        let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().expect("len")) as usize;
        if bytes[at] == 0x06 {
            break;
        }
        at += 9 + len;
    }
    let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().expect("len")) as usize;
    let body = &bytes[at + 9..at + 9 + len];
    let Ok(mcap::records::Record::Chunk { header, data }) = mcap::parse_record(0x06, body) else {
        panic!("a chunk at {at}")
    };
    let mut records =
        zstd::bulk::decompress(&data, header.uncompressed_size as usize).expect("zstd");
    records[1..9].copy_from_slice(&0x0a00_0000_0000_0013u64.to_le_bytes());
    let compressed = zstd::bulk::compress(&records, 1).expect("zstd");
    let mut chunk = Vec::new();
    for v in [header.message_start_time, header.message_end_time, header.uncompressed_size] {
        chunk.extend_from_slice(&v.to_le_bytes());
    }
    chunk.extend_from_slice(&header.uncompressed_crc.to_le_bytes());
    chunk.extend_from_slice(&4u32.to_le_bytes());
    chunk.extend_from_slice(b"zstd");
    chunk.extend_from_slice(&(compressed.len() as u64).to_le_bytes());
    chunk.extend_from_slice(&compressed);
    let mut out = bytes[..at].to_vec();
    out.push(0x06);
    out.extend_from_slice(&(chunk.len() as u64).to_le_bytes());
    out.extend_from_slice(&chunk);
    out.extend_from_slice(&bytes[at + 9 + len..]);
    out
}

/// `vrgps simulate` of one take in real time into `server`, at `[width, height]`, quiet.
fn simulator(server: &RunningServer, [width, height]: [&str; 2]) -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_vrgps"));
    command
        .args(["simulate", "--takes", "1", "--width", width, "--height", height])
        .args(["--server", &server.http.to_string()])
        .args(["--zenoh-connect", &format!("tcp/127.0.0.1:{}", server.zenoh_port)])
        .env("VRGPS_LOG", "warn")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null());
    command
}

#[test]
fn a_torn_take_that_cannot_be_recovered_is_quarantined_and_the_server_records_on() {
    let server = RunningServer::start();
    let mut sim = simulator(&server, ["212", "120"]).spawn().expect("start the simulator");
    assert!(server.wait_for_log("take started", Duration::from_secs(30)), "{}", server.log());
    std::thread::sleep(Duration::from_millis(2500));
    let (dir, _) = server.kill();
    let _ = sim.kill();
    let _ = sim.wait();
    let episodes = dir.path().join("data/episodes/rig-1");
    let part = std::fs::read_dir(&episodes)
        .expect("episodes dir")
        .filter_map(Result::ok)
        .map(|e| e.path())
        .find(|p| p.to_string_lossy().ends_with(".mcap.part"))
        .expect("the torn take");
    // Its first chunk (which holds every channel) poisoned; a torn file has no summary to
    // name the channels instead, so nothing of it can be proven.
    let torn = std::fs::read(&part).expect("read");
    std::fs::write(&part, poison_first_chunk(&torn)).expect("poison");
    let (code, stderr) = {
        let out = Command::new(env!("CARGO_BIN_EXE_vrgps"))
            .arg("recover")
            .arg(&part)
            .arg("--out")
            .arg(dir.path().join("tried.mcap"))
            .output()
            .expect("run");
        (out.status.code(), String::from_utf8_lossy(&out.stderr).into_owned())
    };
    assert_eq!(code, Some(1), "nothing provable, and no abort: {stderr}");

    let server = RunningServer::start_in(dir);
    assert!(
        server.wait_for_log("torn episode quarantined", Duration::from_secs(30)),
        "{}",
        server.log()
    );
    let name = part.file_name().expect("name").to_string_lossy().into_owned();
    let quarantined = server.data_path().join("quarantine/rig-1").join(&name);
    assert!(quarantined.exists(), "{} is in quarantine", quarantined.display());
    assert!(!part.exists(), "and no longer among the episodes");
    let conn = rusqlite::Connection::open(server.data_path().join("catalog.sqlite")).expect("db");
    let (state, reason, path): (String, String, String) = conn
        .query_row("SELECT state, stop_reason, file_path FROM episodes", [], |r| {
            Ok((r.get(0)?, r.get(1)?, r.get(2)?))
        })
        .expect("the torn take's row");
    assert_eq!(state, "failed");
    assert!(reason.starts_with("quarantined: ") && reason.contains("CRC"), "{reason}");
    assert_eq!(path, format!("quarantine/rig-1/{name}"));

    // The next take records.
    let status = simulator(&server, ["212", "120"]).status().expect("run vrgps simulate");
    assert!(status.success(), "{}", server.log());
    assert!(server.wait_for_log("episode written", Duration::from_secs(30)), "{}", server.log());
    let complete: u32 = conn
        .query_row("SELECT COUNT(*) FROM episodes WHERE state = 'complete'", [], |r| r.get(0))
        .expect("count");
    assert_eq!(complete, 1, "{}", server.log());
}

/// Mounts a small tmpfs (needs root, as CI runs); `None` with the reason where that is not
/// allowed.
fn small_disk(dir: &Path, megabytes: u32) -> Option<()> {
    std::fs::create_dir_all(dir).expect("mkdir");
    let out = Command::new("mount")
        .args(["-t", "tmpfs", "-o", &format!("size={megabytes}m"), "tmpfs"])
        .arg(dir)
        .output()
        .ok()?;
    if out.status.success() {
        Some(())
    } else {
        eprintln!("cannot mount a small disk here: {}", String::from_utf8_lossy(&out.stderr));
        None
    }
}

#[test]
fn a_full_disk_stops_the_take_with_a_clear_error_and_the_server_goes_on() {
    let dir = tempfile::tempdir().expect("tempdir");
    let data = dir.path().join("data");
    if small_disk(&data, 12).is_none() {
        eprintln!("SKIPPED: mounting a tmpfs needs root");
        return;
    }
    struct Unmount<'a>(&'a Path);
    impl Drop for Unmount<'_> {
        fn drop(&mut self) {
            let _ = Command::new("umount").arg("-l").arg(self.0).status();
        }
    }
    let _unmount = Unmount(&data);
    let server = RunningServer::start_on(&data);
    let sim = Command::new(env!("CARGO_BIN_EXE_vrgps"))
        .args(["simulate", "--takes", "1", "--width", "424", "--height", "240"])
        .args(["--server", &server.http.to_string()])
        .args(["--zenoh-connect", &format!("tcp/127.0.0.1:{}", server.zenoh_port)])
        .env("VRGPS_LOG", "warn")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("start the simulator");
    assert!(
        server.wait_for_log("recording stopped", Duration::from_secs(40)),
        "the full disk is reported:\n{}",
        server.log()
    );
    let log = server.log();
    assert!(log.contains("No space left on device"), "{log}");
    let sim_out = sim.wait_with_output().expect("simulator");
    let sim_log = String::from_utf8_lossy(&sim_out.stderr);
    assert!(sim_log.contains("recording stopped"), "the headset is told: {sim_log}");
    assert_eq!(server.get("/healthz").0, 200, "the server goes on");
}
