//! The vrgps server: configuration, intake over zenoh and the headset WebSocket, metrics,
//! the HTTP surface, and a graceful stop.
//!
//! Data flows one way: transport edges ([`zenoh_edge`], [`ws`]) → [`ingest`] (decode, check,
//! count) → a bounded channel → [`pipeline`]. [`Server::bind`] opens everything,
//! [`Server::run`] serves until the shutdown future resolves, then closes intake, drains the
//! pipeline and returns.

pub mod config;
pub mod http;
pub mod ingest;
pub mod labelling;
pub mod metrics;
mod outbox;
mod pipeline;
mod recorder;
pub mod review;
pub mod rigs;
pub mod tls;
mod ws;
pub mod zenoh_edge;

use std::future::Future;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use tokio::net::TcpListener;
use tokio::sync::mpsc;
use tokio::task::JoinSet;
use tokio_util::sync::CancellationToken;

pub use config::{Config, Overrides};
pub use http::app;
pub use ingest::{Ingest, Ingested};
pub use metrics::Metrics;

/// Server errors.
#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    /// The configuration is invalid.
    #[error("configuration: {0}")]
    Config(String),
    /// Zenoh failed.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// The HTTP address could not be bound.
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        /// The address.
        addr: SocketAddr,
        /// Why.
        source: std::io::Error,
    },
    /// The data directory could not be created.
    #[error("data directory {path}: {source}")]
    DataDir {
        /// The directory.
        path: std::path::PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The metrics token file (`[http] metrics_token_file`) could not be read.
    #[error("metrics token file {path}: {source}")]
    MetricsToken {
        /// The file.
        path: std::path::PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// `[http.tls]` could not be loaded.
    #[error("[http.tls]: {0}")]
    Tls(String),
    /// Serving HTTP failed.
    #[error("http: {0}")]
    Http(std::io::Error),
    /// The catalog or episode storage could not be opened.
    #[error(transparent)]
    Storage(#[from] vrgps_storage::StorageError),
    /// The episode store (`[store]`) cannot be used.
    #[error(transparent)]
    Store(#[from] vrgps_store::StoreError),
}

/// What every handler shares.
#[derive(Clone)]
pub struct AppState {
    /// The configuration in force.
    pub config: Arc<Config>,
    /// Intake, with its metrics and rig registry.
    pub ingest: Arc<Ingest>,
    /// The server's zenoh session.
    pub zenoh: zenoh::Session,
    /// Intake → pipeline.
    pub pipeline: mpsc::Sender<Ingested>,
    /// Server → headset messages, by rig.
    pub outbox: Arc<outbox::HeadsetOutbox>,
    /// Cancelled when the server stops.
    pub shutdown: CancellationToken,
    /// The review API's catalog connection and token cache.
    pub review: Arc<review::Review>,
    /// The token a scraper presents for `/metrics` and `/api/v1/rigs` beyond loopback
    /// (`[http] metrics_token_file`).
    pub metrics_token: Option<String>,
    /// HTTPS, when `[http.tls]` asks for it.
    pub http_tls: Option<tls::HttpTls>,
    /// The lab's episode store, when `[store]` names one.
    pub store: Option<vrgps_store::EpisodeStore>,
}

/// A bound, not yet serving server.
pub struct Server {
    state: AppState,
    listener: TcpListener,
    pipeline_rx: mpsc::Receiver<Ingested>,
    recorder: recorder::Recorder,
    writer: std::thread::JoinHandle<()>,
    /// The uploader's catalog connection, when this server uploads.
    upload_catalog: Option<vrgps_storage::Catalog>,
}

impl Server {
    /// Creates the data directory, opens the zenoh session and binds the HTTP address.
    pub async fn bind(config: Config) -> Result<Server, ServerError> {
        std::fs::create_dir_all(&config.data_dir)
            .map_err(|source| ServerError::DataDir { path: config.data_dir.clone(), source })?;
        // Torn episodes are recovered before anything new arrives. The catalog's work here
        // runs off the async threads (a PostgreSQL catalog's client blocks).
        let outbox = Arc::new(outbox::HeadsetOutbox::default());
        let location = config.catalog_location()?;
        tracing::info!(role = config.role.name(), "catalog: {}", location.describe());
        // A store that cannot be used is one clear error now, not a failure per upload.
        let store = vrgps_store::EpisodeStore::open(&config.store)?;
        if let Some(store) = &store {
            let probe = format!("{}-{}", config.role.name(), std::process::id());
            store.check(&probe).await?;
            tracing::info!("episode store: {}", store.url());
        }
        let runtime = tokio::runtime::Handle::current();
        let metrics = Arc::new(Metrics::new());
        let (recorder, writer, review, upload_catalog) = {
            let config = config.clone();
            let outbox = outbox.clone();
            let store = store.clone();
            let backlog = Arc::clone(&metrics.labelling);
            tokio::task::spawn_blocking(move || -> Result<_, ServerError> {
                let review = review::Review::connect(&location, &config.data_dir)?
                    .with_store(store.clone(), runtime);
                check_audit(&review);
                let (recorder, writer) =
                    recorder::Recorder::start(&config, &location, outbox, backlog)?;
                let upload_catalog = match (&store, config.role.records()) {
                    (Some(_), true) => Some(vrgps_storage::Catalog::connect(&location)?),
                    _ => None,
                };
                Ok((recorder, writer, review, upload_catalog))
            })
            .await
            .map_err(|e| ServerError::Config(format!("start-up task: {e}")))??
        };
        // With [zenoh.tls], zenoh itself enforces which rig may put and query what.
        let zenoh = vrgps_transport::open_with_access(&config.zenoh, &config.zenoh_access())
            .await
            .map_err(|e| ServerError::Zenoh(e.to_string()))?;
        let listener = TcpListener::bind(config.http.listen)
            .await
            .map_err(|source| ServerError::Bind { addr: config.http.listen, source })?;
        let http_tls = tls::load(&config.http, &config.data_dir)?;
        let metrics_token = match &config.http.metrics_token_file {
            Some(path) => Some(
                std::fs::read_to_string(path)
                    .map_err(|source| ServerError::MetricsToken { path: path.clone(), source })?
                    .trim()
                    .to_owned(),
            ),
            None => None,
        };
        let rigs = Arc::new(rigs::RigRegistry::new(&config));
        let (pipeline, pipeline_rx) = mpsc::channel(config.ingest.pipeline_capacity);
        let state = AppState {
            config: Arc::new(config),
            ingest: Arc::new(Ingest::new(metrics, rigs)),
            zenoh,
            pipeline,
            outbox,
            shutdown: CancellationToken::new(),
            review: Arc::new(review),
            metrics_token,
            http_tls,
            store,
        };
        if let Some(t) = &state.http_tls {
            tracing::info!("https certificate SHA-256 fingerprint {}", t.fingerprint);
        }
        state.review.count_failures_in(state.ingest.metrics().auth_failures.clone());
        Ok(Server { state, listener, pipeline_rx, recorder, writer, upload_catalog })
    }

    /// The bound HTTP address (useful with port 0).
    pub fn http_addr(&self) -> SocketAddr {
        self.listener.local_addr().unwrap_or(self.state.config.http.listen)
    }

    /// The shared state, for tests and benchmarks that drive intake directly.
    pub fn state(&self) -> &AppState {
        &self.state
    }

    /// Serves until `shutdown` resolves, then stops intake, drains the pipeline and closes
    /// the zenoh session.
    pub async fn run(
        self,
        shutdown: impl Future<Output = ()> + Send + 'static,
    ) -> Result<(), ServerError> {
        let Server { state, listener, pipeline_rx, recorder, writer, upload_catalog } = self;
        let cancel = state.shutdown.clone();
        if let (Some(store), Some(catalog)) = (state.store.clone(), upload_catalog) {
            let uploader = vrgps_store::Uploader {
                store,
                catalog: Arc::new(std::sync::Mutex::new(catalog)),
                data_dir: state.config.data_dir.clone(),
                rigs: state.config.rigs.keys().cloned().collect(),
                labelled_only: state.config.labels.enabled,
                observer: state.ingest.metrics().clone(),
                poll: Duration::from_secs(1),
            };
            tokio::spawn(uploader.run(cancel.clone().cancelled_owned()));
        }
        let queue = state.config.ingest.zenoh_queue;
        let mut intake = JoinSet::new();
        for key in vrgps_transport::ingest_wildcards() {
            intake.spawn(zenoh_edge::run_subscriber(
                state.zenoh.clone(),
                key,
                state.ingest.clone(),
                state.pipeline.clone(),
                cancel.clone(),
            ));
        }
        intake.spawn(zenoh_edge::run_clock_queryable(
            state.zenoh.clone(),
            queue,
            state.ingest.clone(),
            cancel.clone(),
        ));
        intake.spawn(zenoh_edge::run_outbox_publisher(
            state.zenoh.clone(),
            state.outbox.subscribe_all(),
            cancel.clone(),
        ));
        intake.spawn(watchdog(state.ingest.clone(), cancel.clone()));
        let pipeline =
            tokio::spawn(pipeline::run(pipeline_rx, state.ingest.metrics().clone(), recorder));

        let http_cancel = cancel.clone();
        tokio::spawn(async move {
            shutdown.await;
            tracing::info!("shutting down: closing intake, draining the pipeline");
            http_cancel.cancel();
        });
        let router = app(state.clone());
        // The peer's address reaches the handlers: failed token checks are limited per
        // client.
        let served = match state.http_tls.clone() {
            Some(tls) => {
                let handle = axum_server::Handle::new();
                let stopping = handle.clone();
                let stop = cancel.clone();
                tokio::spawn(async move {
                    stop.cancelled().await;
                    stopping.graceful_shutdown(Some(std::time::Duration::from_secs(5)));
                });
                let std_listener = listener.into_std().map_err(ServerError::Http)?;
                // No Nagle delay: clock pongs and acks are small and their latency is the
                // clock fit's uncertainty (TCP_NODELAY under the TLS layer).
                let acceptor = axum_server::tls_rustls::RustlsAcceptor::new(tls.config)
                    .acceptor(axum_server::accept::NoDelayAcceptor::new());
                axum_server::from_tcp(std_listener)
                    .map_err(ServerError::Http)?
                    .acceptor(acceptor)
                    .handle(handle)
                    .serve(router.into_make_service_with_connect_info::<SocketAddr>())
                    .await
                    .map_err(ServerError::Http)
            }
            None => {
                // No Nagle delay: clock pongs and acks are small and their latency is the
                // clock fit's uncertainty.
                let listener = axum::serve::ListenerExt::tap_io(listener, |tcp| {
                    if let Err(e) = tcp.set_nodelay(true) {
                        tracing::debug!("TCP_NODELAY: {e}");
                    }
                });
                axum::serve(listener, router.into_make_service_with_connect_info::<SocketAddr>())
                    .with_graceful_shutdown(cancel.clone().cancelled_owned())
                    .await
                    .map_err(ServerError::Http)
            }
        };
        cancel.cancel();
        let mut first_error = served.err();
        while let Some(joined) = intake.join_next().await {
            match joined {
                Ok(Err(e)) => {
                    tracing::error!("intake task failed: {e}");
                    first_error.get_or_insert(e);
                }
                Err(e) => tracing::error!("intake task panicked: {e}"),
                Ok(Ok(())) => {}
            }
        }
        // Every sender is dropped once `state` goes: the pipeline then ends after draining.
        let zenoh = state.zenoh.clone();
        drop(state);
        if let Err(e) = pipeline.await {
            tracing::error!("pipeline task panicked: {e}");
        }
        // The pipeline's end dropped the recorder: the writer finishes open episodes.
        if tokio::task::spawn_blocking(move || writer.join()).await.is_err() {
            tracing::error!("episode writer panicked");
        }
        if let Err(e) = zenoh.close().await {
            tracing::warn!("closing zenoh: {e}");
        }
        tracing::info!("stopped");
        first_error.map_or(Ok(()), Err)
    }
}

/// Marks silent streams as gone every 250 ms.
async fn watchdog(ingest: Arc<Ingest>, cancel: CancellationToken) -> Result<(), ServerError> {
    let mut interval = tokio::time::interval(Duration::from_millis(250));
    loop {
        tokio::select! {
            () = cancel.cancelled() => return Ok(()),
            _ = interval.tick() => {
                for t in ingest.rigs().tick(ingest::host_now_ns(), ingest.metrics()) {
                    ingest::log_transition(&t);
                }
            }
        }
    }
}

/// Checks the audit log's chain and the review states against it, at start-up: a break is
/// logged row by row (the server still starts; `vrgps audit verify` says the same).
fn check_audit(review: &review::Review) {
    match review.verify_audit() {
        Ok(report) if report.ok() => tracing::info!(
            "audit log: {} rows, chain intact, head {}:{}",
            report.rows,
            report.head.seq,
            report.head.hash
        ),
        Ok(report) => {
            for p in &report.problems {
                tracing::error!("audit log tampered with: {}", p.what);
            }
            tracing::error!(
                "audit log: {} problems in {} rows (vrgps audit verify)",
                report.problems.len(),
                report.rows
            );
        }
        Err(e) => tracing::error!("audit log: cannot check it: {}", e.message()),
    }
}

/// Binds and serves until `shutdown` resolves.
pub async fn run(
    config: Config,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), ServerError> {
    let server = Server::bind(config).await?;
    tracing::info!("http listening on {}", server.http_addr());
    server.run(shutdown).await
}
