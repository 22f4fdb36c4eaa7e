//! `fleet router`: a plain zenoh router, what `zenohd` is without its plugins, so a
//! deployment needs nothing but this binary. It takes the same session flags as every other
//! process, `--zenoh-config` included; `zenohd -c FILE` reads the same files.

use transport::{SessionOptions, TransportError};

use crate::net::{SessionArgs, shutdown_on_signal};

/// Where `fleet router` listens unless told otherwise: every IPv4 interface on zenoh's port.
pub const DEFAULT_LISTEN: &str = "tcp/0.0.0.0:7447";

/// `fleet router`.
#[derive(Debug, clap::Args)]
pub struct RouterArgs {
    #[command(flatten)]
    session: SessionArgs,
}

pub async fn run_router(args: RouterArgs) -> anyhow::Result<()> {
    let options = args.session.options(SessionOptions::router(DEFAULT_LISTEN))?;
    let config = options.to_config()?;
    let mode = config.get_json("mode").unwrap_or_default();
    if mode.trim_matches('"') != "router" {
        anyhow::bail!("fleet router runs a zenoh router, but its configuration sets mode {mode}");
    }
    let listen = config.get_json("listen/endpoints").unwrap_or_default();
    // A list reads as `a, b`; zenoh's per-mode form stays as the file wrote it.
    let listen =
        serde_json::from_str::<Vec<String>>(&listen).map_or(listen, |list| list.join(", "));
    let session = match options.open().await {
        Ok(session) => session,
        // zenoh's message, without its source paths, names the endpoint and the cause.
        Err(TransportError::Open(message)) => {
            anyhow::bail!("starting the zenoh router on {listen}: {message}")
        }
        Err(error) => return Err(error.into()),
    };
    let shutdown = shutdown_on_signal();
    say!("fleet router: zenoh router {} listening on {listen}", session.zid());
    say!("Ctrl-C to stop.");
    shutdown.cancelled().await;
    session.close().await.map_err(|error| anyhow::anyhow!("closing zenoh session: {error}"))?;
    Ok(())
}
