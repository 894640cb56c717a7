//! The review API under `/api/v1`: episodes (list with filters and cursors, detail), review
//! decisions with optimistic concurrency (`If-Match: "<version>"`, a stale one gets 409),
//! frame ranges, bulk decisions on a filter, the audit log, stats and users. Every route
//! checks the caller's token and role ([`Caller`]).
//!
//! Tokens are `<name>.<secret>`; the catalog keeps only the secret's Argon2id hash, the
//! role and the expiry. Every request reads its user's row (a primary-key lookup), so a
//! re-key, a role change, a removal or an expiry takes effect at the next request, from
//! whichever process made it (the `vrgps user` commands included). A token verified
//! against a stored hash is remembered by its SHA-256 with that hash, so Argon2's cost is
//! paid once per token and hash, not once per request. Argon2 runs at most
//! [`MAX_CONCURRENT_VERIFICATIONS`] at once (each takes ~19 MiB), and a client with
//! [`MAX_FAILURES`] failed token checks within [`FAILURE_WINDOW`] gets 429 until the window
//! ends.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use argon2::Argon2;
use axum::extract::{FromRequestParts, Path as UrlPath, Query, State};
use axum::http::request::Parts;
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use base64::Engine as _;
use password_hash::rand_core::{OsRng, RngCore};
use password_hash::{PasswordHash, PasswordHasher, PasswordVerifier, SaltString};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use utoipa::{IntoParams, OpenApi, ToSchema};
use vrgps_storage::{
    Catalog, Cursor, Decision, EpisodeFilter, EpisodeSort, Preview, ReviewError, ReviewState, Role,
    StorageError, User,
};

use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;

use crate::http::ApiError;
use crate::metrics::SurfaceLabels;

/// Argon2 verifications at once (worker threads): each costs ~19 MiB and ~25 ms of a core.
pub const MAX_CONCURRENT_VERIFICATIONS: usize = 2;
/// Failed token checks a client may make within [`FAILURE_WINDOW`] before it gets 429.
pub const MAX_FAILURES: u32 = 10;
/// See [`MAX_FAILURES`].
pub const FAILURE_WINDOW: std::time::Duration = std::time::Duration::from_secs(60);
/// How long a new token works unless told otherwise, days.
pub const DEFAULT_TOKEN_DAYS: u32 = 180;
/// The longest a token may be made to work, days.
pub const MAX_TOKEN_DAYS: u32 = 3650;

/// One token to check against its stored hash.
struct VerifyJob {
    hash: String,
    secret: String,
    reply: tokio::sync::oneshot::Sender<bool>,
}

/// The Argon2 workers: [`MAX_CONCURRENT_VERIFICATIONS`] threads fed by a bounded queue. At
/// most that many verifications run at once, and each worker reuses its own 19 MiB (spread
/// over the blocking pool's many threads, glibc kept a freed block per thread: 64 wrong
/// secrets at once held 1.1 GiB).
struct Verifier {
    jobs: tokio::sync::mpsc::Sender<VerifyJob>,
    /// Verifications running now, and the most there have been at once.
    counts: Arc<(std::sync::atomic::AtomicUsize, std::sync::atomic::AtomicUsize)>,
}

impl Verifier {
    fn start() -> Verifier {
        let (jobs, rx) = tokio::sync::mpsc::channel::<VerifyJob>(64);
        let rx = Arc::new(Mutex::new(rx));
        let counts: Arc<(std::sync::atomic::AtomicUsize, std::sync::atomic::AtomicUsize)> =
            Arc::default();
        for k in 0..MAX_CONCURRENT_VERIFICATIONS {
            let (rx, counts) = (rx.clone(), counts.clone());
            let spawned =
                std::thread::Builder::new().name(format!("argon2-{k}")).spawn(move || {
                    use std::sync::atomic::Ordering::Relaxed;
                    loop {
                        // The lock is held only while waiting for the next job.
                        let job = match rx.lock() {
                            Ok(mut rx) => rx.blocking_recv(),
                            Err(_) => None,
                        };
                        let Some(job) = job else { return };
                        let running = counts.0.fetch_add(1, Relaxed) + 1;
                        counts.1.fetch_max(running, Relaxed);
                        let ok = PasswordHash::new(&job.hash)
                            .map(|h| {
                                Argon2::default().verify_password(job.secret.as_bytes(), &h).is_ok()
                            })
                            .unwrap_or(false);
                        counts.0.fetch_sub(1, Relaxed);
                        let _ = job.reply.send(ok);
                    }
                });
            if let Err(e) = spawned {
                tracing::error!("cannot start an Argon2 worker: {e}");
            }
        }
        Verifier { jobs, counts }
    }

    /// Whether `secret` matches the PHC string `hash`.
    async fn verify(&self, hash: String, secret: String) -> Result<bool, ApiError> {
        let (reply, answer) = tokio::sync::oneshot::channel();
        self.jobs
            .send(VerifyJob { hash, secret, reply })
            .await
            .map_err(|_| ApiError::internal("the Argon2 workers stopped"))?;
        answer.await.map_err(|_| ApiError::internal("an Argon2 worker stopped"))
    }
}

/// Failed token checks of one client in its current window.
struct Failures {
    since: std::time::Instant,
    count: u32,
}

/// What the review routes share: the catalog (its own connection), the verified tokens
/// and the bounds on token checking.
pub struct Review {
    catalog: Mutex<Catalog>,
    data_dir: PathBuf,
    /// SHA-256 of a token → its user and the stored hash it verified against.
    verified: Mutex<HashMap<[u8; 32], (String, String)>>,
    verifier: Verifier,
    failures: Mutex<HashMap<std::net::IpAddr, Failures>>,
    /// Where failed authentications are counted for `/metrics`, once the server sets it.
    failure_counter: std::sync::OnceLock<Family<SurfaceLabels, Counter>>,
    /// The previews of the episodes looked at last, newest last.
    previews: Mutex<Vec<(String, Arc<Preview>)>>,
    /// The lab's store, for episodes whose file is not on this machine (a hub), and the
    /// runtime its reads run on.
    store: Option<(vrgps_store::EpisodeStore, tokio::runtime::Handle)>,
}

/// Episodes whose previews are kept in memory (a 30 s take's JPEG frames are ~45 MB).
const PREVIEW_CACHE: usize = 4;

impl Review {
    /// Opens the catalog of `data_dir` (its SQLite file).
    pub fn open(data_dir: &Path) -> Result<Review, StorageError> {
        Review::connect(&vrgps_storage::CatalogLocation::in_data_dir(data_dir), data_dir)
    }

    /// Opens the catalog at `location`, with episode files under `data_dir`. Not on an
    /// async thread: a PostgreSQL catalog's client blocks.
    pub fn connect(
        location: &vrgps_storage::CatalogLocation,
        data_dir: &Path,
    ) -> Result<Review, StorageError> {
        let catalog = Catalog::connect(location)?;
        Ok(Review {
            catalog: Mutex::new(catalog),
            data_dir: data_dir.to_owned(),
            verified: Mutex::new(HashMap::new()),
            verifier: Verifier::start(),
            failures: Mutex::new(HashMap::new()),
            failure_counter: std::sync::OnceLock::new(),
            previews: Mutex::new(Vec::new()),
            store: None,
        })
    }

