//! `vrgps`: the command-line entry point. Each subcommand parses its flags and hands over
//! to a library crate; nothing else lives here.

/// mimalloc: the export's and the recorder's multi-megabyte frame buffers are reused
/// instead of being mapped, zeroed by page faults and unmapped each time (glibc's malloc
/// maps allocations that large), which cost a quarter of an export's time.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

mod dataset_store;

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use anyhow::Context as _;
use clap::{Parser, Subcommand};
use tracing_subscriber::EnvFilter;
use vrgps_server::{Config, Overrides};

/// VR-GPS data collection: headset and RealSense streams in, GPS-labelled episodes out.
#[derive(Debug, Parser)]
#[command(name = "vrgps", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run the server: zenoh intake, headset WebSocket, HTTP API, metrics.
    Serve(ServeArgs),
    /// Play a simulated rig (headset, hands, D435, articulated object) into a running server.
    Simulate(SimulateArgs),
    /// Start the server on the embedded defaults and play a simulated rig into it.
    Demo(DemoArgs),
    /// Publish a librealsense .db3 recording (RealSense Viewer, librealsense 2.59) to a
    /// running server, as the camera node would: CameraInfo, then every RgbdFrame.
    ImportRealsense(ImportArgs),
    /// Check an episode file: every record's length against the bytes that remain, every
    /// CRC (chunks, data section, summary, attachments), the magic at both ends, indexes,
    /// required channels, time order. Exit 0 if good, 1 if not.
    Verify {
        /// The `.mcap` file.
        file: PathBuf,
        /// The largest decompressed chunk to accept, MiB (nothing larger is allocated).
        #[arg(long, default_value_t = 256)]
        max_chunk_mib: u64,
    },
    /// Rebuild an episode from what can be proven whole of it (a torn `.mcap.part`, or a
    /// damaged file): every chunk whose CRC verifies is kept, one that fails is dropped
    /// and counted, never rewritten under a new CRC. Exit 0 if nothing was lost, 3 if
    /// something was (the report says what), 1 if nothing usable was readable.
    Recover {
        /// The torn file.
        file: PathBuf,
        /// Where to write (default: the input without `.part`, or with `.recovered.mcap`).
        #[arg(long)]
        out: Option<PathBuf>,
        /// The largest decompressed chunk to accept, MiB (nothing larger is allocated).
        #[arg(long, default_value_t = 256)]
        max_chunk_mib: u64,
    },
    /// Record every headset and camera message of a rig, as zenoh carries them (the server
    /// republishes its headsets' streams), into an episode-format file: a calibration
    /// session for `vrgps calibrate`. Stops after --seconds, or once the rig has been
    /// silent for --idle-s.
    RecordSession {
        /// The file to write (`.mcap`).
        out: PathBuf,
        /// The rig.
        #[arg(long, default_value = "rig-1")]
        rig: String,
        /// Longest recording, seconds.
        #[arg(long, default_value_t = 60.0)]
        seconds: f64,
        /// Stop after this long without a message (once one came), seconds.
        #[arg(long, default_value_t = 3.0)]
        idle_s: f64,
        /// Zenoh endpoint of the server, `tcp/127.0.0.1:PORT`; repeat for several.
        #[arg(long = "zenoh-connect", default_value = "tcp/127.0.0.1:7447")]
        zenoh_connect: Vec<String>,
        /// Zenoh endpoint to listen on, for the camera node to connect to as well (zenoh
        /// peers do not forward for one another): `tcp/127.0.0.1:PORT`.
        #[arg(long = "zenoh-listen")]
        zenoh_listen: Vec<String>,
        #[command(flatten)]
        tls: ZenohTlsArgs,
    },
    /// Make a lab's zenoh credentials in a folder (mode 0700, every file 0600): the lab's
    /// CA on first use, then a certificate and key for each rig and server named
    /// (docs/security.md). Prints what it wrote, as JSON.
    #[command(subcommand)]
    Credentials(CredentialsCommand),
    /// Calibrate a rig's headset and camera from a recorded session of still poses with a
    /// chessboard in view (see README): print the report, and store the calibration in the
    /// catalog when it meets the limits (exit 0), or give the reason (exit 1).
    Calibrate {
        /// The session (`vrgps record-session`).
        session: PathBuf,
        /// The rig it calibrates.
        #[arg(long, default_value = "rig-1")]
        rig: String,
        /// Inner corners of the board, per row and rows: `9x7`.
        #[arg(long, default_value = "9x7")]
        board: String,
        /// The board's square size, millimetres.
        #[arg(long, default_value_t = 30.0)]
        square_mm: f64,
        /// The data directory holding the catalog (default: the config's).
        #[arg(long)]
        data_dir: Option<PathBuf>,
        /// A TOML file layered over the embedded defaults.
        #[arg(long, env = "VRGPS_CONFIG")]
        config: Option<PathBuf>,
        /// Report only; store nothing.
        #[arg(long)]
        dry_run: bool,
    },
    /// Score GPS predictions with the paper's metrics (AADE, AAOE, APDE, APOE; see
    /// docs/metrics.md), per category. Both files are JSON Lines: ground truth
    /// `{"id", "category", "joint", "q1", "q2", "p", "bbox": {"min", "max"}}`, predictions
    /// `{"id", "q1", "q2", "p"}`; camera frame, metres.
    Eval {
        /// Predictions, one JSON object per line.
        predictions: PathBuf,
        /// Ground truth, one JSON object per line.
        ground_truth: PathBuf,
    },
    /// Label an episode again from its raw messages (with the configured calibration and
    /// `[labels]` settings) and rewrite its label channels. Given an episode id, the file is
    /// found through the catalog, which is updated; given a file, only the file changes.
    Relabel {
        /// An episode id (with `--data-dir`) or an `.mcap` file.
        episode: String,
        /// A TOML file layered over the embedded defaults.
        #[arg(long, env = "VRGPS_CONFIG")]
        config: Option<PathBuf>,
        /// The data directory holding the catalog.
        #[arg(long)]
        data_dir: Option<PathBuf>,
        /// Label with the rig's newest calibration in the catalog (after `vrgps
        /// calibrate`), not the one the take was recorded with.
        #[arg(long)]
        latest_calibration: bool,
    },
    /// Users of the review API.
    #[command(subcommand)]
    User(UserCommand),
    /// The review audit log.
    #[command(subcommand)]
    Audit(AuditCommand),
    /// Export episodes (accepted ones by default) as a training dataset: WebDataset tar
    /// shards or a folder of PNG, NPY and JSON files, split by object, with a
    /// manifest.json (docs/dataset.md). Run it again to resume an interrupted export.
    Export(Box<ExportArgs>),
}

