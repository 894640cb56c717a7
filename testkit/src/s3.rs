//! A throwaway S3-compatible server: `s3s-fs` (crates.io, Apache-2.0), the S3 API over a
//! folder, with SigV4 authentication, multipart uploads and ranged reads. `scripts/test.sh`
//! installs it (`cargo install s3s-fs --version 0.14.1 --features binary`).

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The access key the server accepts.
pub const ACCESS_KEY: &str = "vrgps-test-access";
/// Its secret.
pub const SECRET_KEY: &str = "vrgps-test-secret-key-0123456789";

/// A running `s3s-fs` on `127.0.0.1:port`, killed (and its folder removed) on drop.
pub struct S3Server {
    dir: tempfile::TempDir,
    port: u16,
    child: Option<Child>,
}

/// The `s3s-fs` program: `VRGPS_S3S_FS`, else on PATH, else in cargo's bin folder.
fn program() -> PathBuf {
    if let Some(p) = std::env::var_os("VRGPS_S3S_FS") {
        return PathBuf::from(p);
    }
    let mut dirs: Vec<PathBuf> =
        std::env::var_os("PATH").map(|p| std::env::split_paths(&p).collect()).unwrap_or_default();
    if let Some(home) = std::env::var_os("CARGO_HOME") {
        dirs.push(PathBuf::from(home).join("bin"));
    }
    if let Some(home) = std::env::var_os("HOME") {
        dirs.push(PathBuf::from(home).join(".cargo/bin"));
    }
    dirs.into_iter().map(|d| d.join("s3s-fs")).find(|p| p.exists()).unwrap_or_else(|| {
        panic!(
            "no s3s-fs here: run `bash scripts/test.sh` (it installs it) or \
             `cargo install s3s-fs --version 0.14.1 --features binary --locked`"
        )
    })
}

impl S3Server {
    /// A fresh server holding one empty bucket, `bucket`.
    pub fn start(bucket: &str) -> S3Server {
        let dir = tempfile::Builder::new().prefix("vrgps-s3-").tempdir().expect("tempdir");
        std::fs::create_dir_all(dir.path().join("root").join(bucket)).expect("bucket");
        let mut s3 = S3Server { dir, port: crate::free_port(), child: None };
        s3.resume();
        s3
    }

    /// Starts the server again on the same folder and port (after [`S3Server::stop`]).
    pub fn resume(&mut self) {
        assert!(self.child.is_none(), "already running");
        let log = std::fs::File::create(self.dir.path().join("server.log")).expect("log");
        let child = Command::new(program())
            .args(["--host", "127.0.0.1", "--port", &self.port.to_string()])
            .args(["--access-key", ACCESS_KEY, "--secret-key", SECRET_KEY])
            .arg(self.dir.path().join("root"))
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .expect("start s3s-fs");
        self.child = Some(child);
        let deadline = Instant::now() + Duration::from_secs(20);
        while std::net::TcpStream::connect(("127.0.0.1", self.port)).is_err() {
            if let Some(status) = self.child.as_mut().and_then(|c| c.try_wait().ok().flatten()) {
                panic!("s3s-fs exited ({status}): {}", self.log());
            }
            assert!(Instant::now() < deadline, "s3s-fs did not start: {}", self.log());
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Stops the server (killed: as a store that goes away does).
    pub fn stop(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }

    /// `http://127.0.0.1:<port>`.
    pub fn endpoint(&self) -> String {
        format!("http://127.0.0.1:{}", self.port)
    }

    /// The environment a client needs: endpoint and credentials.
    pub fn env(&self) -> Vec<(&'static str, String)> {
        vec![
            ("AWS_ACCESS_KEY_ID", ACCESS_KEY.into()),
            ("AWS_SECRET_ACCESS_KEY", SECRET_KEY.into()),
            ("AWS_ENDPOINT_URL", self.endpoint()),
            ("AWS_REGION", "us-east-1".into()),
        ]
    }

    /// The file that holds `key` of `bucket` (s3s-fs stores each object as a file).
    pub fn object_file(&self, bucket: &str, key: &str) -> PathBuf {
        self.dir.path().join("root").join(bucket).join(key)
    }

    /// Every object of `bucket`, as keys, sorted (multipart scratch excluded).
    pub fn objects(&self, bucket: &str) -> Vec<String> {
        let root = self.dir.path().join("root").join(bucket);
        let mut out = Vec::new();
        let mut stack = vec![root.clone()];
        while let Some(dir) = stack.pop() {
            for entry in std::fs::read_dir(&dir).into_iter().flatten().flatten() {
                let path = entry.path();
                if path.is_dir() {
                    stack.push(path);
                } else if let Ok(rel) = path.strip_prefix(&root) {
                    let rel = rel.to_string_lossy().into_owned();
                    if !rel.starts_with('.') && !rel.contains("/.") {
                        out.push(rel);
                    }
                }
            }
        }
        out.sort();
        out
    }

    /// The server's log so far.
    pub fn log(&self) -> String {
        std::fs::read_to_string(self.dir.path().join("server.log")).unwrap_or_default()
    }
}

impl Drop for S3Server {
    fn drop(&mut self) {
        self.stop();
    }
}
