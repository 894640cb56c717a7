//! The audit log's hash chain, and the check that the catalog agrees with its log. Pure:
//! the catalog reads the rows and hands them here.
//!
//! Each row's hash is SHA-256 over the previous row's hash and the row's own fields, each
//! length-prefixed, so no edit, insertion or deletion of a row leaves the chain intact
//! after it. Sequence numbers run 1, 2, 3, … without gaps (the catalog assigns them), so a
//! deleted row is named by the number that is missing. A chain can be rebuilt by someone
//! who rewrites every hash after an edit; the head (last sequence number and hash) is
//! published (`GET /api/v1/stats`, the server's start-up log) so that a head seen before
//! can be checked to still be in the chain ([`verify`] with an expected head).
//!
//! The replay checks what the log implies about the catalog: each episode's review state,
//! version and reason, its frame-range count, and each user's role and token hash, against
//! the tables. A direct SQL edit of any of them shows as a disagreement naming the episode
//! (or user) and the last log row about it.

use std::collections::{BTreeMap, HashMap};

use serde::Serialize;
use sha2::{Digest, Sha256};
use utoipa::ToSchema;

/// The hash before the first row.
pub(crate) const GENESIS: [u8; 32] = [0; 32];

/// The fields of one audit row that its hash covers (all of them).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct AuditRow {
    /// Sequence number.
    pub seq: i64,
    /// When, host clock, ns.
    pub at_ns: i64,
    /// Who.
    pub user: String,
    /// What.
    pub action: String,
    /// Which episode.
    pub episode_id: Option<String>,
    /// The details as stored (JSON text).
    pub detail: String,
    /// The stored hash, hex (none for a row written before the chain existed and not yet
    /// sealed: the catalog seals every row when it opens).
    pub hash: Option<String>,
}

/// The hash of a row whose predecessor hashed to `prev`.
pub(crate) fn row_hash(prev: &[u8; 32], row: &AuditRow) -> [u8; 32] {
    let mut h = Sha256::new();
    h.update(b"vrgps-audit-v1");
    h.update(prev);
    h.update(row.seq.to_le_bytes());
    h.update(row.at_ns.to_le_bytes());
    for field in [Some(row.user.as_str()), Some(row.action.as_str()), row.episode_id.as_deref()] {
        match field {
            Some(s) => {
                h.update([1]);
                h.update((s.len() as u64).to_le_bytes());
                h.update(s.as_bytes());
            }
            None => h.update([0]),
        }
    }
    h.update((row.detail.len() as u64).to_le_bytes());
    h.update(row.detail.as_bytes());
    h.finalize().into()
}

/// Lower-case hex.
pub(crate) fn hex(bytes: &[u8; 32]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// The newest row of the chain.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, ToSchema)]
pub struct AuditHead {
    /// Its sequence number (0 for an empty log).
    pub seq: i64,
    /// Its hash, hex (64 zeros for an empty log).
    pub hash: String,
}

/// One thing the check found wrong.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, ToSchema)]
pub struct AuditProblem {
    /// The audit row it is about (for a missing row, its sequence number).
    pub seq: Option<i64>,
    /// The episode it is about.
    pub episode_id: Option<String>,
    /// The user it is about.
    pub user: Option<String>,
    /// What is wrong.
    pub what: String,
}

/// What [`verify`] found.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, ToSchema)]
pub struct AuditReport {
    /// Rows read.
    pub rows: u64,
    /// The chain's head as stored.
    pub head: AuditHead,
    /// Everything wrong, in log order; empty when the log and the catalog agree.
    pub problems: Vec<AuditProblem>,
}

impl AuditReport {
    /// Whether nothing is wrong.
    pub fn ok(&self) -> bool {
        self.problems.is_empty()
    }
}

/// An episode's review columns as the catalog holds them.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct EpisodeReview {
    /// Id.
    pub id: String,
    /// Review state name.
    pub state: String,
    /// Review version.
    pub version: i64,
    /// Reason of the last decision.
    pub reason: Option<String>,
    /// Frame ranges stored.
    pub frame_ranges: i64,
}

