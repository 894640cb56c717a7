//! The audit log against someone with the catalog file: users added with `vrgps user add`,
//! takes reviewed through a real `vrgps serve`, then the catalog edited with plain SQL in
//! each of the ways issue 22 names. `vrgps audit verify` must exit 1 and name the row; the
//! server must say so at start-up.

use crate::common;

use std::path::Path;
use std::process::Command;

use common::RunningServer;

fn vrgps(args: &[&str], data: &Path) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_vrgps"))
        .args(args)
        .arg("--data-dir")
        .arg(data)
        .env("VRGPS_LOG", "warn")
        .output()
        .expect("run vrgps")
}

fn json(body: &[u8]) -> serde_json::Value {
    serde_json::from_slice(body)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(body)))
}

/// Three finished takes by `ann-0`, straight into the catalog (no file is read here).
fn three_takes(data: &Path) {
    use vrgps_storage::{Catalog, EpisodeFacts, EpisodeStats, Finished};
    let mut c = Catalog::open(&vrgps_storage::catalog_path(data)).expect("catalog");
    for i in 0..3u32 {
        let id = format!("rig-1-100-t{i:03}");
        let facts = EpisodeFacts {
            episode_id: id.clone(),
            rig: "rig-1".into(),
            take: i + 1,
            object_id: "obj-0".into(),
            part_class: "lid".into(),
            view_index: 0,
            annotator: "ann-0".into(),
            camera_serial: String::new(),
            headset_device: String::new(),
            started_host_ns: 1_800_000_000_000_000_000 + i64::from(i),
            calibration_id: String::new(),
        };
        let file = format!("episodes/rig-1/{id}.mcap");
        c.begin(&facts, &file).expect("begin");
        let finished = Finished {
            path: file.clone().into(),
            size_bytes: 1,
            sha256: "00".into(),
            stats: EpisodeStats { frames: 10, messages: 30, first_ns: None, last_ns: None },
        };
        c.finish(&id, "complete", "pinch", &file, &finished, None).expect("finish");
    }
}

/// A copy of the data directory's catalog, edited by `sql` (with the audit triggers
/// dropped first when `drop_triggers`), and what `vrgps audit verify` says of it.
fn tampered(
    data: &Path,
    drop_triggers: bool,
    sql: &str,
) -> (tempfile::TempDir, i32, serde_json::Value, String) {
    let copy = tempfile::tempdir().expect("tempdir");
    for file in ["catalog.sqlite", "catalog.sqlite-wal", "catalog.sqlite-shm"] {
        if data.join(file).exists() {
            std::fs::copy(data.join(file), copy.path().join(file)).expect("copy catalog");
        }
    }
    let db = rusqlite::Connection::open(copy.path().join("catalog.sqlite")).expect("open");
    if drop_triggers {
        db.execute_batch(
            "DROP TRIGGER audit_is_append_only_update; DROP TRIGGER audit_is_append_only_delete;
             DROP TRIGGER audit_is_never_replaced;",
        )
        .expect("drop triggers");
    }
    db.execute_batch(sql).expect("tamper");
    drop(db);
    let out = vrgps(&["audit", "verify"], copy.path());
    let report = json(&out.stdout);
    (copy, out.status.code().unwrap_or(-1), report, String::from_utf8_lossy(&out.stderr).into())
}

fn names_row(report: &serde_json::Value, seq: i64, words: &str) -> bool {
    report["problems"].as_array().into_iter().flatten().any(|p| {
        p["seq"].as_i64() == Some(seq) && p["what"].as_str().is_some_and(|w| w.contains(words))
    })
}

