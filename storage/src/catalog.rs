//! The catalog: one SQLite file (WAL, versioned by `PRAGMA user_version` migrations), the
//! embedded default, or a lab's PostgreSQL database (versioned in `schema_version`), with
//! the same schema versions, queries and guards (`sql.rs` is the interface between them).
//! Every change is one transaction, so a kill at any point leaves it consistent.

use std::cell::RefCell;
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::StorageError;
use crate::episode::{EpisodeFacts, Finished};
use crate::sql::{Conn, Dialect, Pg, Sql, Tx, TxKind, params};

/// Migrations, in order; `user_version` is how many have run.
pub(crate) const MIGRATIONS: &[&str] = &[
    r#"
CREATE TABLE rigs (
    id TEXT PRIMARY KEY,
    first_seen_ns INTEGER NOT NULL
);
CREATE TABLE annotators (
    id TEXT PRIMARY KEY,
    name TEXT NOT NULL
);
CREATE TABLE objects (
    id TEXT PRIMARY KEY,
    name TEXT NOT NULL,
    part_class TEXT NOT NULL
);
CREATE TABLE calibrations (
    id TEXT PRIMARY KEY,
    rig TEXT NOT NULL REFERENCES rigs(id),
    created_ns INTEGER NOT NULL,
    camera_from_headset TEXT NOT NULL,
    error_mm REAL,
    error_deg REAL
);
CREATE TABLE episodes (
    id TEXT PRIMARY KEY,
    rig TEXT NOT NULL REFERENCES rigs(id),
    take INTEGER NOT NULL,
    object_id TEXT NOT NULL REFERENCES objects(id),
    part_class TEXT NOT NULL,
    view_index INTEGER NOT NULL,
    annotator TEXT NOT NULL REFERENCES annotators(id),
    calibration_id TEXT REFERENCES calibrations(id),
    started_ns INTEGER NOT NULL,
    first_ns INTEGER,
    last_ns INTEGER,
    state TEXT NOT NULL CHECK (state IN
        ('recording', 'complete', 'incomplete', 'recovered', 'discarded', 'failed')),
    stop_reason TEXT,
    frames INTEGER NOT NULL DEFAULT 0,
    messages INTEGER NOT NULL DEFAULT 0,
    dropped_frames INTEGER NOT NULL DEFAULT 0,
    file_path TEXT NOT NULL,
    size_bytes INTEGER,
    sha256 TEXT,
    recovered_loss_s REAL,
    qa_score REAL,
    qa_flags TEXT,
    notes TEXT
);
CREATE INDEX episodes_by_rig ON episodes (rig, started_ns);
CREATE INDEX episodes_by_state ON episodes (state);
"#,
    r#"
ALTER TABLE episodes ADD COLUMN labelled_ns INTEGER;
ALTER TABLE episodes ADD COLUMN label_summary TEXT;
"#,
    r#"
ALTER TABLE calibrations ADD COLUMN report TEXT;
"#,
    r#"
ALTER TABLE episodes ADD COLUMN review_state TEXT NOT NULL DEFAULT 'new' CHECK (review_state IN
    ('new', 'in_review', 'accepted', 'rejected', 'needs_rerecord'));
ALTER TABLE episodes ADD COLUMN review_version INTEGER NOT NULL DEFAULT 1;
ALTER TABLE episodes ADD COLUMN review_reason TEXT;
CREATE INDEX episodes_by_review ON episodes (review_state, qa_score);
CREATE INDEX episodes_by_score ON episodes (qa_score, id);
CREATE TABLE users (
    name TEXT PRIMARY KEY,
    role TEXT NOT NULL CHECK (role IN ('annotator', 'reviewer', 'admin')),
    token_hash TEXT NOT NULL,
    created_ns INTEGER NOT NULL
);
CREATE TABLE audit (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    at_ns INTEGER NOT NULL,
    user TEXT NOT NULL,
    action TEXT NOT NULL,
    episode_id TEXT,
    detail TEXT NOT NULL
);
CREATE INDEX audit_by_episode ON audit (episode_id, seq);
CREATE TRIGGER audit_is_append_only_update BEFORE UPDATE ON audit
BEGIN SELECT RAISE(ABORT, 'the audit log is append-only'); END;
CREATE TRIGGER audit_is_append_only_delete BEFORE DELETE ON audit
BEGIN SELECT RAISE(ABORT, 'the audit log is append-only'); END;
CREATE TABLE frame_ranges (
    id INTEGER PRIMARY KEY,
    episode_id TEXT NOT NULL REFERENCES episodes(id),
    kind TEXT NOT NULL CHECK (kind IN ('issue', 'trim')),
    first_frame INTEGER NOT NULL,
    last_frame INTEGER NOT NULL CHECK (first_frame <= last_frame),
    comment TEXT NOT NULL,
    user TEXT NOT NULL,
    at_ns INTEGER NOT NULL
);
CREATE INDEX frame_ranges_by_episode ON frame_ranges (episode_id);
"#,
    // Label summaries (~3 KB each) move to their own table: in `episodes` they sat before
    // the review columns, so every listing walked their overflow pages. Indexes in the
    // queue's two orders; the audit log gets its hash chain (sealed by `seal_audit` before
    // the update trigger comes back), and users an expiry.
    r#"
CREATE TABLE episode_labels (
    episode_id TEXT PRIMARY KEY REFERENCES episodes(id),
    summary TEXT NOT NULL
);
INSERT INTO episode_labels (episode_id, summary)
    SELECT id, label_summary FROM episodes WHERE label_summary IS NOT NULL;
ALTER TABLE episodes DROP COLUMN label_summary;
CREATE INDEX episodes_queue ON episodes (IFNULL(qa_score, 2.0), id)
    WHERE state IN ('complete', 'incomplete', 'recovered');
CREATE INDEX episodes_newest ON episodes (CAST(started_ns AS REAL) DESC, id)
    WHERE state IN ('complete', 'incomplete', 'recovered');
CREATE INDEX episodes_by_annotator ON episodes (annotator, started_ns, state);
CREATE INDEX episodes_by_class_review ON episodes (part_class, review_state, state);
DROP TRIGGER audit_is_append_only_update;
ALTER TABLE audit ADD COLUMN hash TEXT;
ALTER TABLE users ADD COLUMN expires_ns INTEGER;
"#,
    // The episode store (issue 26): each episode's upload to the lab's object store, and
    // the parts of an upload under way, so a restarted server resumes it.
    r#"
ALTER TABLE episodes ADD COLUMN upload_state TEXT CHECK (upload_state IN ('uploaded'));
ALTER TABLE episodes ADD COLUMN object_key TEXT;
ALTER TABLE episodes ADD COLUMN uploaded_ns INTEGER;
ALTER TABLE episodes ADD COLUMN upload_attempts INTEGER NOT NULL DEFAULT 0;
ALTER TABLE episodes ADD COLUMN upload_error TEXT;
ALTER TABLE episodes ADD COLUMN multipart_id TEXT;
ALTER TABLE episodes ADD COLUMN local_removed_ns INTEGER;
CREATE TABLE upload_parts (
    episode_id TEXT NOT NULL REFERENCES episodes(id),
    part INTEGER NOT NULL,
    etag TEXT NOT NULL,
    PRIMARY KEY (episode_id, part)
);
CREATE INDEX episodes_by_upload ON episodes (rig, upload_state, state);
"#,
    // Load (issue 27): the finished takes still to be labelled, for the review page's and
    // the stats' "how far behind is labelling".
    r#"
CREATE INDEX episodes_unlabelled ON episodes (last_ns)
    WHERE labelled_ns IS NULL AND state IN ('complete', 'incomplete', 'recovered');
"#,
];

