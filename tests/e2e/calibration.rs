//! End-to-end calibration: a simulated calibration session played into a real server,
//! recorded off zenoh by `vrgps record-session`, solved by `vrgps calibrate` and stored in
//! the catalog; the next take is recorded and labelled with it.

use crate::common;

use std::io::{BufRead as _, BufReader};
use std::process::{Command, Stdio};
use std::time::Duration;

use common::RunningServer;

fn vrgps() -> Command {
    Command::new(env!("CARGO_BIN_EXE_vrgps"))
}

#[test]
fn a_recorded_calibration_session_is_solved_stored_and_used() {
    let server = RunningServer::start();
    let zenoh = format!("tcp/127.0.0.1:{}", server.zenoh_port);
    let dir = tempfile::tempdir().expect("tempdir");
    let session = dir.path().join("calibration.mcap");
    // The camera connects to the recorder too: zenoh peers do not forward for one another.
    let recorder_zenoh = format!("tcp/127.0.0.1:{}", common::free_port());
    let mut recorder = vrgps()
        .arg("record-session")
        .arg(&session)
        .args(["--rig", "rig-1", "--zenoh-connect", &zenoh, "--idle-s", "3"])
        .args(["--zenoh-listen", &recorder_zenoh])
        .env("VRGPS_LOG", "info,zenoh=warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start record-session");
    // Wait until it subscribes.
    let mut stderr = BufReader::new(recorder.stderr.take().expect("stderr"));
    let mut line = String::new();
    while !line.contains("recording session") {
        line.clear();
        assert!(stderr.read_line(&mut line).expect("read") > 0, "record-session ended early");
    }
    let sim = vrgps()
        .args(["simulate", "--calibration", "--seed", "11", "--width", "848", "--height", "480"])
        .args(["--server", &server.http.to_string(), "--zenoh-connect", &zenoh])
        .args(["--zenoh-connect", &recorder_zenoh])
        .env("VRGPS_LOG", "warn")
        .output()
        .expect("run the calibration session");
    assert!(sim.status.success(), "{}", String::from_utf8_lossy(&sim.stderr));
    let recorded = recorder.wait_with_output().expect("record-session");
    assert!(recorded.status.success(), "record-session failed");
    let report: serde_json::Value =
        serde_json::from_slice(&recorded.stdout).expect("record-session report");
    assert!(report["frames"].as_u64() > Some(800), "{report}");

    let out = vrgps()
        .arg("calibrate")
        .arg(&session)
        .args(["--rig", "rig-1", "--board", "9x7", "--square-mm", "30"])
        .arg("--data-dir")
        .arg(server.data_path())
        .output()
        .expect("run vrgps calibrate");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(0), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    let c: serde_json::Value = serde_json::from_str(stdout.trim()).expect("report");
    let id = c["id"].as_str().expect("calibration id").to_owned();
    // The simulator's true bracket: 6 cm up, 3 cm forward, 12° (0.21 rad) down.
    let t = &c["calibration"]["camera_from_headset_translation_m"];
    let r = &c["calibration"]["camera_from_headset_rotation_rad"];
    let truth = [[0.0, 0.06, -0.03], [-0.21, 0.0, 0.0]];
    for k in 0..3 {
        let dt = (t[k].as_f64().expect("t") - truth[0][k]).abs();
        let dr = (r[k].as_f64().expect("r") - truth[1][k]).abs();
        assert!(dt < 0.001 && dr < 0.1f64.to_radians(), "{c}");
    }

    // The next take uses it: its catalog row names it, its file carries it, and its labels
    // were made with it.
    let demo = vrgps()
        .args(["simulate", "--takes", "1", "--width", "424", "--height", "240"])
        .args(["--server", &server.http.to_string(), "--zenoh-connect", &zenoh])
        .env("VRGPS_LOG", "warn")
        .output()
        .expect("run a take");
    assert!(demo.status.success(), "{}", String::from_utf8_lossy(&demo.stderr));
    assert!(server.wait_for_log("episode labelled", Duration::from_secs(30)), "{}", server.log());
    let db = rusqlite::Connection::open(server.data_path().join("catalog.sqlite")).expect("db");
    let (used, summary): (String, String) = db
        .query_row(
            "SELECT calibration_id, summary FROM episodes JOIN episode_labels ON episode_id = id \
             WHERE part_class != 'calibration'",
            [],
            |r| Ok((r.get(0)?, r.get(1)?)),
        )
        .expect("the take's row");
    assert_eq!(used, id);
    assert!(summary.contains(&id), "{summary}");

    // Relabelling with the newest calibration names it too.
    let take: String = db
        .query_row("SELECT id FROM episodes WHERE part_class != 'calibration'", [], |r| r.get(0))
        .expect("the take");
    let out = vrgps()
        .args(["relabel", &take, "--latest-calibration", "--data-dir"])
        .arg(server.data_path())
        .output()
        .expect("run vrgps relabel");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let relabelled: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    assert_eq!(relabelled["labels"]["calibration"], format!("vrgps calibrate {id}"));
    // Labelled twice, the file is still whole, with one set of labels.
    let file = relabelled["file"].as_str().expect("file");
    let out = vrgps().args(["verify", file]).output().expect("run vrgps verify");
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stdout));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).expect("verify json");
    let frames = relabelled["labels"]["frames"].as_u64().expect("frames");
    assert_eq!(report["channels"]["/gps/labels"].as_u64(), Some(frames), "{report}");
    assert_eq!(report["channels"]["/gps/labels/scene"].as_u64(), Some(frames), "{report}");
}

#[test]
fn a_session_without_a_board_is_refused_with_the_reason() {
    let dir = tempfile::tempdir().expect("tempdir");
    let data = dir.path().join("data");
    let out = vrgps()
        .args(["demo", "--exit", "--takes", "1", "--width", "212", "--height", "120", "--fast"])
        .args(common::demo_ports())
        .arg("--data-dir")
        .arg(&data)
        .env("VRGPS_LOG", "warn")
        .output()
        .expect("run vrgps demo");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let episode = std::fs::read_dir(data.join("episodes/rig-1"))
        .expect("episodes")
        .filter_map(Result::ok)
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|e| e == "mcap"))
        .expect("an episode");
    let out = vrgps()
        .arg("calibrate")
        .arg(&episode)
        .arg("--dry-run")
        .output()
        .expect("run vrgps calibrate");
    assert_eq!(out.status.code(), Some(1));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).expect("report");
    assert_eq!(report["accepted"], false);
    assert!(report["reason"].as_str().expect("reason").contains("views"), "{report}");
}
