//! # transport: how every fleet process opens its Zenoh session
//!
//! One place that turns `--zenoh-config`, `--mode`, `--connect`, `--listen` into a
//! `zenoh::Config`, with multicast scouting off unless asked for and `scouting/delay` 0
//! (otherwise each peer session waits ≈ 0.4 s scouting). Tests and the embedded demo listen
//! on loopback with a port the OS picked ([`free_loopback_endpoint`]).
//!
//! # Which setting wins
//! From lowest to highest: zenoh's own defaults; the process's defaults (the
//! [`SessionOptions`] fields: mode, the endpoint pair, multicast scouting off, scouting delay
//! 0); the zenoh configuration file ([`ZenohConfigFile`], `--zenoh-config`); the command-line
//! flags ([`Overrides`]). A file or flag changes only what it names, with one rule for
//! endpoints: `connect/endpoints` and `listen/endpoints` are one setting as far as the
//! process's defaults go, so a file or a flag that names either list gets neither default
//! list (a client's `--connect` does not inherit a default listener). A list that a flag
//! does not name keeps the file's value, or is empty when the flags name the other list and
//! the file names neither.
//!
//! # Reconnection
//! A session that loses its router (or a configured peer) keeps trying to connect again on
//! zenoh's `connect/retry` schedule. zenoh's own (1 s, doubling up to 4 s) left a fleet
//! offline for up to 4 s after its router came back; the process default here is
//! [`CONNECT_RETRY_PERIOD_INIT_MS`] doubling up to [`CONNECT_RETRY_PERIOD_MAX_MS`], so a
//! session is back within about 1 s of its router. A file that names any of the three
//! settings keeps its value for that one.
//!
//! # Waiting for the router
//! [`SessionOptions::open`] tries once; a client that reaches no router fails with
//! [`TransportError::NoRouter`], one line without zenoh's source paths.
//! [`SessionOptions::open_waiting`] waits for that router on the same schedule instead,
//! logging once that it waits and once that it connected, until a shutdown token is
//! cancelled; a router that refuses the session is an error at once (see `open.rs`).

mod file;
mod open;

pub use file::ZenohConfigFile;
pub use open::PROBE_TIMEOUT;

/// First wait before connecting again to a lost router or peer, ms (`connect/retry/period_init_ms`).
pub const CONNECT_RETRY_PERIOD_INIT_MS: i64 = 250;
/// Longest wait between two attempts to connect again, ms (`connect/retry/period_max_ms`).
pub const CONNECT_RETRY_PERIOD_MAX_MS: i64 = 1000;
/// Each wait is the last one times this, up to the longest (`connect/retry/period_increase_factor`).
pub const CONNECT_RETRY_PERIOD_INCREASE_FACTOR: f64 = 2.0;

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

/// Options for opening a session: the process's defaults, an optional zenoh configuration
/// file over them, and the command line's [`Overrides`] over both (see the crate docs).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct SessionOptions {
    /// Session mode, unless the file or an override names one.
    pub mode: Mode,
    /// Endpoints to connect to, e.g. `tcp/192.168.1.10:7447`, unless the file or an
    /// override names any endpoints.
    pub connect: Vec<String>,
    /// Endpoints to listen on, e.g. `tcp/0.0.0.0:7447`, unless the file or an override
    /// names any endpoints.
    pub listen: Vec<String>,
    /// Multicast scouting (off by default: explicit endpoints are predictable), unless the
    /// file or an override names it.
    pub multicast_scouting: bool,
    /// A standard zenoh configuration under everything else (`--zenoh-config`).
    pub zenoh_config: Option<ZenohConfigFile>,
    /// What the command line named: these win over the file.
    pub overrides: Overrides,
}

/// Settings named on the command line; `None` leaves the file's value (or the default).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Overrides {
    /// `--mode`.
    pub mode: Option<Mode>,
    /// `--connect` (repeatable).
    pub connect: Option<Vec<String>>,
    /// `--listen` (repeatable).
    pub listen: Option<Vec<String>>,
    /// `--multicast-scouting`.
    pub multicast_scouting: Option<bool>,
}

