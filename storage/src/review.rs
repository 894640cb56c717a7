//! Review in the catalog: each episode's review state and version, reviewer users, frame
//! ranges (issues and trims), the append-only audit log, filtered listing with cursors,
//! and counts. Every change is one transaction that checks the expected version, makes
//! the change and appends its audit entry, so a stale write changes nothing.

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::StorageError;
use crate::audit_chain::{self, AuditHead, AuditReport, AuditRow};
use crate::catalog::Catalog;
use crate::sql::{Dialect, Row, Sql, Tx, TxKind, Value, params};

/// Where an episode is in review.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum ReviewState {
    /// Not looked at yet.
    New,
    /// A reviewer has it open.
    InReview,
    /// Good for training.
    Accepted,
    /// Not usable (with a reason).
    Rejected,
    /// The take should be recorded again (with a reason).
    NeedsRerecord,
}

impl ReviewState {
    /// Every state.
    pub const ALL: [ReviewState; 5] = [
        ReviewState::New,
        ReviewState::InReview,
        ReviewState::Accepted,
        ReviewState::Rejected,
        ReviewState::NeedsRerecord,
    ];

    /// Its name in the catalog and the API.
    pub fn name(self) -> &'static str {
        match self {
            ReviewState::New => "new",
            ReviewState::InReview => "in_review",
            ReviewState::Accepted => "accepted",
            ReviewState::Rejected => "rejected",
            ReviewState::NeedsRerecord => "needs_rerecord",
        }
    }

    /// The state of a name.
    pub fn from_name(name: &str) -> Option<ReviewState> {
        ReviewState::ALL.into_iter().find(|s| s.name() == name)
    }

    /// A decision (accepted, rejected, needs re-record).
    pub fn is_decision(self) -> bool {
        matches!(self, ReviewState::Accepted | ReviewState::Rejected | ReviewState::NeedsRerecord)
    }

    /// Whether review may move from `self` to `to`: new → in review; new or in review → a
    /// decision; a decision → in review (reopened).
    pub fn can_become(self, to: ReviewState) -> bool {
        use ReviewState::*;
        match (self, to) {
            (New, InReview) => true,
            (New | InReview, d) if d.is_decision() => true,
            (d, InReview) if d.is_decision() => true,
            _ => false,
        }
    }

    /// Whether moving to it needs a reason.
    pub fn needs_reason(self) -> bool {
        matches!(self, ReviewState::Rejected | ReviewState::NeedsRerecord)
    }
}

/// A user's role.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize, ToSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// Records takes; may read and comment, not decide on their own takes.
    Annotator,
    /// Reviews takes.
    Reviewer,
    /// Everything, users included.
    Admin,
}

impl Role {
    /// Its name.
    pub fn name(self) -> &'static str {
        match self {
            Role::Annotator => "annotator",
            Role::Reviewer => "reviewer",
            Role::Admin => "admin",
        }
    }

    /// The role of a name.
    pub fn from_name(name: &str) -> Option<Role> {
        [Role::Annotator, Role::Reviewer, Role::Admin].into_iter().find(|r| r.name() == name)
    }
}

/// A user as stored (the token only as its hash).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, ToSchema)]
pub struct User {
    /// Name (unique); for annotators, the annotator id their takes carry.
    pub name: String,
    /// Role.
    pub role: Role,
    /// The token's hash (PHC string).
    #[serde(skip)]
    pub token_hash: String,
    /// When created (or last re-keyed), host clock.
    pub created_ns: i64,
    /// When the token stops working, host clock (none: never).
    pub expires_ns: Option<i64>,
}

impl User {
    /// Whether the token has expired at `now_ns`.
    pub fn expired(&self, now_ns: i64) -> bool {
        self.expires_ns.is_some_and(|e| now_ns >= e)
    }
}

/// A review change refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ReviewError {
    /// No such episode.
    #[error("no episode {0}")]
    NotFound(String),
    /// The episode changed since the version the caller saw.
    #[error("episode {id} is at version {current}, not {expected}: reload it")]
    Stale {
        /// The episode.
        id: String,
        /// Its version now.
        current: i64,
        /// The version the caller saw.
        expected: i64,
    },
    /// Not a move the state machine allows.
    #[error("cannot go from {from} to {to}")]
    Transition {
        /// From.
        from: &'static str,
        /// To.
        to: &'static str,
    },
    /// A required reason is missing.
    #[error("{0} needs a reason")]
    ReasonRequired(&'static str),
    /// A frame range outside the episode or reversed.
    #[error("frames {first}–{last} are not within the episode's 0–{frames}")]
    BadRange {
        /// First frame.
        first: i64,
        /// Last frame.
        last: i64,
        /// Frames in the episode.
        frames: i64,
    },
    /// A user of that name exists (re-keying is its own, explicit change).
    #[error("user {0} exists: re-key them instead")]
    UserExists(String),
    /// No user of that name.
    #[error("no user {0}")]
    NoUser(String),
}

/// A review change: the new state, the version the caller saw, who and why.
#[derive(Debug, Clone, PartialEq)]
pub struct Decision<'a> {
    /// The state to move to.
    pub to: ReviewState,
    /// The version the caller saw.
    pub expected_version: i64,
    /// Who.
    pub user: &'a str,
    /// Why (required for rejected and needs re-record).
    pub reason: Option<&'a str>,
    /// When, host clock.
    pub at_ns: i64,
}

/// One entry of the audit log.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct AuditEntry {
    /// Position in the log (increasing).
    pub seq: i64,
    /// When, host clock, nanoseconds.
    pub at_ns: i64,
    /// Who.
    pub user: String,
    /// What: `review`, `frame_range`, `user_add`, `user_rekey`, `user_remove`.
    pub action: String,
    /// Which episode, if any.
    pub episode_id: Option<String>,
    /// The details, JSON.
    #[schema(value_type = Object)]
    pub detail: serde_json::Value,
    /// The row's chain hash, hex: SHA-256 over the previous row's hash and this row's
    /// fields (`storage/src/audit_chain.rs`).
    pub hash: String,
}

/// A frame range of an episode: an issue to look at, or frames to leave out of exports.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct FrameRange {
    /// Id.
    pub id: i64,
    /// `issue` or `trim`.
    pub kind: String,
    /// First frame (index in the episode, 0-based).
    pub first_frame: i64,
    /// Last frame, inclusive.
    pub last_frame: i64,
    /// What is wrong there.
    pub comment: String,
    /// Who.
    pub user: String,
    /// When, host clock.
    pub at_ns: i64,
}

/// How to filter and order a listing (every field optional).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(default, deny_unknown_fields)]
pub struct EpisodeFilter {
    /// Review state.
    pub review: Option<String>,
    /// Recording state (complete, incomplete, recovered, ...).
    pub state: Option<String>,
    /// Part class.
    pub part_class: Option<String>,
    /// Object id.
    pub object: Option<String>,
    /// Annotator.
    pub annotator: Option<String>,
    /// Rig.
    pub rig: Option<String>,
    /// Started at or after, host clock, nanoseconds.
    pub from_ns: Option<i64>,
    /// Started before.
    pub to_ns: Option<i64>,
    /// Quality score at least.
    pub min_qa: Option<f64>,
    /// Quality score at most.
    pub max_qa: Option<f64>,
    /// A quality flag the take must have (at most [`MAX_FLAG_FILTER`] bytes; matched
    /// literally).
    #[schema(max_length = 64)]
    pub flag: Option<String>,
    /// Text the notes (or the review reason) must contain, ignoring ASCII case (at most
    /// [`MAX_TEXT_FILTER`] bytes; matched literally).
    #[schema(max_length = 200)]
    pub text: Option<String>,
}

