//! What an export takes: which episodes, how samples are made, how they are split and
//! stored. Every field is written into the manifest.

use serde::{Deserialize, Serialize};
use vrgps_storage::EpisodeFilter;

use crate::ExportError;

/// How samples are stored.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Format {
    /// WebDataset: one tar file per shard, `<key>.<field>` members.
    #[default]
    Webdataset,
    /// The same files, one directory per shard.
    Folder,
}

/// Shares of objects per split (each object goes wholly to one split).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SplitShares {
    /// Training.
    pub train: f64,
    /// Validation.
    pub val: f64,
    /// Test.
    pub test: f64,
}

impl Default for SplitShares {
    fn default() -> SplitShares {
        SplitShares { train: 0.8, val: 0.1, test: 0.1 }
    }
}

/// Everything an export is made from, beside the catalog.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExportOptions {
    /// Storage format.
    pub format: Format,
    /// Which episodes (the review API's filters; `review` defaults to `accepted`).
    pub filter: EpisodeFilter,
    /// Seed of the split and the point sampling.
    pub seed: u64,
    /// Split shares.
    pub split: SplitShares,
    /// Side of the square colour, depth and mask crops, pixels.
    pub crop_px: u32,
    /// Points per sample.
    pub points: usize,
    /// Samples per shard, about: shards end at episode boundaries once they hold this many
    /// frames (500 frames at 640 px are about 800 MB, in WebDataset's usual range).
    pub shard_frames: u64,
    /// Worker threads that make samples (the reader and writer threads come on top).
    pub threads: usize,
    /// Also export frames without a trustworthy p (the part not tracked, no grasp in the
    /// take), with `gps.p` and `gps.m` null and the reason in `p_missing`. Off: they are
    /// left out and counted per reason.
    #[serde(default)]
    pub keep_without_p: bool,
}

impl Default for ExportOptions {
    fn default() -> ExportOptions {
        ExportOptions {
            format: Format::Webdataset,
            filter: EpisodeFilter { review: Some("accepted".into()), ..Default::default() },
            seed: 0,
            split: SplitShares::default(),
            crop_px: 640,
            points: 24_576,
            shard_frames: 500,
            threads: 2,
            keep_without_p: false,
        }
    }
}

impl ExportOptions {
    /// Refuses options no export can be made with.
    pub fn check(&self) -> Result<(), ExportError> {
        let s = self.split;
        let shares = [s.train, s.val, s.test];
        if shares.iter().any(|v| !v.is_finite() || *v < 0.0)
            || (shares.iter().sum::<f64>() - 1.0).abs() > 1e-6
        {
            return Err(ExportError::Options(format!(
                "split shares {}, {}, {} must be ≥ 0 and add up to 1",
                s.train, s.val, s.test
            )));
        }
        if !(16..=4096).contains(&self.crop_px) {
            return Err(ExportError::Options(format!(
                "crop {} px is not in 16–4096",
                self.crop_px
            )));
        }
        if !(1..=1 << 20).contains(&self.points) {
            return Err(ExportError::Options(format!(
                "{} points is not in 1–1048576",
                self.points
            )));
        }
        if self.shard_frames == 0 || self.threads == 0 {
            return Err(ExportError::Options("shard size and threads must be at least 1".into()));
        }
        Ok(())
    }
}
