//! Command-line flags shared by every process that opens a zenoh session, and Ctrl-C.

use tokio_util::sync::CancellationToken;
use transport::{Mode, SessionOptions};

/// `--mode`, `--connect`, `--listen`, `--multicast-scouting`.
#[derive(Debug, Clone, clap::Args)]
pub struct SessionArgs {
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
    /// The options, with `default` filling what the flags leave out (no endpoints at all
    /// means the default's endpoints).
    pub fn options(&self, default: SessionOptions) -> SessionOptions {
        let mode = match self.mode {
            Some(ModeArg::Peer) => Mode::Peer,
            Some(ModeArg::Client) => Mode::Client,
            Some(ModeArg::Router) => Mode::Router,
            None => default.mode,
        };
        let explicit = !self.connect.is_empty() || !self.listen.is_empty();
        SessionOptions {
            mode,
            connect: if explicit { self.connect.clone() } else { default.connect },
            listen: if explicit { self.listen.clone() } else { default.listen },
            multicast_scouting: self.multicast_scouting,
        }
    }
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
