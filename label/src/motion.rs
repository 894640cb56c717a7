//! The moving part followed through a take from its own depth points: its joint value in
//! every frame, whether the hand holds it, and p on the part where the hand does not.
//!
//! The paper's p is a point on the moving part in every frame. Where the hand holds the part,
//! the tracked pinch point is that point. Before the grasp, after the release and in the
//! pre-roll it is not: there the contact point is carried rigidly with the part, by the
//! part's joint value (the angle about q1–q2 of a revolute part, the displacement along it
//! of a prismatic one) found from the depth image.
//!
//! 1. **A model of the part.** In the frame where the hand comes to rest on the part at the
//!    grasp (the slowest moment of the first grasping frames), the depth points within
//!    `model_radius_m` of p, less those near either hand, and only on surfaces the joint's
//!    motion moves off themselves (a face the part slides along shows no joint value), in
//!    the world frame. Points of the static body caught in that ball are dropped: in the
//!    held frames whose hand says the part has moved (12° or 4 cm), a point is kept only
//!    where moving with the part explains the depth better than staying put. If that
//!    leaves too few (a thin part under the fingers), the model is not confirmed: see
//!    "Thin parts" below.
//! 2. **The joint value of every frame.** Each candidate value moves the model about (or
//!    along) the placed axis; the moved points are projected into the frame's depth image
//!    and scored: +1 where the depth is within `inlier_m` of the point, −½ where the
//!    camera sees past it (the part cannot be there), 0 where something nearer hides it.
//!    The most likely path of values through the take (Viterbi on a grid, `best_path`):
//!    the part moves continuously, slower without the hand, and a holding hand's own value
//!    pulls (its offset from the points' path taken out, then the path found again). Each
//!    frame's value is then refined by its own points alone; the frame is tracked when at
//!    least `min_tracked_share` of the model points it sees agree.
//! 3. **The contact point** in the part's own frame: the median, over the held frames, of
//!    the pinch point moved back by the frame's joint value.
//! 4. **Contact, per frame.** The hand holds the part when its pinch point is within
//!    `contact_m` of the contact point carried to the frame by the frame's joint value
//!    (the fingers are on the part, and the part moves with them) and the pinch is at least
//!    `min_pinch` closed. Where the part is not tracked in a frame, the pinch alone decides
//!    (`pinch_only` evidence, half the confidence). The pinch is closed from
//!    [`crate::qa::HOLDING_PINCH`], and between two such frames while it stays at
//!    [`crate::qa::RELEASE_PINCH`] or more (a tracker's fingertip error makes it dip). A
//!    hand lost between two held frames, the part tracked throughout and at most
//!    [`MAX_LOST_HOLD_NS`] apart, held on (`held_while_lost`; p is carried there).
//! 5. **p and m.** Held: p = m = the pinch point. Not held: m is null, and p is the carried
//!    contact point when the frame is tracked and the take's tracking is accurate (the
//!    median distance, over the held frames, between the carried contact point and the
//!    pinch point, at most `max_tracking_error_m`); otherwise p is null, with the reason.
//! 6. **Prismatic axes.** The paper fixes a prismatic axis through the part's geometric
//!    centre. The centre found in each frame (from the object mask, else from the depth
//!    near p) is moved back by the frame's displacement; their median is the centre at the
//!    model's pose, and every tracked frame's axis passes through it moved by the frame's
//!    displacement. One line per take, the part's centre on it in every frame.
//!
//! **Thin parts.** Where the held frames never confirm the model, the joint value is not
//! followed; each frame before the first grasp is checked against the grasp frame's view,
//! and each after the last against the last grasp frame's, for nothing having moved, and
//! there p is where the hand came to rest on the part, and where it left it.

use std::collections::HashMap;

use serde::Serialize;
use vrgps_geometry::camera::CameraModel;
use vrgps_geometry::{Capsule, Iso3, Point3, UnitQuat, Vec3, iso_from_parts};
use vrgps_protocol::{DepthEncoding, RgbdFrame};

use crate::gps::{Labeller, TakeLabels};
use crate::prior::AxisCentre;

/// Settings of the part tracking.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionConfig {
    /// Radius around the pinch point whose depth points model the part, metres.
    pub model_radius_m: f64,
    /// Depth points this close to a hand's bones are the hand, metres.
    pub hand_clearance_m: f64,
    /// A model point agrees with the depth within this, metres.
    pub inlier_m: f64,
    /// Most model points kept.
    pub max_model_points: usize,
    /// Pinch point within this of the carried contact point: the hand is on the part, metres.
    pub contact_m: f64,
    /// Least pinch strength of a holding hand.
    pub min_pinch: f32,
    /// Least share of a frame's seen model points that agree for the frame to be tracked.
    pub min_tracked_share: f64,
    /// Largest median distance between the carried contact point and the held pinch point
    /// for carried points to be trusted, metres.
    pub max_tracking_error_m: f64,
}

impl Default for MotionConfig {
    fn default() -> Self {
        MotionConfig {
            model_radius_m: 0.12,
            hand_clearance_m: 0.02,
            inlier_m: 0.012,
            max_model_points: 1200,
            contact_m: 0.035,
            min_pinch: 0.5,
            min_tracked_share: 0.45,
            max_tracking_error_m: 0.025,
        }
    }
}