/// The longest `flag` filter, bytes (the longest check name is 22).
pub const MAX_FLAG_FILTER: usize = 64;
/// The longest `text` filter, bytes.
pub const MAX_TEXT_FILTER: usize = 200;

impl EpisodeFilter {
    /// Why this filter is refused, if it is: a `flag` or `text` over its length.
    pub fn too_long(&self) -> Option<String> {
        let over = |v: &Option<String>, most: usize| v.as_ref().is_some_and(|v| v.len() > most);
        if over(&self.flag, MAX_FLAG_FILTER) {
            return Some(format!("a flag filter is at most {MAX_FLAG_FILTER} bytes"));
        }
        if over(&self.text, MAX_TEXT_FILTER) {
            return Some(format!("a text filter is at most {MAX_TEXT_FILTER} bytes"));
        }
        None
    }
}

/// Listing order.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum EpisodeSort {
    /// Worst quality score first (unscored last), then oldest: the review queue.
    #[default]
    QaScore,
    /// Newest first.
    Newest,
}

/// One row of a listing.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct EpisodeSummary {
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
    /// Annotator.
    pub annotator: String,
    /// When recording began, host clock, nanoseconds.
    pub started_ns: i64,
    /// Recording state.
    pub state: String,
    /// Frames.
    pub frames: u64,
    /// Quality score.
    pub qa_score: Option<f64>,
    /// Quality flags.
    pub qa_flags: Vec<String>,
    /// Review state.
    pub review: ReviewState,
    /// Review version (for If-Match).
    pub version: i64,
    /// The reason of the last decision.
    pub review_reason: Option<String>,
    /// Notes.
    pub notes: Option<String>,
}

const SUMMARY_COLUMNS: &str = "id, rig, take, object_id, part_class, annotator, started_ns, state, \
    frames, qa_score, qa_flags, review_state, review_version, review_reason, notes";

fn summary_of(r: &Row) -> Result<EpisodeSummary, StorageError> {
    let flags: Option<String> = r.get(10)?;
    let review: String = r.get(11)?;
    Ok(EpisodeSummary {
        id: r.get(0)?,
        rig: r.get(1)?,
        take: r.get(2)?,
        object_id: r.get(3)?,
        part_class: r.get(4)?,
        annotator: r.get(5)?,
        started_ns: r.get(6)?,
        state: r.get(7)?,
        frames: r.get(8)?,
        qa_score: r.get(9)?,
        qa_flags: flags
            .unwrap_or_default()
            .split(',')
            .filter(|f| !f.is_empty())
            .map(str::to_owned)
            .collect(),
        review: ReviewState::from_name(&review).unwrap_or(ReviewState::New),
        version: r.get(12)?,
        review_reason: r.get(13)?,
        notes: r.get(14)?,
    })
}

/// What an episode's detail adds to its summary.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EpisodeExtras {
    /// The label summary, JSON, once labelled.
    pub label_summary: Option<String>,
    /// The calibration it was recorded with.
    pub calibration_id: Option<String>,
}

/// Where a listing continues: the last row's sort key and id.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Cursor {
    /// The sort key of the last row (quality score, with unscored as 2; or started_ns).
    pub key: f64,
    /// Its id (ties).
    pub id: String,
}

/// Counts for the stats page.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct ReviewStats {
    /// Episodes per part class and review state.
    pub by_class_and_state: Vec<ClassStateCount>,
    /// Takes per annotator per day (UTC).
    pub per_annotator_per_day: Vec<AnnotatorDay>,
    /// Rejected and needs-re-record takes per reason.
    pub rejection_reasons: Vec<ReasonCount>,
    /// The audit log's chain head: note it, and `vrgps audit verify --head SEQ:HASH` later
    /// proves the log up to it was not rewritten.
    pub audit_head: AuditHead,
    /// Finished takes not labelled yet: how far behind labelling is.
    pub labelling: LabellingBacklog,
}

/// Finished takes waiting for their labels.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, ToSchema)]
pub struct LabellingBacklog {
    /// Takes finished and not labelled.
    pub waiting: u64,
    /// When the longest-waiting of them ended (its last message, host clock, ns).
    pub oldest_finished_ns: Option<i64>,
}

/// Episodes of one part class in one review state.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, ToSchema)]
pub struct ClassStateCount {
    /// Part class.
    pub part_class: String,
    /// Review state.
    pub review: String,
    /// Episodes.
    pub episodes: u64,
}

/// Takes of one annotator on one day.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, ToSchema)]
pub struct AnnotatorDay {
    /// Annotator.
    pub annotator: String,
    /// Day, `YYYY-MM-DD`, UTC.
    pub day: String,
    /// Takes started that day.
    pub takes: u64,
}

/// Episodes rejected (or sent back for re-recording) for one reason.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, ToSchema)]
pub struct ReasonCount {
    /// The reason given.
    pub reason: String,
    /// Episodes.
    pub episodes: u64,
}

impl Catalog {
    /// A page of episodes matching `filter` in `sort` order after `after`, at most `limit`
    /// (1–1000; the API pages at most 500, a bulk decision moves up to 1000), and the cursor of the next page if there may be one. Only finished takes
    /// (complete, incomplete, recovered) are listed.
    pub fn list_episodes(
        &self,
        filter: &EpisodeFilter,
        sort: EpisodeSort,
        after: Option<&Cursor>,
        limit: usize,
    ) -> Result<(Vec<EpisodeSummary>, Option<Cursor>), StorageError> {
        let limit = limit.clamp(1, 1000);
        let (sql, values) = listing_query(self.dialect(), filter, sort, after, limit);
        let found = self.conn().query(&sql, &values)?;
        let mut keys = Vec::with_capacity(found.len());
        let mut rows = Vec::with_capacity(found.len());
        for r in &found {
            rows.push(summary_of(r)?);
            keys.push(r.get::<f64>(15)?);
        }
        let next = (rows.len() > limit).then(|| {
            rows.truncate(limit);
            Cursor { key: keys[limit - 1], id: rows[limit - 1].id.clone() }
        });
        Ok((rows, next))
    }

    /// One episode's review summary.
    pub fn episode_summary(&self, id: &str) -> Result<Option<EpisodeSummary>, StorageError> {
        let row = self.conn().query_opt(
            &format!("SELECT {SUMMARY_COLUMNS} FROM episodes WHERE id = ?1"),
            params![id],
        )?;
        row.as_ref().map(summary_of).transpose()
    }

    /// The stored label summary and calibration id of an episode.
    pub fn episode_extras(&self, id: &str) -> Result<Option<EpisodeExtras>, StorageError> {
        let row = self.conn().query_opt(
            "SELECT (SELECT summary FROM episode_labels WHERE episode_id = e.id), \
             calibration_id FROM episodes e WHERE id = ?1",
            params![id],
        )?;
        row.map(|r| Ok(EpisodeExtras { label_summary: r.get(0)?, calibration_id: r.get(1)? }))
            .transpose()
    }

