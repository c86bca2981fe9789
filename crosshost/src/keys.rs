//! A fleet's keys: its own certificate authority, and one certificate and key per member (the
//! coordinator and each host), which every session of the fleet presents and checks (mutual
//! TLS). A member is known by its certificate's common name, which the access control rules of
//! [`crate::access`] are written against.
//!
//! A keys directory holds `ca.pem` (the fleet's CA certificate, which every member needs),
//! `ca.key` (its key, which only the one who makes keys needs), and `<member>.pem` /
//! `<member>.key` for each member (`coordinator`, `host-<name>`). Keys are written 0600.

use std::io::Write;
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};

/// The fleet CA's certificate, in a keys directory.
pub const CA_CERTIFICATE: &str = "ca.pem";
/// The fleet CA's private key.
pub const CA_KEY: &str = "ca.key";

/// A process of a fleet across hosts, as its certificate names it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Member {
    Coordinator,
    /// A host process, by its name (`coordinator host --name`).
    Host(String),
}

impl Member {
    /// The stem of its files in a keys directory: `coordinator`, `host-<name>`.
    pub fn file_stem(&self) -> String {
        match self {
            Member::Coordinator => "coordinator".to_string(),
            Member::Host(name) => format!("host-{name}"),
        }
    }

    /// Its certificate's common name, which the access control rules name.
    pub fn common_name(&self) -> String {
        format!("quadfleet-{}", self.file_stem())
    }
}

/// The files one member's session uses.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MemberKeys {
    pub member: Member,
    pub ca_certificate: PathBuf,
    pub certificate: PathBuf,
    pub key: PathBuf,
}

/// Why a keys directory cannot be used or made.
#[derive(Debug, thiserror::Error)]
pub enum KeysError {
    #[error("{path}: missing (make a fleet's keys with `coordinator keys`)")]
    Missing { path: PathBuf },
    #[error("{path}: already there; keys are never overwritten (choose another directory)")]
    Exists { path: PathBuf },
    #[error("cannot write {path}: {source}")]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot make the {what}: {source}")]
    Make { what: String, source: rcgen::Error },
    #[error("`{name}` cannot name a host: use 1 to 32 of a-z, 0-9, `_` or `-`")]
    HostName { name: String },
    #[error("host `{name}` is named twice")]
    TwiceNamed { name: String },
}

impl MemberKeys {
    /// `member`'s files in `dir`, each checked to be there.
    pub fn find(dir: &Path, member: Member) -> Result<MemberKeys, KeysError> {
        let stem = member.file_stem();
        let keys = MemberKeys {
            ca_certificate: dir.join(CA_CERTIFICATE),
            certificate: dir.join(format!("{stem}.pem")),
            key: dir.join(format!("{stem}.key")),
            member,
        };
        for path in [&keys.ca_certificate, &keys.certificate, &keys.key] {
            if !path.is_file() {
                return Err(KeysError::Missing { path: path.clone() });
            }
        }
        Ok(keys)
    }
}

/// What [`make_fleet_keys`] wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MadeKeys {
    pub files: Vec<PathBuf>,
}

/// Make a fleet's CA and a certificate and key for the coordinator and for each of `hosts`,
/// valid for `valid_days` from now, in `dir` (created if need be). Nothing already there is
/// overwritten: a file in the way refuses the whole set before anything is written.
pub fn make_fleet_keys(
    dir: &Path,
    hosts: &[String],
    valid_days: u32,
) -> Result<MadeKeys, KeysError> {
    let mut members = vec![Member::Coordinator];
    for (index, name) in hosts.iter().enumerate() {
        if !scenario::hosts::is_host_name(name) {
            return Err(KeysError::HostName { name: name.clone() });
        }
        if hosts[..index].contains(name) {
            return Err(KeysError::TwiceNamed { name: name.clone() });
        }
        members.push(Member::Host(name.clone()));
    }
    let mut files = vec![dir.join(CA_CERTIFICATE), dir.join(CA_KEY)];
    for member in &members {
        let stem = member.file_stem();
        files.push(dir.join(format!("{stem}.pem")));
        files.push(dir.join(format!("{stem}.key")));
    }
    if let Some(path) = files.iter().find(|path| path.exists()) {
        return Err(KeysError::Exists { path: path.clone() });
    }
    std::fs::create_dir_all(dir).map_err(|source| KeysError::Write {
        path: dir.to_path_buf(),
        source,
    })?;

    let validity = Validity::days_from_now(valid_days);
    let (ca_certificate, ca_key, issuer) = make_ca(&validity)?;
    write_file(&dir.join(CA_CERTIFICATE), &ca_certificate, 0o644)?;
    write_file(&dir.join(CA_KEY), &ca_key, 0o600)?;
    for member in &members {
        let (certificate, key) = make_member(member, &issuer, &validity)?;
        let stem = member.file_stem();
        write_file(&dir.join(format!("{stem}.pem")), &certificate, 0o644)?;
        write_file(&dir.join(format!("{stem}.key")), &key, 0o600)?;
    }
    Ok(MadeKeys { files })
}

