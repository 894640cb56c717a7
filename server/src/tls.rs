//! HTTPS for the API, the review page and the headset WebSocket (`[http.tls]`): a
//! certificate and key from files, or a self-signed certificate made on first start in
//! `<data dir>/tls/` and reused after. Clients pin its SHA-256 fingerprint, which the
//! server logs at start and `/healthz` shows.

use std::path::Path;
use std::sync::Arc;

use rustls_pki_types::pem::PemObject;
use rustls_pki_types::{CertificateDer, PrivateKeyDer};
use sha2::{Digest, Sha256};

use crate::ServerError;
use crate::config::HttpConfig;

/// The server's HTTPS identity.
#[derive(Clone)]
pub struct HttpTls {
    /// What the listener serves with.
    pub config: axum_server::tls_rustls::RustlsConfig,
    /// SHA-256 of the certificate (DER), `AB:CD:…` as `openssl x509 -fingerprint -sha256`
    /// prints it.
    pub fingerprint: String,
}

/// The SHA-256 fingerprint of a certificate's DER bytes, upper-case hex pairs with colons.
pub fn fingerprint(der: &[u8]) -> String {
    let digest = Sha256::digest(der);
    digest.iter().map(|b| format!("{b:02X}")).collect::<Vec<_>>().join(":")
}

/// The HTTPS identity `[http.tls]` asks for, if any.
pub fn load(http: &HttpConfig, data_dir: &Path) -> Result<Option<HttpTls>, ServerError> {
    let Some(tls) = &http.tls else { return Ok(None) };
    let bad = |why: String| ServerError::Tls(why);
    let (cert_path, key_path) = match (&tls.certificate, &tls.key, tls.self_signed) {
        (Some(c), Some(k), false) => (c.clone(), k.clone()),
        (None, None, true) => {
            let mut hosts = vec!["localhost".to_owned(), "127.0.0.1".to_owned()];
            let ip = http.listen.ip();
            if !ip.is_unspecified() && !ip.is_loopback() {
                hosts.push(ip.to_string());
            }
            hosts.extend(tls.hosts.iter().cloned());
            let issued = vrgps_credentials::self_signed(&data_dir.join("tls"), "http", &hosts)
                .map_err(|e| bad(e.to_string()))?;
            (issued.certificate, issued.key)
        }
        _ => {
            return Err(bad(
                "[http.tls] needs certificate and key, or self_signed = true (not both)".into(),
            ));
        }
    };
    let certs: Vec<CertificateDer<'static>> = CertificateDer::pem_file_iter(&cert_path)
        .and_then(|i| i.collect::<Result<_, _>>())
        .map_err(|e| bad(format!("{}: {e}", cert_path.display())))?;
    let first =
        certs.first().ok_or_else(|| bad(format!("{}: no certificate", cert_path.display())))?;
    let fingerprint = fingerprint(first.as_ref());
    let key = PrivateKeyDer::from_pem_file(&key_path)
        .map_err(|e| bad(format!("{}: {e}", key_path.display())))?;
    // ring, the provider zenoh's TLS links use too: one crypto library in the binary
    // (rustls deprecates ring's provider for lacking post-quantum key exchange; aws-lc-rs
    // would add a C build of its own).
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let mut config = rustls::ServerConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .map_err(|e| bad(e.to_string()))?
        .with_no_client_auth()
        .with_single_cert(certs, key)
        .map_err(|e| bad(format!("{}: {e}", cert_path.display())))?;
    config.alpn_protocols = vec![b"http/1.1".to_vec()];
    Ok(Some(HttpTls {
        config: axum_server::tls_rustls::RustlsConfig::from_config(Arc::new(config)),
        fingerprint,
    }))
}