/// `vrgps export`.
#[derive(Debug, clap::Args)]
struct ExportArgs {
    /// With `--format rerun`: the episode (an id, or an `.mcap` file) to write as a Rerun
    /// recording.
    episode: Option<String>,
    /// The output directory (empty, or an interrupted export of the same plan), or
    /// `s3://BUCKET/PREFIX` in the lab's object store (`[store]`'s endpoint and the
    /// environment's credentials); with `--format rerun`, the `.rrd` file.
    #[arg(long)]
    out: PathBuf,
    /// With `--out s3://…`: the folder shards are made in before they are uploaded
    /// (default: `export-staging/` in the data directory, one folder per worker).
    #[arg(long)]
    staging: Option<PathBuf>,
    /// webdataset (tar shards), folder, or rerun (one episode as an .rrd recording; needs
    /// a vrgps built with `--features rerun`).
    #[arg(long, default_value = "webdataset")]
    format: String,
    /// Review state to export; `any` for every finished take.
    #[arg(long, default_value = "accepted")]
    review: String,
    /// Recording state (complete, incomplete, recovered).
    #[arg(long)]
    state: Option<String>,
    /// Part class.
    #[arg(long)]
    part_class: Option<String>,
    /// Object id.
    #[arg(long)]
    object: Option<String>,
    /// Annotator.
    #[arg(long)]
    annotator: Option<String>,
    /// Rig.
    #[arg(long)]
    rig: Option<String>,
    /// Takes started at or after, host clock, ns.
    #[arg(long)]
    from_ns: Option<i64>,
    /// Takes started before.
    #[arg(long)]
    to_ns: Option<i64>,
    /// Quality score at least.
    #[arg(long)]
    min_qa: Option<f64>,
    /// Quality score at most.
    #[arg(long)]
    max_qa: Option<f64>,
    /// A quality flag the take must have.
    #[arg(long)]
    flag: Option<String>,
    /// Text the notes or the review reason must contain.
    #[arg(long)]
    text: Option<String>,
    /// Seed of the object split and the point sampling.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Shares of objects in train, val and test.
    #[arg(long, default_value = "0.8,0.1,0.1")]
    split: String,
    /// Side of the square crops, pixels.
    #[arg(long, default_value_t = 640)]
    crop: u32,
    /// Points per sample.
    #[arg(long, default_value_t = 24_576)]
    points: usize,
    /// Frames per shard, about (shards end at episode boundaries).
    #[arg(long, default_value_t = 500)]
    shard_frames: u64,
    /// Threads making samples.
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// This worker's share of the shards, from 0 (with `--workers`): workers on many
    /// machines write into one shared folder or one store prefix; a run without these
    /// flags then writes the manifest (a Kubernetes indexed Job's `JOB_COMPLETION_INDEX`, a Slurm array's
    /// `SLURM_ARRAY_TASK_ID`).
    #[arg(long, requires = "workers", default_value_t = 0)]
    worker: usize,
    /// Workers sharing the export.
    #[arg(long, default_value_t = 1)]
    workers: usize,
    /// Also export frames without a trustworthy p (gps.p null, the reason in p_missing);
    /// by default they are left out and the manifest counts them per reason.
    #[arg(long)]
    keep_without_p: bool,
    /// A TOML file layered over the embedded defaults.
    #[arg(long, env = "VRGPS_CONFIG")]
    config: Option<PathBuf>,
    /// The data directory holding the catalog.
    #[arg(long)]
    data_dir: Option<PathBuf>,
}

/// `vrgps user …`.
#[derive(Debug, Subcommand)]
enum UserCommand {
    /// Adds a user and prints their token, which is shown only this once (the catalog keeps
    /// its Argon2 hash). A name that exists is refused: `rekey` it instead.
    Add {
        /// The name: 1 to 64 of A-Z a-z 0-9 _ - (for annotators, the annotator id their
        /// takes carry).
        name: String,
        /// annotator, reviewer or admin.
        #[arg(long, default_value = "reviewer")]
        role: String,
        /// Days the token works (1–3650).
        #[arg(long, default_value_t = vrgps_server::review::DEFAULT_TOKEN_DAYS)]
        valid_days: u32,
        #[command(flatten)]
        at: CatalogArgs,
    },
    /// Gives an existing user a new token (and role), printed once; their old token stops
    /// working at its next request, also in a running server.
    Rekey {
        /// The user.
        name: String,
        /// A new role (annotator, reviewer or admin); the current one if absent.
        #[arg(long)]
        role: Option<String>,
        /// Days the new token works (1–3650).
        #[arg(long, default_value_t = vrgps_server::review::DEFAULT_TOKEN_DAYS)]
        valid_days: u32,
        #[command(flatten)]
        at: CatalogArgs,
    },
    /// Removes a user; their token stops working at its next request.
    Remove {
        /// The user.
        name: String,
        #[command(flatten)]
        at: CatalogArgs,
    },
    /// Lists the users: name, role, expiry (UTC).
    List {
        #[command(flatten)]
        at: CatalogArgs,
    },
}

/// Where the catalog is.
#[derive(Debug, clap::Args)]
struct CatalogArgs {
    /// A TOML file layered over the embedded defaults.
    #[arg(long, env = "VRGPS_CONFIG")]
    config: Option<PathBuf>,
    /// The data directory holding the catalog.
    #[arg(long)]
    data_dir: Option<PathBuf>,
}

impl CatalogArgs {
    fn open(self) -> anyhow::Result<vrgps_storage::Catalog> {
        let overrides = vrgps_server::Overrides { data_dir: self.data_dir, ..Default::default() };
        let config = Config::load(self.config.as_deref(), &overrides)?;
        Ok(vrgps_storage::Catalog::connect(&config.catalog_location()?)?)
    }
}

/// `vrgps audit …`.
#[derive(Debug, Subcommand)]
enum AuditCommand {
    /// Checks the audit log's hash chain (every row's hash covers the one before it), that
    /// no row is missing, and that every take's review state, version, reason and frame
    /// ranges and every user's role and token are what the log says. Prints the report
    /// (JSON) and exits 0 if nothing is wrong, 1 if something is (each problem names its
    /// row, episode or user).
    Verify {
        /// A chain head noted before (`SEQ:HASH`, from `GET /api/v1/stats` or an earlier
        /// run), which must still be in the chain: catches a log rewritten hash by hash.
        #[arg(long)]
        head: Option<String>,
        #[command(flatten)]
        at: CatalogArgs,
    },
}

