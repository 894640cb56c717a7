//! Review end to end: a simulated take recorded, labelled and segmented by the real
//! server, a reviewer added with `vrgps user add`, then the review API of a restarted
//! `vrgps serve` over HTTP: the queue, the episode, a frame preview with its overlay, the
//! thumbnail strip, a rejection and the audit log.

use crate::common;

use std::process::Command;

use common::RunningServer;

fn json(body: &[u8]) -> serde_json::Value {
    serde_json::from_slice(body)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(body)))
}

/// A data directory with one simulated take (recorded, labelled and segmented by the
/// real server) and a reviewer `rob`; its token.
fn one_take_and_a_reviewer() -> (tempfile::TempDir, std::path::PathBuf, String) {
    let dir = tempfile::tempdir().expect("tempdir");
    let data = dir.path().join("data");
    common::demo(&data, &["--takes", "1", "--width", "424", "--height", "240"]);
    let out = Command::new(env!("CARGO_BIN_EXE_vrgps"))
        .args(["user", "add", "rob", "--role", "reviewer"])
        .arg("--data-dir")
        .arg(&data)
        .output()
        .expect("vrgps user add");
    assert!(out.status.success(), "user add: {}", String::from_utf8_lossy(&out.stderr));
    let token = String::from_utf8_lossy(&out.stdout).trim().to_owned();
    assert!(token.starts_with("rob.") && token.len() > 40, "{token}");
    (dir, data, token)
}

#[test]
fn a_reviewer_finds_previews_and_rejects_a_take() {
    let (_dir, data, token) = one_take_and_a_reviewer();
    let server = RunningServer::start_on(&data);
    let addr = server.http;
    let (status, _, body) =
        common::request(addr, "GET", "/api/v1/episodes?part_class=lid", &token, &[], "");
    assert_eq!(status, 200, "{}", String::from_utf8_lossy(&body));
    let page = json(&body);
    let episode = page["episodes"][0].clone();
    let id = episode["id"].as_str().expect("an episode").to_owned();
    assert_eq!(episode["review"], "new");
    let (status, _, body) =
        common::request(addr, "GET", &format!("/api/v1/episodes/{id}"), &token, &[], "");
    assert_eq!(status, 200);
    let detail = json(&body);
    assert!(detail["label_summary"]["segmentation"]["frames"].as_u64() > Some(100), "{detail}");

    // A frame preview (JPEG with the overlay), twice: the second from the cache.
    for _ in 0..2 {
        let (status, kind, jpeg) = common::request(
            addr,
            "GET",
            &format!("/api/v1/episodes/{id}/frames/100/preview.jpg"),
            &token,
            &[],
            "",
        );
        assert_eq!((status, kind.as_str()), (200, "image/jpeg"));
        assert_eq!(&jpeg[..2], &[0xFF, 0xD8]);
    }
    let (status, _, _) = common::request(
        addr,
        "GET",
        &format!("/api/v1/episodes/{id}/frames/99999/preview.jpg"),
        &token,
        &[],
        "",
    );
    assert_eq!(status, 404);
    let (status, kind, strip) = common::request(
        addr,
        "GET",
        &format!("/api/v1/episodes/{id}/thumbnails.jpg?count=6&width=80"),
        &token,
        &[],
        "",
    );
    assert_eq!((status, kind.as_str()), (200, "image/jpeg"));
    assert!(strip.len() > 1000);

    // Every frame's contact decision, for the page's frame strip: the hand holds the lid
    // in the middle of the take, and before the grasp p is carried with the part.
    let (status, _, body) =
        common::request(addr, "GET", &format!("/api/v1/episodes/{id}/frames"), &token, &[], "");
    assert_eq!(status, 200, "{}", String::from_utf8_lossy(&body));
    let states = json(&body);
    let frames = states["frames"].as_array().expect("frames");
    assert_eq!(frames.len() as u64, detail["frames"].as_u64().expect("frames"), "{states}");
    let count = |f: &dyn Fn(&serde_json::Value) -> bool| frames.iter().filter(|s| f(s)).count();
    let held = count(&|s| s["held"] == true && s["p_source"] == "hand");
    let carried = count(&|s| s["held"] == false && s["p_source"] == "carried");
    assert!(
        held > frames.len() / 4 && carried > frames.len() / 10,
        "{held} held, {carried} carried"
    );
    assert_eq!(frames[0]["held"], false, "{}", frames[0]);
    assert!(frames[frames.len() / 2]["held"] == true, "{}", frames[frames.len() / 2]);

    // Reject it with a reason, with the ETag seen; the audit log has it.
    let (status, _, body) = common::request(
        addr,
        "POST",
        &format!("/api/v1/episodes/{id}/review"),
        &token,
        &[("Content-Type", "application/json"), ("If-Match", "\"1\"")],
        r#"{"to": "rejected", "reason": "lid slips out of the hand"}"#,
    );
    assert_eq!(status, 200, "{}", String::from_utf8_lossy(&body));
    let (_, _, body) =
        common::request(addr, "GET", &format!("/api/v1/audit?episode={id}"), &token, &[], "");
    let log = json(&body);
    assert_eq!(log[0]["detail"]["reason"], "lid slips out of the hand", "{log}");
    assert_eq!(log[0]["user"], "rob");
}