/// PostgreSQL's migrations: the same steps as [`MIGRATIONS`], in its types (every integer
/// 64-bit, every real a double) and its trigger language; `schema_version` is how many
/// have run.
pub(crate) const POSTGRES_MIGRATIONS: &[&str] = &[
    r#"
CREATE TABLE rigs (
    id TEXT PRIMARY KEY,
    first_seen_ns BIGINT NOT NULL
);
CREATE TABLE annotators (
    id TEXT PRIMARY KEY,
    name TEXT NOT NULL
);
CREATE TABLE objects (
    id TEXT PRIMARY KEY,
    name TEXT NOT NULL,
    part_class TEXT NOT NULL
);
CREATE TABLE calibrations (
    id TEXT PRIMARY KEY,
    rig TEXT NOT NULL REFERENCES rigs(id),
    created_ns BIGINT NOT NULL,
    camera_from_headset TEXT NOT NULL,
    error_mm DOUBLE PRECISION,
    error_deg DOUBLE PRECISION
);
CREATE TABLE episodes (
    id TEXT PRIMARY KEY,
    rig TEXT NOT NULL REFERENCES rigs(id),
    take BIGINT NOT NULL,
    object_id TEXT NOT NULL REFERENCES objects(id),
    part_class TEXT NOT NULL,
    view_index BIGINT NOT NULL,
    annotator TEXT NOT NULL REFERENCES annotators(id),
    calibration_id TEXT REFERENCES calibrations(id),
    started_ns BIGINT NOT NULL,
    first_ns BIGINT,
    last_ns BIGINT,
    state TEXT NOT NULL CHECK (state IN
        ('recording', 'complete', 'incomplete', 'recovered', 'discarded', 'failed')),
    stop_reason TEXT,
    frames BIGINT NOT NULL DEFAULT 0,
    messages BIGINT NOT NULL DEFAULT 0,
    dropped_frames BIGINT NOT NULL DEFAULT 0,
    file_path TEXT NOT NULL,
    size_bytes BIGINT,
    sha256 TEXT,
    recovered_loss_s DOUBLE PRECISION,
    qa_score DOUBLE PRECISION,
    qa_flags TEXT,
    notes TEXT
);
CREATE INDEX episodes_by_rig ON episodes (rig, started_ns);
CREATE INDEX episodes_by_state ON episodes (state);
"#,
    r#"
ALTER TABLE episodes ADD COLUMN labelled_ns BIGINT;
ALTER TABLE episodes ADD COLUMN label_summary TEXT;
"#,
    r#"
ALTER TABLE calibrations ADD COLUMN report TEXT;
"#,
    r#"
ALTER TABLE episodes ADD COLUMN review_state TEXT NOT NULL DEFAULT 'new' CHECK (review_state IN
    ('new', 'in_review', 'accepted', 'rejected', 'needs_rerecord'));
ALTER TABLE episodes ADD COLUMN review_version BIGINT NOT NULL DEFAULT 1;
ALTER TABLE episodes ADD COLUMN review_reason TEXT;
CREATE INDEX episodes_by_review ON episodes (review_state, qa_score);
CREATE INDEX episodes_by_score ON episodes (qa_score, id);
CREATE TABLE users (
    name TEXT PRIMARY KEY,
    role TEXT NOT NULL CHECK (role IN ('annotator', 'reviewer', 'admin')),
    token_hash TEXT NOT NULL,
    created_ns BIGINT NOT NULL
);
CREATE TABLE audit (
    seq BIGINT PRIMARY KEY,
    at_ns BIGINT NOT NULL,
    "user" TEXT NOT NULL,
    action TEXT NOT NULL,
    episode_id TEXT,
    detail TEXT NOT NULL
);
CREATE INDEX audit_by_episode ON audit (episode_id, seq);
CREATE TABLE audit_assigned (seq BIGINT NOT NULL);
INSERT INTO audit_assigned (seq) VALUES (0);
CREATE FUNCTION vrgps_audit_append_only() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN RAISE EXCEPTION 'the audit log is append-only'; END $$;
CREATE FUNCTION vrgps_audit_assigned() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN UPDATE audit_assigned SET seq = GREATEST(seq, NEW.seq); RETURN NEW; END $$;
CREATE TRIGGER audit_is_append_only_update BEFORE UPDATE ON audit
FOR EACH ROW EXECUTE FUNCTION vrgps_audit_append_only();
CREATE TRIGGER audit_is_append_only_delete BEFORE DELETE ON audit
FOR EACH ROW EXECUTE FUNCTION vrgps_audit_append_only();
CREATE TRIGGER audit_is_never_truncated BEFORE TRUNCATE ON audit
FOR EACH STATEMENT EXECUTE FUNCTION vrgps_audit_append_only();
CREATE TRIGGER audit_records_its_sequence AFTER INSERT ON audit
FOR EACH ROW EXECUTE FUNCTION vrgps_audit_assigned();
CREATE TABLE frame_ranges (
    id BIGINT GENERATED BY DEFAULT AS IDENTITY PRIMARY KEY,
    episode_id TEXT NOT NULL REFERENCES episodes(id),
    kind TEXT NOT NULL CHECK (kind IN ('issue', 'trim')),
    first_frame BIGINT NOT NULL,
    last_frame BIGINT NOT NULL CHECK (first_frame <= last_frame),
    comment TEXT NOT NULL,
    "user" TEXT NOT NULL,
    at_ns BIGINT NOT NULL
);
CREATE INDEX frame_ranges_by_episode ON frame_ranges (episode_id);
"#,
    r#"
CREATE TABLE episode_labels (
    episode_id TEXT PRIMARY KEY REFERENCES episodes(id),
    summary TEXT NOT NULL
);
INSERT INTO episode_labels (episode_id, summary)
    SELECT id, label_summary FROM episodes WHERE label_summary IS NOT NULL;
ALTER TABLE episodes DROP COLUMN label_summary;
CREATE INDEX episodes_queue ON episodes (COALESCE(qa_score, 2.0), id)
    WHERE state IN ('complete', 'incomplete', 'recovered');
CREATE INDEX episodes_newest ON episodes (CAST(started_ns AS DOUBLE PRECISION) DESC, id)
    WHERE state IN ('complete', 'incomplete', 'recovered');
CREATE INDEX episodes_by_annotator ON episodes (annotator, started_ns, state);
CREATE INDEX episodes_by_class_review ON episodes (part_class, review_state, state);
DROP TRIGGER audit_is_append_only_update ON audit;
ALTER TABLE audit ADD COLUMN hash TEXT;
ALTER TABLE users ADD COLUMN expires_ns BIGINT;
"#,
    r#"
ALTER TABLE episodes ADD COLUMN upload_state TEXT CHECK (upload_state IN ('uploaded'));
ALTER TABLE episodes ADD COLUMN object_key TEXT;
ALTER TABLE episodes ADD COLUMN uploaded_ns BIGINT;
ALTER TABLE episodes ADD COLUMN upload_attempts BIGINT NOT NULL DEFAULT 0;
ALTER TABLE episodes ADD COLUMN upload_error TEXT;
ALTER TABLE episodes ADD COLUMN multipart_id TEXT;
ALTER TABLE episodes ADD COLUMN local_removed_ns BIGINT;
CREATE TABLE upload_parts (
    episode_id TEXT NOT NULL REFERENCES episodes(id),
    part BIGINT NOT NULL,
    etag TEXT NOT NULL,
    PRIMARY KEY (episode_id, part)
);
CREATE INDEX episodes_by_upload ON episodes (rig, upload_state, state);
"#,
    // Load (issue 27): the finished takes still to be labelled, for the review page's and
    // the stats' "how far behind is labelling".
    r#"
CREATE INDEX episodes_unlabelled ON episodes (last_ns)
    WHERE labelled_ns IS NULL AND state IN ('complete', 'incomplete', 'recovered');
"#,
];

