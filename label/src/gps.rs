//! GPS labels of every camera frame of a take, from the take's protocol messages alone.
//!
//! Following the paper ("Definition"): q1 and q2 are the two virtual points, placed in the
//! headset's world before the take and carried into the camera frame of each frame; p is
//! the midpoint of the interacting hand's thumb and index tips; the contact point m is that
//! same fingertip midpoint (where the fingers hold the part), and p = m satisfies the
//! paper's plane constraints exactly. For prismatic parts q1 and q2 give the direction only,
//! and the axis is moved to pass through the part's centre, estimated from the depth points
//! around p (the object mask will refine it once segmentation exists).
//!
//! Timing: headset times go to host time through the [`ClockFit`]; hands are shifted back
//! by the hand tracker's latency; poses and hands are interpolated to each frame's
//! mid-exposure host time ([`crate::align`]). [`Timing::Arrival`] instead labels the way
//! ARCap does: every message stamped with its arrival time, each frame paired with the
//! latest pose and hands received before it, no clock model. It exists as the baseline the
//! accuracy report compares against.

use serde::Serialize;
use vrgps_geometry::camera::{CameraModel, RayTable};
use vrgps_geometry::unity::{pose_from_unity, position_from_unity};
use vrgps_geometry::{Iso3, IsoParts, Point3, Vec3, iso_to_parts};
use vrgps_protocol::{
    AxisPoint, CameraInfo, Hand, Handedness, INDEX_TIP, Message, PartClass, PointAction, RgbdFrame,
    THUMB_TIP, TrackingState,
};

use crate::align::{Fill, Limits, Track};
use crate::clock::{ClockConfig, ClockFit, ClockModel};
use crate::metrics::{BoundingBox, Gps};
use crate::motion::{Contact, Depth, NoPartPoint, PartPointSource};
use crate::prior::AxisCentre;

/// How message times are turned into host times.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Timing {
    /// Headset clock through the fitted clock model; frames at mid-exposure; interpolation.
    ClockModel,
    /// Arrival times, latest sample, no clock model (the ARCap baseline).
    Arrival,
}

/// Labelling settings (the `[labels]` table of the server's config).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LabelConfig {
    /// Largest interval between two head poses to interpolate across.
    pub max_pose_gap_ns: i64,
    /// Largest interval between two hand samples to interpolate across.
    pub max_hand_gap_ns: i64,
    /// Furthest a frame may lie outside a track and still use its end sample (flagged).
    pub max_extrapolation_ns: i64,
    /// The hand tracker's delay: a hand sample shows the hand this long before its stamp
    /// (38–45 ms measured on Quest; `../shared/FACTS.md`).
    pub hand_latency_ns: i64,
    /// Hand confidence below this counts as low.
    pub low_confidence: f32,
    /// Radius around p whose depth points give a prismatic part's centre, metres.
    pub centre_radius_m: f64,
    /// Clock fit settings.
    pub clock: ClockConfig,
}

impl Default for LabelConfig {
    fn default() -> Self {
        LabelConfig {
            max_pose_gap_ns: 60_000_000,
            max_hand_gap_ns: 120_000_000,
            max_extrapolation_ns: 20_000_000,
            hand_latency_ns: 40_000_000,
            low_confidence: 0.5,
            centre_radius_m: 0.05,
            clock: ClockConfig::default(),
        }
    }
}

/// What a take is, beside its messages.
#[derive(Debug, Clone, PartialEq)]
pub struct TakeFacts {
    /// The part class (revolute or prismatic).
    pub part_class: PartClass,
    /// The hand that touches the part.
    pub interacting: Handedness,
    /// The calibration: the camera's pose in the headset frame.
    pub camera_from_headset: Iso3,
}