/// What decided a frame's contact.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ContactEvidence {
    /// The pinch point against the contact point carried by the part's tracked motion.
    PartMotion,
    /// The part was not tracked in this frame: the pinch strength alone.
    PinchOnly,
    /// No hand at this frame.
    NoHand,
    /// No hand at this frame, but it held the part just before and just after the tracker
    /// lost it (within [`MAX_LOST_HOLD_NS`]), and the part was tracked: a hand hidden
    /// behind the door it holds. p is the carried contact point.
    HeldWhileLost,
}

/// The longest stretch without the hand, between two held frames, that counts as held,
/// nanoseconds.
pub const MAX_LOST_HOLD_NS: i64 = 2_000_000_000;

/// One frame's contact decision.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Contact {
    /// The interacting hand holds the moving part.
    pub held: bool,
    /// How sure, 0–1.
    pub confidence: f32,
    /// What decided it.
    pub evidence: ContactEvidence,
    /// Distance from the pinch point to the carried contact point, mm (when both exist).
    pub distance_mm: Option<f32>,
    /// The interacting hand's pinch strength.
    pub pinch: f32,
}

/// Where a frame's p comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PartPointSource {
    /// The pinch point of the holding hand.
    Hand,
    /// The contact point carried rigidly with the tracked part.
    Carried,
}

/// Why a frame has no p.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum NoPartPoint {
    /// The hand never held the part in this take: there is no contact point to carry.
    NoGrasp,
    /// The part's points do not match this frame (hidden, out of view, no depth).
    PartNotTracked,
    /// The take's tracking disagrees with the held frames by more than the stated accuracy.
    TrackingInaccurate,
    /// No head pose or axis for this frame.
    NoPose,
}

impl NoPartPoint {
    /// The reason's name, as it is serialised.
    pub fn name(self) -> &'static str {
        match self {
            NoPartPoint::NoGrasp => "no_grasp",
            NoPartPoint::PartNotTracked => "part_not_tracked",
            NoPartPoint::TrackingInaccurate => "tracking_inaccurate",
            NoPartPoint::NoPose => "no_pose",
        }
    }
}

/// The take's part tracking, for the summary.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MotionSummary {
    /// Frame number of the model's frame.
    pub reference_frame: Option<u64>,
    /// Points in the part's model.
    pub model_points: usize,
    /// Frames whose joint value was found.
    pub tracked_frames: usize,
    /// Frames held (by the contact decision).
    pub held_frames: usize,
    /// Frames whose p is the carried contact point.
    pub carried_frames: usize,
    /// Frames without p, per reason.
    pub no_p: HashMap<String, usize>,
    /// Median distance between the carried contact point and the held pinch point, mm: the
    /// tracking's measured accuracy.
    pub tracking_error_mm: Option<f64>,
    /// The held frames confirmed which model points move with the part (otherwise only
    /// "nothing moved" is checked before the first grasp and after the last).
    pub model_confirmed: bool,
}

/// The part's motion: about (revolute) or along (prismatic) the axis through `q` along `u`
/// by `value` (radians or metres).
#[derive(Debug, Clone, Copy)]
struct Axis {
    q: Point3,
    u: Vec3,
    prismatic: bool,
}

impl Axis {
    fn motion(&self, value: f64) -> Iso3 {
        if self.prismatic {
            Iso3::translation(self.u.x * value, self.u.y * value, self.u.z * value)
        } else {
            let r = UnitQuat::from_scaled_axis(self.u * value);
            let pivot = Iso3::translation(self.q.x, self.q.y, self.q.z);
            pivot * Iso3::from_parts(Default::default(), r) * pivot.inverse()
        }
    }

    /// The hand's own joint value of `p` against `reference`.
    fn value_of(&self, reference: &Point3, p: &Point3) -> f64 {
        if self.prismatic {
            (p - reference).dot(&self.u)
        } else {
            let radial = |x: &Point3| {
                let d = x - self.q;
                d - self.u * d.dot(&self.u)
            };
            let (a, b) = (radial(reference), radial(p));
            a.cross(&b).dot(&self.u).atan2(a.dot(&b))
        }
    }

    /// The search range and coarse step.
    fn range(&self) -> (f64, f64, f64) {
        if self.prismatic {
            (-0.6, 0.6, 0.006)
        } else {
            let pi = std::f64::consts::PI;
            (-pi, pi, 1.5f64.to_radians())
        }
    }
}

/// A frame's depth (z16, aligned to colour), read in metres.
pub(crate) struct Depth<'a> {
    /// Pixels.
    pub(crate) width: usize,
    /// Pixels.
    pub(crate) height: usize,
    data: &'a [u8],
    scale_m: f64,
}