/// What runs after a migration's SQL, in the same transaction, by the migration's index.
fn after_migration(i: usize, tx: &mut Tx<'_>) -> Result<(), StorageError> {
    if i == 4 {
        crate::review::seal_audit(tx)?;
        let triggers = match tx.dialect() {
            Dialect::Sqlite => AUDIT_TRIGGERS,
            Dialect::Postgres => POSTGRES_AUDIT_TRIGGERS,
        };
        tx.batch(triggers)?;
    }
    Ok(())
}

/// The audit log's guards: no update, no delete, no row replaced (`REPLACE INTO` deletes
/// without firing a delete trigger), no row without its hash. They stop mistakes and
/// casual edits; the hash chain makes the rest (triggers dropped) detectable.
const AUDIT_TRIGGERS: &str = r#"
CREATE TRIGGER audit_is_append_only_update BEFORE UPDATE ON audit
BEGIN SELECT RAISE(ABORT, 'the audit log is append-only'); END;
CREATE TRIGGER audit_is_never_replaced BEFORE INSERT ON audit
WHEN EXISTS (SELECT 1 FROM audit WHERE seq = NEW.seq)
BEGIN SELECT RAISE(ABORT, 'the audit log is append-only: a row is never replaced'); END;
CREATE TRIGGER audit_is_sealed BEFORE INSERT ON audit
WHEN NEW.hash IS NULL OR length(NEW.hash) != 64
BEGIN SELECT RAISE(ABORT, 'an audit row carries its chain hash'); END;
"#;

