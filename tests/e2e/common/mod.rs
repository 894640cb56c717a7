//! Helpers for end-to-end tests: start the real `vrgps` binary on loopback ports, read its
//! log, talk HTTP to it, and open zenoh sessions to it.

#![allow(dead_code, unreachable_pub)]

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Every file under `dir` (but an export's `.progress`) with its bytes, by relative path:
/// what two exports are compared by.
pub fn files(dir: &Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    let mut out = std::collections::BTreeMap::new();
    let mut stack = vec![dir.to_owned()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).expect("read dir").map(|e| e.expect("entry")) {
            let path = e.path();
            if e.file_name() == ".progress" {
                continue;
            }
            if path.is_dir() {
                stack.push(path);
            } else {
                let rel = path.strip_prefix(dir).expect("inside").display().to_string();
                out.insert(rel, std::fs::read(&path).expect("read"));
            }
        }
    }
    out
}

/// A port that was free a moment ago on 127.0.0.1.
pub fn free_port() -> u16 {
    let listener = TcpListener::bind("127.0.0.1:0").expect("bind :0");
    listener.local_addr().expect("addr").port()
}

/// `vrgps demo`'s flags for ports of its own: HTTP on a free port, zenoh on another.
pub fn demo_ports() -> [String; 4] {
    let zenoh = format!("tcp/127.0.0.1:{}", free_port());
    ["--http".into(), "127.0.0.1:0".into(), "--zenoh-listen".into(), zenoh]
}

/// Runs `vrgps demo --exit ARGS` into `data` on ports of its own (tests of one file run at
/// the same time), and asserts it succeeded.
pub fn demo(data: &Path, args: &[&str]) {
    let out = Command::new(env!("CARGO_BIN_EXE_vrgps"))
        .args(["demo", "--exit"])
        .args(args)
        .args(demo_ports())
        .arg("--data-dir")
        .arg(data)
        .env("VRGPS_LOG", "warn")
        .output()
        .expect("run vrgps demo");
    assert!(out.status.success(), "demo: {}", String::from_utf8_lossy(&out.stderr));
}

/// A running `vrgps serve` with its own data directory and ports.
pub struct RunningServer {
    child: Child,
    pub http: SocketAddr,
    pub zenoh_port: u16,
    pub log: Arc<Mutex<String>>,
    pub data_dir: tempfile::TempDir,
}

impl RunningServer {
    /// Starts the binary and waits until it logs its HTTP address.
    pub fn start() -> RunningServer {
        Self::start_in(tempfile::tempdir().expect("tempdir"))
    }

    /// Starts the binary on an existing data directory (`<dir>/data`), as after a restart.
    pub fn start_in(data_dir: tempfile::TempDir) -> RunningServer {
        let data = data_dir.path().join("data");
        Self::start_with(data_dir, &data)
    }

    /// Starts the binary with `data` as its data directory (a mount point, say).
    pub fn start_on(data: &Path) -> RunningServer {
        Self::start_with(tempfile::tempdir().expect("tempdir"), data)
    }

    fn start_with(data_dir: tempfile::TempDir, data: &Path) -> RunningServer {
        Self::start_at(data_dir, data, 0, free_port())
    }

    /// Starts the binary on `data` with fixed ports (a restart that clients reconnect to);
    /// `http_port` 0 picks a free one.
    pub fn start_at(
        data_dir: tempfile::TempDir,
        data: &Path,
        http_port: u16,
        zenoh_port: u16,
    ) -> RunningServer {
        let endpoint = format!("tcp/127.0.0.1:{zenoh_port}");
        Self::start_configured(data_dir, data, http_port, (&endpoint, zenoh_port), &[])
    }

    /// Starts the binary on `data`, listening for zenoh on `endpoint` (its port beside it),
    /// with `extra` arguments (`--config FILE`).
    pub fn start_configured(
        data_dir: tempfile::TempDir,
        data: &Path,
        http_port: u16,
        (endpoint, zenoh_port): (&str, u16),
        extra: &[&std::ffi::OsStr],
    ) -> RunningServer {
        Self::start_wrapped(
            &[],
            data_dir,
            data,
            (&format!("127.0.0.1:{http_port}"), endpoint, zenoh_port),
            extra,
        )
    }

