//! The HTTP surface: `app(state)` builds the router that tests drive with `oneshot` and the
//! server serves. JSON errors carry a reason and the right status.

use axum::Json;
use axum::Router;
use axum::extract::{DefaultBodyLimit, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use serde::Serialize;

use crate::AppState;
use crate::ingest::host_now_ns;

/// An error answered as `{"error": {"status": N, "message": "..."}}`.
#[derive(Debug)]
pub struct ApiError {
    status: StatusCode,
    message: String,
    /// Seconds to wait, for a 429 (sent as `Retry-After`).
    retry_after_s: Option<u64>,
}

impl ApiError {
    /// 400.
    pub fn bad_request(message: impl Into<String>) -> Self {
        ApiError { status: StatusCode::BAD_REQUEST, message: message.into(), retry_after_s: None }
    }
    /// 401.
    pub fn unauthorized(message: impl Into<String>) -> Self {
        ApiError { status: StatusCode::UNAUTHORIZED, message: message.into(), retry_after_s: None }
    }
    /// 404.
    pub fn not_found(message: impl Into<String>) -> Self {
        ApiError { status: StatusCode::NOT_FOUND, message: message.into(), retry_after_s: None }
    }
    /// 403.
    pub fn forbidden(message: impl Into<String>) -> Self {
        ApiError { status: StatusCode::FORBIDDEN, message: message.into(), retry_after_s: None }
    }
    /// 409.
    pub fn conflict(message: impl Into<String>) -> Self {
        ApiError { status: StatusCode::CONFLICT, message: message.into(), retry_after_s: None }
    }
    /// 413.
    pub fn too_large(message: impl Into<String>) -> Self {
        ApiError {
            status: StatusCode::PAYLOAD_TOO_LARGE,
            message: message.into(),
            retry_after_s: None,
        }
    }
    /// 415.
    pub fn unsupported(message: impl Into<String>) -> Self {
        ApiError {
            status: StatusCode::UNSUPPORTED_MEDIA_TYPE,
            message: message.into(),
            retry_after_s: None,
        }
    }
    /// 422.
    pub fn unprocessable(message: impl Into<String>) -> Self {
        ApiError {
            status: StatusCode::UNPROCESSABLE_ENTITY,
            message: message.into(),
            retry_after_s: None,
        }
    }
    /// 428: a change without `If-Match`.
    pub fn precondition(message: impl Into<String>) -> Self {
        ApiError {
            status: StatusCode::PRECONDITION_REQUIRED,
            message: message.into(),
            retry_after_s: None,
        }
    }
    /// 429, with how long to wait.
    pub fn too_many(message: impl Into<String>, retry_after_s: u64) -> Self {
        ApiError {
            status: StatusCode::TOO_MANY_REQUESTS,
            message: message.into(),
            retry_after_s: Some(retry_after_s),
        }
    }
    /// 500, logged once here.
    pub fn internal(message: impl Into<String>) -> Self {
        let message = message.into();
        tracing::error!("API: {message}");
        ApiError { status: StatusCode::INTERNAL_SERVER_ERROR, message, retry_after_s: None }
    }

    /// The status.
    pub fn status(&self) -> StatusCode {
        self.status
    }

    /// The reason.
    pub fn message(&self) -> &str {
        &self.message
    }
}

/// Every error's body.
#[derive(Serialize, utoipa::ToSchema)]
pub struct ErrorBody {
    error: ErrorDetail,
}

/// The status again, and the reason in words.
#[derive(Serialize, utoipa::ToSchema)]
pub struct ErrorDetail {
    status: u16,
    message: String,
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let body = ErrorBody {
            error: ErrorDetail { status: self.status.as_u16(), message: self.message },
        };
        let mut response = (self.status, Json(body)).into_response();
        if let Some(s) = self.retry_after_s {
            response.headers_mut().insert(header::RETRY_AFTER, s.into());
        }
        response
    }
}

/// Every error under `/api/v1` is the documented JSON body: the ones axum answers itself (a
/// 405 with an empty body, a path that is not UTF-8 as `text/plain`) are rewritten, their
/// words kept as the message.
pub async fn json_errors(
    request: axum::extract::Request,
    next: axum::middleware::Next,
) -> Response {
    let api = request.uri().path().starts_with("/api/v1");
    let response = next.run(request).await;
    let status = response.status();
    let is_json = response
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.starts_with("application/json"));
    if !api || status.as_u16() < 400 || is_json {
        return response;
    }
    let (parts, body) = response.into_parts();
    let text = axum::body::to_bytes(body, 64 * 1024).await.unwrap_or_default();
    let text = String::from_utf8_lossy(&text).trim().to_owned();
    let message = if text.is_empty() {
        status.canonical_reason().unwrap_or("error").to_lowercase()
    } else {
        text
    };
    let mut out = ApiError { status, message, retry_after_s: None }.into_response();
    // What the original said beside its body (Allow on a 405) stays.
    for (name, value) in parts.headers.iter() {
        if name != header::CONTENT_TYPE && name != header::CONTENT_LENGTH {
            out.headers_mut().insert(name.clone(), value.clone());
        }
    }
    out
}