/// PostgreSQL's guards, the same as SQLite's: a row is never replaced there without an
/// update (which the trigger refuses), and a truncate is refused as a delete is.
const POSTGRES_AUDIT_TRIGGERS: &str = r#"
CREATE TRIGGER audit_is_append_only_update BEFORE UPDATE ON audit
FOR EACH ROW EXECUTE FUNCTION vrgps_audit_append_only();
CREATE FUNCTION vrgps_audit_sealed() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    IF NEW.hash IS NULL OR length(NEW.hash) != 64 THEN
        RAISE EXCEPTION 'an audit row carries its chain hash';
    END IF;
    RETURN NEW;
END $$;
CREATE TRIGGER audit_is_sealed BEFORE INSERT ON audit
FOR EACH ROW EXECUTE FUNCTION vrgps_audit_sealed();
"#;

/// One row of `episodes`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EpisodeRow {
    /// Id.
    pub id: String,
    /// Rig.
    pub rig: String,
    /// Take number.
    pub take: u32,
    /// Object.
    pub object_id: String,
    /// Part class.
    pub part_class: String,
    /// State: recording, complete, incomplete, recovered, discarded or failed.
    pub state: String,
    /// Why it stopped (the trigger, or a failure).
    pub stop_reason: Option<String>,
    /// RGB-D frames in the file.
    pub frames: u64,
    /// Raw protocol messages in the file.
    pub messages: u64,
    /// Path relative to the data directory.
    pub file_path: String,
    /// Bytes.
    pub size_bytes: Option<u64>,
    /// SHA-256 of the file, hex.
    pub sha256: Option<String>,
    /// For a recovered episode: seconds lost at its end, at most.
    pub recovered_loss_s: Option<f64>,
}

/// What labelling an episode changes in its row.
#[derive(Debug, Clone, Copy)]
pub struct LabelRecord<'a> {
    /// The rewritten file's size.
    pub size_bytes: u64,
    /// Its SHA-256.
    pub sha256: &'a str,
    /// The label summary, JSON.
    pub summary_json: &'a str,
    /// When, host clock.
    pub labelled_ns: i64,
    /// Quality score, 0 (worst) to 1.
    pub qa_score: f64,
    /// Flagged checks, comma-separated.
    pub qa_flags: &'a str,
    /// Camera frames missing from the take (gaps in the frame numbers).
    pub dropped_frames: u64,
}

/// A stored calibration (`vrgps calibrate`): versioned per rig by its id and time.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StoredCalibration {
    /// Id, `<rig>-cal-<created ms>`.
    pub id: String,
    /// Rig.
    pub rig: String,
    /// When it was stored, host clock.
    pub created_ns: i64,
    /// `camera_from_headset`: translation, metres.
    pub translation_m: [f64; 3],
    /// `camera_from_headset`: rotation vector, radians.
    pub rotation_vector_rad: [f64; 3],
    /// Rotation residual, degrees.
    pub rotation_residual_deg: f64,
    /// Translation residual, millimetres.
    pub translation_residual_mm: f64,
    /// The full report, JSON.
    pub report_json: String,
}

