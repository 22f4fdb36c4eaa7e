//! # secure: a ready secure Zenoh deployment for the fleet
//!
//! [`init`] writes, into one directory, everything a fleet needs to run its Zenoh network with
//! authenticated, encrypted sessions and access control at the router:
//! - `ca.pem` and `ca-key.pem`: a certificate authority (its key is needed only to issue
//!   certificates; keep it off the fleet's machines);
//! - `{role}.pem` and `{role}-key.pem` for the router, the coordinator, the observer and
//!   each robot (`robot-r0`, …), signed by the CA;
//! - `passwords.txt`: the router's user/password dictionary, one `user:password` a line;
//! - `router.json5`, `coordinator.json5`, `observer.json5`, `robot-{id}.json5`: one
//!   standard zenoh configuration per role, with absolute paths, so each works from any
//!   directory, with `fleet … --zenoh-config FILE` or `zenohd -c router.json5`.
//!
//! Private keys, the dictionary and the client configurations (which hold a password) are
//! written with mode 0600. Every session is TLS with mutual certificates (`enable_mtls`)
//! *and* a user/password; the router's access control ([`acl`]) matches each session by its
//! certificate's common name and its user name, which are both the role's name.
//!
//! [`check_credentials`] tells a process started with another role's configuration (a
//! robot with another robot's file) before its session opens: the router would deny it
//! everything without a word.
//!
//! The generation lives in its own crate, not in `transport`, so that the libraries every
//! process links (robot, coordinator, simulator) do not carry the certificate generator.

use std::collections::BTreeSet;
use std::net::IpAddr;
use std::path::{Path, PathBuf};

use proto::RobotId;
use rand::Rng;
use rand::distr::Alphanumeric;
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose,
};
use serde_json::{Value, json};
use time::Duration;

pub mod acl;
pub mod credentials;

pub use acl::Role;
pub use credentials::{Credentials, CredentialsError, check_credentials};
/// The certificates' clock type (`init` takes the current time from its caller).
pub use time::OffsetDateTime;

/// The default port of the router's TLS listener (zenoh's usual port).
pub const DEFAULT_PORT: u16 = 7447;

/// Default validity of the role certificates, days.
pub const DEFAULT_VALID_DAYS: u32 = 365;

/// Validity of a new CA: ten years.
const CA_VALID_DAYS: i64 = 3650;

/// The common name of every CA [`init`] makes.
const CA_COMMON_NAME: &str = "xdrive-fleet CA";

/// Length of the generated passwords (alphanumeric: about 143 bits).
const PASSWORD_LEN: usize = 24;

/// What [`init`] generates.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ProfileSpec {
    /// Where the files go (created if missing; must not hold a profile already).
    pub dir: PathBuf,
    /// The robots, one certificate and config each.
    pub robots: Vec<RobotId>,
    /// DNS names and IP addresses clients reach the router by: the router certificate's
    /// subject alternative names. Clients connect to the first.
    pub router_hosts: Vec<String>,
    /// The router's TLS port.
    pub port: u16,
    /// The router's listen endpoint; `None` is `tls/0.0.0.0:{port}`.
    pub listen: Option<String>,
    /// Validity of the role certificates, days from now.
    pub valid_days: u32,
    /// A directory holding `ca.pem` and `ca-key.pem` from an earlier [`init`]: sign the new
    /// certificates with that CA (rotation) instead of creating one.
    pub existing_ca: Option<PathBuf>,
}

impl ProfileSpec {
    /// A profile in `dir` for `robots`, with a router reached as `localhost` or
    /// `127.0.0.1` on port [`DEFAULT_PORT`], a new CA and [`DEFAULT_VALID_DAYS`].
    pub fn new(dir: impl Into<PathBuf>, robots: Vec<RobotId>) -> Self {
        Self {
            dir: dir.into(),
            robots,
            router_hosts: vec!["localhost".to_owned(), "127.0.0.1".to_owned()],
            port: DEFAULT_PORT,
            listen: None,
            valid_days: DEFAULT_VALID_DAYS,
            existing_ca: None,
        }
    }
}

