//! # transport: how every fleet process opens its Zenoh session
//!
//! One place that turns `--mode`, `--connect`, `--listen` into a `zenoh::Config`, with
//! multicast scouting off unless asked for and `scouting/delay` 0 (otherwise each peer session
//! waits ≈ 0.4 s scouting). Tests and the embedded demo listen on loopback with a port the OS
//! picked ([`free_loopback_endpoint`]).

use zenoh::Session;

/// The role a session plays in the Zenoh network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Mode {
    /// Connects to peers and routers directly.
    #[default]
    Peer,
    /// Connects to one router; the light mode for many robots.
    Client,
    /// Routes for clients (the coordinator in the demo).
    Router,
}

impl Mode {
    fn as_str(self) -> &'static str {
        match self {
            Mode::Peer => "peer",
            Mode::Client => "client",
            Mode::Router => "router",
        }
    }
}

/// Options for opening a session.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct SessionOptions {
    /// Session mode.
    pub mode: Mode,
    /// Endpoints to connect to, e.g. `tcp/192.168.1.10:7447`.
    pub connect: Vec<String>,
    /// Endpoints to listen on, e.g. `tcp/0.0.0.0:7447`.
    pub listen: Vec<String>,
    /// Multicast scouting (off by default: explicit endpoints are predictable).
    pub multicast_scouting: bool,
}

/// A session could not be configured or opened.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// A configuration value was rejected by zenoh.
    #[error("zenoh config `{key}`: {message}")]
    Config {
        /// The config path.
        key: &'static str,
        /// zenoh's message.
        message: String,
    },
    /// The session did not open.
    #[error("opening zenoh session: {0}")]
    Open(String),
    /// No free loopback port.
    #[error("no free loopback port: {0}")]
    Port(#[from] std::io::Error),
}

impl SessionOptions {
    /// A router listening on `listen` (tests, the demo's coordinator).
    pub fn router(listen: impl Into<String>) -> Self {
        Self { mode: Mode::Router, listen: vec![listen.into()], ..Self::default() }
    }

    /// A client of the router at `connect`.
    pub fn client(connect: impl Into<String>) -> Self {
        Self { mode: Mode::Client, connect: vec![connect.into()], ..Self::default() }
    }

    /// The zenoh configuration these options describe.
    pub fn to_config(&self) -> Result<zenoh::Config, TransportError> {
        let mut config = zenoh::Config::default();
        let settings: [(&'static str, serde_json::Value); 5] = [
            ("mode", self.mode.as_str().into()),
            ("connect/endpoints", self.connect.clone().into()),
            ("listen/endpoints", self.listen.clone().into()),
            ("scouting/multicast/enabled", self.multicast_scouting.into()),
            ("scouting/delay", 0.into()),
        ];
        for (key, value) in settings {
            config
                .insert_json5(key, &value.to_string())
                .map_err(|error| TransportError::Config { key, message: error.to_string() })?;
        }
        Ok(config)
    }

    /// Opens the session.
    pub async fn open(&self) -> Result<Session, TransportError> {
        let config = self.to_config()?;
        zenoh::open(config).await.map_err(|error| TransportError::Open(error.to_string()))
    }
}

/// `tcp/127.0.0.1:PORT` with a port the OS just handed out (bound, then released), for tests
/// and the embedded demo. Never a fixed port.
pub fn free_loopback_endpoint() -> Result<String, TransportError> {
    let listener = std::net::TcpListener::bind("127.0.0.1:0")?;
    let port = listener.local_addr()?.port();
    Ok(format!("tcp/127.0.0.1:{port}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn options_build_a_config() {
        let endpoint = free_loopback_endpoint().expect("port");
        assert!(endpoint.starts_with("tcp/127.0.0.1:") && !endpoint.ends_with(":0"));
        SessionOptions::router(endpoint.clone()).to_config().expect("router config");
        SessionOptions::client(endpoint).to_config().expect("client config");
        let bad = SessionOptions { connect: vec!["not an endpoint".into()], ..Default::default() };
        assert!(bad.to_config().is_err());
    }

    #[tokio::test(flavor = "multi_thread")]
    async fn a_client_reaches_a_router_on_loopback() {
        let endpoint = free_loopback_endpoint().expect("port");
        let router = SessionOptions::router(endpoint.clone()).open().await.expect("router");
        let client = SessionOptions::client(endpoint).open().await.expect("client");
        let routers: Vec<_> = client.info().routers_zid().await.collect();
        assert_eq!(routers, vec![router.zid()]);
        client.close().await.expect("close");
        router.close().await.expect("close");
    }
}
