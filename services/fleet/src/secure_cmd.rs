//! `fleet secure init`: writes a complete secure deployment (see the `secure` crate).

use std::path::PathBuf;

use anyhow::Context;
use proto::RobotId;
use secure::ProfileSpec;

/// `fleet secure`.
#[derive(Debug, clap::Args)]
pub struct SecureArgs {
    #[command(subcommand)]
    command: SecureCommand,
}

#[derive(Debug, clap::Subcommand)]
enum SecureCommand {
    /// Write a CA, certificates and passwords for the router, the coordinator, an observer
    /// and each robot, and one zenoh config per role (TLS with client certificates,
    /// user/password, access control at the router).
    Init(InitArgs),
}

#[derive(Debug, clap::Args)]
struct InitArgs {
    /// Directory to write into (created; must not hold a profile already).
    #[arg(long, value_name = "DIR")]
    dir: PathBuf,
    /// Comma-separated robot ids, one certificate and config each.
    #[arg(long, value_delimiter = ',', required = true, value_name = "r0,r1,…")]
    robots: Vec<String>,
    /// A DNS name or IP address clients reach the router by (repeatable; the router's
    /// certificate names them all; clients connect to the first).
    #[arg(long = "router-host", value_name = "HOST", default_values_t = ["127.0.0.1".to_owned(), "localhost".to_owned()])]
    router_hosts: Vec<String>,
    /// The router's TLS port.
    #[arg(long, default_value_t = secure::DEFAULT_PORT, allow_negative_numbers = true)]
    port: u16,
    /// The router's listen endpoint (default `tls/0.0.0.0:PORT`).
    #[arg(long, value_name = "ENDPOINT")]
    listen: Option<String>,
    /// Validity of the certificates, days.
    #[arg(long, default_value_t = secure::DEFAULT_VALID_DAYS, allow_negative_numbers = true)]
    days: u32,
    /// Sign with the CA of an earlier profile (its `ca.pem` and `ca-key.pem`) instead of a
    /// new one: certificate rotation without touching the other machines' CA.
    #[arg(long, value_name = "DIR")]
    ca: Option<PathBuf>,
}

pub fn run(args: SecureArgs) -> anyhow::Result<()> {
    let SecureCommand::Init(args) = args.command;
    let robots = args
        .robots
        .iter()
        .map(|id| RobotId::new(id.trim()))
        .collect::<Result<Vec<_>, _>>()
        .context("--robots")?;
    let spec = ProfileSpec {
        router_hosts: args.router_hosts,
        port: args.port,
        listen: args.listen,
        valid_days: args.days,
        existing_ca: args.ca,
        ..ProfileSpec::new(args.dir, robots)
    };
    let profile = secure::init(&spec, secure::OffsetDateTime::now_utc())
        .with_context(|| format!("writing the secure profile in {}", spec.dir.display()))?;
    say!("secure profile written to {}", profile.dir.display());
    say!("  router:      fleet router --zenoh-config {}", profile.router.display());
    say!("               (or: zenohd -c {})", profile.router.display());
    say!("               listens on {}", profile.listen_endpoint);
    say!("  coordinator: fleet coordinator --zenoh-config {}", profile.coordinator.display());
    for (id, path) in &profile.robots {
        say!("  robot {id}: fleet robot --id {id} --zenoh-config {}", path.display());
    }
    say!("  observer:    {} (read-only)", profile.observer.display());
    say!("clients connect to {}", profile.connect_endpoint);
    say!(
        "Copy each role's files (its .json5, .pem, -key.pem, and ca.pem) to its machine at the same path."
    );
    if spec.existing_ca.is_none() {
        say!("Keep ca-key.pem off the fleet: it is needed only to issue certificates.");
    }
    Ok(())
}
