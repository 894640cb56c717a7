//! A lab's network faults between a rig and its server, through the fault-injecting relay
//! of `vrgps-testkit` (no `tc netem` here), each asserting that nothing is lost or
//! doubled.

use crate::common;

use std::process::Command;

use sha2::Digest;
use std::time::{Duration, Instant};

use common::RunningServer;
use vrgps_testkit::Relay;

/// `(state, stop_reason, frames, dropped_frames)` of each episode, by take.
fn episodes(server: &RunningServer) -> Vec<(String, String, i64, i64)> {
    let conn =
        rusqlite::Connection::open(server.data_path().join("catalog.sqlite")).expect("catalog");
    let mut s = conn
        .prepare(
            "SELECT state, COALESCE(stop_reason, ''), frames, dropped_frames FROM episodes \
             ORDER BY take",
        )
        .expect("query");
    s.query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?)))
        .expect("rows")
        .map(|r| r.expect("row"))
        .collect()
}

/// `vrgps simulate` of `takes` takes at 212x120 with `sim_config`, its headset on `http`
/// and its camera on zenoh `endpoint`, quiet, its report on stdout.
fn simulate(
    takes: u32,
    sim_config: &std::path::Path,
    http: std::net::SocketAddr,
    endpoint: &str,
) -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_vrgps"));
    command
        .args(["simulate", "--takes", &takes.to_string(), "--width", "212", "--height", "120"])
        .arg("--sim-config")
        .arg(sim_config)
        .args(["--server", &http.to_string()])
        .args(["--zenoh-connect", endpoint])
        .env("VRGPS_LOG", "warn")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped());
    command
}

/// Three takes with a Wi-Fi stall between the headset and the server in the middle of
/// each (0.5 s, 2 s, 5 s, four seconds into the take, after its start pinch), and 30 % of
/// the pose and hands packets lost all along. TCP keeps what the stall holds, so every
/// control arrives, late, once: each start and stop gives one transition and one ack.
/// The camera's frames (zenoh) are not stalled, and all of them are in the files. Only the
/// 5 s stall is longer than the silence limit (3 s): that take is ended as incomplete at
/// the limit, with what came before kept; its late stop pinch starts nothing.
#[test]
fn wifi_stalls_during_takes_lose_nothing_and_end_a_take_only_past_the_silence_limit() {
    let server = RunningServer::start();
    let relay = Relay::start(server.http, 0);
    let dir = tempfile::tempdir().expect("tempdir");
    let sim_config = dir.path().join("sim.toml");
    // Lossy Wi-Fi for poses and hands; no camera drops, so a gap in a file's frame numbers
    // is a frame lost at the server.
    std::fs::write(&sim_config, "wifi_loss = 0.3\ncamera_drop = 0.0\n").expect("sim config");
    let endpoint = format!("tcp/127.0.0.1:{}", server.zenoh_port);
    let sim =
        simulate(3, &sim_config, relay.addr(), &endpoint).spawn().expect("start the simulator");
    // The session's clock starts about when the headset connects.
    let deadline = Instant::now() + Duration::from_secs(20);
    while relay.connections() == 0 && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(5));
    }
    assert_eq!(relay.connections(), 1, "the headset connected");
    let t0 = Instant::now();
    // A take is 9 s: start pinch at 2.6 s, stop pinch at 8.6 s.
    for (take, stall_s) in [0.5f64, 2.0, 5.0].into_iter().enumerate() {
        let at = Duration::from_secs_f64(take as f64 * 9.0 + 4.0);
        std::thread::sleep(at.saturating_sub(t0.elapsed()));
        relay.stall(Duration::from_secs_f64(stall_s));
    }
    let out = sim.wait_with_output().expect("simulator");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).expect("report");
    let controls = report["sent"]["session_control"].as_u64().expect("controls");
    // The object, then per take its view, start and stop.
    assert_eq!(controls, 1 + 3 * 3, "{report}");
    assert_eq!(report["acks"].as_u64(), Some(controls), "each acknowledged once: {report}");
    assert_eq!(report["rejects"].as_array().map(Vec::len), Some(0), "{report}");
    assert!(report["dropped"]["headset_pose"].as_u64() > Some(100), "lossy: {report}");
    assert_eq!(relay.connections(), 1, "one connection throughout");

    let deadline = Instant::now() + Duration::from_secs(30);
    let mut found = episodes(&server);
    while found.iter().any(|e| e.0 == "recording") && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(100));
        found = episodes(&server);
    }
    let log = server.log();
    assert_eq!(found.len(), 3, "one episode per start pinch, no more: {found:?}\n{log}");
    let states: Vec<&str> = found.iter().map(|e| e.0.as_str()).collect();
    assert_eq!(states, ["complete", "complete", "incomplete"], "{found:?}\n{log}");
    for (state, reason, frames, dropped) in &found {
        assert_eq!(*dropped, 0, "every frame that reached the server is in its file: {found:?}");
        if state == "complete" {
            // 6 s between the pinches and 1 s of pre-roll at 30 fps.
            assert!((195..=225).contains(frames), "{found:?}");
        } else {
            // Ended at the silence limit, 3 s into the stall: the 4 s before it (1.4 s of
            // them after the start pinch), the pre-roll, and the 3 s of silence.
            assert_eq!(reason, "silence", "{found:?}");
            assert!((130..=195).contains(frames), "what came before the dropout: {found:?}");
        }
    }
    // Each take handed to the labeller, labelled, and the backlog empty again.
    let metrics = common::wait_for_metric(
        &server,
        "vrgps_labelling_delay_seconds_count ",
        3.0,
        Duration::from_secs(60),
    );
    assert_eq!(common::metric(&metrics, "vrgps_labelling_delay_seconds_count "), 3.0);
    assert_eq!(common::metric(&metrics, "vrgps_labelling_queue_episodes "), 0.0, "{metrics}");
    assert_eq!(common::metric(&metrics, "vrgps_labelling_behind_seconds "), 0.0, "{metrics}");
    server.terminate();
}

