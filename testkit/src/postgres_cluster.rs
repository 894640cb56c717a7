//! A throwaway PostgreSQL server.

use std::os::unix::fs::PermissionsExt;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// The role tests connect as, and its password (the cluster is on loopback and lives for
/// one test).
pub(crate) const USER: &str = "vrgps";
/// Its password.
pub(crate) const PASSWORD: &str = "vrgps-test-password";
/// The database made in the template.
pub(crate) const DATABASE: &str = "vrgps";

/// The unprivileged user PostgreSQL runs as when the tests run as root.
const NOBODY: u32 = 65534;

/// A running PostgreSQL server on `127.0.0.1:port`, stopped (and its folder removed) on
/// drop.
pub struct Postgres {
    dir: tempfile::TempDir,
    port: u16,
    child: Option<Child>,
    /// Settings given to the server on every start (TLS).
    settings: Vec<String>,
}

struct Template {
    bin: PathBuf,
    dir: tempfile::TempDir,
}

fn as_root() -> bool {
    use std::os::unix::fs::MetadataExt;
    // `/proc/self` belongs to the process's effective user.
    std::fs::metadata("/proc/self").map(|m| m.uid() == 0).unwrap_or(false)
}

/// Sends `signal` (a name: INT, QUIT) to `child` and waits for it.
fn signal_and_wait(mut child: Child, signal: &str) {
    let sent = Command::new("kill")
        .arg(format!("-{signal}"))
        .arg(child.id().to_string())
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    if !sent {
        let _ = child.kill();
    }
    let _ = child.wait();
}

/// Runs `cmd` as the server's user (`nobody` under root).
fn as_server_user(cmd: &mut Command) -> &mut Command {
    if as_root() {
        cmd.uid(NOBODY).gid(NOBODY);
    }
    cmd
}

fn chown_tree(path: &Path) {
    if !as_root() {
        return;
    }
    std::os::unix::fs::chown(path, Some(NOBODY), Some(NOBODY)).expect("chown");
    if path.is_dir() {
        for entry in std::fs::read_dir(path).expect("read dir") {
            chown_tree(&entry.expect("entry").path());
        }
    }
}

/// PostgreSQL's programs: on PATH (Debian links `initdb` there for us) or in Debian's
/// versioned folder.
fn bin_dir() -> PathBuf {
    let candidates = std::env::var_os("PATH")
        .map(|p| std::env::split_paths(&p).collect::<Vec<_>>())
        .unwrap_or_default();
    for dir in candidates {
        let initdb = dir.join("initdb");
        if initdb.exists() {
            let real = std::fs::canonicalize(&initdb).unwrap_or(initdb);
            return real.parent().expect("bin dir").to_owned();
        }
    }
    let mut versions: Vec<PathBuf> = std::fs::read_dir("/usr/lib/postgresql")
        .map(|d| d.filter_map(|e| e.ok()).map(|e| e.path().join("bin")).collect())
        .unwrap_or_default();
    versions.sort();
    versions.into_iter().rev().find(|d| d.join("initdb").exists()).unwrap_or_else(|| {
        panic!(
            "no PostgreSQL here (initdb neither on PATH nor in /usr/lib/postgresql/*/bin): \
             run `bash scripts/prereqs.sh test`"
        )
    })
}

/// A folder the server's user may enter.
fn open_tempdir() -> tempfile::TempDir {
    let dir = tempfile::Builder::new().prefix("vrgps-pg-").tempdir().expect("tempdir");
    std::fs::set_permissions(dir.path(), std::fs::Permissions::from_mode(0o755)).expect("chmod");
    dir
}

/// The prefix of a template's folder; the process id follows it.
const TEMPLATE_PREFIX: &str = "vrgps-pg-template-";

/// Removes the templates of test processes that have ended (a static is never dropped).
fn remove_stale_templates() {
    let Ok(entries) = std::fs::read_dir(std::env::temp_dir()) else { return };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(pid) = name.strip_prefix(TEMPLATE_PREFIX).and_then(|p| p.split('-').next()) else {
            continue;
        };
        if !Path::new("/proc").join(pid).exists() {
            let _ = std::fs::remove_dir_all(e.path());
        }
    }
}

