//! [`TestNet`]: one test's private zenoh network on loopback.
//!
//! A router session listens on a port the OS picked (`transport::free_loopback_endpoint`),
//! with multicast scouting off, so concurrent tests never see each other. Every session a
//! test opens through [`TestNet::client`] is remembered and closed by [`TestNet::close`].

use std::sync::Mutex;
use std::time::Duration;

use anyhow::Context;
use transport::SessionOptions;
use zenoh::Session;

use crate::wait::within;

/// Longest time to open or close one session.
pub const SESSION_TIMEOUT: Duration = Duration::from_secs(10);

/// Attempts at opening the router: the free port is released before zenoh binds it, so
/// another process could (rarely) take it in between.
const ROUTER_ATTEMPTS: usize = 3;

/// A router on `tcp/127.0.0.1:<free port>` and the client sessions opened on it.
pub struct TestNet {
    endpoint: String,
    router: Session,
    clients: Mutex<Vec<Session>>,
}

impl TestNet {
    /// Opens the router session on a free loopback endpoint.
    pub async fn start() -> anyhow::Result<TestNet> {
        let mut last_error = None;
        for _ in 0..ROUTER_ATTEMPTS {
            let endpoint = transport::free_loopback_endpoint()?;
            let opened = within(
                SESSION_TIMEOUT,
                format!("opening the router on {endpoint}"),
                SessionOptions::router(endpoint.clone()).open(),
            )
            .await?;
            match opened {
                Ok(router) => {
                    return Ok(TestNet { endpoint, router, clients: Mutex::new(Vec::new()) });
                }
                Err(error) => last_error = Some(error),
            }
        }
        Err(anyhow::anyhow!("no router after {ROUTER_ATTEMPTS} attempts: {last_error:?}"))
    }

    /// The router's endpoint, e.g. `tcp/127.0.0.1:40123` (for `--connect` of a child process).
    pub fn endpoint(&self) -> &str {
        &self.endpoint
    }

    /// The router session itself (it can publish and subscribe like any other).
    pub fn router(&self) -> &Session {
        &self.router
    }

    /// Opens a new client session of the router; [`TestNet::close`] closes it.
    pub async fn client(&self) -> anyhow::Result<Session> {
        let session = within(
            SESSION_TIMEOUT,
            format!("opening a client of {}", self.endpoint),
            SessionOptions::client(self.endpoint.clone()).open(),
        )
        .await?
        .with_context(|| format!("opening a client of {}", self.endpoint))?;
        self.clients.lock().unwrap_or_else(|poisoned| poisoned.into_inner()).push(session.clone());
        Ok(session)
    }

    /// A network around a `router` session already open on `endpoint` (a secure router, see
    /// [`SecureNet`]).
    pub fn with_router(endpoint: impl Into<String>, router: Session) -> TestNet {
        TestNet { endpoint: endpoint.into(), router, clients: Mutex::new(Vec::new()) }
    }

    /// Remembers `session` so that [`TestNet::close`] closes it.
    pub fn adopt(&self, session: Session) {
        self.clients.lock().unwrap_or_else(|poisoned| poisoned.into_inner()).push(session);
    }

    /// Closes every client session (already-closed ones are fine), then the router.
    pub async fn close(self) -> anyhow::Result<()> {
        let clients = std::mem::take(
            &mut *self.clients.lock().unwrap_or_else(|poisoned| poisoned.into_inner()),
        );
        let mut first_error: Option<anyhow::Error> = None;
        for session in clients.into_iter().chain(std::iter::once(self.router)) {
            if session.is_closed() {
                continue;
            }
            let closed = within(SESSION_TIMEOUT, "closing a session", session.close()).await;
            let result = match closed {
                Ok(Ok(())) => Ok(()),
                Ok(Err(error)) => Err(anyhow::anyhow!("closing a session: {error}")),
                Err(error) => Err(error),
            };
            if let Err(error) = result {
                first_error.get_or_insert(error);
            }
        }
        first_error.map_or(Ok(()), Err)
    }
}

