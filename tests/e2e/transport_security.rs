//! End-to-end, on loopback: `vrgps credentials` makes a lab's CA and certificates, a real
//! `vrgps serve` listens for zenoh on mutual TLS with zenoh's access control, and real
//! `vrgps simulate` rigs connect. With rig-1's certificate a take is recorded; with rig-2's,
//! every frame it puts on rig-1's keys is refused by zenoh before the server sees it (the
//! server's counters show nothing of it); with a certificate from another lab, nothing at
//! all arrives.

use crate::common;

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

/// Two network namespaces joined by a veth pair: the server's host and the rig's, each
/// removed (with its processes gone first) when this drops.
struct Hosts {
    server_ns: String,
    rig_ns: String,
    server_if: String,
    server_ip: String,
}

impl Hosts {
    /// The namespaces, or why they cannot be made here (not root, no `ip`).
    fn create() -> Result<Hosts, String> {
        let n = std::process::id() % 10_000;
        let subnet = std::process::id() % 200 + 20;
        let hosts = Hosts {
            server_ns: format!("vrgps-srv-{n}"),
            rig_ns: format!("vrgps-rig-{n}"),
            server_if: format!("vgs{n}"),
            server_ip: format!("10.77.{subnet}.1"),
        };
        let rig_if = format!("vgr{n}");
        let rig_ip = format!("10.77.{subnet}.2");
        let ip = |args: &[&str]| -> Result<(), String> {
            let out = Command::new("ip").args(args).output().map_err(|e| format!("ip: {e}"))?;
            if out.status.success() {
                Ok(())
            } else {
                Err(format!(
                    "ip {}: {}",
                    args.join(" "),
                    String::from_utf8_lossy(&out.stderr).trim()
                ))
            }
        };
        ip(&["netns", "add", &hosts.server_ns])?;
        ip(&["netns", "add", &hosts.rig_ns])?;
        let (s, r) = (hosts.server_ns.as_str(), hosts.rig_ns.as_str());
        let steps: Vec<Vec<String>> = vec![
            vec!["link", "add", &hosts.server_if, "type", "veth", "peer", "name", &rig_if],
            vec!["link", "set", &hosts.server_if, "netns", s],
            vec!["link", "set", &rig_if, "netns", r],
            vec![
                "-n",
                s,
                "addr",
                "add",
                &format!("{}/24", hosts.server_ip),
                "dev",
                &hosts.server_if,
            ],
            vec!["-n", r, "addr", "add", &format!("{rig_ip}/24"), "dev", &rig_if],
            vec!["-n", s, "link", "set", &hosts.server_if, "up"],
            vec!["-n", r, "link", "set", &rig_if, "up"],
            vec!["-n", s, "link", "set", "lo", "up"],
            vec!["-n", r, "link", "set", "lo", "up"],
        ]
        .into_iter()
        .map(|v| v.into_iter().map(str::to_owned).collect())
        .collect();
        for step in &steps {
            let args: Vec<&str> = step.iter().map(String::as_str).collect();
            ip(&args)?;
        }
        Ok(hosts)
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        for ns in [&self.server_ns, &self.rig_ns] {
            let _ = Command::new("ip").args(["netns", "del", ns]).status();
        }
    }
}

