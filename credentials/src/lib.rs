//! A lab's own small certificate authority: the CA that `vrgps credentials` creates once per
//! lab, and the certificates it signs for each rig and each server. Zenoh's TLS links
//! authenticate both ends with them (mutual TLS), and zenoh's access control names a
//! rig by its certificate's common name ([`rig_common_name`]).
//!
//! Every file is written with mode 0600 in a folder with mode 0700: a private key gives
//! whoever reads it the rig's rights, and certificates need not be readable by others to
//! work. Nothing here is read from or written to anywhere but the given folder.
//!
//! A rig's common name carries a generation (`rig/rig-1/2`): rotating a rig's credentials
//! issues the next generation, and the server's access control names only the current one,
//! so a lost or stolen older certificate still opens a TLS link but may put, query and
//! subscribe to nothing.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use rcgen::{
    BasicConstraints, CertificateParams, DistinguishedName, DnType, ExtendedKeyUsagePurpose, IsCa,
    Issuer, KeyPair, KeyUsagePurpose,
};

/// The CA's certificate file in a credentials folder.
pub const CA_CERT: &str = "ca.pem";
/// The CA's private key file in a credentials folder.
pub const CA_KEY: &str = "ca.key";

/// How long the lab's CA is valid, days.
pub const CA_DAYS: i64 = 3650;
/// How long a rig's or a server's certificate is valid, days.
pub const LEAF_DAYS: i64 = 365;

/// What can go wrong making credentials.
#[derive(Debug, thiserror::Error)]
pub enum CredentialsError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// rcgen refused: a bad name, a key it cannot use, a certificate it cannot parse.
    #[error("{what}: {source}")]
    Certificate {
        /// What was being made or read.
        what: String,
        /// Why.
        source: rcgen::Error,
    },
    /// A name that cannot be a file name or a common name.
    #[error("{name:?} is not a valid name: {reason}")]
    BadName {
        /// The name.
        name: String,
        /// Why.
        reason: &'static str,
    },
    /// The CA's certificate exists without its key, or the other way round.
    #[error("{dir}: {present} exists without {missing}")]
    HalfCa {
        /// The folder.
        dir: PathBuf,
        /// The file that is there.
        present: &'static str,
        /// The one that is not.
        missing: &'static str,
    },
}

/// The common name zenoh's access control knows rig `rig` by, at `generation`.
pub fn rig_common_name(rig: &str, generation: u32) -> String {
    format!("rig/{rig}/{generation}")
}

/// The common name of a server (a rig's server, a hub, or the lab's tools) called `name`.
pub fn server_common_name(name: &str) -> String {
    format!("server/{name}")
}

/// A certificate and its key, as written.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Issued {
    /// The certificate, PEM.
    pub certificate: PathBuf,
    /// Its private key, PEM (PKCS#8).
    pub key: PathBuf,
    /// The certificate's common name.
    pub common_name: String,
}

/// What a certificate is for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Role {
    /// A rig's camera node, headset bridge or simulator: a TLS client.
    Rig {
        /// The rig id.
        rig: String,
        /// Its credentials' generation, from 1; the next one rotates them.
        generation: u32,
    },
    /// A server, hub or tool that listens and connects: `hosts` are the names and
    /// addresses rigs reach it by (checked by the rigs when they connect).
    Server {
        /// Its name.
        name: String,
        /// DNS names and IP addresses.
        hosts: Vec<String>,
    },
}

/// A credentials folder: the lab's CA and the certificates it signed.
#[derive(Debug, Clone)]
pub struct Lab {
    dir: PathBuf,
}

impl Lab {
    /// The folder `dir`, made (mode 0700) if missing, with its CA: read if there, created
    /// if not.
    pub fn open(dir: &Path) -> Result<Lab, CredentialsError> {
        create_private_dir(dir)?;
        let lab = Lab { dir: dir.to_owned() };
        let (cert, key) = (lab.dir.join(CA_CERT), lab.dir.join(CA_KEY));
        match (cert.exists(), key.exists()) {
            (true, true) => {}
            (false, false) => lab.create_ca()?,
            (true, false) => {
                return Err(CredentialsError::HalfCa {
                    dir: dir.to_owned(),
                    present: CA_CERT,
                    missing: CA_KEY,
                });
            }
            (false, true) => {
                return Err(CredentialsError::HalfCa {
                    dir: dir.to_owned(),
                    present: CA_KEY,
                    missing: CA_CERT,
                });
            }
        }
        Ok(lab)
    }