    /// Moves an episode's review state, checking its version; appends the audit entry in
    /// the same transaction. Returns the new version.
    pub fn decide(
        &mut self,
        id: &str,
        d: &Decision<'_>,
    ) -> Result<Result<i64, ReviewError>, StorageError> {
        self.in_tx(TxKind::Serialized, |tx| {
            let Some(row) = tx.query_opt(
                "SELECT review_state, review_version FROM episodes WHERE id = ?1",
                params![id],
            )?
            else {
                return Ok(Err(ReviewError::NotFound(id.into())));
            };
            let (state, version): (String, i64) = (row.get(0)?, row.get(1)?);
            if version != d.expected_version {
                return Ok(Err(ReviewError::Stale {
                    id: id.into(),
                    current: version,
                    expected: d.expected_version,
                }));
            }
            let from = ReviewState::from_name(&state).unwrap_or(ReviewState::New);
            if !from.can_become(d.to) {
                return Ok(Err(ReviewError::Transition { from: from.name(), to: d.to.name() }));
            }
            let reason = d.reason.map(str::trim).filter(|r| !r.is_empty());
            if d.to.needs_reason() && reason.is_none() {
                return Ok(Err(ReviewError::ReasonRequired(d.to.name())));
            }
            tx.execute(
                "UPDATE episodes SET review_state = ?2, review_version = review_version + 1, \
                 review_reason = CASE WHEN ?3 IS NULL AND ?2 = 'in_review' THEN review_reason \
                 ELSE ?3 END WHERE id = ?1",
                params![id, d.to.name(), reason],
            )?;
            let detail =
                serde_json::json!({"from": from.name(), "to": d.to.name(), "reason": reason});
            append_audit(tx, d.at_ns, d.user, "review", Some(id), &detail)?;
            Ok(Ok(version + 1))
        })
    }

    /// Adds a frame range (an issue, or a trim left out of exports); bumps the version and
    /// appends the audit entry.
    #[allow(clippy::too_many_arguments)]
    pub fn add_frame_range(
        &mut self,
        id: &str,
        kind: &str,
        first: i64,
        last: i64,
        comment: &str,
        user: &str,
        at_ns: i64,
    ) -> Result<Result<FrameRange, ReviewError>, StorageError> {
        self.in_tx(TxKind::Serialized, |tx| {
            let Some(row) =
                tx.query_opt("SELECT frames FROM episodes WHERE id = ?1", params![id])?
            else {
                return Ok(Err(ReviewError::NotFound(id.into())));
            };
            let frames: i64 = row.get(0)?;
            if first < 0 || last < first || last >= frames {
                return Ok(Err(ReviewError::BadRange { first, last, frames }));
            }
            let inserted = tx.query(
                "INSERT INTO frame_ranges (episode_id, kind, first_frame, last_frame, comment, \
                 \"user\", at_ns) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7) RETURNING id",
                params![id, kind, first, last, comment, user, at_ns],
            )?;
            let range_id: i64 = match inserted.first() {
                Some(r) => r.get(0)?,
                None => return Err(StorageError::CatalogValue("no frame range id".into())),
            };
            tx.execute(
                "UPDATE episodes SET review_version = review_version + 1 WHERE id = ?1",
                params![id],
            )?;
            let detail = serde_json::json!({"kind": kind, "first_frame": first,
                "last_frame": last, "comment": comment});
            append_audit(tx, at_ns, user, "frame_range", Some(id), &detail)?;
            Ok(Ok(FrameRange {
                id: range_id,
                kind: kind.into(),
                first_frame: first,
                last_frame: last,
                comment: comment.into(),
                user: user.into(),
                at_ns,
            }))
        })
    }

    /// An episode's frame ranges, oldest first.
    pub fn frame_ranges(&self, id: &str) -> Result<Vec<FrameRange>, StorageError> {
        let rows = self.conn().query(
            "SELECT id, kind, first_frame, last_frame, comment, \"user\", at_ns FROM frame_ranges \
             WHERE episode_id = ?1 ORDER BY id",
            params![id],
        )?;
        rows.iter()
            .map(|r| {
                Ok(FrameRange {
                    id: r.get(0)?,
                    kind: r.get(1)?,
                    first_frame: r.get(2)?,
                    last_frame: r.get(3)?,
                    comment: r.get(4)?,
                    user: r.get(5)?,
                    at_ns: r.get(6)?,
                })
            })
            .collect()
    }

    /// The audit log, oldest first, optionally of one episode, after `after_seq`, at most
    /// `limit`.
    pub fn audit(
        &self,
        episode: Option<&str>,
        after_seq: i64,
        limit: usize,
    ) -> Result<Vec<AuditEntry>, StorageError> {
        let rows = self.conn().query(
            "SELECT seq, at_ns, \"user\", action, episode_id, detail, hash FROM audit \
             WHERE seq > ?1 AND (?2 IS NULL OR episode_id = ?2) ORDER BY seq LIMIT ?3",
            params![after_seq, episode, limit.clamp(1, 1000) as i64],
        )?;
        rows.iter()
            .map(|r| {
                let detail: String = r.get(5)?;
                Ok(AuditEntry {
                    seq: r.get(0)?,
                    at_ns: r.get(1)?,
                    user: r.get(2)?,
                    action: r.get(3)?,
                    episode_id: r.get(4)?,
                    detail: serde_json::from_str(&detail).unwrap_or(serde_json::Value::Null),
                    hash: r.get::<Option<String>>(6)?.unwrap_or_default(),
                })
            })
            .collect()
    }

    /// Adds a user (its token already hashed); refused if the name exists. Logged with the
    /// role, expiry and the digest of the token hash, so the log pins the credential.
    pub fn create_user(
        &mut self,
        user: &User,
        by: &str,
    ) -> Result<Result<(), ReviewError>, StorageError> {
        self.in_tx(TxKind::Serialized, |tx| {
            let exists = tx
                .query_opt("SELECT 1 FROM users WHERE name = ?1", params![user.name.as_str()])?
                .is_some();
            if exists {
                return Ok(Err(ReviewError::UserExists(user.name.clone())));
            }
            tx.execute(
                "INSERT INTO users (name, role, token_hash, created_ns, expires_ns) \
                 VALUES (?1, ?2, ?3, ?4, ?5)",
                params![
                    user.name.as_str(),
                    user.role.name(),
                    user.token_hash.as_str(),
                    user.created_ns,
                    user.expires_ns
                ],
            )?;
            append_audit(tx, user.created_ns, by, "user_add", None, &user_detail(user))?;
            Ok(Ok(()))
        })
    }

    /// Gives an existing user a new token (and role, and expiry): the old token stops
    /// working at the next request it makes, in every process.
    pub fn rekey_user(
        &mut self,
        user: &User,
        by: &str,
    ) -> Result<Result<(), ReviewError>, StorageError> {
        self.in_tx(TxKind::Serialized, |tx| {
            let changed = tx.execute(
                "UPDATE users SET role = ?2, token_hash = ?3, created_ns = ?4, expires_ns = ?5 \
                 WHERE name = ?1",
                params![
                    user.name.as_str(),
                    user.role.name(),
                    user.token_hash.as_str(),
                    user.created_ns,
                    user.expires_ns
                ],
            )?;
            if changed == 0 {
                return Ok(Err(ReviewError::NoUser(user.name.clone())));
            }
            append_audit(tx, user.created_ns, by, "user_rekey", None, &user_detail(user))?;
            Ok(Ok(()))
        })
    }

    /// Removes a user: their token stops working at the next request.
    pub fn remove_user(
        &mut self,
        name: &str,
        at_ns: i64,
        by: &str,
    ) -> Result<Result<(), ReviewError>, StorageError> {
        self.in_tx(TxKind::Serialized, |tx| {
            if tx.execute("DELETE FROM users WHERE name = ?1", params![name])? == 0 {
                return Ok(Err(ReviewError::NoUser(name.into())));
            }
            let detail = serde_json::json!({ "name": name });
            append_audit(tx, at_ns, by, "user_remove", None, &detail)?;
            Ok(Ok(()))
        })
    }

    /// A user by name.
    pub fn user(&self, name: &str) -> Result<Option<User>, StorageError> {
        let row = self.conn().query_opt(
            "SELECT name, role, token_hash, created_ns, expires_ns FROM users WHERE name = ?1",
            params![name],
        )?;
        row.as_ref().map(user_of).transpose()
    }