/// One rig's episodes: `(state, stop_reason, frames, dropped_frames, first_ns, last_ns,
/// file_path, sha256)` in the order they started.
type Take = (String, String, i64, i64, i64, i64, String, String);

fn takes_of(data: &std::path::Path, rig: &str) -> Vec<Take> {
    let conn = rusqlite::Connection::open(data.join("catalog.sqlite")).expect("catalog");
    let mut s = conn
        .prepare(
            "SELECT state, COALESCE(stop_reason, ''), frames, dropped_frames, \
             COALESCE(first_ns, 0), COALESCE(last_ns, 0), file_path, COALESCE(sha256, '') \
             FROM episodes WHERE rig = ?1 ORDER BY started_ns",
        )
        .expect("query");
    s.query_map([rig], |r| {
        Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?, r.get(4)?, r.get(5)?, r.get(6)?, r.get(7)?))
    })
    .expect("rows")
    .map(|r| r.expect("row"))
    .collect()
}

/// Waits (up to 60 s) until each of `rigs` has `takes` takes finished and hashed, then
/// until labelling is idle, so files no longer change under a hash check.
fn settle(server: &RunningServer, rigs: &[&str], takes: usize) {
    let data = server.data_path();
    let settled = |rig: &&str| {
        let t = takes_of(&data, rig);
        t.len() >= takes && t.iter().all(|e| e.0 != "recording" && !e.7.is_empty())
    };
    let deadline = Instant::now() + Duration::from_secs(60);
    while !rigs.iter().all(settled) && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(200));
    }
    common::wait_for_metric(
        server,
        "vrgps_labelling_queue_episodes ",
        0.0,
        Duration::from_secs(60),
    );
}

/// Every take of `rig` is what the catalog says (its file's SHA-256) with no frame lost,
/// and a complete one holds every frame: 6 s between the pinches and 1 s of pre-roll at
/// 30 fps.
fn check_takes(data: &std::path::Path, rig: &str, takes: &[Take]) {
    for (i, (state, _, frames, dropped, _, _, path, sha256)) in takes.iter().enumerate() {
        let hex = sha256_of(&data.join(path));
        assert_eq!(&hex, sha256, "{rig} take {}: the file is what the catalog says", i + 1);
        assert_eq!(*dropped, 0, "{rig} take {}: no frame lost: {takes:?}", i + 1);
        if state == "complete" {
            assert!((195..=225).contains(frames), "{rig}: {takes:?}");
        }
    }
}

/// A file's SHA-256, hex, as the catalog keeps it.
fn sha256_of(path: &std::path::Path) -> String {
    let bytes = std::fs::read(path).expect("episode file");
    sha2::Sha256::digest(&bytes).iter().map(|b| format!("{b:02x}")).collect()
}

fn unix_ns() -> i64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).expect("clock").as_nanos()
        as i64
}

