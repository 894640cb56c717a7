//! Prometheus metrics of intake and pipeline, rendered in the OpenMetrics text format.

use prometheus_client::encoding::{EncodeLabelSet, EncodeLabelValue};
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::{Histogram, exponential_buckets};
use prometheus_client::registry::Registry;

/// How a message reached the server.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, EncodeLabelValue)]
pub enum Transport {
    /// A zenoh sample.
    Zenoh,
    /// A headset WebSocket message.
    Websocket,
}

/// Labels of a received message.
#[derive(Debug, Clone, PartialEq, Eq, Hash, EncodeLabelSet)]
pub struct MessageLabels {
    /// Rig id, `_unknown` for rigs not in the config, `_invalid` for unparsable keys.
    pub rig: String,
    /// Message type name, `unknown` when the header could not be read.
    pub kind: String,
    /// Transport.
    pub transport: Transport,
}

/// Labels of a rejected message.
#[derive(Debug, Clone, PartialEq, Eq, Hash, EncodeLabelSet)]
pub struct RejectLabels {
    /// Rig id as in [`MessageLabels`].
    pub rig: String,
    /// Message type name as in [`MessageLabels`].
    pub kind: String,
    /// Transport.
    pub transport: Transport,
    /// The reject code's name.
    pub reason: String,
}

/// A reason label alone.
#[derive(Debug, Clone, PartialEq, Eq, Hash, EncodeLabelSet)]
pub struct ReasonLabels {
    /// The reject code's name.
    pub reason: String,
}

/// A rig label alone.
#[derive(Debug, Clone, PartialEq, Eq, Hash, EncodeLabelSet)]
pub struct RigLabels {
    /// Rig id.
    pub rig: String,
}

/// A rig and stream source.
#[derive(Debug, Clone, PartialEq, Eq, Hash, EncodeLabelSet)]
pub struct RigSourceLabels {
    /// Rig id.
    pub rig: String,
    /// `headset` or `camera`.
    pub source: String,
}

fn lag_histogram() -> Histogram {
    // 0.5 ms to about 1 s.
    Histogram::new(exponential_buckets(0.0005, 2.0, 12))
}

/// Every metric the server exports.
pub struct Metrics {
    registry: Registry,
    /// `vrgps_messages_received_total`.
    pub received: Family<MessageLabels, Counter>,
    /// `vrgps_bytes_received_total`.
    pub received_bytes: Family<MessageLabels, Counter>,
    /// `vrgps_messages_rejected_total`.
    pub rejected: Family<RejectLabels, Counter>,
    /// `vrgps_bytes_rejected_total`.
    pub rejected_bytes: Family<MessageLabels, Counter>,
    /// `vrgps_decode_errors_total`.
    pub decode_errors: Family<ReasonLabels, Counter>,
    /// `vrgps_camera_lag_seconds`: arrival minus the frame's mid-exposure time (host clock).
    pub camera_lag: Family<RigLabels, Histogram, fn() -> Histogram>,
    /// `vrgps_pipeline_delivered_total`: messages handed to the pipeline's consumer.
    pub delivered: Family<MessageLabels, Counter>,
    /// `vrgps_pipeline_queue_depth`: messages waiting between intake and pipeline.
    pub queue_depth: Gauge,
    /// `vrgps_rig_connected`: 1 while the source has been heard from within its timeout.
    pub connected: Family<RigSourceLabels, Gauge>,
    /// `vrgps_rig_last_seen_age_seconds`: seconds since the source was last heard from.
    pub last_seen_age: Family<RigSourceLabels, Gauge<f64, std::sync::atomic::AtomicU64>>,
    /// `vrgps_websocket_connections`: open headset WebSockets.
    pub websocket_connections: Family<RigLabels, Gauge>,
    /// `vrgps_auth_failures_total`: wrong, unknown or missing tokens, by surface.
    pub auth_failures: Family<SurfaceLabels, Counter>,
    /// `vrgps_uploads_total`: episodes uploaded to the store and verified.
    pub uploads: Counter,
    /// `vrgps_upload_failures_total`: upload attempts that failed (each tried again).
    pub upload_failures: Counter,
    /// `vrgps_upload_bytes_total`: bytes of parts the store confirmed.
    pub upload_bytes: Counter,
    /// `vrgps_upload_pending_episodes`: this server's finished episodes not uploaded yet.
    pub upload_pending: Gauge,
    /// `vrgps_uploaded_episodes`: this server's episodes whose upload is confirmed.
    pub uploaded: Gauge,
    /// `vrgps_upload_seconds`: an episode's upload, its verification included.
    pub upload_seconds: Histogram,
    /// The labeller's backlog, for `vrgps_labelling_queue_episodes` and
    /// `vrgps_labelling_behind_seconds` (read when `/metrics` is) and
    /// `vrgps_labelling_delay_seconds` (a take's hand-over to its labels).
    pub labelling: std::sync::Arc<crate::labelling::LabelBacklog>,
    labelling_queue: Gauge,
    labelling_behind: Gauge<f64, std::sync::atomic::AtomicU64>,
}

