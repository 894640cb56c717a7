//! Quality checks of a labelled take: each a number with a unit, a limit and a flag, in
//! words a reviewer reads, and one score (0 worst, 1 best) that orders the review queue.
//!
//! The motion checks use the frames where the interacting hand holds the part ([`holds`]:
//! the contact decision, or before the part is tracked a pinch of at least
//! [`HOLDING_PINCH`]) with p found. In the world frame (where the part
//! moves and the axis stays), p should circle the axis at a steady radius in one plane
//! (revolute) or slide parallel to it (prismatic).

use serde::Serialize;
use vrgps_geometry::{Iso3, Point3, Vec3, iso_from_parts};

use crate::align::Fill;
use crate::clock::ClockFit;
use crate::gps::{FrameLabel, TakeLabels};

/// Pinch strength at which the interacting hand counts as holding the part.
pub const HOLDING_PINCH: f32 = 0.9;

/// Pinch strength below which a hand that holds the part lets go (the labeller's contact
/// decision holds from [`HOLDING_PINCH`] down to this).
pub const RELEASE_PINCH: f32 = 0.7;

/// Whether the interacting hand holds the part in a frame: the contact decision once the
/// part is tracked ([`crate::Labeller::track_part`]), else a pinch of at least
/// [`HOLDING_PINCH`].
pub fn holds(f: &FrameLabel) -> bool {
    match f.contact {
        Some(c) => c.held,
        None => f.hand_pinch >= HOLDING_PINCH,
    }
}

/// Hand confidence below which a frame's p is doubtful (the default of
/// [`QaLimits::low_confidence`]).
pub const LOW_HAND_CONFIDENCE: f32 = 0.5;

/// Mask confidence below which a frame's segmentation is doubtful (the default of
/// [`QaLimits::low_segment_confidence`]).
pub const LOW_SEGMENT_CONFIDENCE: f32 = 0.5;

/// Why one frame's labels or segmentation cannot be trusted, each as `what:why` (the
/// names a dataset's samples carry): the head pose or the interacting hand not
/// interpolated between samples (`pose:gap`, `hand:missing`, …) or not fully tracked
/// (`pose:degraded`), the hand of low confidence, p outside the image while held, the
/// object's mask empty or of low confidence. Empty when nothing is in doubt.
pub fn frame_doubts(f: &FrameLabel, limits: &QaLimits) -> Vec<&'static str> {
    let mut doubts = Vec::new();
    doubts.extend(match f.pose {
        Fill::Interpolated => None,
        Fill::Extrapolated => Some("pose:extrapolated"),
        Fill::Gap => Some("pose:gap"),
        Fill::Missing => Some("pose:missing"),
    });
    if f.pose_degraded {
        doubts.push("pose:degraded");
    }
    doubts.extend(match f.hand {
        Fill::Interpolated => None,
        Fill::Extrapolated => Some("hand:extrapolated"),
        Fill::Gap => Some("hand:gap"),
        Fill::Missing => Some("hand:missing"),
    });
    if f.hand == Fill::Interpolated && f.hand_confidence < limits.low_confidence {
        doubts.push("hand:low_confidence");
    }
    if holds(f) && f.p.is_some() && f.p_in_image != Some(true) {
        doubts.push("p_outside_image");
    }
    if f.segment_confidence.is_some_and(|c| c < limits.low_segment_confidence) {
        doubts.push("segment:low_confidence");
    }
    doubts
}

/// Limits of the checks (the `[qa]` settings).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct QaLimits {
    /// Largest share of frames whose hand is missing, in a gap or of low confidence.
    pub max_bad_hand_share: f64,
    /// Hand confidence below this is low.
    pub low_confidence: f32,
    /// Largest share of held frames with p outside the image or behind the camera.
    pub max_p_outside_share: f64,
    /// Largest clock-fit uncertainty (a bound on its error), milliseconds: 10 ms of head
    /// turning at an ordinary 25°/s is 0.25°, 3 mm at 0.7 m.
    pub max_clock_uncertainty_ms: f64,
    /// Largest spread (standard deviation) of p's radius about a revolute axis, mm.
    pub max_radius_spread_mm: f64,
    /// Largest spread of p along a revolute axis (off its plane of rotation), mm.
    pub max_off_plane_mm: f64,
    /// Largest angle between p's motion and a prismatic axis, degrees.
    pub max_prismatic_angle_deg: f64,
    /// Smallest swept angle (revolute), degrees.
    pub min_swept_deg: f64,
    /// Smallest swept distance (prismatic), millimetres.
    pub min_swept_mm: f64,
    /// Longest stretch of held frames in which p does not move, seconds.
    pub max_static_s: f64,
    /// p moving slower than this is static, millimetres per second.
    pub static_speed_mm_s: f64,
    /// Largest share of dropped camera frames.
    pub max_dropped_share: f64,
    /// Largest share of frames whose head pose the headset did not track fully.
    pub max_head_untracked_share: f64,
    /// Shortest q1–q2 separation for a reliable axis direction, millimetres.
    pub min_axis_mm: f64,
    /// Largest share of segmented frames whose mask is empty or of low confidence.
    pub max_bad_segment_share: f64,
    /// Mask confidence below this is low.
    pub low_segment_confidence: f32,
    /// Largest share of frames with any doubt ([`frame_doubts`]).
    pub max_doubtful_share: f64,
}

