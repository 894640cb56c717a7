//! The review API, route by route, through `router().with_state(..).oneshot(..)` on a real
//! catalog, and once over a real socket. The catalog is SQLite, or with
//! `VRGPS_TEST_CATALOG=postgres` a throwaway PostgreSQL server (`scripts/test.sh` runs both).

use std::sync::Arc;

use axum::Router;
use axum::body::Body;
use axum::http::{Request, StatusCode, header};
use http_body_util::BodyExt as _;
use serde_json::{Value, json};
use tower::ServiceExt as _;
use vrgps_server::review::{Review, add_user, router};
use vrgps_storage::{
    Catalog, CatalogLocation, EpisodeFacts, EpisodeStats, Finished, LabelRecord, PostgresCatalog,
    Role,
};

/// A test's catalog, on the engine `VRGPS_TEST_CATALOG` names.
struct TestCatalog {
    dir: tempfile::TempDir,
    postgres: Option<vrgps_testkit::Postgres>,
}

impl TestCatalog {
    fn new() -> TestCatalog {
        let postgres = match std::env::var("VRGPS_TEST_CATALOG").as_deref() {
            Ok("postgres") => Some(vrgps_testkit::Postgres::start()),
            Ok("sqlite") | Err(_) => None,
            Ok(other) => panic!("VRGPS_TEST_CATALOG={other}: sqlite or postgres"),
        };
        TestCatalog { dir: tempfile::tempdir().expect("tempdir"), postgres }
    }

    fn location(&self) -> CatalogLocation {
        match &self.postgres {
            None => CatalogLocation::in_data_dir(self.dir.path()),
            Some(pg) => CatalogLocation::Postgres(PostgresCatalog {
                url: pg.url(),
                password: Some(pg.password().into()),
                connect_timeout_s: 5,
                ca: None,
            }),
        }
    }

    /// A connection of its own, as another process's would be.
    fn open(&self) -> Cli {
        let location = self.location();
        Cli(Some(off_runtime(move || Catalog::connect(&location).expect("catalog"))))
    }

    fn review(&self) -> Arc<Review> {
        let location = self.location();
        let dir = self.dir.path().to_owned();
        Arc::new(off_runtime(move || Review::connect(&location, &dir).expect("review")))
    }
}

/// Runs `f` on a plain thread: a PostgreSQL catalog's client blocks, which an async
/// thread may not.
fn off_runtime<T: Send>(f: impl FnOnce() -> T + Send) -> T {
    std::thread::scope(|s| s.spawn(f).join().expect("catalog thread"))
}

/// A catalog connection used from async tests, each call on a plain thread.
struct Cli(Option<Catalog>);

impl Cli {
    fn with<T: Send>(&mut self, f: impl FnOnce(&mut Catalog) -> T + Send) -> T {
        let c = self.0.as_mut().expect("open");
        off_runtime(move || f(c))
    }
}

impl Drop for Cli {
    fn drop(&mut self) {
        let c = self.0.take();
        off_runtime(move || drop(c));
    }
}

struct Fixture {
    catalog: TestCatalog,
    app: Router,
    admin: String,
    reviewer: String,
    /// The annotator of the even-numbered takes.
    annotator: String,
}

/// Six finished takes (quality 0.0–0.5; lid and drawer alternating; annotators `ann-0` and
/// `ann-1`), and an admin, a reviewer and the annotator `ann-0`.
fn fixture() -> Fixture {
    let catalog = TestCatalog::new();
    let (admin, reviewer, annotator) = catalog.open().with(fill);
    let review = catalog.review();
    Fixture { catalog, app: router().with_state(review), admin, reviewer, annotator }
}

fn fill(c: &mut Catalog) -> (String, String, String) {
    for i in 0..6u32 {
        let id = format!("rig-1-100-t{i:03}");
        let class = if i % 2 == 0 { "lid" } else { "drawer" };
        let started = 1_800_000_000_000_000_000 + i64::from(i) * 1_000_000_000;
        finished_take(c, &id, i + 1, class, &format!("ann-{}", i % 2), started);
        let record = LabelRecord {
            size_bytes: 1,
            sha256: "00",
            summary_json: r#"{"frames":100}"#,
            labelled_ns: 1,
            qa_score: f64::from(i) / 10.0,
            qa_flags: if i == 0 { "tracking_jumps" } else { "" },
            dropped_frames: 0,
        };
        c.set_labels(&id, &record).expect("labels");
    }
    let admin = add_user(c, "alice", Role::Admin, "test").expect("admin");
    let reviewer = add_user(c, "rob", Role::Reviewer, "test").expect("reviewer");
    let annotator = add_user(c, "ann-0", Role::Annotator, "test").expect("annotator");
    (admin, reviewer, annotator)
}