#[test]
fn audit_verify_names_every_kind_of_tampering() {
    let dir = tempfile::tempdir().expect("tempdir");
    let data = dir.path().join("data");
    three_takes(&data);
    let add = |name: &str, role: &str| {
        let out = vrgps(&["user", "add", name, "--role", role], &data);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8_lossy(&out.stdout).trim().to_owned()
    };
    let rob = add("rob", "reviewer");
    add("alice", "admin");
    let again = vrgps(&["user", "add", "rob", "--role", "admin"], &data);
    assert!(!again.status.success(), "adding a name that exists is refused");
    assert!(String::from_utf8_lossy(&again.stderr).contains("vrgps user rekey rob"));

    // Reviewed through the real server: in review, then rejected; a trim.
    let server = RunningServer::start_on(&data);
    assert!(server.log().contains("chain intact"), "{}", server.log());
    let take = "/api/v1/episodes/rig-1-100-t000";
    for (version, body) in
        [("\"1\"", r#"{"to":"in_review"}"#), ("\"2\"", r#"{"to":"rejected","reason":"hand lost"}"#)]
    {
        let (status, _, out) = common::request(
            server.http,
            "POST",
            &format!("{take}/review"),
            &rob,
            &[("Content-Type", "application/json"), ("If-Match", version)],
            body,
        );
        assert_eq!(status, 200, "{}", String::from_utf8_lossy(&out));
    }
    let (status, _, out) = common::request(
        server.http,
        "POST",
        "/api/v1/episodes/rig-1-100-t001/ranges",
        &rob,
        &[("Content-Type", "application/json"), ("If-Match", "\"1\"")],
        r#"{"kind":"trim","first_frame":1,"last_frame":3}"#,
    );
    assert_eq!(status, 201, "{}", String::from_utf8_lossy(&out));
    let (_, _, stats) = common::request(server.http, "GET", "/api/v1/stats", &rob, &[], "");
    let head = json(&stats)["audit_head"].clone();
    assert_eq!(head["seq"], 5, "two users, two decisions, a trim: {head}");
    let (_, _, log) = common::request(server.http, "GET", "/api/v1/audit", &rob, &[], "");
    let log = json(&log);
    assert_eq!(log[4]["hash"], head["hash"], "the head is the last row's hash");
    let (status, _) = server.terminate();
    assert!(status.success());

    // Untouched: exit 0.
    let out = vrgps(&["audit", "verify"], &data);
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stdout));
    let noted = format!("{}:{}", head["seq"], head["hash"].as_str().expect("hash"));
    let out = vrgps(&["audit", "verify", "--head", &noted], &data);
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stdout));

    // REPLACE with the triggers in place is refused outright.
    let db = rusqlite::Connection::open(data.join("catalog.sqlite")).expect("open");
    let replace = "REPLACE INTO audit (seq, at_ns, user, action, episode_id, detail, hash) \
        SELECT seq, at_ns, 'mallory', action, episode_id, detail, hash FROM audit WHERE seq = 4";
    let refused = db.execute(replace, []).expect_err("REPLACE is refused");
    assert!(refused.to_string().contains("never replaced"), "{refused}");
    drop(db);

    // A REPLACE once the triggers are dropped: the forged row 4 is named.
    let (_c, code, report, stderr) = tampered(&data, true, &format!("{replace};"));
    assert_eq!(code, 1, "{report}");
    assert!(names_row(&report, 4, "edited or replaced"), "{report}");
    assert!(stderr.contains("row 4"), "{stderr}");
    // An UPDATE of the rejection's reason.
    let (_c, code, report, _) = tampered(
        &data,
        true,
        "UPDATE audit SET detail = replace(detail, 'hand lost', 'fine') WHERE seq = 4;",
    );
    assert_eq!(code, 1);
    assert!(names_row(&report, 4, "edited"), "{report}");
    // A deleted row.
    let (_c, code, report, _) = tampered(&data, true, "DELETE FROM audit WHERE seq = 3;");
    assert_eq!(code, 1);
    assert!(names_row(&report, 3, "row 3 is missing"), "{report}");
    // A take accepted behind the log's back (no trigger involved).
    let (edited, code, report, _) = tampered(
        &data,
        false,
        "UPDATE episodes SET review_state = 'accepted', review_reason = NULL \
         WHERE id = 'rig-1-100-t000';",
    );
    assert_eq!(code, 1);
    assert!(
        report["problems"]
            .as_array()
            .into_iter()
            .flatten()
            .any(|p| p["episode_id"] == "rig-1-100-t000"
                && p["seq"] == 4
                && p["what"].as_str().is_some_and(|w| w.contains("review state is accepted"))),
        "{report}"
    );
    // A log rewritten hash by hash (here: emptied) no longer holds the head noted before.
    let (rewritten, _, _, _) = tampered(&data, true, "DELETE FROM audit;");
    let out = vrgps(&["audit", "verify", "--head", &noted], rewritten.path());
    assert_eq!(out.status.code(), Some(1));
    assert!(json(&out.stdout).to_string().contains("not in the chain"));

    // The server says so when it starts on the edited catalog.
    let server = RunningServer::start_on(edited.path());
    assert!(
        server.wait_for_log("audit log tampered with", std::time::Duration::from_secs(10)),
        "{}",
        server.log()
    );
    let (status, _) = server.terminate();
    assert!(status.success());
}
