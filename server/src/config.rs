//! Server configuration: `config/default.toml`, then a user file, then `VRGPS_*` environment
//! variables, then command-line overrides, each layer over the last.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use figment::Figment;
use figment::providers::{Env, Format, Serialized, Toml};
use serde::{Deserialize, Serialize};
use vrgps_transport::{ZenohSettings, validate_rig_id};

use crate::ServerError;

/// The embedded defaults; the same file is shipped as `config/default.toml`.
pub const DEFAULT_CONFIG: &str = include_str!("../../config/default.toml");

/// The whole configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// Where episodes and the catalog live.
    pub data_dir: PathBuf,
    /// The HTTP server.
    pub http: HttpConfig,
    /// The zenoh session.
    pub zenoh: ZenohSettings,
    /// Intake limits and timeouts.
    pub ingest: IngestConfig,
    /// Episode recording.
    pub recording: RecordingConfig,
    /// `[labels]`.
    pub labels: LabelsConfig,
    /// `[calibration]`.
    pub calibration: CalibrationConfig,
    /// `[segment]`.
    pub segment: SegmentSettings,
    /// Rigs allowed to send, by id.
    pub rigs: BTreeMap<String, RigConfig>,
    /// `[catalog]`: where the catalog is.
    pub catalog: CatalogConfig,
    /// What this server does in a lab.
    pub role: ServerRole,
    /// `[store]`: where finished episodes go beyond this machine.
    pub store: vrgps_store::StoreSettings,
}

/// What a server does (`role`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ServerRole {
    /// Everything on one machine: ingest, record, label, review, export (the default).
    #[default]
    Laptop,
    /// A rig's server in a lab: ingest, record, label and upload to `[store]`; review is at
    /// the hub.
    Rig,
    /// A lab's hub: the review page and API and exports over the shared catalog and store;
    /// no rig sends to it.
    Hub,
}

impl ServerRole {
    /// Its name in the configuration.
    pub fn name(self) -> &'static str {
        match self {
            ServerRole::Laptop => "laptop",
            ServerRole::Rig => "rig",
            ServerRole::Hub => "hub",
        }
    }

    /// Whether rigs send to it (it records and labels).
    pub fn records(self) -> bool {
        self != ServerRole::Hub
    }

    /// Whether it serves the review page and API.
    pub fn reviews(self) -> bool {
        self != ServerRole::Rig
    }
}

/// `[catalog]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CatalogConfig {
    /// Empty: the SQLite file `<data_dir>/catalog.sqlite`. Otherwise a PostgreSQL URL,
    /// `postgres://USER@HOST:PORT/DATABASE`, without the password.
    #[serde(default)]
    pub url: String,
    /// A file holding the PostgreSQL password (else `VRGPS_CATALOG_PASSWORD`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub password_file: Option<PathBuf>,
    /// How long to wait for the PostgreSQL server when connecting, seconds.
    pub connect_timeout_s: u64,
    /// The CA certificates (PEM) the PostgreSQL server's certificate chains to: the
    /// connection is then TLS with the server's name checked. Required off loopback.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ca: Option<PathBuf>,
}

/// The environment variable a PostgreSQL catalog's password may come from.
pub const CATALOG_PASSWORD_ENV: &str = "VRGPS_CATALOG_PASSWORD";

/// `[recording]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordingConfig {
    /// Kept before the start of each take, milliseconds.
    pub pre_roll_ms: u64,
    /// Episode files are flushed (chunk closed, file synced) at least this often, ms.
    pub flush_interval_ms: u64,
    /// A headset or camera silent this long ends a take as incomplete, milliseconds.
    pub silence_ms: u64,
    /// Start/stop evidence this close to the last transition is the same gesture, ms.
    pub merge_ms: u64,
    /// A take longer than this is ended as incomplete (`too_long`), milliseconds; 0: no
    /// limit.
    pub max_take_ms: u64,
    /// Capacity of the channel to the episode writer thread, messages.
    pub writer_capacity: usize,
    /// Compress episode chunks with zstd.
    pub zstd: bool,
    /// The largest decompressed chunk that reading a torn file back accepts, MiB.
    pub max_chunk_mib: u64,
}