/// A session could not be configured or opened. Each message says its cause, which is not
/// also returned as `source()` (a chain would say it twice).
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
    /// The session did not open (zenoh's message, without its source locations).
    #[error("opening zenoh session: {0}")]
    Open(String),
    /// A client reached no router: nothing accepts connections at its endpoints.
    #[error("no zenoh router answers at {}: {reason}", endpoints.join(", "))]
    NoRouter {
        /// The `connect` endpoints.
        endpoints: Vec<String>,
        /// Why, at the first endpoint (e.g. "Connection refused (os error 111)").
        reason: String,
    },
    /// A client's router is there but refused the session: its TLS certificates, user and
    /// password, or zenoh version do not match (zenoh's warnings, `RUST_LOG=zenoh=warn`,
    /// say which).
    #[error(
        "the zenoh router at {} refused the session (TLS certificates, user and password, or \
         zenoh version; RUST_LOG=zenoh=warn says which)",
        endpoints.join(", ")
    )]
    Refused {
        /// The `connect` endpoints.
        endpoints: Vec<String>,
    },
    /// No free loopback port.
    #[error("no free loopback port: {0}")]
    Port(std::io::Error),
    /// A zenoh configuration file could not be read or was rejected.
    #[error("zenoh config file {}: {message}", path.display())]
    File {
        /// The file.
        path: std::path::PathBuf,
        /// What is wrong.
        message: String,
    },
}

impl From<std::io::Error> for TransportError {
    fn from(error: std::io::Error) -> Self {
        TransportError::Port(error)
    }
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

    /// The same options over the zenoh configuration `file`.
    pub fn with_zenoh_config(self, file: Option<ZenohConfigFile>) -> Self {
        Self { zenoh_config: file, ..self }
    }

