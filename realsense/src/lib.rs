//! Reads librealsense recordings (`.db3`, as librealsense 2.59 and RealSense Viewer write
//! them: rosbag2's SQLite storage with CDR messages) into the protocol's `CameraInfo` and
//! `RgbdFrame`, by the same timing and pairing rules as the camera node.
//!
//! Sans-IO core ([`recording`], [`timing`]) with one thin edge ([`Recording`], SQLite).

mod cdr;
mod db3;
mod error;
pub mod recording;
pub mod timing;

pub use db3::Recording;
pub use error::RealsenseError;
