//! A kinematic hand: the 26 OpenXR joints from a wrist pose, a finger curl and a pinch, and
//! the capsules that render it.
//!
//! Wrist frame: origin at the wrist, +z along the hand towards the fingers, +y out of the
//! palm; the thumb is on the −x side of a right hand and the +x side of a left hand.

use vrgps_geometry::{Iso3, Point3, UnitQuat, Vec3};
use vrgps_protocol::{Handedness, INDEX_TIP, JOINT_COUNT, THUMB_TIP};

use crate::scene::{Label, Material, Primitive, Shape};

/// A hand's configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandPose {
    /// Which hand.
    pub side: Handedness,
    /// `world_from_wrist`.
    pub world_from_wrist: Iso3,
    /// Finger curl, 0 open to 1 fist (middle, ring, little).
    pub curl: f64,
    /// Thumb–index pinch, 0 apart to 1 touching.
    pub pinch: f64,
}

/// One joint in the world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointPose {
    /// Position, metres.
    pub position: Point3,
    /// Orientation (+z along the bone, +y out of the palm).
    pub rotation: UnitQuat,
    /// Radius, metres.
    pub radius: f64,
}

/// Finger geometry: lateral offset of the knuckle (towards the little finger, metres) and
/// the proximal, intermediate and distal bone lengths.
const FINGERS: [(f64, [f64; 3]); 4] = [
    (-0.024, [0.040, 0.024, 0.020]),
    (-0.005, [0.045, 0.027, 0.021]),
    (0.013, [0.042, 0.026, 0.020]),
    (0.029, [0.033, 0.019, 0.018]),
];
const KNUCKLE_Z: f64 = 0.085;
const RADII: [f64; 5] = [0.012, 0.010, 0.009, 0.008, 0.007];
/// Gap between thumb and index tips at a full pinch, metres (skin, not bone, touches).
pub const PINCH_GAP_M: f64 = 0.012;

fn flex(theta: f64) -> Vec3 {
    Vec3::new(0.0, theta.sin(), theta.cos())
}

fn along(dir: &Vec3, palm: &Vec3) -> UnitQuat {
    let z = dir.try_normalize(1e-9).unwrap_or_else(Vec3::z);
    let x = palm.cross(&z).try_normalize(1e-9).unwrap_or_else(Vec3::x);
    let y = z.cross(&x);
    UnitQuat::from_rotation_matrix(&nalgebra::Rotation3::from_basis_unchecked(&[x, y, z]))
}

impl HandPose {
    /// The 26 joints in OpenXR order, wrist frame.
    pub fn joints_local(&self) -> [JointPose; JOINT_COUNT] {
        let side = if self.side == Handedness::Right { 1.0 } else { -1.0 };
        let palm = Vec3::y();
        let mut joints = [JointPose {
            position: Point3::origin(),
            rotation: UnitQuat::identity(),
            radius: 0.01,
        }; JOINT_COUNT];
        joints[0] = JointPose {
            position: Point3::new(0.0, 0.0, 0.045),
            rotation: UnitQuat::identity(),
            radius: 0.025,
        };
        joints[1] =
            JointPose { position: Point3::origin(), rotation: UnitQuat::identity(), radius: 0.02 };
        // Fingers: index (6..=10) bends with the pinch; the others with the curl.
        for (f, (offset, lengths)) in FINGERS.iter().enumerate() {
            let x = side * offset;
            let bend = if f == 0 { (0.55 * self.pinch).max(self.curl * 0.8) } else { self.curl };
            let base = 6 + 5 * f;
            let angles = [bend * 1.1, bend * 1.3, bend * 0.9];
            let mut p = Point3::new(x, 0.0, KNUCKLE_Z);
            joints[base] = JointPose {
                position: Point3::new(x * 0.6, 0.0, 0.012),
                rotation: UnitQuat::identity(),
                radius: RADII[0],
            };
            joints[base + 1] = JointPose {
                position: p,
                rotation: along(&flex(angles[0]), &palm),
                radius: RADII[1],
            };
            let mut theta = 0.0;
            for (k, len) in lengths.iter().enumerate() {
                theta += angles[k];
                let dir = flex(theta);
                p += dir * *len;
                joints[base + 2 + k] =
                    JointPose { position: p, rotation: along(&dir, &palm), radius: RADII[2 + k] };
            }
        }
        // Thumb (2..=5): open it points forward and out; pinching brings its tip to the
        // index tip, less the skin gap.
        let metacarpal = Point3::new(-side * 0.02, 0.012, 0.025);
        let open_dir = Vec3::new(-side * 0.65, 0.35, 0.68).normalize();
        let lengths = [0.042, 0.032, 0.027];
        let open_tip = metacarpal + open_dir * lengths.iter().sum::<f64>();
        let index_tip = joints[INDEX_TIP].position;
        let toward = (metacarpal - index_tip).try_normalize(1e-9).unwrap_or_else(Vec3::x);
        let pinch_tip = index_tip + toward * PINCH_GAP_M;
        let tip = open_tip + (pinch_tip - open_tip) * self.pinch;
        let chord = tip - metacarpal;
        // The knuckles sit off the chord towards the palm's outside, like a bent thumb.
        let bow = palm.cross(&chord).try_normalize(1e-9).unwrap_or_else(Vec3::x) * (-side * 0.012);
        let proximal = metacarpal + chord * (lengths[0] / lengths.iter().sum::<f64>()) + bow;
        let distal = metacarpal
            + chord * ((lengths[0] + lengths[1]) / lengths.iter().sum::<f64>())
            + bow * 0.6;
        joints[2] = JointPose {
            position: metacarpal,
            rotation: along(&(proximal - metacarpal), &palm),
            radius: 0.014,
        };
        joints[3] = JointPose {
            position: proximal,
            rotation: along(&(distal - proximal), &palm),
            radius: 0.011,
        };
        joints[4] =
            JointPose { position: distal, rotation: along(&(tip - distal), &palm), radius: 0.009 };
        joints[THUMB_TIP] =
            JointPose { position: tip, rotation: along(&(tip - distal), &palm), radius: 0.008 };
        joints
    }

