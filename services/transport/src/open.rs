//! Opening a session: [`SessionOptions::open`] tries once, [`SessionOptions::open_waiting`]
//! keeps trying until the router answers.
//!
//! A client session (the robots', `fleet record`'s, a coordinator in client mode) fails to
//! open when no router answers at its `connect` endpoints. Robots often boot before their
//! router, so the processes wait for it instead of exiting: they try again on the same
//! schedule as a lost router (`connect/retry`: [`CONNECT_RETRY_PERIOD_INIT_MS`] doubling up to
//! [`CONNECT_RETRY_PERIOD_MAX_MS`]), say once that they are waiting and once that they are
//! connected.
//!
//! zenoh reports a failed client open as "Unable to connect to any of …", whatever the cause.
//! When it does, each endpoint's TCP port is tried ([`probe`]): when nothing accepts, the
//! router is not up ([`TransportError::NoRouter`], worth waiting for); when something does, a
//! router is there and refused the session (TLS, credentials, protocol:
//! [`TransportError::Refused`], which waiting does not mend). The ports are tried only after
//! zenoh failed, so a router that is up sees no probe unless it refused the session.

use std::time::{Duration, Instant};

use tokio_util::sync::CancellationToken;
use zenoh::Session;

use crate::{
    CONNECT_RETRY_PERIOD_INCREASE_FACTOR, CONNECT_RETRY_PERIOD_INIT_MS,
    CONNECT_RETRY_PERIOD_MAX_MS, SessionOptions, TransportError,
};

/// How long trying one endpoint's TCP port may take.
pub const PROBE_TIMEOUT: Duration = Duration::from_secs(1);

/// How many opens in a row a listening router must refuse before waiting gives up: one more
/// than one, since a router that came up between a failed open and the probe looks the same.
const REFUSALS_BEFORE_GIVING_UP: u32 = 2;

/// The part of zenoh's message for a client that reached no router at all.
const ZENOH_UNABLE_TO_CONNECT: &str = "Unable to connect to any of";

impl SessionOptions {
    /// Opens the session, once. A client that reaches no router is
    /// [`TransportError::NoRouter`]; one a router refused is [`TransportError::Refused`].
    pub async fn open(&self) -> Result<Session, TransportError> {
        let config = self.to_config()?;
        let target = Target::of(&config);
        match zenoh::open(config).await {
            Ok(session) => Ok(session),
            Err(error) => Err(target.explain(&error.to_string()).await),
        }
    }

    /// Opens the session; a client whose router is not up yet waits for it, trying again
    /// on the `connect/retry` schedule, until it answers or `shutdown` is cancelled
    /// (`Ok(None)`).
    ///
    /// Logs once that it is waiting, and once that it connected after waiting. Every other
    /// failure (a bad configuration, a router that refuses the session, a port a listener
    /// cannot bind) is returned at once.
    pub async fn open_waiting(
        &self,
        shutdown: &CancellationToken,
    ) -> Result<Option<Session>, TransportError> {
        let config = self.to_config()?;
        let target = Target::of(&config);
        let started = Instant::now();
        let mut period = Duration::from_millis(CONNECT_RETRY_PERIOD_INIT_MS.unsigned_abs());
        let max_period = Duration::from_millis(CONNECT_RETRY_PERIOD_MAX_MS.unsigned_abs());
        let mut waiting = false;
        let mut refusals = 0;
        loop {
            let attempt = async {
                match zenoh::open(config.clone()).await {
                    Ok(session) => Ok(session),
                    Err(error) => Err(target.explain(&error.to_string()).await),
                }
            };
            let attempt = tokio::select! {
                biased;
                _ = shutdown.cancelled() => return Ok(None),
                attempt = attempt => attempt,
            };
            match attempt {
                Ok(session) => {
                    if waiting {
                        tracing::info!(
                            "connected to the zenoh router at {} after {:.1} s",
                            target.endpoints.join(", "),
                            started.elapsed().as_secs_f64()
                        );
                    }
                    return Ok(Some(session));
                }
                Err(TransportError::NoRouter { endpoints, reason }) => {
                    refusals = 0;
                    if !waiting {
                        waiting = true;
                        tracing::warn!(
                            "waiting for the zenoh router at {} ({reason}); trying again every \
                             {CONNECT_RETRY_PERIOD_INIT_MS}–{CONNECT_RETRY_PERIOD_MAX_MS} ms",
                            endpoints.join(", ")
                        );
                    } else {
                        tracing::debug!(%reason, "still no zenoh router");
                    }
                }
                Err(TransportError::Refused { .. }) if refusals + 1 < REFUSALS_BEFORE_GIVING_UP => {
                    refusals += 1;
                }
                Err(error) => return Err(error),
            }
            tokio::select! {
                biased;
                _ = shutdown.cancelled() => return Ok(None),
                _ = tokio::time::sleep(period) => {}
            }
            period = period.mul_f64(CONNECT_RETRY_PERIOD_INCREASE_FACTOR).min(max_period);
        }
    }
}