/// `[http]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HttpConfig {
    /// Address of the HTTP API, page and headset WebSocket.
    pub listen: SocketAddr,
    /// Largest HTTP request body, bytes.
    pub max_body_bytes: usize,
    /// Largest WebSocket message from a headset, bytes.
    pub max_ws_message_bytes: usize,
    /// A file holding the token that a scraper presents for `/metrics` and
    /// `/api/v1/rigs` from beyond loopback (a reviewer's token works too). A path, never
    /// the token itself.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub metrics_token_file: Option<PathBuf>,
    /// HTTPS for everything on `listen` (`[http.tls]`); plain HTTP without it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tls: Option<HttpTlsConfig>,
    /// Without TLS, a headset WebSocket from beyond loopback is refused (its rig token
    /// would cross the network readable) unless this is true.
    #[serde(default)]
    pub allow_plain_websocket: bool,
}

/// `[http.tls]`: a certificate and key (paths), or `self_signed = true`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HttpTlsConfig {
    /// The certificate chain (PEM).
    #[serde(default)]
    pub certificate: Option<PathBuf>,
    /// Its private key (PEM).
    #[serde(default)]
    pub key: Option<PathBuf>,
    /// Make a self-signed certificate on first start (`<data dir>/tls/http.pem`), and keep
    /// it: clients pin its fingerprint.
    #[serde(default)]
    pub self_signed: bool,
    /// More names and addresses for the self-signed certificate (besides localhost,
    /// 127.0.0.1 and `listen`'s address).
    #[serde(default)]
    pub hosts: Vec<String>,
}

/// `[ingest]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IngestConfig {
    /// Capacity of the bounded channel from intake to the pipeline, messages.
    pub pipeline_capacity: usize,
    /// Capacity of each zenoh subscriber's queue, samples.
    pub zenoh_queue: usize,
    /// A headset silent this long counts as gone, milliseconds.
    pub headset_timeout_ms: u64,
    /// A camera silent this long counts as gone, milliseconds.
    pub camera_timeout_ms: u64,
}

/// `[labels]`: labelling each take after it is written (`vrgps-label`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LabelsConfig {
    /// Label each take when it is written.
    pub enabled: bool,
    /// The hand tracker's delay, milliseconds.
    pub hand_latency_ms: f64,
    /// Largest interval between two head poses to interpolate across, milliseconds.
    pub max_pose_gap_ms: f64,
    /// Largest interval between two hand samples to interpolate across, milliseconds.
    pub max_hand_gap_ms: f64,
    /// Furthest a frame may lie outside a track and use its end sample, milliseconds.
    pub max_extrapolation_ms: f64,
    /// The calibration until `vrgps calibrate` stores one: `camera_from_headset` (headset
    /// points into the camera frame) as translation (metres) and rotation vector
    /// (radians); headset frame = Unity's head frame with y flipped.
    pub camera_from_headset_translation_m: [f64; 3],
    /// See `camera_from_headset_translation_m`.
    pub camera_from_headset_rotation_rad: [f64; 3],
}

impl LabelsConfig {
    /// The labeller's settings.
    pub fn label_config(&self) -> vrgps_label::LabelConfig {
        let ns = |ms: f64| (ms * 1e6).round() as i64;
        vrgps_label::LabelConfig {
            max_pose_gap_ns: ns(self.max_pose_gap_ms),
            max_hand_gap_ns: ns(self.max_hand_gap_ms),
            max_extrapolation_ns: ns(self.max_extrapolation_ms),
            hand_latency_ns: ns(self.hand_latency_ms),
            ..vrgps_label::LabelConfig::default()
        }
    }

    /// The configured `camera_from_headset`.
    pub fn camera_from_headset(&self) -> vrgps_geometry::Iso3 {
        vrgps_geometry::Iso3::new(
            self.camera_from_headset_translation_m.into(),
            self.camera_from_headset_rotation_rad.into(),
        )
    }
}

/// `[segment]`: segmenting each take's frames while it is labelled (`vrgps-segment`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SegmentSettings {
    /// Segment each take (mask, points and part centre per frame, written into its file).
    pub enabled: bool,
    /// Threads a take's frames are split over.
    pub threads: usize,
    /// Frames wider than this are segmented at a whole fraction of their size (every
    /// second pixel of every second row at 848×480), their masks scaled back; 0: full size.
    pub max_width_px: u32,
    /// `[segment.geometric]`: the geometric segmenter's settings.
    pub geometric: vrgps_segment::SegmentConfig,
}