/// One frame's labels, camera frame, metres.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FrameLabel {
    /// The camera's colour frame number.
    pub frame_number: u64,
    /// The frame's host time (mid-exposure, or arrival for [`Timing::Arrival`]).
    pub host_ns: i64,
    /// First axis point.
    pub q1: Option<[f64; 3]>,
    /// Second axis point.
    pub q2: Option<[f64; 3]>,
    /// Part point.
    pub p: Option<[f64; 3]>,
    /// Contact point.
    pub m: Option<[f64; 3]>,
    /// How the head pose was found.
    pub pose: Fill,
    /// How the interacting hand was found.
    pub hand: Fill,
    /// Head tracking was not full 6-DoF at either neighbour.
    pub pose_degraded: bool,
    /// The interacting hand's confidence (0 when not tracked).
    pub hand_confidence: f32,
    /// The interacting hand's pinch strength (0–1): near 1 while it holds the part.
    pub hand_pinch: f32,
    /// p projects inside the image (and lies in front of the camera).
    pub p_in_image: Option<bool>,
    /// `world_from_camera` of the frame (translation, quaternion x y z w), the headset's
    /// world frame made right-handed.
    pub world_from_camera: Option<IsoParts>,
    /// Prismatic parts: where the axis passes.
    pub axis_centre: Option<AxisCentre>,
    /// The object mask's confidence (0–1), once segmented.
    pub segment_confidence: Option<f32>,
    /// The object's bounding box, camera frame, once segmented.
    pub object_box: Option<BoundingBox>,
    /// q1, q2 and p normalised into the object box's cube [−1, 1]³ (the form the paper's
    /// metrics use), once segmented.
    pub normalised: Option<Gps>,
    /// Whether the interacting hand holds the part, with its evidence (once the part is
    /// tracked, [`Labeller::track_part`]).
    pub contact: Option<Contact>,
    /// Where p comes from (null: no p).
    pub p_source: Option<PartPointSource>,
    /// Why there is no p.
    pub p_missing: Option<NoPartPoint>,
    /// Revolute parts: the part's angle about q1 → q2 (right-handed) from the take's first
    /// tracked frame, degrees, found from the part's depth points.
    pub joint_deg: Option<f64>,
    /// Prismatic parts: the part's displacement along q1 → q2 from the take's first tracked
    /// frame, mm.
    pub joint_mm: Option<f64>,
    /// q1 and q2 as placed, carried into the camera frame (before a prismatic axis is
    /// moved through the part's centre).
    #[serde(skip)]
    pub q_placed: [Option<[f64; 3]>; 2],
}

impl FrameLabel {
    /// q1, q2 and p in the object box's cube, when all four are known.
    pub fn normalised_form(&self) -> Option<Gps> {
        let (q1, q2, p, b) = (self.q1?, self.q2?, self.p?, self.object_box?);
        Some(Gps {
            q1: b.normalise(q1).into(),
            q2: b.normalise(q2).into(),
            p: b.normalise(p).into(),
        })
    }
}

/// Whether a part class is a lid: hinged on an edge of its body, which it covers closed
/// (laptops, boxes, staplers, booklets), so the body lies on one side of the hinge.
pub fn is_lid(class: PartClass) -> bool {
    matches!(class, PartClass::Lid | PartClass::LidThin | PartClass::LidBook)
}

/// A take's labels.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TakeLabels {
    /// How times were found.
    pub timing: Timing,
    /// The clock fit used (none for [`Timing::Arrival`] or without exchanges).
    #[serde(skip)]
    pub clock: Option<ClockFit>,
    /// Every frame, in time order.
    pub frames: Vec<FrameLabel>,
    /// The axis is prismatic (moved through the part's centre).
    pub prismatic: bool,
    /// The part is a lid ([`is_lid`]): its body lies on one side of its hinge.
    #[serde(skip)]
    pub lid: bool,
    /// Consecutive head poses further apart than a tracking jump (0.3 m or 30°).
    pub pose_jumps: usize,
    /// Recentres of the headset's tracking origin during the take: how far its
    /// `Status.recentre_count` rose from the first status in the take's file to the last.
    pub recentres: u32,
}