/// Where a configuration connects: whether it is a client, and its `connect` endpoints.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Target {
    client: bool,
    endpoints: Vec<String>,
}

impl Target {
    fn of(config: &zenoh::Config) -> Self {
        let json = |key: &str| {
            config
                .get_json(key)
                .ok()
                .and_then(|json| serde_json::from_str::<serde_json::Value>(&json).ok())
        };
        let client = json("mode").is_some_and(|mode| mode == "client");
        // The list, or zenoh's per-mode form `{ client: [..], peer: [..], router: [..] }`.
        let endpoints = match json("connect/endpoints") {
            Some(serde_json::Value::Object(per_mode)) => per_mode.get("client").cloned(),
            other => other,
        };
        let endpoints = endpoints
            .and_then(|list| serde_json::from_value::<Vec<String>>(list).ok())
            .unwrap_or_default();
        Target { client, endpoints }
    }

    /// The error for zenoh's `message` on a failed open.
    async fn explain(&self, message: &str) -> TransportError {
        let reached_none = message.contains(ZENOH_UNABLE_TO_CONNECT);
        if !(self.client && reached_none && !self.endpoints.is_empty()) {
            return TransportError::Open(without_source_locations(message));
        }
        let endpoints = self.endpoints.clone();
        match probe(&self.endpoints).await {
            Probe::Listening => TransportError::Refused { endpoints },
            Probe::Unreachable(reason) => TransportError::NoRouter { endpoints, reason },
        }
    }
}

/// What trying the endpoints' TCP ports found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum Probe {
    /// Something accepted a connection at one of them.
    Listening,
    /// Nothing did: why, at the first endpoint.
    Unreachable(String),
}

/// Tries each endpoint's TCP port (`tcp/…` and `tls/…`; another protocol counts as
/// unreachable, since zenoh reached nothing there), for at most [`PROBE_TIMEOUT`] each.
pub(crate) async fn probe(endpoints: &[String]) -> Probe {
    let mut first_reason = None;
    for endpoint in endpoints {
        let reason = match tcp_address(endpoint) {
            Some(address) => {
                let connect = tokio::net::TcpStream::connect(address);
                match tokio::time::timeout(PROBE_TIMEOUT, connect).await {
                    Ok(Ok(_stream)) => return Probe::Listening,
                    Ok(Err(error)) => error.to_string(),
                    Err(_) => format!("no answer within {} s", PROBE_TIMEOUT.as_secs_f64()),
                }
            }
            None => "nothing answers".to_owned(),
        };
        first_reason.get_or_insert(reason);
    }
    Probe::Unreachable(first_reason.unwrap_or_else(|| "no endpoint to connect to".to_owned()))
}

/// `HOST:PORT` of a `tcp/…` or `tls/…` endpoint, without zenoh's `?metadata` and `#config`.
fn tcp_address(endpoint: &str) -> Option<&str> {
    let (protocol, rest) = endpoint.split_once('/')?;
    if !matches!(protocol, "tcp" | "tls") {
        return None;
    }
    let address = rest.split(['?', '#']).next().unwrap_or(rest);
    (!address.is_empty()).then_some(address)
}

