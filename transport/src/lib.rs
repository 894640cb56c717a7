//! Zenoh key expressions and session settings for vrgps rigs.
//!
//! Every stream of a rig lives under `vrgps/rig/<rig>/...`: the headset publishes on
//! `headset/<message>`, the camera node on `camera/<message>`, the server answers on
//! `server/<message>`, and clock sync is a queryable at `vrgps/rig/<rig>/clock`. The payload
//! of every sample is one protocol frame (`vrgps-protocol`).
//!
//! Sessions are loopback-only unless the settings explicitly allow remote endpoints, every
//! endpoint off loopback is mutual TLS, and multicast scouting is off unless explicitly
//! turned on. A server with TLS runs zenoh's own access control ([`AccessControl`]): a rig's
//! certificate may put only on its own rig's headset and camera keys.

mod access;
mod error;
mod keys;
mod session;

pub use access::{AccessControl, RigIdentity};
pub use error::TransportError;
pub use keys::{
    Source, StreamKey, clock_key, clock_wildcard, ingest_wildcards, stream_key, validate_rig_id,
};
pub use session::{ZenohMode, ZenohSettings, ZenohTls, matched_publisher, open, open_with_access};

/// The host clock of every `host_ns` field: wall-clock nanoseconds since the Unix epoch
/// (the time base of librealsense's global time and Python's `time.time_ns()`).
pub fn host_now_ns() -> i64 {
    let now =
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
    i64::try_from(now.as_nanos()).unwrap_or(i64::MAX)
}