/// A user as the catalog holds them.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct UserRow {
    /// Name.
    pub name: String,
    /// Role name.
    pub role: String,
    /// The token's PHC hash string.
    pub token_hash: String,
}

/// The SHA-256 (hex) of a token's stored hash string, as `user_add` and `user_rekey` log
/// it: the log then pins the exact credential without holding it.
pub fn credential_digest(token_hash: &str) -> String {
    hex(&Sha256::digest(token_hash.as_bytes()).into())
}

/// A user as the log leaves them: the row that last changed them, and their role and
/// credential digest (none once removed).
type UserReplayed = (i64, Option<(String, Option<String>)>);

#[derive(Default)]
struct Replayed {
    state: Option<String>,
    version: i64,
    reason: Option<String>,
    ranges: i64,
    last_seq: i64,
}

/// Checks `rows` (in sequence order), the highest sequence number ever assigned
/// (`assigned`, from SQLite's `sqlite_sequence`), the episodes' review columns and the
/// users against one another; `expected` is a head seen before, which must still be in the
/// chain.
pub(crate) fn verify(
    rows: impl IntoIterator<Item = AuditRow>,
    assigned: i64,
    episodes: &[EpisodeReview],
    users: &[UserRow],
    expected: Option<&AuditHead>,
) -> AuditReport {
    let mut problems = Vec::new();
    let mut prev = GENESIS;
    let mut last_seq = 0i64;
    let mut count = 0u64;
    let mut expected_found = expected.is_none_or(|h| h.seq == 0);
    let mut replay: HashMap<String, Replayed> = HashMap::new();
    let mut user_replay: BTreeMap<String, UserReplayed> = BTreeMap::new();
    let problem =
        |seq: Option<i64>, episode: Option<&str>, user: Option<&str>, what: String| AuditProblem {
            seq,
            episode_id: episode.map(str::to_owned),
            user: user.map(str::to_owned),
            what,
        };
    for row in rows {
        count += 1;
        if row.seq != last_seq + 1 {
            if row.seq > last_seq + 1 {
                let missing = if row.seq == last_seq + 2 {
                    format!("row {} is missing (deleted)", last_seq + 1)
                } else {
                    format!("rows {} to {} are missing (deleted)", last_seq + 1, row.seq - 1)
                };
                problems.push(problem(Some(last_seq + 1), None, None, missing));
            } else {
                problems.push(problem(
                    Some(row.seq),
                    None,
                    None,
                    format!("row {} comes after row {last_seq}: out of order", row.seq),
                ));
            }
        }
        let computed = row_hash(&prev, &row);
        let computed_hex = hex(&computed);
        match &row.hash {
            Some(stored) if *stored == computed_hex => {}
            Some(stored) => {
                // Whether the row itself changed, or what came before it.
                let why = if row.seq == last_seq + 1 {
                    "its contents do not match its hash (edited or replaced)"
                } else {
                    "its hash does not follow from the row before it"
                };
                problems.push(problem(
                    Some(row.seq),
                    row.episode_id.as_deref(),
                    None,
                    format!("row {}: {why}", row.seq),
                ));
                // Carry on from the stored hash, so one edit is reported once.
                prev = parse_hex(stored).unwrap_or(computed);
                if let Some(h) = expected
                    && h.seq == row.seq
                {
                    expected_found = h.hash == *stored;
                }
                last_seq = row.seq;
                replay_row(&row, &mut replay, &mut user_replay);
                continue;
            }
            None => problems.push(problem(
                Some(row.seq),
                row.episode_id.as_deref(),
                None,
                format!("row {} has no hash (inserted around the catalog)", row.seq),
            )),
        }
        if let Some(h) = expected
            && h.seq == row.seq
        {
            expected_found = h.hash == computed_hex;
        }
        prev = computed;
        last_seq = row.seq;
        replay_row(&row, &mut replay, &mut user_replay);
    }
    if assigned > last_seq {
        let what = if assigned == last_seq + 1 {
            format!("row {assigned}, the newest, is missing (deleted)")
        } else {
            format!("rows {} to {assigned}, the newest, are missing (deleted)", last_seq + 1)
        };
        problems.push(problem(Some(last_seq + 1), None, None, what));
    }
    if let Some(h) = expected
        && !expected_found
    {
        problems.push(problem(
            Some(h.seq),
            None,
            None,
            format!(
                "the head seen before (row {}, {}) is not in the chain: the log was rewritten",
                h.seq, h.hash
            ),
        ));
    }
    for e in episodes {
        let r = replay.remove(&e.id).unwrap_or_default();
        let state = r.state.clone().unwrap_or_else(|| "new".into());
        let at = (r.last_seq > 0).then_some(r.last_seq);
        let last = match at {
            Some(s) => format!("the log (last row {s})"),
            None => "the log (no rows about it)".into(),
        };
        if e.state != state {
            problems.push(problem(
                at,
                Some(&e.id),
                None,
                format!("episode {}: review state is {} but {last} says {state}", e.id, e.state),
            ));
        }
        if e.version != 1 + r.version {
            problems.push(problem(
                at,
                Some(&e.id),
                None,
                format!(
                    "episode {}: review version is {} but {last} makes it {}",
                    e.id,
                    e.version,
                    1 + r.version
                ),
            ));
        }
        if r.state.is_some() && e.reason != r.reason {
            problems.push(problem(
                at,
                Some(&e.id),
                None,
                format!(
                    "episode {}: review reason is {:?} but {last} says {:?}",
                    e.id, e.reason, r.reason
                ),
            ));
        }
        if e.frame_ranges != r.ranges {
            problems.push(problem(
                at,
                Some(&e.id),
                None,
                format!(
                    "episode {}: {} frame ranges stored but {last} added {}",
                    e.id, e.frame_ranges, r.ranges
                ),
            ));
        }
    }
    let mut reviewed_unknown: Vec<_> = replay.into_iter().filter(|(_, r)| r.last_seq > 0).collect();
    reviewed_unknown.sort_by_key(|(_, r)| r.last_seq);
    for (id, r) in reviewed_unknown {
        problems.push(problem(
            Some(r.last_seq),
            Some(&id),
            None,
            format!("episode {id} is in the log (last row {}) but not in the catalog", r.last_seq),
        ));
    }
    for u in users {
        match user_replay.remove(&u.name) {
            None => problems.push(problem(
                None,
                None,
                Some(&u.name),
                format!("user {} is in the catalog but the log never added them", u.name),
            )),
            Some((seq, None)) => problems.push(problem(
                Some(seq),
                None,
                Some(&u.name),
                format!("user {} was removed (row {seq}) but is in the catalog", u.name),
            )),
            Some((seq, Some((role, digest)))) => {
                if u.role != role {
                    problems.push(problem(
                        Some(seq),
                        None,
                        Some(&u.name),
                        format!(
                            "user {}: role is {} but the log (row {seq}) says {role}",
                            u.name, u.role
                        ),
                    ));
                }
                if digest.is_some_and(|d| d != credential_digest(&u.token_hash)) {
                    problems.push(problem(
                        Some(seq),
                        None,
                        Some(&u.name),
                        format!(
                            "user {}: the token hash is not the one the log (row {seq}) set",
                            u.name
                        ),
                    ));
                }
            }
        }
    }
    for (name, (seq, alive)) in user_replay {
        if alive.is_some() {
            problems.push(problem(
                Some(seq),
                None,
                Some(&name),
                format!("user {name} is in the log (row {seq}) but not in the catalog"),
            ));
        }
    }
    problems.sort_by_key(|p| p.seq.unwrap_or(i64::MAX));
    AuditReport { rows: count, head: AuditHead { seq: last_seq, hash: hex(&prev) }, problems }
}

