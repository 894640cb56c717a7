//! A simulated rig with ground truth: parametric articulated objects of the paper's six part
//! classes, a RealSense D435 (colour, aligned depth with Intel's noise model), and the
//! ground truth every accuracy test compares against.
//!
//! Sans-IO: scenes, rendering and truth are pure functions of a seed and a time; the
//! publishing edge lives elsewhere.

pub mod annotator;
pub mod calibration;
pub mod hands;
pub mod objects;
pub mod render;
pub mod rig;
pub mod rng;
pub mod scene;
pub mod session;
pub mod tracker;

use vrgps_geometry::CameraModel;
use vrgps_protocol::DistortionModel;

pub use objects::{Articulated, GpsWorld, JointKind, surroundings};
pub use render::{DepthNoise, RenderedFrame, Renderer};
pub use scene::{Label, Material, Primitive, Scene, Shape};

/// A D435-like colour camera at `width` × `height` (intrinsics of a typical unit at
/// 848×480, scaled; small Brown–Conrady coefficients as librealsense reports them).
pub fn d435_colour(width: u32, height: u32) -> CameraModel {
    let s = f64::from(width) / 848.0;
    CameraModel {
        width,
        height,
        fx: 610.0 * s,
        fy: 610.0 * s,
        cx: 424.5 * s - 0.5,
        cy: 241.3 * s - 0.5,
        model: DistortionModel::BrownConrady,
        coeffs: [0.02, -0.05, 0.0005, -0.0003, 0.01],
    }
}

/// `world_from_camera` for a camera at `eye` looking at `target`, image "up" towards the
/// world's up (−y). `None` if the view direction is (near) vertical or `eye == target`.
pub fn camera_looking_at(
    eye: &vrgps_geometry::Point3,
    target: &vrgps_geometry::Point3,
) -> Option<vrgps_geometry::Iso3> {
    use vrgps_geometry::{Iso3, UnitQuat, Vec3};
    let z = (target - eye).try_normalize(1e-9)?;
    // Camera +y (image down) is the world's +y projected off the view direction.
    let down = Vec3::y();
    let x = down.cross(&z).try_normalize(1e-6)?;
    let y = z.cross(&x);
    let rotation = nalgebra::Rotation3::from_basis_unchecked(&[x, y, z]);
    Some(Iso3::from_parts(eye.coords.into(), UnitQuat::from_rotation_matrix(&rotation)))
}

/// One class's object at joint state `q` on the table, with its surroundings, and a camera
/// pose that frames it: the scene of the README picture, the render benchmark and the
/// profiling example.
pub fn framed_scene(
    class: vrgps_protocol::PartClass,
    seed: u64,
    q: f64,
) -> Option<(Scene, vrgps_geometry::Iso3)> {
    let object = Articulated::generate(class, seed);
    let mut scene = surroundings(seed);
    scene.primitives.extend(object.primitives(q));
    let (eye, target) = object.framing_view(0.17, 0.45);
    Some((scene, camera_looking_at(&eye, &target)?))
}

/// [`framed_scene`] in the hard world: the object reshaped and hardened, with the box
/// touching it and its twin beside it (no hands), for benchmarks.
pub fn framed_hard_scene(
    class: vrgps_protocol::PartClass,
    seed: u64,
    q: f64,
) -> Option<(Scene, vrgps_geometry::Iso3)> {
    let mut object = Articulated::generate(class, seed);
    object.reshape();
    object.harden(seed);
    let mut scene = surroundings(seed);
    scene.primitives.extend(object.primitives(q));
    scene.primitives.extend(object.neighbours(seed, true));
    let (eye, target) = object.framing_view(0.17, 0.45);
    Some((scene, camera_looking_at(&eye, &target)?))
}