    /// The 26 joints in OpenXR order, world frame.
    pub fn joints(&self) -> [JointPose; JOINT_COUNT] {
        self.joints_local().map(|j| JointPose {
            position: self.world_from_wrist * j.position,
            rotation: self.world_from_wrist.rotation * j.rotation,
            radius: j.radius,
        })
    }

    /// Midpoint of thumb and index tips, wrist frame: the part point when grasping.
    pub fn pinch_point_local(&self) -> Point3 {
        let j = self.joints_local();
        Point3::from((j[THUMB_TIP].position.coords + j[INDEX_TIP].position.coords) / 2.0)
    }

    /// Thumb-tip to index-tip distance, metres.
    pub fn tip_distance(&self) -> f64 {
        let j = self.joints_local();
        (j[THUMB_TIP].position - j[INDEX_TIP].position).norm()
    }

    /// The capsules that render the hand.
    pub fn primitives(&self, skin: Material) -> Vec<Primitive> {
        let label = if self.side == Handedness::Left { Label::LeftHand } else { Label::RightHand };
        let j = self.joints();
        let bone = |a: usize, b: usize, r: f64| Primitive {
            world_from_shape: Iso3::identity(),
            shape: Shape::Capsule { a: j[a].position.coords, b: j[b].position.coords, radius: r },
            material: skin,
            label,
        };
        let mut out = vec![
            bone(1, 0, 0.022),
            bone(1, 6, 0.016),
            bone(1, 21, 0.016),
            bone(7, 22, 0.013),
            bone(0, 12, 0.02),
        ];
        for f in 0..4 {
            let base = 6 + 5 * f;
            out.push(bone(base, base + 1, 0.012));
            for k in 1..4 {
                out.push(bone(base + k, base + k + 1, RADII[k + 1]));
            }
        }
        out.extend([bone(1, 2, 0.016), bone(2, 3, 0.012), bone(3, 4, 0.01), bone(4, 5, 0.008)]);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hand(side: Handedness, pinch: f64) -> HandPose {
        HandPose { side, world_from_wrist: Iso3::translation(0.1, -1.0, 0.3), curl: 0.3, pinch }
    }

    #[test]
    fn a_pinch_brings_the_tips_together_and_opening_parts_them() {
        for side in [Handedness::Left, Handedness::Right] {
            assert!((hand(side, 1.0).tip_distance() - PINCH_GAP_M).abs() < 1e-9);
            assert!(hand(side, 0.0).tip_distance() > 0.06, "{side:?}: open hand");
        }
    }

    #[test]
    fn the_thumb_is_on_the_inner_side_and_bones_keep_their_lengths() {
        let right = hand(Handedness::Right, 0.0).joints_local();
        let left = hand(Handedness::Left, 0.0).joints_local();
        assert!(right[THUMB_TIP].position.x < 0.0 && left[THUMB_TIP].position.x > 0.0);
        for curl in [0.0, 0.5, 1.0] {
            let j = HandPose { curl, ..hand(Handedness::Right, 0.0) }.joints_local();
            let len = (j[9].position - j[8].position).norm();
            assert!((len - FINGERS[0].1[1]).abs() < 1e-9, "index intermediate bone at curl {curl}");
        }
        for j in hand(Handedness::Right, 0.4).joints() {
            assert!((j.rotation.norm() - 1.0).abs() < 1e-9);
        }
    }
}