/// A test's three configured rigs (`rig-1` … `rig-3`, each with its own token) and a
/// simulator setting without camera drops, so a gap in a file's frame numbers is a frame
/// lost at the server.
struct Rigs {
    dir: tempfile::TempDir,
    prefix: &'static str,
}

impl Rigs {
    fn new(prefix: &'static str) -> Rigs {
        let rigs = Rigs { dir: tempfile::tempdir().expect("tempdir"), prefix };
        let text: String =
            (1..=3).map(|k| format!("[rigs.rig-{k}]\ntoken = \"{}\"\n", rigs.token(k))).collect();
        std::fs::write(rigs.config(), text).expect("config");
        std::fs::write(rigs.sim_config(), "camera_drop = 0.0\n").expect("sim config");
        rigs
    }

    fn token(&self, k: usize) -> String {
        format!("{}-token-{k}-0123456789abcdef", self.prefix)
    }

    /// The server's `--config`.
    fn config(&self) -> std::path::PathBuf {
        self.dir.path().join("rigs.toml")
    }

    fn sim_config(&self) -> std::path::PathBuf {
        self.dir.path().join("sim.toml")
    }

    /// `vrgps simulate` of rig `k`'s `takes` takes at 212x120 into the server at `http`
    /// and zenoh `endpoint`; its report on stdout.
    fn simulate(
        &self,
        k: usize,
        takes: u32,
        http: std::net::SocketAddr,
        endpoint: &str,
    ) -> std::process::Child {
        simulate(takes, &self.sim_config(), http, endpoint)
            .args(["--seed", &k.to_string(), "--rig", &format!("rig-{k}")])
            .args(["--token", &self.token(k)])
            .spawn()
            .expect("start a simulator")
    }
}

/// Three rigs record three takes each; the server is killed (SIGKILL) in the middle of
/// everyone's second take and started again a second later on the same ports and data.
/// Every first take (finished before the kill) is intact: its file hashes to what the
/// catalog says and holds every frame. Every second take is recovered with at most the
/// last second before the kill lost. The rigs reconnect by themselves (the headset's
/// WebSocket and the camera's zenoh session), the rest of the second take (still
/// "recording" on the headset) starts nothing, and every third take is recorded whole on
/// the new server.
#[test]
fn the_server_killed_under_three_rigs_keeps_every_take_and_the_rigs_record_on() {
    let rigs = Rigs::new("fault");
    let config = rigs.config();
    let (http_port, zenoh_port) = (common::free_port(), common::free_port());
    let endpoint = format!("tcp/127.0.0.1:{zenoh_port}");
    let start = |data_dir: tempfile::TempDir| {
        let data = data_dir.path().join("data");
        RunningServer::start_configured(
            data_dir,
            &data,
            http_port,
            (&endpoint, zenoh_port),
            &[std::ffi::OsStr::new("--config"), config.as_os_str()],
        )
    };
    let server = start(tempfile::tempdir().expect("data dir"));
    let sims: Vec<_> = (1..=3)
        .map(|k| {
            let sim = rigs.simulate(k, 3, server.http, &endpoint);
            std::thread::sleep(Duration::from_millis(300));
            sim
        })
        .collect();
    // Takes are 9 s: start pinch at 2.6 s, stop at 8.6 s. Every rig is in its second take
    // from 12.2 s to 17.6 s after the first connected.
    assert!(server.wait_for_log("take started", Duration::from_secs(30)), "{}", server.log());
    let t0 = Instant::now() - Duration::from_millis(2600);
    std::thread::sleep(Duration::from_secs(14).saturating_sub(t0.elapsed()));
    let killed_ns = unix_ns();
    let (data_dir, first_log) = server.kill();
    std::thread::sleep(Duration::from_secs(1));
    let server = start(data_dir);
    let data = server.data_path();

    for (k, sim) in sims.into_iter().enumerate() {
        let out = sim.wait_with_output().expect("simulator");
        assert!(out.status.success(), "rig-{}: {}", k + 1, String::from_utf8_lossy(&out.stderr));
        let report: serde_json::Value = serde_json::from_slice(&out.stdout).expect("report");
        assert_eq!(report["connections"].as_u64(), Some(2), "reconnected once: {report}");
        assert_eq!(report["unanswered"].as_u64(), Some(0), "every control answered: {report}");
    }
    settle(&server, &["rig-1", "rig-2", "rig-3"], 3);
    let log = format!("{first_log}\n--- restarted ---\n{}", server.log());
    for k in 1..=3 {
        let rig = format!("rig-{k}");
        let takes = takes_of(&data, &rig);
        let states: Vec<&str> = takes.iter().map(|t| t.0.as_str()).collect();
        assert_eq!(states, ["complete", "recovered", "complete"], "{rig}: {takes:?}\n{log}");
        check_takes(&data, &rig, &takes);
        for (state, _, frames, _, first_ns, last_ns, ..) in &takes {
            if state != "complete" {
                // Recovered: up to the last second before the kill (the sync interval).
                let lost_s = (killed_ns - last_ns) as f64 / 1e9;
                assert!(lost_s <= 1.0, "{rig}: {lost_s:.2} s lost before the kill: {takes:?}");
                let span_s = (last_ns - first_ns) as f64 / 1e9;
                let expected = span_s * 30.0;
                assert!(
                    (*frames as f64 - expected).abs() <= 6.0,
                    "{rig}: {frames} frames over {span_s:.2} s: {takes:?}"
                );
            }
        }
    }
    server.terminate();
}

