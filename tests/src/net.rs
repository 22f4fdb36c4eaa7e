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