/// The files [`init`] wrote (absolute paths).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Profile {
    /// The profile's directory.
    pub dir: PathBuf,
    /// The endpoint the router listens on.
    pub listen_endpoint: String,
    /// The endpoint every client connects to.
    pub connect_endpoint: String,
    /// The router's zenoh config.
    pub router: PathBuf,
    /// The coordinator's zenoh config.
    pub coordinator: PathBuf,
    /// The observer's zenoh config.
    pub observer: PathBuf,
    /// Each robot's zenoh config, in the order of [`ProfileSpec::robots`].
    pub robots: Vec<(RobotId, PathBuf)>,
    /// The CA certificate.
    pub ca_certificate: PathBuf,
    /// The user/password dictionary.
    pub passwords: PathBuf,
}

impl Profile {
    /// The zenoh config of `role`.
    pub fn config(&self, role: &Role) -> Option<&Path> {
        match role {
            Role::Coordinator => Some(&self.coordinator),
            Role::Observer => Some(&self.observer),
            Role::Robot(id) => {
                self.robots.iter().find(|(robot, _)| robot == id).map(|(_, path)| path.as_path())
            }
        }
    }
}

/// Why a profile could not be written.
#[derive(Debug, thiserror::Error)]
pub enum SecureError {
    /// The request itself is wrong (no robots, a duplicate, no router host…).
    #[error("{0}")]
    Invalid(String),
    /// A file would be overwritten.
    #[error("{} already exists: write a new profile into an empty directory", .0.display())]
    Exists(PathBuf),
    /// Reading or writing a file failed.
    #[error("{}: {error}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What failed (said in the message, so not also the `source()`).
        error: std::io::Error,
    },
    /// Generating or parsing a certificate or key failed.
    #[error("certificate {what}: {error}")]
    Certificate {
        /// Which one.
        what: String,
        /// rcgen's error (said in the message, so not also the `source()`).
        error: rcgen::Error,
    },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> SecureError + '_ {
    move |error| SecureError::Io { path: path.to_owned(), error }
}

fn cert_error(what: impl Into<String>) -> impl FnOnce(rcgen::Error) -> SecureError {
    let what = what.into();
    move |error| SecureError::Certificate { what, error }
}

/// `tls/HOST:PORT`, with an IPv6 address in brackets.
pub fn tls_endpoint(host: &str, port: u16) -> String {
    match host.parse::<IpAddr>() {
        Ok(IpAddr::V6(v6)) => format!("tls/[{v6}]:{port}"),
        _ => format!("tls/{host}:{port}"),
    }
}

