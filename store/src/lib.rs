//! The episode store: a lab's S3-compatible object store, where each rig server uploads
//! its finished, labelled episodes in the background and from which the hub's review and
//! exports read with ranged reads.
//!
//! - `plan.rs`: the sans-IO part (an object's parts, what a resumed upload still needs,
//!   the retry schedule);
//! - `store.rs`: the S3 client (`object_store`), the start-up check, an upload's steps
//!   and the read-back that verifies it;
//! - `remote.rs`: an object as `vrgps-storage`'s `ReadAt` (ranged GETs), for previews and
//!   exports through the MCAP index;
//! - `uploader.rs`: the background uploader (a tokio task; the catalog off the async
//!   threads), which records each step in the catalog so a restart resumes it.

mod error;
pub mod plan;
mod remote;
mod store;
mod uploader;

pub use error::StoreError;
pub use remote::RemoteEpisode;
pub use store::{EpisodeStore, StoreSettings};
pub use uploader::{UploadObserver, Uploader};
