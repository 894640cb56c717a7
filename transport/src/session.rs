//! Zenoh session settings: loopback-only and without multicast scouting unless configured.

use std::net::IpAddr;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::TransportError;
use crate::access::AccessControl;

/// The zenoh node role.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ZenohMode {
    /// Talks to other peers directly (the embedded default).
    Peer,
    /// Connects to a router.
    Client,
    /// Routes for others.
    Router,
}

impl ZenohMode {
    fn name(self) -> &'static str {
        match self {
            ZenohMode::Peer => "peer",
            ZenohMode::Client => "client",
            ZenohMode::Router => "router",
        }
    }
}

/// How to open a zenoh session (the `[zenoh]` table of the config).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ZenohSettings {
    /// Node role.
    pub mode: ZenohMode,
    /// Endpoints to listen on, `tcp/HOST:PORT`.
    pub listen: Vec<String>,
    /// Endpoints to connect to, `tcp/HOST:PORT`.
    pub connect: Vec<String>,
    /// Multicast scouting (discovery by UDP multicast on the LAN). Off by default.
    pub multicast_scouting: bool,
    /// Allow endpoints that are not on loopback. Off by default.
    pub allow_remote: bool,
    /// Mutual TLS for `tls/` endpoints (required for every endpoint off loopback): this
    /// node's certificate and key, and the lab's CA it checks the other end against.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tls: Option<ZenohTls>,
}

/// A node's TLS credentials (`[zenoh.tls]`), made by `vrgps credentials`: paths, never the
/// secrets themselves.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ZenohTls {
    /// The lab's CA certificate (PEM): the other end's certificate must be signed by it.
    pub ca: PathBuf,
    /// This node's certificate (PEM), signed by the CA.
    pub certificate: PathBuf,
    /// Its private key (PEM).
    pub key: PathBuf,
    /// Common names of other servers (a hub, the lab's tools) that may put, query and
    /// subscribe to anything on a server that enforces access control (`server/<name>`).
    #[serde(default)]
    pub trusted_servers: Vec<String>,
}

impl Default for ZenohSettings {
    fn default() -> Self {
        ZenohSettings {
            mode: ZenohMode::Peer,
            listen: vec!["tcp/127.0.0.1:7447".to_owned()],
            connect: Vec::new(),
            multicast_scouting: false,
            allow_remote: false,
            tls: None,
        }
    }
}

impl ZenohSettings {
    /// A loopback peer that listens on `listen_port` (0: listen nowhere) and connects to
    /// `connect_ports`; for tests, tools and the simulator.
    pub fn loopback(listen_port: u16, connect_ports: &[u16]) -> Self {
        ZenohSettings {
            mode: ZenohMode::Peer,
            listen: if listen_port == 0 {
                Vec::new()
            } else {
                vec![format!("tcp/127.0.0.1:{listen_port}")]
            },
            connect: connect_ports.iter().map(|p| format!("tcp/127.0.0.1:{p}")).collect(),
            multicast_scouting: false,
            allow_remote: false,
            tls: None,
        }
    }