impl vrgps_store::UploadObserver for Metrics {
    fn uploaded(&self, _bytes: u64, seconds: f64) {
        self.uploads.inc();
        self.upload_seconds.observe(seconds);
    }
    fn part(&self, bytes: u64) {
        self.upload_bytes.inc_by(bytes);
    }
    fn failed(&self) {
        self.upload_failures.inc();
    }
    fn queue(&self, pending: u64, uploaded: u64) {
        self.upload_pending.set(i64::try_from(pending).unwrap_or(i64::MAX));
        self.uploaded.set(i64::try_from(uploaded).unwrap_or(i64::MAX));
    }
}

/// Where an authentication failed: `api` (the review API), `websocket` (a headset's rig
/// token), `metrics` (`/metrics` and `/api/v1/rigs`).
#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct SurfaceLabels {
    /// The surface.
    pub surface: String,
}

impl Default for Metrics {
    fn default() -> Self {
        Self::new()
    }
}

impl Metrics {
    /// Creates and registers every metric.
    pub fn new() -> Self {
        let mut registry = Registry::with_prefix("vrgps");
        // 0.5 s to about 17 min.
        let delays = Histogram::new(exponential_buckets(0.5, 2.0, 12));
        let m = Metrics {
            received: Family::default(),
            received_bytes: Family::default(),
            rejected: Family::default(),
            rejected_bytes: Family::default(),
            decode_errors: Family::default(),
            camera_lag: Family::new_with_constructor(lag_histogram),
            delivered: Family::default(),
            queue_depth: Gauge::default(),
            connected: Family::default(),
            last_seen_age: Family::default(),
            websocket_connections: Family::default(),
            auth_failures: Family::default(),
            uploads: Counter::default(),
            upload_failures: Counter::default(),
            upload_bytes: Counter::default(),
            upload_pending: Gauge::default(),
            uploaded: Gauge::default(),
            // 0.1 s to about 7 min.
            upload_seconds: Histogram::new(exponential_buckets(0.1, 2.0, 12)),
            labelling: std::sync::Arc::new(crate::labelling::LabelBacklog::new(delays.clone())),
            labelling_queue: Gauge::default(),
            labelling_behind: Gauge::default(),
            registry: Registry::default(),
        };
        registry.register("messages_received", "Messages accepted by intake", m.received.clone());
        registry.register(
            "bytes_received",
            "Frame bytes accepted by intake",
            m.received_bytes.clone(),
        );
        registry.register("messages_rejected", "Messages rejected, by reason", m.rejected.clone());
        registry.register("bytes_rejected", "Frame bytes rejected", m.rejected_bytes.clone());
        registry.register(
            "decode_errors",
            "Frames that failed to decode, by reason",
            m.decode_errors.clone(),
        );
        registry.register(
            "camera_lag_seconds",
            "Arrival time minus mid-exposure time of RGB-D frames (host clock)",
            m.camera_lag.clone(),
        );
        registry.register(
            "pipeline_delivered",
            "Messages handed to the pipeline",
            m.delivered.clone(),
        );
        registry.register(
            "pipeline_queue_depth",
            "Messages queued between intake and pipeline",
            m.queue_depth.clone(),
        );
        registry.register(
            "rig_connected",
            "1 while a rig's source is heard from within its timeout",
            m.connected.clone(),
        );
        registry.register(
            "rig_last_seen_age_seconds",
            "Seconds since a rig's source was last heard from",
            m.last_seen_age.clone(),
        );
        registry.register(
            "websocket_connections",
            "Open headset WebSockets",
            m.websocket_connections.clone(),
        );
        registry.register(
            "auth_failures",
            "Failed authentications (a wrong, unknown or missing token), by surface",
            m.auth_failures.clone(),
        );
        registry.register(
            "uploads",
            "Episodes uploaded to the store and verified",
            m.uploads.clone(),
        );
        registry.register(
            "upload_failures",
            "Upload attempts that failed (each is tried again)",
            m.upload_failures.clone(),
        );
        registry.register(
            "upload_bytes",
            "Bytes of upload parts the store confirmed",
            m.upload_bytes.clone(),
        );
        registry.register(
            "upload_pending_episodes",
            "This server's finished episodes not uploaded yet",
            m.upload_pending.clone(),
        );
        registry.register(
            "uploaded_episodes",
            "This server's episodes whose upload is confirmed",
            m.uploaded.clone(),
        );
        registry.register(
            "upload_seconds",
            "An episode's upload, its verification included",
            m.upload_seconds.clone(),
        );
        registry.register(
            "labelling_queue_episodes",
            "Finished takes waiting for the labeller or being labelled",
            m.labelling_queue.clone(),
        );
        registry.register(
            "labelling_behind_seconds",
            "How long the longest-waiting of them has waited (0: labelling is up to date)",
            m.labelling_behind.clone(),
        );
        registry.register(
            "labelling_delay_seconds",
            "From a take's hand-over to the labeller to its labels in the catalog",
            delays,
        );
        Metrics { registry, ..m }
    }

    /// The OpenMetrics text of every metric.
    pub fn render(&self) -> String {
        let (queue, behind) = self.labelling.state();
        self.labelling_queue.set(i64::try_from(queue).unwrap_or(i64::MAX));
        self.labelling_behind.set(behind.as_secs_f64());
        let mut out = String::new();
        // Writing into a String cannot fail.
        let _ = prometheus_client::encoding::text::encode(&mut out, &self.registry);
        out
    }
}