/// A finished take of 100 frames, 7 s from `started`, in `c`: object `obj-<take % 3>`.
fn finished_take(c: &mut Catalog, id: &str, take: u32, class: &str, annotator: &str, started: i64) {
    let facts = EpisodeFacts {
        episode_id: id.into(),
        rig: "rig-1".into(),
        take,
        object_id: format!("obj-{}", (take - 1) % 3),
        part_class: class.into(),
        view_index: 0,
        annotator: annotator.into(),
        camera_serial: String::new(),
        headset_device: String::new(),
        started_host_ns: started,
        calibration_id: String::new(),
    };
    let file = format!("episodes/rig-1/{id}.mcap");
    c.begin(&facts, &file).expect("begin");
    let finished = Finished {
        path: file.clone().into(),
        size_bytes: 1,
        sha256: "00".into(),
        stats: EpisodeStats {
            frames: 100,
            messages: 300,
            first_ns: Some(started),
            last_ns: Some(started + 7_000_000_000),
        },
    };
    c.finish(id, "complete", "pinch", &file, &finished, None).expect("finish");
}

async fn call(
    app: &Router,
    method: &str,
    uri: &str,
    token: Option<&str>,
    if_match: Option<&str>,
    body: Option<Value>,
) -> (StatusCode, Option<String>, Value) {
    let mut req = Request::builder().method(method).uri(uri);
    if let Some(t) = token {
        req = req.header(header::AUTHORIZATION, format!("Bearer {t}"));
    }
    if let Some(m) = if_match {
        req = req.header(header::IF_MATCH, m);
    }
    let req = match body {
        Some(b) => {
            req.header(header::CONTENT_TYPE, "application/json").body(Body::from(b.to_string()))
        }
        None => req.body(Body::empty()),
    }
    .expect("request");
    let res = app.clone().oneshot(req).await.expect("response");
    let status = res.status();
    let etag = res.headers().get(header::ETAG).map(|v| v.to_str().expect("ascii").to_owned());
    let bytes = res.into_body().collect().await.expect("body").to_bytes();
    let value = if bytes.is_empty() {
        Value::Null
    } else {
        serde_json::from_slice(&bytes)
            .unwrap_or_else(|_| Value::String(String::from_utf8_lossy(&bytes).into()))
    };
    (status, etag, value)
}

fn ids(page: &Value) -> Vec<String> {
    page["episodes"]
        .as_array()
        .expect("episodes")
        .iter()
        .map(|e| e["id"].as_str().expect("id").to_owned())
        .collect()
}

#[tokio::test]
async fn every_route_wants_a_valid_token() {
    let f = fixture();
    for uri in ["/api/v1/episodes", "/api/v1/audit", "/api/v1/stats", "/api/v1/users"] {
        let (s, _, body) = call(&f.app, "GET", uri, None, None, None).await;
        assert_eq!(s, StatusCode::UNAUTHORIZED, "{uri}: {body}");
        assert!(body["error"]["message"].as_str().is_some_and(|m| m.contains("Bearer")), "{body}");
        let (s, _, _) = call(&f.app, "GET", uri, Some("alice.wrong"), None, None).await;
        assert_eq!(s, StatusCode::UNAUTHORIZED, "{uri}");
        let (s, _, _) = call(&f.app, "GET", uri, Some("nodot"), None, None).await;
        assert_eq!(s, StatusCode::UNAUTHORIZED, "{uri}");
    }
}

#[tokio::test]
async fn the_queue_lists_worst_first_filters_and_pages() {
    let f = fixture();
    let t = Some(f.reviewer.as_str());
    let (s, _, page) = call(&f.app, "GET", "/api/v1/episodes?limit=4", t, None, None).await;
    assert_eq!(s, StatusCode::OK, "{page}");
    assert_eq!(ids(&page)[0], "rig-1-100-t000", "worst quality first");
    let cursor = page["next_cursor"].as_str().expect("a next page");
    let (_, _, page2) =
        call(&f.app, "GET", &format!("/api/v1/episodes?limit=4&cursor={cursor}"), t, None, None)
            .await;
    assert_eq!(ids(&page2), ["rig-1-100-t004", "rig-1-100-t005"]);
    assert!(page2["next_cursor"].is_null());
    let (_, _, drawers) = call(
        &f.app,
        "GET",
        "/api/v1/episodes?part_class=drawer&min_qa=0.2&sort=newest",
        t,
        None,
        None,
    )
    .await;
    assert_eq!(ids(&drawers), ["rig-1-100-t005", "rig-1-100-t003"]);
    let (_, _, flagged) =
        call(&f.app, "GET", "/api/v1/episodes?flag=tracking_jumps", t, None, None).await;
    assert_eq!(ids(&flagged), ["rig-1-100-t000"]);
    for bad in [
        "/api/v1/episodes?limit=0",
        "/api/v1/episodes?cursor=%%%",
        "/api/v1/episodes?review=maybe",
        "/api/v1/episodes?min_qa=high",
        "/api/v1/episodes?colour=red",
    ] {
        let (s, _, body) = call(&f.app, "GET", bad, t, None, None).await;
        assert_eq!(s, StatusCode::BAD_REQUEST, "{bad}: {body}");
    }
}