    /// The CA's certificate (what every rig and server trusts).
    pub fn ca_certificate(&self) -> PathBuf {
        self.dir.join(CA_CERT)
    }

    fn create_ca(&self) -> Result<(), CredentialsError> {
        let mut params = CertificateParams::default();
        params.distinguished_name = name("vrgps lab CA");
        params.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
        params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
        let now = time::OffsetDateTime::now_utc();
        params.not_before = now - time::Duration::minutes(5);
        params.not_after = now + time::Duration::days(CA_DAYS);
        let key = KeyPair::generate().map_err(|e| cert_error("the CA's key", e))?;
        let cert = params.self_signed(&key).map_err(|e| cert_error("the CA", e))?;
        write_private(&self.dir.join(CA_KEY), key.serialize_pem().as_bytes())?;
        write_private(&self.dir.join(CA_CERT), cert.pem().as_bytes())
    }

    /// Issues a certificate for `role`, signed by the CA, into `<file name>.pem` and
    /// `<file name>.key` (replacing any older ones of that name).
    pub fn issue(&self, role: &Role) -> Result<Issued, CredentialsError> {
        let (common_name, file, hosts, usages) = match role {
            Role::Rig { rig, generation } => {
                check_name(rig)?;
                let usages = vec![ExtendedKeyUsagePurpose::ClientAuth];
                (rig_common_name(rig, *generation), format!("rig-{rig}"), Vec::new(), usages)
            }
            Role::Server { name, hosts } => {
                check_name(name)?;
                let usages =
                    vec![ExtendedKeyUsagePurpose::ServerAuth, ExtendedKeyUsagePurpose::ClientAuth];
                (server_common_name(name), format!("server-{name}"), hosts.clone(), usages)
            }
        };
        let ca_pem = read(&self.dir.join(CA_CERT))?;
        let ca_key_pem = read(&self.dir.join(CA_KEY))?;
        let ca_key = KeyPair::from_pem(&ca_key_pem).map_err(|e| cert_error("the CA's key", e))?;
        let issuer =
            Issuer::from_ca_cert_pem(&ca_pem, ca_key).map_err(|e| cert_error("the CA", e))?;
        let mut params =
            CertificateParams::new(hosts).map_err(|e| cert_error("the host names", e))?;
        params.distinguished_name = name(&common_name);
        params.is_ca = IsCa::ExplicitNoCa;
        params.key_usages =
            vec![KeyUsagePurpose::DigitalSignature, KeyUsagePurpose::KeyEncipherment];
        params.extended_key_usages = usages;
        params.use_authority_key_identifier_extension = true;
        let now = time::OffsetDateTime::now_utc();
        params.not_before = now - time::Duration::minutes(5);
        params.not_after = now + time::Duration::days(LEAF_DAYS);
        let key = KeyPair::generate().map_err(|e| cert_error("a key", e))?;
        let cert = params.signed_by(&key, &issuer).map_err(|e| cert_error(&common_name, e))?;
        let issued = Issued {
            certificate: self.dir.join(format!("{file}.pem")),
            key: self.dir.join(format!("{file}.key")),
            common_name,
        };
        write_private(&issued.key, key.serialize_pem().as_bytes())?;
        write_private(&issued.certificate, cert.pem().as_bytes())?;
        Ok(issued)
    }
}

/// A self-signed certificate for `hosts` (a server's HTTPS, pinned by its clients), as
/// `<dir>/<stem>.pem` and `.key`: made once, then reused, so its fingerprint stays the
/// same across restarts.
pub fn self_signed(dir: &Path, stem: &str, hosts: &[String]) -> Result<Issued, CredentialsError> {
    check_name(stem)?;
    create_private_dir(dir)?;
    let issued = Issued {
        certificate: dir.join(format!("{stem}.pem")),
        key: dir.join(format!("{stem}.key")),
        common_name: format!("server/{stem}"),
    };
    if issued.certificate.is_file() && issued.key.is_file() {
        return Ok(issued);
    }
    let mut params =
        CertificateParams::new(hosts.to_vec()).map_err(|e| cert_error("the host names", e))?;
    params.distinguished_name = name(&issued.common_name);
    params.is_ca = IsCa::ExplicitNoCa;
    params.extended_key_usages = vec![ExtendedKeyUsagePurpose::ServerAuth];
    let now = time::OffsetDateTime::now_utc();
    params.not_before = now - time::Duration::minutes(5);
    params.not_after = now + time::Duration::days(CA_DAYS);
    let key = KeyPair::generate().map_err(|e| cert_error("a key", e))?;
    let cert = params.self_signed(&key).map_err(|e| cert_error(&issued.common_name, e))?;
    write_private(&issued.key, key.serialize_pem().as_bytes())?;
    write_private(&issued.certificate, cert.pem().as_bytes())?;
    Ok(issued)
}