    /// Reads episodes that are not in the data directory from `store` (with ranged reads
    /// on `runtime`).
    pub fn with_store(
        mut self,
        store: Option<vrgps_store::EpisodeStore>,
        runtime: tokio::runtime::Handle,
    ) -> Review {
        self.store = store.map(|s| (s, runtime));
        self
    }

    /// Checks the audit log against the catalog (at start-up and by `vrgps audit verify`).
    pub fn verify_audit(&self) -> Result<vrgps_storage::AuditReport, ApiError> {
        let mut catalog = self.catalog.lock().map_err(|_| ApiError::internal("catalog lock"))?;
        Ok(catalog.verify_audit(None)?)
    }

    /// The most Argon2 verifications that have run at once (at most
    /// [`MAX_CONCURRENT_VERIFICATIONS`]).
    pub fn peak_verifications(&self) -> usize {
        self.verifier.counts.1.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// If `client` has used up its failed checks: the seconds until it may try again.
    fn blocked(&self, client: Option<std::net::IpAddr>) -> Option<u64> {
        let client = client?;
        let failures = self.failures.lock().ok()?;
        let f = failures.get(&client)?;
        let elapsed = f.since.elapsed();
        (f.count >= MAX_FAILURES && elapsed < FAILURE_WINDOW)
            .then(|| (FAILURE_WINDOW - elapsed).as_secs().max(1))
    }

    /// Counts a failed token check of `client`.
    fn failed(&self, client: Option<std::net::IpAddr>) {
        let (Some(client), Ok(mut failures)) = (client, self.failures.lock()) else {
            return;
        };
        // Old windows are dropped as they end, so the map holds only recent clients.
        failures.retain(|_, f| f.since.elapsed() < FAILURE_WINDOW);
        let f = failures
            .entry(client)
            .or_insert(Failures { since: std::time::Instant::now(), count: 0 });
        f.count += 1;
    }

    /// The data directory.
    pub fn data_dir(&self) -> &Path {
        &self.data_dir
    }

    /// Runs `f` on the catalog off the async threads.
    async fn with_catalog<T: Send + 'static>(
        self: &Arc<Self>,
        f: impl FnOnce(&mut Catalog) -> Result<T, ApiError> + Send + 'static,
    ) -> Result<T, ApiError> {
        let me = self.clone();
        tokio::task::spawn_blocking(move || {
            let mut catalog = me.catalog.lock().map_err(|_| ApiError::internal("catalog lock"))?;
            f(&mut catalog)
        })
        .await
        .map_err(|e| ApiError::internal(format!("catalog task: {e}")))?
    }
}

impl Review {
    /// The preview of episode `id`, from the cache or read from its file.
    async fn preview(self: &Arc<Self>, id: String) -> Result<Arc<Preview>, ApiError> {
        if let Some(p) = self
            .previews
            .lock()
            .ok()
            .and_then(|c| c.iter().find(|(i, _)| *i == id).map(|(_, p)| p.clone()))
        {
            return Ok(p);
        }
        let me = self.clone();
        let key = id.clone();
        let (file, object_key) = self
            .with_catalog(move |c| {
                let row = c
                    .episode(&id)?
                    .ok_or_else(|| ApiError::not_found(format!("no episode {id}")))?;
                Ok((row.file_path, c.object_key(&id)?))
            })
            .await?;
        // Catalog paths are relative and stay inside the data directory.
        let relative = Path::new(&file);
        if relative.is_absolute()
            || relative.components().any(|c| !matches!(c, std::path::Component::Normal(_)))
        {
            return Err(ApiError::internal(format!(
                "catalog path {file:?} leaves the data directory"
            )));
        }
        let path = self.data_dir.join(relative);
        let remote = self.store.clone();
        let preview = tokio::task::spawn_blocking(move || match (remote, object_key) {
            // Not on this machine (a hub): from the store, chunk by chunk.
            (Some((store, runtime)), Some(key)) if !path.is_file() => {
                let source =
                    vrgps_store::RemoteEpisode::open(&store, &key, runtime).map_err(|e| {
                        vrgps_storage::StorageError::Unreadable {
                            path: key.clone(),
                            reason: e.to_string(),
                        }
                    })?;
                vrgps_storage::read_preview_from(Arc::new(source))
            }
            _ => vrgps_storage::read_preview(&path),
        })
        .await
        .map_err(|e| ApiError::internal(format!("preview task: {e}")))?
        .map_err(|e| ApiError::not_found(format!("episode file: {e}")))?;
        let preview = Arc::new(preview);
        if let Ok(mut c) = me.previews.lock() {
            c.retain(|(i, _)| *i != key);
            c.push((key, preview.clone()));
            if c.len() > PREVIEW_CACHE {
                c.remove(0);
            }
        }
        Ok(preview)
    }
}

/// Shared state of the review routes.
pub type SharedReview = Arc<Review>;

/// A new user's token: `<name>.<secret>` (shown once) and the hash to store.
pub fn new_token(name: &str) -> Result<(String, String), ApiError> {
    let mut secret = [0u8; 32];
    OsRng.fill_bytes(&mut secret);
    let secret = base64::engine::general_purpose::URL_SAFE_NO_PAD.encode(secret);
    let salt = SaltString::generate(&mut OsRng);
    let hash = Argon2::default()
        .hash_password(secret.as_bytes(), &salt)
        .map_err(|e| ApiError::internal(format!("hashing: {e}")))?
        .to_string();
    Ok((format!("{name}.{secret}"), hash))
}

/// Whether `name` may name a user: 1 to 64 of `A-Z a-z 0-9 _ -`.
pub fn valid_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= 64
        && name.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
}

/// When a token made now for `days` expires, host clock.
fn expiry(now_ns: i64, days: u32) -> i64 {
    now_ns.saturating_add(i64::from(days) * 86_400_000_000_000)
}

fn check_days(days: u32) -> Result<(), ApiError> {
    if (1..=MAX_TOKEN_DAYS).contains(&days) {
        Ok(())
    } else {
        Err(ApiError::unprocessable(format!("valid_days is 1 to {MAX_TOKEN_DAYS}")))
    }
}

/// Adds a user to `catalog` with a token that works for [`DEFAULT_TOKEN_DAYS`]; returns
/// the token. A name that exists is refused (409): re-keying is [`rekey_user`].
pub fn add_user(
    catalog: &mut Catalog,
    name: &str,
    role: Role,
    by: &str,
) -> Result<String, ApiError> {
    add_user_for(catalog, name, role, DEFAULT_TOKEN_DAYS, by)
}

