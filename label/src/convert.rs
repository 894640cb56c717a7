//! The paper's converters to GPS (supplementary, "Transform Flow into GPS" and "Transform
//! Part Pose into GPS"), so flow-based and pose-based methods are scored by the same metrics.

use nalgebra::{Matrix2, Matrix3, SymmetricEigen, Vector2};
use serde::{Deserialize, Serialize};
use vrgps_geometry::{Point3, Vec3, iso_from_parts};

use crate::metrics::{Gps, Joint};

/// Trajectories kept (the paper keeps K = 256 of 1024 sampled points).
pub const KEEP_TRAJECTORIES: usize = 256;

fn arr(p: Point3) -> [f64; 3] {
    [p.x, p.y, p.z]
}

/// GPS from predicted point trajectories (`trajectories[j][t]`, camera frame).
///
/// The `keep` trajectories with the largest total displacement are used. Revolute: the axis
/// direction u is the eigenvector of the motion vectors' scatter with the smallest
/// eigenvalue; each trajectory votes for an axis point, the least-squares intersection of
/// the perpendicular bisectors of its steps in the plane across u (lifted to its mean height
/// along u), and q is the mean vote. Prismatic: u is the largest eigenvector, and the axis
/// goes through the mean of the trajectories' centres. q1 and q2 span the trajectories'
/// extent along the axis; p is where the most-moving trajectory starts. `None` with fewer
/// than two moving trajectories.
pub fn gps_from_flow(trajectories: &[Vec<[f64; 3]>], joint: Joint, keep: usize) -> Option<Gps> {
    let displacement = |t: &Vec<[f64; 3]>| -> f64 {
        t.windows(2).map(|w| (Vec3::from(w[1]) - Vec3::from(w[0])).norm()).sum()
    };
    let mut ranked: Vec<(f64, &Vec<[f64; 3]>)> =
        trajectories.iter().map(|t| (displacement(t), t)).filter(|(d, _)| *d > 0.0).collect();
    ranked.sort_by(|a, b| b.0.total_cmp(&a.0));
    ranked.truncate(keep.max(2));
    if ranked.len() < 2 {
        return None;
    }
    let mut scatter = Matrix3::zeros();
    for (_, t) in &ranked {
        for w in t.windows(2) {
            let d = Vec3::from(w[1]) - Vec3::from(w[0]);
            scatter += d * d.transpose();
        }
    }
    let eigen = SymmetricEigen::new(scatter);
    let order = {
        let mut idx = [0usize, 1, 2];
        idx.sort_by(|a, b| eigen.eigenvalues[*a].total_cmp(&eigen.eigenvalues[*b]));
        idx
    };
    let pick = match joint {
        Joint::Revolute => order[0],
        Joint::Prismatic => order[2],
    };
    let u: Vec3 = eigen.eigenvectors.column(pick).into_owned().normalize();
    let through = match joint {
        Joint::Revolute => {
            let e1 =
                if u.x.abs() < 0.9 { u.cross(&Vec3::x()) } else { u.cross(&Vec3::y()) }.normalize();
            let e2 = u.cross(&e1);
            let votes: Vec<Vec3> = ranked
                .iter()
                .filter_map(|(_, t)| {
                    let flat = |p: &[f64; 3]| {
                        let v = Vec3::from(*p);
                        Vector2::new(v.dot(&e1), v.dot(&e2))
                    };
                    let mut a = Matrix2::zeros();
                    let mut b = Vector2::zeros();
                    for w in t.windows(2) {
                        let (x0, x1) = (flat(&w[0]), flat(&w[1]));
                        let Some(d) = (x1 - x0).try_normalize(1e-12) else { continue };
                        let m = (x0 + x1) / 2.0;
                        let dd = d * d.transpose();
                        a += dd;
                        b += dd * m;
                    }
                    let y = a.try_inverse().filter(|_| a.determinant() > 1e-12)? * b;
                    let height =
                        t.iter().map(|p| Vec3::from(*p).dot(&u)).sum::<f64>() / t.len() as f64;
                    Some(e1 * y.x + e2 * y.y + u * height)
                })
                .collect();
            if votes.is_empty() {
                return None;
            }
            Point3::from(votes.iter().sum::<Vec3>() / votes.len() as f64)
        }
        Joint::Prismatic => {
            let centres: Vec<Vec3> = ranked
                .iter()
                .map(|(_, t)| t.iter().map(|p| Vec3::from(*p)).sum::<Vec3>() / t.len() as f64)
                .collect();
            Point3::from(centres.iter().sum::<Vec3>() / centres.len() as f64)
        }
    };
    // q1 and q2 span the moving points' extent along the axis.
    let heights =
        ranked.iter().flat_map(|(_, t)| t.iter()).map(|p| (Point3::from(*p) - through).dot(&u));
    let (lo, hi) = heights.fold((f64::MAX, f64::MIN), |(lo, hi), h| (lo.min(h), hi.max(h)));
    let (lo, hi) = if hi - lo > 1e-6 { (lo, hi) } else { (-0.05, 0.05) };
    let p = ranked[0].1[0];
    Some(Gps { q1: arr(through + u * lo), q2: arr(through + u * hi), p })
}

/// A part's bounding box: `camera_from_box` and its size (metres); box coordinates run
/// from −1 to 1 along each side.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PartBox {
    /// Centre, camera frame.
    pub centre: [f64; 3],
    /// Rotation of the box's axes in the camera frame (x, y, z, w).
    pub rotation: [f64; 4],
    /// Side lengths.
    pub size: [f64; 3],
}