/// A secure zenoh network on loopback, from the files `fleet secure init` writes: a profile
/// in a temporary directory (`secure::init`, router on `tls/127.0.0.1:<free port>`), and the
/// router session opened from its `router.json5`, as `fleet router --zenoh-config` opens it.
pub struct SecureNet {
    /// The files written.
    pub profile: secure::Profile,
    net: TestNet,
    _dir: tempfile::TempDir,
}

impl SecureNet {
    /// Writes a profile for `robots` and opens its router.
    pub async fn start(robots: &[&str]) -> anyhow::Result<SecureNet> {
        let robots =
            robots.iter().map(|id| proto::RobotId::new(*id)).collect::<Result<Vec<_>, _>>()?;
        let mut last_error = None;
        for _ in 0..ROUTER_ATTEMPTS {
            let dir = tempfile::tempdir()?;
            let port = free_loopback_port()?;
            let spec = secure::ProfileSpec {
                router_hosts: vec!["127.0.0.1".to_owned()],
                port,
                listen: Some(secure::tls_endpoint("127.0.0.1", port)),
                ..secure::ProfileSpec::new(dir.path().join("profile"), robots.clone())
            };
            let profile = secure::init(&spec, secure::OffsetDateTime::now_utc())?;
            let options = SessionOptions::default()
                .with_zenoh_config(Some(transport::ZenohConfigFile::load(&profile.router)?));
            let opened = within(
                SESSION_TIMEOUT,
                format!("opening the secure router on {}", profile.listen_endpoint),
                options.open(),
            )
            .await?;
            match opened {
                Ok(router) => {
                    let net = TestNet::with_router(profile.connect_endpoint.clone(), router);
                    return Ok(SecureNet { profile, net, _dir: dir });
                }
                Err(error) => last_error = Some(error),
            }
        }
        Err(anyhow::anyhow!("no secure router after {ROUTER_ATTEMPTS} attempts: {last_error:?}"))
    }

    /// The network: its router session (inside the router, so no access control applies to
    /// it) and the sessions to close.
    pub fn net(&self) -> &TestNet {
        &self.net
    }

    /// Opens a session of `role` from its profile file; [`SecureNet::close`] closes it.
    pub async fn open(&self, role: &secure::Role) -> anyhow::Result<Session> {
        let path = self.profile.config(role).with_context(|| format!("no config for {role:?}"))?;
        let session = self
            .open_file(path)
            .await?
            .with_context(|| format!("opening a session from {}", path.display()))?;
        Ok(session)
    }

    /// Tries to open a session from the zenoh config at `path` (within the session
    /// timeout); a session that opens is closed by [`SecureNet::close`].
    pub async fn open_file(
        &self,
        path: &std::path::Path,
    ) -> anyhow::Result<Result<Session, transport::TransportError>> {
        let options = SessionOptions::default()
            .with_zenoh_config(Some(transport::ZenohConfigFile::load(path)?));
        self.open_options(options).await
    }

    /// Tries to open a session with `options` (within the session timeout); a session that
    /// opens is closed by [`SecureNet::close`].
    pub async fn open_options(
        &self,
        options: SessionOptions,
    ) -> anyhow::Result<Result<Session, transport::TransportError>> {
        let opened = within(SESSION_TIMEOUT, "opening a session", options.open()).await?;
        if let Ok(session) = &opened {
            self.net.adopt(session.clone());
        }
        Ok(opened)
    }

    /// Closes every session, then the router.
    pub async fn close(self) -> anyhow::Result<()> {
        self.net.close().await
    }
}

/// A loopback port the OS just handed out (see `transport::free_loopback_endpoint`).
pub fn free_loopback_port() -> anyhow::Result<u16> {
    let endpoint = transport::free_loopback_endpoint()?;
    let port = endpoint.rsplit(':').next().and_then(|port| port.parse().ok());
    port.with_context(|| format!("no port in {endpoint}"))
}