/// [`add_user`] with a token that works for `days`.
pub fn add_user_for(
    catalog: &mut Catalog,
    name: &str,
    role: Role,
    days: u32,
    by: &str,
) -> Result<String, ApiError> {
    if !valid_name(name) {
        return Err(ApiError::unprocessable("a user name is 1 to 64 of A-Z a-z 0-9 _ -"));
    }
    check_days(days)?;
    let (token, token_hash) = new_token(name)?;
    let now = vrgps_transport::host_now_ns();
    let user = User {
        name: name.into(),
        role,
        token_hash,
        created_ns: now,
        expires_ns: Some(expiry(now, days)),
    };
    catalog.create_user(&user, by)??;
    Ok(token)
}

/// Gives user `name` a new token for `days` (and `role`, if given); the old token stops
/// working at its next request, in every process. Returns the token.
pub fn rekey_user(
    catalog: &mut Catalog,
    name: &str,
    role: Option<Role>,
    days: u32,
    by: &str,
) -> Result<String, ApiError> {
    check_days(days)?;
    let current =
        catalog.user(name)?.ok_or_else(|| ApiError::not_found(format!("no user {name}")))?;
    let (token, token_hash) = new_token(name)?;
    let now = vrgps_transport::host_now_ns();
    let user = User {
        name: name.into(),
        role: role.unwrap_or(current.role),
        token_hash,
        created_ns: now,
        expires_ns: Some(expiry(now, days)),
    };
    catalog.rekey_user(&user, by)??;
    Ok(token)
}

/// Removes user `name`; their token stops working at its next request.
pub fn remove_user(catalog: &mut Catalog, name: &str, by: &str) -> Result<(), ApiError> {
    Ok(catalog.remove_user(name, vrgps_transport::host_now_ns(), by)??)
}

/// The authenticated caller.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Caller {
    /// User name.
    pub name: String,
    /// Role.
    pub role: Role,
}

impl Caller {
    fn require(&self, at_least: Role) -> Result<(), ApiError> {
        if self.role >= at_least {
            Ok(())
        } else {
            Err(ApiError::forbidden(format!(
                "{} may not do this (needs {})",
                self.role.name(),
                at_least.name()
            )))
        }
    }
}

/// The bearer token of a request's `Authorization` header, if any.
pub(crate) fn bearer(headers: &axum::http::HeaderMap) -> Option<String> {
    headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer "))
        .map(|t| t.trim().to_owned())
}

/// The client's address, where the server knows it (not in in-process tests).
pub(crate) fn client_of(parts: &Parts) -> Option<std::net::IpAddr> {
    parts.extensions.get::<axum::extract::ConnectInfo<std::net::SocketAddr>>().map(|c| c.0.ip())
}

impl FromRequestParts<SharedReview> for Caller {
    type Rejection = ApiError;

    async fn from_request_parts(
        parts: &mut Parts,
        state: &SharedReview,
    ) -> Result<Self, Self::Rejection> {
        let token = bearer(&parts.headers).ok_or_else(|| {
            ApiError::unauthorized("an Authorization: Bearer <token> header is needed")
        })?;
        state.authenticate(token, client_of(parts), "api").await
    }
}

impl Review {
    /// Counts failed authentications in `counter` too (`vrgps_auth_failures_total`).
    pub fn count_failures_in(&self, counter: Family<SurfaceLabels, Counter>) {
        let _ = self.failure_counter.set(counter);
    }

    /// 429 while `client` has had [`MAX_FAILURES`] failed checks within [`FAILURE_WINDOW`].
    pub(crate) fn check_not_blocked(
        &self,
        client: Option<std::net::IpAddr>,
    ) -> Result<(), ApiError> {
        match self.blocked(client) {
            Some(wait_s) => Err(ApiError::too_many(
                format!(
                    "{MAX_FAILURES} failed token checks from this address within {} s: wait \
                     {wait_s} s",
                    FAILURE_WINDOW.as_secs()
                ),
                wait_s,
            )),
            None => Ok(()),
        }
    }

    /// Counts a failed authentication of `client` on `surface` (`api`, `websocket`,
    /// `metrics`): towards its rate limit, and in `/metrics`.
    pub(crate) fn failed_on(&self, client: Option<std::net::IpAddr>, surface: &str) {
        self.failed(client);
        if let Some(c) = self.failure_counter.get() {
            c.get_or_create(&SurfaceLabels { surface: surface.to_owned() }).inc();
        }
    }

    /// The reviewer whose token this is, checked against the catalog, rate-limited per
    /// client address; failures counted on `surface`.
    pub(crate) async fn authenticate(
        self: &Arc<Self>,
        token: String,
        client: Option<std::net::IpAddr>,
        surface: &'static str,
    ) -> Result<Caller, ApiError> {
        let state = self;
        state.check_not_blocked(client)?;
        let refuse = |why: &str| {
            state.failed_on(client, surface);
            ApiError::unauthorized(why)
        };
        let key: [u8; 32] = Sha256::digest(token.as_bytes()).into();
        let Some((name, secret)) = token.split_once('.').filter(|(n, _)| valid_name(n)) else {
            return Err(refuse("malformed token"));
        };
        let (name, secret) = (name.to_owned(), secret.to_owned());
        // The catalog is the truth on every request: role, expiry and the current hash.
        let Some(user) = state.with_catalog(move |c| c.user(&name).map_err(ApiError::from)).await?
        else {
            return Err(refuse("unknown token"));
        };
        let now = vrgps_transport::host_now_ns();
        if user.expired(now) {
            return Err(ApiError::unauthorized(format!(
                "this token expired; ask an admin for a new one (`vrgps user rekey {}`)",
                user.name
            )));
        }
        let known = state
            .verified
            .lock()
            .ok()
            .is_some_and(|m| m.get(&key).is_some_and(|(_, hash)| *hash == user.token_hash));
        if known {
            return Ok(Caller { name: user.name, role: user.role });
        }
        let ok = state.verifier.verify(user.token_hash.clone(), secret).await?;
        if !ok {
            return Err(refuse("unknown token"));
        }
        if let Ok(mut m) = state.verified.lock() {
            m.insert(key, (user.name.clone(), user.token_hash.clone()));
        }
        Ok(Caller { name: user.name, role: user.role })
    }
}

impl From<StorageError> for ApiError {
    fn from(e: StorageError) -> Self {
        ApiError::internal(e.to_string())
    }
}

impl From<ReviewError> for ApiError {
    fn from(e: ReviewError) -> Self {
        match e {
            ReviewError::NotFound(_) => ApiError::not_found(e.to_string()),
            ReviewError::Stale { .. } => ApiError::conflict(e.to_string()),
            ReviewError::Transition { .. }
            | ReviewError::ReasonRequired(_)
            | ReviewError::BadRange { .. } => ApiError::unprocessable(e.to_string()),
            ReviewError::UserExists(_) => ApiError::conflict(e.to_string()),
            ReviewError::NoUser(_) => ApiError::not_found(e.to_string()),
        }
    }
}

/// The largest request body the review routes take (their bodies are small JSON).
pub const MAX_BODY_BYTES: usize = 64 * 1024;

