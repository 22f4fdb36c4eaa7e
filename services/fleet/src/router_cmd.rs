//! `fleet router`: a plain zenoh router, what `zenohd` is without its plugins, so a
//! deployment needs nothing but this binary. It takes the same session flags as every other
//! process, `--zenoh-config` included; `zenohd -c FILE` reads the same files.

use anyhow::Context;
use transport::SessionOptions;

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
    let session = zenoh::open(config)
        .await
        .map_err(|error| anyhow::anyhow!("{error}"))
        .with_context(|| format!("starting the zenoh router on {listen}"))?;
    let shutdown = shutdown_on_signal();
    println!("fleet router: zenoh router {} listening on {listen}", session.zid());
    println!("Ctrl-C to stop.");
    shutdown.cancelled().await;
    session.close().await.map_err(|error| anyhow::anyhow!("closing zenoh session: {error}"))?;
    Ok(())
}