/// A tracking jump between consecutive head poses: this far, metres...
pub const JUMP_M: f64 = 0.3;
/// ... or this much rotation, radians (30°).
pub const JUMP_RAD: f64 = std::f64::consts::PI / 6.0;

/// A pose sample: world_from_headset and its tracking state (1 full, 0 degraded).
type PoseSample = (Iso3, f64);

/// The messages of one take, kept for labelling.
#[derive(Debug, Clone, Default)]
pub struct Labeller {
    pub(crate) config: LabelConfig,
    clock: ClockModel,
    /// (headset_ns, received_host_ns, sample)
    poses: Vec<(i64, i64, PoseSample)>,
    /// (headset_ns, received_host_ns, left, right)
    pub(crate) hands: Vec<(i64, i64, Hand, Hand)>,
    /// (headset_ns, received_host_ns, point, position or removed)
    points: Vec<(i64, i64, AxisPoint, Option<Point3>)>,
    /// (received_host_ns, frame)
    pub(crate) frames: Vec<(i64, RgbdFrame)>,
    pub(crate) camera: Option<CameraInfo>,
    /// Every status's recentre count, in arrival order.
    recentre_counts: Vec<u32>,
}

impl Labeller {
    /// An empty labeller.
    pub fn new(config: LabelConfig) -> Labeller {
        Labeller { config, clock: ClockModel::new(config.clock), ..Default::default() }
    }

    /// Takes one message, received at `received_host_ns`.
    pub fn push(&mut self, received_host_ns: i64, message: &Message) {
        match message {
            Message::HeadsetPose(p) => {
                if let Some(pose) = pose_from_unity(p.position, p.rotation) {
                    let full = if p.tracking == TrackingState::Tracked { 1.0 } else { 0.0 };
                    self.poses.push((p.headset_ns, received_host_ns, (pose, full)));
                }
            }
            Message::Hands(h) => {
                self.hands.push((h.headset_ns, received_host_ns, h.left.clone(), h.right.clone()))
            }
            Message::VirtualPoint(v) => {
                let at = match v.action {
                    PointAction::Placed | PointAction::Moved => {
                        Some(Point3::from(position_from_unity(v.position)))
                    }
                    PointAction::Removed => None,
                };
                self.points.push((v.headset_ns, received_host_ns, v.point, at));
            }
            Message::ClockPong(p) => {
                self.clock.push(p);
            }
            Message::RgbdFrame(f) => self.frames.push((received_host_ns, f.clone())),
            Message::CameraInfo(c) => self.camera = Some(c.clone()),
            Message::Status(s) => self.recentre_counts.push(s.recentre_count),
            _ => {}
        }
    }

    /// The clock fit of the exchanges so far.
    pub fn clock_fit(&self) -> Option<ClockFit> {
        self.clock.fit()
    }

    /// Host time of a headset message: through the clock model, or its arrival. Without
    /// any exchange the clock model cannot place headset times, so nothing is aligned.
    pub(crate) fn host_ns(
        &self,
        timing: Timing,
        clock: Option<&ClockFit>,
        headset_ns: i64,
        received_host_ns: i64,
    ) -> Option<i64> {
        match timing {
            Timing::Arrival => Some(received_host_ns),
            Timing::ClockModel => clock.map(|c| c.to_host_ns(headset_ns)),
        }
    }

    /// How far back a hand sample's stamp is moved: the tracker's latency, which only the
    /// clock-model timing takes out.
    pub(crate) fn hand_shift(&self, timing: Timing) -> i64 {
        match timing {
            Timing::ClockModel => self.config.hand_latency_ns,
            Timing::Arrival => 0,
        }
    }