    /// Checks every endpoint and builds the zenoh configuration.
    pub fn to_zenoh_config(&self) -> Result<zenoh::Config, TransportError> {
        for endpoint in self.listen.iter().chain(&self.connect) {
            check_endpoint(endpoint, self.allow_remote, self.tls.is_some())?;
        }
        let mut config = zenoh::Config::default();
        if let Some(tls) = &self.tls {
            for path in [&tls.ca, &tls.certificate, &tls.key] {
                if !path.is_file() {
                    return Err(TransportError::MissingCredential { path: path.clone() });
                }
            }
            let path = |p: &PathBuf| p.to_string_lossy().into_owned();
            let base = "transport/link/tls";
            set(&mut config, &format!("{base}/root_ca_certificate"), &path(&tls.ca))?;
            set(&mut config, &format!("{base}/listen_certificate"), &path(&tls.certificate))?;
            set(&mut config, &format!("{base}/listen_private_key"), &path(&tls.key))?;
            set(&mut config, &format!("{base}/connect_certificate"), &path(&tls.certificate))?;
            set(&mut config, &format!("{base}/connect_private_key"), &path(&tls.key))?;
            // Both ends show a certificate the lab's CA signed, and a rig checks that the
            // server's names its address.
            set(&mut config, &format!("{base}/enable_mtls"), &true)?;
            set(&mut config, &format!("{base}/verify_name_on_connect"), &true)?;
            set(&mut config, &format!("{base}/close_link_on_expiration"), &true)?;
        }
        set(&mut config, "mode", self.mode.name())?;
        set(&mut config, "listen/endpoints", &self.listen)?;
        set(&mut config, "connect/endpoints", &self.connect)?;
        set(&mut config, "scouting/multicast/enabled", &self.multicast_scouting)?;
        // Keep trying configured peers instead of failing at start-up when one is not up yet,
        // every second (zenoh backs off to 4 s by default): a camera is back within a second
        // of a restarted server, before the next take's pre-roll.
        set(&mut config, "connect/exit_on_failure", &false)?;
        let retry = serde_json::json!({
            "period_init_ms": 1000, "period_max_ms": 1000, "period_increase_factor": 1.0
        });
        set(&mut config, "connect/retry", &retry)?;
        // Bound the memory one incoming message can take (zenoh's default is 1 GiB): no
        // valid frame is larger than the protocol's limit.
        let max_message = vrgps_protocol::HEADER_LEN + vrgps_protocol::MAX_PAYLOAD_LEN + 64 * 1024;
        set(&mut config, "transport/link/rx/max_message_size", &max_message)?;
        Ok(config)
    }

    /// [`Self::to_zenoh_config`] with zenoh's access control on: every peer may do only
    /// what `access` allows its certificate's common name, and nothing without one. Needs
    /// TLS (the common name comes from the peer's certificate).
    pub fn to_zenoh_config_with_access(
        &self,
        access: &AccessControl,
    ) -> Result<zenoh::Config, TransportError> {
        if self.tls.is_none() {
            return Err(TransportError::AccessWithoutTls);
        }
        let mut config = self.to_zenoh_config()?;
        set(&mut config, "access_control", &access.to_json())?;
        Ok(config)
    }
}

fn set(
    config: &mut zenoh::Config,
    key: &str,
    value: &(impl Serialize + ?Sized),
) -> Result<(), TransportError> {
    let json = serde_json::to_string(value).map_err(|e| TransportError::Zenoh(e.to_string()))?;
    config.insert_json5(key, &json).map_err(|e| TransportError::Zenoh(format!("{key}: {e}")))
}

/// Checks that an endpoint is `tcp/HOST:PORT` or `tls/HOST:PORT` (`tls` only with
/// credentials), on loopback unless `allow_remote`, and `tls` wherever it is not on
/// loopback: nothing readable leaves the machine.
fn check_endpoint(endpoint: &str, allow_remote: bool, tls: bool) -> Result<(), TransportError> {
    let bad = || TransportError::BadEndpoint { endpoint: endpoint.to_owned() };
    let address = endpoint.split(['#', '?']).next().unwrap_or_default();
    let (secure, host_port) = match (address.strip_prefix("tcp/"), address.strip_prefix("tls/")) {
        (Some(rest), _) => (false, rest),
        (_, Some(rest)) => (true, rest),
        _ => return Err(bad()),
    };
    let (host, port) = host_port.rsplit_once(':').ok_or_else(bad)?;
    port.parse::<u16>().map_err(|_| bad())?;
    if secure && !tls {
        return Err(TransportError::TlsWithoutCredentials { endpoint: endpoint.to_owned() });
    }
    let host = host.trim_start_matches('[').trim_end_matches(']');
    let loopback = host == "localhost" || host.parse::<IpAddr>().is_ok_and(|ip| ip.is_loopback());
    if loopback {
        return Ok(());
    }
    if !allow_remote {
        return Err(TransportError::RemoteEndpoint { endpoint: endpoint.to_owned() });
    }
    if !secure {
        return Err(TransportError::RemoteWithoutTls { endpoint: endpoint.to_owned() });
    }
    Ok(())
}

/// Opens a zenoh session with these settings.
pub async fn open(settings: &ZenohSettings) -> Result<zenoh::Session, TransportError> {
    let config = settings.to_zenoh_config()?;
    zenoh::open(config).await.map_err(|e| TransportError::Zenoh(e.to_string()))
}

