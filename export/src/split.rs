//! Train, validation and test by object: each object's split is a pure function of the
//! seed and its id (a hash placed on [0, 1) against the shares), so an object never moves
//! to another split when other objects are added to the dataset.

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::options::SplitShares;

/// A split.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Split {
    /// Training.
    Train,
    /// Validation.
    Val,
    /// Test.
    Test,
}

impl Split {
    /// The three, in shard-name order.
    pub const ALL: [Split; 3] = [Split::Train, Split::Val, Split::Test];

    /// `train`, `val` or `test`.
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Test => "test",
        }
    }
}

/// Where `seed` puts `object_id` on [0, 1).
pub fn position(seed: u64, object_id: &str) -> f64 {
    let mut h = Sha256::new();
    h.update(b"vrgps-split\0");
    h.update(seed.to_le_bytes());
    h.update(object_id.as_bytes());
    let d = h.finalize();
    let mut top = [0u8; 8];
    top.copy_from_slice(&d[..8]);
    (u64::from_be_bytes(top) >> 11) as f64 / (1u64 << 53) as f64
}

/// The split of `object_id`: test below `test`, validation below `test + val`, else train.
pub fn split_of(seed: u64, object_id: &str, shares: SplitShares) -> Split {
    let u = position(seed, object_id);
    if u < shares.test {
        Split::Test
    } else if u < shares.test + shares.val {
        Split::Val
    } else {
        Split::Train
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splits_follow_the_shares_and_the_seed() {
        let shares = SplitShares::default();
        let objects: Vec<String> = (0..2000).map(|i| format!("door-{i:04}")).collect();
        let count = |seed: u64, s: Split| {
            objects.iter().filter(|o| split_of(seed, o, shares) == s).count() as f64 / 2000.0
        };
        assert!((count(0, Split::Train) - 0.8).abs() < 0.03);
        assert!((count(0, Split::Test) - 0.1).abs() < 0.02);
        assert!((count(0, Split::Val) - 0.1).abs() < 0.02);
        // Deterministic, and another seed is another split.
        assert_eq!(split_of(7, "lid-0001", shares), split_of(7, "lid-0001", shares));
        let moved =
            objects.iter().filter(|o| split_of(0, o, shares) != split_of(1, o, shares)).count();
        assert!(moved > 300, "{moved}");
        // All to one split.
        let all_test = SplitShares { train: 0.0, val: 0.0, test: 1.0 };
        assert!(objects.iter().all(|o| split_of(3, o, all_test) == Split::Test));
    }
}