/// The simulated session: which object and how much.
#[derive(Debug, clap::Args)]
struct SessionArgs {
    /// Part class of the simulated object.
    #[arg(long, default_value = "lid", value_parser = parse_part_class)]
    class: vrgps_protocol::PartClass,
    /// Seed of everything random; the same seed gives the same bytes.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Number of takes (views), 9 s each.
    #[arg(long, default_value_t = 2)]
    takes: u32,
    /// Camera width, pixels.
    #[arg(long, default_value_t = 848)]
    width: u32,
    /// Camera height, pixels.
    #[arg(long, default_value_t = 480)]
    height: u32,
    /// Send as fast as the server takes it instead of in real time.
    #[arg(long)]
    fast: bool,
    /// Play the camera only (CameraInfo and RGB-D frames over zenoh), for a headset client
    /// of its own, such as the Unity app or its headless core.
    #[arg(long, conflicts_with = "headset_only")]
    camera_only: bool,
    /// Play the headset only (its WebSocket), for a camera node of its own (a camera
    /// restarted on its own in a test).
    #[arg(long)]
    headset_only: bool,
    /// Write the ground truth (session.json, frames.jsonl) into this directory.
    #[arg(long)]
    truth: Option<PathBuf>,
    /// Play a calibration session instead: a chessboard in view, the headset held still at
    /// 20 poses (30 s).
    #[arg(long)]
    calibration: bool,
    /// Every simulator setting from a TOML file (docs/sim-config.toml lists them); the
    /// flags above override it.
    #[arg(long)]
    sim_config: Option<PathBuf>,
}

impl SessionArgs {
    fn kind(&self) -> vrgps_sim::rig::SessionKind {
        if self.calibration {
            vrgps_sim::rig::SessionKind::Calibrate
        } else {
            vrgps_sim::rig::SessionKind::Annotate
        }
    }

    fn config(&self) -> anyhow::Result<vrgps_sim::session::SimConfig> {
        use figment::providers::Format as _;
        let base: vrgps_sim::session::SimConfig = match &self.sim_config {
            Some(path) => figment::Figment::from(figment::providers::Toml::file_exact(path))
                .extract()
                .with_context(|| format!("simulator settings {}", path.display()))?,
            None => Default::default(),
        };
        Ok(vrgps_sim::session::SimConfig {
            seed: self.seed,
            part_class: self.class,
            takes: self.takes,
            width: self.width,
            height: self.height,
            ..base
        })
    }
}

#[derive(Debug, clap::Args)]
struct SimulateArgs {
    #[command(flatten)]
    session: SessionArgs,
    /// The server's HTTP address (the headset WebSocket).
    #[arg(long, default_value = "127.0.0.1:8080")]
    server: SocketAddr,
    /// The server's zenoh endpoint to connect the camera node to, `tcp/127.0.0.1:PORT`;
    /// repeat to also reach other subscribers (zenoh peers do not forward for one another).
    #[arg(long = "zenoh-connect", default_value = "tcp/127.0.0.1:7447")]
    zenoh_connect: Vec<String>,
    /// Rig id.
    #[arg(long, default_value = "rig-1")]
    rig: String,
    /// The rig's WebSocket token.
    #[arg(long, env = "VRGPS_RIG_TOKEN", default_value = "rig-1-dev-token")]
    token: String,
    #[command(flatten)]
    tls: ZenohTlsArgs,
}

#[derive(Debug, clap::Args)]
struct ImportArgs {
    /// The recording, a `.db3` file.
    file: PathBuf,
    /// The server's zenoh endpoint, `tcp/127.0.0.1:PORT`; repeat to also reach other
    /// subscribers.
    #[arg(long = "zenoh-connect", default_value = "tcp/127.0.0.1:7447")]
    zenoh_connect: Vec<String>,
    /// Rig id.
    #[arg(long, default_value = "rig-1")]
    rig: String,
    /// Pace frames by their timestamps instead of as fast as the server takes them.
    #[arg(long)]
    realtime: bool,
    #[command(flatten)]
    tls: ZenohTlsArgs,
}

/// A rig's or tool's zenoh credentials (`vrgps credentials`), for `tls/` endpoints. With
/// them, endpoints off loopback are allowed (they must be `tls/`).
#[derive(Debug, Clone, Default, clap::Args)]
struct ZenohTlsArgs {
    /// The lab's CA certificate.
    #[arg(long = "zenoh-ca", requires_all = ["zenoh_cert", "zenoh_key"])]
    zenoh_ca: Option<PathBuf>,
    /// This rig's (or tool's) certificate.
    #[arg(long = "zenoh-cert", requires = "zenoh_ca")]
    zenoh_cert: Option<PathBuf>,
    /// Its private key.
    #[arg(long = "zenoh-key", requires = "zenoh_ca")]
    zenoh_key: Option<PathBuf>,
}

impl ZenohTlsArgs {
    /// Zenoh settings with these endpoints and, when given, these credentials.
    fn settings(
        &self,
        listen: Vec<String>,
        connect: Vec<String>,
    ) -> vrgps_transport::ZenohSettings {
        let tls = match (&self.zenoh_ca, &self.zenoh_cert, &self.zenoh_key) {
            (Some(ca), Some(certificate), Some(key)) => Some(vrgps_transport::ZenohTls {
                ca: ca.clone(),
                certificate: certificate.clone(),
                key: key.clone(),
                trusted_servers: Vec::new(),
            }),
            _ => None,
        };
        vrgps_transport::ZenohSettings {
            listen,
            connect,
            allow_remote: tls.is_some(),
            tls,
            ..Default::default()
        }
    }
}

/// `vrgps credentials …`.
#[derive(Debug, Subcommand)]
enum CredentialsCommand {
    /// A rig's certificate (common name `rig/<id>/<generation>`), for its camera node,
    /// simulator and tools.
    Rig {
        /// The rig id.
        rig: String,
        /// The credentials' generation: 1 first, the next one to rotate them (then set
        /// `zenoh_generation` in the server's `[rigs.<id>]`).
        #[arg(long, default_value_t = 1)]
        generation: u32,
        /// The credentials folder.
        #[arg(long, default_value = "credentials")]
        dir: PathBuf,
    },
    /// A server's certificate (common name `server/<name>`): a rig's server, a hub, the
    /// lab's tools.
    Server {
        /// Its name.
        name: String,
        /// A DNS name or IP address rigs reach it by; repeat for several.
        #[arg(long = "host", required = true)]
        hosts: Vec<String>,
        /// The credentials folder.
        #[arg(long, default_value = "credentials")]
        dir: PathBuf,
    },
}

fn credentials(command: CredentialsCommand) -> anyhow::Result<()> {
    use vrgps_credentials::{Lab, Role};
    let (dir, role) = match command {
        CredentialsCommand::Rig { rig, generation, dir } => {
            vrgps_transport::validate_rig_id(&rig)?;
            anyhow::ensure!(generation >= 1, "generations start at 1");
            (dir, Role::Rig { rig, generation })
        }
        CredentialsCommand::Server { name, hosts, dir } => (dir, Role::Server { name, hosts }),
    };
    let lab = Lab::open(&dir)?;
    let issued = lab.issue(&role)?;
    println_json(&serde_json::json!({
        "ca": lab.ca_certificate(),
        "certificate": issued.certificate,
        "key": issued.key,
        "common_name": issued.common_name,
    }))
}