#[test]
fn the_review_page_in_headless_chromium() {
    // Debian's Chromium driven by playwright-core (`.ci/run` and `scripts/test.sh` install
    // both; nothing downloads a browser).
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    assert!(
        std::path::Path::new("/usr/bin/chromium").exists()
            && root.join("tests/browser/node_modules/playwright-core").exists(),
        "run scripts/test.sh: it installs chromium and playwright-core"
    );
    let (dir, data, token) = one_take_and_a_reviewer();
    let server = RunningServer::start_on(&data);
    let shot = dir.path().join("episode.png");
    let out = Command::new("node")
        .arg(root.join("tests/browser/review_page.mjs"))
        .arg(format!("http://{}", server.http))
        .arg(&token)
        .arg(&shot)
        .output()
        .expect("run node");
    assert!(
        out.status.success(),
        "browser test failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let result = json(&out.stdout);
    assert!(result["queue_lids"].as_u64() >= Some(1), "{result}");
    assert_eq!(result["frame_size"], serde_json::json!([424, 240]), "{result}");
    // The overlay is drawn: the red axis and the yellow mask outline.
    assert!(result["overlay_pixels"]["red"].as_u64() > Some(20), "{result}");
    assert!(result["overlay_pixels"]["yellow"].as_u64() > Some(50), "{result}");
    assert!(result["checks"].as_u64() > Some(5), "the quality checks in words: {result}");
    assert_eq!(result["app_visible_at_login"], false, "the queue is hidden at login: {result}");
    // The demo's takes were labelled before the page opened.
    assert_eq!(result["labelling"], "labelling: up to date", "{result}");
    // Each limit says which side is good.
    let checks: Vec<&str> =
        result["check_texts"].as_array().into_iter().flatten().filter_map(|c| c.as_str()).collect();
    assert!(
        checks.iter().any(|c| c.starts_with("swept:") && c.contains("(at least 15)")),
        "{result}"
    );
    assert!(
        checks.iter().any(|c| c.starts_with("radius_spread:") && c.contains("(at most 15)")),
        "{result}"
    );
    // `r` asked for a reason and typed nothing into the field.
    assert_eq!(result["reason_after_r"], "", "{result}");
    assert!(
        result["error_after_r"].as_str().is_some_and(|e| e.contains("a reason is needed")),
        "{result}"
    );
    // The frame strip's contact cells, one per frame, and the scrubbed frame's state.
    assert!(result["contact_cells"]["held"].as_u64() > Some(20), "{result}");
    assert!(result["contact_cells"]["carried"].as_u64() > Some(10), "{result}");
    assert!(
        result["frame_state"].as_str().is_some_and(|s| s.starts_with("held (confidence")),
        "{result}"
    );
    assert!(result["meta"].as_str().is_some_and(|m| m.contains("review: rejected")), "{result}");
    assert_eq!(result["page_errors"], serde_json::json!([]), "{result}");
    let png = std::fs::read(&shot).expect("screenshot");
    assert_eq!(&png[1..4], b"PNG");
    // `VRGPS_SCREENSHOT=docs/review-page.png` keeps it (the README's picture).
    if let Ok(keep) = std::env::var("VRGPS_SCREENSHOT") {
        std::fs::write(root.join(keep), &png).expect("keep screenshot");
    }
}

#[test]
fn the_openapi_document_holds_up_under_schemathesis() {
    // schemathesis (tests/python/requirements.txt) generates requests from the served
    // OpenAPI document against a real server with a real take: no response may be a 5xx.
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let cli = root.join(".venv/bin/schemathesis");
    assert!(cli.exists(), "run scripts/test.sh: it installs schemathesis into .venv");
    let (_dir, data, token) = one_take_and_a_reviewer();
    let server = RunningServer::start_on(&data);
    let out = Command::new(cli)
        .arg("run")
        .arg(format!("http://{}/api/v1/openapi.json", server.http))
        .args(["--checks", "not_a_server_error", "--max-examples", "25", "--seed", "7"])
        .args(["--workers", "1", "--request-timeout", "20"])
        .arg("--header")
        .arg(format!("Authorization: Bearer {token}"))
        .env("SCHEMATHESIS_HOOKS", "")
        .output()
        .expect("run schemathesis");
    let text = format!(
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "schemathesis found problems:\n{text}");
    // It really tested the operations (not an empty or unreadable document).
    assert!(text.contains("14 selected") || text.contains("14 total"), "{text}");
    eprintln!("{}", text.lines().rev().take(12).collect::<Vec<_>>().join("\n"));
    let log = server.log.lock().expect("log").clone();
    assert!(!log.contains("panicked"), "the server panicked:\n{log}");
}