#[tokio::test]
async fn decisions_need_the_current_version_a_reason_to_reject_and_the_right_role() {
    let f = fixture();
    let ep = "/api/v1/episodes/rig-1-100-t000";
    let (s, etag, detail) = call(&f.app, "GET", ep, Some(&f.reviewer), None, None).await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(etag.as_deref(), Some("\"1\""));
    assert_eq!(
        (detail["review"].as_str(), detail["label_summary"]["frames"].as_u64()),
        (Some("new"), Some(100))
    );
    let review = format!("{ep}/review");
    // No If-Match: 428.
    let (s, _, _) =
        call(&f.app, "POST", &review, Some(&f.reviewer), None, Some(json!({"to": "in_review"})))
            .await;
    assert_eq!(s, StatusCode::PRECONDITION_REQUIRED);
    let (s, etag, _) = call(
        &f.app,
        "POST",
        &review,
        Some(&f.reviewer),
        Some("\"1\""),
        Some(json!({"to": "in_review"})),
    )
    .await;
    assert_eq!((s, etag.as_deref()), (StatusCode::OK, Some("\"2\"")));
    // A stale version: 409, nothing changes.
    let (s, _, body) = call(
        &f.app,
        "POST",
        &review,
        Some(&f.reviewer),
        Some("\"1\""),
        Some(json!({"to": "accepted"})),
    )
    .await;
    assert_eq!(s, StatusCode::CONFLICT, "{body}");
    // Rejecting needs a reason: 422.
    let (s, _, _) = call(
        &f.app,
        "POST",
        &review,
        Some(&f.reviewer),
        Some("\"2\""),
        Some(json!({"to": "rejected"})),
    )
    .await;
    assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY);
    // Not a state: 422; not JSON: 400; no content type: 415.
    let (s, _, _) = call(
        &f.app,
        "POST",
        &review,
        Some(&f.reviewer),
        Some("\"2\""),
        Some(json!({"to": "maybe"})),
    )
    .await;
    assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY);
    let req = Request::builder()
        .method("POST")
        .uri(&review)
        .header(header::AUTHORIZATION, format!("Bearer {}", f.reviewer))
        .header(header::IF_MATCH, "\"2\"")
        .body(Body::from("{\"to\":"))
        .expect("request");
    assert_eq!(
        f.app.clone().oneshot(req).await.expect("response").status(),
        StatusCode::UNSUPPORTED_MEDIA_TYPE
    );
    // The annotator of a take cannot decide on it; on another's take they may.
    let (s, _, _) = call(
        &f.app,
        "POST",
        &review,
        Some(&f.annotator),
        Some("\"2\""),
        Some(json!({"to": "accepted"})),
    )
    .await;
    assert_eq!(s, StatusCode::FORBIDDEN);
    let (s, _, body) = call(
        &f.app,
        "POST",
        &review,
        Some(&f.reviewer),
        Some("\"2\""),
        Some(json!({"to": "rejected", "reason": "hand left the view"})),
    )
    .await;
    assert_eq!(s, StatusCode::OK, "{body}");
    // The audit log has both changes, who made them and the reason.
    let (_, _, log) =
        call(&f.app, "GET", "/api/v1/audit?episode=rig-1-100-t000", Some(&f.annotator), None, None)
            .await;
    let log = log.as_array().expect("entries").clone();
    assert_eq!(log.len(), 2, "{log:?}");
    assert_eq!(
        (log[1]["user"].as_str(), log[1]["detail"]["reason"].as_str()),
        (Some("rob"), Some("hand left the view"))
    );
    let (_, _, stats) = call(&f.app, "GET", "/api/v1/stats", Some(&f.reviewer), None, None).await;
    assert_eq!(stats["rejection_reasons"][0]["reason"], "hand left the view");
    // Every take of the fixture is labelled; one finished since is not yet.
    assert_eq!(stats["labelling"], json!({"waiting": 0, "oldest_finished_ns": null}));
    f.catalog.open().with(|c| {
        finished_take(c, "rig-1-200-t007", 7, "lid", "ann-0", 1_800_000_100_000_000_000);
    });
    let (_, _, stats) = call(&f.app, "GET", "/api/v1/stats", Some(&f.reviewer), None, None).await;
    assert_eq!(
        stats["labelling"],
        json!({"waiting": 1, "oldest_finished_ns": 1_800_000_107_000_000_000i64}),
        "{stats}"
    );
    // Nor may the annotator undo that rejection by reopening their own take.
    let (s, _, body) = call(
        &f.app,
        "POST",
        &review,
        Some(&f.annotator),
        Some("\"3\""),
        Some(json!({"to": "in_review"})),
    )
    .await;
    assert_eq!(s, StatusCode::FORBIDDEN, "{body}");
    let (_, _, episode) = call(&f.app, "GET", ep, Some(&f.reviewer), None, None).await;
    assert_eq!(episode["review"], "rejected", "{episode}");
    // Unknown episode 404; an id with a path in it 400.
    let (s, _, _) =
        call(&f.app, "GET", "/api/v1/episodes/rig-9-1-t001", Some(&f.reviewer), None, None).await;
    assert_eq!(s, StatusCode::NOT_FOUND);
    let (s, _, _) = call(
        &f.app,
        "GET",
        "/api/v1/episodes/..%2F..%2Fcatalog.sqlite",
        Some(&f.reviewer),
        None,
        None,
    )
    .await;
    assert_eq!(s, StatusCode::BAD_REQUEST);
}