/// Where the catalog is.
#[derive(Debug, Clone, PartialEq)]
pub enum CatalogLocation {
    /// A SQLite file (the embedded default: `<data dir>/catalog.sqlite`).
    Sqlite(PathBuf),
    /// A PostgreSQL database.
    Postgres(PostgresCatalog),
}

/// How to reach a PostgreSQL catalog.
#[derive(Clone, PartialEq)]
pub struct PostgresCatalog {
    /// `postgres://user@host:port/database` (libpq's URL form, without a password).
    pub url: String,
    /// The password, from the environment or a file, never from the URL.
    pub password: Option<String>,
    /// Seconds to wait for the server before giving up on a connection.
    pub connect_timeout_s: u64,
    /// A PEM file of the CA certificates the server's certificate must chain to: TLS,
    /// with the server's name checked. Required for a server off loopback.
    pub ca: Option<PathBuf>,
}

impl std::fmt::Debug for PostgresCatalog {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PostgresCatalog")
            .field("url", &self.url)
            .field("password", &self.password.as_ref().map(|_| "<set>"))
            .field("connect_timeout_s", &self.connect_timeout_s)
            .field("ca", &self.ca)
            .finish()
    }
}

impl CatalogLocation {
    /// The default: `catalog.sqlite` in the data directory.
    pub fn in_data_dir(data_dir: &Path) -> CatalogLocation {
        CatalogLocation::Sqlite(crate::catalog_path(data_dir))
    }

    /// For logs: the file, or the URL (which never holds the password).
    pub fn describe(&self) -> String {
        match self {
            CatalogLocation::Sqlite(path) => path.display().to_string(),
            CatalogLocation::Postgres(pg) => pg.url.clone(),
        }
    }
}

/// The open catalog: one connection, used by one thread at a time.
pub struct Catalog {
    conn: RefCell<Conn>,
}

impl Catalog {
    /// The connection (a catalog runs one statement at a time).
    pub(crate) fn conn(&self) -> std::cell::RefMut<'_, Conn> {
        self.conn.borrow_mut()
    }

    /// Which engine.
    pub(crate) fn dialect(&self) -> Dialect {
        self.conn.borrow().dialect()
    }

    /// Runs `f` in one transaction of `kind`, committed if it returns `Ok`; run again on a
    /// new connection if the PostgreSQL server was lost before it committed.
    pub(crate) fn in_tx<T>(
        &self,
        kind: TxKind,
        mut f: impl FnMut(&mut Tx<'_>) -> Result<T, StorageError>,
    ) -> Result<T, StorageError> {
        self.conn.borrow_mut().retrying(|conn| {
            let mut tx = conn.transaction(kind)?;
            let out = f(&mut tx)?;
            tx.commit()?;
            Ok(out)
        })
    }
}

impl Catalog {
    /// Opens (creating and migrating) the SQLite catalog at `path`.
    pub fn open(path: &Path) -> Result<Self, StorageError> {
        Catalog::connect(&CatalogLocation::Sqlite(path.to_owned()))
    }

    /// Opens (creating and migrating) the catalog at `location`.
    pub fn connect(location: &CatalogLocation) -> Result<Self, StorageError> {
        let conn = match location {
            CatalogLocation::Sqlite(path) => open_sqlite(path)?,
            CatalogLocation::Postgres(pg) => open_postgres(pg)?,
        };
        Ok(Catalog { conn: RefCell::new(conn) })
    }
}

fn open_sqlite(path: &Path) -> Result<Conn, StorageError> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(StorageError::io(dir))?;
    }
    let conn = rusqlite::Connection::open(path)?;
    conn.pragma_update(None, "journal_mode", "WAL")?;
    conn.pragma_update(None, "synchronous", "NORMAL")?;
    conn.pragma_update(None, "foreign_keys", "ON")?;
    conn.busy_timeout(std::time::Duration::from_secs(5))?;
    let version: usize = conn.query_row("PRAGMA user_version", [], |r| r.get(0))?;
    let mut conn = Conn::Sqlite(conn);
    for (i, sql) in MIGRATIONS.iter().enumerate().skip(version) {
        let mut tx = conn.transaction(TxKind::Plain)?;
        tx.batch(sql)?;
        after_migration(i, &mut tx)?;
        tx.batch(&format!("PRAGMA user_version = {}", i + 1))?;
        tx.commit()?;
    }
    // Table statistics for the query planner, refreshed where they are missing or stale
    // (SQLite's advice for long-lived connections; `set_labels` refreshes them as the
    // catalog grows). Without them the queue's orders would not use their indexes.
    conn.batch("PRAGMA optimize=0x10002;")?;
    Ok(conn)
}