/// Where a part's joint sits on its box (from the category's canonical part frame).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BoxJoint {
    /// The box axis (0, 1, 2) the joint axis runs along.
    pub axis: usize,
    /// Revolute: the hinge edge, as box coordinates of the other two axes in axis order
    /// (each −1 or 1); prismatic: `[s, 0]` with s the side (−1 or 1) of the face that
    /// leads when the part opens (a drawer's front).
    pub edge: [f64; 2],
}

/// GPS from a part's box (the paper's pose-based baselines: part segmentation and NPCS
/// map, RANSAC and Umeyama give the box). Revolute: q1 and q2 are the ends of the hinge
/// edge and p the middle of the opposite edge. Prismatic: the axis runs through the box's
/// centre along its joint axis, and p is the centre of the leading face.
pub fn gps_from_part_box(b: &PartBox, joint: Joint, at: &BoxJoint) -> Gps {
    let camera_from_box = iso_from_parts(&(b.centre, b.rotation));
    // Box coordinates (−1..1 per side) to the camera frame.
    let point = |c: [f64; 3]| {
        arr(camera_from_box
            * Point3::new(c[0] * b.size[0] / 2.0, c[1] * b.size[1] / 2.0, c[2] * b.size[2] / 2.0))
    };
    let others: Vec<usize> = (0..3).filter(|i| *i != at.axis % 3).collect();
    let axis = at.axis % 3;
    let mut c1 = [0.0; 3];
    let mut c2 = [0.0; 3];
    let mut cp = [0.0; 3];
    match joint {
        Joint::Revolute => {
            for (k, i) in others.iter().enumerate() {
                c1[*i] = at.edge[k];
                c2[*i] = at.edge[k];
                cp[*i] = -at.edge[k];
            }
            c1[axis] = -1.0;
            c2[axis] = 1.0;
        }
        Joint::Prismatic => {
            c1[axis] = -1.0;
            c2[axis] = 1.0;
            cp[axis] = at.edge[0];
        }
    }
    Gps { q1: point(c1), q2: point(c2), p: point(cp) }
}

#[cfg(test)]
mod tests {
    use vrgps_geometry::UnitQuat;

    use super::*;
    use crate::metrics::{BoundingBox, TruthSample, sample_errors};

    fn rotate_about(p: Vec3, axis_point: Vec3, u: &Vec3, angle: f64) -> [f64; 3] {
        let r = UnitQuat::from_axis_angle(&nalgebra::Unit::new_normalize(*u), angle);
        let v = axis_point + r * (p - axis_point);
        [v.x, v.y, v.z]
    }

    #[test]
    fn flow_of_a_rotating_lid_gives_its_axis() {
        let u = Vec3::new(1.0, 0.2, -0.1).normalize();
        let q = Vec3::new(0.1, -0.05, 0.6);
        let trajectories: Vec<Vec<[f64; 3]>> = (0..40)
            .map(|j| {
                let start =
                    q + Vec3::new(0.0, 0.05 + 0.005 * f64::from(j), 0.02 * f64::from(j % 7));
                (0..12).map(|t| rotate_about(start, q, &u, 0.08 * f64::from(t))).collect()
            })
            .collect();
        let gps = gps_from_flow(&trajectories, Joint::Revolute, KEEP_TRAJECTORIES).expect("gps");
        let truth = TruthSample {
            id: "a".into(),
            category: "lid".into(),
            joint: Joint::Revolute,
            gps: Gps { q1: q.into(), q2: (q + u * 0.2).into(), p: gps.p },
            bbox: BoundingBox { min: [-0.5; 3], max: [0.5; 3] },
        };
        let e = sample_errors(&truth, &gps).expect("errors");
        assert!(e.axis_direction_deg < 1e-6, "{}", e.axis_direction_deg);
        assert!(e.axis_offset < 1e-9, "{}", e.axis_offset);
    }

    #[test]
    fn flow_of_a_sliding_drawer_gives_its_direction() {
        let u = Vec3::new(0.1, 0.0, -1.0).normalize();
        let trajectories: Vec<Vec<[f64; 3]>> = (0..30)
            .map(|j| {
                let start = Vec3::new(0.01 * f64::from(j), 0.02 * f64::from(j % 5), 0.7);
                (0..10).map(|t| (start + u * (0.03 * f64::from(t))).into()).collect()
            })
            .collect();
        let gps = gps_from_flow(&trajectories, Joint::Prismatic, 256).expect("gps");
        let d = (Vec3::from(gps.q2) - Vec3::from(gps.q1)).normalize();
        assert!(d.dot(&u).abs() > 1.0 - 1e-9, "{d:?}");
        assert!(gps_from_flow(&trajectories[..1], Joint::Prismatic, 256).is_none());
    }

    #[test]
    fn a_box_gives_its_hinge_edge_and_far_edge() {
        // An axis-aligned 0.4 × 0.02 × 0.3 lid box at (0, 0, 1); hinge along x at y = +1,
        // z = −1 of the box: the back top edge.
        let b = PartBox {
            centre: [0.0, 0.0, 1.0],
            rotation: [0.0, 0.0, 0.0, 1.0],
            size: [0.4, 0.02, 0.3],
        };
        let gps = gps_from_part_box(&b, Joint::Revolute, &BoxJoint { axis: 0, edge: [1.0, -1.0] });
        assert_eq!(gps.q1, [-0.2, 0.01, 0.85]);
        assert_eq!(gps.q2, [0.2, 0.01, 0.85]);
        assert_eq!(gps.p, [0.0, -0.01, 1.15]);
        // A drawer sliding along −z (its front at z = −1 of the box).
        let d = gps_from_part_box(&b, Joint::Prismatic, &BoxJoint { axis: 2, edge: [-1.0, 0.0] });
        assert_eq!((d.q1, d.q2, d.p), ([0.0, 0.0, 0.85], [0.0, 0.0, 1.15], [0.0, 0.0, 0.85]));
    }
}