/// Filters match literally (`%` and `_` are themselves) and are bounded: a long one is a
/// 422 with the limit, never a 500, in the queue and in a bulk decision alike.
#[tokio::test]
async fn filters_are_literal_and_bounded() {
    let f = fixture();
    let t = Some(f.reviewer.as_str());
    for wild in ["%", "_", "tracking%", "%25"] {
        let (s, _, page) =
            call(&f.app, "GET", &format!("/api/v1/episodes?flag={wild}"), t, None, None).await;
        assert_eq!(s, StatusCode::OK, "{page}");
        assert_eq!(ids(&page), Vec::<String>::new(), "flag={wild} matches nothing");
        let (s, _, page) =
            call(&f.app, "GET", &format!("/api/v1/episodes?text={wild}"), t, None, None).await;
        assert_eq!((s, ids(&page).len()), (StatusCode::OK, 0), "text={wild}: {page}");
    }
    // A bulk decision on a wildcard flag moves nothing.
    let (s, _, body) = call(
        &f.app,
        "POST",
        "/api/v1/episodes/review",
        t,
        None,
        Some(json!({"filter": {"flag": "%"}, "to": "accepted"})),
    )
    .await;
    assert_eq!(s, StatusCode::OK, "{body}");
    assert_eq!(body["changed"], json!([]), "{body}");
    // Over the limits: 422 with the limit, in the query and in the bulk filter.
    for (query, limit) in [("flag", 64), ("text", 200)] {
        let long = "a%_".repeat(400);
        let (s, _, body) =
            call(&f.app, "GET", &format!("/api/v1/episodes?{query}={long}"), t, None, None).await;
        assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY, "{body}");
        assert!(body["error"]["message"].as_str().is_some_and(|m| m.contains(&limit.to_string())));
        let (s, _, body) = call(
            &f.app,
            "POST",
            "/api/v1/episodes/review",
            t,
            None,
            Some(json!({"filter": {query: long}, "to": "accepted"})),
        )
        .await;
        assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY, "{body}");
        // At the limit it is a plain, literal search.
        let at = "x".repeat(limit);
        let (s, _, body) =
            call(&f.app, "GET", &format!("/api/v1/episodes?{query}={at}"), t, None, None).await;
        assert_eq!(s, StatusCode::OK, "{body}");
    }
    // A real flag still matches.
    let (_, _, page) =
        call(&f.app, "GET", "/api/v1/episodes?flag=tracking_jumps", t, None, None).await;
    assert_eq!(ids(&page), vec!["rig-1-100-t000".to_owned()]);
}

/// Every error under `/api/v1` is the documented JSON, also where axum answers itself.
#[tokio::test]
async fn every_error_is_the_documented_json() {
    let f = fixture();
    for (method, uri, status) in [
        // A method the route does not take: axum's 405 has an empty body.
        ("DELETE", "/api/v1/stats", StatusCode::METHOD_NOT_ALLOWED),
        ("PUT", "/api/v1/episodes/rig-1-100-t000", StatusCode::METHOD_NOT_ALLOWED),
        // An id that is not UTF-8 once percent-decoded: axum's path rejection is text/plain.
        ("GET", "/api/v1/episodes/%FF%FE", StatusCode::BAD_REQUEST),
        ("GET", "/api/v1/episodes/%C3%28/frames", StatusCode::BAD_REQUEST),
    ] {
        let req = Request::builder()
            .method(method)
            .uri(uri)
            .header(header::AUTHORIZATION, format!("Bearer {}", f.reviewer))
            .body(Body::empty())
            .expect("request");
        let res = f.app.clone().oneshot(req).await.expect("response");
        assert_eq!(res.status(), status, "{method} {uri}");
        let kind =
            res.headers().get(header::CONTENT_TYPE).map(|v| v.to_str().expect("ascii").to_owned());
        assert_eq!(kind.as_deref(), Some("application/json"), "{method} {uri}");
        let bytes = res.into_body().collect().await.expect("body").to_bytes();
        let body: Value = serde_json::from_slice(&bytes).expect("a JSON body");
        assert_eq!(body["error"]["status"], status.as_u16(), "{body}");
        assert!(body["error"]["message"].as_str().is_some_and(|m| !m.is_empty()), "{body}");
    }
}