/// `[calibration]`: what `vrgps calibrate` accepts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationConfig {
    /// Fewest still views with the board found.
    pub min_views: usize,
    /// Largest RMS reprojection error on the held-out views, pixels.
    pub max_validation_px: f64,
    /// Largest rotation residual, degrees.
    pub max_rotation_deg: f64,
    /// Largest translation residual, millimetres.
    pub max_translation_mm: f64,
}

/// `[rigs.<id>]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigConfig {
    /// The token a headset presents on the WebSocket (`Authorization: Bearer`, or `?token=`).
    pub token: String,
    /// The generation of the rig's zenoh certificate that access control accepts
    /// (`vrgps credentials rig <id> --generation N`; the next one rotates them). With
    /// `[zenoh.tls]` only.
    #[serde(default = "first_generation")]
    pub zenoh_generation: u32,
}

fn first_generation() -> u32 {
    1
}

impl Config {
    /// Zenoh's access control for this server: each configured rig by its certificate's
    /// current common name, and the trusted servers of `[zenoh.tls]`.
    pub fn zenoh_access(&self) -> vrgps_transport::AccessControl {
        let rigs = self
            .rigs
            .iter()
            .map(|(rig, c)| vrgps_transport::RigIdentity {
                rig: rig.clone(),
                common_name: vrgps_credentials::rig_common_name(rig, c.zenoh_generation),
            })
            .collect();
        let trusted =
            self.zenoh.tls.as_ref().map(|t| t.trusted_servers.clone()).unwrap_or_default();
        vrgps_transport::AccessControl::new(rigs, trusted)
    }
}

/// Values given on the command line; `None` leaves the layer below in force.
#[derive(Debug, Clone, Default)]
pub struct Overrides {
    /// `--data-dir`.
    pub data_dir: Option<PathBuf>,
    /// `--http`.
    pub http_listen: Option<SocketAddr>,
    /// `--zenoh-listen` (replaces the list).
    pub zenoh_listen: Option<Vec<String>>,
    /// `--zenoh-connect` (replaces the list).
    pub zenoh_connect: Option<Vec<String>>,
}

impl Overrides {
    fn apply(&self, mut figment: Figment) -> Figment {
        if let Some(v) = &self.data_dir {
            figment = figment.merge(Serialized::default("data_dir", v));
        }
        if let Some(v) = &self.http_listen {
            figment = figment.merge(Serialized::default("http.listen", v));
        }
        if let Some(v) = &self.zenoh_listen {
            figment = figment.merge(Serialized::default("zenoh.listen", v));
        }
        if let Some(v) = &self.zenoh_connect {
            figment = figment.merge(Serialized::default("zenoh.connect", v));
        }
        figment
    }
}

/// The configuration's top-level keys; only `VRGPS_<KEY>...` variables are read, so other
/// `VRGPS_` variables (`VRGPS_LOG`, `VRGPS_CONFIG`) do not trip the unknown-key check.
const TOP_LEVEL_KEYS: [&str; 12] = [
    "role",
    "store",
    "data_dir",
    "http",
    "zenoh",
    "ingest",
    "recording",
    "labels",
    "calibration",
    "segment",
    "rigs",
    "catalog",
];

impl Config {
    /// Loads the layers and checks the result.
    ///
    /// Environment variables use `__` between levels: `VRGPS_HTTP__LISTEN=127.0.0.1:9000`,
    /// `VRGPS_RIGS__RIG_2__TOKEN=...`.
    pub fn load(user_file: Option<&Path>, overrides: &Overrides) -> Result<Config, ServerError> {
        let mut figment = Figment::from(Toml::string(DEFAULT_CONFIG));
        if let Some(path) = user_file {
            if !path.is_file() {
                return Err(ServerError::Config(format!(
                    "config file {} not found",
                    path.display()
                )));
            }
            figment = figment.merge(Toml::file(path));
        }
        let env = Env::prefixed("VRGPS_").split("__").filter(|key| {
            let first = key.as_str().split("__").next().unwrap_or_default();
            TOP_LEVEL_KEYS.iter().any(|k| first.eq_ignore_ascii_case(k))
        });
        let figment = overrides.apply(figment.merge(env));
        let mut config: Config =
            figment.extract().map_err(|e| ServerError::Config(e.to_string()))?;
        if config.role == ServerRole::Hub {
            // No rig sends to a hub: the embedded rig (and any other) is not served.
            config.rigs.clear();
        } else if config.role == ServerRole::Rig {
            // The embedded development rig (its token is in this file, public) is a
            // laptop's: a lab's rig server serves only the rigs its own file names.
            let embedded: Config = Figment::from(Toml::string(DEFAULT_CONFIG))
                .extract()
                .map_err(|e| ServerError::Config(e.to_string()))?;
            config
                .rigs
                .retain(|id, rig| embedded.rigs.get(id).is_none_or(|e| e.token != rig.token));
        }
        config.validate()?;
        Ok(config)
    }