    /// Every user, by name.
    pub fn users(&self) -> Result<Vec<User>, StorageError> {
        let rows = self.conn().query(
            "SELECT name, role, token_hash, created_ns, expires_ns FROM users ORDER BY name",
            &[],
        )?;
        rows.iter().map(user_of).collect()
    }

    /// The audit log's newest row.
    pub fn audit_head(&self) -> Result<AuditHead, StorageError> {
        let head = self
            .conn()
            .query_opt("SELECT seq, hash FROM audit ORDER BY seq DESC LIMIT 1", &[])?
            .map(|r| -> Result<AuditHead, StorageError> {
                Ok(AuditHead {
                    seq: r.get(0)?,
                    hash: r.get::<Option<String>>(1)?.unwrap_or_default(),
                })
            })
            .transpose()?;
        Ok(head.unwrap_or(AuditHead { seq: 0, hash: audit_chain::hex(&audit_chain::GENESIS) }))
    }

    /// Checks the audit log's hash chain, and the review state of every episode and every
    /// user against what the log says (`storage/src/audit_chain.rs`); `expected` is a head
    /// seen before that must still be in the chain. Reads in one transaction, so it sees
    /// one state of the catalog.
    pub fn verify_audit(
        &mut self,
        expected: Option<&AuditHead>,
    ) -> Result<AuditReport, StorageError> {
        let (rows, assigned, episodes, users) = self.in_tx(TxKind::Snapshot, |tx| {
            let assigned = assigned_seq(tx)?;
            let rows = tx
                .query(
                    "SELECT seq, at_ns, \"user\", action, episode_id, detail, hash FROM audit \
                     ORDER BY seq",
                    &[],
                )?
                .iter()
                .map(audit_row_of)
                .collect::<Result<Vec<_>, _>>()?;
            let episodes = tx
                .query(
                    "SELECT id, review_state, review_version, review_reason, \
                     (SELECT COUNT(*) FROM frame_ranges f WHERE f.episode_id = e.id) \
                     FROM episodes e",
                    &[],
                )?
                .iter()
                .map(|r| {
                    Ok(audit_chain::EpisodeReview {
                        id: r.get(0)?,
                        state: r.get(1)?,
                        version: r.get(2)?,
                        reason: r.get(3)?,
                        frame_ranges: r.get(4)?,
                    })
                })
                .collect::<Result<Vec<_>, StorageError>>()?;
            let users = tx
                .query("SELECT name, role, token_hash FROM users", &[])?
                .iter()
                .map(|r| {
                    Ok(audit_chain::UserRow {
                        name: r.get(0)?,
                        role: r.get(1)?,
                        token_hash: r.get(2)?,
                    })
                })
                .collect::<Result<Vec<_>, StorageError>>()?;
            Ok((rows, assigned, episodes, users))
        })?;
        Ok(audit_chain::verify(rows, assigned, &episodes, &users, expected))
    }

    /// Counts per class and state, takes per annotator per day, rejection reasons.
    pub fn review_stats(&self) -> Result<ReviewStats, StorageError> {
        let audit_head = self.audit_head()?;
        let dialect = self.dialect();
        let mut conn = self.conn();
        let by_class_and_state = conn
            .query(STATS_BY_CLASS_AND_STATE, &[])?
            .iter()
            .map(|r| {
                Ok(ClassStateCount {
                    part_class: r.get(0)?,
                    review: r.get(1)?,
                    episodes: r.get(2)?,
                })
            })
            .collect::<Result<_, StorageError>>()?;
        let per_annotator_per_day = conn
            .query(&stats_per_annotator_per_day(dialect), &[])?
            .iter()
            .map(|r| Ok(AnnotatorDay { annotator: r.get(0)?, day: r.get(1)?, takes: r.get(2)? }))
            .collect::<Result<_, StorageError>>()?;
        let rejection_reasons = conn
            .query(STATS_REJECTION_REASONS, &[])?
            .iter()
            .map(|r| Ok(ReasonCount { reason: r.get(0)?, episodes: r.get(1)? }))
            .collect::<Result<_, StorageError>>()?;
        let rows = conn.query(STATS_UNLABELLED, &[])?;
        let labelling = match rows.first() {
            Some(r) => LabellingBacklog { waiting: r.get(0)?, oldest_finished_ns: r.get(1)? },
            None => LabellingBacklog { waiting: 0, oldest_finished_ns: None },
        };
        Ok(ReviewStats {
            by_class_and_state,
            per_annotator_per_day,
            rejection_reasons,
            audit_head,
            labelling,
        })
    }
}

/// The stats' queries: each reads a covering index (`episodes_by_class_review`,
/// `episodes_by_annotator`) or the review index, never the table's rows.
const STATS_BY_CLASS_AND_STATE: &str = "SELECT part_class, review_state, COUNT(*) FROM episodes \
    WHERE state IN ('complete', 'incomplete', 'recovered') GROUP BY part_class, review_state \
    ORDER BY part_class, review_state";
fn stats_per_annotator_per_day(dialect: Dialect) -> String {
    format!(
        "SELECT annotator, {}, n \
         FROM (SELECT annotator, started_ns / 86400000000000 AS d, COUNT(*) AS n FROM episodes \
         WHERE state IN ('complete', 'incomplete', 'recovered') GROUP BY annotator, d) AS days \
         ORDER BY d, annotator",
        dialect.day_of("d")
    )
}
/// Through `episodes_unlabelled`, a partial index of just those rows.
const STATS_UNLABELLED: &str = "SELECT COUNT(*), MIN(last_ns) FROM episodes WHERE \
    labelled_ns IS NULL AND state IN ('complete', 'incomplete', 'recovered')";
const STATS_REJECTION_REASONS: &str = "SELECT review_reason, COUNT(*) FROM episodes WHERE \
    review_state IN ('rejected', 'needs_rerecord') AND review_reason IS NOT NULL \
    GROUP BY review_reason ORDER BY COUNT(*) DESC, review_reason";

/// The listing's SQL and its parameters (one more row than `limit`, to know whether there
/// is a next page).
pub(crate) fn listing_query(
    dialect: Dialect,
    filter: &EpisodeFilter,
    sort: EpisodeSort,
    after: Option<&Cursor>,
    limit: usize,
) -> (String, Vec<Value>) {
    let mut clauses = vec!["state IN ('complete', 'incomplete', 'recovered')".to_owned()];
    let mut values: Vec<Value> = Vec::new();
    let mut eq = |column: &str, v: &Option<String>, values: &mut Vec<Value>| {
        if let Some(v) = v {
            values.push(v.clone().into());
            clauses.push(format!("{column} = ?{}", values.len()));
        }
    };
    eq("review_state", &filter.review, &mut values);
    eq("state", &filter.state, &mut values);
    eq("part_class", &filter.part_class, &mut values);
    eq("object_id", &filter.object, &mut values);
    eq("annotator", &filter.annotator, &mut values);
    eq("rig", &filter.rig, &mut values);
    let mut push = |sql: &str, v: Value| {
        values.push(v);
        clauses.push(sql.replace('?', &format!("?{}", values.len())));
    };
    if let Some(v) = filter.from_ns {
        push("started_ns >= ?", v.into());
    }
    if let Some(v) = filter.to_ns {
        push("started_ns < ?", v.into());
    }
    if let Some(v) = filter.min_qa {
        push("qa_score >= ?", v.into());
    }
    if let Some(v) = filter.max_qa {
        push("qa_score <= ?", v.into());
    }
    // Literal matches (instr or strpos, not LIKE): `%` and `_` in a filter are themselves,
    // and no filter is a pattern the engine could find too complex.
    if let Some(f) = &filter.flag {
        push(
            &dialect.contains("',' || COALESCE(qa_flags, '') || ','", "',' || ? || ','"),
            f.clone().into(),
        );
    }
    if let Some(t) = &filter.text {
        push(
            &dialect.contains(
                "lower(COALESCE(notes, '') || ' ' || COALESCE(review_reason, ''))",
                "lower(?)",
            ),
            t.clone().into(),
        );
    }
    let key = match sort {
        EpisodeSort::QaScore => dialect.queue_key(),
        EpisodeSort::Newest => dialect.newest_key(),
    };
    let (cmp, order) = match sort {
        EpisodeSort::QaScore => (">", "ASC"),
        EpisodeSort::Newest => ("<", "DESC"),
    };
    if let Some(c) = after {
        values.push(c.key.into());
        let k = values.len();
        values.push(c.id.clone().into());
        let i = values.len();
        clauses.push(format!("({key} {cmp} ?{k} OR ({key} = ?{k} AND id > ?{i}))"));
    }
    let sql = format!(
        "SELECT {SUMMARY_COLUMNS}, {key} FROM episodes WHERE {} ORDER BY {key} {order}, id ASC \
             LIMIT {}",
        clauses.join(" AND "),
        limit + 1
    );
    (sql, values)
}