    /// Starts the binary through `wrapper` (`ip netns exec NS`; empty: directly), its HTTP
    /// on `http` (`HOST:PORT`), zenoh on `endpoint`.
    pub fn start_wrapped(
        wrapper: &[&str],
        data_dir: tempfile::TempDir,
        data: &Path,
        (http, endpoint, zenoh_port): (&str, &str, u16),
        extra: &[&std::ffi::OsStr],
    ) -> RunningServer {
        let mut command = match wrapper.split_first() {
            Some((program, args)) => {
                let mut c = Command::new(program);
                c.args(args).arg(env!("CARGO_BIN_EXE_vrgps"));
                c
            }
            None => Command::new(env!("CARGO_BIN_EXE_vrgps")),
        };
        let mut child = command
            .arg("serve")
            .arg("--http")
            .arg(http)
            .arg("--data-dir")
            .arg(data)
            .arg("--zenoh-listen")
            .arg(endpoint)
            .args(extra)
            .env("VRGPS_LOG", "info,zenoh=warn")
            .env("RUST_BACKTRACE", "0")
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start vrgps");
        let log = Arc::new(Mutex::new(String::new()));
        let (tx, rx) = std::sync::mpsc::channel();
        let stderr = child.stderr.take().expect("stderr");
        let sink = log.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if let Some(addr) = line.split("http listening on ").nth(1) {
                    let _ = tx.send(addr.trim().to_owned());
                }
                let mut log = sink.lock().expect("log");
                log.push_str(&line);
                log.push('\n');
            }
        });
        let addr = match rx.recv_timeout(Duration::from_secs(60)) {
            Ok(addr) => addr,
            Err(_) => {
                let _ = child.kill();
                panic!("server did not start; log:\n{}", log.lock().expect("log"));
            }
        };
        RunningServer { child, http: addr.parse().expect("address"), zenoh_port, log, data_dir }
    }

    pub fn log(&self) -> String {
        self.log.lock().expect("log").clone()
    }

    /// Waits until the log contains `needle`.
    pub fn wait_for_log(&self, needle: &str, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            if self.log().contains(needle) {
                return true;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        false
    }

    pub fn get(&self, path: &str) -> (u16, String) {
        http_get(self.http, path)
    }

    /// Sends SIGTERM and waits for the exit.
    pub fn terminate(mut self) -> (ExitStatus, String) {
        let pid = self.child.id().to_string();
        let status = Command::new("kill").args(["-TERM", &pid]).status().expect("kill");
        assert!(status.success());
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            if let Some(status) = self.child.try_wait().expect("wait") {
                // Let the reader thread take the last lines.
                std::thread::sleep(Duration::from_millis(100));
                return (status, self.log());
            }
            assert!(Instant::now() < deadline, "server did not stop within 20 s of SIGTERM");
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// SIGKILL: no chance to clean up. Returns the data directory for a restart.
    pub fn kill(mut self) -> (tempfile::TempDir, String) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        std::thread::sleep(Duration::from_millis(100));
        let log = self.log();
        let dir = std::mem::replace(&mut self.data_dir, tempfile::tempdir().expect("tempdir"));
        (dir, log)
    }

    /// The server's process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    pub fn data_path(&self) -> PathBuf {
        self.data_dir.path().join("data")
    }
}

impl Drop for RunningServer {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A minimal HTTP/1.1 GET: status and body.
pub fn http_get(addr: SocketAddr, path: &str) -> (u16, String) {
    let (status, _, body) = request(addr, "GET", path, "", &[], "");
    (status, String::from_utf8_lossy(&body).into_owned())
}

/// One HTTP/1.1 request, with a bearer token unless `token` is empty; (status, content
/// type, body).
pub fn request(
    addr: SocketAddr,
    method: &str,
    path: &str,
    token: &str,
    extra: &[(&str, &str)],
    body: &str,
) -> (u16, String, Vec<u8>) {
    let mut s = TcpStream::connect(addr).expect("connect");
    s.set_read_timeout(Some(Duration::from_secs(30))).expect("timeout");
    let mut head = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Length: {}\r\n",
        body.len()
    );
    if !token.is_empty() {
        head.push_str(&format!("Authorization: Bearer {token}\r\n"));
    }
    for (k, v) in extra {
        head.push_str(&format!("{k}: {v}\r\n"));
    }
    head.push_str("\r\n");
    s.write_all(head.as_bytes()).expect("write");
    s.write_all(body.as_bytes()).expect("write body");
    let mut out = Vec::new();
    s.read_to_end(&mut out).expect("read");
    let split = out.windows(4).position(|w| w == b"\r\n\r\n").expect("headers end");
    let headers = String::from_utf8_lossy(&out[..split]).to_string();
    let status = headers[9..12].parse().expect("status");
    let content_type = headers
        .lines()
        .find_map(|l| l.to_ascii_lowercase().strip_prefix("content-type: ").map(str::to_owned))
        .unwrap_or_default();
    let mut body = out[split + 4..].to_vec();
    if headers.to_ascii_lowercase().contains("transfer-encoding: chunked") {
        body = dechunk(&body);
    }
    (status, content_type, body)
}

/// Undoes `Transfer-Encoding: chunked`.
fn dechunk(mut b: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    loop {
        let line = b.windows(2).position(|w| w == b"\r\n").expect("chunk size");
        let size =
            usize::from_str_radix(std::str::from_utf8(&b[..line]).expect("ascii").trim(), 16)
                .expect("hex");
        if size == 0 {
            return out;
        }
        out.extend_from_slice(&b[line + 2..line + 2 + size]);
        b = &b[line + 2 + size + 2..];
    }
}

/// The value of the metric line that starts with `series` (name and labels), or 0.
pub fn metric(text: &str, series: &str) -> f64 {
    text.lines()
        .find_map(|l| l.strip_prefix(series).and_then(|v| v.trim().parse().ok()))
        .unwrap_or(0.0)
}

/// Polls `/metrics` until `series` reaches at least `want`.
pub fn wait_for_metric(
    server: &RunningServer,
    series: &str,
    want: f64,
    timeout: Duration,
) -> String {
    let deadline = Instant::now() + timeout;
    loop {
        let (_, text) = server.get("/metrics");
        if metric(&text, series) >= want || Instant::now() > deadline {
            return text;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// `frame` damaged in the `i`-th of four ways in turn: a payload bit, the header's
/// length, the magic, a truncation.
pub fn damaged(frame: &[u8], i: u64) -> Vec<u8> {
    let mut bad = frame.to_vec();
    match i % 4 {
        0 => bad[20 + (i as usize % 30)] ^= 0x10,
        1 => bad[8] = bad[8].wrapping_add(1),
        2 => bad[0] = b'X',
        _ => bad.truncate(i as usize % 16),
    }
    bad
}
