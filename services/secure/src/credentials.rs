//! Whose credentials a session's zenoh configuration holds, checked before the session opens.
//!
//! The router's access control knows a session by its user name and its client
//! certificate's common name, both the role's name ([`Role::name`]). A robot started with
//! another robot's configuration (`fleet robot --id r0 --zenoh-config robot-r1.json5`)
//! connects, says it is running, and has everything it publishes denied without a word.
//! [`check_credentials`] refuses that at start-up: a user name or common name that names a
//! fleet role other than the ones the process runs as is an error. A name that is no fleet
//! role (another deployment's) is left to that deployment's router.

use std::path::{Path, PathBuf};

use crate::Role;

/// The credentials name another role than the process runs as.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "its {what} is `{found}`, not `{expected}`: the router's access control would deny \
     everything this process publishes (`{expected}.json5` of the profile holds {expected}'s \
     credentials)"
)]
pub struct CredentialsError {
    /// Which credential: "user name", or "certificate {path}'s common name".
    pub what: String,
    /// The role it names.
    pub found: String,
    /// The role the process runs as (the first accepted one).
    pub expected: String,
}

/// What a zenoh configuration says a session is.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Credentials {
    /// `transport/auth/usrpwd/user`.
    pub user: Option<String>,
    /// `transport/link/tls/connect_certificate`: the client certificate's PEM file.
    pub certificate: Option<PathBuf>,
    /// That certificate's subject common name, when it could be read.
    pub certificate_common_name: Option<String>,
}

impl Credentials {
    /// The credentials of a user name and a client certificate file (read once, here).
    pub fn new(user: Option<String>, certificate: Option<PathBuf>) -> Self {
        let certificate_common_name = certificate.as_deref().and_then(certificate_common_name);
        Credentials { user, certificate, certificate_common_name }
    }
}

/// Refuses `credentials` whose user name or certificate common name is a fleet role not in
/// `accepted` (which names the roles the process may run as, the expected one first).
///
/// A certificate that cannot be read or holds no common name is not refused here: zenoh
/// itself reports what is wrong with it when the session opens.
pub fn check_credentials(
    accepted: &[Role],
    credentials: &Credentials,
) -> Result<(), CredentialsError> {
    let Some(expected) = accepted.first() else { return Ok(()) };
    let check = |what: String, name: &str| match Role::from_name(name) {
        Some(role) if !accepted.contains(&role) => {
            Err(CredentialsError { what, found: role.name(), expected: expected.name() })
        }
        _ => Ok(()),
    };
    if let Some(user) = &credentials.user {
        check("user name".to_owned(), user)?;
    }
    if let (Some(path), Some(common_name)) =
        (&credentials.certificate, &credentials.certificate_common_name)
    {
        check(format!("certificate {}'s common name", path.display()), common_name)?;
    }
    Ok(())
}

/// The subject common name of the first certificate in the PEM file at `path`.
pub fn certificate_common_name(path: &Path) -> Option<String> {
    let text = std::fs::read_to_string(path).ok()?;
    let pem = pem::parse_many(text).ok()?.into_iter().find(|pem| pem.tag() == "CERTIFICATE")?;
    subject_common_name(pem.contents())
}

/// DER tags of the few ASN.1 types the walk below meets.
const SEQUENCE: u8 = 0x30;
const SET: u8 = 0x31;
const OBJECT_IDENTIFIER: u8 = 0x06;
/// `[0] EXPLICIT Version` of a v3 certificate.
const VERSION: u8 = 0xa0;
/// The OID 2.5.4.3, `id-at-commonName`, as DER content bytes.
const COMMON_NAME_OID: [u8; 3] = [0x55, 0x04, 0x03];

/// One DER element at the start of `der`: its tag, its content, and the bytes after it.
/// `None` for anything malformed (a long tag number, a length past the end, an indefinite
/// length, which DER forbids).
fn element(der: &[u8]) -> Option<(u8, &[u8], &[u8])> {
    let (&tag, rest) = der.split_first()?;
    if tag & 0x1f == 0x1f {
        return None;
    }
    let (&first, rest) = rest.split_first()?;
    let (len, rest) = if first < 0x80 {
        (usize::from(first), rest)
    } else {
        let n_bytes = usize::from(first & 0x7f);
        if n_bytes == 0 || n_bytes > std::mem::size_of::<usize>() || rest.len() < n_bytes {
            return None;
        }
        let (len_bytes, rest) = rest.split_at(n_bytes);
        (len_bytes.iter().fold(0_usize, |len, &byte| (len << 8) | usize::from(byte)), rest)
    };
    if rest.len() < len {
        return None;
    }
    let (content, after) = rest.split_at(len);
    Some((tag, content, after))
}

/// The elements inside a constructed element's content.
fn elements(mut der: &[u8]) -> impl Iterator<Item = (u8, &[u8])> {
    std::iter::from_fn(move || {
        let (tag, content, rest) = element(der)?;
        der = rest;
        Some((tag, content))
    })
}

