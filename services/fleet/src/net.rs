//! Command-line flags shared by every process that opens a zenoh session, and Ctrl-C.

use std::path::PathBuf;

use anyhow::Context;
use tokio_util::sync::CancellationToken;
use transport::{Mode, Overrides, SessionOptions, ZenohConfigFile};

/// `--zenoh-config`, `--mode`, `--connect`, `--listen`, `--multicast-scouting`.
#[derive(Debug, Clone, clap::Args)]
pub struct SessionArgs {
    /// A standard zenoh JSON5 configuration (as `zenohd -c` reads); the flags below override
    /// what they name, and the file overrides this process's defaults.
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// Zenoh mode of this process.
    #[arg(long, value_enum)]
    pub mode: Option<ModeArg>,
    /// Endpoint to connect to (repeatable), e.g. `tcp/192.168.1.10:7447`.
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Endpoint to listen on (repeatable), e.g. `tcp/0.0.0.0:7447`.
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Turn multicast scouting on (off by default).
    #[arg(long)]
    pub multicast_scouting: bool,
}

/// Zenoh mode on the command line.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum ModeArg {
    /// Peer.
    Peer,
    /// Client of a router.
    Client,
    /// Router.
    Router,
}

impl SessionArgs {
    /// The options: `default` (this process's defaults), the `--zenoh-config` file over it,
    /// the flags over both (see `transport` for the order).
    pub fn options(&self, default: SessionOptions) -> anyhow::Result<SessionOptions> {
        let file = load_zenoh_config(self.zenoh_config.as_deref())?;
        let overrides = Overrides {
            mode: self.mode.map(|mode| match mode {
                ModeArg::Peer => Mode::Peer,
                ModeArg::Client => Mode::Client,
                ModeArg::Router => Mode::Router,
            }),
            connect: (!self.connect.is_empty()).then(|| self.connect.clone()),
            listen: (!self.listen.is_empty()).then(|| self.listen.clone()),
            multicast_scouting: self.multicast_scouting.then_some(true),
        };
        Ok(SessionOptions { overrides, ..default.with_zenoh_config(file) })
    }
}

/// Reads `--zenoh-config FILE`, if given.
pub fn load_zenoh_config(
    path: Option<&std::path::Path>,
) -> anyhow::Result<Option<ZenohConfigFile>> {
    path.map(|path| {
        ZenohConfigFile::load(path).with_context(|| format!("--zenoh-config {}", path.display()))
    })
    .transpose()
}

/// Default router endpoint of the multi-process layout.
pub const DEFAULT_ROUTER_ENDPOINT: &str = "tcp/127.0.0.1:7447";

/// A token cancelled on Ctrl-C (or SIGTERM).
pub fn shutdown_on_signal() -> CancellationToken {
    let token = CancellationToken::new();
    let cancel = token.clone();
    tokio::spawn(async move {
        let ctrl_c = tokio::signal::ctrl_c();
        #[cfg(unix)]
        {
            let mut term =
                match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
                    Ok(term) => term,
                    Err(error) => {
                        tracing::warn!(%error, "no SIGTERM handler; Ctrl-C only");
                        let _ = ctrl_c.await;
                        cancel.cancel();
                        return;
                    }
                };
            tokio::select! {
                _ = ctrl_c => {}
                _ = term.recv() => {}
            }
        }
        #[cfg(not(unix))]
        let _ = ctrl_c.await;
        tracing::info!("shutting down");
        cancel.cancel();
    });
    token
}