/// `vrgps simulate` of three takes at 212x120 with `sim_config`, quiet, one side of the
/// rig only (`--camera-only` or `--headset-only`).
fn half_rig(
    server: &RunningServer,
    side: &str,
    sim_config: &std::path::Path,
) -> std::process::Child {
    let endpoint = format!("tcp/127.0.0.1:{}", server.zenoh_port);
    simulate(3, sim_config, server.http, &endpoint).arg(side).spawn().expect("start a simulator")
}

/// The camera node killed in the middle of the first take (as a USB unplug would take the
/// camera away) and started again 2.5 s later, its frame numbers starting again. The
/// rule (README "Recording"): a camera silent past the silence limit ends the take as
/// incomplete, and so does a camera whose frame numbers start again, since its frames
/// could not be told from the take's earlier ones; the headset's late evidence of that
/// take starts nothing. The silence limit is 5 s here, so it is the restart that ends the
/// take. The server marks the camera gone (2 s) and back; everything written before is in
/// the file, and the next two takes are recorded whole.
#[test]
fn a_camera_killed_and_restarted_mid_take_ends_it_and_loses_nothing_written() {
    let dir = tempfile::tempdir().expect("tempdir");
    let config = dir.path().join("silence.toml");
    std::fs::write(&config, "[recording]\nsilence_ms = 5000\n").expect("config");
    // No camera drops: a gap in a file's frame numbers is a frame lost at the server.
    let sim_config = dir.path().join("sim.toml");
    std::fs::write(&sim_config, "camera_drop = 0.0\n").expect("sim config");
    let data_dir = tempfile::tempdir().expect("data dir");
    let data = data_dir.path().join("data");
    let zenoh_port = common::free_port();
    let server = RunningServer::start_configured(
        data_dir,
        &data,
        0,
        (&format!("tcp/127.0.0.1:{zenoh_port}"), zenoh_port),
        &[std::ffi::OsStr::new("--config"), config.as_os_str()],
    );
    let headset = half_rig(&server, "--headset-only", &sim_config);
    let mut camera = half_rig(&server, "--camera-only", &sim_config);
    assert!(server.wait_for_log("take started", Duration::from_secs(30)), "{}", server.log());
    // 2.4 s into the take (start pinch at 2.6 s of 9).
    std::thread::sleep(Duration::from_millis(2400));
    let killed_ns = unix_ns();
    let _ = camera.kill();
    let _ = camera.wait();
    assert!(
        server.wait_for_log("stream gone", Duration::from_secs(5)),
        "the camera marked gone: {}",
        server.log()
    );
    std::thread::sleep(Duration::from_millis(500));
    let mut camera = half_rig(&server, "--camera-only", &sim_config);
    let out = headset.wait_with_output().expect("headset");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).expect("report");
    assert_eq!(report["unanswered"].as_u64(), Some(0), "{report}");
    let _ = camera.kill();
    let _ = camera.wait();

    settle(&server, &["rig-1"], 3);
    let log = server.log();
    let takes = takes_of(&data, "rig-1");
    let states: Vec<(&str, &str)> = takes.iter().map(|t| (t.0.as_str(), t.1.as_str())).collect();
    assert_eq!(
        states,
        [("incomplete", "camera_restart"), ("complete", "command"), ("complete", "command")],
        "{takes:?}\n{log}"
    );
    check_takes(&data, "rig-1", &takes);
    for (state, _, frames, _, first_ns, last_ns, ..) in &takes {
        if state != "complete" {
            // Every frame up to the kill: the pre-roll and 2.4 s of the take at 30 fps,
            // and the take's last message is the restarted camera's first frame.
            assert!((90..=110).contains(frames), "{frames} frames before the kill: {takes:?}");
            let span_s = (last_ns - first_ns) as f64 / 1e9;
            assert!(*last_ns > killed_ns, "ended after the kill: {takes:?}");
            assert!(span_s < 7.0, "ended at the restart, {span_s:.1} s in: {takes:?}");
        }
    }
    let (_, rigs) = server.get("/api/v1/rigs");
    let rigs: serde_json::Value = serde_json::from_str(&rigs).expect("rigs json");
    let rig = &rigs[0];
    assert!(rig["camera"]["gone_count"].as_u64() >= Some(1), "camera marked gone: {rig}");
    assert_eq!(rig["camera_frames"]["restarts"].as_u64(), Some(1), "{rig}");
    let live = log.lines().filter(|l| l.contains("camera") && l.contains("stream is live")).count();
    assert_eq!(live, 2, "the camera live, gone, and live again: {log}");
    server.terminate();
}