#[tokio::test]
async fn frame_ranges_bulk_decisions_and_users_check_roles() {
    let f = fixture();
    let ranges = "/api/v1/episodes/rig-1-100-t001/ranges";
    let trim =
        json!({"kind": "trim", "first_frame": 90, "last_frame": 99, "comment": "hand leaves"});
    let (s, _, _) =
        call(&f.app, "POST", ranges, Some(&f.annotator), Some("\"1\""), Some(trim.clone())).await;
    assert_eq!(s, StatusCode::FORBIDDEN, "only reviewers trim");
    let (s, etag, body) =
        call(&f.app, "POST", ranges, Some(&f.reviewer), Some("\"1\""), Some(trim.clone())).await;
    assert_eq!((s, etag.as_deref()), (StatusCode::CREATED, Some("\"2\"")), "{body}");
    let beyond = json!({"kind": "issue", "first_frame": 90, "last_frame": 100});
    let (s, _, _) =
        call(&f.app, "POST", ranges, Some(&f.annotator), Some("\"2\""), Some(beyond)).await;
    assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY);
    let (_, _, detail) =
        call(&f.app, "GET", "/api/v1/episodes/rig-1-100-t001", Some(&f.reviewer), None, None).await;
    assert_eq!(detail["frame_ranges"][0]["kind"], "trim");
    // Bulk: reviewers only; accepts every lid of quality ≥ 0.2.
    let bulk = json!({"filter": {"part_class": "lid", "min_qa": 0.2}, "to": "accepted"});
    let (s, _, _) = call(
        &f.app,
        "POST",
        "/api/v1/episodes/review",
        Some(&f.annotator),
        None,
        Some(bulk.clone()),
    )
    .await;
    assert_eq!(s, StatusCode::FORBIDDEN);
    let (s, _, result) =
        call(&f.app, "POST", "/api/v1/episodes/review", Some(&f.reviewer), None, Some(bulk)).await;
    assert_eq!(s, StatusCode::OK, "{result}");
    assert_eq!(result["changed"], json!(["rig-1-100-t002", "rig-1-100-t004"]));
    let (_, _, accepted) =
        call(&f.app, "GET", "/api/v1/episodes?review=accepted", Some(&f.reviewer), None, None)
            .await;
    assert_eq!(ids(&accepted).len(), 2);
    // Users: admins only.
    let new = json!({"name": "carol", "role": "reviewer"});
    let (s, _, _) =
        call(&f.app, "POST", "/api/v1/users", Some(&f.reviewer), None, Some(new.clone())).await;
    assert_eq!(s, StatusCode::FORBIDDEN, "a reviewer cannot change users");
    let (s, _, body) = call(&f.app, "POST", "/api/v1/users", Some(&f.admin), None, Some(new)).await;
    assert_eq!(s, StatusCode::CREATED);
    let token = body["token"].as_str().expect("token").to_owned();
    let (s, _, _) = call(&f.app, "GET", "/api/v1/episodes", Some(&token), None, None).await;
    assert_eq!(s, StatusCode::OK, "the new token works");
    // Adding carol again is refused; re-keying is explicit: the old token stops working
    // at once, the new one works.
    let again = json!({"name": "carol", "role": "admin"});
    let (s, _, body) =
        call(&f.app, "POST", "/api/v1/users", Some(&f.admin), None, Some(again)).await;
    assert_eq!(s, StatusCode::CONFLICT, "no silent re-key: {body}");
    let (s, _, _) = call(&f.app, "GET", "/api/v1/episodes", Some(&token), None, None).await;
    assert_eq!(s, StatusCode::OK, "the refused add changed nothing");
    let (s, _, body) =
        call(&f.app, "POST", "/api/v1/users/carol/token", Some(&f.admin), None, Some(json!({})))
            .await;
    assert_eq!(s, StatusCode::CREATED, "{body}");
    let new_token = body["token"].as_str().expect("token").to_owned();
    let (s, _, _) = call(&f.app, "GET", "/api/v1/episodes", Some(&token), None, None).await;
    assert_eq!(s, StatusCode::UNAUTHORIZED, "the old token is revoked");
    let (s, _, _) = call(&f.app, "GET", "/api/v1/episodes", Some(&new_token), None, None).await;
    assert_eq!(s, StatusCode::OK);
    let (s, _, _) = call(
        &f.app,
        "POST",
        "/api/v1/users",
        Some(&f.admin),
        None,
        Some(json!({"name": "../x", "role": "admin"})),
    )
    .await;
    assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY);
    // A body over the limit: 413, with a JSON reason.
    let huge = json!({"name": "x".repeat(100_000), "role": "admin"});
    let (s, _, body) =
        call(&f.app, "POST", "/api/v1/users", Some(&f.admin), None, Some(huge)).await;
    assert_eq!(s, StatusCode::PAYLOAD_TOO_LARGE, "{body}");
    assert!(body["error"]["message"].as_str().is_some_and(|m| m.contains("at most")), "{body}");
    let (_, _, users) = call(&f.app, "GET", "/api/v1/users", Some(&f.admin), None, None).await;
    assert_eq!(users.as_array().map(Vec::len), Some(4));
    assert!(users.to_string().find("argon2").is_none(), "no hash leaves the server");
    assert!(users[0]["expires_ns"].as_i64() > Some(0), "tokens expire: {users}");
    // Removing carol: her token stops working; a second removal is 404.
    let (s, _, _) =
        call(&f.app, "DELETE", "/api/v1/users/carol", Some(&f.reviewer), None, None).await;
    assert_eq!(s, StatusCode::FORBIDDEN);
    let (s, _, body) =
        call(&f.app, "DELETE", "/api/v1/users/carol", Some(&f.admin), None, None).await;
    assert_eq!(s, StatusCode::NO_CONTENT, "{body}");
    let (s, _, _) = call(&f.app, "GET", "/api/v1/episodes", Some(&new_token), None, None).await;
    assert_eq!(s, StatusCode::UNAUTHORIZED, "a removed user's token is dead");
    let (s, _, _) = call(&f.app, "DELETE", "/api/v1/users/carol", Some(&f.admin), None, None).await;
    assert_eq!(s, StatusCode::NOT_FOUND);
}

