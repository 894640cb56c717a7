//! What the labels know about each frame that a segmenter can use, and what segmentation
//! gives back to the labels.
//!
//! Segmentation needs, per camera frame and in the camera frame: the axis points and the
//! part point as seeds, both hands as capsules (to cut them out), the direction of gravity
//! (to find the supporting surface) and, for prismatic parts, the direction of motion. It
//! returns the moving part's centre (a prismatic axis is moved through it) and the object's
//! bounding box (which gives the labels' normalised form).

use std::collections::HashMap;

use serde::Serialize;
use vrgps_geometry::unity::position_from_unity;
use vrgps_geometry::{Capsule, Point3, Vec3, iso_from_parts};
use vrgps_protocol::{Hand, JOINT_COUNT};

use crate::align::{Around, Interpolate, Limits, Track};
use crate::gps::{Labeller, TakeLabels};
use crate::metrics::BoundingBox;

/// The bones of the OpenXR hand (joint index pairs): palm and wrist to every metacarpal
/// and proximal joint, across the knuckles, and along each finger and the thumb.
pub const HAND_BONES: [(usize, usize); 31] = [
    (1, 0),
    (1, 2),
    (1, 6),
    (1, 11),
    (1, 16),
    (1, 21),
    (0, 7),
    (0, 12),
    (0, 17),
    (0, 22),
    (7, 12),
    (12, 17),
    (17, 22),
    (2, 3),
    (3, 4),
    (4, 5),
    (6, 7),
    (7, 8),
    (8, 9),
    (9, 10),
    (11, 12),
    (12, 13),
    (13, 14),
    (14, 15),
    (16, 17),
    (17, 18),
    (18, 19),
    (19, 20),
    (21, 22),
    (22, 23),
    (23, 24),
];

/// How long a hold must have lasted, and will last, for p to be on the part, nanoseconds.
pub const SETTLED_HOLD_NS: i64 = 200_000_000;

/// What is known about one frame before segmenting it, camera frame, metres.
#[derive(Debug, Clone, PartialEq)]
pub struct FramePrior {
    /// The camera's colour frame number.
    pub frame_number: u64,
    /// Points on the object: q1 and q2 as placed (not moved through a part centre) and p,
    /// those that are known.
    pub seeds: Vec<Point3>,
    /// The part point, when known.
    pub p: Option<Point3>,
    /// A point on the moving part: p while the interacting hand holds it
    /// ([`crate::qa::holds`]) and has for [`SETTLED_HOLD_NS`] either side, then where it was
    /// held last so (a part stays where it is let go); before the first such hold, where
    /// that hold found it (a part does not move before it is touched); none in a take
    /// without one. A hand closing on the part or letting go already pinches while its
    /// fingers are still centimetres off it.
    pub part_point: Option<Point3>,
    /// Lids ([`crate::gps::is_lid`]): where the first settled hold found the
    /// part, at rest over its body, before it opened. The body lies between the hinge and
    /// this point.
    pub lid_rest: Option<Point3>,
    /// Each tracked hand's bones (`HAND_BONES`, the joints' own radii), one list per hand.
    pub hands: Vec<Vec<Capsule>>,
    /// Against gravity (the headset world's up), unit.
    pub up: Option<Vec3>,
    /// Prismatic parts: the direction of motion (q1 → q2), unit.
    pub motion_dir: Option<Vec3>,
}

/// What segmentation found in one frame, camera frame, metres.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FrameSegment {
    /// The camera's colour frame number.
    pub frame_number: u64,
    /// The centre of the moving part (prismatic parts), when found.
    pub part_centre: Option<[f64; 3]>,
    /// The object's bounding box, when found.
    pub object_box: Option<BoundingBox>,
    /// Confidence of the mask, 0–1.
    pub confidence: f32,
}

/// Where a prismatic axis passes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum AxisCentre {
    /// Through the moving part's centre from the object mask.
    Mask,
    /// Through the centroid of the depth points near p (no mask for this frame).
    DepthNearPart,
    /// As placed (neither was available).
    Placed,
}

/// A hand's joints and radii, for interpolation.
#[derive(Debug, Clone)]
struct Joints(Vec<Point3>, Vec<f64>);

impl Interpolate for Joints {
    fn interpolate(around: &Around<'_, Self>) -> Self {
        let n = around.values[1].0.len();
        if around.values.iter().any(|v| v.0.len() != n) {
            return around.values[1].clone();
        }
        let joints = (0..n)
            .map(|j| {
                Point3::interpolate(&Around {
                    at: around.at,
                    values: around.values.map(|v| &v.0[j]),
                    s: around.s,
                })
            })
            .collect();
        Joints(joints, around.values[1].1.clone())
    }
}

fn joints_of(hand: &Hand) -> Option<Joints> {
    hand.tracked.then(|| {
        Joints(
            hand.joints.iter().map(|j| Point3::from(position_from_unity(j.position))).collect(),
            hand.joints.iter().map(|j| f64::from(j.radius_m)).collect(),
        )
    })
}