impl Default for QaLimits {
    fn default() -> Self {
        QaLimits {
            max_bad_hand_share: 0.2,
            low_confidence: LOW_HAND_CONFIDENCE,
            max_p_outside_share: 0.1,
            max_clock_uncertainty_ms: 10.0,
            max_radius_spread_mm: 15.0,
            max_off_plane_mm: 15.0,
            max_prismatic_angle_deg: 15.0,
            min_swept_deg: 15.0,
            min_swept_mm: 40.0,
            max_static_s: 2.0,
            static_speed_mm_s: 5.0,
            max_dropped_share: 0.05,
            max_head_untracked_share: 0.02,
            min_axis_mm: 50.0,
            max_bad_segment_share: 0.2,
            low_segment_confidence: LOW_SEGMENT_CONFIDENCE,
            max_doubtful_share: 0.3,
        }
    }
}

/// One check.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct QaCheck {
    /// Machine name, also the flag's name (`tracking_jumps`, …).
    pub name: &'static str,
    /// The measured number (NaN when it cannot be measured, which flags it).
    pub value: f64,
    /// Its unit.
    pub unit: &'static str,
    /// The limit it is held to.
    pub limit: f64,
    /// Which side of the limit is good: `at_most` (the value may be at most the limit) or
    /// `at_least`.
    pub bound: &'static str,
    /// Outside the limit.
    pub flagged: bool,
    /// What it means, for the reviewer.
    pub explanation: String,
}

/// All checks of a take and its score.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct QaReport {
    /// The checks, in a fixed order.
    pub checks: Vec<QaCheck>,
    /// 1 with no flag, less for each (weighted by how far outside its limit), at least 0.
    pub score: f64,
}

impl QaReport {
    /// The names of the flagged checks.
    pub fn flags(&self) -> Vec<&'static str> {
        self.checks.iter().filter(|c| c.flagged).map(|c| c.name).collect()
    }
}

/// Camera frames missing from a take: the gaps in its colour frame numbers.
pub fn dropped_frames(numbers: impl Iterator<Item = u64>) -> u64 {
    let mut numbers: Vec<u64> = numbers.collect();
    numbers.sort_unstable();
    numbers.windows(2).map(|w| w[1].saturating_sub(w[0]).saturating_sub(1)).sum()
}

fn check(
    name: &'static str,
    value: f64,
    unit: &'static str,
    limit: f64,
    at_most: bool,
    explanation: String,
) -> QaCheck {
    let flagged = value.is_nan() || if at_most { value > limit } else { value < limit };
    let bound = if at_most { "at_most" } else { "at_least" };
    QaCheck { name, value, unit, limit, bound, flagged, explanation }
}

fn world(label: &FrameLabel) -> Option<Iso3> {
    label.world_from_camera.as_ref().map(iso_from_parts)
}

fn point(a: [f64; 3]) -> Point3 {
    Point3::new(a[0], a[1], a[2])
}

/// The range between the 5th and 95th percentiles: the frames as the hand arrives and
/// leaves, not yet or no longer on the part, do not count.
fn robust_range(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let at = |q: f64| s[((q * (s.len() - 1) as f64).round() as usize).min(s.len() - 1)];
    if s.is_empty() { f64::NAN } else { at(0.95) - at(0.05) }
}

fn mean_and_sd(v: &[f64]) -> (f64, f64) {
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / v.len() as f64;
    (mean, var.sqrt())
}

