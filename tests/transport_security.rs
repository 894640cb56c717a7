//! End-to-end, on loopback: `vrgps credentials` makes a lab's CA and certificates, a real
//! `vrgps serve` listens for zenoh on mutual TLS with zenoh's access control, and real
//! `vrgps simulate` rigs connect. With rig-1's certificate a take is recorded; with rig-2's,
//! every frame it puts on rig-1's keys is refused by zenoh before the server sees it (the
//! server's counters show nothing of it); with a certificate from another lab, nothing at
//! all arrives.

mod common;

use std::ffi::OsStr;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

use common::{RunningServer, free_port, metric, wait_for_metric};

fn vrgps(args: &[&OsStr]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_vrgps"))
        .args(args)
        .env("VRGPS_LOG", "warn,zenoh=error")
        .output()
        .expect("run vrgps")
}

/// `vrgps credentials …` into `dir`: the certificate and key paths it reports.
fn credentials(dir: &Path, args: &[&str]) -> (String, String, String) {
    let mut all: Vec<&OsStr> = vec![OsStr::new("credentials")];
    all.extend(args.iter().map(OsStr::new));
    all.extend([OsStr::new("--dir"), dir.as_os_str()]);
    let out = vrgps(&all);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    let s = |k: &str| v[k].as_str().expect(k).to_owned();
    (s("ca"), s("certificate"), s("key"))
}

/// A simulated rig `rig` with the credentials `(ca, cert, key)`: its JSON report, or the
/// error it printed.
fn simulate(
    server: &RunningServer,
    endpoint: &str,
    rig: &str,
    token: &str,
    (ca, cert, key): &(String, String, String),
    camera_only: bool,
) -> Result<serde_json::Value, String> {
    let http = server.http.to_string();
    let mut args: Vec<&str> = vec![
        "simulate",
        "--fast",
        "--takes",
        "1",
        "--width",
        "212",
        "--height",
        "120",
        "--class",
        "drawer",
        "--seed",
        "5",
        "--server",
        &http,
        "--zenoh-connect",
        endpoint,
        "--rig",
        rig,
        "--token",
        token,
        "--zenoh-ca",
        ca,
        "--zenoh-cert",
        cert,
        "--zenoh-key",
        key,
    ];
    if camera_only {
        args.push("--camera-only");
    }
    let os: Vec<&OsStr> = args.iter().map(OsStr::new).collect();
    let out = vrgps(&os);
    if !out.status.success() {
        return Err(String::from_utf8_lossy(&out.stderr).into_owned());
    }
    serde_json::from_slice(&out.stdout).map_err(|e| e.to_string())
}