fn replay_row(
    row: &AuditRow,
    episodes: &mut HashMap<String, Replayed>,
    users: &mut BTreeMap<String, UserReplayed>,
) {
    let detail: serde_json::Value = serde_json::from_str(&row.detail).unwrap_or_default();
    let text = |k: &str| detail.get(k).and_then(|v| v.as_str()).map(str::to_owned);
    match (row.action.as_str(), &row.episode_id) {
        ("review", Some(id)) => {
            let r = episodes.entry(id.clone()).or_default();
            let to = text("to");
            let reason = text("reason");
            // An `in_review` without a reason keeps the last decision's reason.
            if !(to.as_deref() == Some("in_review") && reason.is_none()) {
                r.reason = reason;
            }
            r.state = to;
            r.version += 1;
            r.last_seq = row.seq;
        }
        ("frame_range", Some(id)) => {
            let r = episodes.entry(id.clone()).or_default();
            r.version += 1;
            r.ranges += 1;
            r.last_seq = row.seq;
        }
        ("user_add" | "user_rekey", _) => {
            if let (Some(name), Some(role)) = (text("name"), text("role")) {
                users.insert(name, (row.seq, Some((role, text("credential_sha256")))));
            }
        }
        ("user_remove", _) => {
            if let Some(name) = text("name") {
                users.insert(name, (row.seq, None));
            }
        }
        _ => {}
    }
}