#[tokio::test]
async fn a_rekey_or_removal_from_the_command_line_takes_effect_at_the_next_request() {
    let f = fixture();
    let trim = json!({"kind": "trim", "first_frame": 1, "last_frame": 2});
    let ranges = "/api/v1/episodes/rig-1-100-t001/ranges";
    let bulk = json!({"filter": {"part_class": "drawer"}, "to": "in_review", "limit": 1});
    // rob (a reviewer) is seen by the running server: his token is verified and cached.
    let (s, _, body) =
        call(&f.app, "POST", ranges, Some(&f.reviewer), Some("\"1\""), Some(trim.clone())).await;
    assert_eq!(s, StatusCode::CREATED, "{body}");
    // `vrgps user rekey rob --role annotator`, from another process: its own connection.
    let mut cli = f.catalog.open();
    let new_token = cli
        .with(|c| vrgps_server::review::rekey_user(c, "rob", Some(Role::Annotator), 30, "cli"))
        .expect("rekey");
    for (method, uri, if_match, body) in [
        ("POST", ranges, Some("\"2\""), Some(trim.clone())),
        ("POST", "/api/v1/episodes/review", None, Some(bulk.clone())),
        ("GET", "/api/v1/episodes", None, None),
    ] {
        let (s, _, out) = call(&f.app, method, uri, Some(&f.reviewer), if_match, body).await;
        assert_eq!(s, StatusCode::UNAUTHORIZED, "the old token is revoked: {uri} {out}");
    }
    // The new token carries the new role.
    let (s, _, _) =
        call(&f.app, "POST", ranges, Some(&new_token), Some("\"2\""), Some(trim.clone())).await;
    assert_eq!(s, StatusCode::FORBIDDEN, "an annotator does not trim");
    let (s, _, _) =
        call(&f.app, "POST", "/api/v1/episodes/review", Some(&new_token), None, Some(bulk)).await;
    assert_eq!(s, StatusCode::FORBIDDEN, "an annotator makes no bulk decision");
    // A role changed in place (same token) is the role of the next request.
    let (s, _, _) = call(&f.app, "GET", "/api/v1/users", Some(&f.admin), None, None).await;
    assert_eq!(s, StatusCode::OK);
    cli.with(|c| vrgps_server::review::rekey_user(c, "alice", Some(Role::Reviewer), 30, "cli"))
        .expect("rekey");
    let (s, _, _) = call(&f.app, "GET", "/api/v1/users", Some(&f.admin), None, None).await;
    assert_eq!(s, StatusCode::UNAUTHORIZED);
    // `vrgps user remove ann-0`.
    let (s, _, _) = call(&f.app, "GET", "/api/v1/episodes", Some(&f.annotator), None, None).await;
    assert_eq!(s, StatusCode::OK);
    cli.with(|c| vrgps_server::review::remove_user(c, "ann-0", "cli")).expect("remove");
    let (s, _, _) = call(&f.app, "GET", "/api/v1/episodes", Some(&f.annotator), None, None).await;
    assert_eq!(s, StatusCode::UNAUTHORIZED);
    // An expired token: 401 saying so.
    let (token, token_hash) = vrgps_server::review::new_token("old").expect("token");
    let user = vrgps_storage::User {
        name: "old".into(),
        role: Role::Admin,
        token_hash,
        created_ns: 1,
        expires_ns: Some(2),
    };
    cli.with(|c| c.create_user(&user, "test")).expect("db").expect("create");
    let (s, _, body) = call(&f.app, "GET", "/api/v1/episodes", Some(&token), None, None).await;
    assert_eq!(s, StatusCode::UNAUTHORIZED);
    assert!(body["error"]["message"].as_str().is_some_and(|m| m.contains("expired")), "{body}");
    // Every change is in the log, and the log is intact.
    let report = cli.with(|c| c.verify_audit(None)).expect("verify");
    assert!(report.ok(), "{report:?}");
}