/// The cluster every server of this process copies: made once (`initdb` takes a second or
/// two; a copy takes a few milliseconds), in a folder named after the process, which the
/// next test process removes once this one has ended.
fn template() -> &'static Template {
    static TEMPLATE: OnceLock<Template> = OnceLock::new();
    TEMPLATE.get_or_init(|| {
        remove_stale_templates();
        let bin = bin_dir();
        let dir = tempfile::Builder::new()
            .prefix(&format!("{TEMPLATE_PREFIX}{}-", std::process::id()))
            .tempdir()
            .expect("tempdir");
        std::fs::set_permissions(dir.path(), std::fs::Permissions::from_mode(0o755))
            .expect("chmod");
        let data = dir.path().join("data");
        let pwfile = dir.path().join("pw");
        std::fs::write(&pwfile, PASSWORD).expect("password file");
        chown_tree(dir.path());
        let out = as_server_user(Command::new(bin.join("initdb")).args([
            "--no-sync",
            "--auth=scram-sha-256",
            "--encoding=UTF8",
            "--locale=C",
            "-U",
            USER,
        ]))
        .arg(format!("--pwfile={}", pwfile.display()))
        .arg("-D")
        .arg(&data)
        .output()
        .expect("run initdb");
        assert!(out.status.success(), "initdb failed: {}", String::from_utf8_lossy(&out.stderr));
        // The database the catalog uses, made in single-user mode (no server needed).
        let mut single = as_server_user(Command::new(bin.join("postgres")).args(["--single"]))
            .arg("-D")
            .arg(&data)
            .args(["-c", "fsync=off", "postgres"])
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("run postgres --single");
        {
            use std::io::Write;
            let mut stdin = single.stdin.take().expect("stdin");
            writeln!(stdin, "CREATE DATABASE {DATABASE};").expect("write");
        }
        let out = single.wait_with_output().expect("postgres --single");
        assert!(
            out.status.success(),
            "CREATE DATABASE failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        Template { bin, dir }
    })
}

fn copy_tree(from: &Path, to: &Path) {
    let meta = std::fs::symlink_metadata(from).expect("stat");
    if meta.is_dir() {
        std::fs::create_dir(to).expect("mkdir");
        std::fs::set_permissions(to, meta.permissions()).expect("chmod");
        for entry in std::fs::read_dir(from).expect("read dir") {
            let entry = entry.expect("entry");
            copy_tree(&entry.path(), &to.join(entry.file_name()));
        }
    } else {
        std::fs::copy(from, to).expect("copy");
    }
}

impl Postgres {
    /// A fresh server with database [`DATABASE`], ready for connections.
    pub fn start() -> Postgres {
        Postgres::start_with(&[])
    }

    /// A fresh server that also speaks TLS with `certificate` and `key` (PEM files; plain
    /// connections are still accepted, as PostgreSQL's defaults do).
    pub fn start_tls(certificate: &Path, key: &Path) -> Postgres {
        Postgres::start_with(&[("server.crt", certificate), ("server.key", key)])
    }

    fn start_with(files: &[(&str, &Path)]) -> Postgres {
        let template = template();
        let dir = open_tempdir();
        let data = dir.path().join("data");
        copy_tree(&template.dir.path().join("data"), &data);
        std::fs::create_dir(dir.path().join("socket")).expect("socket dir");
        let mut settings = Vec::new();
        for (name, from) in files {
            let to = data.join(name);
            std::fs::copy(from, &to).expect("copy a TLS file");
            // PostgreSQL refuses a key others may read.
            std::fs::set_permissions(&to, std::fs::Permissions::from_mode(0o600)).expect("chmod");
        }
        if !files.is_empty() {
            settings = ["ssl=on", "ssl_cert_file=server.crt", "ssl_key_file=server.key"]
                .map(String::from)
                .to_vec();
        }
        chown_tree(dir.path());
        let mut pg = Postgres { dir, port: crate::free_port(), child: None, settings };
        pg.resume();
        pg
    }