fn open_postgres(location: &PostgresCatalog) -> Result<Conn, StorageError> {
    let refused =
        |reason: String| StorageError::CatalogConfig { url: location.url.clone(), reason };
    let client = postgres_client(location)?;
    let mut conn = Conn::Postgres(Box::new(Pg::new(client, location.clone())));
    // Several servers may open the catalog at once: migrations run one at a time, each
    // reading the version under the lock.
    let mut tx = conn.transaction(TxKind::Serialized)?;
    tx.batch("CREATE TABLE IF NOT EXISTS schema_version (version BIGINT NOT NULL)")?;
    let version: usize = match tx.query_opt("SELECT version FROM schema_version", &[])? {
        Some(row) => row.get(0)?,
        None => {
            tx.execute("INSERT INTO schema_version (version) VALUES (0)", &[])?;
            0
        }
    };
    if version > POSTGRES_MIGRATIONS.len() {
        return Err(refused(format!(
            "the catalog is at schema version {version}, newer than this vrgps knows ({})",
            POSTGRES_MIGRATIONS.len()
        )));
    }
    for (i, sql) in POSTGRES_MIGRATIONS.iter().enumerate().skip(version) {
        tx.batch(sql)?;
        after_migration(i, &mut tx)?;
        tx.execute("UPDATE schema_version SET version = ?1", params![(i + 1) as i64])?;
    }
    tx.commit()?;
    Ok(conn)
}

/// A connection to the PostgreSQL catalog (no migrations).
pub(crate) fn postgres_client(
    location: &PostgresCatalog,
) -> Result<postgres::Client, StorageError> {
    let refused =
        |reason: String| StorageError::CatalogConfig { url: location.url.clone(), reason };
    let mut config: postgres::Config = location
        .url
        .parse()
        .map_err(|e: postgres::Error| refused(format!("not a PostgreSQL URL: {e}")))?;
    if config.get_password().is_some() {
        return Err(refused(
            "the URL holds a password: give it in VRGPS_CATALOG_PASSWORD or [catalog] \
             password_file instead, so it stays out of configuration and logs"
                .into(),
        ));
    }
    if let Some(password) = &location.password {
        config.password(password);
    }
    config.connect_timeout(std::time::Duration::from_secs(location.connect_timeout_s.max(1)));
    config.application_name("vrgps");
    match &location.ca {
        Some(ca) => {
            config.ssl_mode(postgres::config::SslMode::Require);
            let tls = postgres_tls(ca).map_err(refused)?;
            config.connect(tls).map_err(|e| refused(postgres_reason(&e)))
        }
        None => {
            if let Some(host) = off_loopback(&config) {
                return Err(refused(format!(
                    "{host} is off loopback: the catalog's traffic (review decisions, token \
                     hashes) would cross the network in clear; give [catalog] ca, the CA \
                     its server's certificate chains to"
                )));
            }
            config.connect(postgres::NoTls).map_err(|e| refused(postgres_reason(&e)))
        }
    }
}

/// The first of the URL's hosts that is neither loopback nor a local socket.
fn off_loopback(config: &postgres::Config) -> Option<String> {
    config.get_hosts().iter().find_map(|h| match h {
        postgres::config::Host::Tcp(name) => {
            let local = name == "localhost"
                || name.parse::<std::net::IpAddr>().is_ok_and(|ip| ip.is_loopback());
            (!local).then(|| name.clone())
        }
        postgres::config::Host::Unix(_) => None,
    })
}

/// TLS to the catalog's server: its certificate must chain to the CAs in `ca` and name the
/// host connected to (rustls on ring, as the rest of the process).
fn postgres_tls(ca: &Path) -> Result<tokio_postgres_rustls::MakeRustlsConnect, String> {
    use rustls::pki_types::pem::PemObject as _;
    let pem = std::fs::read(ca).map_err(|e| format!("ca {}: {e}", ca.display()))?;
    let mut roots = rustls::RootCertStore::empty();
    for cert in rustls::pki_types::CertificateDer::pem_slice_iter(&pem) {
        let cert = cert.map_err(|e| format!("ca {}: {e}", ca.display()))?;
        roots.add(cert).map_err(|e| format!("ca {}: {e}", ca.display()))?;
    }
    if roots.is_empty() {
        return Err(format!("ca {}: no certificate in it", ca.display()));
    }
    // rustls marks ring's provider deprecated for want of post-quantum key exchange; it is
    // the one provider the rest of the process links.
    #[allow(deprecated)]
    let provider = std::sync::Arc::new(rustls::crypto::ring::default_provider());
    let config = rustls::ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .map_err(|e| e.to_string())?
        .with_root_certificates(roots)
        .with_no_client_auth();
    Ok(tokio_postgres_rustls::MakeRustlsConnect::new(config))
}

/// A connection failure in words: the server's own message where there is one (a wrong
/// password, an unknown database), else the client's with its cause (refused, timed out).
pub(crate) fn postgres_reason(e: &postgres::Error) -> String {
    if let Some(db) = e.as_db_error() {
        return format!("{}: {}", db.severity(), db.message());
    }
    let mut out = e.to_string();
    let mut cause = std::error::Error::source(e);
    while let Some(c) = cause {
        out.push_str(": ");
        out.push_str(&c.to_string());
        cause = c.source();
    }
    out
}