/// A request from `client`, with `token`.
async fn from(
    app: &Router,
    client: std::net::SocketAddr,
    token: &str,
) -> (StatusCode, Value, Option<String>) {
    let mut req = Request::builder()
        .uri("/api/v1/episodes?limit=1")
        .header(header::AUTHORIZATION, format!("Bearer {token}"))
        .body(Body::empty())
        .expect("request");
    req.extensions_mut().insert(axum::extract::ConnectInfo(client));
    let res = app.clone().oneshot(req).await.expect("response");
    let status = res.status();
    let retry =
        res.headers().get(header::RETRY_AFTER).map(|v| v.to_str().expect("ascii").to_owned());
    let bytes = res.into_body().collect().await.expect("body").to_bytes();
    (status, serde_json::from_slice(&bytes).unwrap_or(Value::Null), retry)
}

#[tokio::test]
async fn wrong_secrets_are_limited_per_client_and_argon2_runs_two_at_a_time() {
    let catalog = TestCatalog::new();
    let good = catalog.open().with(|c| add_user(c, "rob", Role::Reviewer, "test")).expect("user");
    let review = catalog.review();
    let app = router().with_state(review.clone());
    let wrong = "rob.AAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAA";
    let mallory: std::net::SocketAddr = "10.0.0.66:5000".parse().expect("addr");
    for k in 0..vrgps_server::review::MAX_FAILURES {
        let (s, _, _) = from(&app, mallory, wrong).await;
        assert_eq!(s, StatusCode::UNAUTHORIZED, "failure {k}");
    }
    // Now even the right token from that client waits; Argon2 is not run for it.
    let (s, body, retry) = from(&app, mallory, &good).await;
    assert_eq!(s, StatusCode::TOO_MANY_REQUESTS, "{body}");
    let wait: u64 = retry.expect("Retry-After").parse().expect("seconds");
    assert!((1..=60).contains(&wait), "{wait}");
    assert!(body["error"]["message"].as_str().is_some_and(|m| m.contains("wait")), "{body}");
    // Another client is not held up.
    let (s, _, _) = from(&app, "10.0.0.7:5000".parse().expect("addr"), &good).await;
    assert_eq!(s, StatusCode::OK);
    // 24 wrong secrets at once from 24 clients: never more than two Argon2 runs at a time.
    let tasks: Vec<_> = (0..24)
        .map(|k| {
            let app = app.clone();
            let client: std::net::SocketAddr = format!("10.1.0.{k}:5000").parse().expect("addr");
            tokio::spawn(async move { from(&app, client, wrong).await.0 })
        })
        .collect();
    for t in tasks {
        assert_eq!(t.await.expect("task"), StatusCode::UNAUTHORIZED);
    }
    let peak = review.peak_verifications();
    assert!(
        (1..=vrgps_server::review::MAX_CONCURRENT_VERIFICATIONS).contains(&peak),
        "at most {} at once, saw {peak}",
        vrgps_server::review::MAX_CONCURRENT_VERIFICATIONS
    );
}

#[tokio::test]
async fn a_bulk_decision_moves_up_to_its_documented_thousand() {
    let catalog = TestCatalog::new();
    let rob = catalog.open().with(|c| {
        for i in 0..620u32 {
            let started = 1_800_000_000_000_000_000 + i64::from(i);
            finished_take(c, &format!("rig-1-200-t{i:04}"), i + 1, "lid", "ann-0", started);
        }
        add_user(c, "rob", Role::Reviewer, "test").expect("user")
    });
    let app = router().with_state(catalog.review());
    let bulk = json!({"filter": {}, "to": "in_review", "limit": 1000});
    let (s, _, result) =
        call(&app, "POST", "/api/v1/episodes/review", Some(&rob), None, Some(bulk)).await;
    assert_eq!(s, StatusCode::OK, "{result}");
    assert_eq!(result["changed"].as_array().map(Vec::len), Some(620), "all of them, not 500");
    let over = json!({"filter": {}, "to": "in_review", "limit": 1001});
    let (s, _, _) =
        call(&app, "POST", "/api/v1/episodes/review", Some(&rob), None, Some(over)).await;
    assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY);
}