#[derive(Debug, clap::Args)]
struct DemoArgs {
    #[command(flatten)]
    session: SessionArgs,
    /// A TOML file layered over the embedded defaults.
    #[arg(long, env = "VRGPS_CONFIG")]
    config: Option<PathBuf>,
    /// Where episodes and the catalog are written.
    #[arg(long)]
    data_dir: Option<PathBuf>,
    /// HTTP address of the server; port 0 picks a free one.
    #[arg(long)]
    http: Option<SocketAddr>,
    /// Zenoh endpoints the server listens on (the simulated camera connects to them).
    #[arg(long = "zenoh-listen")]
    zenoh_listen: Vec<String>,
    /// Stop the server when the simulated session ends, instead of serving on.
    #[arg(long)]
    exit: bool,
}

fn parse_part_class(s: &str) -> Result<vrgps_protocol::PartClass, String> {
    vrgps_protocol::PartClass::ALL.into_iter().find(|c| c.name() == s).ok_or_else(|| {
        format!("unknown part class {s:?}: use lid, lid-thin, lid-book, handle, door or drawer")
    })
}

#[derive(Debug, clap::Args)]
struct ServeArgs {
    /// A TOML file layered over the embedded defaults (config/default.toml).
    #[arg(long, env = "VRGPS_CONFIG")]
    config: Option<PathBuf>,
    /// Where episodes and the catalog are written.
    #[arg(long)]
    data_dir: Option<PathBuf>,
    /// HTTP address (API, page, /healthz, /metrics, headset WebSocket); port 0 picks one.
    #[arg(long)]
    http: Option<SocketAddr>,
    /// Zenoh endpoint to listen on, `tcp/HOST:PORT`; repeat for several. Replaces the config's list.
    #[arg(long = "zenoh-listen")]
    zenoh_listen: Vec<String>,
    /// Zenoh endpoint to connect to, `tcp/HOST:PORT`; repeat for several. Replaces the config's list.
    #[arg(long = "zenoh-connect")]
    zenoh_connect: Vec<String>,
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    let filter =
        EnvFilter::try_from_env("VRGPS_LOG").unwrap_or_else(|_| EnvFilter::new("info,zenoh=warn"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let runtime = tokio::runtime::Runtime::new().context("starting the async runtime")?;
    match cli.command {
        Command::Serve(args) => runtime.block_on(serve(args)),
        Command::Simulate(args) => runtime.block_on(simulate(args)),
        Command::Demo(args) => runtime.block_on(demo(args)),
        Command::ImportRealsense(args) => runtime.block_on(import_realsense(args)),
        Command::Verify { file, max_chunk_mib } => verify(&file, &limits(max_chunk_mib)),
        Command::Recover { file, out, max_chunk_mib } => {
            recover(&file, out, &limits(max_chunk_mib))
        }
        Command::Relabel { episode, config, data_dir, latest_calibration } => {
            relabel(&episode, config, data_dir, latest_calibration)
        }
        Command::Eval { predictions, ground_truth } => eval(&predictions, &ground_truth),
        Command::User(command) => user(command),
        Command::Audit(command) => {
            if !audit(command)? {
                std::process::exit(1);
            }
            Ok(())
        }
        Command::Export(args) => export(*args),
        Command::RecordSession { out, rig, seconds, idle_s, zenoh_connect, zenoh_listen, tls } => {
            let zenoh = tls.settings(zenoh_listen, zenoh_connect);
            runtime.block_on(record_session(&out, &rig, seconds, idle_s, zenoh))
        }
        Command::Credentials(command) => credentials(command),
        Command::Calibrate { session, rig, board, square_mm, data_dir, config, dry_run } => {
            calibrate(&session, &rig, &board, square_mm, data_dir, config, dry_run)
        }
    }
}

async fn serve(args: ServeArgs) -> anyhow::Result<()> {
    let overrides = Overrides {
        data_dir: args.data_dir,
        http_listen: args.http,
        zenoh_listen: (!args.zenoh_listen.is_empty()).then_some(args.zenoh_listen),
        zenoh_connect: (!args.zenoh_connect.is_empty()).then_some(args.zenoh_connect),
    };
    let config = Config::load(args.config.as_deref(), &overrides)?;
    tracing::info!(data_dir = %config.data_dir.display(), zenoh_listen = ?config.zenoh.listen, "starting vrgps serve");
    vrgps_server::run(config, shutdown_signal()).await.context("vrgps serve")
}

fn rig_options(
    session: &SessionArgs,
    rig: String,
    token: String,
    server: SocketAddr,
    zenoh: vrgps_transport::ZenohSettings,
) -> vrgps_sim::rig::RigOptions {
    vrgps_sim::rig::RigOptions {
        rig,
        token,
        server,
        zenoh,
        real_time: !session.fast,
        truth_dir: session.truth.clone(),
        headset: !session.camera_only,
        camera: !session.headset_only,
    }
}

async fn simulate(args: SimulateArgs) -> anyhow::Result<()> {
    let zenoh = args.tls.settings(Vec::new(), args.zenoh_connect.clone());
    let options = rig_options(&args.session, args.rig, args.token, args.server, zenoh);
    tracing::info!(
        class = args.session.class.name(),
        seed = args.session.seed,
        "simulated rig starting"
    );
    let report = vrgps_sim::rig::run(args.session.config()?, args.session.kind(), options)
        .await
        .context("simulated rig")?;
    println_json(&report)
}

async fn import_realsense(args: ImportArgs) -> anyhow::Result<()> {
    use vrgps_protocol::{Message, MessageType};
    use vrgps_transport::{Source, host_now_ns, matched_publisher, stream_key};

    vrgps_transport::validate_rig_id(&args.rig)?;
    let mut recording = vrgps_realsense::Recording::open(&args.file)?;
    // As the camera node does: an unregistered recording that cannot be placed in colour is
    // refused with one line and exit 2, before anything is published.
    if let Err(e @ vrgps_realsense::RealsenseError::NoExtrinsics) = recording.camera_info(0) {
        eprintln!("vrgps import-realsense: {}: {e}", args.file.display());
        std::process::exit(2);
    }
    let settings = args.tls.settings(Vec::new(), args.zenoh_connect.clone());
    let session = vrgps_transport::open(&settings).await?;
    let wait = std::time::Duration::from_secs(15);
    let key = |kind| stream_key(&args.rig, Source::Camera, kind);
    let info_pub = matched_publisher(&session, key(MessageType::CameraInfo), wait).await?;
    let frame_pub = matched_publisher(&session, key(MessageType::RgbdFrame), wait).await?;
    if args.zenoh_connect.len() > 1 {
        // The first match may be any one of them: let the others declare too.
        tokio::time::sleep(std::time::Duration::from_millis(500)).await;
    }
    tracing::info!(file = %args.file.display(), rig = args.rig, "importing recording");
    let (mut frames, mut info_sent_for, mut first) = (0u64, None, None);
    let started = std::time::Instant::now();
    while let Some(frame) = recording.next_frame(host_now_ns())? {
        // CameraInfo first, and again whenever the frames' time source changes.
        let source = recording.time_source();
        if info_sent_for != Some(source) {
            info_sent_for = Some(source);
            put(&info_pub, &Message::CameraInfo(recording.camera_info(host_now_ns())?)).await?;
        }
        if args.realtime {
            let t0 = *first.get_or_insert(frame.host_ns);
            let due = std::time::Duration::from_nanos((frame.host_ns - t0).max(0) as u64);
            tokio::time::sleep(due.saturating_sub(started.elapsed())).await;
        }
        put(&frame_pub, &Message::RgbdFrame(frame)).await?;
        frames += 1;
    }
    session.close().await.map_err(|e| anyhow::anyhow!("zenoh close: {e}"))?;
    let report = serde_json::json!({
        "frames": frames,
        "unpaired": recording.unpaired(),
        "time_source": info_sent_for,
    });
    tracing::info!(%report, "recording imported");
    println_json(&report)?;
    Ok(())
}

async fn record_session(
    out: &std::path::Path,
    rig: &str,
    seconds: f64,
    idle_s: f64,
    settings: vrgps_transport::ZenohSettings,
) -> anyhow::Result<()> {
    vrgps_transport::validate_rig_id(rig)?;
    let stem = out
        .file_name()
        .and_then(|n| n.to_str())
        .and_then(|n| n.strip_suffix(".mcap"))
        .context("the output must be a .mcap file")?;
    let dir =
        out.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(std::path::Path::new("."));
    let session = vrgps_transport::open(&settings).await?;
    let key = format!("vrgps/rig/{rig}/**");
    let subscriber = session
        .declare_subscriber(key.as_str())
        .await
        .map_err(|e| anyhow::anyhow!("subscribing to {key}: {e}"))?;
    let now = vrgps_transport::host_now_ns();
    let facts = vrgps_storage::EpisodeFacts {
        episode_id: stem.to_owned(),
        rig: rig.to_owned(),
        take: 0,
        object_id: "calibration-board".into(),
        part_class: "calibration".into(),
        view_index: 0,
        annotator: String::new(),
        camera_serial: String::new(),
        headset_device: String::new(),
        started_host_ns: now,
        calibration_id: String::new(),
    };
    let options = vrgps_storage::WriterOptions::new(std::time::Duration::from_secs(1), true, true);
    let mut writer = vrgps_storage::EpisodeWriter::create(dir, &facts, "", None, &options)?;
    tracing::info!(key, file = %out.display(), "recording session");
    let deadline = tokio::time::Instant::now() + std::time::Duration::from_secs_f64(seconds);
    let (mut got, mut rejected) = (0u64, 0u64);
    loop {
        let wait = if got == 0 {
            deadline - tokio::time::Instant::now()
        } else {
            std::time::Duration::from_secs_f64(idle_s)
                .min(deadline.saturating_duration_since(tokio::time::Instant::now()))
        };
        let sample = match tokio::time::timeout(wait, subscriber.recv_async()).await {
            Ok(Ok(sample)) => sample,
            Ok(Err(e)) => anyhow::bail!("zenoh: {e}"),
            Err(_) => break,
        };
        let bytes = bytes::Bytes::from(sample.payload().to_bytes().into_owned());
        match vrgps_protocol::decode(bytes) {
            Ok(message) => {
                writer.write(vrgps_transport::host_now_ns(), &message)?;
                got += 1;
            }
            Err(e) => {
                rejected += 1;
                tracing::warn!(key = %sample.key_expr(), "not a protocol frame: {e}");
            }
        }
    }
    let finished = writer.finish()?;
    println_json(&serde_json::json!({
        "file": finished.path, "messages": got, "rejected": rejected,
        "frames": finished.stats.frames, "size_bytes": finished.size_bytes,
    }))
}

fn calibrate(
    session: &std::path::Path,
    rig: &str,
    board: &str,
    square_mm: f64,
    data_dir: Option<PathBuf>,
    config: Option<PathBuf>,
    dry_run: bool,
) -> anyhow::Result<()> {
    vrgps_transport::validate_rig_id(rig)?;
    let inner = board
        .split_once('x')
        .and_then(|(a, b)| Some((a.trim().parse::<u32>().ok()?, b.trim().parse::<u32>().ok()?)))
        .filter(|(a, b)| *a >= 2 && *b >= 2)
        .with_context(|| format!("--board {board}: give inner corners as COLSxROWS, e.g. 9x7"))?;
    let spec = vrgps_segment::BoardSpec { inner, square_m: square_mm / 1000.0 };
    let take = vrgps_storage::read_take(session)?;
    let (views, camera) =
        vrgps_segment::session_views(&take.messages, &vrgps_segment::StillLimits::default());
    let camera = camera.context("the session has no CameraInfo")?;
    let mut observations = Vec::new();
    for view in &views {
        if let Some(o) = vrgps_segment::observe(view, &spec, &camera)? {
            observations.push(o);
        }
    }
    tracing::info!(still = views.len(), board_found = observations.len(), "calibration views");
    let overrides = vrgps_server::Overrides { data_dir, ..Default::default() };
    let config = Config::load(config.as_deref(), &overrides)?;
    let c = &config.calibration;
    let limits = vrgps_segment::CalibrationLimits {
        min_views: c.min_views,
        max_validation_px: c.max_validation_px,
        max_rotation_deg: c.max_rotation_deg,
        max_translation_mm: c.max_translation_mm,
    };
    let result = vrgps_segment::calibrate(observations, &spec, &camera, &limits);
    let c = match result {
        Ok(c) => c,
        Err(e) => {
            println_json(&serde_json::json!({
                "accepted": false, "reason": e.to_string(), "still_views": views.len(),
            }))?;
            std::process::exit(1);
        }
    };
    let now = vrgps_transport::host_now_ns();
    let id = format!("{rig}-cal-{}", now / 1_000_000);
    let report = serde_json::json!({
        "accepted": true, "id": id, "rig": rig, "still_views": views.len(), "limits": limits,
        "calibration": c,
        "opencv_methods": c.methods.iter().map(|(m, x, px)| serde_json::json!({
            "method": m, "reprojection_px": px,
            "translation_m": x.translation.vector.as_slice(),
            "rotation_vector_rad": x.rotation.scaled_axis().as_slice(),
        })).collect::<Vec<_>>(),
    });
    if !dry_run {
        let mut catalog = vrgps_storage::Catalog::connect(&config.catalog_location()?)?;
        catalog.add_calibration(&vrgps_storage::StoredCalibration {
            id: id.clone(),
            rig: rig.to_owned(),
            created_ns: now,
            translation_m: c.camera_from_headset_translation_m,
            rotation_vector_rad: c.camera_from_headset_rotation_rad,
            rotation_residual_deg: c.rotation_residual_deg,
            translation_residual_mm: c.translation_residual_mm,
            report_json: report.to_string(),
        })?;
    }
    println_json(&report)
}

/// Reads a JSON Lines file of `T`, naming the line of any error.
fn read_jsonl<T: serde::de::DeserializeOwned>(path: &std::path::Path) -> anyhow::Result<Vec<T>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    text.lines()
        .enumerate()
        .filter(|(_, line)| !line.trim().is_empty())
        .map(|(i, line)| {
            serde_json::from_str(line)
                .with_context(|| format!("{}, line {}: not a valid record", path.display(), i + 1))
        })
        .collect()
}

fn eval(predictions: &std::path::Path, ground_truth: &std::path::Path) -> anyhow::Result<()> {
    use vrgps_label::metrics::{Prediction, TruthSample, evaluate};
    let truth: Vec<TruthSample> = read_jsonl(ground_truth)?;
    let predicted: Vec<Prediction> = read_jsonl(predictions)?;
    println_json(&evaluate(&truth, &predicted))
}

fn role(name: &str) -> anyhow::Result<vrgps_storage::Role> {
    vrgps_storage::Role::from_name(name)
        .with_context(|| format!("unknown role {name:?}: annotator, reviewer or admin"))
}

fn user(command: UserCommand) -> anyhow::Result<()> {
    use std::io::Write as _;
    use vrgps_server::review;
    let api = |e: vrgps_server::http::ApiError| anyhow::anyhow!("{}", e.message());
    let mut out = std::io::stdout().lock();
    match command {
        UserCommand::Add { name, role: r, valid_days, at } => {
            let r = role(&r)?;
            let token = review::add_user_for(&mut at.open()?, &name, r, valid_days, "cli")
                .map_err(|e| match e.status().as_u16() {
                    409 => anyhow::anyhow!(
                        "user {name} exists: `vrgps user rekey {name}` gives them a new token"
                    ),
                    _ => api(e),
                })?;
            writeln!(out, "{token}")?;
        }
        UserCommand::Rekey { name, role: r, valid_days, at } => {
            let r = r.as_deref().map(role).transpose()?;
            let token =
                review::rekey_user(&mut at.open()?, &name, r, valid_days, "cli").map_err(api)?;
            writeln!(out, "{token}")?;
        }
        UserCommand::Remove { name, at } => {
            review::remove_user(&mut at.open()?, &name, "cli").map_err(api)?;
        }
        UserCommand::List { at } => {
            for u in at.open()?.users()? {
                let expires = u.expires_ns.map_or("never".to_owned(), utc_time);
                writeln!(out, "{}\t{}\t{expires}", u.name, u.role.name())?;
            }
        }
    }
    Ok(())
}

/// A host-clock time in UTC, `YYYY-MM-DDTHH:MM:SSZ`.
fn utc_time(ns: i64) -> String {
    let secs = ns.div_euclid(1_000_000_000);
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    // Civil date from days since 1970-01-01 (Howard Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

/// Whether the audit log and the catalog agree.
fn audit(command: AuditCommand) -> anyhow::Result<bool> {
    match command {
        AuditCommand::Verify { head, at } => {
            let head = head
                .map(|h| -> anyhow::Result<vrgps_storage::AuditHead> {
                    let (seq, hash) = h.split_once(':').context("--head is SEQ:HASH")?;
                    Ok(vrgps_storage::AuditHead {
                        seq: seq.parse().context("--head's SEQ is a number")?,
                        hash: hash.to_ascii_lowercase(),
                    })
                })
                .transpose()?;
            let report = at.open()?.verify_audit(head.as_ref())?;
            println_json(&report)?;
            for p in &report.problems {
                eprintln!("{}", p.what);
            }
            Ok(report.ok())
        }
    }
}

/// Where `vrgps export` reads episodes: the data directory, and for what is not there (a
/// hub, or a rig that removed its uploaded copies) the lab's store, chunk by chunk.
struct EpisodeFiles {
    data_dir: PathBuf,
    store: Option<(vrgps_store::EpisodeStore, tokio::runtime::Runtime)>,
}

impl EpisodeFiles {
    fn new(config: &Config) -> anyhow::Result<EpisodeFiles> {
        let store = match vrgps_store::EpisodeStore::open(&config.store)? {
            Some(store) => {
                let runtime = tokio::runtime::Builder::new_multi_thread()
                    .worker_threads(2)
                    .enable_all()
                    .build()
                    .context("starting the store's runtime")?;
                Some((store, runtime))
            }
            None => None,
        };
        Ok(EpisodeFiles { data_dir: config.data_dir.clone(), store })
    }
}

impl vrgps_export::EpisodeFiles for EpisodeFiles {
    fn open(
        &self,
        episode: &vrgps_export::SourceEpisode,
    ) -> Result<vrgps_storage::FrameStream, vrgps_export::ExportError> {
        let local = self.data_dir.join(&episode.file_path);
        match &self.store {
            Some((store, runtime)) if !local.is_file() => {
                let key = store.key(&episode.file_path);
                let remote =
                    vrgps_store::RemoteEpisode::open(store, &key, runtime.handle().clone())
                        .map_err(|e| vrgps_export::ExportError::Episode {
                            episode: episode.id.clone(),
                            reason: e.to_string(),
                        })?;
                Ok(vrgps_storage::stream_frames_from(std::sync::Arc::new(remote))?)
            }
            _ => Ok(vrgps_storage::stream_frames(&local)?),
        }
    }
}

fn export(args: ExportArgs) -> anyhow::Result<()> {
    let overrides =
        vrgps_server::Overrides { data_dir: args.data_dir.clone(), ..Default::default() };
    let config = Config::load(args.config.as_deref(), &overrides)?;
    let format = match args.format.as_str() {
        "webdataset" => vrgps_export::Format::Webdataset,
        "folder" => vrgps_export::Format::Folder,
        "rerun" => return export_rerun(&config, args.episode.as_deref(), &args.out),
        other => anyhow::bail!("unknown export format {other:?}: webdataset, folder or rerun"),
    };
    anyhow::ensure!(args.episode.is_none(), "an episode is given only with --format rerun");
    let shares: Vec<f64> = args
        .split
        .split(',')
        .map(|v| v.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("--split {:?}: three numbers, train,val,test", args.split))?;
    let [train, val, test] = shares[..] else {
        anyhow::bail!("--split {:?}: three numbers, train,val,test", args.split);
    };
    let options = vrgps_export::ExportOptions {
        format,
        filter: vrgps_storage::EpisodeFilter {
            review: (args.review != "any").then_some(args.review),
            state: args.state,
            part_class: args.part_class,
            object: args.object,
            annotator: args.annotator,
            rig: args.rig,
            from_ns: args.from_ns,
            to_ns: args.to_ns,
            min_qa: args.min_qa,
            max_qa: args.max_qa,
            flag: args.flag,
            text: args.text,
        },
        seed: args.seed,
        split: vrgps_export::SplitShares { train, val, test },
        crop_px: args.crop,
        points: args.points,
        shard_frames: args.shard_frames,
        threads: args.threads,
        keep_without_p: args.keep_without_p,
    };
    let out_url = args.out.to_string_lossy().into_owned();
    let into_store = out_url.starts_with("s3://");
    let share = vrgps_export::Share { worker: args.worker, workers: args.workers };
    let staging = match (&args.staging, into_store) {
        (Some(dir), _) => dir.clone(),
        (None, true) => {
            let name: String = out_url
                .trim_start_matches("s3://")
                .chars()
                .map(|c| if c.is_ascii_alphanumeric() { c } else { '-' })
                .collect();
            config
                .data_dir
                .join("export-staging")
                .join(format!("{name}-{}of{}", share.worker, share.workers))
        }
        (None, false) => args.out.clone(),
    };
    std::fs::create_dir_all(&staging).with_context(|| format!("{}", staging.display()))?;
    let destination = if into_store {
        let settings = vrgps_store::StoreSettings { url: out_url.clone(), ..config.store.clone() };
        let store = vrgps_store::EpisodeStore::open(&settings)?
            .context("--out s3://BUCKET/PREFIX names no bucket")?;
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .context("starting the store's runtime")?;
        runtime.block_on(store.check("export"))?;
        let handle = runtime.handle().clone();
        Some((dataset_store::StoreDestination::new(store, handle), runtime))
    } else {
        None
    };
    let bar = indicatif::ProgressBar::new(0);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:30} {pos}/{len} frames · {per_sec} · {eta} left · {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let catalog = config.catalog_location()?;
    let files = EpisodeFiles::new(&config)?;
    let mut show = |p: &vrgps_export::Progress| {
        bar.set_length(p.frames_total);
        bar.set_position(p.frames_done);
        bar.set_message(format!(
            "{} samples · shard {}/{}",
            p.samples, p.shards_done, p.shards_total
        ));
    };
    let report = match &destination {
        Some((dest, _)) => {
            let report = vrgps_export::export_share_to(
                &catalog, &files, &staging, dest, &options, share, &mut show,
            );
            // A run refused before it made anything leaves no empty staging folder.
            let report = report.inspect_err(|_| {
                let _ = std::fs::remove_dir(&staging);
            })?;
            // Every shard of this run is in the store: the staging folder has done its job.
            std::fs::remove_dir_all(&staging)
                .with_context(|| format!("removing {}", staging.display()))?;
            report
        }
        None => vrgps_export::export_share(&catalog, &files, &staging, &options, share, &mut show)?,
    };
    bar.finish_and_clear();
    use std::io::Write as _;
    let Some(m) = &report.manifest else {
        writeln!(
            std::io::stdout(),
            "worker {} of {}: {} shards written, {} resumed, of {} in the plan; once every \
             worker is done, `vrgps export` with the same options and no --worker writes \
             the manifest",
            args.worker,
            args.workers,
            report.written,
            report.resumed,
            report.shards
        )?;
        return Ok(());
    };
    let count = |s: vrgps_export::Split| m.splits.get(&s).map_or(0, |c| c.samples);
    writeln!(
        std::io::stdout(),
        "exported {} samples from {} episodes into {} (train {}, val {}, test {}); {} shards written, {} resumed",
        m.samples,
        m.episodes.len(),
        args.out.display(),
        count(vrgps_export::Split::Train),
        count(vrgps_export::Split::Val),
        count(vrgps_export::Split::Test),
        report.written,
        report.resumed,
    )?;
    if !m.skipped.is_empty() {
        let skipped: Vec<String> = m.skipped.iter().map(|(why, n)| format!("{why} {n}")).collect();
        writeln!(std::io::stdout(), "frames without a sample: {}", skipped.join(", "))?;
    }
    Ok(())
}

#[cfg(feature = "rerun")]
fn export_rerun(config: &Config, episode: Option<&str>, out: &Path) -> anyhow::Result<()> {
    let data_dir = &config.data_dir;
    let episode = episode.context("--format rerun needs an episode: an id or an .mcap file")?;
    let as_file = PathBuf::from(episode);
    let (path, source) = if as_file.is_file() {
        let id = as_file.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
        let source = vrgps_export::SourceEpisode {
            id: id.trim_end_matches(".mcap").to_owned(),
            object_id: String::new(),
            part_class: String::new(),
            file_path: as_file.display().to_string(),
            sha256: String::new(),
            frames: 0,
            trims: Vec::new(),
            qa_flags: Vec::new(),
            qa_score: None,
            annotator: String::new(),
        };
        (as_file, source)
    } else {
        let options = vrgps_export::ExportOptions {
            filter: vrgps_storage::EpisodeFilter::default(),
            ..Default::default()
        };
        let source = vrgps_export::source_episodes(&config.catalog_location()?, &options)?
            .into_iter()
            .find(|e| e.id == episode)
            .with_context(|| format!("no episode {episode} in {}", data_dir.display()))?;
        (data_dir.join(&source.file_path), source)
    };
    let report = vrgps_export::rerun_export::episode_to_rrd(&path, source, out)?;
    use std::io::Write as _;
    writeln!(
        std::io::stdout(),
        "wrote {} ({} frames, {} with labels and object points)",
        out.display(),
        report.frames,
        report.labelled
    )?;
    Ok(())
}

#[cfg(not(feature = "rerun"))]
fn export_rerun(_: &Config, _: Option<&str>, _: &Path) -> anyhow::Result<()> {
    anyhow::bail!(
        "this vrgps was built without Rerun: build it with `cargo build --features rerun`"
    )
}

fn relabel(
    episode: &str,
    config: Option<PathBuf>,
    data_dir: Option<PathBuf>,
    latest_calibration: bool,
) -> anyhow::Result<()> {
    let overrides = vrgps_server::Overrides { data_dir, ..Default::default() };
    let config = Config::load(config.as_deref(), &overrides)?;
    let mut settings = vrgps_server::labelling::LabelSettings::from_config(&config);
    let as_file = PathBuf::from(episode);
    let (path, catalog_row) = if as_file.is_file() {
        anyhow::ensure!(!latest_calibration, "--latest-calibration needs an episode id");
        (as_file, None)
    } else {
        let catalog = vrgps_storage::Catalog::connect(&config.catalog_location()?)?;
        let row = catalog
            .episode(episode)?
            .with_context(|| format!("no file {episode} and no such episode in the catalog"))?;
        if latest_calibration {
            let c = catalog
                .latest_calibration(&row.rig)?
                .with_context(|| format!("rig {} has no stored calibration", row.rig))?;
            settings.camera_from_headset =
                vrgps_geometry::Iso3::new(c.translation_m.into(), c.rotation_vector_rad.into());
            settings.calibration_source = format!("vrgps calibrate {}", c.id);
            settings.override_file_calibration = true;
        }
        (config.data_dir.join(&row.file_path), Some((catalog, row.id)))
    };
    let (size, sha256, summary) = vrgps_server::labelling::label_episode(&path, &settings)?;
    if let Some((mut catalog, id)) = catalog_row {
        let json = serde_json::to_string(&summary)?;
        let flags = summary.qa.flags().join(",");
        catalog.set_labels(&id, &summary.record(size, &sha256, &json, &flags))?;
    }
    println_json(&serde_json::json!({
        "file": path, "size_bytes": size, "sha256": sha256, "labels": summary,
    }))
}

fn limits(max_chunk_mib: u64) -> vrgps_storage::Limits {
    vrgps_storage::Limits { max_chunk_bytes: max_chunk_mib.saturating_mul(1 << 20) }
}

fn verify(file: &std::path::Path, limits: &vrgps_storage::Limits) -> anyhow::Result<()> {
    let report = vrgps_storage::verify_with(file, limits)?;
    println_json(&report)?;
    if !report.problems.is_empty() {
        anyhow::bail!("{} fails verification: {}", file.display(), report.problems.join("; "));
    }
    Ok(())
}

fn recover(
    file: &std::path::Path,
    out: Option<PathBuf>,
    limits: &vrgps_storage::Limits,
) -> anyhow::Result<()> {
    let out = out.unwrap_or_else(|| {
        let name = file.to_string_lossy();
        match name.strip_suffix(".part") {
            Some(stem) => PathBuf::from(stem),
            None => PathBuf::from(format!("{name}.recovered.mcap")),
        }
    });
    let report = match vrgps_storage::recover_with(file, &out, limits) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("vrgps recover: {e}");
            std::process::exit(1);
        }
    };
    let verified = vrgps_storage::verify_with(&out, limits)?;
    println_json(&serde_json::json!({ "out": out, "recovered": report, "verified": verified }))?;
    if !verified.problems.is_empty() {
        // What was kept is whole but not an episode (a take torn before its first frame).
        let _ = std::fs::remove_file(&out);
        eprintln!(
            "vrgps recover: {}: nothing usable: what verifies is not an episode: {}",
            file.display(),
            verified.problems.join("; ")
        );
        std::process::exit(1);
    }
    if report.lost {
        eprintln!(
            "vrgps recover: {} recovered with loss ({} frames kept, {} chunks kept, {} dropped; {})",
            out.display(),
            report.stats.frames,
            report.chunks_kept,
            report.chunks_dropped,
            report.stopped_because.as_deref().unwrap_or("records left out")
        );
        std::process::exit(3);
    }
    Ok(())
}

