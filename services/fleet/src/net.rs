//! Command-line flags shared by every process that opens a zenoh session, and Ctrl-C.

use std::future::Future;
use std::net::{SocketAddr, ToSocketAddrs};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::Context;
use tokio_util::sync::CancellationToken;
use transport::{Mode, Overrides, SessionOptions, ZenohConfigFile};
use zenoh::Session;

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
    /// Exit at once when no zenoh router answers, instead of waiting for it (a client
    /// session waits by default, trying again every 0.25 to 1 s, until Ctrl-C or SIGTERM).
    #[arg(long)]
    pub no_wait_for_router: bool,
}

/// The credentials a `--zenoh-config` file holds.
#[derive(Debug, Clone)]
pub struct Credentials {
    file: PathBuf,
    held: secure::Credentials,
}

impl Credentials {
    /// Refuses credentials that are another fleet role's than `accepted` (the role this
    /// process runs as first): the router's access control would deny the process
    /// everything, without a word.
    pub fn check(&self, accepted: &[secure::Role]) -> anyhow::Result<()> {
        secure::check_credentials(accepted, &self.held)
            .with_context(|| format!("--zenoh-config {}", self.file.display()))
    }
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

    /// The credentials of `--zenoh-config` (the secure profile's user name and client
    /// certificate), read once; `None` without the flag.
    pub fn credentials(&self, options: &SessionOptions) -> anyhow::Result<Option<Credentials>> {
        let Some(file) = &self.zenoh_config else { return Ok(None) };
        let config = options.to_config()?;
        let string = |key: &str| {
            config
                .get_json(key)
                .ok()
                .and_then(|json| serde_json::from_str::<Option<String>>(&json).ok())
                .flatten()
        };
        let certificate = string("transport/link/tls/connect_certificate").map(PathBuf::from);
        let held = secure::Credentials::new(string("transport/auth/usrpwd/user"), certificate);
        Ok(Some(Credentials { file: file.clone(), held }))
    }

    /// Refuses a `--zenoh-config` whose credentials are another fleet role's than `accepted`
    /// (the role this process runs as first): see [`Credentials::check`].
    pub fn check_credentials(
        &self,
        options: &SessionOptions,
        accepted: &[secure::Role],
    ) -> anyhow::Result<()> {
        match self.credentials(options)? {
            Some(credentials) => credentials.check(accepted),
            None => Ok(()),
        }
    }