/// What the flooding rig sent, and the rejections its WebSocket was answered.
#[derive(Debug, Default)]
struct Flood {
    over_zenoh: u64,
    over_websocket: u64,
    rejects_answered: u64,
}

/// One rig (`rig-3`, its own token) sends malformed frames at 1,000 a second, half of
/// them damaged camera frames over zenoh and half damaged poses over its headset
/// WebSocket, for as long as `running` holds.
async fn flood(
    server: std::net::SocketAddr,
    zenoh_port: u16,
    token: String,
    running: std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> Flood {
    use futures_util::{SinkExt, StreamExt};
    use tokio_tungstenite::tungstenite::{self, client::IntoClientRequest};
    use vrgps_protocol::{Message, MessageType, encode, samples};
    use vrgps_transport::{Source, ZenohSettings, stream_key};

    let session = vrgps_transport::open(&ZenohSettings::loopback(0, &[zenoh_port]))
        .await
        .expect("zenoh opens");
    let key = stream_key("rig-3", Source::Camera, MessageType::RgbdFrame);
    let publisher = vrgps_transport::matched_publisher(&session, key, Duration::from_secs(20))
        .await
        .expect("the server's subscriber");
    let mut request =
        format!("ws://{server}/v1/rigs/rig-3/headset").into_client_request().expect("request");
    request
        .headers_mut()
        .insert("Authorization", format!("Bearer {token}").parse().expect("header"));
    let (ws, _) = tokio_tungstenite::connect_async(request).await.expect("websocket");
    let (mut sink, mut stream) = ws.split();
    let answered = tokio::spawn(async move {
        let mut rejects = 0u64;
        while let Some(Ok(tungstenite::Message::Binary(b))) = stream.next().await {
            if let Ok(Message::Reject(_)) = vrgps_protocol::decode(b) {
                rejects += 1;
            }
        }
        rejects
    });
    let frame = encode(&Message::RgbdFrame(samples::rgbd_frame(160, 120, 7))).expect("frame");
    let pose = encode(&samples::headset_pose(1, false)).expect("pose");
    let mut out = Flood::default();
    let mut tick = tokio::time::interval(Duration::from_millis(1));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Burst);
    let mut i = 0u64;
    while running.load(std::sync::atomic::Ordering::SeqCst) {
        tick.tick().await;
        i += 1;
        if i.is_multiple_of(2) {
            publisher.put(common::damaged(&frame, i / 2)).await.expect("put");
            out.over_zenoh += 1;
        } else {
            let bad = common::damaged(&pose, i / 2);
            sink.send(tungstenite::Message::Binary(bad.into())).await.expect("send");
            out.over_websocket += 1;
        }
    }
    // The last rejections, then close.
    tokio::time::sleep(Duration::from_secs(2)).await;
    let _ = sink.send(tungstenite::Message::Close(None)).await;
    out.rejects_answered = tokio::time::timeout(Duration::from_secs(10), answered)
        .await
        .ok()
        .and_then(Result::ok)
        .unwrap_or(0);
    let _ = session.close().await;
    out
}