    /// The embedded defaults alone.
    pub fn defaults() -> Result<Config, ServerError> {
        let config: Config = Figment::from(Toml::string(DEFAULT_CONFIG))
            .extract()
            .map_err(|e| ServerError::Config(e.to_string()))?;
        config.validate()?;
        Ok(config)
    }

    /// Where the catalog is: the data directory's SQLite file, or the PostgreSQL database
    /// of `[catalog] url` with its password from `password_file` or the environment.
    pub fn catalog_location(&self) -> Result<vrgps_storage::CatalogLocation, ServerError> {
        let c = &self.catalog;
        if c.url.is_empty() {
            return Ok(vrgps_storage::CatalogLocation::in_data_dir(&self.data_dir));
        }
        let password = match &c.password_file {
            Some(path) => Some(
                std::fs::read_to_string(path)
                    .map_err(|e| {
                        ServerError::Config(format!(
                            "catalog.password_file {}: {e}",
                            path.display()
                        ))
                    })?
                    .trim_end_matches(['\r', '\n'])
                    .to_owned(),
            ),
            None => std::env::var(CATALOG_PASSWORD_ENV).ok(),
        };
        Ok(vrgps_storage::CatalogLocation::Postgres(vrgps_storage::PostgresCatalog {
            url: c.url.clone(),
            password,
            connect_timeout_s: c.connect_timeout_s,
            ca: c.ca.clone(),
        }))
    }