/// Writes a complete secure profile as `spec` says; `now` starts the certificates'
/// validity (one hour earlier, for clocks a little behind).
pub fn init(spec: &ProfileSpec, now: OffsetDateTime) -> Result<Profile, SecureError> {
    validate(spec)?;
    std::fs::create_dir_all(&spec.dir).map_err(io(&spec.dir))?;
    let dir = std::fs::canonicalize(&spec.dir).map_err(io(&spec.dir))?;
    let roles: Vec<Role> = [Role::Coordinator, Role::Observer]
        .into_iter()
        .chain(spec.robots.iter().cloned().map(Role::Robot))
        .collect();
    let file = |name: String| dir.join(name);
    let mut outputs = vec![file("router.pem".into()), file("router-key.pem".into())];
    outputs.extend(["ca.pem", "passwords.txt", "router.json5"].map(|name| file(name.into())));
    if spec.existing_ca.is_none() {
        outputs.push(file("ca-key.pem".into()));
    }
    for role in &roles {
        let name = role.name();
        outputs.extend(
            [format!("{name}.pem"), format!("{name}-key.pem"), format!("{name}.json5")].map(file),
        );
    }
    if let Some(existing) = outputs.iter().find(|path| path.exists()) {
        return Err(SecureError::Exists(existing.clone()));
    }

    let not_before = now - Duration::hours(1);
    let (ca_pem, ca) = match &spec.existing_ca {
        Some(ca_dir) => load_ca(ca_dir)?,
        None => {
            let (ca_pem, ca_key_pem, ca) = new_ca(not_before)?;
            write_private(&file("ca-key.pem".into()), &ca_key_pem)?;
            (ca_pem, ca)
        }
    };
    let ca_certificate = file("ca.pem".into());
    write_public(&ca_certificate, &ca_pem)?;

    let leaf_until = not_before + Duration::days(i64::from(spec.valid_days));
    let tls = |name: &str| (file(format!("{name}.pem")), file(format!("{name}-key.pem")));
    let (router_cert, router_key) = tls("router");
    issue(
        &ca,
        "router",
        &spec.router_hosts,
        true,
        not_before,
        leaf_until,
        &router_cert,
        &router_key,
    )?;

    let mut dictionary = String::new();
    let mut passwords = Vec::with_capacity(roles.len());
    for role in &roles {
        let name = role.name();
        let (cert, key) = tls(&name);
        issue(&ca, &name, &[], false, not_before, leaf_until, &cert, &key)?;
        let password: String =
            rand::rng().sample_iter(&Alphanumeric).take(PASSWORD_LEN).map(char::from).collect();
        dictionary.push_str(&format!("{name}:{password}\n"));
        passwords.push(password);
    }
    let dictionary_path = file("passwords.txt".into());
    write_private(&dictionary_path, &dictionary)?;

    let listen_endpoint = spec.listen.clone().unwrap_or_else(|| tls_endpoint("0.0.0.0", spec.port));
    let connect_endpoint = tls_endpoint(&spec.router_hosts[0], spec.port);
    let router_config = router_config(
        &listen_endpoint,
        &ca_certificate,
        (&router_cert, &router_key),
        &dictionary_path,
        &roles,
    );
    let router = file("router.json5".into());
    let usage = format!("fleet router --zenoh-config {0}   (or: zenohd -c {0})", router.display());
    write_public(&router, &json5_file("the router", &usage, &router_config))?;

    let mut written = Vec::with_capacity(roles.len());
    for (role, password) in roles.iter().zip(passwords) {
        let name = role.name();
        let (cert, key) = tls(&name);
        let config =
            client_config(&connect_endpoint, &ca_certificate, (&cert, &key), (&name, &password));
        let path = file(format!("{name}.json5"));
        let usage = match role {
            Role::Coordinator => format!("fleet coordinator --zenoh-config {}", path.display()),
            Role::Observer => {
                format!("any zenoh client: zenoh.Config.from_file(\"{}\")", path.display())
            }
            Role::Robot(id) => format!("fleet robot --id {id} --zenoh-config {}", path.display()),
        };
        write_private(&path, &json5_file(&name, &usage, &config))?;
        written.push((role.clone(), path));
    }
    let config_of = |wanted: &Role| {
        written.iter().find(|(role, _)| role == wanted).map(|(_, path)| path.clone())
    };
    Ok(Profile {
        listen_endpoint,
        connect_endpoint,
        router,
        coordinator: config_of(&Role::Coordinator).unwrap_or_default(),
        observer: config_of(&Role::Observer).unwrap_or_default(),
        robots: spec
            .robots
            .iter()
            .map(|id| (id.clone(), config_of(&Role::Robot(id.clone())).unwrap_or_default()))
            .collect(),
        ca_certificate,
        passwords: dictionary_path,
        dir,
    })
}

fn validate(spec: &ProfileSpec) -> Result<(), SecureError> {
    let invalid = |message: String| Err(SecureError::Invalid(message));
    if spec.robots.is_empty() {
        return invalid("name at least one robot".to_owned());
    }
    let mut seen = BTreeSet::new();
    for id in &spec.robots {
        if !seen.insert(id) {
            return invalid(format!("robot {id} is listed twice"));
        }
    }
    if spec.router_hosts.is_empty() {
        return invalid("name at least one router host (a DNS name or IP address)".to_owned());
    }
    if spec.port == 0 {
        return invalid("the router port must not be 0: clients need to know it".to_owned());
    }
    if spec.valid_days == 0 {
        return invalid("certificates must be valid for at least one day".to_owned());
    }
    Ok(())
}

/// The CA's parameters: what its certificate says, and what an [`Issuer`] needs to sign.
fn ca_params(not_before: OffsetDateTime) -> CertificateParams {
    let mut params = CertificateParams::default();
    params.distinguished_name = rcgen::DistinguishedName::new();
    params.distinguished_name.push(DnType::CommonName, CA_COMMON_NAME);
    params.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    params.not_before = not_before;
    params.not_after = not_before + Duration::days(CA_VALID_DAYS);
    params
}

fn new_ca(
    not_before: OffsetDateTime,
) -> Result<(String, String, Issuer<'static, KeyPair>), SecureError> {
    let params = ca_params(not_before);
    let key = KeyPair::generate().map_err(cert_error("CA key"))?;
    let cert = params.self_signed(&key).map_err(cert_error("CA"))?;
    let key_pem = key.serialize_pem();
    Ok((cert.pem(), key_pem, Issuer::new(params, key)))
}

