//! Conversion between Unity's left-handed y-up frames and vrgps's right-handed frames.
//!
//! The conversion is the reflection `F = diag(1, −1, 1)` (determinant −1). A Unity point
//! maps to `F p`; a Unity rotation `R` maps to `F R F`, which for a quaternion
//! `[x, y, z, w]` is `[−x, y, −z, w]`. Done once, at the boundary, for positions and
//! rotations alike.

use crate::math::{Iso3, UnitQuat, Vec3};

/// A Unity position (metres) in the right-handed frame.
pub fn position_from_unity(p: [f32; 3]) -> Vec3 {
    Vec3::new(f64::from(p[0]), -f64::from(p[1]), f64::from(p[2]))
}

/// A right-handed position as Unity would report it.
pub fn position_to_unity(p: &Vec3) -> [f32; 3] {
    [p.x as f32, -p.y as f32, p.z as f32]
}

/// A Unity quaternion `[x, y, z, w]` as the rotation it is in the right-handed frame.
///
/// Returns `None` for a quaternion of (near) zero length; the codec already refuses
/// non-unit quaternions where they must be unit, so this only happens for joints flagged
/// as having no valid orientation.
pub fn rotation_from_unity(q: [f32; 4]) -> Option<UnitQuat> {
    let q = nalgebra::Quaternion::new(
        f64::from(q[3]),
        -f64::from(q[0]),
        f64::from(q[1]),
        -f64::from(q[2]),
    );
    let norm = q.norm();
    (norm > 1e-6).then(|| UnitQuat::new_unchecked(q / norm))
}

/// A right-handed rotation as a Unity quaternion `[x, y, z, w]`.
pub fn rotation_to_unity(q: &UnitQuat) -> [f32; 4] {
    [-q.i as f32, q.j as f32, -q.k as f32, q.w as f32]
}

/// A Unity pose (`unity_world_from_unity_local`) as the right-handed `world_from_local`.
pub fn pose_from_unity(position: [f32; 3], rotation: [f32; 4]) -> Option<Iso3> {
    let rotation = rotation_from_unity(rotation)?;
    Some(Iso3::from_parts(position_from_unity(position).into(), rotation))
}

/// A right-handed `world_from_local` as a Unity position and rotation.
pub fn pose_to_unity(pose: &Iso3) -> ([f32; 3], [f32; 4]) {
    (position_to_unity(&pose.translation.vector), rotation_to_unity(&pose.rotation))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix3;

    fn flip() -> Matrix3<f64> {
        Matrix3::from_diagonal(&Vec3::new(1.0, -1.0, 1.0))
    }

    /// Unity's own formula for the matrix of a quaternion (the same algebra in either
    /// handedness), applied to the raw components.
    fn unity_matrix(q: [f64; 4]) -> Matrix3<f64> {
        let [x, y, z, w] = q;
        Matrix3::new(
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - z * w),
            2.0 * (x * z + y * w),
            2.0 * (x * y + z * w),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - x * w),
            2.0 * (x * z - y * w),
            2.0 * (y * z + x * w),
            1.0 - 2.0 * (x * x + y * y),
        )
    }

    #[test]
    fn a_known_rotation_converts_as_the_reflection_says() {
        // Unity: 90° about +y (yaw): Unity's forward +z turns to +x (to the right).
        let s = std::f64::consts::FRAC_1_SQRT_2;
        let q = [0.0, s, 0.0, s];
        let unity = unity_matrix(q);
        let fwd = unity * Vec3::z();
        assert!((fwd - Vec3::x()).norm() < 1e-12, "Unity yaw right: {fwd}");
        let r = rotation_from_unity([0.0, s as f32, 0.0, s as f32]).expect("unit");
        let expected = flip() * unity * flip();
        assert!((r.to_rotation_matrix().matrix() - expected).norm() < 1e-6);
        // In the right-handed y-down frame forward still turns to the right.
        assert!((r * Vec3::z() - Vec3::x()).norm() < 1e-6);
        assert!((r.to_rotation_matrix().matrix().determinant() - 1.0).abs() < 1e-9);
    }

    #[test]
    fn every_rotation_matches_the_matrix_conjugation() {
        for q in [
            [0.1, 0.2, 0.3, 0.9],
            [0.5, -0.5, 0.5, 0.5],
            [0.0, 0.0, 1.0, 0.0],
            [-0.3, 0.7, 0.1, 0.64],
        ] {
            let n: f64 = q.iter().map(|c| c * c).sum::<f64>().sqrt();
            let q = q.map(|c| c / n);
            let r = rotation_from_unity(q.map(|c| c as f32)).expect("unit");
            let expected = flip() * unity_matrix(q) * flip();
            assert!((r.to_rotation_matrix().matrix() - expected).norm() < 1e-6, "{q:?}");
            let back = rotation_to_unity(&r);
            let dot: f64 = back.iter().zip(q).map(|(a, b)| f64::from(*a) * b).sum();
            assert!(dot.abs() > 1.0 - 1e-6, "round trip {q:?} -> {back:?}");
        }
    }

    #[test]
    fn poses_map_points_consistently() {
        let s = std::f64::consts::FRAC_1_SQRT_2;
        let (position, rotation) = ([0.5f32, 1.6, -0.25], [0.0f32, s as f32, 0.0, s as f32]);
        let world_from_head = pose_from_unity(position, rotation).expect("pose");
        // A point 1 m in front of the head, in Unity: position + R * (0, 0, 1).
        let unity_point = Vec3::new(0.5, 1.6, -0.25) + unity_matrix([0.0, s, 0.0, s]) * Vec3::z();
        let rh = world_from_head * nalgebra::Point3::new(0.0, 0.0, 1.0);
        let expected =
            position_from_unity([unity_point.x as f32, unity_point.y as f32, unity_point.z as f32]);
        assert!((rh.coords - expected).norm() < 1e-6);
        let (p2, q2) = pose_to_unity(&world_from_head);
        assert_eq!(p2, position);
        assert!((q2[1] - rotation[1]).abs() < 1e-6 && (q2[3] - rotation[3]).abs() < 1e-6);
        assert!(rotation_from_unity([0.0; 4]).is_none());
    }
}