/// The review routes.
pub fn router() -> Router<SharedReview> {
    Router::new()
        .route("/api/v1/episodes", get(list))
        .route("/api/v1/episodes/review", post(bulk_review))
        .route("/api/v1/episodes/{id}", get(detail))
        .route("/api/v1/episodes/{id}/review", post(review))
        .route("/api/v1/episodes/{id}/ranges", post(add_range))
        .route("/api/v1/episodes/{id}/frames", get(frame_states))
        .route("/api/v1/episodes/{id}/frames/{index}/preview.jpg", get(frame_preview))
        .route("/api/v1/episodes/{id}/thumbnails.jpg", get(thumbnails))
        .route("/api/v1/audit", get(audit))
        .route("/api/v1/stats", get(stats))
        .route("/api/v1/users", get(users).post(create_user))
        .route("/api/v1/users/{name}", axum::routing::delete(delete_user))
        .route("/api/v1/users/{name}/token", post(rekey))
        .route("/api/v1/openapi.json", get(openapi))
        .layer(axum::middleware::from_fn(crate::http::json_errors))
        .layer(axum::extract::DefaultBodyLimit::max(MAX_BODY_BYTES))
}

/// Query of `GET /api/v1/episodes`: the filter's fields, `sort` (`qa_score`, the default,
/// or `newest`), `cursor` (from the previous page) and `limit` (1–500, 50 by default).
#[derive(Debug, Clone, Default, Deserialize, IntoParams)]
#[serde(default, deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct ListQuery {
    /// Review state.
    review: Option<ReviewState>,
    /// Recording state: complete, incomplete, recovered.
    #[param(pattern = "^(complete|incomplete|recovered)$")]
    state: Option<String>,
    /// Part class (lid, lid-thin, lid-book, handle, door, drawer).
    part_class: Option<String>,
    /// Object id.
    object: Option<String>,
    /// Annotator.
    annotator: Option<String>,
    /// Rig.
    rig: Option<String>,
    /// Started at or after (host clock, ns).
    from_ns: Option<i64>,
    /// Started before (host clock, ns).
    to_ns: Option<i64>,
    /// Quality score at least.
    min_qa: Option<f64>,
    /// Quality score at most.
    max_qa: Option<f64>,
    /// A quality flag the take has (matched literally, at most 64 bytes; longer is 422).
    #[param(max_length = 64)]
    flag: Option<String>,
    /// Text in the notes or the review reason (matched literally, ASCII case ignored, at
    /// most 200 bytes; longer is 422).
    #[param(max_length = 200)]
    text: Option<String>,
    /// Order: qa_score (worst first, the default) or newest.
    sort: Option<EpisodeSort>,
    /// The previous page's `next_cursor`.
    cursor: Option<String>,
    /// Episodes per page, 1–500 (50).
    #[param(minimum = 1, maximum = 500)]
    limit: Option<usize>,
}

impl ListQuery {
    fn filter(&self) -> Result<EpisodeFilter, ApiError> {
        let filter = EpisodeFilter {
            review: self.review.map(|r| r.name().to_owned()),
            state: self.state.clone(),
            part_class: self.part_class.clone(),
            object: self.object.clone(),
            annotator: self.annotator.clone(),
            rig: self.rig.clone(),
            from_ns: self.from_ns,
            to_ns: self.to_ns,
            min_qa: self.min_qa,
            max_qa: self.max_qa,
            flag: self.flag.clone(),
            text: self.text.clone(),
        };
        match filter.too_long() {
            Some(why) => Err(ApiError::unprocessable(why)),
            None => Ok(filter),
        }
    }
}

fn encode_cursor(c: &Cursor) -> String {
    base64::engine::general_purpose::URL_SAFE_NO_PAD
        .encode(serde_json::to_vec(c).unwrap_or_default())
}

fn decode_cursor(s: &str) -> Result<Cursor, ApiError> {
    base64::engine::general_purpose::URL_SAFE_NO_PAD
        .decode(s)
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok())
        .ok_or_else(|| ApiError::bad_request("malformed cursor"))
}

/// A page of the queue.
#[derive(Serialize, ToSchema)]
struct Page {
    episodes: Vec<vrgps_storage::EpisodeSummary>,
    next_cursor: Option<String>,
}

#[utoipa::path(get, path = "/api/v1/episodes", tag = "episodes", params(ListQuery), security(("token" = [])), responses((status = 200, description = "a page of the queue", body = Page), (status = 422, description = "a flag or text filter over its length (64, 200 bytes)", body = crate::http::ErrorBody), (status = 400, description = "bad input", body = crate::http::ErrorBody), (status = 401, description = "no or unknown token", body = crate::http::ErrorBody)))]
async fn list(
    State(state): State<SharedReview>,
    _caller: Caller,
    query: Result<Query<ListQuery>, axum::extract::rejection::QueryRejection>,
) -> Result<Json<Page>, ApiError> {
    let Query(q) = query.map_err(|e| ApiError::bad_request(e.body_text()))?;
    let filter = q.filter()?;
    let cursor = q.cursor.as_deref().map(decode_cursor).transpose()?;
    let sort = q.sort.unwrap_or_default();
    let limit = q.limit.unwrap_or(50);
    if !(1..=500).contains(&limit) {
        return Err(ApiError::bad_request("limit is 1 to 500"));
    }
    let (episodes, next) = state
        .with_catalog(move |c| {
            c.list_episodes(&filter, sort, cursor.as_ref(), limit).map_err(ApiError::from)
        })
        .await?;
    Ok(Json(Page { episodes, next_cursor: next.as_ref().map(encode_cursor) }))
}

/// An episode id as it may appear in a URL: the recorder's `<rig>-<ms>-t<take>` shape, so
/// no id reaches outside the data directory.
fn check_id(id: &str) -> Result<(), ApiError> {
    if valid_name(id) && id.len() <= 128 {
        Ok(())
    } else {
        Err(ApiError::bad_request("an episode id is 1 to 64 of A-Z a-z 0-9 _ -"))
    }
}

/// An episode in full.
#[derive(Serialize, ToSchema)]
struct Detail {
    #[serde(flatten)]
    summary: vrgps_storage::EpisodeSummary,
    calibration_id: Option<String>,
    #[schema(value_type = Option<Object>)]
    label_summary: Option<serde_json::Value>,
    frame_ranges: Vec<vrgps_storage::FrameRange>,
}

fn etag(version: i64) -> [(header::HeaderName, HeaderValue); 1] {
    [(
        header::ETAG,
        HeaderValue::from_str(&format!("\"{version}\""))
            .unwrap_or(HeaderValue::from_static("\"0\"")),
    )]
}