pub(crate) fn parse_hex(s: &str) -> Option<[u8; 32]> {
    if s.len() != 64 {
        return None;
    }
    let mut out = [0u8; 32];
    for (i, b) in out.iter_mut().enumerate() {
        *b = u8::from_str_radix(s.get(2 * i..2 * i + 2)?, 16).ok()?;
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chain(n: i64) -> Vec<AuditRow> {
        let mut prev = GENESIS;
        (1..=n)
            .map(|seq| {
                let mut row = AuditRow {
                    seq,
                    at_ns: seq * 10,
                    user: "rev".into(),
                    action: "review".into(),
                    episode_id: Some("ep".into()),
                    detail: format!(
                        r#"{{"from":"x","to":"{}","reason":null}}"#,
                        if seq % 2 == 1 { "in_review" } else { "accepted" }
                    ),
                    hash: None,
                };
                prev = row_hash(&prev, &row);
                row.hash = Some(hex(&prev));
                row
            })
            .collect()
    }

    fn episode(state: &str, version: i64) -> EpisodeReview {
        EpisodeReview {
            id: "ep".into(),
            state: state.into(),
            version,
            reason: None,
            frame_ranges: 0,
        }
    }

    #[test]
    fn an_intact_chain_and_a_matching_catalog_pass() {
        let rows = chain(4);
        let r = verify(rows, 4, &[episode("accepted", 5)], &[], None);
        assert!(r.ok(), "{r:?}");
        assert_eq!(r.head.seq, 4);
    }

    #[test]
    fn each_kind_of_tampering_names_its_row() {
        let mut rows = chain(5);
        rows[2].user = "mallory".into();
        let r = verify(rows, 5, &[episode("in_review", 6)], &[], None);
        assert_eq!(r.problems.iter().map(|p| p.seq).collect::<Vec<_>>(), [Some(3)], "{r:?}");

        let mut rows = chain(5);
        rows.remove(1);
        let r = verify(rows, 5, &[episode("in_review", 5)], &[], None);
        assert!(r.problems.iter().any(|p| p.seq == Some(2) && p.what.contains("missing")), "{r:?}");

        let rows = chain(5);
        let r = verify(rows[..4].to_vec(), 5, &[episode("accepted", 5)], &[], None);
        assert!(r.problems.iter().any(|p| p.what.contains("row 5, the newest")), "{r:?}");

        let r = verify(chain(4), 4, &[episode("rejected", 5)], &[], None);
        assert!(
            r.problems.iter().any(|p| p.episode_id.as_deref() == Some("ep")
                && p.seq == Some(4)
                && p.what.contains("review state is rejected")),
            "{r:?}"
        );

        let head = AuditHead { seq: 2, hash: hex(&[7; 32]) };
        let r = verify(chain(4), 4, &[episode("accepted", 5)], &[], Some(&head));
        assert!(r.problems.iter().any(|p| p.what.contains("rewritten")), "{r:?}");
    }
}