    /// Starts the server again on the same folder and port (after [`Postgres::stop`]).
    pub fn resume(&mut self) {
        assert!(self.child.is_none(), "already running");
        let template = template();
        let log = std::fs::File::create(self.dir.path().join("server.log")).expect("log");
        let child = as_server_user(&mut Command::new(template.bin.join("postgres")))
            .arg("-D")
            .arg(self.dir.path().join("data"))
            .args(["-p", &self.port.to_string(), "-c", "listen_addresses=127.0.0.1"])
            .arg("-c")
            .arg(format!("unix_socket_directories={}", self.dir.path().join("socket").display()))
            .args(["-c", "fsync=off", "-c", "synchronous_commit=off", "-c", "full_page_writes=off"])
            .args(self.settings.iter().flat_map(|s| ["-c", s.as_str()]))
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .expect("start postgres");
        self.child = Some(child);
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            // On a thread of its own: the client blocks, and the caller may be async.
            if std::thread::scope(|s| s.spawn(|| self.connect().is_ok()).join().unwrap_or(false)) {
                return;
            }
            if let Some(status) = self.child.as_mut().and_then(|c| c.try_wait().ok().flatten()) {
                panic!("postgres exited ({status}): {}", self.log());
            }
            assert!(Instant::now() < deadline, "postgres did not start: {}", self.log());
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Stops the server (fast shutdown: open sessions are ended, as on a restart).
    pub fn stop(&mut self) {
        if let Some(child) = self.child.take() {
            // SIGINT is PostgreSQL's fast shutdown.
            signal_and_wait(child, "INT");
        }
    }

    /// Kills the server outright (SIGKILL), as a crash would.
    pub fn kill(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }

    /// The port.
    pub fn port(&self) -> u16 {
        self.port
    }

    /// `postgres://vrgps@127.0.0.1:<port>/vrgps` (no password: that goes separately).
    pub fn url(&self) -> String {
        format!("postgres://{USER}@127.0.0.1:{}/{DATABASE}", self.port)
    }

    /// The password.
    pub fn password(&self) -> &'static str {
        PASSWORD
    }

    /// A client as the test user, for checks and for tampering (not on an async thread:
    /// the synchronous client blocks).
    pub fn connect(&self) -> Result<postgres::Client, postgres::Error> {
        let mut config: postgres::Config = self.url().parse()?;
        config.password(PASSWORD).connect_timeout(Duration::from_secs(5));
        config.connect(postgres::NoTls)
    }

    /// The server's log so far.
    pub fn log(&self) -> String {
        std::fs::read_to_string(self.dir.path().join("server.log")).unwrap_or_default()
    }
}

impl Drop for Postgres {
    fn drop(&mut self) {
        // Immediate shutdown: nothing of a test's cluster is worth a checkpoint.
        if let Some(child) = self.child.take() {
            signal_and_wait(child, "QUIT");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_server_starts_answers_with_the_password_and_restarts() {
        let mut pg = Postgres::start();
        let mut c = pg.connect().expect("connect");
        let row = c.query_one("SELECT current_user, current_database()", &[]).expect("query");
        assert_eq!(
            (row.get::<_, String>(0), row.get::<_, String>(1)),
            (USER.into(), DATABASE.into())
        );
        let mut wrong: postgres::Config = pg.url().parse().expect("url");
        wrong.password("not-it");
        assert!(wrong.connect(postgres::NoTls).is_err(), "a wrong password is refused");
        c.batch_execute("CREATE TABLE t (x BIGINT); INSERT INTO t VALUES (7)").expect("write");
        pg.stop();
        assert!(pg.connect().is_err(), "stopped");
        pg.resume();
        let mut c = pg.connect().expect("again");
        assert_eq!(c.query_one("SELECT x FROM t", &[]).expect("read").get::<_, i64>(0), 7);
    }
}