impl<'a> Depth<'a> {
    /// The frame's depth, when it is z16, aligned to colour and the colour camera's size.
    pub(crate) fn of(
        frame: &'a RgbdFrame,
        camera: &CameraModel,
        scale_m: f64,
    ) -> Option<Depth<'a>> {
        let d = &frame.depth;
        let (w, h) = (usize::from(d.width), usize::from(d.height));
        (d.encoding == DepthEncoding::Z16
            && d.aligned_to_colour
            && d.data.len() >= w * h * 2
            && w as u32 == camera.width
            && h as u32 == camera.height)
            .then_some(Depth { width: w, height: h, data: &d.data, scale_m })
    }

    /// Depth at a pixel, metres (None: no depth or outside).
    #[inline]
    pub(crate) fn at(&self, u: f64, v: f64) -> Option<f64> {
        // The nearest pixel: `(u + 0.5)` truncated is `u.round()` for u > −0.5, without
        // the libm call (the tracker asks this some ten million times a take).
        let (x, y) = (u + 0.5, v + 0.5);
        if !(x >= 0.0 && y >= 0.0 && x < self.width as f64 && y < self.height as f64) {
            return None;
        }
        let i = (y as usize * self.width + x as usize) * 2;
        let raw = u16::from_le_bytes([self.data[i], self.data[i + 1]]);
        (raw != 0).then(|| f64::from(raw) * self.scale_m)
    }
}

/// The score of `model` moved by `value` in one frame: (score, agreeing, seen).
fn score(
    model: &[Point3],
    motion: &Iso3,
    camera_from_world: &Iso3,
    camera: &CameraModel,
    depth: &Depth<'_>,
    inlier_m: f64,
) -> (f64, usize, usize) {
    let to_camera = camera_from_world * motion;
    // A matrix rotates a point in about half the operations of a unit quaternion.
    let rotation = to_camera.rotation.to_rotation_matrix();
    let translation = to_camera.translation.vector;
    let (mut s, mut agree, mut seen) = (0.0, 0usize, 0usize);
    for m in model {
        let c = Point3::from(rotation * m.coords + translation);
        let Some([u, v]) = camera.project(&c) else { continue };
        let Some(z) = depth.at(u, v) else { continue };
        let r = z - c.z;
        if r.abs() <= inlier_m {
            s += 1.0;
            agree += 1;
            seen += 1;
        } else if r > inlier_m {
            // The camera sees past where the model says a surface is.
            s -= 0.5;
            seen += 1;
        }
    }
    (s, agree, seen)
}

/// How the tracker's per-frame work is run: `split(n, each)` returns `each(0)` to
/// `each(n - 1)` in order. This crate starts no threads; a caller with cores to spare
/// passes one that spreads the calls over them ([`in_order`] runs them one by one).
pub type Split<'s> = &'s (
        dyn Fn(usize, &(dyn Fn(usize) -> Option<Vec<f64>> + Sync)) -> Vec<Option<Vec<f64>>> + Sync
    );

/// A [`Split`] that runs every call on the caller's thread, in order.
pub fn in_order(
    n: usize,
    each: &(dyn Fn(usize) -> Option<Vec<f64>> + Sync),
) -> Vec<Option<Vec<f64>>> {
    (0..n).map(each).collect()
}

/// What each frame's depth points say of every joint value on the grid: the cost (the
/// negated share of the model's points that agree) of each value, per frame (`None`: no
/// observation). It depends on the model and the frames only, so the two Viterbi passes
/// of a take share it.
struct PointCosts {
    grid: Vec<f64>,
    cost: Vec<Option<Vec<f64>>>,
}