fn user_of(r: &Row) -> Result<User, StorageError> {
    let role: String = r.get(1)?;
    Ok(User {
        name: r.get(0)?,
        role: Role::from_name(&role).unwrap_or(Role::Annotator),
        token_hash: r.get(2)?,
        created_ns: r.get(3)?,
        expires_ns: r.get(4)?,
    })
}

fn user_detail(user: &User) -> serde_json::Value {
    serde_json::json!({
        "name": user.name,
        "role": user.role.name(),
        "expires_ns": user.expires_ns,
        "credential_sha256": audit_chain::credential_digest(&user.token_hash),
    })
}

fn audit_row_of(r: &Row) -> Result<AuditRow, StorageError> {
    Ok(AuditRow {
        seq: r.get(0)?,
        at_ns: r.get(1)?,
        user: r.get(2)?,
        action: r.get(3)?,
        episode_id: r.get(4)?,
        detail: r.get(5)?,
        hash: r.get(6)?,
    })
}

/// The highest audit sequence number ever assigned (0 before the first).
fn assigned_seq(tx: &mut Tx<'_>) -> Result<i64, StorageError> {
    let sql = tx.dialect().audit_assigned();
    Ok(tx.query_opt(sql, &[])?.map(|r| r.get::<i64>(0)).transpose()?.unwrap_or(0))
}

/// The newest row's sequence number and hash, and the next number to assign: one past the
/// highest ever assigned, so a deleted newest row leaves its number missing.
fn chain_tail(tx: &mut Tx<'_>) -> Result<(i64, [u8; 32]), StorageError> {
    let last = tx.query_opt("SELECT seq, hash FROM audit ORDER BY seq DESC LIMIT 1", &[])?;
    let assigned = assigned_seq(tx)?;
    let (last_seq, prev) = match last {
        Some(r) => {
            let seq: i64 = r.get(0)?;
            match r.get::<Option<String>>(1)? {
                Some(hash) => (seq, audit_chain::parse_hex(&hash).unwrap_or_default()),
                None => (seq, audit_chain::GENESIS),
            }
        }
        None => (0, audit_chain::GENESIS),
    };
    Ok((last_seq.max(assigned) + 1, prev))
}

/// Appends an audit row, chained to the newest one. Runs inside the caller's (serialized)
/// transaction, so two writers never chain to the same row.
fn append_audit(
    tx: &mut Tx<'_>,
    at_ns: i64,
    user: &str,
    action: &str,
    episode: Option<&str>,
    detail: &serde_json::Value,
) -> Result<(), StorageError> {
    let (seq, prev) = chain_tail(tx)?;
    let row = AuditRow {
        seq,
        at_ns,
        user: user.into(),
        action: action.into(),
        episode_id: episode.map(str::to_owned),
        detail: detail.to_string(),
        hash: None,
    };
    let hash = audit_chain::hex(&audit_chain::row_hash(&prev, &row));
    tx.execute(
        "INSERT INTO audit (seq, at_ns, \"user\", action, episode_id, detail, hash) \
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)",
        params![
            row.seq,
            row.at_ns,
            row.user.as_str(),
            row.action.as_str(),
            &row.episode_id,
            row.detail.as_str(),
            hash
        ],
    )?;
    Ok(())
}