#[utoipa::path(get, path = "/api/v1/episodes/{id}", tag = "episodes", params(("id" = String, Path, description = "episode id: 1 to 64 of A-Z a-z 0-9 _ -", pattern = "^[A-Za-z0-9_-]{1,64}$")), security(("token" = [])), responses((status = 200, description = "the episode; its ETag is the review version", body = Detail), (status = 404, description = "no such episode", body = crate::http::ErrorBody), (status = 400, description = "bad input", body = crate::http::ErrorBody), (status = 401, description = "no or unknown token", body = crate::http::ErrorBody)))]
async fn detail(
    State(state): State<SharedReview>,
    _caller: Caller,
    UrlPath(id): UrlPath<String>,
) -> Result<Response, ApiError> {
    check_id(&id)?;
    let detail = state
        .with_catalog(move |c| {
            let summary = c
                .episode_summary(&id)?
                .ok_or_else(|| ApiError::not_found(format!("no episode {id}")))?;
            let extras = c.episode_extras(&id)?.unwrap_or_default();
            Ok(Detail {
                summary,
                calibration_id: extras.calibration_id,
                label_summary: extras.label_summary.and_then(|j| serde_json::from_str(&j).ok()),
                frame_ranges: c.frame_ranges(&id)?,
            })
        })
        .await?;
    Ok((etag(detail.summary.version), Json(detail)).into_response())
}

/// The version in `If-Match: "<version>"`, required for every change.
fn expected_version(headers: &HeaderMap) -> Result<i64, ApiError> {
    let v = headers.get(header::IF_MATCH).ok_or_else(|| {
        ApiError::precondition("an If-Match header with the episode's ETag is needed")
    })?;
    v.to_str()
        .ok()
        .map(|s| s.trim().trim_start_matches("W/").trim_matches('"'))
        .and_then(|s| s.parse().ok())
        .ok_or_else(|| ApiError::bad_request("If-Match is the episode's ETag, a quoted number"))
}

/// Body of a review decision.
#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ReviewBody {
    /// The state to move to.
    pub to: ReviewState,
    /// Why (required for `rejected` and `needs_rerecord`).
    #[serde(default)]
    pub reason: Option<String>,
}

/// May `caller` move the episode annotated by `annotator`? An annotator makes no move on
/// their own takes: no decision, and no reopening of a reviewer's one.
fn may_decide(caller: &Caller, annotator: &str) -> Result<(), ApiError> {
    if caller.role == Role::Annotator && caller.name == annotator {
        return Err(ApiError::forbidden("an annotator cannot move their own takes"));
    }
    Ok(())
}

#[utoipa::path(post, path = "/api/v1/episodes/{id}/review", tag = "review", params(("id" = String, Path, description = "episode id: 1 to 64 of A-Z a-z 0-9 _ -", pattern = "^[A-Za-z0-9_-]{1,64}$"), ("If-Match" = String, Header, description = "the episode's ETag, a quoted version number", pattern = "^(W/)?\"[0-9]+\"$")), request_body = ReviewBody, security(("token" = [])), responses((status = 200, description = "moved; the new ETag"), (status = 403, description = "not allowed for this role", body = crate::http::ErrorBody), (status = 404, description = "no such episode", body = crate::http::ErrorBody), (status = 409, description = "a stale version", body = crate::http::ErrorBody), (status = 415, description = "not JSON", body = crate::http::ErrorBody), (status = 422, description = "not a move the state machine allows, or a reason missing", body = crate::http::ErrorBody), (status = 428, description = "no If-Match", body = crate::http::ErrorBody), (status = 400, description = "bad input", body = crate::http::ErrorBody), (status = 401, description = "no or unknown token", body = crate::http::ErrorBody)))]
async fn review(
    State(state): State<SharedReview>,
    caller: Caller,
    UrlPath(id): UrlPath<String>,
    headers: HeaderMap,
    body: Result<Json<ReviewBody>, axum::extract::rejection::JsonRejection>,
) -> Result<Response, ApiError> {
    check_id(&id)?;
    let Json(body) = body.map_err(json_rejection)?;
    let expected = expected_version(&headers)?;
    let version = state
        .with_catalog(move |c| {
            let summary = c
                .episode_summary(&id)?
                .ok_or_else(|| ApiError::not_found(format!("no episode {id}")))?;
            may_decide(&caller, &summary.annotator)?;
            let d = Decision {
                to: body.to,
                expected_version: expected,
                user: &caller.name,
                reason: body.reason.as_deref(),
                at_ns: vrgps_transport::host_now_ns(),
            };
            Ok(c.decide(&id, &d)??)
        })
        .await?;
    Ok((etag(version), Json(serde_json::json!({"version": version}))).into_response())
}

/// Body of `POST /api/v1/episodes/{id}/ranges`.
#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct RangeBody {
    /// `issue` (something to look at) or `trim` (left out of exports).
    #[schema(pattern = "^(issue|trim)$")]
    pub kind: String,
    /// First frame, 0-based.
    #[schema(minimum = 0)]
    pub first_frame: i64,
    /// Last frame, inclusive (below the episode's frame count).
    #[schema(minimum = 0)]
    pub last_frame: i64,
    /// What is wrong there (at most 2000 bytes).
    #[serde(default)]
    #[schema(max_length = 2000)]
    pub comment: String,
}

#[utoipa::path(post, path = "/api/v1/episodes/{id}/ranges", tag = "review", params(("id" = String, Path, description = "episode id: 1 to 64 of A-Z a-z 0-9 _ -", pattern = "^[A-Za-z0-9_-]{1,64}$"), ("If-Match" = String, Header, description = "the episode's ETag, a quoted version number", pattern = "^(W/)?\"[0-9]+\"$")), request_body = RangeBody, security(("token" = [])), responses((status = 201, description = "added", body = vrgps_storage::FrameRange), (status = 403, description = "trims need a reviewer", body = crate::http::ErrorBody), (status = 404, description = "no such episode", body = crate::http::ErrorBody), (status = 409, description = "a stale version", body = crate::http::ErrorBody), (status = 415, description = "not JSON", body = crate::http::ErrorBody), (status = 422, description = "a range outside the episode", body = crate::http::ErrorBody), (status = 428, description = "no If-Match", body = crate::http::ErrorBody), (status = 400, description = "bad input", body = crate::http::ErrorBody), (status = 401, description = "no or unknown token", body = crate::http::ErrorBody)))]
async fn add_range(
    State(state): State<SharedReview>,
    caller: Caller,
    UrlPath(id): UrlPath<String>,
    headers: HeaderMap,
    body: Result<Json<RangeBody>, axum::extract::rejection::JsonRejection>,
) -> Result<Response, ApiError> {
    check_id(&id)?;
    let Json(body) = body.map_err(json_rejection)?;
    if body.kind != "issue" && body.kind != "trim" {
        return Err(ApiError::unprocessable("kind is issue or trim"));
    }
    if body.kind == "trim" {
        caller.require(Role::Reviewer)?;
    }
    if body.comment.len() > 2000 {
        return Err(ApiError::unprocessable("a comment is at most 2000 bytes"));
    }
    let expected = expected_version(&headers)?;
    let range = state
        .with_catalog(move |c| {
            let summary = c
                .episode_summary(&id)?
                .ok_or_else(|| ApiError::not_found(format!("no episode {id}")))?;
            if summary.version != expected {
                return Err(ReviewError::Stale { id, current: summary.version, expected }.into());
            }
            let at = vrgps_transport::host_now_ns();
            let r = c.add_frame_range(
                &id,
                &body.kind,
                body.first_frame,
                body.last_frame,
                &body.comment,
                &caller.name,
                at,
            )??;
            Ok((r, summary.version + 1))
        })
        .await?;
    Ok((StatusCode::CREATED, etag(range.1), Json(range.0)).into_response())
}