#[tokio::test]
async fn over_a_real_socket() {
    let f = fixture();
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.expect("bind");
    let addr = listener.local_addr().expect("addr");
    let app = f.app.clone();
    tokio::spawn(async move { axum::serve(listener, app).await });
    use tokio::io::{AsyncReadExt as _, AsyncWriteExt as _};
    let mut s = tokio::net::TcpStream::connect(addr).await.expect("connect");
    let req = format!(
        "GET /api/v1/episodes?limit=1 HTTP/1.1\r\nHost: {addr}\r\nAuthorization: Bearer {}\r\nConnection: close\r\n\r\n",
        f.reviewer
    );
    s.write_all(req.as_bytes()).await.expect("write");
    let mut out = String::new();
    s.read_to_string(&mut out).await.expect("read");
    assert!(out.starts_with("HTTP/1.1 200"), "{out}");
    assert!(out.contains("rig-1-100-t000"), "{out}");
}

#[tokio::test]
async fn the_openapi_document_lists_every_route_and_the_token_scheme() {
    let f = fixture();
    let (s, _, doc) = call(&f.app, "GET", "/api/v1/openapi.json", None, None, None).await;
    assert_eq!(s, StatusCode::OK, "served without a token");
    assert!(doc["openapi"].as_str().is_some_and(|v| v.starts_with("3.")), "{doc}");
    let paths: Vec<&str> =
        doc["paths"].as_object().expect("paths").keys().map(String::as_str).collect();
    for p in [
        "/api/v1/episodes",
        "/api/v1/episodes/{id}",
        "/api/v1/episodes/{id}/review",
        "/api/v1/episodes/{id}/ranges",
        "/api/v1/episodes/review",
        "/api/v1/episodes/{id}/frames/{index}/preview.jpg",
        "/api/v1/episodes/{id}/thumbnails.jpg",
        "/api/v1/audit",
        "/api/v1/stats",
        "/api/v1/users",
    ] {
        assert!(paths.contains(&p), "{p} missing from {paths:?}");
    }
    assert_eq!(doc["components"]["securitySchemes"]["token"]["scheme"], "bearer");
    // The limits the handlers enforce are in the document.
    let param = |path: &str, method: &str, name: &str| -> Value {
        doc["paths"][path][method]["parameters"]
            .as_array()
            .and_then(|ps| ps.iter().find(|p| p["name"] == name).cloned())
            .unwrap_or_else(|| panic!("{method} {path} has no parameter {name}"))
    };
    let id = param("/api/v1/episodes/{id}", "get", "id");
    assert_eq!(id["schema"]["pattern"], "^[A-Za-z0-9_-]{1,64}$", "{id}");
    let if_match = param("/api/v1/episodes/{id}/review", "post", "If-Match");
    assert_eq!(if_match["schema"]["pattern"], "^(W/)?\"[0-9]+\"$", "{if_match}");
    let limit = param("/api/v1/episodes", "get", "limit");
    assert_eq!(
        (limit["schema"]["minimum"].as_f64(), limit["schema"]["maximum"].as_f64()),
        (Some(1.0), Some(500.0)),
        "{limit}"
    );
    let review = param("/api/v1/episodes", "get", "review");
    let review_schema = review["schema"].to_string();
    assert!(
        review_schema.contains("ReviewState") || review_schema.contains("needs_rerecord"),
        "the review filter is the enum: {review}"
    );
    let audit_limit = param("/api/v1/audit", "get", "limit");
    assert_eq!(audit_limit["schema"]["maximum"].as_f64(), Some(1000.0), "{audit_limit}");
    let width = param("/api/v1/episodes/{id}/thumbnails.jpg", "get", "width");
    assert_eq!(width["schema"]["minimum"].as_f64(), Some(16.0), "{width}");
    let schemas = &doc["components"]["schemas"];
    assert_eq!(schemas["NewUser"]["properties"]["name"]["pattern"], "^[A-Za-z0-9_-]{1,64}$");
    assert_eq!(schemas["BulkBody"]["properties"]["limit"]["maximum"].as_f64(), Some(1000.0));
    assert_eq!(schemas["RangeBody"]["properties"]["comment"]["maxLength"].as_u64(), Some(2000));
    assert!(
        paths.contains(&"/api/v1/users/{name}/token") && paths.contains(&"/api/v1/users/{name}")
    );
    assert!(doc["components"]["schemas"]["EpisodeSummary"]["properties"]["qa_score"].is_object());
    // Every reference resolves.
    fn refs(v: &Value, out: &mut Vec<String>) {
        match v {
            Value::Object(m) => {
                if let Some(Value::String(r)) = m.get("$ref") {
                    out.push(r.clone());
                }
                m.values().for_each(|v| refs(v, out));
            }
            Value::Array(a) => a.iter().for_each(|v| refs(v, out)),
            _ => {}
        }
    }
    let mut all = Vec::new();
    refs(&doc, &mut all);
    let schemas = doc["components"]["schemas"].as_object().expect("schemas");
    let missing: Vec<&String> = all
        .iter()
        .filter(|r| !schemas.contains_key(r.trim_start_matches("#/components/schemas/")))
        .collect();
    assert!(missing.is_empty(), "unresolved: {missing:?}");
}