    /// Labels every frame.
    pub fn label(&self, facts: &TakeFacts, timing: Timing) -> TakeLabels {
        let clock = match timing {
            Timing::ClockModel => self.clock.fit(),
            Timing::Arrival => None,
        };
        let host = |headset_ns: i64, received: i64| {
            self.host_ns(timing, clock.as_ref(), headset_ns, received)
        };
        let hand_shift = self.hand_shift(timing);
        let poses = Track::new(
            self.poses.iter().filter_map(|(h, r, s)| Some((host(*h, *r)?, *s))).collect(),
        );
        let right = facts.interacting == Handedness::Right;
        let hands = Track::new(
            self.hands
                .iter()
                .filter_map(|(h, r, left, rh)| {
                    let hand = if right { rh } else { left };
                    // A hand the runtime does not track has no joints worth the name (the
                    // simulator's are at the origin, a runtime's are stale or invalid): it is
                    // a gap in the track, not a sample, so no p is interpolated towards it.
                    if !hand.tracked {
                        return None;
                    }
                    let tip = |j: usize| Point3::from(position_from_unity(hand.joints[j].position));
                    let mid = Point3::from((tip(THUMB_TIP).coords + tip(INDEX_TIP).coords) / 2.0);
                    let confidence = f64::from(hand.confidence);
                    let pinch = f64::from(hand.pinch_strength);
                    Some((host(*h, *r)? - hand_shift, (mid, (confidence, pinch))))
                })
                .collect(),
        );
        let mut points = self.points.clone();
        points.sort_by_key(|p| p.0);
        let point_events: Vec<(i64, AxisPoint, Option<Point3>)> = points
            .iter()
            .filter_map(|(h, r, which, at)| Some((host(*h, *r)?, *which, *at)))
            .collect();
        let colour =
            self.camera.as_ref().and_then(|c| CameraModel::from_intrinsics(&c.colour).ok());
        let depth_scale_m = self.camera.as_ref().map_or(0.001, |c| f64::from(c.depth_scale_m));
        let pose_limits = Limits {
            max_gap_ns: self.config.max_pose_gap_ns,
            max_extrapolation_ns: self.config.max_extrapolation_ns,
        };
        let hand_limits = Limits {
            max_gap_ns: self.config.max_hand_gap_ns,
            max_extrapolation_ns: self.config.max_extrapolation_ns,
        };
        let prismatic = facts.part_class.is_prismatic();
        // Only a prismatic axis reads depth (its part's centre).
        let rays = colour.as_ref().filter(|_| prismatic).map(RayTable::new);
        let mut frames: Vec<FrameLabel> = self
            .frames
            .iter()
            .map(|(received, f)| {
                let t = match timing {
                    Timing::ClockModel => f.host_ns,
                    Timing::Arrival => *received,
                };
                let (pose, pose_fill, hand, hand_fill) = match timing {
                    Timing::ClockModel => {
                        let (pose, pf) = poses.at(t, pose_limits);
                        let (hand, hf) = hands.at(t, hand_limits);
                        (pose, pf, hand, hf)
                    }
                    Timing::Arrival => {
                        let fill =
                            |found: bool| if found { Fill::Interpolated } else { Fill::Missing };
                        let pose = poses.latest(t).copied();
                        let hand = hands.latest(t).copied();
                        (pose, fill(pose.is_some()), hand, fill(hand.is_some()))
                    }
                };
                let camera_from_world = pose.map(|(world_from_headset, _)| {
                    facts.camera_from_headset * world_from_headset.inverse()
                });
                let axis_world = axis_at(&point_events, t);
                let in_camera = |p: &Point3| camera_from_world.map(|c| c * p);
                let placed = [0, 1].map(|i| axis_world[i].as_ref().and_then(in_camera));
                let [mut q1, mut q2] = placed;
                let p = hand.and_then(|(mid, _)| in_camera(&mid));
                let mut axis_centre = prismatic.then_some(AxisCentre::Placed);
                if prismatic
                    && let (Some(a), Some(b), Some(p), Some(model), Some(rays)) =
                        (q1, q2, p, colour.as_ref(), rays.as_ref())
                    && let Some(centre) =
                        part_centre(f, model, rays, depth_scale_m, &p, self.config.centre_radius_m)
                {
                    let half = (b - a) / 2.0;
                    q1 = Some(centre - half);
                    q2 = Some(centre + half);
                    axis_centre = Some(AxisCentre::DepthNearPart);
                }
                // Unknown (None) without p or without a camera model.
                let p_in_image = p.zip(colour.as_ref()).map(|(p, m)| {
                    m.project(&p).is_some_and(|[u, v]| {
                        u >= -0.5
                            && v >= -0.5
                            && u < f64::from(m.width) - 0.5
                            && v < f64::from(m.height) - 0.5
                    })
                });
                let arr = |p: Point3| [p.x, p.y, p.z];
                FrameLabel {
                    frame_number: f.colour_frame_number,
                    host_ns: t,
                    q1: q1.map(arr),
                    q2: q2.map(arr),
                    p: p.map(arr),
                    m: p.map(arr),
                    pose: pose_fill,
                    hand: hand_fill,
                    pose_degraded: pose.is_some_and(|(_, full)| full < 1.0),
                    hand_confidence: hand.map_or(0.0, |(_, (c, _))| c as f32),
                    hand_pinch: hand.map_or(0.0, |(_, (_, pinch))| pinch as f32),
                    p_in_image,
                    world_from_camera: camera_from_world.map(|c| iso_to_parts(&c.inverse())),
                    axis_centre,
                    segment_confidence: None,
                    object_box: None,
                    normalised: None,
                    contact: None,
                    p_source: hand.is_some().then_some(PartPointSource::Hand),
                    p_missing: None,
                    joint_deg: None,
                    joint_mm: None,
                    q_placed: placed.map(|q| q.map(arr)),
                }
            })
            .collect();
        frames.sort_by_key(|f| f.host_ns);
        let pose_jumps = poses
            .samples()
            .windows(2)
            .filter(|w| {
                let (a, b) = (&w[0].1.0, &w[1].1.0);
                (b.translation.vector - a.translation.vector).norm() > JUMP_M
                    || a.rotation.angle_to(&b.rotation) > JUMP_RAD
            })
            .count();
        // The count only rises within one run of the app (a restart starts it at 0 again,
        // which is not a recentre): the rises between consecutive statuses.
        let recentres =
            self.recentre_counts.windows(2).map(|w| w[1].saturating_sub(w[0])).sum::<u32>();
        TakeLabels {
            timing,
            clock,
            frames,
            prismatic,
            lid: is_lid(facts.part_class),
            pose_jumps,
            recentres,
        }
    }
}