/// Seals the rows written before the chain existed (a migration step: the update trigger
/// is off while it runs).
pub(crate) fn seal_audit(tx: &mut Tx<'_>) -> Result<(), StorageError> {
    let rows = tx
        .query(
            "SELECT seq, at_ns, \"user\", action, episode_id, detail, hash FROM audit ORDER BY seq",
            &[],
        )?
        .iter()
        .map(audit_row_of)
        .collect::<Result<Vec<_>, _>>()?;
    let mut prev = audit_chain::GENESIS;
    for row in rows {
        prev = audit_chain::row_hash(&prev, &row);
        tx.execute(
            "UPDATE audit SET hash = ?2 WHERE seq = ?1",
            params![row.seq, audit_chain::hex(&prev)],
        )?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{
        CatalogLocation, EpisodeFacts, EpisodeStats, Finished, LabelRecord, PostgresCatalog,
    };

    /// The two engines every catalog test runs on.
    #[derive(Debug, Clone, Copy, PartialEq)]
    enum Engine {
        Sqlite,
        Postgres,
    }
    const ENGINES: [Engine; 2] = [Engine::Sqlite, Engine::Postgres];

    /// What keeps a test's catalog alive: its folder, or its PostgreSQL server.
    enum Keep {
        Dir(#[allow(dead_code)] tempfile::TempDir),
        Server(#[allow(dead_code)] vrgps_testkit::Postgres),
    }

    fn postgres_location(pg: &vrgps_testkit::Postgres) -> CatalogLocation {
        CatalogLocation::Postgres(PostgresCatalog {
            url: pg.url(),
            password: Some(pg.password().into()),
            connect_timeout_s: 5,
            ca: None,
        })
    }

    /// An empty catalog on `engine`.
    fn empty(engine: Engine) -> (Keep, Catalog) {
        match engine {
            Engine::Sqlite => {
                let dir = tempfile::tempdir().expect("tempdir");
                let c = Catalog::open(&dir.path().join("catalog.sqlite")).expect("open");
                (Keep::Dir(dir), c)
            }
            Engine::Postgres => {
                let pg = vrgps_testkit::Postgres::start();
                let c = Catalog::connect(&postgres_location(&pg)).expect("connect");
                (Keep::Server(pg), c)
            }
        }
    }

    /// A catalog with `n` finished episodes: scores 0, 0.1, …; class alternating lid and
    /// drawer; annotator `ann-0` or `ann-1`; started a day apart.
    fn catalog(engine: Engine, n: usize) -> (Keep, Catalog) {
        let (dir, mut c) = empty(engine);
        for i in 0..n {
            let id = format!("ep-{i:03}");
            let facts = EpisodeFacts {
                episode_id: id.clone(),
                rig: "rig-1".into(),
                take: i as u32 + 1,
                object_id: format!("obj-{}", i % 3),
                part_class: if i % 2 == 0 { "lid" } else { "drawer" }.into(),
                view_index: 0,
                annotator: format!("ann-{}", i % 2),
                camera_serial: String::new(),
                headset_device: String::new(),
                started_host_ns: 1_800_000_000_000_000_000 + i as i64 * 86_400_000_000_000,
                calibration_id: String::new(),
            };
            c.begin(&facts, &format!("episodes/rig-1/{id}.mcap")).expect("begin");
            let finished = Finished {
                path: format!("episodes/rig-1/{id}.mcap").into(),
                size_bytes: 10,
                sha256: "00".into(),
                stats: EpisodeStats { frames: 100, messages: 200, first_ns: None, last_ns: None },
            };
            c.finish(
                &id,
                "complete",
                "pinch",
                &format!("episodes/rig-1/{id}.mcap"),
                &finished,
                None,
            )
            .expect("finish");
            let flags = if i % 4 == 0 { "clock_uncertainty,static" } else { "" };
            let record = LabelRecord {
                size_bytes: 10,
                sha256: "00",
                summary_json: "{}",
                labelled_ns: 0,
                qa_score: i as f64 / 10.0,
                qa_flags: flags,
                dropped_frames: 0,
            };
            c.set_labels(&id, &record).expect("labels");
        }
        (dir, c)
    }

    #[test]
    fn listing_filters_sorts_worst_first_and_pages_with_cursors() {
        for engine in ENGINES {
            listing_on(engine);
        }
    }

    fn listing_on(engine: Engine) {
        let (_dir, c) = catalog(engine, 9);
        let all = EpisodeFilter::default();
        let (page, next) = c.list_episodes(&all, EpisodeSort::QaScore, None, 4).expect("list");
        assert_eq!(
            page.iter().map(|e| e.id.as_str()).collect::<Vec<_>>(),
            ["ep-000", "ep-001", "ep-002", "ep-003"]
        );
        let (page2, next2) =
            c.list_episodes(&all, EpisodeSort::QaScore, next.as_ref(), 4).expect("page 2");
        assert_eq!(page2[0].id, "ep-004");
        let (page3, next3) =
            c.list_episodes(&all, EpisodeSort::QaScore, next2.as_ref(), 4).expect("page 3");
        assert_eq!((page3.len(), next3), (1, None));
        let drawers =
            EpisodeFilter { part_class: Some("drawer".into()), min_qa: Some(0.25), ..all.clone() };
        let (d, _) = c.list_episodes(&drawers, EpisodeSort::Newest, None, 50).expect("drawers");
        assert_eq!(
            d.iter().map(|e| e.id.as_str()).collect::<Vec<_>>(),
            ["ep-007", "ep-005", "ep-003"]
        );
        let flagged = EpisodeFilter { flag: Some("static".into()), ..all.clone() };
        let (f, _) = c.list_episodes(&flagged, EpisodeSort::QaScore, None, 50).expect("flag");
        assert_eq!(f.len(), 3, "ep-000, ep-004, ep-008");
        let day = EpisodeFilter {
            from_ns: Some(1_800_000_000_000_000_000 + 2 * 86_400_000_000_000),
            to_ns: Some(1_800_000_000_000_000_000 + 4 * 86_400_000_000_000),
            annotator: Some("ann-0".into()),
            ..all
        };
        let (f, _) = c.list_episodes(&day, EpisodeSort::QaScore, None, 50).expect("dates");
        assert_eq!(f.iter().map(|e| e.id.as_str()).collect::<Vec<_>>(), ["ep-002"]);
    }

    #[test]
    fn decisions_check_the_version_the_state_machine_and_the_reason_and_are_audited() {
        for engine in ENGINES {
            decisions_on(engine);
        }
    }

    fn decisions_on(engine: Engine) {
        let (_dir, mut c) = catalog(engine, 2);
        let at =
            |to, v, reason| Decision { to, expected_version: v, user: "rev", reason, at_ns: 5 };
        assert_eq!(c.decide("ep-000", &at(ReviewState::InReview, 1, None)).expect("db"), Ok(2));
        // A stale version changes nothing.
        assert!(matches!(
            c.decide("ep-000", &at(ReviewState::Accepted, 1, None)).expect("db"),
            Err(ReviewError::Stale { current: 2, expected: 1, .. })
        ));
        assert_eq!(
            c.decide("ep-000", &at(ReviewState::Rejected, 2, Some("  "))).expect("db"),
            Err(ReviewError::ReasonRequired("rejected"))
        );
        assert_eq!(
            c.decide("ep-000", &at(ReviewState::New, 2, None)).expect("db"),
            Err(ReviewError::Transition { from: "in_review", to: "new" })
        );
        assert_eq!(
            c.decide("ep-000", &at(ReviewState::Rejected, 2, Some("hand lost"))).expect("db"),
            Ok(3)
        );
        assert_eq!(
            c.decide("nope", &at(ReviewState::InReview, 1, None)).expect("db"),
            Err(ReviewError::NotFound("nope".into()))
        );
        let e = c.episode_summary("ep-000").expect("db").expect("row");
        assert_eq!(
            (e.review, e.version, e.review_reason.as_deref()),
            (ReviewState::Rejected, 3, Some("hand lost"))
        );
        let log = c.audit(Some("ep-000"), 0, 100).expect("audit");
        assert_eq!(log.len(), 2, "only the changes that happened: {log:?}");
        assert_eq!(log[1].detail["to"], "rejected");
        // Plain SQL cannot edit, delete or replace a row (REPLACE fires no delete trigger;
        // an upsert is an update).
        let refused = |c: &Catalog, sql: &str| {
            let r = c.conn().batch(sql);
            assert!(r.is_err(), "{engine:?}: {sql} is refused");
        };
        refused(&c, "UPDATE audit SET \"user\" = 'x'");
        refused(&c, "DELETE FROM audit");
        refused(&c, UPSERT);
        match engine {
            Engine::Sqlite => refused(&c, REPLACE),
            Engine::Postgres => refused(&c, "TRUNCATE audit"),
        }
        assert_eq!(c.audit(None, 0, 10).expect("audit")[0].user, "rev");
        assert!(c.verify_audit(None).expect("verify").ok());
        let stats = c.review_stats().expect("stats");
        assert_eq!(
            stats.rejection_reasons,
            vec![ReasonCount { reason: "hand lost".into(), episodes: 1 }]
        );
    }

    /// A catalog with a reviewed history: ep-000 in review then rejected, a trim on
    /// ep-001, two users, one re-keyed.
    fn reviewed(engine: Engine) -> (Keep, Catalog) {
        let (dir, mut c) = catalog(engine, 3);
        let at =
            |to, v, reason| Decision { to, expected_version: v, user: "rev", reason, at_ns: 5 };
        c.decide("ep-000", &at(ReviewState::InReview, 1, None)).expect("db").expect("move");
        c.decide("ep-000", &at(ReviewState::Rejected, 2, Some("hand lost")))
            .expect("db")
            .expect("move");
        c.add_frame_range("ep-001", "trim", 1, 9, "", "rev", 6).expect("db").expect("range");
        let user = |name: &str, role, hash: &str| User {
            name: name.into(),
            role,
            token_hash: hash.into(),
            created_ns: 7,
            expires_ns: None,
        };
        c.create_user(&user("rev", Role::Reviewer, "h1"), "cli").expect("db").expect("add");
        c.create_user(&user("ann", Role::Annotator, "h2"), "cli").expect("db").expect("add");
        assert_eq!(
            c.create_user(&user("ann", Role::Admin, "h3"), "cli").expect("db"),
            Err(ReviewError::UserExists("ann".into())),
            "adding a name that exists is refused, not a silent re-key"
        );
        c.rekey_user(&user("rev", Role::Reviewer, "h4"), "cli").expect("db").expect("rekey");
        (dir, c)
    }

    /// SQLite's replace: a delete and an insert, without the delete trigger.
    const REPLACE: &str = "REPLACE INTO audit (seq, at_ns, \"user\", action, episode_id, detail, \
        hash) SELECT seq, at_ns, 'mallory', action, episode_id, detail, hash FROM audit \
        WHERE seq = 2";
    /// An insert that becomes an update on conflict (both engines).
    const UPSERT: &str = "INSERT INTO audit (seq, at_ns, \"user\", action, episode_id, detail, \
        hash) SELECT seq, at_ns, 'mallory', action, episode_id, detail, hash FROM audit \
        WHERE seq = 2 ON CONFLICT (seq) DO UPDATE SET \"user\" = 'mallory'";

    /// Runs `sql` with the audit log's triggers dropped, as someone with the database's
    /// owner credentials would.
    fn tamper(c: &Catalog, sql: &str) {
        let drop = match c.dialect() {
            Dialect::Sqlite => {
                "DROP TRIGGER audit_is_append_only_update; DROP TRIGGER \
                 audit_is_append_only_delete; DROP TRIGGER audit_is_never_replaced;"
            }
            Dialect::Postgres => {
                "DROP TRIGGER audit_is_append_only_update ON audit; DROP TRIGGER \
                 audit_is_append_only_delete ON audit; DROP TRIGGER audit_is_never_truncated \
                 ON audit;"
            }
        };
        c.conn().batch(&format!("{drop} {sql}")).expect("tamper");
    }

    fn problems(c: &mut Catalog) -> Vec<(Option<i64>, String)> {
        let report = c.verify_audit(None).expect("verify");
        report.problems.into_iter().map(|p| (p.seq, p.what)).collect()
    }

    #[test]
    fn verify_finds_each_kind_of_tampering_and_names_the_row() {
        for engine in ENGINES {
            verify_on(engine);
        }
    }

    fn verify_on(engine: Engine) {
        let (_dir, mut c) = reviewed(engine);
        let report = c.verify_audit(None).expect("verify");
        assert!(report.ok(), "{report:?}");
        assert_eq!((report.rows, report.head.seq), (6, 6));
        assert_eq!(c.review_stats().expect("stats").audit_head, report.head);

        // Each edit on a fresh copy: (with the triggers dropped?, the SQL, the row named,
        // words of the problem).
        let replace = match engine {
            Engine::Sqlite => REPLACE,
            Engine::Postgres => UPSERT,
        };
        let cases = [
            // A REPLACE (or an upsert): the row no longer matches its hash.
            (true, replace, 2, "edited or replaced"),
            (
                true,
                "UPDATE audit SET detail = replace(detail, 'hand lost', 'fine') WHERE seq = 2;",
                2,
                "edited",
            ),
            (true, "DELETE FROM audit WHERE seq = 3;", 3, "row 3 is missing"),
            (true, "DELETE FROM audit WHERE seq = 6;", 6, "newest"),
            // A direct edit of a take's review state (no trigger involved).
            (
                false,
                "UPDATE episodes SET review_state = 'accepted' WHERE id = 'ep-000';",
                2,
                "episode ep-000: review state is accepted",
            ),
        ];
        for (drop_triggers, sql, seq, words) in cases {
            let (_d, mut c) = reviewed(engine);
            if drop_triggers {
                tamper(&c, sql);
            } else {
                c.conn().batch(sql).expect("edit");
            }
            let p = problems(&mut c);
            assert!(p.iter().any(|(s, w)| *s == Some(seq) && w.contains(words)), "{sql}: {p:?}");
        }

        // A user made admin behind the log's back, and a swapped token hash.
        let (_d, mut c) = reviewed(engine);
        c.conn().batch("UPDATE users SET role = 'admin' WHERE name = 'ann'").expect("edit");
        c.conn().batch("UPDATE users SET token_hash = 'h9' WHERE name = 'rev'").expect("edit");
        let p = problems(&mut c);
        assert!(p.iter().any(|(s, w)| *s == Some(5) && w.contains("user ann: role")), "{p:?}");
        assert!(p.iter().any(|(s, w)| *s == Some(6) && w.contains("user rev: the token")), "{p:?}");

        // A rewritten chain (every hash recomputed) no longer holds a head seen before.
        let (_d, mut c) = reviewed(engine);
        let head = c.audit_head().expect("head");
        tamper(&c, "DELETE FROM audit;");
        let report = c.verify_audit(Some(&head)).expect("verify");
        assert!(report.problems.iter().any(|p| p.what.contains("not in the chain")), "{report:?}");
    }

    /// The rows an old catalog (schema version 4) holds: a label summary, two audit rows
    /// without their hashes, a user.
    const VERSION_4_ROWS: &str = "INSERT INTO rigs VALUES ('r', 0); \
        INSERT INTO objects VALUES ('o', 'o', 'lid'); INSERT INTO annotators VALUES ('a', 'a'); \
        INSERT INTO episodes (id, rig, take, object_id, part_class, view_index, annotator, \
        started_ns, state, file_path, label_summary, review_state, review_version) VALUES \
        ('ep', 'r', 1, 'o', 'lid', 0, 'a', 0, 'complete', 'f', '{\"frames\":3}', 'in_review', 2); \
        INSERT INTO audit (seq, at_ns, \"user\", action, episode_id, detail) VALUES \
        (1, 1, 'cli', 'user_add', NULL, '{\"name\":\"rev\",\"role\":\"reviewer\"}'), \
        (2, 2, 'rev', 'review', 'ep', '{\"from\":\"new\",\"to\":\"in_review\",\"reason\":null}'); \
        INSERT INTO users VALUES ('rev', 'reviewer', 'h', 1);";

    #[test]
    fn both_engines_have_the_same_migrations() {
        assert_eq!(crate::catalog::MIGRATIONS.len(), crate::catalog::POSTGRES_MIGRATIONS.len());
    }

    #[test]
    fn an_old_catalog_is_migrated_and_its_log_sealed() {
        // SQLite: the file as version 4 left it.
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("catalog.sqlite");
        {
            let mut conn = rusqlite::Connection::open(&path).expect("open");
            let tx = conn.transaction().expect("tx");
            for sql in &crate::catalog::MIGRATIONS[..4] {
                tx.execute_batch(sql).expect("migration");
            }
            tx.pragma_update(None, "user_version", 4).expect("version");
            tx.execute_batch(VERSION_4_ROWS).expect("rows");
            tx.commit().expect("commit");
        }
        migrated_and_sealed(Catalog::open(&path).expect("migrate"));
        // PostgreSQL: the database as version 4 left it.
        let pg = vrgps_testkit::Postgres::start();
        {
            let mut client = pg.connect().expect("connect");
            let mut tx = client.transaction().expect("tx");
            for sql in &crate::catalog::POSTGRES_MIGRATIONS[..4] {
                tx.batch_execute(sql).expect("migration");
            }
            tx.batch_execute(
                "CREATE TABLE schema_version (version BIGINT NOT NULL); \
                 INSERT INTO schema_version VALUES (4);",
            )
            .expect("version");
            tx.batch_execute(VERSION_4_ROWS).expect("rows");
            tx.commit().expect("commit");
        }
        migrated_and_sealed(Catalog::connect(&postgres_location(&pg)).expect("migrate"));
    }

    fn migrated_and_sealed(mut c: Catalog) {
        let extras = c.episode_extras("ep").expect("db").expect("row");
        assert_eq!(extras.label_summary.as_deref(), Some("{\"frames\":3}"));
        let report = c.verify_audit(None).expect("verify");
        assert!(report.ok() && report.head.seq == 2, "{report:?}");
        let d = Decision {
            to: ReviewState::Accepted,
            expected_version: 2,
            user: "rev",
            reason: None,
            at_ns: 3,
        };
        assert_eq!(c.decide("ep", &d).expect("db"), Ok(3));
        let report = c.verify_audit(None).expect("verify");
        assert!(report.ok() && report.head.seq == 3, "{report:?}");
    }

    /// SQLite's plans (PostgreSQL's are measured by the review benchmark instead: its
    /// planner picks by table size, and 300 rows are read fastest in sequence).
    #[test]
    fn the_queue_and_the_stats_read_indexes_in_their_orders() {
        let (_dir, c) = catalog(Engine::Sqlite, 300);
        let Keep::Dir(dir) = _dir else { unreachable!() };
        drop(c);
        // Opened again, as the server does: the planner's statistics are fresh.
        let c = Catalog::open(&dir.path().join("catalog.sqlite")).expect("open");
        let plan = |sql: &str, values: Vec<Value>| -> String {
            let rows = c.conn().query(&format!("EXPLAIN QUERY PLAN {sql}"), &values).expect("plan");
            rows.iter().map(|r| r.get::<String>(3).expect("detail")).collect::<Vec<_>>().join("; ")
        };
        let all = EpisodeFilter::default();
        for (sort, index) in
            [(EpisodeSort::QaScore, "episodes_queue"), (EpisodeSort::Newest, "episodes_newest")]
        {
            let (sql, values) = listing_query(Dialect::Sqlite, &all, sort, None, 50);
            let p = plan(&sql, values);
            assert!(p.contains(index) && !p.contains("TEMP B-TREE"), "{sort:?}: {p}");
            let cursor = Cursor { key: 0.5, id: "ep-100".into() };
            let (sql, values) = listing_query(Dialect::Sqlite, &all, sort, Some(&cursor), 50);
            let p = plan(&sql, values);
            assert!(p.contains(index) && !p.contains("TEMP B-TREE"), "{sort:?} paged: {p}");
        }
        let p = plan(STATS_BY_CLASS_AND_STATE, Vec::new());
        assert!(p.contains("COVERING INDEX episodes_by_class_review"), "{p}");
        let p = plan(&stats_per_annotator_per_day(Dialect::Sqlite), Vec::new());
        assert!(p.contains("COVERING INDEX episodes_by_annotator"), "{p}");
        // The label summaries are not in the listing's rows.
        let columns: Vec<String> = c
            .conn()
            .query("SELECT name FROM pragma_table_info('episodes')", &[])
            .expect("columns")
            .iter()
            .map(|r| r.get(0).expect("name"))
            .collect();
        assert!(!columns.iter().any(|n| n == "label_summary"), "{columns:?}");
    }

    #[test]
    fn frame_ranges_stay_inside_the_episode() {
        for engine in ENGINES {
            frame_ranges_on(engine);
        }
    }

    fn frame_ranges_on(engine: Engine) {
        let (_dir, mut c) = catalog(engine, 1);
        let r = c.add_frame_range("ep-000", "trim", 90, 99, "hand leaves", "rev", 7).expect("db");
        assert_eq!(r.as_ref().map(|r| (r.first_frame, r.last_frame)), Ok((90, 99)));
        assert!(matches!(
            c.add_frame_range("ep-000", "trim", 90, 100, "", "rev", 7).expect("db"),
            Err(ReviewError::BadRange { frames: 100, .. })
        ));
        assert!(matches!(
            c.add_frame_range("ep-000", "issue", 5, 4, "", "rev", 7).expect("db"),
            Err(ReviewError::BadRange { .. })
        ));
        assert_eq!(c.frame_ranges("ep-000").expect("db").len(), 1);
        assert_eq!(c.episode_summary("ep-000").expect("db").expect("row").version, 2);
    }

    #[test]
    fn a_restarted_postgres_server_is_connected_again_and_nothing_is_lost() {
        let mut pg = vrgps_testkit::Postgres::start();
        let mut c = Catalog::connect(&postgres_location(&pg)).expect("connect");
        let facts = EpisodeFacts {
            episode_id: "ep-1".into(),
            rig: "rig-1".into(),
            take: 1,
            object_id: "obj".into(),
            part_class: "lid".into(),
            view_index: 0,
            annotator: "ann".into(),
            camera_serial: String::new(),
            headset_device: String::new(),
            started_host_ns: 1,
            calibration_id: String::new(),
        };
        c.begin(&facts, "episodes/rig-1/ep-1.mcap").expect("begin");
        // The server restarts during the take: the connection is gone.
        pg.stop();
        pg.resume();
        let finished = Finished {
            path: "episodes/rig-1/ep-1.mcap".into(),
            size_bytes: 10,
            sha256: "ab".into(),
            stats: EpisodeStats { frames: 3, messages: 9, first_ns: None, last_ns: None },
        };
        c.finish("ep-1", "complete", "pinch", "episodes/rig-1/ep-1.mcap", &finished, None)
            .expect("finish after the restart");
        let row = c.episode("ep-1").expect("read").expect("row");
        assert_eq!((row.state.as_str(), row.frames), ("complete", 3));
        // A transaction too (an audited decision), after another restart.
        pg.stop();
        pg.resume();
        let d = Decision {
            to: ReviewState::InReview,
            expected_version: 1,
            user: "rev",
            reason: None,
            at_ns: 2,
        };
        assert_eq!(c.decide("ep-1", &d).expect("db"), Ok(2));
        assert!(c.verify_audit(None).expect("verify").ok());
        // While the server is down, an operation fails with the reason (after the
        // reconnection window) rather than hanging.
        pg.stop();
        let err = c.episode("ep-1").expect_err("the server is down");
        assert!(err.to_string().contains("catalog"), "{err}");
    }

    #[test]
    fn a_catalog_off_loopback_needs_tls_and_tls_checks_the_servers_certificate() {
        let dir = tempfile::tempdir().expect("tempdir");
        let lab = vrgps_credentials::Lab::open(&dir.path().join("lab")).expect("lab");
        let server = lab
            .issue(&vrgps_credentials::Role::Server {
                name: "catalog".into(),
                hosts: vec!["127.0.0.1".into()],
            })
            .expect("certificate");
        let pg = vrgps_testkit::Postgres::start_tls(&server.certificate, &server.key);
        let with_ca = |ca: Option<std::path::PathBuf>, url: String| {
            Catalog::connect(&CatalogLocation::Postgres(PostgresCatalog {
                url,
                password: Some(pg.password().into()),
                connect_timeout_s: 5,
                ca,
            }))
        };
        // With the lab's CA: TLS, and the server's own view says so.
        let c = with_ca(Some(lab.ca_certificate()), pg.url()).expect("tls");
        let ssl = c
            .conn()
            .query("SELECT ssl FROM pg_stat_ssl WHERE pid = pg_backend_pid()", &[])
            .expect("query");
        assert!(ssl[0].get::<bool>(0).expect("ssl"), "the session is encrypted");
        // Another lab's CA: the server's certificate does not chain to it.
        let other = vrgps_credentials::Lab::open(&dir.path().join("other")).expect("other");
        let e = with_ca(Some(other.ca_certificate()), pg.url()).err().expect("refused");
        assert!(e.to_string().to_lowercase().contains("certificate"), "{e}");
        // Off loopback without a CA: refused before any byte is sent.
        let far = pg.url().replace("127.0.0.1", "10.255.255.1");
        let e = with_ca(None, far).err().expect("refused");
        assert!(e.to_string().contains("off loopback"), "{e}");
    }

    #[test]
    fn the_state_machine_allows_what_the_issue_says() {
        use ReviewState::*;
        assert!(New.can_become(InReview));
        assert!(New.can_become(Rejected) && InReview.can_become(Accepted));
        assert!(Accepted.can_become(InReview), "a decision can be reopened");
        assert!(!Accepted.can_become(Rejected), "not straight from one decision to another");
        assert!(!InReview.can_become(New) && !New.can_become(New));
        assert!(
            Rejected.needs_reason() && NeedsRerecord.needs_reason() && !Accepted.needs_reason()
        );
        for s in ReviewState::ALL {
            assert_eq!(ReviewState::from_name(s.name()), Some(s));
        }
    }
}