    fn validate(&self) -> Result<(), ServerError> {
        if self.role != ServerRole::Laptop {
            if self.catalog.url.is_empty() {
                return Err(ServerError::Config(format!(
                    "role = \"{}\" shares the lab's catalog: set [catalog] url = \"postgres://…\"",
                    self.role.name()
                )));
            }
            if self.store.url.is_empty() {
                return Err(ServerError::Config(format!(
                    "role = \"{}\" shares the lab's episode store: set [store] url = \"s3://…\"",
                    self.role.name()
                )));
            }
        }
        if self.role == ServerRole::Rig && self.rigs.is_empty() {
            return Err(ServerError::Config(
                "role = \"rig\" serves at least one rig: add [rigs.<id>] with its token".into(),
            ));
        }
        let url = &self.catalog.url;
        if !url.is_empty() && !url.starts_with("postgres://") && !url.starts_with("postgresql://") {
            return Err(ServerError::Config(format!(
                "catalog.url {url:?}: empty (SQLite in the data directory) or postgres://USER@HOST:PORT/DATABASE"
            )));
        }
        for (rig, rig_config) in &self.rigs {
            validate_rig_id(rig).map_err(|e| ServerError::Config(e.to_string()))?;
            if rig_config.token.len() < 8 {
                return Err(ServerError::Config(format!(
                    "rigs.{rig}.token must be at least 8 characters"
                )));
            }
        }
        if self.ingest.pipeline_capacity == 0 || self.ingest.zenoh_queue == 0 {
            return Err(ServerError::Config("ingest queue capacities must be > 0".into()));
        }
        // Endpoints are checked here, not first when the session opens.
        self.zenoh.to_zenoh_config().map_err(|e| ServerError::Config(e.to_string()))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_deploy_files_load_as_their_roles() {
        let deploy = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy");
        for (file, role) in [
            ("laptop.toml", ServerRole::Laptop),
            ("hub.toml", ServerRole::Hub),
            ("hub-compose.toml", ServerRole::Hub),
            ("rig.toml", ServerRole::Rig),
        ] {
            let c = Config::load(Some(&deploy.join(file)), &Overrides::default()).expect(file);
            assert_eq!(c.role, role, "{file}");
            match role {
                ServerRole::Hub => assert!(c.rigs.is_empty(), "{file}: a hub serves no rig"),
                ServerRole::Rig => assert_eq!(
                    c.rigs.keys().collect::<Vec<_>>(),
                    ["rig-a"],
                    "only its own rig, not the embedded development rig"
                ),
                ServerRole::Laptop => assert!(c.catalog.url.is_empty() && c.store.url.is_empty()),
            }
        }
    }

    #[test]
    fn a_lab_role_needs_the_shared_catalog_and_store() {
        let dir = tempfile::tempdir().expect("tempdir");
        let file = dir.path().join("rig.toml");
        std::fs::write(&file, "role = \"rig\"\n[catalog]\nurl = \"postgres://v@h/v\"\n")
            .expect("write");
        let e = Config::load(Some(&file), &Overrides::default()).expect_err("no store");
        assert!(e.to_string().contains("[store] url"), "{e}");
        std::fs::write(
            &file,
            "role = \"rig\"\n[catalog]\nurl = \"postgres://v@h/v\"\n[store]\nurl = \"s3://b/p\"\n",
        )
        .expect("write");
        let e = Config::load(Some(&file), &Overrides::default()).expect_err("no rig");
        assert!(e.to_string().contains("at least one rig"), "{e}");
        std::fs::write(&file, "[catalog]\nurl = \"mysql://x\"\n").expect("write");
        assert!(Config::load(Some(&file), &Overrides::default()).is_err());
    }

    #[test]
    fn default_file_parses_and_is_loopback_only() {
        let config = Config::defaults().expect("config/default.toml parses");
        assert!(config.http.listen.ip().is_loopback());
        assert!(!config.zenoh.multicast_scouting);
        assert!(!config.zenoh.allow_remote);
        assert!(config.rigs.contains_key("rig-1"));
        // The file documents the segmenter's real defaults.
        assert_eq!(config.segment.geometric, vrgps_segment::SegmentConfig::default());
        assert_eq!(config, Config::load(None, &Overrides::default()).expect("loads"));
    }

    #[test]
    fn layers_apply_in_order() {
        let dir = tempfile::tempdir().expect("tempdir");
        let file = dir.path().join("user.toml");
        std::fs::write(&file, "data_dir = \"/srv/a\"\n[http]\nlisten = \"127.0.0.1:9001\"\n")
            .expect("write");
        let overrides = Overrides { data_dir: Some("/srv/b".into()), ..Overrides::default() };
        let config = Config::load(Some(&file), &overrides).expect("loads");
        assert_eq!(config.data_dir, PathBuf::from("/srv/b"));
        assert_eq!(config.http.listen.port(), 9001);
    }

    #[test]
    fn shipped_deployment_configs_parse() {
        let deploy = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy");
        let mut n = 0;
        for entry in std::fs::read_dir(deploy).expect("deploy/") {
            let path = entry.expect("entry").path();
            if path.extension().is_some_and(|e| e == "toml") {
                Config::load(Some(&path), &Overrides::default())
                    .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
                n += 1;
            }
        }
        assert!(n > 0, "deploy/ has example configs");
    }

    #[test]
    fn unknown_keys_and_bad_values_are_refused() {
        let dir = tempfile::tempdir().expect("tempdir");
        let file = dir.path().join("user.toml");
        std::fs::write(&file, "[http]\nlisten_typo = \"127.0.0.1:1\"\n").expect("write");
        assert!(Config::load(Some(&file), &Overrides::default()).is_err());
        std::fs::write(&file, "[rigs.\"bad rig\"]\ntoken = \"0123456789\"\n").expect("write");
        assert!(Config::load(Some(&file), &Overrides::default()).is_err());
        std::fs::write(&file, "[zenoh]\nlisten = [\"tcp/0.0.0.0:7447\"]\n").expect("write");
        let err = Config::load(Some(&file), &Overrides::default()).expect_err("remote refused");
        assert!(err.to_string().contains("not on loopback"), "{err}");
        assert!(
            Config::load(Some(&dir.path().join("missing.toml")), &Overrides::default()).is_err()
        );
    }
}