/// Two rigs record two takes each while a third sends malformed frames at 1,000 a second:
/// their takes are unaffected (every frame in the files, every control answered), and
/// every malformed frame is counted as rejected under the flooding rig, once.
#[test]
fn malformed_frames_at_a_thousand_a_second_leave_the_other_rigs_takes_whole() {
    let rigs = Rigs::new("flood");
    let config = rigs.config();
    let data_dir = tempfile::tempdir().expect("data dir");
    let data = data_dir.path().join("data");
    let zenoh_port = common::free_port();
    let endpoint = format!("tcp/127.0.0.1:{zenoh_port}");
    let server = RunningServer::start_configured(
        data_dir,
        &data,
        0,
        (&endpoint, zenoh_port),
        &[std::ffi::OsStr::new("--config"), config.as_os_str()],
    );
    let running = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(true));
    let flooder = {
        let (running, http, token) = (running.clone(), server.http, rigs.token(3));
        std::thread::spawn(move || {
            tokio::runtime::Builder::new_multi_thread()
                .worker_threads(1)
                .enable_all()
                .build()
                .expect("runtime")
                .block_on(flood(http, zenoh_port, token, running))
        })
    };
    // The flood is on before the rigs start.
    common::wait_for_metric(
        &server,
        r#"vrgps_messages_rejected_total{rig="rig-3",kind="rgbd_frame",transport="Zenoh",reason="bad_checksum"}"#,
        1.0,
        Duration::from_secs(20),
    );
    let sims: Vec<_> = (1..=2).map(|k| rigs.simulate(k, 2, server.http, &endpoint)).collect();
    let started = Instant::now();
    let reports: Vec<serde_json::Value> = sims
        .into_iter()
        .map(|sim| {
            let out = sim.wait_with_output().expect("simulator");
            assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
            serde_json::from_slice(&out.stdout).expect("report")
        })
        .collect();
    let flooded_s = started.elapsed().as_secs_f64();
    running.store(false, std::sync::atomic::Ordering::SeqCst);
    let flood = flooder.join().expect("flooder");
    let sent = flood.over_zenoh + flood.over_websocket;
    assert!(
        sent as f64 >= 900.0 * flooded_s,
        "{sent} malformed frames in {flooded_s:.0} s is not 1,000 a second: {flood:?}"
    );

    let rejected_of = |text: &str, rig: &str| -> f64 {
        let prefix = format!("vrgps_messages_rejected_total{{rig=\"{rig}\"");
        text.lines()
            .filter(|l| l.starts_with(&prefix))
            .filter_map(|l| l.rsplit(' ').next().and_then(|v| v.parse::<f64>().ok()))
            .sum()
    };
    let deadline = Instant::now() + Duration::from_secs(30);
    let mut metrics = server.get("/metrics").1;
    while rejected_of(&metrics, "rig-3") < sent as f64 && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(100));
        metrics = server.get("/metrics").1;
    }
    assert_eq!(rejected_of(&metrics, "rig-3"), sent as f64, "each counted once: {flood:?}");
    assert_eq!(flood.rejects_answered, flood.over_websocket, "each answered: {flood:?}");
    for rig in ["rig-1", "rig-2"] {
        assert_eq!(rejected_of(&metrics, rig), 0.0, "{rig}: nothing of its refused");
    }
    for report in &reports {
        let controls = report["sent"]["session_control"].as_u64().expect("controls");
        assert_eq!(report["acks"].as_u64(), Some(controls), "{report}");
        assert_eq!(report["unanswered"].as_u64(), Some(0), "{report}");
    }
    let deadline = Instant::now() + Duration::from_secs(30);
    let settled = |rig: &str| {
        let t = takes_of(&data, rig);
        t.len() >= 2 && t.iter().all(|e| e.0 != "recording")
    };
    while !(settled("rig-1") && settled("rig-2")) && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(200));
    }
    let log = server.log();
    for rig in ["rig-1", "rig-2"] {
        let takes = takes_of(&data, rig);
        let states: Vec<&str> = takes.iter().map(|t| t.0.as_str()).collect();
        assert_eq!(states, ["complete", "complete"], "{rig}: {takes:?}\n{log}");
        for (_, _, frames, dropped, ..) in &takes {
            assert_eq!(*dropped, 0, "{rig}: frames lost 0: {takes:?}");
            assert!((195..=225).contains(frames), "{rig}: {takes:?}");
        }
    }
    let warnings = log.matches("rejected message").count();
    assert!(warnings < 60, "rejections logged once per rig and reason per 10 s: {warnings}");
    server.terminate();
}
