//! The plan of an export, from the catalog's rows alone: every episode's split and the
//! shards, each a run of whole episodes of one split. Resuming an export compares plans
//! by their fingerprint.

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::options::ExportOptions;
use crate::split::{Split, split_of};

/// An episode as the catalog describes it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SourceEpisode {
    /// Id.
    pub id: String,
    /// Object.
    pub object_id: String,
    /// Part class (the paper's name).
    pub part_class: String,
    /// Its file, relative to the data directory.
    pub file_path: String,
    /// The file's SHA-256 as catalogued.
    pub sha256: String,
    /// Frames in the file.
    pub frames: u64,
    /// Frame ranges left out (`trim` ranges; first and last index, inclusive).
    pub trims: Vec<[u64; 2]>,
    /// The take's quality flags.
    pub qa_flags: Vec<String>,
    /// The take's quality score.
    pub qa_score: Option<f64>,
    /// Annotator.
    pub annotator: String,
}

impl SourceEpisode {
    /// Whether frame `index` is trimmed out.
    pub fn trimmed(&self, index: u64) -> bool {
        self.trims.iter().any(|[a, b]| (*a..=*b).contains(&index))
    }

    /// Frames left after the trims.
    pub fn kept_frames(&self) -> u64 {
        (0..self.frames).filter(|i| !self.trimmed(*i)).count() as u64
    }
}

/// One shard: a file (or directory) of samples from whole episodes of one split.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlannedShard {
    /// `<split>-<number, 6 digits>`.
    pub name: String,
    /// Its split.
    pub split: Split,
    /// Indexes into [`Plan::episodes`].
    pub episodes: Vec<usize>,
    /// Frames of those episodes after trims (an upper bound on its samples).
    pub frames: u64,
}

/// An export's plan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    /// The episodes with their splits, ordered by split then id.
    pub episodes: Vec<(SourceEpisode, Split)>,
    /// The shards.
    pub shards: Vec<PlannedShard>,
    /// SHA-256 of everything the output depends on: the options (but the thread count)
    /// and the episodes.
    pub fingerprint: String,
}

impl Plan {
    /// The plan of exporting `episodes` with `options`.
    pub fn new(mut episodes: Vec<SourceEpisode>, options: &ExportOptions) -> Plan {
        episodes.sort_by(|a, b| a.id.cmp(&b.id));
        let mut with_split: Vec<(SourceEpisode, Split)> = episodes
            .into_iter()
            .map(|e| {
                let s = split_of(options.seed, &e.object_id, options.split);
                (e, s)
            })
            .collect();
        with_split.sort_by(|(a, sa), (b, sb)| (sa, &a.id).cmp(&(sb, &b.id)));
        let mut shards: Vec<PlannedShard> = Vec::new();
        for split in Split::ALL {
            let mut number = 0;
            let mut open: Option<PlannedShard> = None;
            for (i, (e, _)) in with_split.iter().enumerate().filter(|(_, (_, s))| *s == split) {
                let shard = open.get_or_insert_with(|| PlannedShard {
                    name: format!("{}-{number:06}", split.name()),
                    split,
                    episodes: Vec::new(),
                    frames: 0,
                });
                shard.episodes.push(i);
                shard.frames += e.kept_frames();
                if shard.frames >= options.shard_frames {
                    shards.extend(open.take());
                    number += 1;
                }
            }
            shards.extend(open);
        }
        let fingerprint = {
            let invariant = ExportOptions { threads: 0, ..options.clone() };
            let mut h = Sha256::new();
            h.update(serde_json::to_vec(&invariant).unwrap_or_default());
            h.update(serde_json::to_vec(&with_split).unwrap_or_default());
            hex(&h.finalize())
        };
        Plan { episodes: with_split, shards, fingerprint }
    }

    /// Frames of all shards after trims.
    pub fn frames(&self) -> u64 {
        self.shards.iter().map(|s| s.frames).sum()
    }
}

/// Lower-case hex.
pub(crate) fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn episode(id: &str, object: &str, frames: u64) -> SourceEpisode {
        SourceEpisode {
            id: id.into(),
            object_id: object.into(),
            part_class: "door".into(),
            file_path: format!("episodes/rig-1/{id}.mcap"),
            sha256: "00".into(),
            frames,
            trims: Vec::new(),
            qa_flags: Vec::new(),
            qa_score: Some(1.0),
            annotator: "ann".into(),
        }
    }

    #[test]
    fn shards_hold_whole_episodes_of_one_split() {
        let options = ExportOptions { shard_frames: 500, ..Default::default() };
        let episodes: Vec<SourceEpisode> = (0..40)
            .map(|i| episode(&format!("e{i:02}"), &format!("door-{:02}", i / 2), 270))
            .collect();
        let plan = Plan::new(episodes.clone(), &options);
        assert_eq!(plan.episodes.len(), 40);
        let mut seen = std::collections::BTreeSet::new();
        for s in &plan.shards {
            assert!(s.episodes.iter().all(|i| plan.episodes[*i].1 == s.split), "{s:?}");
            assert!(s.frames <= 500 + 270, "{s:?}");
            assert!(s.name.starts_with(s.split.name()));
            seen.extend(s.episodes.iter().copied());
        }
        assert_eq!(seen.len(), 40, "every episode in one shard");
        // The order of the rows does not matter; the thread count does not either.
        let mut reversed = episodes.clone();
        reversed.reverse();
        let again = Plan::new(reversed, &ExportOptions { threads: 1, ..options.clone() });
        assert_eq!(again, plan);
        // A trim, another seed or another crop is another plan.
        let mut trimmed = episodes.clone();
        trimmed[3].trims.push([10, 19]);
        assert_eq!(trimmed[3].kept_frames(), 260);
        assert_ne!(Plan::new(trimmed, &options).fingerprint, plan.fingerprint);
        let seeded = ExportOptions { seed: 9, ..options.clone() };
        assert_ne!(Plan::new(episodes.clone(), &seeded).fingerprint, plan.fingerprint);
        let cropped = ExportOptions { crop_px: 320, ..options };
        assert_ne!(Plan::new(episodes, &cropped).fingerprint, plan.fingerprint);
    }
}