    /// The zenoh configuration these options describe (see the crate docs for the order).
    pub fn to_config(&self) -> Result<zenoh::Config, TransportError> {
        let file = self.zenoh_config.as_ref();
        let names = |key: &str| file.is_some_and(|file| file.names(key));
        let mut config = match file {
            Some(file) => file.zenoh_config()?,
            None => zenoh::Config::default(),
        };
        let overrides = &self.overrides;
        let mut settings: Vec<(&'static str, serde_json::Value)> = Vec::new();
        if let Some(mode) = overrides.mode {
            settings.push(("mode", mode.as_str().into()));
        } else if !names("mode") {
            settings.push(("mode", self.mode.as_str().into()));
        }
        let endpoint_lists = [
            ("connect/endpoints", &overrides.connect, &self.connect),
            ("listen/endpoints", &overrides.listen, &self.listen),
        ];
        let flags_name_endpoints = overrides.connect.is_some() || overrides.listen.is_some();
        let file_names_endpoints = endpoint_lists.iter().any(|(key, _, _)| names(key));
        for (key, flag, default) in endpoint_lists {
            let value = match flag {
                Some(list) => Some(list.clone()),
                None if names(key) => None,
                None if flags_name_endpoints => Some(Vec::new()),
                None if file_names_endpoints => None,
                None => Some(default.clone()),
            };
            if let Some(list) = value {
                settings.push((key, list.into()));
            }
        }
        if let Some(on) = overrides.multicast_scouting {
            settings.push(("scouting/multicast/enabled", on.into()));
        } else if !names("scouting/multicast/enabled") {
            settings.push(("scouting/multicast/enabled", self.multicast_scouting.into()));
        }
        if !names("scouting/delay") {
            settings.push(("scouting/delay", 0.into()));
        }
        // zenoh takes `connect/retry` only whole: the file's settings (those it leaves out
        // read back as null), the process defaults for the rest.
        let mut retry: serde_json::Map<String, serde_json::Value> = names("connect/retry")
            .then(|| config.get_json("connect/retry").ok())
            .flatten()
            .and_then(|json| serde_json::from_str(&json).ok())
            .unwrap_or_default();
        retry.retain(|_, value| !value.is_null());
        for (key, value) in [
            ("period_init_ms", CONNECT_RETRY_PERIOD_INIT_MS.into()),
            ("period_max_ms", CONNECT_RETRY_PERIOD_MAX_MS.into()),
            ("period_increase_factor", CONNECT_RETRY_PERIOD_INCREASE_FACTOR.into()),
        ] {
            retry.entry(key.to_owned()).or_insert(value);
        }
        settings.push(("connect/retry", retry.into()));
        for (key, value) in settings {
            config
                .insert_json5(key, &value.to_string())
                .map_err(|error| TransportError::Config { key, message: error.to_string() })?;
        }
        Ok(config)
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

    /// `key` of `config` as JSON (`connect/retry/…` read from the whole `connect/retry`,
    /// which is all zenoh gives).
    fn get(config: &zenoh::Config, key: &str) -> serde_json::Value {
        if let Some(field) = key.strip_prefix("connect/retry/") {
            return get(config, "connect/retry")[field].clone();
        }
        let json = config.get_json(key).expect(key);
        serde_json::from_str(&json).expect("json")
    }

    fn file(text: &str) -> ZenohConfigFile {
        ZenohConfigFile::parse("test.json5", text).expect("a valid file")
    }

    #[test]
    fn without_a_file_the_defaults_and_flags_hold_as_before() {
        let default = SessionOptions::router("tcp/127.0.0.1:7447");
        let config = default.to_config().expect("config");
        assert_eq!(get(&config, "mode"), "router");
        assert_eq!(get(&config, "listen/endpoints"), serde_json::json!(["tcp/127.0.0.1:7447"]));
        assert_eq!(get(&config, "connect/endpoints"), serde_json::json!([]));
        assert_eq!(get(&config, "scouting/multicast/enabled"), false);
        assert_eq!(get(&config, "scouting/delay"), 0);
        assert_eq!(get(&config, "connect/retry/period_init_ms"), CONNECT_RETRY_PERIOD_INIT_MS);
        assert_eq!(get(&config, "connect/retry/period_max_ms"), CONNECT_RETRY_PERIOD_MAX_MS);
        assert_eq!(
            get(&config, "connect/retry/period_increase_factor"),
            CONNECT_RETRY_PERIOD_INCREASE_FACTOR
        );
        // `--connect` alone replaces both default lists (no inherited listener).
        let flags = SessionOptions {
            overrides: Overrides {
                connect: Some(vec!["tcp/10.0.0.1:7447".into()]),
                multicast_scouting: Some(true),
                ..Overrides::default()
            },
            ..default
        };
        let config = flags.to_config().expect("config");
        assert_eq!(get(&config, "connect/endpoints"), serde_json::json!(["tcp/10.0.0.1:7447"]));
        assert_eq!(get(&config, "listen/endpoints"), serde_json::json!([]));
        assert_eq!(get(&config, "scouting/multicast/enabled"), true);
    }

    #[test]
    fn the_file_wins_over_the_defaults_and_the_flags_over_the_file() {
        let text = r#"{
            // a comment, as JSON5 allows
            mode: "client",
            connect: { endpoints: ["tcp/10.0.0.2:7447"] },
            scouting: { multicast: { enabled: true }, delay: 250 },
            transport: { unicast: { max_sessions: 7 } },
        }"#;
        let default = SessionOptions::router("tcp/127.0.0.1:7447");
        let options = default.clone().with_zenoh_config(Some(file(text)));
        let config = options.to_config().expect("config");
        assert_eq!(get(&config, "mode"), "client");
        assert_eq!(get(&config, "connect/endpoints"), serde_json::json!(["tcp/10.0.0.2:7447"]));
        // The file names an endpoint list, so the default listener is not added.
        assert_ne!(get(&config, "listen/endpoints"), serde_json::json!(["tcp/127.0.0.1:7447"]));
        assert_eq!(get(&config, "scouting/multicast/enabled"), true, "the file turned it on");
        assert_eq!(get(&config, "scouting/delay"), 250);
        assert_eq!(get(&config, "transport/unicast/max_sessions"), 7, "any zenoh option");

        let flagged = SessionOptions {
            overrides: Overrides {
                mode: Some(Mode::Peer),
                listen: Some(vec!["tcp/127.0.0.1:0".into()]),
                ..Overrides::default()
            },
            ..options
        };
        let config = flagged.to_config().expect("config");
        assert_eq!(get(&config, "mode"), "peer");
        assert_eq!(get(&config, "listen/endpoints"), serde_json::json!(["tcp/127.0.0.1:0"]));
        assert_eq!(
            get(&config, "connect/endpoints"),
            serde_json::json!(["tcp/10.0.0.2:7447"]),
            "a flag changes only what it names"
        );
    }

    #[test]
    fn a_file_silent_on_our_settings_gets_the_defaults() {
        let quiet = file(r#"{ transport: { link: { tx: { lease: 5000 } } } }"#);
        let options = SessionOptions::client("tcp/127.0.0.1:7447").with_zenoh_config(Some(quiet));
        let config = options.to_config().expect("config");
        assert_eq!(get(&config, "mode"), "client");
        assert_eq!(get(&config, "connect/endpoints"), serde_json::json!(["tcp/127.0.0.1:7447"]));
        assert_eq!(get(&config, "scouting/multicast/enabled"), false, "off unless turned on");
        assert_eq!(get(&config, "scouting/delay"), 0);
        assert_eq!(get(&config, "transport/link/tx/lease"), 5000);
        assert_eq!(get(&config, "connect/retry/period_max_ms"), CONNECT_RETRY_PERIOD_MAX_MS);
    }

    #[test]
    fn a_file_naming_one_retry_setting_keeps_it_and_gets_the_others() {
        let slow = file(r#"{ connect: { retry: { period_max_ms: 8000 } } }"#);
        let options = SessionOptions::client("tcp/127.0.0.1:7447").with_zenoh_config(Some(slow));
        let config = options.to_config().expect("config");
        assert_eq!(get(&config, "connect/retry/period_max_ms"), 8000, "the file's");
        assert_eq!(get(&config, "connect/retry/period_init_ms"), CONNECT_RETRY_PERIOD_INIT_MS);
        assert_eq!(
            get(&config, "connect/retry/period_increase_factor"),
            CONNECT_RETRY_PERIOD_INCREASE_FACTOR
        );
    }

    #[test]
    fn bad_files_are_clear_errors() {
        let dir = tempfile::tempdir().expect("tmp");
        let missing = ZenohConfigFile::load(dir.path().join("absent.json5")).expect_err("absent");
        assert!(missing.to_string().contains("absent.json5"), "{missing}");
        for (text, says) in [
            ("{ mode: ", "JSON5"),
            ("[1, 2]", "object"),
            (r#"{ mode: "sideways" }"#, "sideways"),
            (r#"{ no_such_setting: 1 }"#, "no_such_setting"),
        ] {
            let path = dir.path().join("bad.json5");
            std::fs::write(&path, text).expect("write");
            let error = ZenohConfigFile::load(&path).expect_err(text).to_string();
            assert!(error.contains("bad.json5") && error.contains(says), "{text}: {error}");
        }
    }

    /// Each error says its cause once: a cause in the message is not also the `source()`.
    #[test]
    fn an_error_says_its_cause_once() {
        let port = TransportError::from(std::io::Error::from(std::io::ErrorKind::AddrInUse));
        assert_eq!(port.to_string(), "no free loopback port: address in use");
        assert!(std::error::Error::source(&port).is_none(), "said and returned: {port}");
    }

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