fn println_json(value: &impl serde::Serialize) -> anyhow::Result<()> {
    use std::io::Write as _;
    let mut stdout = std::io::stdout().lock();
    serde_json::to_writer(&mut stdout, value)?;
    writeln!(stdout)?;
    Ok(())
}

async fn put(
    publisher: &zenoh::pubsub::Publisher<'static>,
    message: &vrgps_protocol::Message,
) -> anyhow::Result<()> {
    let bytes = vrgps_protocol::encode(message).context("encoding")?;
    publisher.put(bytes::Bytes::from(bytes)).await.map_err(|e| anyhow::anyhow!("zenoh put: {e}"))
}

async fn demo(args: DemoArgs) -> anyhow::Result<()> {
    let overrides = Overrides {
        data_dir: args.data_dir,
        http_listen: args.http,
        zenoh_listen: (!args.zenoh_listen.is_empty()).then_some(args.zenoh_listen),
        zenoh_connect: None,
    };
    let config = Config::load(args.config.as_deref(), &overrides)?;
    let (rig, token) = config
        .rigs
        .iter()
        .next()
        .map(|(id, rig)| (id.clone(), rig.token.clone()))
        .context("the configuration has no rig to simulate")?;
    let zenoh_connect = config.zenoh.listen.clone();
    let server = vrgps_server::Server::bind(config).await?;
    let http = server.http_addr();
    tracing::info!("http listening on {http}");
    let stop = std::sync::Arc::new(tokio::sync::Notify::new());
    let stopped = stop.clone();
    let serving = tokio::spawn(server.run(async move {
        tokio::select! {
            () = shutdown_signal() => {}
            () = stopped.notified() => {}
        }
    }));
    let zenoh = ZenohTlsArgs::default().settings(Vec::new(), zenoh_connect);
    let options = rig_options(&args.session, rig, token, http, zenoh);
    let report = vrgps_sim::rig::run(args.session.config()?, args.session.kind(), options)
        .await
        .context("simulated rig")?;
    println_json(&report)?;
    if args.exit {
        stop.notify_one();
    } else {
        tracing::info!(
            "simulated session done; serving on (Ctrl-C to stop): curl http://{http}/metrics"
        );
    }
    serving.await.context("server task")??;
    Ok(())
}

