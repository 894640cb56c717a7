//! `vrgps eval` on hand-computed cases: the paper's metrics per category.

use std::process::Command;

fn eval(truth: &str, predictions: &str) -> (Option<i32>, String, String) {
    let dir = tempfile::tempdir().expect("tempdir");
    let (t, p) = (dir.path().join("truth.jsonl"), dir.path().join("pred.jsonl"));
    std::fs::write(&t, truth).expect("write");
    std::fs::write(&p, predictions).expect("write");
    let out = Command::new(env!("CARGO_BIN_EXE_vrgps"))
        .arg("eval")
        .arg(&p)
        .arg(&t)
        .output()
        .expect("run vrgps eval");
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// A 2 m box centred on the origin: normalised units are metres.
const BOX: &str = r#""bbox": {"min": [-1, -1, -1], "max": [1, 1, 1]}"#;

#[test]
fn parallel_skew_identical_and_flipped_axes() {
    let truth = [
        // lid: the z axis, p on +x.
        format!(r#"{{"id": "same", "category": "lid", "joint": "revolute", "q1": [0,0,0], "q2": [0,0,1], "p": [0.5,0,0.5], {BOX}}}"#),
        format!(r#"{{"id": "flipped", "category": "lid", "joint": "revolute", "q1": [0,0,0], "q2": [0,0,1], "p": [0.5,0,0.5], {BOX}}}"#),
        format!(r#"{{"id": "parallel", "category": "door", "joint": "revolute", "q1": [0,0,0], "q2": [0,0,1], "p": [0.5,0,0.5], {BOX}}}"#),
        format!(r#"{{"id": "skew", "category": "door", "joint": "revolute", "q1": [0,0,0], "q2": [0,0,1], "p": [0.5,0,0.5], {BOX}}}"#),
        format!(r#"{{"id": "slide", "category": "drawer", "joint": "prismatic", "q1": [0,0,0], "q2": [0,0,1], "p": [0.2,0.1,0.4], {BOX}}}"#),
        // handle: p 0.2 from the z axis.
        format!(r#"{{"id": "shifted", "category": "handle", "joint": "revolute", "q1": [0,0,0], "q2": [0,0,1], "p": [0.2,0,0.5], {BOX}}}"#),
        format!(r#"{{"id": "turned", "category": "handle", "joint": "revolute", "q1": [0,0,0], "q2": [0,0,1], "p": [0.2,0,0.5], {BOX}}}"#),
        // A second drawer: the paper's L_po would score p moved off the plane through the
        // axis and p (0.3 along y), and nothing for 0.1 along the axis; APOE is the reverse.
        format!(r#"{{"id": "across", "category": "drawer", "joint": "prismatic", "q1": [0,0,0], "q2": [0,0,1], "p": [0.2,0,0.4], {BOX}}}"#),
    ]
    .join("\n");
    let predictions = [
        r#"{"id": "same", "q1": [0,0,0], "q2": [0,0,1], "p": [0.5,0,0.5]}"#,
        r#"{"id": "flipped", "q1": [0,0,1], "q2": [0,0,0], "p": [0.5,0,0.5]}"#,
        // 0.5 away, same direction; p at (0.8, 0.4) from the true axis: atan(0.5) = 26.57°.
        r#"{"id": "parallel", "q1": [0.3,0.4,0.2], "q2": [0.3,0.4,0.9], "p": [0.8,0.4,0.5]}"#,
        // Along x through (0, 0.25, 0.7): 90° off, 0.25 apart; p along +y from it: 90° off.
        r#"{"id": "skew", "q1": [0,0.25,0.7], "q2": [1,0.25,0.7], "p": [0,1,0.7]}"#,
        // Same axis; p 0.15 further along it.
        r#"{"id": "slide", "q1": [0,0,0], "q2": [0,0,1], "p": [0.9,-0.3,0.55]}"#,
        // The axis moved 0.05 along y, p right: L_pd is 0 (about its own axis: 14.04°).
        r#"{"id": "shifted", "q1": [0,0.05,0], "q2": [0,0.05,1], "p": [0.2,0,0.5]}"#,
        // p turned 45° about the true axis: L_pd = 1 − cos 45°, APDE 45°.
        r#"{"id": "turned", "q1": [0,0,0], "q2": [0,0,1], "p": [0.2,0.2,0.5]}"#,
        r#"{"id": "across", "q1": [0,0,0], "q2": [0,0,1], "p": [0.2,0.3,0.5]}"#,
    ]
    .join("\n");
    let (code, stdout, stderr) = eval(&truth, &predictions);
    assert_eq!(code, Some(0), "{stderr}");
    let m: serde_json::Value = serde_json::from_str(stdout.trim()).expect("json");
    let close = |v: &serde_json::Value, x: f64| (v.as_f64().expect("number") - x).abs() < 1e-6;
    assert!(close(&m["lid"]["aade"], 0.0) && close(&m["lid"]["aaoe"], 0.0), "{m}");
    assert!(close(&m["lid"]["apde"], 0.0), "{m}");
    // door: (0° + 90°) / 2, (0.5 + 0.25) / 2, part directions (26.57° + 90°) / 2.
    assert!(close(&m["door"]["aade"], 45.0), "{m}");
    assert!(close(&m["door"]["aaoe"], 0.375), "{m}");
    assert!(close(&m["door"]["apde"], (0.5f64.atan().to_degrees() + 90.0) / 2.0), "{m}");
    // drawer: (0.15 + 0.1) / 2, along the true axis.
    assert!(close(&m["drawer"]["apoe"], 0.125) && m["drawer"]["apde"].is_null(), "{m}");
    // handle: axis offsets (0.05 + 0) / 2, part directions (0° + 45°) / 2.
    assert!(close(&m["handle"]["aaoe"], 0.025), "{m}");
    assert!(close(&m["handle"]["apde"], 22.5), "{m}");
    assert_eq!(m["all"]["count"], 8);
}

#[test]
fn a_bad_line_is_named() {
    let (code, _, stderr) = eval("{\"id\": 1}\n", "");
    assert_eq!(code, Some(1));
    assert!(stderr.contains("line 1"), "{stderr}");
}