impl Catalog {
    /// Records a new episode in state `recording` (with its rig, object and annotator).
    pub fn begin(&mut self, facts: &EpisodeFacts, file_path: &str) -> Result<(), StorageError> {
        self.in_tx(TxKind::Plain, |tx| {
            tx.execute(
                "INSERT INTO rigs (id, first_seen_ns) VALUES (?1, ?2) ON CONFLICT DO NOTHING",
                params![facts.rig.as_str(), facts.started_host_ns],
            )?;
            tx.execute(
                "INSERT INTO objects (id, name, part_class) VALUES (?1, ?1, ?2) \
                 ON CONFLICT DO NOTHING",
                params![facts.object_id.as_str(), facts.part_class.as_str()],
            )?;
            tx.execute(
                "INSERT INTO annotators (id, name) VALUES (?1, ?1) ON CONFLICT DO NOTHING",
                params![facts.annotator.as_str()],
            )?;
            tx.execute(
                "INSERT INTO episodes (id, rig, take, object_id, part_class, view_index, \
                 annotator, started_ns, state, file_path, calibration_id) \
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, 'recording', ?9, NULLIF(?10, ''))",
                params![
                    facts.episode_id.as_str(),
                    facts.rig.as_str(),
                    facts.take,
                    facts.object_id.as_str(),
                    facts.part_class.as_str(),
                    facts.view_index,
                    facts.annotator.as_str(),
                    facts.started_host_ns,
                    file_path,
                    facts.calibration_id.as_str()
                ],
            )?;
            Ok(())
        })
    }

    /// Records a finished file: state, counts, size and hash.
    pub fn finish(
        &mut self,
        id: &str,
        state: &str,
        stop_reason: &str,
        file_path: &str,
        finished: &Finished,
        recovered_loss_s: Option<f64>,
    ) -> Result<(), StorageError> {
        let s = &finished.stats;
        self.conn().execute(
            "UPDATE episodes SET state = ?2, stop_reason = ?3, frames = ?4, messages = ?5, \
             first_ns = ?6, last_ns = ?7, file_path = ?8, size_bytes = ?9, sha256 = ?10, \
             recovered_loss_s = ?11 WHERE id = ?1",
            params![
                id,
                state,
                stop_reason,
                s.frames,
                s.messages,
                s.first_ns,
                s.last_ns,
                file_path,
                finished.size_bytes,
                finished.sha256.as_str(),
                recovered_loss_s
            ],
        )?;
        Ok(())
    }

    /// Records that an episode was labelled: its rewritten file's size and hash, the label
    /// summary (JSON), the quality score and flags (comma-separated), and when.
    pub fn set_labels(&mut self, id: &str, labels: &LabelRecord<'_>) -> Result<(), StorageError> {
        self.in_tx(TxKind::Plain, |tx| {
            tx.execute(
                "UPDATE episodes SET size_bytes = ?2, sha256 = ?3, labelled_ns = ?4, \
                 qa_score = ?5, qa_flags = ?6, dropped_frames = ?7 WHERE id = ?1",
                params![
                    id,
                    labels.size_bytes,
                    labels.sha256,
                    labels.labelled_ns,
                    labels.qa_score,
                    labels.qa_flags,
                    labels.dropped_frames
                ],
            )?;
            tx.execute(
                "INSERT INTO episode_labels (episode_id, summary) VALUES (?1, ?2) \
                 ON CONFLICT (episode_id) DO UPDATE SET summary = ?2",
                params![id, labels.summary_json],
            )?;
            // A rewritten file is a new object: uploaded again.
            crate::uploads::forget_upload(tx, id)?;
            Ok(())
        })?;
        // Cheap unless the tables grew enough for new statistics to matter (PostgreSQL's
        // autovacuum keeps its own).
        if self.dialect() == Dialect::Sqlite {
            self.conn().batch("PRAGMA optimize;")?;
        }
        Ok(())
    }

    /// Finished episodes not labelled yet (a crash or a full queue), oldest first.
    pub fn unlabelled(&self) -> Result<Vec<EpisodeRow>, StorageError> {
        self.rows(
            "WHERE labelled_ns IS NULL AND state IN ('complete', 'incomplete', 'recovered') \
             ORDER BY started_ns",
        )
    }

    /// Stores a calibration (and its rig, if new).
    pub fn add_calibration(&mut self, c: &StoredCalibration) -> Result<(), StorageError> {
        let transform = serde_json::json!({
            "translation_m": c.translation_m, "rotation_vector_rad": c.rotation_vector_rad,
        })
        .to_string();
        self.in_tx(TxKind::Plain, |tx| {
            tx.execute(
                "INSERT INTO rigs (id, first_seen_ns) VALUES (?1, ?2) ON CONFLICT DO NOTHING",
                params![c.rig.as_str(), c.created_ns],
            )?;
            tx.execute(
                "INSERT INTO calibrations (id, rig, created_ns, camera_from_headset, error_mm, \
                 error_deg, report) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)",
                params![
                    c.id.as_str(),
                    c.rig.as_str(),
                    c.created_ns,
                    transform.as_str(),
                    c.translation_residual_mm,
                    c.rotation_residual_deg,
                    c.report_json.as_str()
                ],
            )?;
            Ok(())
        })
    }