/// Resolves on Ctrl-C or SIGTERM.
fn shutdown_signal() -> impl std::future::Future<Output = ()> + Send + 'static {
    // The handlers are installed now, not when the future is first polled: a SIGTERM that
    // arrives while the server is still starting is a graceful stop, not a kill.
    #[cfg(unix)]
    let signals = {
        use tokio::signal::unix::{SignalKind, signal};
        let install = |kind: SignalKind, name: &str| match signal(kind) {
            Ok(s) => Some(s),
            Err(e) => {
                tracing::error!("cannot listen for {name}: {e}");
                None
            }
        };
        (install(SignalKind::interrupt(), "Ctrl-C"), install(SignalKind::terminate(), "SIGTERM"))
    };
    async move {
        #[cfg(unix)]
        {
            let (int, term) = signals;
            let wait = |s: Option<tokio::signal::unix::Signal>| async move {
                match s {
                    Some(mut s) => {
                        s.recv().await;
                    }
                    None => std::future::pending::<()>().await,
                }
            };
            tokio::select! {
                () = wait(int) => tracing::info!("Ctrl-C received"),
                () = wait(term) => tracing::info!("SIGTERM received"),
            }
        }
        #[cfg(not(unix))]
        {
            if let Err(e) = tokio::signal::ctrl_c().await {
                tracing::error!("cannot listen for Ctrl-C: {e}");
                std::future::pending::<()>().await;
            }
            tracing::info!("Ctrl-C received");
        }
    }
}
