//! `vrgps`: the command-line entry point. Each subcommand parses its flags and hands over
//! to a library crate; nothing else lives here.

use std::net::SocketAddr;
use std::path::PathBuf;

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

/// Resolves on Ctrl-C or SIGTERM.
async fn shutdown_signal() {
    let ctrl_c = async {
        if let Err(e) = tokio::signal::ctrl_c().await {
            tracing::error!("cannot listen for Ctrl-C: {e}");
            std::future::pending::<()>().await;
        }
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(e) => {
                tracing::error!("cannot listen for SIGTERM: {e}");
                std::future::pending::<()>().await;
            }
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        () = ctrl_c => tracing::info!("Ctrl-C received"),
        () = term => tracing::info!("SIGTERM received"),
    }
}
