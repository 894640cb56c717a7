//! Accepted takes into a training dataset (`vrgps export`, `docs/dataset.md`).
//!
//! Per frame, one sample: the colour, depth and mask cropped square around the object and
//! resized (640 px by default, as in the paper), the object's points sampled to a fixed
//! count (24,576), and the GPS labels in the camera frame and in the unit-cube
//! normalisation. Samples go into WebDataset tar shards or a folder of PNG, NPY and JSON
//! files, split train/val/test by object, with a `manifest.json`. The same catalog and
//! options give the same bytes; an interrupted export resumes where it stopped.
//!
//! `plan`, `split`, `sample` and `files` are sans-IO but for the shard writer; `run` is the
//! edge that reads the catalog and the episode files and runs the threads.

mod error;
pub mod files;
pub mod options;
pub mod plan;
pub mod png;
#[cfg(feature = "rerun")]
pub mod rerun_export;
mod run;
pub mod sample;
pub mod split;

pub use error::ExportError;
pub use files::ShardRecord;
pub use options::{ExportOptions, Format, SplitShares};
pub use plan::{Plan, PlannedShard, SourceEpisode};
pub use run::{
    Destination, EpisodeFiles, ExportReport, LocalFiles, Manifest, ManifestEpisode, Progress,
    Share, ShareReport, SplitCounts, clean_partial, export, export_share, export_share_to,
    source_episodes,
};
pub use sample::{Sample, Skip};
pub use split::Split;