/// Body of a bulk decision: every episode matching `filter` moves to `to`.
#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct BulkBody {
    /// Which episodes.
    #[serde(default)]
    pub filter: EpisodeFilter,
    /// The state to move to.
    pub to: ReviewState,
    /// Why.
    #[serde(default)]
    pub reason: Option<String>,
    /// At most this many (1–1000, 500 by default), worst quality first.
    #[serde(default = "default_bulk_limit")]
    #[schema(minimum = 1, maximum = 1000)]
    pub limit: usize,
}

fn default_bulk_limit() -> usize {
    500
}

/// What a bulk decision did.
#[derive(Serialize, ToSchema)]
struct BulkResult {
    /// Episodes moved.
    changed: Vec<String>,
    /// Episodes left as they were, and why.
    refused: Vec<Refusal>,
}

/// An episode a bulk decision left alone.
#[derive(Serialize, ToSchema)]
struct Refusal {
    id: String,
    reason: String,
}

#[utoipa::path(post, path = "/api/v1/episodes/review", tag = "review", request_body = BulkBody, security(("token" = [])), responses((status = 200, description = "what changed", body = BulkResult), (status = 403, description = "needs a reviewer", body = crate::http::ErrorBody), (status = 415, description = "not JSON", body = crate::http::ErrorBody), (status = 422, description = "a reason missing, a bad limit, or a flag or text filter over its length (64, 200 bytes)", body = crate::http::ErrorBody), (status = 400, description = "bad input", body = crate::http::ErrorBody), (status = 401, description = "no or unknown token", body = crate::http::ErrorBody)))]
async fn bulk_review(
    State(state): State<SharedReview>,
    caller: Caller,
    body: Result<Json<BulkBody>, axum::extract::rejection::JsonRejection>,
) -> Result<Json<BulkResult>, ApiError> {
    caller.require(Role::Reviewer)?;
    let Json(body) = body.map_err(json_rejection)?;
    if !(1..=1000).contains(&body.limit) {
        return Err(ApiError::unprocessable("limit is 1 to 1000"));
    }
    if let Some(why) = body.filter.too_long() {
        return Err(ApiError::unprocessable(why));
    }
    if body.to.needs_reason() && body.reason.as_deref().is_none_or(|r| r.trim().is_empty()) {
        return Err(ApiError::unprocessable(format!("{} needs a reason", body.to.name())));
    }
    state
        .with_catalog(move |c| {
            let (episodes, _) =
                c.list_episodes(&body.filter, EpisodeSort::QaScore, None, body.limit)?;
            let mut result = BulkResult { changed: Vec::new(), refused: Vec::new() };
            for e in episodes {
                let d = Decision {
                    to: body.to,
                    expected_version: e.version,
                    user: &caller.name,
                    reason: body.reason.as_deref(),
                    at_ns: vrgps_transport::host_now_ns(),
                };
                match c.decide(&e.id, &d)? {
                    Ok(_) => result.changed.push(e.id),
                    Err(why) => result.refused.push(Refusal { id: e.id, reason: why.to_string() }),
                }
            }
            Ok(Json(result))
        })
        .await
}

/// Query of the image routes.
#[derive(Debug, Clone, Default, Deserialize, IntoParams)]
#[serde(default, deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct ImageQuery {
    /// Largest width, pixels (a frame 16–1920, 848 by default; thumbnails 16–640, 160).
    #[param(minimum = 16, maximum = 1920)]
    width: Option<u32>,
    /// Thumbnails in the strip (1–48, 12 by default).
    #[param(minimum = 1, maximum = 48)]
    count: Option<usize>,
}

/// One frame's contact decision and where its p comes from.
#[derive(Debug, Serialize, ToSchema)]
pub struct FrameState {
    /// Frame index, from 0 (as the preview counts).
    index: usize,
    /// The camera's colour frame number, once labelled.
    frame_number: Option<u64>,
    /// The interacting hand holds the part (null before the take is labelled).
    held: Option<bool>,
    /// How sure the contact decision is, 0–1.
    confidence: Option<f64>,
    /// What decided it: `part_motion`, `pinch_only`, `no_hand` or `held_while_lost`.
    evidence: Option<String>,
    /// Distance from the pinch point to the part's carried contact point, mm.
    distance_mm: Option<f64>,
    /// `hand` (the holding hand's pinch point) or `carried` (the contact point carried with
    /// the part); null without p.
    p_source: Option<String>,
    /// Why there is no p: `no_grasp`, `part_not_tracked`, `tracking_inaccurate`, `no_pose`.
    p_missing: Option<String>,
}

/// Every frame's state, in frame order.
#[derive(Debug, Serialize, ToSchema)]
pub struct FrameStates {
    /// The frames.
    frames: Vec<FrameState>,
}

#[utoipa::path(get, path = "/api/v1/episodes/{id}/frames", tag = "episodes", params(("id" = String, Path, description = "episode id: 1 to 64 of A-Z a-z 0-9 _ -", pattern = "^[A-Za-z0-9_-]{1,64}$")), security(("token" = [])), responses((status = 200, description = "each frame's contact decision and p's source, for the frame strip", body = FrameStates), (status = 404, description = "no such episode", body = crate::http::ErrorBody), (status = 400, description = "bad input", body = crate::http::ErrorBody), (status = 401, description = "no or unknown token", body = crate::http::ErrorBody)))]
async fn frame_states(
    State(state): State<SharedReview>,
    _caller: Caller,
    UrlPath(id): UrlPath<String>,
) -> Result<Json<FrameStates>, ApiError> {
    check_id(&id)?;
    let preview = state.preview(id).await?;
    let frames = preview
        .frames
        .iter()
        .enumerate()
        .map(|(index, f)| {
            let c = f.contact.as_ref();
            FrameState {
                index,
                frame_number: f.frame_number,
                held: c.map(|c| c.held),
                confidence: c.map(|c| c.confidence),
                evidence: c.map(|c| c.evidence.clone()),
                distance_mm: c.and_then(|c| c.distance_mm),
                p_source: c.and_then(|c| c.p_source.clone()),
                p_missing: c.and_then(|c| c.p_missing.clone()),
            }
        })
        .collect();
    Ok(Json(FrameStates { frames }))
}

fn jpeg_response(bytes: Vec<u8>) -> Response {
    ([(header::CONTENT_TYPE, "image/jpeg"), (header::CACHE_CONTROL, "private, max-age=60")], bytes)
        .into_response()
}