    /// Opens the session of `options`: a client waits for its router unless
    /// `--no-wait-for-router` says otherwise. `None` when `shutdown` came first.
    pub async fn open(
        &self,
        options: &SessionOptions,
        shutdown: &CancellationToken,
    ) -> Result<Option<Session>, transport::TransportError> {
        if self.no_wait_for_router {
            unless_shut_down(shutdown, options.open()).await.transpose()
        } else {
            options.open_waiting(shutdown).await
        }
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

/// How long a process winding down waits for a part to finish by itself after a signal,
/// before it drops it (a robot task dropped mid-start-up stops its motors all the same).
pub const SHUTDOWN_GRACE: Duration = Duration::from_millis(1000);

/// How long closing one zenoh session may take at exit.
pub const SESSION_CLOSE_TIMEOUT: Duration = Duration::from_millis(300);

/// Sessions a signal closes before it tells anyone to stop ([`shutdown_on_signal_after`]).
///
/// A process hosting thousands of robots on one session registers it here: closing the
/// session drops every robot's zenoh entities in one step, whereas each robot undeclaring
/// its own as it stops costs a scan of all the session's publishers (seconds, in all).
#[derive(Debug, Clone, Default)]
pub struct CloseFirst {
    sessions: Arc<Mutex<Vec<Session>>>,
    signalled: Arc<AtomicBool>,
}

impl CloseFirst {
    /// Closes `session` at a signal, before the shutdown token is cancelled.
    pub fn add(&self, session: Session) {
        self.sessions.lock().unwrap_or_else(|poisoned| poisoned.into_inner()).push(session);
    }

    /// Whether a signal came (set before the sessions close, so a robot that fails on its
    /// closed session is known to have been stopped by the signal).
    pub fn signalled(&self) -> bool {
        self.signalled.load(Ordering::SeqCst)
    }

    fn take(&self) -> Vec<Session> {
        self.signalled.store(true, Ordering::SeqCst);
        std::mem::take(&mut *self.sessions.lock().unwrap_or_else(|poisoned| poisoned.into_inner()))
    }
}

/// A token cancelled on Ctrl-C (SIGINT) or SIGTERM.
pub fn shutdown_on_signal() -> CancellationToken {
    shutdown_on_signal_after(CloseFirst::default())
}

/// A token cancelled on Ctrl-C (SIGINT) or SIGTERM, once the sessions of `close_first` are
/// closed.
///
/// The signals are awaited, and the sessions closed, on a thread of their own, not on the
/// process's runtime: while thousands of robots start or stop, every worker of that runtime
/// is busy with them, and a signal task queued behind them ran 27 s late. The handlers are
/// registered before this returns, so a signal that comes during start-up is never lost.
pub fn shutdown_on_signal_after(close_first: CloseFirst) -> CancellationToken {
    let token = CancellationToken::new();
    let cancel = token.clone();
    let (registered, ready) = std::sync::mpsc::sync_channel::<()>(1);
    let spawned = std::thread::Builder::new().name("signals".into()).spawn(move || {
        // Multi-thread with one worker: zenoh (closing sessions) refuses a current-thread one.
        let built = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("signals-rt")
            .enable_all()
            .build();
        let runtime = match built {
            Ok(runtime) => runtime,
            Err(error) => {
                tracing::warn!(%error, "no signal handling: Ctrl-C and SIGTERM kill the process");
                return;
            }
        };
        runtime.block_on(async move {
            wait_for_signal(registered).await;
            tracing::info!("shutting down");
            close_sessions(close_first.take()).await;
            cancel.cancel();
        });
    });
    match spawned {
        Ok(_) => {
            let _ = ready.recv_timeout(Duration::from_secs(2));
        }
        Err(error) => {
            tracing::warn!(%error, "no signal thread: Ctrl-C and SIGTERM kill the process")
        }
    }
    token
}

/// Registers SIGINT and SIGTERM, says so on `registered`, and returns at the first of them.
async fn wait_for_signal(registered: std::sync::mpsc::SyncSender<()>) {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        match (signal(SignalKind::interrupt()), signal(SignalKind::terminate())) {
            (Ok(mut interrupt), Ok(mut terminate)) => {
                let _ = registered.send(());
                tokio::select! {
                    _ = interrupt.recv() => {}
                    _ = terminate.recv() => {}
                }
                return;
            }
            (Err(error), _) | (_, Err(error)) => {
                tracing::warn!(%error, "no SIGINT/SIGTERM handler; Ctrl-C only");
            }
        }
    }
    let ctrl_c = tokio::signal::ctrl_c();
    let _ = registered.send(());
    let _ = ctrl_c.await;
}

/// Runs `step` unless `shutdown` comes first: `None` when it did (the step is dropped).
pub async fn unless_shut_down<F: Future>(
    shutdown: &CancellationToken,
    step: F,
) -> Option<F::Output> {
    tokio::select! {
        biased;
        _ = shutdown.cancelled() => None,
        output = step => Some(output),
    }
}

/// Runs `part` to its end; once `shutdown` is cancelled it gets [`SHUTDOWN_GRACE`] more to
/// finish by itself, then is dropped (`None`).
pub async fn wind_down<F: Future>(shutdown: &CancellationToken, part: F) -> Option<F::Output> {
    let mut part = std::pin::pin!(part);
    tokio::select! {
        output = &mut part => return Some(output),
        _ = shutdown.cancelled() => {}
    }
    match tokio::time::timeout(SHUTDOWN_GRACE, part).await {
        Ok(output) => Some(output),
        Err(_) => {
            tracing::warn!(
                grace_s = SHUTDOWN_GRACE.as_secs_f64(),
                "still busy after the shutdown grace; dropped"
            );
            None
        }
    }
}

/// Closes each session, waiting at most [`SESSION_CLOSE_TIMEOUT`] for each: an exit is
/// never held up by a slow close (the process exit closes the links anyway).
pub async fn close_sessions(sessions: impl IntoIterator<Item = Session>) {
    for session in sessions {
        match tokio::time::timeout(SESSION_CLOSE_TIMEOUT, session.close()).await {
            Ok(Ok(())) => {}
            Ok(Err(error)) => tracing::debug!(%error, "closing a zenoh session"),
            Err(_) => tracing::debug!("closing a zenoh session timed out"),
        }
    }
}

/// `--http`: `IP:PORT`, or `HOST:PORT` resolved now (to its first IPv4 address when it has
/// one, as `localhost` usually has both).
pub fn parse_http_addr(text: &str) -> Result<SocketAddr, String> {
    if let Ok(addr) = text.parse::<SocketAddr>() {
        return Ok(addr);
    }
    let addrs: Vec<SocketAddr> = text
        .to_socket_addrs()
        .map_err(|error| format!("expected IP:PORT or HOST:PORT, e.g. localhost:8080 ({error})"))?
        .collect();
    addrs
        .iter()
        .find(|addr| addr.is_ipv4())
        .or_else(|| addrs.first())
        .copied()
        .ok_or_else(|| format!("`{text}` resolves to no address"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn http_addresses_take_names() {
        assert_eq!(parse_http_addr("127.0.0.1:8080"), Ok(SocketAddr::from(([127, 0, 0, 1], 8080))));
        assert_eq!(parse_http_addr("[::1]:80").map(|a| a.is_ipv6()), Ok(true));
        let localhost = parse_http_addr("localhost:8080").expect("resolves");
        assert!(localhost.ip().is_loopback() && localhost.port() == 8080, "{localhost}");
        for bad in ["localhost", "8080", "127.0.0.1:99999", ""] {
            assert!(parse_http_addr(bad).is_err(), "{bad:?}");
        }
    }

    #[tokio::test]
    async fn a_part_gets_its_grace_then_is_dropped() {
        let shutdown = CancellationToken::new();
        assert_eq!(unless_shut_down(&shutdown, async { 1 }).await, Some(1));
        shutdown.cancel();
        assert_eq!(unless_shut_down(&shutdown, async { 1 }).await, None);
        let started = tokio::time::Instant::now();
        let never = wind_down(&shutdown, std::future::pending::<()>()).await;
        assert_eq!(never, None);
        let waited = started.elapsed();
        assert!(waited >= SHUTDOWN_GRACE && waited < SHUTDOWN_GRACE * 2, "{waited:?}");
        assert_eq!(wind_down(&shutdown, async { 2 }).await, Some(2));
    }
}
