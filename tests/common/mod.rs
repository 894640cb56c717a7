//! Helpers for end-to-end tests: start the real `vrgps` binary on loopback ports, read its
//! log, talk HTTP to it, and open zenoh sessions to it.

#![allow(dead_code, unreachable_pub)]

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// A port that was free a moment ago on 127.0.0.1.
pub fn free_port() -> u16 {
    let listener = TcpListener::bind("127.0.0.1:0").expect("bind :0");
    listener.local_addr().expect("addr").port()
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
        let zenoh_port = free_port();
        let mut child = Command::new(env!("CARGO_BIN_EXE_vrgps"))
            .args(["serve", "--http", "127.0.0.1:0"])
            .arg("--data-dir")
            .arg(data)
            .arg("--zenoh-listen")
            .arg(format!("tcp/127.0.0.1:{zenoh_port}"))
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
    let mut stream = TcpStream::connect(addr).expect("connect");
    stream.set_read_timeout(Some(Duration::from_secs(10))).expect("timeout");
    write!(stream, "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n")
        .expect("write");
    let mut response = String::new();
    stream.read_to_string(&mut response).expect("read");
    let status = response.split(' ').nth(1).and_then(|s| s.parse().ok()).expect("status line");
    let body = response.split_once("\r\n\r\n").map(|(_, b)| b.to_owned()).unwrap_or_default();
    (status, dechunk(&body))
}

/// Undoes `Transfer-Encoding: chunked` if the body looks chunked.
fn dechunk(body: &str) -> String {
    let mut out = String::new();
    let mut rest = body;
    loop {
        let Some((size, after)) = rest.split_once("\r\n") else { return body.to_owned() };
        let Ok(size) = usize::from_str_radix(size.trim(), 16) else { return body.to_owned() };
        if size == 0 {
            return out;
        }
        if after.len() < size {
            return body.to_owned();
        }
        out.push_str(&after[..size]);
        rest = after[size..].trim_start_matches("\r\n");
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