#[utoipa::path(get, path = "/api/v1/episodes/{id}/frames/{index}/preview.jpg", tag = "episodes", params(("id" = String, Path, description = "episode id: 1 to 64 of A-Z a-z 0-9 _ -", pattern = "^[A-Za-z0-9_-]{1,64}$"), ("index" = u32, Path, description = "frame index, from 0", minimum = 0), ImageQuery), security(("token" = [])), responses((status = 200, description = "the frame with the axis, p and the mask outline", content_type = "image/jpeg"), (status = 404, description = "no such episode or frame", body = crate::http::ErrorBody), (status = 422, description = "the frame cannot be drawn", body = crate::http::ErrorBody), (status = 400, description = "bad input", body = crate::http::ErrorBody), (status = 401, description = "no or unknown token", body = crate::http::ErrorBody)))]
async fn frame_preview(
    State(state): State<SharedReview>,
    _caller: Caller,
    UrlPath((id, index)): UrlPath<(String, String)>,
    query: Result<Query<ImageQuery>, axum::extract::rejection::QueryRejection>,
) -> Result<Response, ApiError> {
    check_id(&id)?;
    let index: usize =
        index.parse().map_err(|_| ApiError::bad_request("a frame index is a number from 0"))?;
    let Query(q) = query.map_err(|e| ApiError::bad_request(e.body_text()))?;
    let width = q.width.unwrap_or(848);
    if !(16..=1920).contains(&width) {
        return Err(ApiError::bad_request("width is 16 to 1920"));
    }
    let preview = state.preview(id.clone()).await?;
    let frames = preview.frames.len();
    if index >= frames {
        return Err(ApiError::not_found(format!(
            "episode {id} has frames 0 to {}",
            frames.saturating_sub(1)
        )));
    }
    let camera = preview
        .camera
        .as_ref()
        .and_then(|c| vrgps_geometry::CameraModel::from_intrinsics(&c.colour).ok())
        .ok_or_else(|| ApiError::not_found(format!("episode {id} has no camera intrinsics")))?;
    let jpeg = tokio::task::spawn_blocking(move || {
        let f = &preview.frames[index];
        let overlay =
            vrgps_segment::Overlay { q1: f.q1, q2: f.q2, p: f.p, outlines: f.outlines.clone() };
        vrgps_segment::preview_jpeg(&f.colour, &camera, &overlay, width)
    })
    .await
    .map_err(|e| ApiError::internal(format!("preview task: {e}")))?
    .map_err(|e| ApiError::unprocessable(format!("frame {index}: {e}")))?;
    Ok(jpeg_response(jpeg))
}

#[utoipa::path(get, path = "/api/v1/episodes/{id}/thumbnails.jpg", tag = "episodes", params(("id" = String, Path, description = "episode id: 1 to 64 of A-Z a-z 0-9 _ -", pattern = "^[A-Za-z0-9_-]{1,64}$"), ImageQuery), security(("token" = [])), responses((status = 200, description = "evenly spaced frames side by side", content_type = "image/jpeg"), (status = 404, description = "no such episode", body = crate::http::ErrorBody), (status = 422, description = "the frames cannot be drawn", body = crate::http::ErrorBody), (status = 400, description = "bad input", body = crate::http::ErrorBody), (status = 401, description = "no or unknown token", body = crate::http::ErrorBody)))]
async fn thumbnails(
    State(state): State<SharedReview>,
    _caller: Caller,
    UrlPath(id): UrlPath<String>,
    query: Result<Query<ImageQuery>, axum::extract::rejection::QueryRejection>,
) -> Result<Response, ApiError> {
    check_id(&id)?;
    let Query(q) = query.map_err(|e| ApiError::bad_request(e.body_text()))?;
    let (count, width) = (q.count.unwrap_or(12), q.width.unwrap_or(160));
    if !(1..=48).contains(&count) || !(16..=640).contains(&width) {
        return Err(ApiError::bad_request("count is 1 to 48 and width 16 to 640"));
    }
    let preview = state.preview(id.clone()).await?;
    if preview.frames.is_empty() {
        return Err(ApiError::not_found(format!("episode {id} has no frames")));
    }
    let jpeg = tokio::task::spawn_blocking(move || {
        let n = preview.frames.len();
        let picks: Vec<&vrgps_protocol::ColourImage> =
            (0..count.min(n)).map(|k| &preview.frames[k * n / count.min(n)].colour).collect();
        vrgps_segment::strip_jpeg(&picks, width)
    })
    .await
    .map_err(|e| ApiError::internal(format!("thumbnail task: {e}")))?
    .map_err(|e| ApiError::unprocessable(e.to_string()))?;
    Ok(jpeg_response(jpeg))
}

/// Query of `GET /api/v1/audit`.
#[derive(Debug, Clone, Default, Deserialize, IntoParams)]
#[serde(default, deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct AuditQuery {
    /// Only this episode's entries.
    #[param(pattern = "^[A-Za-z0-9_-]{1,64}$")]
    episode: Option<String>,
    /// Entries after this sequence number.
    #[param(minimum = 0)]
    after: i64,
    /// At most this many (1–1000, 200).
    #[param(minimum = 1, maximum = 1000)]
    limit: Option<usize>,
}

#[utoipa::path(get, path = "/api/v1/audit", tag = "audit", params(AuditQuery), security(("token" = [])), responses((status = 200, description = "entries, oldest first", body = Vec<vrgps_storage::AuditEntry>), (status = 400, description = "bad input", body = crate::http::ErrorBody), (status = 401, description = "no or unknown token", body = crate::http::ErrorBody)))]
async fn audit(
    State(state): State<SharedReview>,
    _caller: Caller,
    query: Result<Query<AuditQuery>, axum::extract::rejection::QueryRejection>,
) -> Result<Json<Vec<vrgps_storage::AuditEntry>>, ApiError> {
    let Query(q) = query.map_err(|e| ApiError::bad_request(e.body_text()))?;
    if let Some(id) = &q.episode {
        check_id(id)?;
    }
    let limit = q.limit.unwrap_or(200);
    if !(1..=1000).contains(&limit) {
        return Err(ApiError::bad_request("limit is 1 to 1000"));
    }
    state.with_catalog(move |c| Ok(Json(c.audit(q.episode.as_deref(), q.after, limit)?))).await
}

#[utoipa::path(get, path = "/api/v1/stats", tag = "audit", security(("token" = [])), responses((status = 200, description = "counts", body = vrgps_storage::ReviewStats), (status = 400, description = "bad input", body = crate::http::ErrorBody), (status = 401, description = "no or unknown token", body = crate::http::ErrorBody)))]
async fn stats(
    State(state): State<SharedReview>,
    _caller: Caller,
) -> Result<Json<vrgps_storage::ReviewStats>, ApiError> {
    state.with_catalog(|c| Ok(Json(c.review_stats()?))).await
}

#[utoipa::path(get, path = "/api/v1/users", tag = "users", security(("token" = [])), responses((status = 200, description = "every user (no token hashes)", body = Vec<vrgps_storage::User>), (status = 403, description = "needs an admin", body = crate::http::ErrorBody), (status = 400, description = "bad input", body = crate::http::ErrorBody), (status = 401, description = "no or unknown token", body = crate::http::ErrorBody)))]
async fn users(
    State(state): State<SharedReview>,
    caller: Caller,
) -> Result<Json<Vec<User>>, ApiError> {
    caller.require(Role::Admin)?;
    state.with_catalog(|c| Ok(Json(c.users()?))).await
}

