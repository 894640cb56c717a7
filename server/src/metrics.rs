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
        Metrics { registry, ..m }
    }

    /// The OpenMetrics text of every metric.
    pub fn render(&self) -> String {
        let mut out = String::new();
        // Writing into a String cannot fail.
        let _ = prometheus_client::encoding::text::encode(&mut out, &self.registry);
        out
    }
}