/// The CA of an earlier profile. Its subject and key usages are the ones [`ca_params`]
/// gives every CA this crate makes, so the issuer is rebuilt from its key alone; the
/// certificate must hold that key's public key (a `ca.pem` and `ca-key.pem` that do not
/// belong together are refused).
fn load_ca(ca_dir: &Path) -> Result<(String, Issuer<'static, KeyPair>), SecureError> {
    let cert_path = ca_dir.join("ca.pem");
    let key_path = ca_dir.join("ca-key.pem");
    let cert_pem = std::fs::read_to_string(&cert_path).map_err(io(&cert_path))?;
    let key_pem = std::fs::read_to_string(&key_path).map_err(io(&key_path))?;
    let key = KeyPair::from_pem(&key_pem).map_err(cert_error(key_path.display().to_string()))?;
    let der = pem::parse(&cert_pem).map_err(|error| {
        SecureError::Invalid(format!("{}: not a PEM certificate: {error}", cert_path.display()))
    })?;
    let public_key = key.public_key_raw();
    let matches = der.tag() == "CERTIFICATE"
        && der.contents().windows(public_key.len()).any(|window| window == public_key);
    if !matches {
        return Err(SecureError::Invalid(format!(
            "{} is not the certificate of {}",
            cert_path.display(),
            key_path.display()
        )));
    }
    Ok((cert_pem, Issuer::new(ca_params(OffsetDateTime::UNIX_EPOCH), key)))
}

/// Issues `name`'s certificate (common name `name`, for client authentication, and for
/// server authentication under `hosts` when `server`) and writes it with its key.
#[allow(clippy::too_many_arguments)]
fn issue(
    ca: &Issuer<'_, KeyPair>,
    name: &str,
    hosts: &[String],
    server: bool,
    not_before: OffsetDateTime,
    not_after: OffsetDateTime,
    cert_path: &Path,
    key_path: &Path,
) -> Result<(), SecureError> {
    let mut params = CertificateParams::new(hosts.to_vec()).map_err(cert_error(name))?;
    params.distinguished_name = rcgen::DistinguishedName::new();
    params.distinguished_name.push(DnType::CommonName, name);
    params.is_ca = IsCa::ExplicitNoCa;
    params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
    params.extended_key_usages = vec![ExtendedKeyUsagePurpose::ClientAuth];
    if server {
        params.extended_key_usages.push(ExtendedKeyUsagePurpose::ServerAuth);
    }
    params.use_authority_key_identifier_extension = true;
    params.not_before = not_before;
    params.not_after = not_after;
    let key = KeyPair::generate().map_err(cert_error(format!("{name} key")))?;
    let cert = params.signed_by(&key, ca).map_err(cert_error(name))?;
    write_private(key_path, &key.serialize_pem())?;
    write_public(cert_path, &cert.pem())
}

fn router_config(
    listen: &str,
    ca: &Path,
    (cert, key): (&Path, &Path),
    dictionary: &Path,
    roles: &[Role],
) -> Value {
    let tls = json!({
        "root_ca_certificate": ca,
        "listen_certificate": cert,
        "listen_private_key": key,
        "enable_mtls": true,
        "close_link_on_expiration": true,
    });
    let mut config = session_config("router", (&[], &[listen]), tls);
    config["transport"]["auth"] = json!({ "usrpwd": { "dictionary_file": dictionary } });
    config["access_control"] = acl::access_control(roles);
    config
}

fn client_config(
    connect: &str,
    ca: &Path,
    (cert, key): (&Path, &Path),
    (user, password): (&str, &str),
) -> Value {
    let tls = json!({
        "root_ca_certificate": ca,
        "connect_certificate": cert,
        "connect_private_key": key,
        "enable_mtls": true,
        "verify_name_on_connect": true,
        "close_link_on_expiration": true,
    });
    let mut config = session_config("client", (&[connect], &[]), tls);
    config["transport"]["auth"] = json!({ "usrpwd": { "user": user, "password": password } });
    config
}

/// What every role's config shares: mode, endpoints, no multicast scouting, TLS links only.
fn session_config(mode: &str, (connect, listen): (&[&str], &[&str]), tls: Value) -> Value {
    json!({
        "mode": mode,
        "connect": { "endpoints": connect },
        "listen": { "endpoints": listen },
        "scouting": { "multicast": { "enabled": false }, "delay": 0 },
        "transport": { "link": { "protocols": ["tls"], "tls": tls } },
    })
}