/// Body of `POST /api/v1/users`.
#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct NewUser {
    /// Name: 1 to 64 of A-Z a-z 0-9 _ -.
    #[schema(pattern = "^[A-Za-z0-9_-]{1,64}$", min_length = 1, max_length = 64)]
    pub name: String,
    /// Role.
    pub role: Role,
    /// Days the token works (1–3650; 180 by default).
    #[serde(default)]
    #[schema(minimum = 1, maximum = 3650)]
    pub valid_days: Option<u32>,
}

/// Body of `POST /api/v1/users/{name}/token`.
#[derive(Debug, Clone, Default, Deserialize, ToSchema)]
#[serde(default, deny_unknown_fields)]
pub struct Rekey {
    /// A new role (the current one if absent).
    pub role: Option<Role>,
    /// Days the new token works (1–3650; 180 by default).
    #[schema(minimum = 1, maximum = 3650)]
    pub valid_days: Option<u32>,
}

/// A new token, shown once.
#[derive(Serialize, ToSchema)]
struct NewToken {
    /// `<name>.<secret>`.
    token: String,
}

/// Forgets the verified tokens of `name` (they are re-checked against the catalog anyway;
/// this only frees the memory).
fn forget(state: &Review, name: &str) {
    if let Ok(mut cache) = state.verified.lock() {
        cache.retain(|_, (n, _)| n != name);
    }
}

#[utoipa::path(post, path = "/api/v1/users", tag = "users", request_body = NewUser, security(("token" = [])), responses((status = 201, description = "the new token, shown once", body = NewToken), (status = 403, description = "needs an admin", body = crate::http::ErrorBody), (status = 409, description = "the name exists: re-key with POST /api/v1/users/{name}/token", body = crate::http::ErrorBody), (status = 415, description = "not JSON", body = crate::http::ErrorBody), (status = 422, description = "a bad name, role or validity", body = crate::http::ErrorBody), (status = 400, description = "bad input", body = crate::http::ErrorBody), (status = 401, description = "no or unknown token", body = crate::http::ErrorBody)))]
async fn create_user(
    State(state): State<SharedReview>,
    caller: Caller,
    body: Result<Json<NewUser>, axum::extract::rejection::JsonRejection>,
) -> Result<Response, ApiError> {
    caller.require(Role::Admin)?;
    let Json(body) = body.map_err(json_rejection)?;
    let days = body.valid_days.unwrap_or(DEFAULT_TOKEN_DAYS);
    let token = state
        .with_catalog(move |c| add_user_for(c, &body.name, body.role, days, &caller.name))
        .await?;
    Ok((StatusCode::CREATED, Json(NewToken { token })).into_response())
}

#[utoipa::path(post, path = "/api/v1/users/{name}/token", tag = "users", params(("name" = String, Path, description = "user name", pattern = "^[A-Za-z0-9_-]{1,64}$")), request_body = Rekey, security(("token" = [])), responses((status = 201, description = "the new token, shown once; the old one no longer works", body = NewToken), (status = 403, description = "needs an admin", body = crate::http::ErrorBody), (status = 404, description = "no such user", body = crate::http::ErrorBody), (status = 415, description = "not JSON", body = crate::http::ErrorBody), (status = 422, description = "a bad role or validity", body = crate::http::ErrorBody), (status = 400, description = "bad input", body = crate::http::ErrorBody), (status = 401, description = "no or unknown token", body = crate::http::ErrorBody)))]
async fn rekey(
    State(state): State<SharedReview>,
    caller: Caller,
    UrlPath(name): UrlPath<String>,
    body: Result<Json<Rekey>, axum::extract::rejection::JsonRejection>,
) -> Result<Response, ApiError> {
    caller.require(Role::Admin)?;
    check_name(&name)?;
    let Json(body) = body.map_err(json_rejection)?;
    let days = body.valid_days.unwrap_or(DEFAULT_TOKEN_DAYS);
    let who = name.clone();
    let token =
        state.with_catalog(move |c| rekey_user(c, &who, body.role, days, &caller.name)).await?;
    forget(&state, &name);
    Ok((StatusCode::CREATED, Json(NewToken { token })).into_response())
}

#[utoipa::path(delete, path = "/api/v1/users/{name}", tag = "users", params(("name" = String, Path, description = "user name", pattern = "^[A-Za-z0-9_-]{1,64}$")), security(("token" = [])), responses((status = 204, description = "removed; their token no longer works"), (status = 403, description = "needs an admin", body = crate::http::ErrorBody), (status = 404, description = "no such user", body = crate::http::ErrorBody), (status = 400, description = "bad input", body = crate::http::ErrorBody), (status = 401, description = "no or unknown token", body = crate::http::ErrorBody)))]
async fn delete_user(
    State(state): State<SharedReview>,
    caller: Caller,
    UrlPath(name): UrlPath<String>,
) -> Result<StatusCode, ApiError> {
    caller.require(Role::Admin)?;
    check_name(&name)?;
    let who = name.clone();
    state.with_catalog(move |c| remove_user(c, &who, &caller.name)).await?;
    forget(&state, &name);
    Ok(StatusCode::NO_CONTENT)
}

fn check_name(name: &str) -> Result<(), ApiError> {
    if valid_name(name) {
        Ok(())
    } else {
        Err(ApiError::bad_request("a user name is 1 to 64 of A-Z a-z 0-9 _ -"))
    }
}

fn json_rejection(e: axum::extract::rejection::JsonRejection) -> ApiError {
    use axum::extract::rejection::JsonRejection::*;
    if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
        return ApiError::too_large(format!("a body is at most {MAX_BODY_BYTES} bytes"));
    }
    match e {
        JsonDataError(e) => ApiError::unprocessable(e.body_text()),
        MissingJsonContentType(e) => ApiError::unsupported(e.body_text()),
        e => ApiError::bad_request(e.body_text()),
    }
}

/// The OpenAPI document of the review API, generated from the handlers and types above.
#[derive(OpenApi)]
#[openapi(
    info(title = "vrgps review API", description = "Find, inspect, accept and reject takes."),
    paths(list, detail, review, add_range, bulk_review, frame_states, frame_preview, thumbnails, audit, stats, users, create_user, rekey, delete_user),
    components(schemas(crate::http::ErrorBody, crate::http::ErrorDetail, EpisodeSort, FrameStates, FrameState)),
    modifiers(&BearerToken)
)]
pub struct ApiDoc;

struct BearerToken;

impl utoipa::Modify for BearerToken {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};
        let scheme = HttpBuilder::new()
            .scheme(HttpAuthScheme::Bearer)
            .description(Some("`<name>.<secret>`, from `vrgps user add`"))
            .build();
        openapi
            .components
            .get_or_insert_with(Default::default)
            .add_security_scheme("token", SecurityScheme::Http(scheme));
    }
}

async fn openapi() -> Json<utoipa::openapi::OpenApi> {
    Json(ApiDoc::openapi())
}
