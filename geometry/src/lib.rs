//! Frames, rigid transforms and the camera model. Pure functions of their inputs: no IO, no
//! clocks, no threads.
//!
//! Frames used across vrgps:
//! - **Unity world / Unity head**: left-handed, +x right, +y up, +z forward (as the headset
//!   reports them, and as the wire protocol carries them).
//! - **world**, **headset**: the same axes with y flipped (+x right, +y down, +z forward),
//!   right-handed. The headset frame then has the camera convention, so
//!   `camera_from_headset` is a small rotation plus the bracket offset.
//! - **camera**: the RealSense colour sensor, +x right, +y down, +z forward, metres.
//!
//! Transforms are named `a_from_b`: `p_in_a = a_from_b * p_in_b`.

pub mod camera;
pub mod math;
pub mod shape;
pub mod unity;

pub use camera::{CameraModel, GeometryError, RayTable};
pub use math::{Iso3, IsoParts, Point3, Real, UnitQuat, Vec3, iso_from_parts, iso_to_parts};
pub use shape::Capsule;
