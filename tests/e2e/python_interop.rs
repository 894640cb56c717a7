//! Interop: the official Python `eclipse-zenoh` package, with a codec written from
//! `docs/protocol.md`, publishes frames that the running server accepts and counts.
//!
//! Needs the project's Python environment (`scripts/test.sh` creates `.venv`); set
//! `VRGPS_PYTHON` to use another interpreter that has `eclipse-zenoh==1.10.2`.

use crate::common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use common::{RunningServer, metric, wait_for_metric};

fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("VRGPS_PYTHON") {
        return p.into();
    }
    let venv = Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python");
    assert!(
        venv.exists(),
        "no Python environment: run scripts/test.sh (it creates .venv), or set VRGPS_PYTHON"
    );
    venv
}

#[test]
fn python_eclipse_zenoh_publishes_frames_the_server_counts() {
    let server = RunningServer::start();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let output = Command::new(python())
        .arg(root.join("tests/python/zenoh_interop.py"))
        .arg(server.zenoh_port.to_string())
        .arg("rig-1")
        .arg(root.join("protocol/fixtures"))
        .output()
        .expect("run python");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "python failed: {stderr}\nserver log:\n{}", server.log());
    let report: serde_json::Value = serde_json::from_slice(&output.stdout)
        .unwrap_or_else(|e| panic!("bad report ({e}): {stderr}"));

    assert_eq!(report["reject"]["code"], "bad_checksum", "{report}");
    assert!(report["pong"]["t2_host_ns"].as_i64().is_some_and(|t| t > 0), "{report}");

    let sent = &report["sent"];
    let series = |kind: &str| {
        format!(r#"vrgps_messages_received_total{{rig="rig-1",kind="{kind}",transport="Zenoh"}}"#)
    };
    let text = wait_for_metric(&server, &series("rgbd_frame"), 4.0, Duration::from_secs(20));
    for kind in ["headset_pose", "hands", "camera_info", "rgbd_frame"] {
        assert_eq!(
            metric(&text, &series(kind)),
            sent[kind].as_f64().expect("count"),
            "{kind}: {text}"
        );
    }
    assert_eq!(
        metric(
            &text,
            r#"vrgps_bytes_received_total{rig="rig-1",kind="rgbd_frame",transport="Zenoh"}"#
        ),
        sent["rgbd_frame_bytes"].as_f64().expect("bytes")
    );
    assert_eq!(metric(&text, r#"vrgps_decode_errors_total{reason="bad_checksum"}"#), 1.0, "{text}");
}