struct Validity {
    not_before: time::OffsetDateTime,
    not_after: time::OffsetDateTime,
}

impl Validity {
    fn days_from_now(days: u32) -> Self {
        let now = time::OffsetDateTime::now_utc();
        // A day back, for members whose clocks are a little behind the maker's.
        Self {
            not_before: now - time::Duration::days(1),
            not_after: now + time::Duration::days(i64::from(days)),
        }
    }
}

fn make_error(what: &str) -> impl FnOnce(rcgen::Error) -> KeysError + '_ {
    move |source| KeysError::Make {
        what: what.to_string(),
        source,
    }
}

fn make_ca(
    validity: &Validity,
) -> Result<(String, String, rcgen::Issuer<'static, rcgen::KeyPair>), KeysError> {
    let mut params = rcgen::CertificateParams::new(Vec::new()).map_err(make_error("fleet CA"))?;
    params
        .distinguished_name
        .push(rcgen::DnType::CommonName, "quadfleet fleet CA");
    params.is_ca = rcgen::IsCa::Ca(rcgen::BasicConstraints::Constrained(0));
    params.key_usages = vec![
        rcgen::KeyUsagePurpose::KeyCertSign,
        rcgen::KeyUsagePurpose::CrlSign,
        rcgen::KeyUsagePurpose::DigitalSignature,
    ];
    params.not_before = validity.not_before;
    params.not_after = validity.not_after;
    let key = rcgen::KeyPair::generate().map_err(make_error("fleet CA's key"))?;
    let certificate = params.self_signed(&key).map_err(make_error("fleet CA"))?;
    let key_pem = key.serialize_pem();
    Ok((certificate.pem(), key_pem, rcgen::Issuer::new(params, key)))
}

fn make_member(
    member: &Member,
    issuer: &rcgen::Issuer<'static, rcgen::KeyPair>,
    validity: &Validity,
) -> Result<(String, String), KeysError> {
    let name = member.common_name();
    let mut params =
        rcgen::CertificateParams::new(vec![name.clone()]).map_err(make_error(&name))?;
    params
        .distinguished_name
        .push(rcgen::DnType::CommonName, name.as_str());
    params.use_authority_key_identifier_extension = true;
    params.key_usages = vec![
        rcgen::KeyUsagePurpose::DigitalSignature,
        rcgen::KeyUsagePurpose::KeyEncipherment,
    ];
    // Every member both listens and connects.
    params.extended_key_usages = vec![
        rcgen::ExtendedKeyUsagePurpose::ServerAuth,
        rcgen::ExtendedKeyUsagePurpose::ClientAuth,
    ];
    params.not_before = validity.not_before;
    params.not_after = validity.not_after;
    let key = rcgen::KeyPair::generate().map_err(make_error(&name))?;
    let certificate = params.signed_by(&key, issuer).map_err(make_error(&name))?;
    Ok((certificate.pem(), key.serialize_pem()))
}

fn write_file(path: &Path, text: &str, mode: u32) -> Result<(), KeysError> {
    let error = |source| KeysError::Write {
        path: path.to_path_buf(),
        source,
    };
    let mut file = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(mode)
        .open(path)
        .map_err(error)?;
    file.write_all(text.as_bytes()).map_err(error)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    #[test]
    fn a_fleets_keys_are_made_once_with_private_keys_0600() {
        let dir = tempfile::tempdir().expect("temp dir");
        let keys = dir.path().join("keys");
        let made = make_fleet_keys(&keys, &["b".to_string(), "c".to_string()], 30).expect("made");
        assert_eq!(made.files.len(), 2 + 2 * 3);
        for path in &made.files {
            let mode = std::fs::metadata(path)
                .expect("written")
                .permissions()
                .mode()
                & 0o777;
            let is_key = path.extension().is_some_and(|e| e == "key");
            assert_eq!(mode, if is_key { 0o600 } else { 0o644 }, "{path:?}");
        }
        let host_b = MemberKeys::find(&keys, Member::Host("b".to_string())).expect("b's keys");
        assert!(std::fs::read_to_string(&host_b.certificate)
            .expect("pem")
            .starts_with("-----BEGIN CERTIFICATE-----"));
        assert!(matches!(
            make_fleet_keys(&keys, &["d".to_string()], 30),
            Err(KeysError::Exists { .. })
        ));
        assert!(matches!(
            MemberKeys::find(&keys, Member::Host("d".to_string())),
            Err(KeysError::Missing { .. })
        ));
    }

    #[test]
    fn bad_and_doubled_host_names_are_refused_before_anything_is_written() {
        let dir = tempfile::tempdir().expect("temp dir");
        let keys = dir.path().join("keys");
        assert!(matches!(
            make_fleet_keys(&keys, &["B c".to_string()], 30),
            Err(KeysError::HostName { .. })
        ));
        assert!(matches!(
            make_fleet_keys(&keys, &["b".to_string(), "b".to_string()], 30),
            Err(KeysError::TwiceNamed { .. })
        ));
        assert!(!keys.exists());
    }
}
