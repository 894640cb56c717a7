//! End-to-end: a real server and a simulated rig (`vrgps simulate`, a separate process that
//! speaks only the protocol) run one scripted session; the server's counters show every
//! pose, hand packet and frame the rig sent, and the script's totals less what the
//! simulator reports it dropped.

use crate::common;

use std::process::Command;
use std::time::Duration;

use common::{RunningServer, metric, wait_for_metric};

#[test]
fn a_simulated_session_is_counted_exactly_by_the_server() {
    let server = RunningServer::start();
    let truth = server.data_dir.path().join("truth");
    let output = Command::new(env!("CARGO_BIN_EXE_vrgps"))
        .args([
            "simulate", "--fast", "--takes", "1", "--width", "212", "--height", "120", "--class",
            "drawer", "--seed", "3",
        ])
        .arg("--server")
        .arg(server.http.to_string())
        .arg("--zenoh-connect")
        .arg(format!("tcp/127.0.0.1:{}", server.zenoh_port))
        .arg("--truth")
        .arg(&truth)
        .env("VRGPS_LOG", "warn")
        .output()
        .expect("run vrgps simulate");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "simulate failed: {stderr}\nserver log:\n{}", server.log());
    let report: serde_json::Value = serde_json::from_slice(&output.stdout).expect("a JSON report");
    let sent = |kind: &str| report["sent"][kind].as_f64().unwrap_or(0.0);
    let dropped = |kind: &str| report["dropped"][kind].as_f64().unwrap_or(0.0);

    // The script: one 9 s take, poses at 72 Hz, hands at 30 Hz, frames at 30 fps.
    assert_eq!(sent("headset_pose") + dropped("headset_pose"), 648.0, "{report}");
    assert_eq!(sent("hands") + dropped("hands"), 270.0, "{report}");
    assert_eq!(sent("rgbd_frame") + dropped("rgbd_frame"), 270.0, "{report}");
    assert!(dropped("rgbd_frame") > 0.0, "the default drop rate drops some frames: {report}");
    assert_eq!(sent("session_control"), 4.0);
    assert_eq!(report["acks"], 4, "{report}");
    assert_eq!(report["rejects"].as_array().map(Vec::len), Some(0), "{report}");

    let series = |kind: &str, transport: &str| {
        format!(
            r#"vrgps_messages_received_total{{rig="rig-1",kind="{kind}",transport="{transport}"}}"#
        )
    };
    let text = wait_for_metric(
        &server,
        &series("rgbd_frame", "Zenoh"),
        sent("rgbd_frame"),
        Duration::from_secs(30),
    );
    for kind in ["hello", "headset_pose", "hands", "session_control", "virtual_point", "status"] {
        assert_eq!(metric(&text, &series(kind, "Websocket")), sent(kind), "{kind}\n{text}");
    }
    for kind in ["rgbd_frame", "camera_info"] {
        assert_eq!(metric(&text, &series(kind, "Zenoh")), sent(kind), "{kind}\n{text}");
    }
    assert!(
        !text.contains("vrgps_messages_rejected_total{rig=\"rig-1\""),
        "nothing rejected:\n{text}"
    );

    // Ground truth: one line per frame, dropped ones included and marked.
    let lines = std::fs::read_to_string(truth.join("frames.jsonl")).expect("frames.jsonl");
    let frames: Vec<serde_json::Value> =
        lines.lines().map(|l| serde_json::from_str(l).expect("json line")).collect();
    assert_eq!(frames.len(), 270);
    assert_eq!(
        frames.iter().filter(|f| f["dropped"] == true).count() as f64,
        dropped("rgbd_frame")
    );
    let session: serde_json::Value =
        serde_json::from_slice(&std::fs::read(truth.join("session.json")).expect("session.json"))
            .expect("json");
    assert_eq!(session["format"], "vrgps-sim-truth/1");
    assert_eq!(session["clock_drift_ppm"], 80.0);
}

/// A restarted headset app's clock starts again from zero (the Unity client's is a
/// Stopwatch started with the app), and the camera node's frame numbers with it: two
/// simulated sessions, one after the other into one server, each record their take.
#[test]
fn a_second_session_with_its_clocks_started_again_records_its_take_too() {
    let server = RunningServer::start();
    for run in 1..=2 {
        let output = Command::new(env!("CARGO_BIN_EXE_vrgps"))
            .args(["simulate", "--fast", "--takes", "1", "--width", "212", "--height", "120"])
            .arg("--server")
            .arg(server.http.to_string())
            .arg("--zenoh-connect")
            .arg(format!("tcp/127.0.0.1:{}", server.zenoh_port))
            .env("VRGPS_LOG", "warn")
            .output()
            .expect("run vrgps simulate");
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(output.status.success(), "session {run}: {stderr}\n{}", server.log());
        let deadline = std::time::Instant::now() + Duration::from_secs(30);
        while server.log().matches("episode written").count() < run {
            assert!(
                std::time::Instant::now() < deadline,
                "session {run} recorded no take:\n{}",
                server.log()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }
    let conn = rusqlite::Connection::open(server.data_path().join("catalog.sqlite")).expect("db");
    let takes: Vec<(u32, String)> = conn
        .prepare("SELECT take, state FROM episodes ORDER BY started_ns")
        .expect("query")
        .query_map([], |r| Ok((r.get(0)?, r.get(1)?)))
        .expect("rows")
        .collect::<Result<_, _>>()
        .expect("rows");
    assert_eq!(takes, vec![(1, "complete".to_owned()), (2, "complete".to_owned())]);
}