/// zenoh's `message` without the source locations it appends to every error
/// (` at /…/src/net/runtime/orchestrator.rs:447.`), which tell a user nothing.
pub(crate) fn without_source_locations(message: &str) -> String {
    let mut out = String::with_capacity(message.len());
    let mut rest = message;
    while let Some(at) = rest.find(" at ") {
        let after = &rest[at + " at ".len()..];
        let token_len = after.find(|c: char| c.is_whitespace() || c == ']').unwrap_or(after.len());
        let token = &after[..token_len];
        out.push_str(&rest[..at]);
        if is_source_location(token) {
            rest = &after[token_len..];
        } else {
            out.push_str(" at ");
            rest = after;
        }
    }
    out.push_str(rest);
    // zenoh puts two spaces before its location ("…!  at …"): what is left is trailing.
    out.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// `path/to/file.rs:123` or `path/to/file.rs:123.`.
fn is_source_location(token: &str) -> bool {
    let token = token.strip_suffix('.').unwrap_or(token);
    token
        .rsplit_once(".rs:")
        .is_some_and(|(_, line)| !line.is_empty() && line.bytes().all(|byte| byte.is_ascii_digit()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::free_loopback_endpoint;

    #[test]
    fn source_locations_are_cut_from_zenoh_messages() {
        #[rustfmt::skip]
        let cases = [
            (
                "Unable to connect to any of [Single(tcp/127.0.0.1:21999)]!  at /root/.cargo/registry/src/index.crates.io-1949cf8c6b5b557f/zenoh-1.10.2/src/net/runtime/orchestrator.rs:447.",
                "Unable to connect to any of [Single(tcp/127.0.0.1:21999)]!",
            ),
            (
                "Can not create a new TCP listener bound to tcp/127.0.0.1:58273: [127.0.0.1:58273: Address already in use (os error 98) at /r/zenoh-link-commons-1.10.2/src/tcp.rs:61.] at /r/zenoh-link-tcp-1.10.2/src/unicast.rs:338.",
                "Can not create a new TCP listener bound to tcp/127.0.0.1:58273: [127.0.0.1:58273: Address already in use (os error 98)]",
            ),
            ("look at this: nothing to cut", "look at this: nothing to cut"),
            ("at the end at", "at the end at"),
            ("a file at notes.rs:x stays", "a file at notes.rs:x stays"),
        ];
        for (message, expected) in cases {
            assert_eq!(without_source_locations(message), expected, "{message}");
        }
    }

    #[test]
    fn endpoints_name_their_tcp_address() {
        assert_eq!(tcp_address("tcp/127.0.0.1:7447"), Some("127.0.0.1:7447"));
        assert_eq!(tcp_address("tls/fleet.local:7447?prio=1#iface=eth0"), Some("fleet.local:7447"));
        assert_eq!(tcp_address("tcp/[::1]:7447"), Some("[::1]:7447"));
        assert_eq!(tcp_address("udp/127.0.0.1:7447"), None);
        assert_eq!(tcp_address("tcp/"), None);
        assert_eq!(tcp_address("nonsense"), None);
    }

    #[test]
    fn the_target_is_the_client_and_its_connect_endpoints() {
        let client = SessionOptions::client("tcp/127.0.0.1:7447").to_config().expect("config");
        assert_eq!(
            Target::of(&client),
            Target { client: true, endpoints: vec!["tcp/127.0.0.1:7447".into()] }
        );
        let router = SessionOptions::router("tcp/127.0.0.1:7447").to_config().expect("config");
        assert_eq!(Target::of(&router), Target { client: false, endpoints: vec![] });
        let per_mode = crate::ZenohConfigFile::parse(
            "per_mode.json5",
            r#"{ mode: "client", connect: { endpoints: { client: ["tcp/10.0.0.1:7447"], peer: [] } } }"#,
        )
        .expect("a valid file");
        let config = SessionOptions::default().with_zenoh_config(Some(per_mode));
        let target = Target::of(&config.to_config().expect("config"));
        assert_eq!(target, Target { client: true, endpoints: vec!["tcp/10.0.0.1:7447".into()] });
    }

    #[tokio::test(flavor = "multi_thread")]
    async fn a_probe_tells_a_listener_from_a_free_port() {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.expect("bind");
        let port = listener.local_addr().expect("addr").port();
        let free = free_loopback_endpoint().expect("port");
        let listening = format!("tcp/127.0.0.1:{port}");
        assert_eq!(probe(std::slice::from_ref(&listening)).await, Probe::Listening);
        assert_eq!(probe(&[free.clone(), listening]).await, Probe::Listening, "any endpoint");
        match probe(std::slice::from_ref(&free)).await {
            Probe::Unreachable(reason) => assert!(reason.contains("refused"), "{reason}"),
            Probe::Listening => panic!("nothing listens at {free}"),
        }
    }

    /// A client with no router is `NoRouter`, said in one line without zenoh's source paths;
    /// a "router" that is a plain TCP listener (it refuses the zenoh handshake) is `Refused`.
    #[tokio::test(flavor = "multi_thread")]
    async fn a_client_that_reaches_no_router_says_so_in_one_line() {
        let free = free_loopback_endpoint().expect("port");
        let error = SessionOptions::client(free.clone()).open().await.expect_err("no router");
        assert!(matches!(error, TransportError::NoRouter { .. }), "{error:?}");
        let message = error.to_string();
        assert!(message.starts_with(&format!("no zenoh router answers at {free}: ")), "{message}");
        assert!(!message.contains(".rs:") && !message.contains('\n'), "{message}");

        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.expect("bind");
        let port = listener.local_addr().expect("addr").port();
        // Accept and drop every connection: a port that is open but speaks no zenoh.
        let acceptor = tokio::spawn(async move {
            while let Ok((stream, _)) = listener.accept().await {
                drop(stream);
            }
        });
        let options = SessionOptions::client(format!("tcp/127.0.0.1:{port}"));
        let error = options.open().await.expect_err("not a router");
        assert!(matches!(error, TransportError::Refused { .. }), "{error:?}");
        let shutdown = CancellationToken::new();
        let waited = tokio::time::timeout(Duration::from_secs(10), options.open_waiting(&shutdown))
            .await
            .expect("a refusing router is not waited for");
        assert!(matches!(waited, Err(TransportError::Refused { .. })), "{waited:?}");
        acceptor.abort();
    }

    /// A client waits for a router that is not up yet, connects once it is, and stops waiting
    /// at shutdown.
    #[tokio::test(flavor = "multi_thread")]
    async fn a_client_waits_for_its_router_and_stops_at_shutdown() {
        let endpoint = free_loopback_endpoint().expect("port");
        let client = SessionOptions::client(endpoint.clone());
        let shutdown = CancellationToken::new();
        let waiting = tokio::spawn({
            let shutdown = shutdown.clone();
            async move { client.open_waiting(&shutdown).await }
        });
        tokio::time::sleep(Duration::from_millis(1500)).await;
        assert!(!waiting.is_finished(), "the client gave up waiting");
        let router = SessionOptions::router(endpoint.clone()).open().await.expect("router");
        let session = tokio::time::timeout(Duration::from_secs(10), waiting)
            .await
            .expect("connected within 10 s of the router")
            .expect("task")
            .expect("opened")
            .expect("not shut down");
        let routers: Vec<_> = session.info().routers_zid().await.collect();
        assert_eq!(routers, vec![router.zid()]);
        session.close().await.expect("close");
        router.close().await.expect("close");

        let nobody = SessionOptions::client(free_loopback_endpoint().expect("port"));
        let stop = shutdown.clone();
        tokio::spawn(async move {
            tokio::time::sleep(Duration::from_millis(600)).await;
            stop.cancel();
        });
        let started = Instant::now();
        let stopped = nobody.open_waiting(&shutdown).await.expect("no error");
        assert!(stopped.is_none(), "a session without a router");
        assert!(started.elapsed() < Duration::from_secs(3), "{:?}", started.elapsed());
    }
}