/// q1 and q2 (world) as placed at host time `t`.
fn axis_at(events: &[(i64, AxisPoint, Option<Point3>)], t: i64) -> [Option<Point3>; 2] {
    let mut axis = [None, None];
    for (at, which, point) in events {
        if *at > t {
            break;
        }
        axis[usize::from(*which == AxisPoint::Q2)] = *point;
    }
    axis
}

/// The centroid of the depth points within `radius_m` of `p` (camera frame): a prismatic
/// part's centre until the object mask gives a better one.
fn part_centre(
    frame: &RgbdFrame,
    colour: &CameraModel,
    rays: &RayTable,
    depth_scale_m: f64,
    p: &Point3,
    radius_m: f64,
) -> Option<Point3> {
    let depth = Depth::of(frame, colour, depth_scale_m)?;
    let [u, v] = colour.project(p)?;
    let r_px = (colour.fx * radius_m / p.z).ceil() as i64 + 1;
    let (u0, v0) = (u.round() as i64, v.round() as i64);
    let mut sum = Vec3::zeros();
    let mut n = 0usize;
    for y in (v0 - r_px).max(0)..=(v0 + r_px).min(depth.height as i64 - 1) {
        for x in (u0 - r_px).max(0)..=(u0 + r_px).min(depth.width as i64 - 1) {
            let Some(z) = depth.at(x as f64, y as f64) else { continue };
            let Some(q) = rays.deproject(x as u32, y as u32, z) else { continue };
            if (q - p).norm() <= radius_m {
                sum += q.coords;
                n += 1;
            }
        }
    }
    (n >= 10).then(|| Point3::from(sum / n as f64))
}
