//! Zenoh session settings: loopback-only and without multicast scouting unless configured.

use std::net::IpAddr;

use serde::{Deserialize, Serialize};

use crate::TransportError;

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
}

impl Default for ZenohSettings {
    fn default() -> Self {
        ZenohSettings {
            mode: ZenohMode::Peer,
            listen: vec!["tcp/127.0.0.1:7447".to_owned()],
            connect: Vec::new(),
            multicast_scouting: false,
            allow_remote: false,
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
        }
    }

    /// Checks every endpoint and builds the zenoh configuration.
    pub fn to_zenoh_config(&self) -> Result<zenoh::Config, TransportError> {
        for endpoint in self.listen.iter().chain(&self.connect) {
            check_endpoint(endpoint, self.allow_remote)?;
        }
        let mut config = zenoh::Config::default();
        set(&mut config, "mode", self.mode.name())?;
        set(&mut config, "listen/endpoints", &self.listen)?;
        set(&mut config, "connect/endpoints", &self.connect)?;
        set(&mut config, "scouting/multicast/enabled", &self.multicast_scouting)?;
        // Keep trying configured peers instead of failing at start-up when one is not up yet.
        set(&mut config, "connect/exit_on_failure", &false)?;
        // Bound the memory one incoming message can take (zenoh's default is 1 GiB): no
        // valid frame is larger than the protocol's limit.
        let max_message = vrgps_protocol::HEADER_LEN + vrgps_protocol::MAX_PAYLOAD_LEN + 64 * 1024;
        set(&mut config, "transport/link/rx/max_message_size", &max_message)?;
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

/// Checks that an endpoint is `tcp/HOST:PORT` and, unless `allow_remote`, on loopback.
fn check_endpoint(endpoint: &str, allow_remote: bool) -> Result<(), TransportError> {
    let bad = || TransportError::BadEndpoint { endpoint: endpoint.to_owned() };
    let address = endpoint.split(['#', '?']).next().unwrap_or_default();
    let host_port = address.strip_prefix("tcp/").ok_or_else(bad)?;
    let (host, port) = host_port.rsplit_once(':').ok_or_else(bad)?;
    port.parse::<u16>().map_err(|_| bad())?;
    if allow_remote {
        return Ok(());
    }
    let host = host.trim_start_matches('[').trim_end_matches(']');
    let loopback = host == "localhost" || host.parse::<IpAddr>().is_ok_and(|ip| ip.is_loopback());
    if loopback {
        Ok(())
    } else {
        Err(TransportError::RemoteEndpoint { endpoint: endpoint.to_owned() })
    }
}

/// Opens a zenoh session with these settings.
pub async fn open(settings: &ZenohSettings) -> Result<zenoh::Session, TransportError> {
    let config = settings.to_zenoh_config()?;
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
    }

    #[test]
    fn remote_endpoints_need_permission() {
        let mut s = ZenohSettings::loopback(7447, &[]);
        s.connect = vec!["tcp/192.168.1.20:7447".into()];
        assert!(matches!(s.to_zenoh_config(), Err(TransportError::RemoteEndpoint { .. })));
        s.allow_remote = true;
        assert!(s.to_zenoh_config().is_ok());
    }

    #[test]
    fn endpoints_are_checked() {
        for ok in
            ["tcp/127.0.0.1:1", "tcp/localhost:7447", "tcp/[::1]:7447", "tcp/127.0.0.2:9#iface=lo"]
        {
            assert!(check_endpoint(ok, false).is_ok(), "{ok}");
        }
        for bad in ["udp/127.0.0.1:7447", "tcp/127.0.0.1", "tcp/127.0.0.1:x", "127.0.0.1:7447"] {
            assert!(
                matches!(check_endpoint(bad, false), Err(TransportError::BadEndpoint { .. })),
                "{bad}"
            );
        }
        assert!(matches!(
            check_endpoint("tcp/0.0.0.0:7447", false),
            Err(TransportError::RemoteEndpoint { .. })
        ));
    }
}