impl Labeller {
    /// The prior of every labelled frame (in the order of `labels.frames`).
    pub fn frame_priors(&self, labels: &TakeLabels) -> Vec<FramePrior> {
        let hand_shift = self.hand_shift(labels.timing);
        let track = |left: bool| {
            Track::new(
                self.hands
                    .iter()
                    .filter_map(|(h, r, l, rh)| {
                        let hand = if left { l } else { rh };
                        let at = self.host_ns(labels.timing, labels.clock.as_ref(), *h, *r)?;
                        Some((at - hand_shift, joints_of(hand)?))
                    })
                    .collect(),
            )
        };
        let hand_tracks = [track(true), track(false)];
        let settled = settled_holds(labels);
        // The part where the first settled hold found it, world frame.
        let rest_world = labels.frames.iter().find_map(|f| {
            let world_from_camera = iso_from_parts(f.world_from_camera.as_ref()?);
            settled(f.host_ns).then_some(world_from_camera * Point3::from(f.p?))
        });
        let mut held_world = rest_world;
        let limits = Limits {
            max_gap_ns: self.config.max_hand_gap_ns,
            max_extrapolation_ns: self.config.max_extrapolation_ns,
        };
        labels
            .frames
            .iter()
            .map(|f| {
                let camera_from_world =
                    f.world_from_camera.as_ref().map(|w| iso_from_parts(w).inverse());
                let mut hands = Vec::new();
                if let Some(c) = camera_from_world {
                    for track in &hand_tracks {
                        let (Some(Joints(joints, radii)), _) = track.at(f.host_ns, limits) else {
                            continue;
                        };
                        if joints.len() != JOINT_COUNT {
                            continue;
                        }
                        hands.push(
                            HAND_BONES
                                .iter()
                                .map(|&(a, b)| Capsule {
                                    a: c * joints[a],
                                    b: c * joints[b],
                                    radius_m: radii[a].max(radii[b]),
                                })
                                .collect(),
                        );
                    }
                }
                let axis = f.q_placed.map(|q| q.map(Point3::from));
                let p = f.p.map(Point3::from);
                let world_from_camera = f.world_from_camera.as_ref().map(iso_from_parts);
                if let (Some(p), Some(w)) = (p, world_from_camera)
                    && settled(f.host_ns)
                {
                    held_world = Some(w * p);
                }
                let part_point = camera_from_world.zip(held_world).map(|(c, w)| c * w);
                let seeds = axis.iter().flatten().copied().chain(p).collect();
                let motion_dir = match (labels.prismatic, axis) {
                    (true, [Some(a), Some(b)]) => (b - a).try_normalize(1e-9),
                    _ => None,
                };
                FramePrior {
                    frame_number: f.frame_number,
                    seeds,
                    p,
                    part_point,
                    lid_rest: camera_from_world
                        .zip(rest_world)
                        .filter(|_| labels.lid)
                        .map(|(c, w)| c * w),
                    hands,
                    up: camera_from_world.map(|c| c.rotation * -Vec3::y()),
                    motion_dir,
                }
            })
            .collect()
    }
}

/// Whether the interacting hand holds the part at a host time and has held it for
/// [`SETTLED_HOLD_NS`] before and after (frames with p, in their order; a hold's frame in
/// a dip of the pinch counts as held).
fn settled_holds(labels: &TakeLabels) -> impl Fn(i64) -> bool + use<> {
    // A tracker's pinch strength dips below the holding threshold now and then while the
    // hand holds on (fingertip errors of a centimetre): dips shorter than the settling time
    // do not end a hold.
    let mut runs: Vec<(i64, i64)> = Vec::new();
    for f in labels.frames.iter().filter(|f| crate::qa::holds(f) && f.p.is_some()) {
        match runs.last_mut() {
            Some((_, end)) if f.host_ns - *end <= SETTLED_HOLD_NS => *end = f.host_ns,
            _ => runs.push((f.host_ns, f.host_ns)),
        }
    }
    move |t| runs.iter().any(|(a, b)| t >= a + SETTLED_HOLD_NS && t <= b - SETTLED_HOLD_NS)
}

/// Puts what segmentation found into the labels: a prismatic axis moved through the
/// part's centre, and every frame's normalised form from the object's box. Frames without
/// a segment keep what they had.
pub fn apply_segments(labels: &mut TakeLabels, segments: &[FrameSegment]) {
    let by_frame: HashMap<u64, &FrameSegment> =
        segments.iter().map(|s| (s.frame_number, s)).collect();
    for f in &mut labels.frames {
        let Some(seg) = by_frame.get(&f.frame_number) else { continue };
        f.segment_confidence = Some(seg.confidence);
        if labels.prismatic
            && let (Some(a), Some(b), Some(c)) = (f.q1, f.q2, seg.part_centre)
        {
            let half = (Point3::from(b) - Point3::from(a)) / 2.0;
            let c = Point3::from(c);
            f.q1 = Some((c - half).into());
            f.q2 = Some((c + half).into());
            f.axis_centre = Some(AxisCentre::Mask);
        }
        f.object_box = seg.object_box;
        f.normalised = f.normalised_form();
    }
}
