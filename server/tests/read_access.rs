//! Nothing about rigs without a token (issue 25): `/metrics` and `/api/v1/rigs` answer a
//! loopback peer, and anyone else only with the metrics token or a reviewer's token;
//! failed authentications from one address are rate-limited, and `/metrics` counts them.
//! The real server's router with a real zenoh session and catalog, driven in process with
//! the peer's address set as the server sets it. (The headset WebSocket's one answer for
//! an unknown rig and a wrong token is checked on a real socket, in `tests/e2e/serve.rs`.)

use std::net::SocketAddr;

use axum::body::Body;
use axum::extract::ConnectInfo;
use axum::http::{Request, StatusCode, header};
use http_body_util::BodyExt as _;
use tower::ServiceExt as _;
use vrgps_server::config::Config;
use vrgps_server::http::app;
use vrgps_server::review::add_user;
use vrgps_storage::{Catalog, Role};

const METRICS_TOKEN: &str = "scrape-me-0123456789";

struct Fixture {
    _dir: tempfile::TempDir,
    server: vrgps_server::Server,
    reviewer: String,
}

async fn fixture() -> Fixture {
    let dir = tempfile::tempdir().expect("tempdir");
    let token_file = dir.path().join("metrics-token");
    std::fs::write(&token_file, format!("{METRICS_TOKEN}\n")).expect("token file");
    let mut config = Config::defaults().expect("defaults");
    config.data_dir = dir.path().join("data");
    config.http.listen = "127.0.0.1:0".parse().expect("addr");
    config.http.metrics_token_file = Some(token_file);
    let port =
        std::net::TcpListener::bind("127.0.0.1:0").expect("bind").local_addr().expect("a").port();
    config.zenoh = vrgps_transport::ZenohSettings::loopback(port, &[]);
    std::fs::create_dir_all(&config.data_dir).expect("data");
    let mut catalog =
        Catalog::open(&vrgps_storage::catalog_path(&config.data_dir)).expect("catalog");
    let reviewer = add_user(&mut catalog, "rob", Role::Reviewer, "test").expect("reviewer");
    drop(catalog);
    let server = vrgps_server::Server::bind(config).await.expect("server");
    Fixture { _dir: dir, server, reviewer }
}

/// A GET of `path` from `peer` with `token`: status and body.
async fn get(f: &Fixture, path: &str, peer: [u8; 4], token: Option<&str>) -> (StatusCode, String) {
    let mut request = Request::get(path);
    if let Some(t) = token {
        request = request.header(header::AUTHORIZATION, format!("Bearer {t}"));
    }
    let mut request = request.body(Body::empty()).expect("request");
    request.extensions_mut().insert(ConnectInfo(SocketAddr::from((peer, 40_000))));
    let response = app(f.server.state().clone()).oneshot(request).await.expect("response");
    let status = response.status();
    let body = response.into_body().collect().await.expect("body").to_bytes();
    (status, String::from_utf8_lossy(&body).into_owned())
}

const LAB: [u8; 4] = [10, 0, 0, 5];
const LOOPBACK: [u8; 4] = [127, 0, 0, 1];

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rigs_and_metrics_need_a_token_beyond_loopback() {
    let f = fixture().await;
    for path in ["/metrics", "/api/v1/rigs"] {
        assert_eq!(get(&f, path, LOOPBACK, None).await.0, StatusCode::OK, "{path} from loopback");
        let (status, body) = get(&f, path, LAB, None).await;
        assert_eq!(status, StatusCode::UNAUTHORIZED, "{path}: {body}");
        assert!(!body.contains("rig-1"), "{path} says something about rigs: {body}");
        assert_eq!(get(&f, path, LAB, Some(METRICS_TOKEN)).await.0, StatusCode::OK, "{path}");
        assert_eq!(get(&f, path, LAB, Some(&f.reviewer)).await.0, StatusCode::OK, "{path}");
        let (status, body) = get(&f, path, LAB, Some("rob.not-the-secret")).await;
        assert_eq!(status, StatusCode::UNAUTHORIZED, "{path}: {body}");
    }
    // Two wrong tokens so far from LAB, counted under `metrics` (a missing one is not a
    // failed check).
    let (_, text) = get(&f, "/metrics", LOOPBACK, None).await;
    assert!(text.contains(r#"vrgps_auth_failures_total{surface="metrics"} 2"#), "{text}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn failed_checks_from_one_address_are_rate_limited() {
    let f = fixture().await;
    let max = vrgps_server::review::MAX_FAILURES;
    for _ in 0..max {
        assert_eq!(get(&f, "/metrics", LAB, Some("wrong")).await.0, StatusCode::UNAUTHORIZED);
    }
    // Even the right token waits now, from that address; another address does not.
    let (status, body) = get(&f, "/metrics", LAB, Some(METRICS_TOKEN)).await;
    assert_eq!(status, StatusCode::TOO_MANY_REQUESTS, "{body}");
    assert_eq!(get(&f, "/metrics", [10, 0, 0, 6], Some(METRICS_TOKEN)).await.0, StatusCode::OK);
}

/// Without TLS, a headset WebSocket from beyond loopback would carry its rig token in
/// clear: refused before any token is looked at. From loopback (the laptop, or the
/// headset through `adb reverse`) it goes on to the upgrade.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn plain_websockets_from_the_network_are_refused() {
    let f = fixture().await;
    let upgrade = |peer: [u8; 4]| {
        let mut request = Request::get("/v1/rigs/rig-1/headset")
            .header(header::AUTHORIZATION, "Bearer rig-1-dev-token")
            .header(header::CONNECTION, "upgrade")
            .header(header::UPGRADE, "websocket")
            .header(header::SEC_WEBSOCKET_VERSION, "13")
            .header(header::SEC_WEBSOCKET_KEY, "dGhlIHNhbXBsZSBub25jZQ==")
            .body(Body::empty())
            .expect("request");
        request.extensions_mut().insert(ConnectInfo(SocketAddr::from((peer, 40_001))));
        request
    };
    let answer = |request: Request<Body>| async {
        let response = app(f.server.state().clone()).oneshot(request).await.expect("response");
        let status = response.status();
        let body = response.into_body().collect().await.expect("body").to_bytes();
        (status, String::from_utf8_lossy(&body).into_owned())
    };
    let (status, body) = answer(upgrade(LAB)).await;
    assert_eq!(status, StatusCode::FORBIDDEN, "{body}");
    assert!(body.contains("wss://"), "{body}");
    // From loopback the request reaches the upgrade (which an in-process request cannot
    // make: 426).
    let (status, body) = answer(upgrade(LOOPBACK)).await;
    assert_eq!(status, StatusCode::UPGRADE_REQUIRED, "{body}");
}
