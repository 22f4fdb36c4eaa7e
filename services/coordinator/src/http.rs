//! The HTTP server under the API: an accept loop over hyper's HTTP/1 connections, with the
//! limits a public endpoint needs and `axum::serve` does not set.
//!
//! - **A header read timeout** ([`HttpLimits::header_read_timeout`]): a client that opens a
//!   connection and never finishes a request's headers (slowloris) is cut off, instead of
//!   holding its connection for ever.
//! - **Connections per client** ([`HttpLimits::max_connections_per_client`]): a client
//!   address past it has its next connections closed at once (counted as rejected input,
//!   `too_many_connections`), so one client cannot take every socket the process has.
//! - `TCP_NODELAY` on every connection: a WebSocket frame written right after an
//!   unacknowledged one would otherwise wait for the peer's delayed ACK (40 ms on Linux).
//! - WebSocket upgrades, and a graceful shutdown: at `shutdown` the listener closes, each
//!   connection finishes the request it is in and closes, and [`serve`] returns once all
//!   have (a WebSocket ends when the API's own shutdown closes it).
//!
//! Accept errors (out of file descriptors, a connection reset before it was accepted) are
//! logged and the loop goes on after a pause, as `axum::serve` does: they are not the
//! server failing.

use std::collections::HashMap;
use std::net::{IpAddr, SocketAddr};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use axum::Router;
use hyper_util::rt::{TokioIo, TokioTimer};
use hyper_util::service::TowerToHyperService;
use tokio::net::TcpListener;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;
use tower::Service;

use crate::metrics::Metrics;

/// Limits of the HTTP server.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HttpLimits {
    /// Longest a client may take to send a request's headers, from the connection's start or
    /// the end of its previous request. Default 10 s.
    pub header_read_timeout: Duration,
    /// Most connections open at once from one client address. Default 256.
    pub max_connections_per_client: usize,
}

impl Default for HttpLimits {
    fn default() -> Self {
        Self { header_read_timeout: Duration::from_secs(10), max_connections_per_client: 256 }
    }
}

/// Pause after a failed accept (too many open files, …) before the next.
const ACCEPT_ERROR_PAUSE: Duration = Duration::from_millis(50);

/// Open connections per client address.
#[derive(Debug, Default)]
struct OpenConnections(Mutex<HashMap<IpAddr, usize>>);

impl OpenConnections {
    /// Counts a connection of `ip` in, unless `ip` already has `max` open.
    fn admit(self: &Arc<Self>, ip: IpAddr, max: usize) -> Option<ConnectionSlot> {
        let mut open = self.0.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        let count = open.entry(ip).or_default();
        if *count >= max {
            return None;
        }
        *count += 1;
        Some(ConnectionSlot { open: self.clone(), ip })
    }
}

/// One admitted connection; counted out when dropped.
struct ConnectionSlot {
    open: Arc<OpenConnections>,
    ip: IpAddr,
}

impl Drop for ConnectionSlot {
    fn drop(&mut self) {
        let mut open = self.open.0.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        if let Some(count) = open.get_mut(&self.ip) {
            *count = count.saturating_sub(1);
            if *count == 0 {
                open.remove(&self.ip);
            }
        }
    }
}

/// Serves `app` on `listener` until `shutdown`, then waits for open connections to finish.
/// Each request carries its client's address (axum's `ConnectInfo<SocketAddr>`).
pub async fn serve(
    listener: TcpListener,
    app: Router,
    limits: HttpLimits,
    metrics: Arc<Metrics>,
    shutdown: CancellationToken,
) {
    let connections = TaskTracker::new();
    let open = Arc::new(OpenConnections::default());
    let mut builder = hyper::server::conn::http1::Builder::new();
    builder.timer(TokioTimer::new()).header_read_timeout(limits.header_read_timeout);
    let mut make_service = app.into_make_service_with_connect_info::<SocketAddr>();
    loop {
        let accepted = tokio::select! {
            _ = shutdown.cancelled() => break,
            accepted = listener.accept() => accepted,
        };
        let (stream, remote) = match accepted {
            Ok(pair) => pair,
            Err(error) => {
                tracing::warn!(%error, "accepting an HTTP connection");
                tokio::time::sleep(ACCEPT_ERROR_PAUSE).await;
                continue;
            }
        };
        let Some(slot) = open.admit(remote.ip(), limits.max_connections_per_client) else {
            metrics.reject("http", "too_many_connections");
            tracing::debug!(client = %remote.ip(), "too many connections from one client");
            drop(stream);
            continue;
        };
        if let Err(error) = stream.set_nodelay(true) {
            tracing::debug!(%error, "TCP_NODELAY on an accepted connection");
        }
        let service = match make_service.call(remote).await {
            Ok(service) => service,
            Err(infallible) => match infallible {},
        };
        let connection = builder
            .serve_connection(TokioIo::new(stream), TowerToHyperService::new(service))
            .with_upgrades();
        let shutdown = shutdown.clone();
        connections.spawn(async move {
            let mut connection = std::pin::pin!(connection);
            let ended = tokio::select! {
                ended = connection.as_mut() => ended,
                _ = shutdown.cancelled() => {
                    // Finish the request in flight, then close.
                    connection.as_mut().graceful_shutdown();
                    connection.await
                }
            };
            if let Err(error) = ended {
                tracing::debug!(%error, "HTTP connection ended with an error");
            }
            drop(slot);
        });
    }
    drop(listener);
    connections.close();
    connections.wait().await;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_client_past_its_connection_limit_is_refused_until_one_closes() {
        let open = Arc::new(OpenConnections::default());
        let ip: IpAddr = [127, 0, 0, 1].into();
        let other: IpAddr = [127, 0, 0, 2].into();
        let first = open.admit(ip, 2).expect("first");
        let _second = open.admit(ip, 2).expect("second");
        assert!(open.admit(ip, 2).is_none(), "a third from the same client");
        assert!(open.admit(other, 2).is_some(), "another client has its own count");
        drop(first);
        assert!(open.admit(ip, 2).is_some(), "a slot came free");
    }
}
