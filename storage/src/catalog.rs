//! The catalog: one SQLite file (WAL), versioned by `PRAGMA user_version` migrations; every
//! change is one transaction, so a kill at any point leaves it consistent.

use std::path::Path;

use rusqlite::{Connection, OptionalExtension, params};
use serde::Serialize;

use crate::StorageError;
use crate::episode::{EpisodeFacts, Finished};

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
];

/// What runs after a migration's SQL, in the same transaction, by the migration's index.
fn after_migration(i: usize, tx: &rusqlite::Transaction<'_>) -> Result<(), StorageError> {
    if i == 4 {
        crate::review::seal_audit(tx)?;
        tx.execute_batch(AUDIT_TRIGGERS)?;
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

/// The open catalog.
pub struct Catalog {
    conn: Connection,
}

impl Catalog {
    pub(crate) fn conn(&self) -> &Connection {
        &self.conn
    }

    pub(crate) fn conn_mut(&mut self) -> &mut Connection {
        &mut self.conn
    }
}

impl Catalog {
    /// Opens (creating and migrating) `path`.
    pub fn open(path: &Path) -> Result<Self, StorageError> {
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(StorageError::io(dir))?;
        }
        let mut conn = Connection::open(path)?;
        conn.pragma_update(None, "journal_mode", "WAL")?;
        conn.pragma_update(None, "synchronous", "NORMAL")?;
        conn.pragma_update(None, "foreign_keys", "ON")?;
        conn.busy_timeout(std::time::Duration::from_secs(5))?;
        let version: usize = conn.query_row("PRAGMA user_version", [], |r| r.get(0))?;
        for (i, sql) in MIGRATIONS.iter().enumerate().skip(version) {
            let tx = conn.transaction()?;
            tx.execute_batch(sql)?;
            after_migration(i, &tx)?;
            tx.pragma_update(None, "user_version", i + 1)?;
            tx.commit()?;
        }
        // Table statistics for the query planner, refreshed where they are missing or stale
        // (SQLite's advice for long-lived connections; `set_labels` refreshes them as the
        // catalog grows). Without them the queue's orders would not use their indexes.
        conn.execute_batch("PRAGMA optimize=0x10002;")?;
        Ok(Catalog { conn })
    }

    /// Records a new episode in state `recording` (with its rig, object and annotator).
    pub fn begin(&mut self, facts: &EpisodeFacts, file_path: &str) -> Result<(), StorageError> {
        let tx = self.conn.transaction()?;
        tx.execute(
            "INSERT OR IGNORE INTO rigs (id, first_seen_ns) VALUES (?1, ?2)",
            params![facts.rig, facts.started_host_ns],
        )?;
        tx.execute(
            "INSERT OR IGNORE INTO objects (id, name, part_class) VALUES (?1, ?1, ?2)",
            params![facts.object_id, facts.part_class],
        )?;
        tx.execute(
            "INSERT OR IGNORE INTO annotators (id, name) VALUES (?1, ?1)",
            params![facts.annotator],
        )?;
        tx.execute(
            "INSERT INTO episodes (id, rig, take, object_id, part_class, view_index, annotator, \
             started_ns, state, file_path, calibration_id) \
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, 'recording', ?9, NULLIF(?10, ''))",
            params![
                facts.episode_id,
                facts.rig,
                facts.take,
                facts.object_id,
                facts.part_class,
                facts.view_index,
                facts.annotator,
                facts.started_host_ns,
                file_path,
                facts.calibration_id
            ],
        )?;
        tx.commit()?;
        Ok(())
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
        self.conn.execute(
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
                finished.sha256,
                recovered_loss_s
            ],
        )?;
        Ok(())
    }

    /// Records that an episode was labelled: its rewritten file's size and hash, the label
    /// summary (JSON), the quality score and flags (comma-separated), and when.
    pub fn set_labels(&mut self, id: &str, labels: &LabelRecord<'_>) -> Result<(), StorageError> {
        let tx = self.conn.transaction()?;
        tx.execute(
            "UPDATE episodes SET size_bytes = ?2, sha256 = ?3, labelled_ns = ?4, qa_score = ?5, \
             qa_flags = ?6, dropped_frames = ?7 WHERE id = ?1",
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
        tx.commit()?;
        // Cheap unless the tables grew enough for new statistics to matter.
        self.conn.execute_batch("PRAGMA optimize;")?;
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
        let tx = self.conn.transaction()?;
        tx.execute(
            "INSERT OR IGNORE INTO rigs (id, first_seen_ns) VALUES (?1, ?2)",
            params![c.rig, c.created_ns],
        )?;
        tx.execute(
            "INSERT INTO calibrations (id, rig, created_ns, camera_from_headset, error_mm, \
             error_deg, report) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)",
            params![
                c.id,
                c.rig,
                c.created_ns,
                transform,
                c.translation_residual_mm,
                c.rotation_residual_deg,
                c.report_json
            ],
        )?;
        tx.commit()?;
        Ok(())
    }

    /// A rig's newest calibration.
    pub fn latest_calibration(&self, rig: &str) -> Result<Option<StoredCalibration>, StorageError> {
        let row = self
            .conn
            .query_row(
                "SELECT id, rig, created_ns, camera_from_headset, error_mm, error_deg, \
                 COALESCE(report, '') FROM calibrations WHERE rig = ?1 \
                 ORDER BY created_ns DESC, id DESC LIMIT 1",
                params![rig],
                |r| {
                    Ok((
                        r.get::<_, String>(0)?,
                        r.get::<_, String>(1)?,
                        r.get::<_, i64>(2)?,
                        r.get::<_, String>(3)?,
                        r.get::<_, Option<f64>>(4)?,
                        r.get::<_, Option<f64>>(5)?,
                        r.get::<_, String>(6)?,
                    ))
                },
            )
            .optional()?;
        let Some((id, rig, created_ns, transform, mm, deg, report_json)) = row else {
            return Ok(None);
        };
        let t: serde_json::Value = serde_json::from_str(&transform).unwrap_or_default();
        let three = |k: &str| -> [f64; 3] {
            let v = t.get(k).and_then(|v| v.as_array());
            [0, 1, 2].map(|i| v.and_then(|v| v.get(i)).and_then(|x| x.as_f64()).unwrap_or(0.0))
        };
        Ok(Some(StoredCalibration {
            id,
            rig,
            created_ns,
            translation_m: three("translation_m"),
            rotation_vector_rad: three("rotation_vector_rad"),
            rotation_residual_deg: deg.unwrap_or(f64::NAN),
            translation_residual_mm: mm.unwrap_or(f64::NAN),
            report_json,
        }))
    }

    /// Sets an episode's state (discarded, failed) with a reason.
    pub fn set_state(&mut self, id: &str, state: &str, reason: &str) -> Result<(), StorageError> {
        self.conn.execute(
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
        self.conn.execute(
            "UPDATE episodes SET state = 'failed', stop_reason = ?2, file_path = ?3 WHERE id = ?1",
            params![id, reason, rel_path],
        )?;
        Ok(())
    }

    /// The id of a rig's take, if catalogued.
    pub fn episode_of_take(&self, rig: &str, take: u32) -> Result<Option<String>, StorageError> {
        Ok(self
            .conn
            .query_row(
                "SELECT id FROM episodes WHERE rig = ?1 AND take = ?2 ORDER BY started_ns DESC LIMIT 1",
                params![rig, take],
                |r| r.get(0),
            )
            .optional()?)
    }

    /// Every episode, oldest first.
    pub fn episodes(&self) -> Result<Vec<EpisodeRow>, StorageError> {
        self.rows("ORDER BY started_ns, id")
    }

    /// One episode.
    pub fn episode(&self, id: &str) -> Result<Option<EpisodeRow>, StorageError> {
        Ok(self.rows_with("WHERE id = ?1", [id])?.into_iter().next())
    }

    /// Rows of `episodes` selected and ordered by `tail` (constant SQL, no input).
    fn rows(&self, tail: &str) -> Result<Vec<EpisodeRow>, StorageError> {
        self.rows_with(tail, [])
    }

    /// Rows of `episodes` selected by `tail` (constant SQL) with its parameters.
    fn rows_with<P: rusqlite::Params>(
        &self,
        tail: &str,
        params: P,
    ) -> Result<Vec<EpisodeRow>, StorageError> {
        let mut stmt = self.conn.prepare_cached(&format!(
            "SELECT id, rig, take, object_id, part_class, state, stop_reason, frames, messages, \
             file_path, size_bytes, sha256, recovered_loss_s FROM episodes {tail}"
        ))?;
        let rows = stmt.query_map(params, |r| {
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
        })?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    /// Episodes still in state `recording`: torn by a crash if no writer has them open.
    pub fn recording(&self) -> Result<Vec<EpisodeRow>, StorageError> {
        Ok(self.episodes()?.into_iter().filter(|e| e.state == "recording").collect())
    }
}
