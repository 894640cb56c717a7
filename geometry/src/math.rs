//! The one place that decides precision and type aliases.

/// Scalar type of all geometry.
pub type Real = f64;
/// A 3-vector.
pub type Vec3 = nalgebra::Vector3<Real>;
/// A 3-D point.
pub type Point3 = nalgebra::Point3<Real>;
/// A rigid transform `a_from_b`.
pub type Iso3 = nalgebra::Isometry3<Real>;
/// A unit quaternion.
pub type UnitQuat = nalgebra::UnitQuaternion<Real>;

/// A rigid transform as plain numbers: translation `[x, y, z]` and unit quaternion
/// `[qx, qy, qz, qw]`, the form of the truth files and the labels.
pub type IsoParts = ([f64; 3], [f64; 4]);

/// [`IsoParts`] to [`Iso3`] (the quaternion is normalised).
pub fn iso_from_parts((t, q): &IsoParts) -> Iso3 {
    Iso3::from_parts(
        Vec3::from(*t).into(),
        UnitQuat::from_quaternion(nalgebra::Quaternion::new(q[3], q[0], q[1], q[2])),
    )
}

/// [`Iso3`] to [`IsoParts`].
pub fn iso_to_parts(iso: &Iso3) -> IsoParts {
    let r = iso.rotation;
    (iso.translation.vector.into(), [r.i, r.j, r.k, r.w])
}

/// `[f32; 3]` (wire) to [`Vec3`].
pub fn vec3(v: [f32; 3]) -> Vec3 {
    Vec3::new(f64::from(v[0]), f64::from(v[1]), f64::from(v[2]))
}

/// [`Vec3`] to `[f32; 3]` (wire).
pub fn to_f32(v: &Vec3) -> [f32; 3] {
    [v.x as f32, v.y as f32, v.z as f32]
}