    /// A rig's newest calibration.
    pub fn latest_calibration(&self, rig: &str) -> Result<Option<StoredCalibration>, StorageError> {
        let Some(r) = self.conn().query_opt(
            "SELECT id, rig, created_ns, camera_from_headset, error_mm, error_deg, \
             COALESCE(report, '') FROM calibrations WHERE rig = ?1 \
             ORDER BY created_ns DESC, id DESC LIMIT 1",
            params![rig],
        )?
        else {
            return Ok(None);
        };
        let transform: String = r.get(3)?;
        let mm: Option<f64> = r.get(4)?;
        let deg: Option<f64> = r.get(5)?;
        let t: serde_json::Value = serde_json::from_str(&transform).unwrap_or_default();
        let three = |k: &str| -> [f64; 3] {
            let v = t.get(k).and_then(|v| v.as_array());
            [0, 1, 2].map(|i| v.and_then(|v| v.get(i)).and_then(|x| x.as_f64()).unwrap_or(0.0))
        };
        Ok(Some(StoredCalibration {
            id: r.get(0)?,
            rig: r.get(1)?,
            created_ns: r.get(2)?,
            translation_m: three("translation_m"),
            rotation_vector_rad: three("rotation_vector_rad"),
            rotation_residual_deg: deg.unwrap_or(f64::NAN),
            translation_residual_mm: mm.unwrap_or(f64::NAN),
            report_json: r.get(6)?,
        }))
    }

    /// Sets an episode's state (discarded, failed) with a reason.
    pub fn set_state(&mut self, id: &str, state: &str, reason: &str) -> Result<(), StorageError> {
        self.conn().execute(
            "UPDATE episodes SET state = ?2, stop_reason = ?3 WHERE id = ?1",
            params![id, state, reason],
        )?;
        Ok(())
    }

    /// Marks an episode whose torn file could not be recovered `failed`, with the reason,
    /// and records where its file was moved (`rel_path`, its quarantine).
    pub fn quarantine(
        &mut self,
        id: &str,
        rel_path: &str,
        reason: &str,
    ) -> Result<(), StorageError> {
        self.conn().execute(
            "UPDATE episodes SET state = 'failed', stop_reason = ?2, file_path = ?3 WHERE id = ?1",
            params![id, reason, rel_path],
        )?;
        Ok(())
    }

    /// The id of a rig's take, if catalogued.
    pub fn episode_of_take(&self, rig: &str, take: u32) -> Result<Option<String>, StorageError> {
        let row = self.conn().query_opt(
            "SELECT id FROM episodes WHERE rig = ?1 AND take = ?2 ORDER BY started_ns DESC LIMIT 1",
            params![rig, take],
        )?;
        row.map(|r| r.get(0)).transpose()
    }

    /// Every episode, oldest first.
    pub fn episodes(&self) -> Result<Vec<EpisodeRow>, StorageError> {
        self.rows("ORDER BY started_ns, id")
    }

    /// One episode.
    pub fn episode(&self, id: &str) -> Result<Option<EpisodeRow>, StorageError> {
        Ok(self.rows_with("WHERE id = ?1", params![id])?.into_iter().next())
    }

    /// Rows of `episodes` selected and ordered by `tail` (constant SQL, no input).
    fn rows(&self, tail: &str) -> Result<Vec<EpisodeRow>, StorageError> {
        self.rows_with(tail, &[])
    }

    /// Rows of `episodes` selected by `tail` (constant SQL) with its parameters.
    fn rows_with(
        &self,
        tail: &str,
        params: &[crate::sql::Value],
    ) -> Result<Vec<EpisodeRow>, StorageError> {
        let rows = self.conn().query(
            &format!(
                "SELECT id, rig, take, object_id, part_class, state, stop_reason, frames, \
                 messages, file_path, size_bytes, sha256, recovered_loss_s FROM episodes {tail}"
            ),
            params,
        )?;
        rows.iter()
            .map(|r| {
                Ok(EpisodeRow {
                    id: r.get(0)?,
                    rig: r.get(1)?,
                    take: r.get(2)?,
                    object_id: r.get(3)?,
                    part_class: r.get(4)?,
                    state: r.get(5)?,
                    stop_reason: r.get(6)?,
                    frames: r.get(7)?,
                    messages: r.get(8)?,
                    file_path: r.get(9)?,
                    size_bytes: r.get(10)?,
                    sha256: r.get(11)?,
                    recovered_loss_s: r.get(12)?,
                })
            })
            .collect()
    }

    /// Episodes still in state `recording`: torn by a crash if no writer has them open.
    pub fn recording(&self) -> Result<Vec<EpisodeRow>, StorageError> {
        Ok(self.episodes()?.into_iter().filter(|e| e.state == "recording").collect())
    }
}