/// The whole router.
pub fn app(state: AppState) -> Router {
    let body_limit = state.config.http.max_body_bytes;
    let reviews = state.config.role.reviews();
    let router = if reviews {
        Router::new()
            .route("/", get(page))
            .route("/index.html", get(page))
            .merge(crate::review::router().with_state(state.review.clone()))
    } else {
        // A rig server in a lab: review is the hub's.
        Router::new().route("/", get(rig_page)).route("/api/v1/episodes", get(rig_page))
    };
    router
        .route("/healthz", get(healthz))
        .route("/metrics", get(metrics))
        .route("/api/v1/rigs", get(rigs))
        .route(
            "/v1/rigs/{rig}/headset",
            get(crate::ws::headset_socket).layer(axum::middleware::from_fn_with_state(
                state.clone(),
                no_plain_websocket_from_the_network,
            )),
        )
        .fallback(|| async { ApiError::not_found("no such route") })
        .layer(axum::middleware::from_fn(json_errors))
        .layer(DefaultBodyLimit::max(body_limit))
        .with_state(state)
}

/// What a rig server answers where a laptop serves the review page.
async fn rig_page() -> ApiError {
    ApiError::not_found(
        "this is a rig server (role = \"rig\"): its takes are reviewed on the lab's hub",
    )
}

/// The review page: one self-contained file, served as is (no install step).
const PAGE: &str = include_str!("page/index.html");

async fn page() -> impl IntoResponse {
    (
        [
            (header::CONTENT_TYPE, "text/html; charset=utf-8"),
            (
                header::CONTENT_SECURITY_POLICY,
                "default-src 'self'; img-src 'self' blob:; style-src 'unsafe-inline'; script-src 'unsafe-inline'",
            ),
        ],
        PAGE,
    )
}

#[derive(Serialize)]
struct Health {
    status: &'static str,
    /// `laptop`, `rig` or `hub`.
    role: &'static str,
    version: &'static str,
    protocol_version: u16,
    /// The HTTPS certificate's SHA-256 fingerprint (what clients pin), or null without TLS.
    tls_fingerprint_sha256: Option<String>,
}

async fn healthz(State(state): State<AppState>) -> Json<Health> {
    Json(Health {
        status: "ok",
        role: state.config.role.name(),
        version: env!("CARGO_PKG_VERSION"),
        protocol_version: vrgps_protocol::PROTOCOL_VERSION,
        tls_fingerprint_sha256: state.http_tls.as_ref().map(|t| t.fingerprint.clone()),
    })
}

/// Without TLS, a headset WebSocket from beyond loopback would carry its rig token in
/// clear over the Wi-Fi: refused (403, before any token is looked at) unless
/// `[http] allow_plain_websocket`.
async fn no_plain_websocket_from_the_network(
    State(state): State<AppState>,
    peer: Peer,
    request: axum::extract::Request,
    next: axum::middleware::Next,
) -> Response {
    let plain = state.http_tls.is_none() && !state.config.http.allow_plain_websocket;
    if plain && !peer.0.is_some_and(|ip| ip.is_loopback()) {
        return ApiError::forbidden(
            "ws:// from the network would carry the rig token in clear: use wss:// (set [http.tls]), \
             or allow it with [http] allow_plain_websocket = true",
        )
        .into_response();
    }
    next.run(request).await
}

/// The client's address where the server knows it (none in in-process tests, which count
/// as beyond loopback).
#[derive(Debug, Clone, Copy)]
pub struct Peer(pub Option<std::net::IpAddr>);

impl<S: Send + Sync> axum::extract::FromRequestParts<S> for Peer {
    type Rejection = std::convert::Infallible;

    async fn from_request_parts(
        parts: &mut axum::http::request::Parts,
        _state: &S,
    ) -> Result<Self, Self::Rejection> {
        Ok(Peer(crate::review::client_of(parts)))
    }
}

/// Whether a request may read `/metrics` and `/api/v1/rigs`: from loopback always; from
/// elsewhere with the metrics token or a reviewer's token. Failures are rate-limited per
/// address and counted (`surface="metrics"`); an unknown and a wrong token get one answer.
async fn may_read(state: &AppState, peer: Peer, headers: &HeaderMap) -> Result<(), ApiError> {
    if peer.0.is_some_and(|ip| ip.is_loopback()) {
        return Ok(());
    }
    state.review.check_not_blocked(peer.0)?;
    let Some(token) = crate::review::bearer(headers) else {
        return Err(ApiError::unauthorized(
            "beyond loopback this needs a token (Authorization: Bearer): the metrics token or a reviewer's",
        ));
    };
    if let Some(expected) = &state.metrics_token
        && crate::ws::constant_time_eq(token.as_bytes(), expected.as_bytes())
    {
        return Ok(());
    }
    match state.review.authenticate(token, peer.0, "metrics").await {
        Ok(_) => Ok(()),
        Err(e) if e.status() == StatusCode::TOO_MANY_REQUESTS => Err(e),
        Err(e) if e.status().is_server_error() => Err(e),
        Err(_) => Err(ApiError::unauthorized("unknown token")),
    }
}

async fn metrics(
    State(state): State<AppState>,
    peer: Peer,
    headers: HeaderMap,
) -> Result<impl IntoResponse, ApiError> {
    may_read(&state, peer, &headers).await?;
    let metrics = state.ingest.metrics();
    // Ages are as of this scrape, not of the last watchdog tick.
    for t in state.ingest.rigs().tick(host_now_ns(), metrics) {
        crate::ingest::log_transition(&t);
    }
    metrics.queue_depth.set((state.pipeline.max_capacity() - state.pipeline.capacity()) as i64);
    Ok((
        [(header::CONTENT_TYPE, "application/openmetrics-text; version=1.0.0; charset=utf-8")],
        metrics.render(),
    ))
}

async fn rigs(
    State(state): State<AppState>,
    peer: Peer,
    headers: HeaderMap,
) -> Result<Json<Vec<crate::rigs::RigState>>, ApiError> {
    may_read(&state, peer, &headers).await?;
    Ok(Json(state.ingest.rigs().snapshot()))
}
