//! A lab's network faults between a rig and its server, through the fault-injecting relay
//! of `vrgps-testkit` (no `tc netem` here), each asserting that nothing is lost or
//! doubled.

mod common;

use std::process::Command;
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
    let sim = Command::new(env!("CARGO_BIN_EXE_vrgps"))
        .args(["simulate", "--takes", "3", "--width", "212", "--height", "120"])
        .arg("--sim-config")
        .arg(&sim_config)
        .args(["--server", &relay.addr().to_string()])
        .args(["--zenoh-connect", &format!("tcp/127.0.0.1:{}", server.zenoh_port)])
        .env("VRGPS_LOG", "warn")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("start the simulator");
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