/// The checks of `labels`.
pub fn assess(labels: &TakeLabels, limits: &QaLimits) -> QaReport {
    let frames = &labels.frames;
    let n = frames.len().max(1) as f64;
    let mut checks = Vec::new();

    checks.push(check(
        "tracking_jumps",
        labels.pose_jumps as f64,
        "jumps",
        0.0,
        true,
        "head poses that jump 0.3 m or 30° from one to the next: the headset lost and \
         re-found its tracking, and q1 and q2 may no longer be where they were placed"
            .into(),
    ));
    checks.push(check(
        "recentred",
        f64::from(labels.recentres),
        "recentres",
        0.0,
        true,
        "the headset's tracking origin was recentred (or its boundary redrawn) during the \
         take: the room moved under q1 and q2, which were placed before it"
            .into(),
    ));
    let untracked = frames.iter().filter(|f| f.pose_degraded).count() as f64;
    checks.push(check(
        "head_tracking",
        untracked / n,
        "share of frames",
        limits.max_head_untracked_share,
        true,
        "frames whose head pose the headset did not track fully (its runtime reported the \
         head limited or lost): the camera's place in the room, and with it every label, is \
         unreliable there"
            .into(),
    ));
    let bad_hand = frames
        .iter()
        .filter(|f| f.hand != Fill::Interpolated || f.hand_confidence < limits.low_confidence)
        .count() as f64;
    checks.push(check(
        "low_hand_confidence",
        bad_hand / n,
        "share of frames",
        limits.max_bad_hand_share,
        true,
        "frames whose interacting hand was not tracked, tracked with low confidence, or in a \
         gap of the hand stream: p is unreliable there"
            .into(),
    ));
    let segmented: Vec<f32> = frames.iter().filter_map(|f| f.segment_confidence).collect();
    if !segmented.is_empty() {
        let bad = segmented.iter().filter(|c| **c < limits.low_segment_confidence).count();
        checks.push(check(
            "segmentation",
            bad as f64 / segmented.len() as f64,
            "share of frames",
            limits.max_bad_segment_share,
            true,
            "frames whose object mask is empty or doubtful (no depth, the object out of view, \
             the hand covering it): the object's points, box and a drawer's axis are \
             unreliable there"
                .into(),
        ));
    }
    let doubtful = frames.iter().filter(|f| !frame_doubts(f, limits).is_empty()).count() as f64;
    checks.push(check(
        "doubtful_frames",
        doubtful / n,
        "share of frames",
        limits.max_doubtful_share,
        true,
        "frames with any doubt (the head pose or the hand not tracked or in a gap, the hand \
         of low confidence, p outside the image while held, the object's mask empty or \
         doubtful; each sample of a dataset names its own): too many, and the take teaches \
         little that can be trusted"
            .into(),
    ));
    let held: Vec<&FrameLabel> = frames.iter().filter(|f| holds(f) && f.p.is_some()).collect();
    let outside = held.iter().filter(|f| f.p_in_image != Some(true)).count() as f64;
    checks.push(check(
        "p_outside_image",
        if held.is_empty() { f64::NAN } else { outside / held.len() as f64 },
        "share of held frames",
        limits.max_p_outside_share,
        true,
        "while the hand holds the part, p falls outside the image or behind the camera: the \
         part is out of view, or the calibration or clock is wrong"
            .into(),
    ));
    checks.push(check(
        "clock_uncertainty",
        labels.clock.map_or(f64::NAN, |c: ClockFit| c.uncertainty_ns() * 1e-6),
        "ms",
        limits.max_clock_uncertainty_ms,
        true,
        "the most the headset-to-host clock fit can be off (half the quickest exchanges' round \
         trips; no fit: no clock exchanges reached the server); head motion during that much \
         time misplaces every label"
            .into(),
    ));

    // The held trajectory of p and the axis, in the world frame.
    let mut p_world = Vec::new();
    let mut axis = None;
    for f in &held {
        let (Some(w), Some(p)) = (world(f), f.p) else { continue };
        p_world.push((f.host_ns, w * point(p)));
        if axis.is_none()
            && let (Some(a), Some(b)) = (f.q1, f.q2)
        {
            axis = Some((w * point(a), w * point(b)));
        }
    }
    if axis.is_none() {
        axis =
            frames.iter().find_map(|f| Some((world(f)? * point(f.q1?), world(f)? * point(f.q2?))));
    }
    let axis_mm = axis.map_or(f64::NAN, |(a, b)| (b - a).norm() * 1e3);
    let u = axis.and_then(|(a, b)| (b - a).try_normalize(1e-9));
    if labels.prismatic {
        let (angle, swept) = match (u, p_world.first(), p_world.last()) {
            (Some(u), Some(first), Some(last)) if p_world.len() >= 2 => {
                let along: Vec<f64> = p_world.iter().map(|(_, p)| (p - first.1).dot(&u)).collect();
                let range = robust_range(&along);
                let moved = last.1 - first.1;
                let angle = match moved.try_normalize(1e-4) {
                    Some(d) => d.dot(&u).abs().clamp(0.0, 1.0).acos().to_degrees(),
                    None => f64::NAN,
                };
                (angle, range * 1e3)
            }
            _ => (f64::NAN, f64::NAN),
        };
        checks.push(check(
            "prismatic_consistency",
            angle,
            "°",
            limits.max_prismatic_angle_deg,
            true,
            "angle between p's motion and the axis: a drawer's part point slides along q1→q2"
                .into(),
        ));
        checks.push(check(
            "swept",
            swept,
            "mm",
            limits.min_swept_mm,
            false,
            "how far the part moved along its axis while held".into(),
        ));
    } else {
        let (spread, off_plane, swept) = match (axis, u) {
            (Some((a, _)), Some(u)) if p_world.len() >= 3 => {
                let mut radii = Vec::new();
                let mut along = Vec::new();
                let mut angles = Vec::new();
                // A fixed reference direction in the plane of rotation.
                let first_off = p_world[0].1 - a - u * (p_world[0].1 - a).dot(&u);
                let e1 = first_off.try_normalize(1e-9).unwrap_or_else(|| u.cross(&Vec3::x()));
                let e2 = u.cross(&e1);
                for (_, p) in &p_world {
                    let d = p - a;
                    let h = d.dot(&u);
                    let off = d - u * h;
                    radii.push(off.norm());
                    along.push(h);
                    angles.push(off.dot(&e2).atan2(off.dot(&e1)));
                }
                // Unwrap the angles so a sweep through ±180° counts whole.
                let mut unwrapped = vec![angles[0]];
                for w in angles.windows(2) {
                    let mut d = w[1] - w[0];
                    while d > std::f64::consts::PI {
                        d -= std::f64::consts::TAU;
                    }
                    while d < -std::f64::consts::PI {
                        d += std::f64::consts::TAU;
                    }
                    unwrapped.push(unwrapped[unwrapped.len() - 1] + d);
                }
                let swept = robust_range(&unwrapped);
                (mean_and_sd(&radii).1 * 1e3, mean_and_sd(&along).1 * 1e3, swept.to_degrees())
            }
            _ => (f64::NAN, f64::NAN, f64::NAN),
        };
        checks.push(check(
            "radius_spread",
            spread,
            "mm",
            limits.max_radius_spread_mm,
            true,
            "spread of p's distance from the axis while held: a revolute part point circles \
             the axis at a steady radius, so a large spread means a misplaced axis or a hand \
             that slipped"
                .into(),
        ));
        checks.push(check(
            "off_plane",
            off_plane,
            "mm",
            limits.max_off_plane_mm,
            true,
            "spread of p along the axis while held: it should stay in one plane across the axis"
                .into(),
        ));
        checks.push(check(
            "swept",
            swept,
            "°",
            limits.min_swept_deg,
            false,
            "how far the part turned about its axis while held".into(),
        ));
    }
    // The longest stretch of held frames in which p stays put.
    let mut longest = 0.0f64;
    let mut run_start: Option<i64> = None;
    for w in p_world.windows(2) {
        let dt = (w[1].0 - w[0].0) as f64 * 1e-9;
        let speed = if dt > 0.0 { (w[1].1 - w[0].1).norm() / dt * 1e3 } else { 0.0 };
        if speed < limits.static_speed_mm_s {
            let start = *run_start.get_or_insert(w[0].0);
            longest = longest.max((w[1].0 - start) as f64 * 1e-9);
        } else {
            run_start = None;
        }
    }
    checks.push(check(
        "static",
        if p_world.is_empty() { f64::NAN } else { longest },
        "s",
        limits.max_static_s,
        true,
        "the longest time the held part did not move: a take should show the part moving".into(),
    ));
    let dropped = dropped_frames(frames.iter().map(|f| f.frame_number));
    let expected = frames.len() as f64 + dropped as f64;
    checks.push(check(
        "dropped_frames",
        if expected > 0.0 { dropped as f64 / expected } else { f64::NAN },
        "share of frames",
        limits.max_dropped_share,
        true,
        "camera frames missing from the take (gaps in the frame numbers)".into(),
    ));
    checks.push(check(
        "axis_too_short",
        axis_mm,
        "mm",
        limits.min_axis_mm,
        false,
        "distance between q1 and q2: closer than this, the usual 5 mm of placement error \
         turns the axis by 8° or more (atan(√2·σ/L))"
            .into(),
    ));
    let score = score(&checks);
    QaReport { checks, score }
}

/// 1 minus a penalty per flagged check: 0.25, plus up to 0.25 more the further outside
/// its limit it is (twice the limit, or half of it, is the full penalty); at least 0.
fn score(checks: &[QaCheck]) -> f64 {
    let mut s = 1.0;
    for c in checks.iter().filter(|c| c.flagged) {
        let excess = if c.value.is_nan() || c.limit == 0.0 {
            1.0
        } else {
            let ratio = (c.value / c.limit).abs();
            let ratio = if ratio >= 1.0 { ratio } else { 1.0 / ratio.max(1e-9) };
            (ratio - 1.0).clamp(0.0, 1.0)
        };
        s -= 0.25 + 0.25 * excess;
    }
    s.max(0.0)
}