fn json5_file(role: &str, usage: &str, config: &Value) -> String {
    let body = serde_json::to_string_pretty(config).unwrap_or_else(|_| config.to_string());
    format!(
        "// zenoh configuration of {role}, written by `fleet secure init`.\n// Use: {usage}\n{body}\n"
    )
}

fn write_public(path: &Path, text: &str) -> Result<(), SecureError> {
    write_with_mode(path, text, 0o644)
}

fn write_private(path: &Path, text: &str) -> Result<(), SecureError> {
    write_with_mode(path, text, 0o600)
}

/// Creates `path` (never overwrites) with `mode` from the start, so a secret is never
/// readable by others even for a moment.
fn write_with_mode(path: &Path, text: &str, mode: u32) -> Result<(), SecureError> {
    use std::io::Write as _;
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create_new(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt as _;
        options.mode(mode);
    }
    #[cfg(not(unix))]
    let _ = mode;
    let mut file = options.open(path).map_err(io(path))?;
    file.write_all(text.as_bytes()).map_err(io(path))?;
    #[cfg(unix)]
    {
        // The process umask may have taken bits away from `mode`; never added any.
        use std::os::unix::fs::PermissionsExt as _;
        file.set_permissions(std::fs::Permissions::from_mode(mode)).map_err(io(path))?;
    }
    file.sync_all().map_err(io(path))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn robots(ids: &[&str]) -> Vec<RobotId> {
        ids.iter().map(|id| RobotId::new(*id).expect("id")).collect()
    }

    #[cfg(unix)]
    fn mode(path: &Path) -> u32 {
        use std::os::unix::fs::PermissionsExt as _;
        std::fs::metadata(path).expect("metadata").permissions().mode() & 0o777
    }

    #[test]
    fn init_writes_every_file_with_absolute_paths_and_private_modes() {
        let tmp = tempfile::tempdir().expect("tmp");
        let spec = ProfileSpec::new(tmp.path().join("profile"), robots(&["r0", "r1"]));
        let profile = init(&spec, OffsetDateTime::now_utc()).expect("init");
        assert!(profile.dir.is_absolute());
        assert_eq!(profile.connect_endpoint, "tls/localhost:7447");
        assert_eq!(profile.listen_endpoint, "tls/0.0.0.0:7447");
        let names: BTreeSet<String> = std::fs::read_dir(&profile.dir)
            .expect("dir")
            .map(|entry| entry.expect("entry").file_name().to_string_lossy().into_owned())
            .collect();
        let mut expected: BTreeSet<String> = [
            "ca.pem",
            "ca-key.pem",
            "passwords.txt",
            "router.json5",
            "router.pem",
            "router-key.pem",
        ]
        .map(String::from)
        .into();
        for role in ["coordinator", "observer", "robot-r0", "robot-r1"] {
            for suffix in [".pem", "-key.pem", ".json5"] {
                expected.insert(format!("{role}{suffix}"));
            }
        }
        assert_eq!(names, expected);
        #[cfg(unix)]
        for name in &names {
            let secret = name.ends_with("-key.pem")
                || name == "passwords.txt"
                || (name.ends_with(".json5") && name != "router.json5");
            let expected = if secret { 0o600 } else { 0o644 };
            assert_eq!(mode(&profile.dir.join(name)), expected, "{name}");
        }
        let dictionary = std::fs::read_to_string(&profile.passwords).expect("dictionary");
        let users: Vec<&str> =
            dictionary.lines().filter_map(|line| line.split_once(':')).map(|(u, _)| u).collect();
        assert_eq!(users, ["coordinator", "observer", "robot-r0", "robot-r1"]);
        for path in [&profile.router, &profile.coordinator, &profile.observer]
            .into_iter()
            .chain(profile.robots.iter().map(|(_, path)| path))
        {
            let file = transport::ZenohConfigFile::load(path).expect("zenoh accepts the file");
            assert!(file.names("transport/link/tls/root_ca_certificate"), "{}", path.display());
            let config = file.zenoh_config().expect("config");
            let ca = config.get_json("transport/link/tls/root_ca_certificate").expect("ca");
            assert!(ca.contains(&*profile.dir.to_string_lossy()), "absolute path: {ca}");
        }
        assert_eq!(
            profile.config(&Role::Robot(robots(&["r1"])[0].clone())),
            Some(&*profile.robots[1].1)
        );
    }

    #[test]
    fn init_never_overwrites_and_rotates_with_the_same_ca() {
        let tmp = tempfile::tempdir().expect("tmp");
        let first = ProfileSpec::new(tmp.path().join("v1"), robots(&["r0"]));
        let v1 = init(&first, OffsetDateTime::now_utc()).expect("first");
        let again = init(&first, OffsetDateTime::now_utc()).expect_err("a second init");
        assert!(matches!(again, SecureError::Exists(_)), "{again}");
        let rotated = ProfileSpec {
            existing_ca: Some(v1.dir.clone()),
            ..ProfileSpec::new(tmp.path().join("v2"), robots(&["r0"]))
        };
        let v2 = init(&rotated, OffsetDateTime::now_utc()).expect("rotation");
        let ca = |profile: &Profile| std::fs::read_to_string(&profile.ca_certificate).expect("ca");
        assert_eq!(ca(&v1), ca(&v2), "the same CA signs the new certificates");
        assert!(!v2.dir.join("ca-key.pem").exists(), "the CA key stays where it was");
        let cert = |profile: &Profile| {
            std::fs::read_to_string(profile.dir.join("robot-r0.pem")).expect("cert")
        };
        assert_ne!(cert(&v1), cert(&v2), "a new robot certificate");

        // A CA key that is not the certificate's is refused.
        let v3 = ProfileSpec::new(tmp.path().join("v3"), robots(&["r0"]));
        let other = init(&v3, OffsetDateTime::now_utc()).expect("another CA");
        let mixed = tmp.path().join("mixed");
        std::fs::create_dir_all(&mixed).expect("dir");
        std::fs::copy(&v1.ca_certificate, mixed.join("ca.pem")).expect("copy");
        std::fs::copy(other.dir.join("ca-key.pem"), mixed.join("ca-key.pem")).expect("copy");
        let spec = ProfileSpec {
            existing_ca: Some(mixed),
            ..ProfileSpec::new(tmp.path().join("v4"), robots(&["r0"]))
        };
        let error = init(&spec, OffsetDateTime::now_utc()).expect_err("a mismatched CA");
        assert!(error.to_string().contains("is not the certificate of"), "{error}");
    }

    #[test]
    fn bad_requests_are_refused_before_writing() {
        let tmp = tempfile::tempdir().expect("tmp");
        let dir = tmp.path().join("p");
        let cases = [
            ProfileSpec::new(&dir, Vec::new()),
            ProfileSpec::new(&dir, robots(&["r0", "r0"])),
            ProfileSpec { router_hosts: Vec::new(), ..ProfileSpec::new(&dir, robots(&["r0"])) },
            ProfileSpec { port: 0, ..ProfileSpec::new(&dir, robots(&["r0"])) },
            ProfileSpec { valid_days: 0, ..ProfileSpec::new(&dir, robots(&["r0"])) },
        ];
        for spec in cases {
            let error = init(&spec, OffsetDateTime::now_utc()).expect_err("an invalid spec");
            assert!(matches!(error, SecureError::Invalid(_)), "{error}");
        }
        assert!(!dir.exists());
    }

    /// A profile error says its cause once (it said it twice in a chain: `{path}: {source}`
    /// with the source returned too).
    #[test]
    fn a_profile_error_says_its_cause_once() {
        let tmp = tempfile::tempdir().expect("tmp");
        let file = tmp.path().join("a-file");
        std::fs::write(&file, "").expect("write");
        // A directory under a regular file cannot be created.
        let spec = ProfileSpec::new(file.join("profile"), robots(&["r0"]));
        let error = init(&spec, OffsetDateTime::now_utc()).expect_err("not a directory");
        assert!(matches!(error, SecureError::Io { .. }), "{error}");
        assert!(error.to_string().ends_with("Not a directory (os error 20)"), "{error}");
        assert!(std::error::Error::source(&error).is_none(), "said and returned: {error}");
    }

    #[test]
    fn endpoints_bracket_ipv6() {
        assert_eq!(tls_endpoint("fleet.local", 7447), "tls/fleet.local:7447");
        assert_eq!(tls_endpoint("10.0.0.2", 1), "tls/10.0.0.2:1");
        assert_eq!(tls_endpoint("::1", 7447), "tls/[::1]:7447");
    }
}