fn name(common_name: &str) -> DistinguishedName {
    let mut dn = DistinguishedName::new();
    dn.push(DnType::CommonName, common_name);
    dn.push(DnType::OrganizationName, "vrgps");
    dn
}

fn cert_error(what: &str, source: rcgen::Error) -> CredentialsError {
    CredentialsError::Certificate { what: what.to_owned(), source }
}

/// Rig ids and server names become file names and common names: letters, digits, `-`
/// and `_`, 1–64 long.
fn check_name(name: &str) -> Result<(), CredentialsError> {
    let bad = |reason| CredentialsError::BadName { name: name.to_owned(), reason };
    if name.is_empty() || name.len() > 64 {
        return Err(bad("it must be 1 to 64 characters long"));
    }
    if !name.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_') {
        return Err(bad("only letters, digits, '-' and '_' are allowed"));
    }
    Ok(())
}

fn read(path: &Path) -> Result<String, CredentialsError> {
    fs::read_to_string(path)
        .map_err(|source| CredentialsError::Io { path: path.to_owned(), source })
}

fn create_private_dir(dir: &Path) -> Result<(), CredentialsError> {
    let io = |source| CredentialsError::Io { path: dir.to_owned(), source };
    fs::create_dir_all(dir).map_err(io)?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        fs::set_permissions(dir, fs::Permissions::from_mode(0o700)).map_err(io)?;
    }
    Ok(())
}

/// Writes `bytes` to `path` with mode 0600 from the start (never readable by others, not
/// even for a moment), replacing what was there.
fn write_private(path: &Path, bytes: &[u8]) -> Result<(), CredentialsError> {
    let io = |source| CredentialsError::Io { path: path.to_owned(), source };
    let tmp = path.with_extension("tmp");
    let mut options = fs::OpenOptions::new();
    options.write(true).create(true).truncate(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        options.mode(0o600);
    }
    let mut file = options.open(&tmp).map_err(io)?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        file.set_permissions(fs::Permissions::from_mode(0o600)).map_err(io)?;
    }
    file.write_all(bytes).map_err(io)?;
    file.sync_all().map_err(io)?;
    fs::rename(&tmp, path).map_err(io)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[cfg(unix)]
    fn mode(path: &Path) -> u32 {
        use std::os::unix::fs::PermissionsExt;
        fs::metadata(path).expect("metadata").permissions().mode() & 0o777
    }

    #[test]
    fn a_lab_keeps_its_ca_and_writes_private_files() {
        let dir = tempfile::tempdir().expect("tempdir");
        let creds = dir.path().join("creds");
        let lab = Lab::open(&creds).expect("lab");
        let ca = fs::read(lab.ca_certificate()).expect("ca");
        let rig = lab.issue(&Role::Rig { rig: "rig-1".into(), generation: 2 }).expect("rig");
        assert_eq!(rig.common_name, "rig/rig-1/2");
        let server = lab
            .issue(&Role::Server { name: "hub".into(), hosts: vec!["127.0.0.1".into()] })
            .expect("server");
        assert_eq!(server.common_name, "server/hub");
        // Opening again reads the same CA rather than making a new one.
        let again = Lab::open(&creds).expect("again");
        assert_eq!(fs::read(again.ca_certificate()).expect("ca"), ca);
        #[cfg(unix)]
        {
            assert_eq!(mode(&creds), 0o700);
            for f in [&creds.join(CA_KEY), &creds.join(CA_CERT), &rig.key, &server.certificate] {
                assert_eq!(mode(f), 0o600, "{}", f.display());
            }
        }
    }

    #[test]
    fn bad_names_and_half_a_ca_are_refused() {
        let dir = tempfile::tempdir().expect("tempdir");
        let lab = Lab::open(dir.path()).expect("lab");
        let bad = lab.issue(&Role::Rig { rig: "../etc".into(), generation: 1 });
        assert!(matches!(bad, Err(CredentialsError::BadName { .. })), "{bad:?}");
        fs::remove_file(dir.path().join(CA_KEY)).expect("rm");
        let half = Lab::open(dir.path());
        assert!(matches!(half, Err(CredentialsError::HalfCa { .. })), "{half:?}");
    }
}