/// Opens a zenoh session with these settings and, when they have TLS, `access` enforced on
/// every peer (a server's session); without TLS (loopback) as [`open`] does.
pub async fn open_with_access(
    settings: &ZenohSettings,
    access: &AccessControl,
) -> Result<zenoh::Session, TransportError> {
    let config = match settings.tls {
        Some(_) => settings.to_zenoh_config_with_access(access)?,
        None => settings.to_zenoh_config()?,
    };
    zenoh::open(config).await.map_err(|e| TransportError::Zenoh(e.to_string()))
}

/// A publisher on `key` that blocks rather than drops when the network is congested,
/// returned once a subscriber (the server's) matches it, so no first frame is lost; an error
/// if none does within `wait`.
pub async fn matched_publisher(
    session: &zenoh::Session,
    key: String,
    wait: std::time::Duration,
) -> Result<zenoh::pubsub::Publisher<'static>, TransportError> {
    let zenoh_error = |e: zenoh::Error| TransportError::Zenoh(e.to_string());
    let publisher = session
        .declare_publisher(key.clone())
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .await
        .map_err(zenoh_error)?;
    let deadline = std::time::Instant::now() + wait;
    loop {
        if publisher.matching_status().await.map_err(zenoh_error)?.matching() {
            return Ok(publisher);
        }
        if std::time::Instant::now() > deadline {
            return Err(TransportError::NoSubscriber { key });
        }
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_a_loopback_peer_without_multicast() {
        let s = ZenohSettings::default();
        assert_eq!(s.mode, ZenohMode::Peer);
        assert!(!s.multicast_scouting);
        let config = s.to_zenoh_config().expect("default config is valid");
        let text = format!("{config}");
        assert!(text.contains("127.0.0.1:7447"), "{text}");
        // Retried every second, never backed off past it.
        let retry = config.get_json("connect/retry").expect("retry");
        assert!(retry.contains("\"period_max_ms\":1000"), "{retry}");
    }

    #[test]
    fn remote_endpoints_need_permission_and_tls() {
        let mut s = ZenohSettings::loopback(7447, &[]);
        s.connect = vec!["tcp/192.168.1.20:7447".into()];
        assert!(matches!(s.to_zenoh_config(), Err(TransportError::RemoteEndpoint { .. })));
        s.allow_remote = true;
        assert!(matches!(s.to_zenoh_config(), Err(TransportError::RemoteWithoutTls { .. })));
        s.connect = vec!["tls/192.168.1.20:7447".into()];
        assert!(matches!(s.to_zenoh_config(), Err(TransportError::TlsWithoutCredentials { .. })));
        s.tls = Some(ZenohTls {
            ca: "/nonexistent/ca.pem".into(),
            certificate: "/nonexistent/rig.pem".into(),
            key: "/nonexistent/rig.key".into(),
            trusted_servers: Vec::new(),
        });
        assert!(matches!(s.to_zenoh_config(), Err(TransportError::MissingCredential { .. })));
        let access = AccessControl::new(Vec::new(), Vec::new());
        let plain = ZenohSettings::default();
        assert!(matches!(
            plain.to_zenoh_config_with_access(&access),
            Err(TransportError::AccessWithoutTls)
        ));
    }

    #[test]
    fn endpoints_are_checked() {
        for ok in
            ["tcp/127.0.0.1:1", "tcp/localhost:7447", "tcp/[::1]:7447", "tcp/127.0.0.2:9#iface=lo"]
        {
            assert!(check_endpoint(ok, false, false).is_ok(), "{ok}");
        }
        for bad in ["udp/127.0.0.1:7447", "tcp/127.0.0.1", "tcp/127.0.0.1:x", "127.0.0.1:7447"] {
            assert!(
                matches!(
                    check_endpoint(bad, false, false),
                    Err(TransportError::BadEndpoint { .. })
                ),
                "{bad}"
            );
        }
        assert!(matches!(
            check_endpoint("tcp/0.0.0.0:7447", false, false),
            Err(TransportError::RemoteEndpoint { .. })
        ));
    }
}