impl PointCosts {
    fn of(
        model: &[Point3],
        axis: &Axis,
        camera: &CameraModel,
        observations: &[Option<(Iso3, Depth<'_>)>],
        config: &MotionConfig,
        split: Split<'_>,
    ) -> PointCosts {
        let (lo, hi, step) = axis.range();
        let grid: Vec<f64> =
            (0..).map(|k| lo + f64::from(k) * step).take_while(|x| *x <= hi + 1e-12).collect();
        let stride = (model.len() / 250).max(1);
        let coarse: Vec<Point3> = model.iter().step_by(stride).copied().collect();
        let motions: Vec<Iso3> = grid.iter().map(|x| axis.motion(*x)).collect();
        let cost = split(observations.len(), &|i| {
            let (camera_from_world, depth) = observations[i].as_ref()?;
            Some(
                motions
                    .iter()
                    .map(|motion| {
                        let (sc, _, _) = score(
                            &coarse,
                            motion,
                            camera_from_world,
                            camera,
                            depth,
                            config.inlier_m,
                        );
                        -sc / coarse.len().max(1) as f64
                    })
                    .collect(),
            )
        });
        PointCosts { grid, cost }
    }
}

/// The most likely joint value of every frame (Viterbi over a grid of values): each
/// frame's points score every value, a holding hand's value pulls (σ 8° or 4 cm), and the
/// part moves at most 240°/s (1 m/s) and pays a little for every step it moves.
fn best_path(points: &PointCosts, axis: &Axis, hand: &[Option<f64>], times_ns: &[i64]) -> Vec<f64> {
    let (_, _, step) = axis.range();
    let grid = &points.grid;
    let m = grid.len();
    let (sigma, speed) =
        if axis.prismatic { (0.04, 1.0) } else { (8f64.to_radians(), 240f64.to_radians()) };
    let move_cost = 0.01;
    let unary = |i: usize| -> Vec<f64> {
        let mut cost = points.cost[i].clone().unwrap_or_else(|| vec![0.0; m]);
        if let Some(hv) = hand[i] {
            for (s, x) in grid.iter().enumerate() {
                cost[s] += (0.5 * ((x - hv) / sigma).powi(2)).min(4.0);
            }
        }
        cost
    };
    let n = points.cost.len();
    if n == 0 {
        return Vec::new();
    }
    let mut total = unary(0);
    let mut from: Vec<Vec<u16>> = Vec::with_capacity(n);
    from.push(vec![0; m]);
    for i in 1..n {
        let dt_s = ((times_ns[i] - times_ns[i - 1]).max(0) as f64 * 1e-9).max(1.0 / 60.0);
        // A part the hand does not hold stays put unless its points say clearly otherwise.
        let held = hand[i].is_some() || hand[i - 1].is_some();
        let (speed, move_cost) =
            if held { (speed, move_cost) } else { (speed / 4.0, move_cost * 8.0) };
        let reach = ((speed * dt_s / step).ceil() as usize).max(1);
        let here = unary(i);
        let mut next = vec![f64::INFINITY; m];
        let mut back = vec![0u16; m];
        for s in 0..m {
            let (a, b) = (s.saturating_sub(reach), (s + reach).min(m - 1));
            for (t, before) in total.iter().enumerate().take(b + 1).skip(a) {
                let c = before + move_cost * s.abs_diff(t) as f64;
                if c < next[s] {
                    next[s] = c;
                    back[s] = t as u16;
                }
            }
            next[s] += here[s];
        }
        total = next;
        from.push(back);
    }
    let mut s = (0..m).min_by(|&a, &b| total[a].total_cmp(&total[b])).unwrap_or(0);
    let mut path = vec![0.0; n];
    for i in (0..n).rev() {
        path[i] = grid[s];
        s = usize::from(from[i][s]);
    }
    path
}

/// The best joint value within `window` of `around`, with its tracked share.
#[allow(clippy::too_many_arguments)]
fn refine(
    model: &[Point3],
    axis: &Axis,
    camera_from_world: &Iso3,
    camera: &CameraModel,
    depth: &Depth<'_>,
    inlier_m: f64,
    around: f64,
    window: f64,
) -> Option<(f64, f64)> {
    let (_, _, step) = axis.range();
    let fine = step / 4.0;
    let count = (window / fine).ceil() as i32;
    let eval = |x: f64| score(model, &axis.motion(x), camera_from_world, camera, depth, inlier_m);
    let (value, _) = (-count..=count)
        .map(|k| around + f64::from(k) * fine)
        .map(|x| (x, eval(x).0))
        .max_by(|a, b| a.1.total_cmp(&b.1))?;
    let (_, agree, seen) = eval(value);
    (seen > 0).then(|| (value, agree as f64 / seen as f64))
}

fn distance_to_capsule(p: &Point3, c: &Capsule) -> f64 {
    let ab = c.b - c.a;
    let t = if ab.norm_squared() > 0.0 {
        ((p - c.a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p - (c.a + ab * t)).norm() - c.radius_m
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    Some(v[v.len() / 2])
}

fn median_point(points: &[Point3]) -> Option<Point3> {
    let axis = |k: usize| median(points.iter().map(|p| p[k]).collect());
    Some(Point3::new(axis(0)?, axis(1)?, axis(2)?))
}

impl Labeller {
    /// Follows the moving part through the take and decides contact, p and m in every
    /// frame (see the module's description); returns what it found.
    pub fn track_part(&self, labels: &mut TakeLabels, config: &MotionConfig) -> MotionSummary {
        self.track_part_split(labels, config, &in_order)
    }

    /// [`Labeller::track_part`] with the scoring of every frame against every joint value
    /// (most of its work) run by `split`; the result is the same whatever `split` does
    /// with the calls, as long as it returns their results in order.
    pub fn track_part_split(
        &self,
        labels: &mut TakeLabels,
        config: &MotionConfig,
        split: Split<'_>,
    ) -> MotionSummary {
        let mut summary = MotionSummary {
            reference_frame: None,
            model_points: 0,
            tracked_frames: 0,
            held_frames: 0,
            carried_frames: 0,
            no_p: HashMap::new(),
            tracking_error_mm: None,
            model_confirmed: false,
        };
        let camera =
            self.camera.as_ref().and_then(|c| CameraModel::from_intrinsics(&c.colour).ok());
        let scale_m = self.camera.as_ref().map_or(0.001, |c| f64::from(c.depth_scale_m));
        let priors = self.frame_priors(labels);
        let by_number: HashMap<u64, &RgbdFrame> =
            self.frames.iter().rev().map(|(_, f)| (f.colour_frame_number, f)).collect();
        let n = labels.frames.len();
        // Per frame: world_from_camera, the hand's pinch point (world), the hands' bones
        // (world), the axis (world, as placed).
        let world_from_camera: Vec<Option<Iso3>> = labels
            .frames
            .iter()
            .map(|f| f.world_from_camera.as_ref().map(iso_from_parts))
            .collect();
        let pinch_world: Vec<Option<Point3>> = (0..n)
            .map(|i| Some(world_from_camera[i]? * Point3::from(labels.frames[i].p?)))
            .collect();
        let axis = (0..n).find_map(|i| {
            let w = world_from_camera[i]?;
            let [a, b] = labels.frames[i].q_placed;
            let (a, b) = (w * Point3::from(a?), w * Point3::from(b?));
            Some(Axis { q: a, u: (b - a).try_normalize(1e-9)?, prismatic: labels.prismatic })
        });
        let pinch: Vec<f32> = labels.frames.iter().map(|f| f.hand_pinch).collect();
        // A hold is a pinch of HOLDING_PINCH or more; between two such frames, a pinch
        // that stays at RELEASE_PINCH or more is the same hold (a tracker's fingertip
        // error of a centimetre moves the reported pinch of a hand that holds on by ±0.1).
        // A pinch falling away after the hold's last strong frame is the hand letting go.
        let seen: Vec<bool> = (0..n)
            .map(|i| {
                let f = &labels.frames[i];
                pinch_world[i].is_some()
                    && f.hand_confidence >= self.config.low_confidence
                    && f.p_in_image == Some(true)
            })
            .collect();
        let mut grasping: Vec<bool> = (0..n)
            .map(|i| seen[i] && labels.frames[i].hand_pinch >= crate::qa::HOLDING_PINCH)
            .collect();
        let mut last_strong: Option<usize> = None;
        for i in 0..n {
            if !grasping[i] {
                if seen[i] && labels.frames[i].hand_pinch < crate::qa::RELEASE_PINCH {
                    last_strong = None;
                }
                continue;
            }
            if let Some(a) = last_strong {
                grasping[a + 1..i].copy_from_slice(&seen[a + 1..i]);
            }
            last_strong = Some(i);
        }

        // 1. The model: the part's depth points near p, at the grasp.
        let model_of = |i: usize| -> Option<Vec<Point3>> {
            let (camera, w, axis) = (camera.as_ref()?, world_from_camera[i]?, axis?);
            let frame = by_number.get(&labels.frames[i].frame_number)?;
            let depth = Depth::of(frame, camera, scale_m)?;
            let p = Point3::from(labels.frames[i].p?);
            let [u, v] = camera.project(&p)?;
            let r_px = (camera.fx * config.model_radius_m / p.z.max(0.1)).ceil() as i64 + 1;
            let hands: Vec<&Capsule> = priors[i].hands.iter().flatten().collect();
            let mut points = Vec::new();
            let (u0, v0) = (u.round() as i64, v.round() as i64);
            let point_at = |x: i64, y: i64| -> Option<Point3> {
                let z = depth.at(x as f64, y as f64)?;
                Some(camera.deproject([x as f64, y as f64], z))
            };
            for y in (v0 - r_px).max(0)..=(v0 + r_px).min(depth.height as i64 - 1) {
                for x in (u0 - r_px).max(0)..=(u0 + r_px).min(depth.width as i64 - 1) {
                    let Some(c) = point_at(x, y) else { continue };
                    if (c - p).norm() > config.model_radius_m
                        || hands
                            .iter()
                            .any(|h| distance_to_capsule(&c, h) < config.hand_clearance_m)
                    {
                        continue;
                    }
                    // Only surfaces the motion moves off themselves tell the joint value: a
                    // face the part slides along (a lid's front lip going down the box's
                    // front) looks the same at every value.
                    let (Some(right), Some(down)) = (point_at(x + 2, y), point_at(x, y + 2)) else {
                        continue;
                    };
                    let (dx, dy) = (right - c, down - c);
                    if dx.norm() > 0.03 || dy.norm() > 0.03 {
                        continue;
                    }
                    let Some(normal) = dx.cross(&dy).try_normalize(1e-12) else { continue };
                    let world = w * c;
                    let along = if axis.prismatic {
                        Some(axis.u)
                    } else {
                        axis.u.cross(&(world - axis.q)).try_normalize(1e-6)
                    };
                    let Some(along) = along else { continue };
                    if (w.rotation * normal).dot(&along).abs() < 0.35 {
                        continue;
                    }
                    points.push(world);
                }
            }
            Some(points)
        };
        let candidates: Vec<usize> = (0..n).filter(|&i| grasping[i]).collect();
        // Where the hand comes to rest on the part, among `window` (grasping frames in
        // order): the frame of the slowest moment, and the median pinch point of the seven
        // frames around it.
        let rest = |window: &[usize]| -> Option<(usize, Point3)> {
            let found: Vec<(usize, Point3)> =
                window.iter().filter_map(|&i| Some((i, pinch_world[i]?))).collect();
            if found.is_empty() {
                return None;
            }
            if found.len() < 7 {
                let pts: Vec<Point3> = found.iter().map(|(_, p)| *p).collect();
                return Some((found[found.len() / 2].0, median_point(&pts)?));
            }
            let speed = |k: usize| (found[k + 3].1 - found[k - 3].1).norm();
            let k = (3..found.len() - 3).min_by(|&a, &b| speed(a).total_cmp(&speed(b)))?;
            let pts: Vec<Point3> = found[k - 3..=k + 3].iter().map(|(_, p)| *p).collect();
            Some((found[k].0, median_point(&pts)?))
        };
        let (head, tail) = (
            &candidates[..candidates.len().min(20)],
            &candidates[candidates.len().saturating_sub(20)..],
        );
        let rest_points = [rest(head), rest(tail)];
        // The reference: the moment the hand comes to rest on the part at the grasp (the
        // part as it was before the hand moved it), else the first grasping frame with
        // enough of the part in view.
        let reference = rest_points[0]
            .map(|(i, _)| i)
            .into_iter()
            .chain(candidates.iter().take(15).copied())
            .filter_map(|i| Some((i, model_of(i)?)))
            .find(|(_, m)| m.len() >= 30);
        let (Some(axis), Some(camera), Some((r, first_view))) = (axis, camera.as_ref(), reference)
        else {
            // No model of the part (no grasp, or too few of its points in view at the grasp:
            // a bucket's metal handle under the fingers): the part is tracked in no frame,
            // so the pinch alone decides, as where a tracked part is out of view. Held, p is
            // the pinch point; else there is no contact point to carry.
            for (i, f) in labels.frames.iter_mut().enumerate() {
                let held = grasping[i];
                f.contact = Some(Contact {
                    held,
                    confidence: if held { 0.5 } else { 0.0 },
                    evidence: if f.p.is_some() {
                        ContactEvidence::PinchOnly
                    } else {
                        ContactEvidence::NoHand
                    },
                    distance_mm: None,
                    pinch: f.hand_pinch,
                });
                if held {
                    f.m = f.p;
                    f.p_source = Some(PartPointSource::Hand);
                    f.p_missing = None;
                    continue;
                }
                let reason = if f.world_from_camera.is_none() {
                    NoPartPoint::NoPose
                } else if candidates.is_empty() {
                    NoPartPoint::NoGrasp
                } else {
                    NoPartPoint::PartNotTracked
                };
                f.p = None;
                f.m = None;
                f.p_in_image = None;
                f.p_source = None;
                f.p_missing = Some(reason);
                *summary.no_p.entry(name_of(reason)).or_default() += 1;
            }
            renormalise(labels);
            return summary;
        };
        summary.reference_frame = Some(labels.frames[r].frame_number);
        let p_ref = match rest_points[0] {
            Some((i, p)) if i == r => p,
            _ => pinch_world[r].unwrap_or(axis.q),
        };
        let hand_value = |i: usize| pinch_world[i].map(|p| axis.value_of(&p_ref, &p));
        let depth_of = |i: usize| {
            by_number
                .get(&labels.frames[i].frame_number)
                .and_then(|f| Depth::of(f, camera, scale_m))
        };
        let thin = |points: Vec<Point3>, most: usize| -> Vec<Point3> {
            let stride = points.len().div_ceil(most.max(1)).max(1);
            points.into_iter().step_by(stride).collect()
        };

        let moved_step = if axis.prismatic { 0.04 } else { 12f64.to_radians() };
        let first_view = thin(first_view, config.max_model_points);
        let mut model: Vec<Point3> = first_view.clone();
        let mut confirmed = false;

        // Static body points in the model: in the held frames whose hand says the part has
        // moved, a point of the part is found where the motion takes it, a point of the
        // body where it was seen.
        let moved: Vec<usize> = candidates
            .iter()
            .copied()
            .filter(|&i| hand_value(i).is_some_and(|v| v.abs() > moved_step))
            .collect();
        if !moved.is_empty() {
            let mut votes = vec![(0usize, 0usize); model.len()];
            let near = |depth: &Depth<'_>, c: &Point3| {
                camera
                    .project(c)
                    .and_then(|[u, v]| depth.at(u, v))
                    .map(|z| (z - c.z).abs() <= config.inlier_m)
            };
            for &i in moved.iter().step_by((moved.len() / 16).max(1)) {
                let (Some(w), Some(depth), Some(hv)) =
                    (world_from_camera[i], depth_of(i), hand_value(i))
                else {
                    continue;
                };
                let camera_from_world = w.inverse();
                // The hand's value is a few degrees off; the points settle it.
                let value = refine(
                    &model,
                    &axis,
                    &camera_from_world,
                    camera,
                    &depth,
                    config.inlier_m,
                    hv,
                    moved_step,
                )
                .map_or(hv, |(v, _)| v);
                let moving = camera_from_world * axis.motion(value);
                for (k, m) in model.iter().enumerate() {
                    if near(&depth, &(moving * m)) == Some(true) {
                        votes[k].0 += 1;
                    }
                    if near(&depth, &(camera_from_world * m)) == Some(true) {
                        votes[k].1 += 1;
                    }
                }
            }
            let kept: Vec<Point3> = model
                .iter()
                .zip(&votes)
                .filter(|(_, (moving, staying))| moving > staying)
                .map(|(m, _)| *m)
                .collect();
            if kept.len() >= 30 {
                model = kept;
                confirmed = true;
            }
        }
        summary.model_points = model.len();

        // 2. Every frame's joint value (relative to the model's frame) and tracked share: the
        // most likely path of values through the take (the part moves continuously; where
        // the hand holds it, near the hand), each frame's value then refined by its own
        // points alone.
        let observations: Vec<Option<(Iso3, Depth<'_>)>> =
            (0..n).map(|i| Some((world_from_camera[i]?.inverse(), depth_of(i)?))).collect();
        // Where the held frames never confirmed the model, the joint value is not followed
        // (below).
        let mut values: Vec<Option<(f64, f64)>> = if confirmed {
            let priors_of_hand: Vec<Option<f64>> =
                (0..n).map(|i| if grasping[i] { hand_value(i) } else { None }).collect();
            let times: Vec<i64> = labels.frames.iter().map(|f| f.host_ns).collect();
            let costs = PointCosts::of(&model, &axis, camera, &observations, config, split);
            let mut path = best_path(&costs, &axis, &priors_of_hand, &times);
            // The hand's values are relative to where it rested at the grasp, a few mm or
            // degrees off the part: once the path is known, its median offset from them is
            // taken out and the path found again.
            let offsets: Vec<f64> =
                (0..n).filter_map(|i| Some(path[i] - priors_of_hand[i]?)).collect();
            if let Some(offset) = median(offsets).filter(|o| o.abs() > 1e-9) {
                let shifted: Vec<Option<f64>> =
                    priors_of_hand.iter().map(|h| h.map(|v| v + offset)).collect();
                path = best_path(&costs, &axis, &shifted, &times);
            }
            (0..n)
                .map(|i| {
                    let (camera_from_world, depth) = observations[i].as_ref()?;
                    let (_, _, step) = axis.range();
                    refine(
                        &model,
                        &axis,
                        camera_from_world,
                        camera,
                        depth,
                        config.inlier_m,
                        path[i],
                        1.5 * step,
                    )
                    .filter(|(_, share)| *share >= config.min_tracked_share)
                })
                .collect()
        } else {
            vec![None; n]
        };
        // 3. The contact point at the model's pose.
        let back: Vec<Point3> = candidates
            .iter()
            .filter_map(|&i| {
                let (value, _) = values[i]?;
                Some(axis.motion(value).inverse() * pinch_world[i]?)
            })
            .collect();
        let grip = median_point(&back).unwrap_or(p_ref);
        let mut carried: Vec<Option<Point3>> =
            values.iter().map(|v| v.map(|(v, _)| axis.motion(v) * grip)).collect();
        let errors: Vec<f64> = candidates
            .iter()
            .filter_map(|&i| Some((carried[i]? - pinch_world[i]?).norm()))
            .collect();
        let tracking_error = median(errors);
        summary.tracking_error_mm = tracking_error.map(|e| e * 1e3);
        let mut accurate = tracking_error.is_some_and(|e| e <= config.max_tracking_error_m);
        summary.model_confirmed = confirmed;
        if !confirmed {
            // The held frames never showed which of the model's points move (a thin bar
            // under the fingers): the model may be mostly the static body, and a joint
            // value from it means nothing. What can still be told is that nothing moved
            // before the first grasp (each frame against the first grasping frame's view)
            // and after the last (against the last one's): there the contact point is where
            // the hand first took, and last left, the part.
            values = vec![None; n];
            carried = vec![None; n];
            let last = candidates
                .iter()
                .rev()
                .take(15)
                .filter_map(|&i| Some((i, model_of(i)?)))
                .find(|(_, m)| m.len() >= 30);
            let ends =
                [(r, Some(first_view.clone()))].into_iter().chain(last.map(|(i, m)| (i, Some(m))));
            for (which, (end, view)) in ends.enumerate() {
                let (Some(view), Some((_, grip_here)), Some(value)) =
                    (view, rest_points[which.min(1)], hand_value(end))
                else {
                    continue;
                };
                let view = thin(view, config.max_model_points);
                let range: Vec<usize> =
                    if end == r { (0..end).collect() } else { (end + 1..n).collect() };
                for i in range {
                    if grasping[i] {
                        continue;
                    }
                    let Some((camera_from_world, depth)) = observations[i].as_ref() else {
                        continue;
                    };
                    let (_, agree, seen) = score(
                        &view,
                        &Iso3::identity(),
                        camera_from_world,
                        camera,
                        depth,
                        config.inlier_m,
                    );
                    let share = if seen > 0 { agree as f64 / seen as f64 } else { 0.0 };
                    if share >= config.min_tracked_share {
                        values[i] = Some((value, share));
                        carried[i] = Some(grip_here);
                    }
                }
            }
            // The check itself is the accuracy: every model point within `inlier_m` of where
            // it was seen, in most of them.
            accurate = true;
        }
        summary.tracked_frames = values.iter().flatten().count();

        // 4 and 5. Contact, p and m.
        let first_value = values.iter().flatten().next().map(|(v, _)| *v);
        let mut contacts: Vec<Contact> = Vec::with_capacity(n);
        for i in 0..n {
            let carried_world = carried[i];
            let distance = carried_world.zip(pinch_world[i]).map(|(c, p)| (c - p).norm());
            let contact = match (distance, pinch_world[i]) {
                (_, None) => Contact {
                    held: false,
                    confidence: if values[i].is_some() { 1.0 } else { 0.5 },
                    evidence: ContactEvidence::NoHand,
                    distance_mm: None,
                    pinch: pinch[i],
                },
                (Some(d), Some(_)) => {
                    let held = d <= config.contact_m && pinch[i] >= config.min_pinch;
                    // Sure far from the thresholds, unsure at them.
                    let margin = ((d - config.contact_m).abs() / config.contact_m).min(1.0);
                    let share = values[i].map_or(0.0, |(_, s)| s);
                    Contact {
                        held,
                        confidence: (margin.max(0.2) * share.min(1.0)) as f32,
                        evidence: ContactEvidence::PartMotion,
                        distance_mm: Some((d * 1e3) as f32),
                        pinch: pinch[i],
                    }
                }
                (None, Some(_)) => Contact {
                    held: grasping[i],
                    confidence: 0.5,
                    evidence: ContactEvidence::PinchOnly,
                    distance_mm: None,
                    pinch: pinch[i],
                },
            };
            contacts.push(contact);
        }
        // A hand lost between two held frames, the part tracked all along, held on.
        let mut i = 0;
        while i < n {
            if contacts[i].evidence != ContactEvidence::NoHand {
                i += 1;
                continue;
            }
            let start = i;
            while i < n && contacts[i].evidence == ContactEvidence::NoHand {
                i += 1;
            }
            let held_around = start > 0 && i < n && contacts[start - 1].held && contacts[i].held;
            let time = |k: usize| labels.frames[k].host_ns;
            if held_around
                && time(i) - time(start - 1) <= MAX_LOST_HOLD_NS
                && (start..i).all(|k| carried[k].is_some())
            {
                for c in &mut contacts[start..i] {
                    c.held = true;
                    c.confidence = 0.5;
                    c.evidence = ContactEvidence::HeldWhileLost;
                }
            }
        }
        for (i, contact) in contacts.into_iter().enumerate() {
            let f = &mut labels.frames[i];
            let carried_world = carried[i];
            f.contact = Some(contact);
            let relative = values[i].zip(first_value).map(|((v, _), v0)| v - v0);
            if axis.prismatic {
                f.joint_mm = relative.map(|x| x * 1e3);
            } else {
                f.joint_deg = relative.map(f64::to_degrees);
            }
            let camera_from_world = world_from_camera[i].map(|w| w.inverse());
            let lost = contact.evidence == ContactEvidence::HeldWhileLost;
            let (p, source, missing) = if contact.held && !lost {
                (f.p, Some(PartPointSource::Hand), None)
            } else if camera_from_world.is_none() {
                (None, None, Some(NoPartPoint::NoPose))
            } else if values[i].is_none() {
                (None, None, Some(NoPartPoint::PartNotTracked))
            } else if !accurate {
                (None, None, Some(NoPartPoint::TrackingInaccurate))
            } else {
                let c = camera_from_world.zip(carried_world).map(|(cw, p)| cw * p);
                (c.map(|c| [c.x, c.y, c.z]), Some(PartPointSource::Carried), None)
            };
            f.p = p;
            f.m = if contact.held { p } else { None };
            f.p_source = source;
            f.p_missing = missing;
            f.p_in_image = p.map(|p| {
                let p = Point3::from(p);
                camera.project(&p).is_some_and(|[u, v]| {
                    u >= -0.5
                        && v >= -0.5
                        && u < f64::from(camera.width) - 0.5
                        && v < f64::from(camera.height) - 0.5
                })
            });
            summary.held_frames += usize::from(contact.held);
            summary.carried_frames += usize::from(source == Some(PartPointSource::Carried));
            if let Some(reason) = missing {
                *summary.no_p.entry(name_of(reason)).or_default() += 1;
            }
        }

        // 6. One prismatic axis per take, through the part's centre.
        if axis.prismatic {
            let centres = |kind: AxisCentre| -> Vec<Point3> {
                (0..n)
                    .filter_map(|i| {
                        let f = &labels.frames[i];
                        if f.axis_centre != Some(kind) {
                            return None;
                        }
                        let (a, b) = (Point3::from(f.q1?), Point3::from(f.q2?));
                        let mid = world_from_camera[i]? * Point3::from((a.coords + b.coords) / 2.0);
                        Some(axis.motion(values[i]?.0).inverse() * mid)
                    })
                    .collect()
            };
            let (mask, near) = (centres(AxisCentre::Mask), centres(AxisCentre::DepthNearPart));
            let (kind, found) = if mask.len() >= 5 {
                (AxisCentre::Mask, mask)
            } else {
                (AxisCentre::DepthNearPart, near)
            };
            if let Some(centre) = median_point(&found) {
                for i in 0..n {
                    let (Some(w), Some((value, _))) = (world_from_camera[i], values[i]) else {
                        continue;
                    };
                    let f = &mut labels.frames[i];
                    let [Some(a), Some(b)] = f.q_placed else { continue };
                    let half = (Point3::from(b) - Point3::from(a)) / 2.0;
                    let c = w.inverse() * (axis.motion(value) * centre);
                    f.q1 = Some((c - half).into());
                    f.q2 = Some((c + half).into());
                    f.axis_centre = Some(kind);
                }
            }
        }
        renormalise(labels);
        summary
    }
}

fn name_of(reason: NoPartPoint) -> String {
    reason.name().to_owned()
}

/// Every frame's normalised form again, from its box and its (new) q1, q2 and p.
fn renormalise(labels: &mut TakeLabels) {
    for f in &mut labels.frames {
        f.normalised = f.normalised_form();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_hand_value_moves_the_reference_onto_the_hand() {
        let axis = Axis {
            q: Point3::new(0.1, -0.2, 0.5),
            u: Vec3::new(1.0, 0.2, -0.1).normalize(),
            prismatic: false,
        };
        let reference = Point3::new(0.3, 0.1, 0.7);
        let moved = axis.motion(0.7) * reference;
        let v = axis.value_of(&reference, &moved);
        assert!((v - 0.7).abs() < 1e-9, "{v}");
    }
}