/// A child process killed when this drops.
struct Killed(std::process::Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The issue's multi-host test: the server in one network namespace, a rig's camera (the
/// simulator) and headset (the C# core) in another, over TLS: zenoh on mutual TLS with
/// access control, the headset on `wss://` with the pinned certificate. With the rig's
/// credentials a take is recorded; with rig-2's, zenoh refuses every put on rig-1's keys
/// before the server sees it; another lab's certificate opens no session. A capture on the
/// veth holds neither the protocol's magic `VRGP` nor any token, while a control sent in
/// clear shows it would have.
#[test]
fn a_rig_on_another_host_records_over_tls_and_nothing_readable_crosses() {
    let hosts = match Hosts::create() {
        Ok(h) => h,
        Err(why) => {
            eprintln!("SKIPPED: no network namespaces here ({why}); CI runs this as root");
            return;
        }
    };
    if Command::new("tcpdump").arg("--version").output().is_err() {
        eprintln!("SKIPPED: no tcpdump (scripts/prereqs.sh test installs it)");
        return;
    }
    let headless =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("target/unity-client/HeadlessHeadset.exe");
    assert!(headless.exists(), "run scripts/test.sh: it builds the C# core");
    let dir = tempfile::tempdir().expect("tempdir");
    let creds = dir.path().join("credentials");
    let server_creds = credentials(&creds, &["server", "rig-server", "--host", &hosts.server_ip]);
    let rig1 = credentials(&creds, &["rig", "rig-1"]);
    let rig2 = credentials(&creds, &["rig", "rig-2"]);
    let other_lab = credentials(&dir.path().join("other-lab"), &["rig", "rig-1"]);
    let (rig1_token, rig2_token) = ("rig-1-lab-token-5f3a9c", "rig-2-lab-token-8e1b2d");
    let config = dir.path().join("server.toml");
    std::fs::write(
        &config,
        format!(
            "[http.tls]\nself_signed = true\nhosts = [{ip:?}]\n\n\
             [zenoh]\nallow_remote = true\n\n\
             [zenoh.tls]\nca = {:?}\ncertificate = {:?}\nkey = {:?}\n\n\
             [rigs.rig-1]\ntoken = {rig1_token:?}\n\n[rigs.rig-2]\ntoken = {rig2_token:?}\n",
            server_creds.0,
            server_creds.1,
            server_creds.2,
            ip = hosts.server_ip,
        ),
    )
    .expect("config");
    let capture = dir.path().join("veth.pcap");
    let tcpdump = Killed(
        Command::new("ip")
            .args([
                "netns",
                "exec",
                &hosts.server_ns,
                "tcpdump",
                "-i",
                &hosts.server_if,
                "-U",
                "-s",
                "0",
                "-w",
            ])
            .arg(&capture)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .expect("tcpdump"),
    );
    let http_port = free_port();
    let endpoint = format!("tls/{}:7447", hosts.server_ip);
    let data = dir.path().join("data");
    let server = RunningServer::start_wrapped(
        &["ip", "netns", "exec", &hosts.server_ns],
        tempfile::tempdir().expect("tempdir"),
        &data,
        (&format!("0.0.0.0:{http_port}"), &endpoint, 7447),
        &[OsStr::new("--config"), config.as_os_str()],
    );
    let pin = server
        .log()
        .split("https certificate SHA-256 fingerprint ")
        .nth(1)
        .and_then(|rest| rest.split_whitespace().next())
        .expect("the fingerprint in the log")
        .to_owned();
    // The server's metrics, read on its own host (loopback answers without a token).
    let metrics = || -> String {
        let out = Command::new("ip")
            .args(["netns", "exec", &hosts.server_ns, "curl", "-sk"])
            .arg(format!("https://127.0.0.1:{http_port}/metrics"))
            .output()
            .expect("curl");
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    let in_rig = |program: &str| {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &hosts.rig_ns, program]);
        c
    };
    let camera = |(ca, cert, key): &(String, String, String), rig: &str, takes: &str| {
        let mut c = in_rig(env!("CARGO_BIN_EXE_vrgps"));
        c.args([
            "simulate",
            "--camera-only",
            "--takes",
            takes,
            "--width",
            "212",
            "--height",
            "120",
        ])
        .args(["--rig", rig, "--server", &format!("{}:{http_port}", hosts.server_ip)])
        .args([
            "--zenoh-connect",
            &endpoint,
            "--zenoh-ca",
            ca,
            "--zenoh-cert",
            cert,
            "--zenoh-key",
            key,
        ])
        .env("VRGPS_LOG", "warn,zenoh=error");
        // One take only to try the doors: as fast as the server takes it.
        if takes == "1" {
            c.arg("--fast");
        }
        c
    };

    // rig-1: its camera over zenoh's mutual TLS, its headset over wss:// with the pin.
    let _cam = Killed(
        camera(&rig1, "rig-1", "4")
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .expect("camera"),
    );
    let url = format!("wss://{}:{http_port}/v1/rigs/rig-1/headset", hosts.server_ip);
    let headset = in_rig("mono")
        .arg(&headless)
        .args([url.as_str(), rig1_token, "door-0801", "door-0801", "3", "once"])
        .env("VRGPS_PIN", &pin)
        .output()
        .expect("headless headset");
    let said = String::from_utf8_lossy(&headset.stdout);
    assert!(headset.status.success(), "{said}\nserver:\n{}", server.log());
    let stopped = said.lines().find(|l| l.starts_with("take1 stopped")).expect("a take");
    let id = stopped.rsplit("episode=").next().unwrap_or_default().to_owned();
    let conn = rusqlite::Connection::open(data.join("catalog.sqlite")).expect("catalog");
    let frames: u64 = conn
        .query_row("SELECT frames FROM episodes WHERE id = ?1", [&id], |r| r.get(0))
        .expect("the episode");
    assert!(frames >= 80, "{frames} frames");
    drop(_cam);
    std::thread::sleep(Duration::from_millis(500));

    // rig-2's certificate on rig-1's keys: refused by zenoh, nothing counted or rejected.
    let before = metrics();
    let forged = camera(&rig2, "rig-1", "1").output().expect("forging camera");
    assert!(forged.status.success(), "{}", String::from_utf8_lossy(&forged.stderr));
    std::thread::sleep(Duration::from_secs(2));
    let after = metrics();
    let frames_series = frames_series("rig-1");
    assert!(metric(&before, &frames_series) > 0.0, "{before}");
    assert_eq!(metric(&after, &frames_series), metric(&before, &frames_series), "{after}");
    let rejected = |t: &str| {
        t.lines()
            .filter(|l| l.starts_with("vrgps_messages_rejected_total"))
            .filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
            .sum::<f64>()
    };
    assert_eq!(rejected(&after), rejected(&before));
    // Another lab's certificate: no session, so the camera finds no subscriber.
    let outsider =
        camera(&(rig1.0.clone(), other_lab.1.clone(), other_lab.2.clone()), "rig-1", "1")
            .output()
            .expect("outsider");
    assert!(!outsider.status.success(), "another lab's certificate got through");
    assert_eq!(metric(&metrics(), &frames_series), metric(&before, &frames_series));

    // A control in clear: the capture sees payloads.
    let control = "control-plaintext-7c4e";
    let _ = in_rig("curl")
        .args(["-s", "-m", "3", "-H", &format!("X-Control: {control}")])
        .arg(format!("http://{}:{http_port}/healthz", hosts.server_ip))
        .output();
    std::thread::sleep(Duration::from_secs(1));
    // SIGINT: tcpdump writes out what it holds and exits.
    let mut tcpdump = tcpdump;
    let _ = Command::new("kill").args(["-INT", &tcpdump.0.id().to_string()]).status();
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    while tcpdump.0.try_wait().expect("wait").is_none() && std::time::Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(50));
    }
    let (status, _) = server.terminate();
    assert!(status.success());
    let bytes = std::fs::read(&capture).expect("the capture");
    let has = |needle: &[u8]| bytes.windows(needle.len()).any(|w| w == needle);
    assert!(bytes.len() > 500_000, "the take's frames crossed the veth: {} bytes", bytes.len());
    assert!(has(control.as_bytes()), "the capture does not show payloads");
    assert!(!has(b"VRGP"), "the protocol's magic crossed in clear");
    for token in [rig1_token, rig2_token] {
        assert!(!has(token.as_bytes()), "a rig token crossed in clear");
    }
    eprintln!("capture: {} bytes, no VRGP, no token", bytes.len());
}