/// `Certificate → TBSCertificate → subject → RDN sets → commonName`.
fn subject_common_name(der: &[u8]) -> Option<String> {
    let (SEQUENCE, certificate, _) = element(der)? else { return None };
    let (SEQUENCE, tbs, _) = element(certificate)? else { return None };
    let mut fields = elements(tbs).peekable();
    if fields.peek().is_some_and(|(tag, _)| *tag == VERSION) {
        fields.next();
    }
    // serialNumber, signature, issuer, validity, then subject.
    let (tag, subject) = fields.nth(4)?;
    if tag != SEQUENCE {
        return None;
    }
    for (tag, set) in elements(subject) {
        if tag != SET {
            return None;
        }
        for (tag, attribute) in elements(set) {
            if tag != SEQUENCE {
                return None;
            }
            let mut parts = elements(attribute);
            let (OBJECT_IDENTIFIER, oid) = parts.next()? else { return None };
            if oid == COMMON_NAME_OID {
                let (_string_type, value) = parts.next()?;
                return String::from_utf8(value.to_vec()).ok();
            }
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::RobotId;

    fn robot(id: &str) -> Role {
        Role::Robot(RobotId::new(id).expect("id"))
    }

    /// The common names of the certificates `init` writes read back as their roles' names;
    /// anything that is not a certificate has none.
    #[test]
    fn common_names_are_read_from_the_profiles_certificates() {
        let tmp = tempfile::tempdir().expect("tmp");
        let ids = vec![RobotId::new("r0").expect("id"), RobotId::new("r1").expect("id")];
        let spec = crate::ProfileSpec::new(tmp.path().join("p"), ids);
        let profile = crate::init(&spec, crate::OffsetDateTime::now_utc()).expect("init");
        for name in ["robot-r0", "robot-r1", "coordinator", "observer", "router"] {
            let path = profile.dir.join(format!("{name}.pem"));
            assert_eq!(certificate_common_name(&path).as_deref(), Some(name), "{name}");
        }
        let ca = certificate_common_name(&profile.ca_certificate);
        assert_eq!(ca.as_deref(), Some("xdrive-fleet CA"));
        assert_eq!(certificate_common_name(&profile.dir.join("robot-r0-key.pem")), None);
        assert_eq!(certificate_common_name(&profile.passwords), None);
        assert_eq!(certificate_common_name(&tmp.path().join("absent.pem")), None);
        // Cut short anywhere, a certificate's DER gives no name (and never panics).
        let pem = std::fs::read_to_string(profile.dir.join("robot-r0.pem")).expect("read");
        let der = pem::parse(pem).expect("pem").into_contents();
        for len in 0..der.len() {
            assert_eq!(subject_common_name(&der[..len]), None, "cut at {len}");
        }
    }

    #[test]
    fn another_roles_credentials_are_refused_and_unknown_names_pass() {
        let tmp = tempfile::tempdir().expect("tmp");
        let ids = vec![RobotId::new("r0").expect("id"), RobotId::new("r1").expect("id")];
        let spec = crate::ProfileSpec::new(tmp.path().join("p"), ids);
        let profile = crate::init(&spec, crate::OffsetDateTime::now_utc()).expect("init");
        let cert = |name: &str| Some(profile.dir.join(format!("{name}.pem")));
        let user = |name: &str| Some(name.to_owned());
        let both = |name: &str| Credentials::new(user(name), cert(name));
        let r0 = [robot("r0")];
        assert_eq!(check_credentials(&r0, &both("robot-r0")), Ok(()));
        assert_eq!(check_credentials(&r0, &Credentials::default()), Ok(()), "no credentials");
        let alice = Credentials::new(user("alice"), None);
        assert_eq!(check_credentials(&r0, &alice), Ok(()), "another deployment's user");
        let wrong_user = check_credentials(&r0, &both("robot-r1")).expect_err("r1's user");
        assert_eq!(
            wrong_user.to_string(),
            "its user name is `robot-r1`, not `robot-r0`: the router's access control would \
             deny everything this process publishes (`robot-r0.json5` of the profile holds \
             robot-r0's credentials)"
        );
        let r1_cert = Credentials::new(user("robot-r0"), cert("robot-r1"));
        let wrong_cert = check_credentials(&r0, &r1_cert).expect_err("r1's certificate");
        assert!(wrong_cert.what.ends_with("robot-r1.pem's common name"), "{wrong_cert}");
        assert_eq!(wrong_cert.found, "robot-r1");
        let observer = check_credentials(&r0, &both("observer")).expect_err("an observer");
        assert_eq!(observer.found, "observer");
        let readers = [Role::Observer, Role::Coordinator];
        assert_eq!(check_credentials(&readers, &both("coordinator")), Ok(()));
        assert!(check_credentials(&readers, &both("robot-r0")).is_err());
    }

    #[test]
    fn role_names_parse_back() {
        for role in [Role::Coordinator, Role::Observer, robot("r0"), robot("arm_7")] {
            assert_eq!(Role::from_name(&role.name()), Some(role));
        }
        for name in ["robot-", "robot-r 1", "router", "alice", "Coordinator"] {
            assert_eq!(Role::from_name(name), None, "{name}");
        }
    }
}