fn frames_series(rig: &str) -> String {
    format!(r#"vrgps_messages_received_total{{rig="{rig}",kind="rgbd_frame",transport="Zenoh"}}"#)
}

#[test]
fn only_a_rigs_own_certificate_drives_that_rig() {
    let dir = tempfile::tempdir().expect("tempdir");
    let creds = dir.path().join("credentials");
    let server_creds = credentials(
        &creds,
        &["server", "rig-server", "--host", "127.0.0.1", "--host", "localhost"],
    );
    let rig1 = credentials(&creds, &["rig", "rig-1"]);
    let rig2 = credentials(&creds, &["rig", "rig-2"]);
    let other_lab = credentials(&dir.path().join("other-lab"), &["rig", "rig-1"]);
    // The key files are the owner's alone.
    #[cfg(unix)]
    for f in [&rig1.2, &server_creds.2, &rig1.1] {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(f).expect("meta").permissions().mode() & 0o777;
        assert_eq!(mode, 0o600, "{f}");
    }

    let config = dir.path().join("server.toml");
    std::fs::write(
        &config,
        format!(
            "[zenoh.tls]\nca = {:?}\ncertificate = {:?}\nkey = {:?}\n\n\
             [rigs.rig-1]\ntoken = \"rig-1-token\"\n\n[rigs.rig-2]\ntoken = \"rig-2-token\"\n",
            server_creds.0, server_creds.1, server_creds.2
        ),
    )
    .expect("config");
    let zenoh_port = free_port();
    let endpoint = format!("tls/127.0.0.1:{zenoh_port}");
    let data = dir.path().join("data");
    let server = RunningServer::start_configured(
        tempfile::tempdir().expect("tempdir"),
        &data,
        0,
        (&endpoint, zenoh_port),
        &[OsStr::new("--config"), config.as_os_str()],
    );

    // rig-1's own certificate: a whole take, frames and all.
    let report = simulate(&server, &endpoint, "rig-1", "rig-1-token", &rig1, false)
        .unwrap_or_else(|e| panic!("rig-1: {e}\nserver log:\n{}", server.log()));
    let sent = report["sent"]["rgbd_frame"].as_f64().unwrap_or(0.0);
    assert!(sent > 200.0, "{report}");
    let text = wait_for_metric(&server, &frames_series("rig-1"), sent, Duration::from_secs(30));
    assert_eq!(metric(&text, &frames_series("rig-1")), sent, "{text}");
    let conn = rusqlite::Connection::open(data.join("catalog.sqlite")).expect("catalog");
    let episodes: i64 = conn
        .query_row("SELECT COUNT(*) FROM episodes WHERE rig = 'rig-1'", [], |r| r.get(0))
        .expect("count");
    assert_eq!(episodes, 1);

    // rig-2's certificate on rig-1's keys: zenoh refuses every put, so the server counts
    // nothing more for rig-1, and nothing is rejected (nothing reached the server's code).
    let (_, before) = server.get("/metrics");
    let forged = simulate(&server, &endpoint, "rig-1", "rig-1-token", &rig2, true)
        .unwrap_or_else(|e| panic!("rig-2 forging rig-1: {e}"));
    assert!(forged["sent"]["rgbd_frame"].as_f64().unwrap_or(0.0) > 200.0, "{forged}");
    std::thread::sleep(Duration::from_secs(2));
    let (_, after) = server.get("/metrics");
    assert_eq!(metric(&after, &frames_series("rig-1")), sent, "{after}");
    let camera_info =
        r#"vrgps_messages_received_total{rig="rig-1",kind="camera_info",transport="Zenoh"}"#;
    assert_eq!(metric(&after, camera_info), metric(&before, camera_info), "{after}");
    let rejected = |t: &str| {
        t.lines()
            .filter(|l| l.starts_with("vrgps_messages_rejected_total"))
            .filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
            .sum::<f64>()
    };
    assert_eq!(rejected(&after), rejected(&before), "{after}");

    // A certificate another lab's CA signed: no link opens, so the camera finds no
    // subscriber and says so.
    let outsider = simulate(
        &server,
        &endpoint,
        "rig-1",
        "rig-1-token",
        &(rig1.0.clone(), other_lab.1, other_lab.2),
        true,
    );
    assert!(outsider.is_err(), "another lab's certificate got a report: {outsider:?}");
    let (_, last) = server.get("/metrics");
    assert_eq!(metric(&last, &frames_series("rig-1")), sent, "{last}");
}

/// A TLS client that trusts exactly one certificate: the one whose SHA-256 fingerprint it
/// was given (the pin, as the headset client keeps it), whoever signed it.
#[derive(Debug)]
struct Pinned {
    fingerprint: String,
    provider: std::sync::Arc<rustls::crypto::CryptoProvider>,
}

impl rustls::client::danger::ServerCertVerifier for Pinned {
    fn verify_server_cert(
        &self,
        end_entity: &rustls_pki_types::CertificateDer<'_>,
        _intermediates: &[rustls_pki_types::CertificateDer<'_>],
        _server_name: &rustls_pki_types::ServerName<'_>,
        _ocsp: &[u8],
        _now: rustls_pki_types::UnixTime,
    ) -> Result<rustls::client::danger::ServerCertVerified, rustls::Error> {
        let seen = vrgps_server::tls::fingerprint(end_entity.as_ref());
        if seen.eq_ignore_ascii_case(&self.fingerprint) {
            Ok(rustls::client::danger::ServerCertVerified::assertion())
        } else {
            Err(rustls::Error::General(format!(
                "the server's certificate {seen} is not the pinned {}",
                self.fingerprint
            )))
        }
    }

    fn verify_tls12_signature(
        &self,
        message: &[u8],
        cert: &rustls_pki_types::CertificateDer<'_>,
        dss: &rustls::DigitallySignedStruct,
    ) -> Result<rustls::client::danger::HandshakeSignatureValid, rustls::Error> {
        rustls::crypto::verify_tls12_signature(
            message,
            cert,
            dss,
            &self.provider.signature_verification_algorithms,
        )
    }

    fn verify_tls13_signature(
        &self,
        message: &[u8],
        cert: &rustls_pki_types::CertificateDer<'_>,
        dss: &rustls::DigitallySignedStruct,
    ) -> Result<rustls::client::danger::HandshakeSignatureValid, rustls::Error> {
        rustls::crypto::verify_tls13_signature(
            message,
            cert,
            dss,
            &self.provider.signature_verification_algorithms,
        )
    }

    fn supported_verify_schemes(&self) -> Vec<rustls::SignatureScheme> {
        self.provider.signature_verification_algorithms.supported_schemes()
    }
}

/// A TLS stream to `addr` that accepts only the certificate with `fingerprint`.
async fn pinned_tls(
    addr: std::net::SocketAddr,
    fingerprint: &str,
) -> std::io::Result<tokio_rustls::client::TlsStream<tokio::net::TcpStream>> {
    #[allow(deprecated)]
    let provider = std::sync::Arc::new(rustls::crypto::ring::default_provider());
    let config = rustls::ClientConfig::builder_with_provider(provider.clone())
        .with_safe_default_protocol_versions()
        .expect("versions")
        .dangerous()
        .with_custom_certificate_verifier(std::sync::Arc::new(Pinned {
            fingerprint: fingerprint.to_owned(),
            provider,
        }))
        .with_no_client_auth();
    let tcp = tokio::net::TcpStream::connect(addr).await?;
    let name = rustls_pki_types::ServerName::try_from("localhost").expect("name");
    tokio_rustls::TlsConnector::from(std::sync::Arc::new(config)).connect(name, tcp).await
}

/// `openssl x509 -fingerprint -sha256` of a PEM certificate: the judge of our fingerprint.
fn openssl_fingerprint(pem: &Path) -> String {
    let out = Command::new("openssl")
        .args(["x509", "-noout", "-fingerprint", "-sha256", "-in"])
        .arg(pem)
        .output()
        .expect("run openssl");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    text.trim().rsplit('=').next().expect("fingerprint").to_owned()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_headset_websocket_is_wss_with_a_pinned_certificate() {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    use tokio_tungstenite::tungstenite::client::IntoClientRequest;

    let dir = tempfile::tempdir().expect("tempdir");
    let config = dir.path().join("server.toml");
    std::fs::write(&config, "[http.tls]\nself_signed = true\n").expect("config");
    let zenoh_port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{zenoh_port}");
    let data = dir.path().join("data");
    let server = RunningServer::start_configured(
        tempfile::tempdir().expect("tempdir"),
        &data,
        0,
        (&endpoint, zenoh_port),
        &[OsStr::new("--config"), config.as_os_str()],
    );
    // The fingerprint in the log and in /healthz is openssl's for the file it made.
    let expected = openssl_fingerprint(&data.join("tls/http.pem"));
    assert!(server.log().contains(&expected), "{}", server.log());
    let mut tls = pinned_tls(server.http, &expected).await.expect("pinned TLS");
    tls.write_all(b"GET /healthz HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n")
        .await
        .expect("write");
    let mut reply = String::new();
    tls.read_to_string(&mut reply).await.expect("read");
    assert!(reply.starts_with("HTTP/1.1 200"), "{reply}");
    assert!(reply.contains(&format!("\"tls_fingerprint_sha256\":\"{expected}\"")), "{reply}");

    // The headset's WebSocket over the pinned TLS: upgraded with the rig's token.
    let url = format!("wss://localhost:{}/v1/rigs/rig-1/headset", server.http.port());
    let mut request = url.as_str().into_client_request().expect("request");
    request.headers_mut().insert("Authorization", "Bearer rig-1-dev-token".parse().expect("h"));
    let stream = pinned_tls(server.http, &expected).await.expect("pinned TLS");
    let (mut socket, response) =
        tokio_tungstenite::client_async(request, stream).await.expect("wss upgrade");
    assert_eq!(response.status().as_u16(), 101);
    socket.close(None).await.expect("close");

    // Another certificate's pin: the client refuses the server, and says why.
    let wrong = expected.replace(&expected[..2], if &expected[..2] == "00" { "11" } else { "00" });
    let refused = pinned_tls(server.http, &wrong).await.expect_err("a wrong pin connected");
    assert!(refused.to_string().contains("is not the pinned"), "{refused}");
    // Plain ws:// to the HTTPS port gets no WebSocket.
    let plain = format!("ws://{}/v1/rigs/rig-1/headset", server.http);
    assert!(tokio_tungstenite::connect_async(plain).await.is_err());
    // Restarted, the server keeps its certificate: the pin still holds.
    let (status, _) = server.terminate();
    assert!(status.success());
    let again = RunningServer::start_configured(
        tempfile::tempdir().expect("tempdir"),
        &data,
        0,
        (&endpoint, zenoh_port),
        &[OsStr::new("--config"), config.as_os_str()],
    );
    assert!(pinned_tls(again.http, &expected).await.is_ok());
}
