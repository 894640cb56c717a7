//! The headset client's C# core end to end: built by `unity-client/build.sh` (Mono),
//! `HeadlessHeadset.exe` plays an annotator against a real `vrgps serve` with a simulated
//! camera (`vrgps simulate --camera-only`): clock sync, object, view, q1 and q2, poses and
//! hands, a pinch of the other hand to start and one to stop. Then the server is restarted
//! under it; a control message sent while it is down must be acknowledged by the new
//! server after the client reconnects on its own, and a second take recorded with it.

use crate::common;

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use common::RunningServer;

/// A child process killed when the test ends, passed or not.
struct Killed(Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn headless() -> PathBuf {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/unity-client/HeadlessHeadset.exe");
    assert!(p.exists(), "run scripts/test.sh: it builds the C# core with unity-client/build.sh");
    p
}

/// The simulated camera of rig-1 into the server's zenoh endpoint, in real time.
fn camera(server: &RunningServer) -> Killed {
    let child = Command::new(env!("CARGO_BIN_EXE_vrgps"))
        .args(["simulate", "--camera-only", "--takes", "4", "--width", "424", "--height", "240"])
        .arg("--server")
        .arg(server.http.to_string())
        .arg("--zenoh-connect")
        .arg(format!("tcp/127.0.0.1:{}", server.zenoh_port))
        .env("VRGPS_LOG", "warn")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("vrgps simulate --camera-only");
    Killed(child)
}

/// The headless headset (`mono HeadlessHeadset.exe ARGS`) and its stdout, line by line.
fn client(exe: &Path, args: &[&str]) -> (Killed, mpsc::Receiver<String>) {
    client_with(exe, args, &[])
}

/// [`client`] with environment variables (`VRGPS_PIN`).
fn client_with(
    exe: &Path,
    args: &[&str],
    envs: &[(&str, &str)],
) -> (Killed, mpsc::Receiver<String>) {
    let child = Command::new("mono")
        .arg(exe)
        .args(args)
        .envs(envs.iter().copied())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("mono: .ci/run installs mono-runtime");
    let mut client = Killed(child);
    let (tx, lines) = mpsc::channel();
    let stdout = client.0.stdout.take().expect("stdout");
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    (client, lines)
}

/// The server on `data` at fixed ports (so the client can reconnect to a restarted one),
/// with its simulated camera.
fn start(data: &Path, http_port: u16, zenoh_port: u16) -> (RunningServer, Killed) {
    let server =
        RunningServer::start_at(tempfile::tempdir().expect("tempdir"), data, http_port, zenoh_port);
    let cam = camera(&server);
    (server, cam)
}

/// Waits for a line of the client containing `needle`; every line so far on failure.
fn expect(
    lines: &mpsc::Receiver<String>,
    seen: &mut Vec<String>,
    needle: &str,
    timeout: Duration,
) -> String {
    let deadline = std::time::Instant::now() + timeout;
    loop {
        let left = deadline.saturating_duration_since(std::time::Instant::now());
        match lines.recv_timeout(left) {
            Ok(line) => {
                seen.push(line.clone());
                if line.starts_with("failed") {
                    panic!("the headless headset failed:\n{}", seen.join("\n"));
                }
                if line.contains(needle) {
                    return line;
                }
            }
            Err(_) => panic!("no line with {needle:?} within {timeout:?}:\n{}", seen.join("\n")),
        }
    }
}

#[test]
fn the_csharp_core_records_takes_and_survives_a_server_restart() {
    let exe = headless();
    let dir = tempfile::tempdir().expect("tempdir");
    let data = dir.path().join("data");
    let (http_port, zenoh_port) = (common::free_port(), common::free_port());
    let (server, cam) = start(&data, http_port, zenoh_port);

    let url = format!("ws://127.0.0.1:{http_port}/v1/rigs/rig-1/headset");
    let (mut client, lines) =
        client(&exe, &[&url, "rig-1-dev-token", "door-0501", "door-0502", "3"]);
    let mut seen = Vec::new();
    let clock = expect(&lines, &mut seen, "clock offset_ns=", Duration::from_secs(30));
    let delay_ms: f64 = clock
        .rsplit("delay_ns=")
        .next()
        .and_then(|v| v.trim().parse::<f64>().ok())
        .map(|ns| ns / 1e6)
        .expect("delay");
    assert!(delay_ms < 20.0, "a loopback clock exchange takes {delay_ms} ms");
    expect(&lines, &mut seen, "take1 started", Duration::from_secs(30));
    let first = expect(&lines, &mut seen, "take1 stopped", Duration::from_secs(30));
    expect(&lines, &mut seen, "ready-for-restart", Duration::from_secs(5));

    // The server goes away under the client (and with it the camera's zenoh peer).
    let (status, _) = server.terminate();
    assert!(status.success());
    drop(cam);
    expect(&lines, &mut seen, "queued select_object", Duration::from_secs(30));
    std::thread::sleep(Duration::from_secs(1));
    let (server, cam) = start(&data, http_port, zenoh_port);
    let acked = expect(&lines, &mut seen, "acked-after-reconnect", Duration::from_secs(60));
    let second = expect(&lines, &mut seen, "take2 stopped", Duration::from_secs(60));
    expect(&lines, &mut seen, "done", Duration::from_secs(10));
    assert!(client.0.wait().expect("wait").success(), "{}", seen.join("\n"));
    drop(cam);
    assert!(seen.iter().any(|l| l == "dropped_stream_messages=0"), "{}", seen.join("\n"));
    let (status, _) = server.terminate();
    assert!(status.success());

    // Two episodes, each with the object the client had selected for it.
    let episode = |line: &str| line.rsplit("episode=").next().unwrap_or_default().to_owned();
    let (a, b) = (episode(&first), episode(&second));
    let conn = rusqlite::Connection::open(data.join("catalog.sqlite")).expect("catalog");
    let row = |id: &str| -> (String, String, u64) {
        conn.query_row("SELECT object_id, state, frames FROM episodes WHERE id = ?1", [id], |r| {
            Ok((r.get(0)?, r.get(1)?, r.get(2)?))
        })
        .unwrap_or_else(|e| panic!("episode {id}: {e}\n{}", seen.join("\n")))
    };
    let (object_a, state_a, frames_a) = row(&a);
    let (object_b, state_b, frames_b) = row(&b);
    assert_eq!((object_a.as_str(), state_a.as_str()), ("door-0501", "complete"), "{acked}");
    assert_eq!((object_b.as_str(), state_b.as_str()), ("door-0502", "complete"), "{acked}");
    // Three seconds at 30 fps, and more: the pre-roll.
    assert!(frames_a >= 80 && frames_b >= 80, "{frames_a} and {frames_b} frames");
}

/// The app restarted on the headset: a second `HeadlessHeadset.exe` process, whose
/// Stopwatch clock starts again from zero, against the same server. Its take records as
/// the first one did; in it the runtime loses the head for a second, which the episode's
/// labels and quality checks carry. Each run ends with a WebSocket close frame.
#[test]
fn a_restarted_csharp_core_records_its_take_too() {
    let exe = headless();
    let dir = tempfile::tempdir().expect("tempdir");
    let data = dir.path().join("data");
    let (http_port, zenoh_port) = (common::free_port(), common::free_port());
    let (server, cam) = start(&data, http_port, zenoh_port);
    let url = format!("ws://127.0.0.1:{http_port}/v1/rigs/rig-1/headset");
    let mut episodes = Vec::new();
    for (run, object, head) in [(1, "door-0601", "tracked"), (2, "door-0602", "lost")] {
        let (mut client, lines) =
            client(&exe, &[&url, "rig-1-dev-token", object, object, "3", "once", head]);
        let mut seen = Vec::new();
        let stopped = expect(&lines, &mut seen, "take1 stopped", Duration::from_secs(60));
        expect(&lines, &mut seen, "done", Duration::from_secs(10));
        assert!(client.0.wait().expect("wait").success(), "run {run}: {}", seen.join("\n"));
        episodes.push(stopped.rsplit("episode=").next().unwrap_or_default().to_owned());
    }
    // Both takes labelled (the server labels after each take), then the server stops.
    let conn = rusqlite::Connection::open(data.join("catalog.sqlite")).expect("catalog");
    let summary = |id: &str| -> Option<serde_json::Value> {
        conn.query_row(
            "SELECT summary FROM episode_labels JOIN episodes ON episode_id = id \
             WHERE id = ?1 AND labelled_ns IS NOT NULL",
            [id],
            |r| r.get::<_, String>(0),
        )
        .ok()
        .and_then(|j| serde_json::from_str(&j).ok())
    };
    let deadline = std::time::Instant::now() + Duration::from_secs(120);
    while episodes.iter().any(|id| summary(id).is_none()) {
        assert!(std::time::Instant::now() < deadline, "the takes were not labelled in time");
        std::thread::sleep(Duration::from_millis(250));
    }
    drop(cam);
    let (status, log) = server.terminate();
    assert!(status.success(), "{log}");
    // Stop() closed each connection with a close frame, not by dropping it.
    assert_eq!(log.matches("closed by headset").count(), 2, "{log}");
    assert!(!log.contains("ended without a close frame"), "{log}");
    // The head lost for a second of the second take: its quality check flags it, and
    // its frames say so in the labels; the first take's head was tracked throughout.
    let check = |id: &str, name: &str| -> serde_json::Value {
        let s = summary(id).expect("labelled");
        s["qa"]["checks"]
            .as_array()
            .and_then(|c| c.iter().find(|c| c["name"] == name).cloned())
            .unwrap_or_else(|| panic!("no {name} check: {s}"))
    };
    // The recentre as tracking came back is counted too.
    let recentred = check(&episodes[1], "recentred");
    assert_eq!(
        (recentred["value"].as_f64(), recentred["flagged"].as_bool()),
        (Some(1.0), Some(true))
    );
    assert_eq!(check(&episodes[0], "recentred")["flagged"], false);
    let (tracked, lost) =
        (check(&episodes[0], "head_tracking"), check(&episodes[1], "head_tracking"));
    assert_eq!((tracked["flagged"].as_bool(), tracked["value"].as_f64()), (Some(false), Some(0.0)));
    assert_eq!(lost["flagged"], true, "{lost}");
    let share = lost["value"].as_f64().expect("share");
    // One second of a take of about four (with the pre-roll).
    assert!((0.1..0.5).contains(&share), "{share} of the frames without head tracking");
    let flags: String = conn
        .query_row("SELECT qa_flags FROM episodes WHERE id = ?1", [&episodes[1]], |r| r.get(0))
        .expect("flags");
    assert!(flags.split(',').any(|f| f == "head_tracking"), "{flags}");
    // Each take started at its pinch (or the command it sends), not seconds later when the
    // pose's recording flag finally lay far enough past the old session's stop.
    let starts: Vec<&str> = log.lines().filter(|l| l.contains("take started")).collect();
    assert_eq!(starts.len(), 2, "{log}");
    assert!(starts.iter().all(|l| !l.contains("PoseFlag")), "{starts:#?}");
    for (id, object) in episodes.iter().zip(["door-0601", "door-0602"]) {
        let (got, state, frames): (String, String, u64) = conn
            .query_row("SELECT object_id, state, frames FROM episodes WHERE id = ?1", [id], |r| {
                Ok((r.get(0)?, r.get(1)?, r.get(2)?))
            })
            .unwrap_or_else(|e| panic!("episode {id:?}: {e}\n{log}"));
        assert_eq!((got.as_str(), state.as_str()), (object, "complete"));
        assert!(frames >= 80, "{frames} frames");
    }
}

/// The headset's link over TLS (issue 25): the server makes a self-signed certificate, the
/// C# core pins its fingerprint (the rig's setting; `VRGPS_PIN` here) and records a take
/// over `wss://`. With another fingerprint it refuses the server and says why, and no take
/// is recorded. Mono's ClientWebSocket cannot pin (it ignores both certificate callbacks),
/// so the core's `PinnedSocket` does the TLS and the upgrade itself.
#[test]
fn the_csharp_core_records_over_wss_with_a_pinned_certificate() {
    use std::ffi::OsStr;
    let exe = headless();
    let dir = tempfile::tempdir().expect("tempdir");
    let config = dir.path().join("server.toml");
    std::fs::write(&config, "[http.tls]\nself_signed = true\n").expect("config");
    let data = dir.path().join("data");
    let zenoh_port = common::free_port();
    let endpoint = format!("tcp/127.0.0.1:{zenoh_port}");
    let server = RunningServer::start_configured(
        tempfile::tempdir().expect("tempdir"),
        &data,
        0,
        (&endpoint, zenoh_port),
        &[OsStr::new("--config"), config.as_os_str()],
    );
    let log = server.log();
    let pin = log
        .split("https certificate SHA-256 fingerprint ")
        .nth(1)
        .and_then(|rest| rest.split_whitespace().next())
        .expect("the fingerprint in the log")
        .to_owned();
    let _cam = camera(&server);
    let url = format!("wss://localhost:{}/v1/rigs/rig-1/headset", server.http.port());
    let args = [url.as_str(), "rig-1-dev-token", "door-0701", "door-0701", "3", "once"];

    let wrong = format!("{}{}", if pin.starts_with('0') { "1" } else { "0" }, &pin[1..]);
    let (refused, lines) = client_with(&exe, &args, &[("VRGPS_PIN", wrong.as_str())]);
    let mut seen = Vec::new();
    let why =
        expect(&lines, &mut seen, "refused: the server's certificate", Duration::from_secs(30));
    assert!(why.contains(&pin) && why.contains(&wrong), "{why}");
    drop(refused);

    let (mut pinned, lines) = client_with(&exe, &args, &[("VRGPS_PIN", pin.as_str())]);
    let mut seen = Vec::new();
    expect(&lines, &mut seen, &format!("log connected to {url}"), Duration::from_secs(30));
    let stopped = expect(&lines, &mut seen, "take1 stopped", Duration::from_secs(60));
    expect(&lines, &mut seen, "done", Duration::from_secs(10));
    assert!(pinned.0.wait().expect("wait").success(), "{}", seen.join("\n"));
    let id = stopped.rsplit("episode=").next().unwrap_or_default().to_owned();
    let conn = rusqlite::Connection::open(data.join("catalog.sqlite")).expect("catalog");
    let (object, frames): (String, u64) = conn
        .query_row("SELECT object_id, frames FROM episodes WHERE id = ?1", [&id], |r| {
            Ok((r.get(0)?, r.get(1)?))
        })
        .unwrap_or_else(|e| panic!("episode {id}: {e}\n{}", seen.join("\n")));
    assert_eq!(object, "door-0701");
    assert!(frames >= 80, "{frames} frames");
    let episodes: i64 =
        conn.query_row("SELECT COUNT(*) FROM episodes", [], |r| r.get(0)).expect("count");
    assert_eq!(episodes, 1, "the refused client recorded something");
}
