//! Transport errors.

/// What went wrong in key parsing or session setup.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// A key expression is not of the form `vrgps/rig/<rig>/<source>/<message>`.
    #[error("key {key:?} is not a vrgps stream key: {problem}")]
    BadKey {
        /// The key.
        key: String,
        /// What is wrong with it.
        problem: &'static str,
    },
    /// A rig id has characters outside `[A-Za-z0-9_-]` or is empty or too long.
    #[error("rig id {rig:?} is invalid: use 1 to 64 of A-Z a-z 0-9 _ -")]
    BadRigId {
        /// The id.
        rig: String,
    },
    /// An endpoint would reach beyond this machine and the settings do not allow it.
    #[error("endpoint {endpoint:?} is not on loopback; set zenoh.allow_remote = true to use it")]
    RemoteEndpoint {
        /// The endpoint.
        endpoint: String,
    },
    /// No subscriber matched a publisher in time (is the server running and connected?).
    #[error("no subscriber for {key} (is the server running, and is this its zenoh endpoint?)")]
    NoSubscriber {
        /// The key published on.
        key: String,
    },
    /// An endpoint is not of the form `tcp/HOST:PORT` or `tls/HOST:PORT`.
    #[error("endpoint {endpoint:?} is not of the form tcp/HOST:PORT or tls/HOST:PORT")]
    BadEndpoint {
        /// The endpoint.
        endpoint: String,
    },
    /// An endpoint off loopback without TLS: the streams and the rig's identity would
    /// cross the network readable.
    #[error(
        "endpoint {endpoint:?} is not on loopback and not tls/: use tls/HOST:PORT with [zenoh.tls]"
    )]
    RemoteWithoutTls {
        /// The endpoint.
        endpoint: String,
    },
    /// A `tls/` endpoint with no `[zenoh.tls]` credentials.
    #[error(
        "endpoint {endpoint:?} is tls/ but [zenoh.tls] gives no certificate (see `vrgps credentials`)"
    )]
    TlsWithoutCredentials {
        /// The endpoint.
        endpoint: String,
    },
    /// A credential file named in `[zenoh.tls]` is not there.
    #[error("{}: no such file (make it with `vrgps credentials`)", path.display())]
    MissingCredential {
        /// The file.
        path: std::path::PathBuf,
    },
    /// Access control names peers by their certificates, so it needs `[zenoh.tls]`.
    #[error("zenoh access control needs [zenoh.tls]: peers are known by their certificates")]
    AccessWithoutTls,
    /// Zenoh refused the configuration or failed to open.
    #[error("zenoh: {0}")]
    Zenoh(String),
}
