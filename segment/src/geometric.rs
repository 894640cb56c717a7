//! The default segmenter: geometry first, no learned model.
//!
//! Per frame, inside a region of interest around the seeds (q1, q2 and p):
//! 1. depth to points through the camera's ray table;
//! 2. the supporting surface found by RANSAC (a plane whose normal is within a tilt of the
//!    headset world's up and which lies below the seeds) and removed with everything below
//!    it; plane points whose own surface normal is not the plane's stay (the object's
//!    faces where it meets the table);
//! 3. both hands removed: each first fitted to the depth by a translation
//!    (`GeometricSegmenter::register_hand`; the simulated tracker's error is a shift of the
//!    whole hand), then every point within its bone's radius plus a margin (smaller for a
//!    fitted hand), and every pixel without depth whose ray passes that close;
//! 4. region growing from the seeds (q1's and q2's only between them along the axis) and
//!    from the previous frame's mask (eroded), across neighbours whose depths differ by
//!    less than a step that grows with depth; then the grown points clustered in 3D and
//!    only the seeds' clusters kept (`GeometricSegmenter::keep_seeded_clusters`), and for a
//!    revolute part what lies beyond the axis' ends cut;
//! 5. clean-up: holes without depth enclosed by the mask, and gaps a closing bridges, are
//!    filled (never with hand pixels or pixels whose depth says "not the object");
//! 6. optional colour refinement ([`crate::refine`], GrabCut) of pixels without depth;
//! 7. outputs: mask, points, box, contours, the moving part's centre for prismatic parts
//!    (the centroid of its face across the motion), a confidence.

use serde::{Deserialize, Serialize};
use vrgps_geometry::{Capsule, Point3, Vec3};
use vrgps_label::metrics::BoundingBox;

use crate::segmenter::{FrameInput, SegmentFlag, Segmentation, Segmenter};

/// Settings of [`GeometricSegmenter`] (the `[segment]` table of the server's config).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SegmentConfig {
    /// Nearest depth used, metres.
    pub min_depth_m: f32,
    /// Furthest depth used, metres.
    pub max_depth_m: f32,
    /// How far the object may extend beyond the seeds' spread, metres.
    pub object_margin_m: f32,
    /// Height above the supporting plane counted as on it, metres, at least...
    pub plane_threshold_m: f32,
    /// ... and at least this times the depth squared (three times the D435's noise, which
    /// grows with z², after the smoothing below), metres per square metre.
    pub plane_threshold_per_m2: f32,
    /// Radius of the window that smooths depth for the plane test and for surface
    /// normals, pixels at 848 wide.
    pub smooth_px: u32,
    /// RANSAC hypotheses per frame.
    pub plane_iterations: u32,
    /// Largest angle between the plane's normal and up, degrees.
    pub plane_max_tilt_deg: f32,
    /// Margin added to every hand bone's radius, metres (covers hand-tracking error).
    pub hand_margin_m: f32,
    /// Fit each hand's bones to the depth by a translation before removing them.
    pub register_hands: bool,
    /// Margin added to a fitted hand's bones, metres (what is left of the tracking error
    /// after the fit, and the depth's noise).
    pub registered_hand_margin_m: f32,
    /// After a hand's fit, fit each finger by its own translation (a tracker errs per
    /// finger; a hidden finger is reported where it was last seen).
    pub register_fingers: bool,
    /// Region growing steps over up to this many pixels without depth (at 848 wide) to a
    /// pixel whose depth continues the surface: black, glossy and clear surfaces lose
    /// depth in blobs.
    pub gap_px: u32,
    /// After growing, the object's points are clustered in 3D (voxels this size, metres,
    /// touching across faces, edges and corners) and only clusters the seeds are in stay:
    /// a second object that meets this one in the image, at a depth the noise blurs, is
    /// centimetres away in space. 0 turns it off.
    pub cluster_voxel_m: f32,
    /// Points a voxel needs to join a cluster (sparse voxels, from noise or flying pixels,
    /// do not bridge a gap; their pixels follow a cluster next to them).
    pub cluster_min_points: u32,
    /// A revolute part's object lies between the planes through q1 and q2 across the
    /// axis, to within this margin, metres: annotators place q1 and q2 at the hinge's ends
    /// (a lid's, a handle's pivots), and what lies beyond them (a box against the side) is
    /// not the object. 0 turns it off (for axis points placed anywhere along the axis).
    pub axis_end_margin_m: f32,
    /// A revolute part about a lying axis (a lid's, a cover's, a stapler's, a handle's):
    /// its object rises at most this far above the axis, metres, but for the part, which
    /// lies within `part_plane_m` of the half-plane from the axis through p (where the hand
    /// holds it, last held it, or first holds it). A lid's base, a book, a stapler lie
    /// below their hinge; a bucket's rim is 3 cm above its pivots. What rises higher
    /// beside them (a box against a book) is not the object. A lid's body, further, lies
    /// on one side of its hinge, no further from it than the part's rest point
    /// ([`vrgps_label::FramePrior::lid_rest`]) by `part_plane_m`: what lies behind the
    /// hinge or beyond the body (a box against a book's spine) is not the object either,
    /// at any height. 0 turns both off.
    pub above_axis_m: f32,
    /// How far the part may lie from the half-plane through its axis and p, metres: a
    /// plate's thickness, a knob's depth, p's and the axis' errors.
    pub part_plane_m: f32,
    /// Points within this distance of a seed start the region, metres.
    pub seed_radius_m: f32,
    /// Largest depth step between neighbouring pixels of one surface: this much...
    pub step_m: f32,
    /// ... plus this share of the depth.
    pub step_per_m: f32,
    /// Radius of the closing that fills gaps without depth, pixels at 848 wide (scaled
    /// with the image width).
    pub close_px: u32,
    /// Erosion of the previous mask before it seeds the next frame, pixels at 848 wide.
    pub prior_erode_px: u32,
    /// Smallest mask, as a share of the image, below which the frame counts as failed.
    pub min_mask_share: f32,
    /// Smallest share of pixels with depth in the region of interest.
    pub min_valid_share: f32,
    /// Most object points kept per frame (evenly thinned beyond it; the part's centre uses
    /// them all).
    pub max_points: usize,
    /// Refine pixels without depth by colour (GrabCut); off by default (it costs about
    /// 50 ms a frame).
    pub colour_refine: bool,
    /// Refine only when pixels without depth next to the mask are at least this share of
    /// the mask.
    pub refine_min_share: f32,
    /// The mask's rim: the pixels outside it within this distance (a square), pixels at 848
    /// wide.
    pub rim_px: u32,
    /// A mask whose rim has more than this share of pixels without depth is flagged
    /// [`SegmentFlag::DepthHoles`] and its confidence halved. 1 turns it off.
    pub max_rim_without_depth: f32,
}

impl Default for SegmentConfig {
    fn default() -> Self {
        SegmentConfig {
            min_depth_m: 0.15,
            max_depth_m: 4.0,
            object_margin_m: 0.3,
            plane_threshold_m: 0.003,
            plane_threshold_per_m2: 0.006,
            smooth_px: 2,
            plane_iterations: 120,
            plane_max_tilt_deg: 20.0,
            hand_margin_m: 0.012,
            register_hands: true,
            registered_hand_margin_m: 0.007,
            register_fingers: true,
            gap_px: 12,
            cluster_voxel_m: 0.015,
            cluster_min_points: 2,
            axis_end_margin_m: 0.02,
            above_axis_m: 0.04,
            part_plane_m: 0.03,
            seed_radius_m: 0.04,
            step_m: 0.01,
            step_per_m: 0.02,
            close_px: 3,
            prior_erode_px: 4,
            min_mask_share: 0.002,
            min_valid_share: 0.1,
            max_points: 8000,
            colour_refine: false,
            refine_min_share: 0.01,
            rim_px: 6,
            max_rim_without_depth: 0.35,
        }
    }
}

/// What a pixel of the region of interest is.
pub(crate) const INVALID: u8 = 0;
/// Hand registration (`GeometricSegmenter::register_hand`): how far from the tracked
/// bones points are sought, metres; the robust scale at the last iteration, metres; the
/// iterations; the most points used; the least cosine between a point's direction from its
/// bone and the direction to the camera; the prior's weight, in points; the fewest points
/// within the last scale for the fit to count.
const REGISTER_SEARCH_M: f64 = 0.025;
const REGISTER_SCALE_M: f64 = 0.006;
const REGISTER_ITERATIONS: usize = 8;
const REGISTER_POINTS: usize = 1500;
const REGISTER_FACING: f64 = 0.2;
const REGISTER_PRIOR_POINTS: f64 = 3.0;
const REGISTER_MIN_INLIERS: usize = 40;
/// A lost hand is still removed until its age reaches this. It ages 1 a frame, plus 1
/// when its fit to the depth finds it and [`HOLD_MISS`] when not: 45 frames (1.5 s at
/// 30 fps) of fits, or 13 frames (0.4 s) without.
const HOLD_FRAMES: u32 = 90;
/// What a frame without a fit adds to a held hand's age.
const HOLD_MISS: u32 = 6;
/// A hand of the prior within this distance of a held one (mean joint position) is it.
const SAME_HAND_M: f64 = 0.12;
/// The joints of each finger (OpenXR order), for the per-finger fit.
const FINGER_JOINTS: [std::ops::RangeInclusive<usize>; 5] =
    [2..=5, 6..=10, 11..=15, 16..=20, 21..=25];
/// How far from a finger's bones its own fit looks, metres: a finger's error beyond the
/// hand's (8 mm RMS at the tip on the simulated tracker), well short of the next finger.
const FINGER_SEARCH_M: f64 = 0.015;
/// Points that must fit a finger.
const FINGER_MIN_INLIERS: usize = 12;

/// How far an annotator may misplace q1 or q2, metres (about the simulator's 3-D RMS
/// placement error): the axis' direction is known to within twice this over its length.
const AXIS_PLACEMENT_M: f64 = 0.01;
/// How far beyond q1 or q2, along the axis, their seeds still start the region, metres.
const SEED_AXIS_END_M: f64 = 0.01;
/// How near (voxels, a cube) a cluster the previous mask holds must be to a seeded one to
/// stay: about a finger's width at 15 mm voxels.
const CLUSTER_BRIDGE_VOXELS: i64 = 2;
/// Most voxels of the clustering grid (the voxel grows beyond it).
const CLUSTER_MAX_VOXELS: usize = 1 << 22;

const FREE: u8 = 1;
const REMOVED: u8 = 2;
const HAND: u8 = 3;
pub(crate) const OBJECT: u8 = 4;
/// On the supporting plane (a closing of the mask may take it back: noise on a thin
/// object's top reaches down to the plane).
const PLANE: u8 = 5;

/// A plane `normal · x = offset`, the normal pointing up (towards the seeds).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Plane {
    normal: Vec3,
    offset: f64,
}

impl Plane {
    fn height(&self, p: &Point3) -> f64 {
        self.normal.dot(&p.coords) - self.offset
    }
}

/// A voxel's cluster (1-based) once labelled: clustering stores `u32::MAX - label` over
/// the voxel's point count, which stays far below.
fn voxel_cluster(v: u32) -> Option<usize> {
    (v > u32::MAX / 2).then(|| (u32::MAX - v) as usize)
}

/// A pixel rectangle `[x0, x1) × [y0, y1)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Rect {
    pub(crate) x0: usize,
    pub(crate) y0: usize,
    pub(crate) x1: usize,
    pub(crate) y1: usize,
}

impl Rect {
    fn width(&self) -> usize {
        self.x1 - self.x0
    }

    fn height(&self) -> usize {
        self.y1 - self.y0
    }

    /// This rectangle grown by `by` pixels on every side, kept within `within`.
    fn grown(&self, by: usize, within: Rect) -> Rect {
        Rect {
            x0: self.x0.saturating_sub(by).max(within.x0),
            y0: self.y0.saturating_sub(by).max(within.y0),
            x1: (self.x1 + by).min(within.x1),
            y1: (self.y1 + by).min(within.y1),
        }
    }
}

/// The geometric segmenter; keeps the previous frame's mask and plane.
#[derive(Debug, Clone, Default)]
pub struct GeometricSegmenter {
    config: SegmentConfig,
    previous: Option<(u32, u32, Vec<u8>)>,
    plane: Option<Plane>,
    /// The hands removed in recent frames (their bones as removed, and frames since their
    /// tracking last gave them): a hand the tracker loses for a moment is still there.
    held_hands: Vec<(Vec<Capsule>, u32)>,
    rng: u64,
    // Scratch, reused from frame to frame.
    z: Vec<f32>,
    /// Depth smoothed over valid neighbours (0 without depth).
    smooth: Vec<f32>,
    state: Vec<u8>,
    stack: Vec<u32>,
    /// Points per voxel, then each voxel's cluster (clustering's scratch).
    voxels: Vec<u32>,
    /// Each voxel's points' cluster once found, `u32::MAX` not yet (clustering's scratch).
    voxel_clusters: Vec<u32>,
}

impl GeometricSegmenter {
    /// A segmenter with these settings.
    pub fn new(config: SegmentConfig) -> GeometricSegmenter {
        GeometricSegmenter { config, ..Default::default() }
    }

    /// The settings.
    pub fn config(&self) -> &SegmentConfig {
        &self.config
    }

    /// Each pixel's class in the last frame (0 no depth, 1 free, 2 removed, 3 hand,
    /// 4 object, 5 plane), for tuning.
    #[doc(hidden)]
    pub fn last_classes(&self) -> &[u8] {
        &self.state
    }
}

impl Segmenter for GeometricSegmenter {
    fn reset(&mut self) {
        self.previous = None;
        self.plane = None;
        self.held_hands.clear();
    }

    fn segment(&mut self, frame: &FrameInput<'_>) -> Segmentation {
        let seg = self.segment_frame(frame);
        self.previous = (!seg.mask.is_empty()).then(|| (seg.width, seg.height, seg.mask.clone()));
        seg
    }
}

/// A vector's components as `f32`, for the per-pixel loops.
fn f32s(v: &Vec3) -> [f32; 3] {
    [v.x as f32, v.y as f32, v.z as f32]
}

/// A point from a pixel's ray and depth.
#[inline]
fn point(ray: [f32; 2], z: f32) -> Point3 {
    Point3::new(f64::from(ray[0] * z), f64::from(ray[1] * z), f64::from(z))
}

impl GeometricSegmenter {
    fn segment_frame(&mut self, frame: &FrameInput<'_>) -> Segmentation {
        let cfg = self.config;
        let camera = frame.camera;
        let (w, h) = (camera.width as usize, camera.height as usize);
        let (width, height) = (camera.width, camera.height);
        let n = w * h;
        if frame.depth.len() != n
            || frame.rays.width != camera.width
            || frame.rays.height != camera.height
            || frame.colour.is_some_and(|c| c.len() != 3 * n)
            || frame.depth_scale_m.is_nan()
            || frame.depth_scale_m <= 0.0
        {
            return Segmentation::failed(width, height, SegmentFlag::BadInput);
        }
        let prior = frame.prior;
        // Seeds in front of the camera and inside the image.
        let in_view: Vec<(Point3, [usize; 2])> = prior
            .seeds
            .iter()
            .filter(|s| s.z > f64::from(cfg.min_depth_m) && s.iter().all(|v| v.is_finite()))
            .filter_map(|s| {
                let [u, v] = camera.project(s)?;
                let inside = u >= 0.0 && v >= 0.0 && u < w as f64 && v < h as f64;
                inside.then_some((*s, [u as usize, v as usize]))
            })
            .collect();
        if in_view.is_empty() {
            return Segmentation::failed(width, height, SegmentFlag::OutOfView);
        }
        let centre = Point3::from(
            in_view.iter().map(|(s, _)| s.coords).sum::<Vec3>() / in_view.len() as f64,
        );
        let spread = in_view.iter().map(|(s, _)| (s - centre).norm()).fold(0.0, f64::max);
        let radius = spread + f64::from(cfg.object_margin_m);
        let roi = roi_of(frame, &centre, radius);
        let scale_px = w as f64 / 848.0;

        // 1. Depth to points (z only; x and y come from the rays when needed).
        self.z.clear();
        self.z.resize(n, 0.0);
        self.state.clear();
        self.state.resize(n, INVALID);
        let (zmin, zmax) = (cfg.min_depth_m, cfg.max_depth_m);
        let mut valid = 0usize;
        let r2 = (radius * radius) as f32;
        let c32 = [centre.x as f32, centre.y as f32, centre.z as f32];
        for y in roi.y0..roi.y1 {
            for x in roi.x0..roi.x1 {
                let i = y * w + x;
                let z = f32::from(frame.depth[i]) * frame.depth_scale_m;
                if z < zmin || z > zmax {
                    continue;
                }
                self.z[i] = z;
                valid += 1;
                let [rx, ry] = frame.rays.rays[i];
                let (dx, dy, dz) = (rx * z - c32[0], ry * z - c32[1], z - c32[2]);
                let inside = dx * dx + dy * dy + dz * dz <= r2;
                self.state[i] = if inside { FREE } else { REMOVED };
            }
        }
        let roi_area = roi.width() * roi.height();
        if (valid as f32) < cfg.min_valid_share * roi_area as f32 {
            return Segmentation::failed(width, height, SegmentFlag::NoDepth);
        }

        let smooth_r = ((f64::from(cfg.smooth_px) * scale_px).round() as usize).max(1);
        self.smooth_depth(roi, w, smooth_r);

        // 2. The supporting plane.
        let mut flags = Vec::new();
        let plane = self.support_plane(frame, roi, &in_view);
        self.plane = plane;
        match plane {
            Some(plane) => self.remove_plane(frame, roi, &plane),
            None => flags.push(SegmentFlag::NoSupport),
        }

        // 3. The hands.
        let hand_px = self.remove_hands(frame, roi);

        // 4. Region growing from the seeds and the previous mask.
        let have_previous = self
            .previous
            .as_ref()
            .is_some_and(|(pw, ph, prev)| (*pw, *ph) == (width, height) && prev.contains(&1));
        let mut sources = 0usize;
        let mut seeded = 0usize;
        self.stack.clear();
        let axis_seeds = prior.seeds.len() - usize::from(prior.p.is_some());
        let axis = (axis_seeds == 2 && (prior.seeds[1] - prior.seeds[0]).norm() > 0.02)
            .then(|| (prior.seeds[0], prior.seeds[1]));
        for (s, [u, v]) in &in_view {
            sources += 1;
            let r = f64::from(cfg.seed_radius_m);
            let r_px = (camera.fx * r / s.z).ceil() as usize + 1;
            let before = self.stack.len();
            // A seed on the axis starts the region only between q1 and q2 along it: what
            // touches the object beyond the axis' end (a box against the side a lid's hinge
            // or a handle's pivot ends on) is not the object.
            let along = axis.filter(|(q1, q2)| s == q1 || s == q2);
            for y in v.saturating_sub(r_px)..(v + r_px + 1).min(h) {
                for x in u.saturating_sub(r_px)..(u + r_px + 1).min(w) {
                    let i = y * w + x;
                    if self.state[i] != FREE {
                        continue;
                    }
                    let x3 = point(frame.rays.rays[i], self.z[i]);
                    let between = along.is_none_or(|(q1, q2)| {
                        let axis = q2 - q1;
                        let t = (x3 - q1).dot(&axis) / axis.norm_squared();
                        let margin = SEED_AXIS_END_M / axis.norm();
                        (-margin..=1.0 + margin).contains(&t)
                    });
                    if (x3 - s).norm() <= r && between {
                        self.stack.push(i as u32);
                    }
                }
            }
            // A seed hidden behind a surface (a drawer's axis inside its cabinet) is
            // consistent with the frame. With no previous mask to start from, the surface
            // hiding it (the object's front) starts the region: before the hand reaches the
            // part, p is in the air and a drawer's axis inside it, and nothing else would.
            let hidden = self.z[v * w + u] > 0.0 && f64::from(self.z[v * w + u]) < s.z - r;
            if hidden && self.stack.len() == before && !have_previous {
                for y in v.saturating_sub(r_px)..(v + r_px + 1).min(h) {
                    for x in u.saturating_sub(r_px)..(u + r_px + 1).min(w) {
                        let i = y * w + x;
                        if self.state[i] == FREE
                            && self.z[i] > 0.0
                            && f64::from(self.z[i]) < s.z - r
                        {
                            self.stack.push(i as u32);
                        }
                    }
                }
            }
            seeded += usize::from(self.stack.len() > before || hidden);
        }
        // The seeds' own pixels come first on the stack; the previous mask's follow.
        let from_seeds = self.stack.len();
        let mut iou_prev = None;
        if let Some((pw, ph, prev)) = &self.previous
            && (*pw, *ph) == (width, height)
        {
            sources += 1;
            let before = self.stack.len();
            let e = ((cfg.prior_erode_px as f64 * scale_px).round() as usize).max(1);
            for y in roi.y0.max(e)..roi.y1.min(h - e) {
                for x in roi.x0.max(e)..roi.x1.min(w - e) {
                    let i = y * w + x;
                    if self.state[i] == FREE
                        && prev[i] == 1
                        && prev[i - e] == 1
                        && prev[i + e] == 1
                        && prev[i - e * w] == 1
                        && prev[i + e * w] == 1
                    {
                        self.stack.push(i as u32);
                    }
                }
            }
            seeded += usize::from(self.stack.len() > before);
            iou_prev = Some(());
        }
        let gap = (f64::from(cfg.gap_px) * scale_px).round() as usize;
        let seed_pixels = self.stack[..from_seeds].to_vec();
        self.grow(roi, w, gap);
        if cfg.cluster_voxel_m > 0.0 {
            self.keep_seeded_clusters(frame, roi, &seed_pixels);
        }
        if cfg.axis_end_margin_m > 0.0
            && prior.motion_dir.is_none()
            && let Some((q1, q2)) = axis
        {
            self.cut_beyond_axis_ends(frame, roi, &q1, &q2, f64::from(cfg.axis_end_margin_m));
        }
        if cfg.above_axis_m > 0.0
            && prior.motion_dir.is_none()
            && let (Some((q1, q2)), Some(p), Some(up)) = (axis, prior.part_point, prior.up)
        {
            self.cut_above_lying_axis(frame, roi, [&q1, &q2, &p], prior.lid_rest.as_ref(), &up);
        }

        // 5. Clean-up.
        let close = ((f64::from(cfg.close_px) * scale_px).round() as usize).max(1);
        // Only the mask's box (grown by the closing's radius) can change.
        if let Some(b) = self.object_bounds(roi, w) {
            let grown = b.grown(close + 1, roi);
            self.fill_enclosed(grown, w);
            self.close_gaps(grown, w, close);
            self.fill_edge_holes(grown, w);
        }

        // 6. Colour refinement where depth is missing.
        if cfg.colour_refine
            && let Some(colour) = frame.colour
        {
            crate::refine::refine_by_colour(
                colour,
                &self.z,
                w,
                roi,
                &mut self.state,
                cfg.refine_min_share,
            );
        }

        // 7. Outputs.
        let mut mask = vec![0u8; n];
        let mut pixels = 0usize;
        let mut points = Vec::new();
        for y in roi.y0..roi.y1 {
            for x in roi.x0..roi.x1 {
                let i = y * w + x;
                if self.state[i] == OBJECT {
                    mask[i] = 1;
                    pixels += 1;
                    if self.z[i] > 0.0 {
                        let [rx, ry] = frame.rays.rays[i];
                        let z = self.z[i];
                        points.push([rx * z, ry * z, z]);
                    }
                }
            }
        }
        let min_px = (cfg.min_mask_share * n as f32) as usize;
        if pixels < min_px.max(1) {
            let flag =
                if hand_px > min_px { SegmentFlag::HandCovers } else { SegmentFlag::TooSmall };
            let mut failed = Segmentation::failed(width, height, flag);
            failed.flags.extend(flags);
            return failed;
        }
        let consistency = match (&self.previous, iou_prev) {
            (Some((_, _, prev)), Some(())) => iou(prev, &mask),
            _ => 1.0,
        };
        let support = seeded as f32 / sources.max(1) as f32;
        let mut confidence = support * (0.4 + 0.6 * consistency);
        if !flags.is_empty() {
            confidence *= 0.5;
        }
        // A hand bigger than the object in view hides much of it.
        if hand_px > pixels {
            flags.push(SegmentFlag::HandCovers);
            confidence *= 0.5;
        }
        let rim = ((f64::from(cfg.rim_px) * scale_px).round() as usize).max(1);
        if cfg.max_rim_without_depth < 1.0
            && self.rim_without_depth(roi, w, rim) > cfg.max_rim_without_depth
        {
            flags.push(SegmentFlag::DepthHoles);
            confidence *= 0.5;
        }
        let part_centre = match (prior.motion_dir, prior.p) {
            (Some(dir), Some(p)) => self.part_centre(frame, roi, &dir, &p),
            _ => None,
        };
        if points.len() > cfg.max_points.max(1) {
            let keep = points.len().div_ceil(cfg.max_points.max(1));
            points = points.into_iter().step_by(keep).collect();
        }
        // Percentiles of the evenly thinned points are the whole set's, to well within a
        // millimetre.
        let object_box = robust_box(&points);
        let contours = crate::contour::contours(&mask, width, height).unwrap_or_default();
        Segmentation {
            width,
            height,
            mask,
            pixels,
            points,
            object_box,
            part_centre,
            contours,
            confidence: confidence.clamp(0.0, 1.0),
            flags,
        }
    }

    /// RANSAC for the supporting plane among the region's free points: horizontal within the
    /// tilt (when up is known) and below every seed. The previous frame's plane is the first
    /// hypothesis.
    fn support_plane(
        &mut self,
        frame: &FrameInput<'_>,
        roi: Rect,
        seeds: &[(Point3, [usize; 2])],
    ) -> Option<Plane> {
        let cfg = self.config;
        let w = frame.camera.width as usize;
        let up = frame.prior.up;
        let lowest =
            up.map(|up| seeds.iter().map(|(s, _)| up.dot(&s.coords)).fold(f64::MAX, f64::min));
        // Sample points on a grid of at most about 4000.
        let area = roi.width() * roi.height();
        let stride = ((area as f64 / 4000.0).sqrt().ceil() as usize).max(1);
        let mut samples: Vec<Point3> = Vec::with_capacity(4096);
        for y in (roi.y0..roi.y1).step_by(stride) {
            for x in (roi.x0..roi.x1).step_by(stride) {
                let i = y * w + x;
                // Only points near the object (a floor or wall far away can outnumber the
                // table the object stands on).
                if self.state[i] == FREE && self.smooth[i] > 0.0 {
                    let p = point(frame.rays.rays[i], self.smooth[i]);
                    // The support is below the seeds (a little slack for the lowest one).
                    if let (Some(up), Some(low)) = (up, lowest)
                        && up.dot(&p.coords) > low + 0.03
                    {
                        continue;
                    }
                    samples.push(p);
                }
            }
        }
        if samples.len() < 3 {
            return None;
        }
        let (thr0, per_m2) =
            (f64::from(cfg.plane_threshold_m), f64::from(cfg.plane_threshold_per_m2));
        let on = |plane: &Plane, p: &Point3| plane.height(p).abs() <= thr0.max(per_m2 * p.z * p.z);
        let cos_tilt = f64::from(cfg.plane_max_tilt_deg).to_radians().cos();
        let acceptable = |plane: &Plane| {
            if let Some(up) = up
                && plane.normal.dot(&up) < cos_tilt
            {
                return false;
            }
            seeds.iter().all(|(s, _)| plane.height(s) > -0.02)
        };
        let orient = |normal: Vec3, through: &Point3| {
            // Point the normal at the seeds (or up).
            let towards = up.unwrap_or_else(|| seeds[0].0 - through);
            let normal = if normal.dot(&towards) < 0.0 { -normal } else { normal };
            Plane { normal, offset: normal.dot(&through.coords) }
        };
        let score = |plane: &Plane| samples.iter().filter(|p| on(plane, p)).count();
        let mut best: Option<(usize, Plane)> = None;
        if let Some(prev) = self.plane
            && acceptable(&prev)
        {
            best = Some((score(&prev), prev));
        }
        let m = samples.len() as u64;
        for _ in 0..cfg.plane_iterations {
            let mut pick = || (splitmix(&mut self.rng) % m) as usize;
            let (a, b, c) = (samples[pick()], samples[pick()], samples[pick()]);
            let Some(normal) = (b - a).cross(&(c - a)).try_normalize(1e-12) else { continue };
            let plane = orient(normal, &a);
            if !acceptable(&plane) {
                continue;
            }
            let s = score(&plane);
            if best.is_none_or(|(b, _)| s > b) {
                best = Some((s, plane));
            }
        }
        let (count, plane) = best?;
        if count < 30 {
            return None;
        }
        // Least squares through the inliers.
        let inliers: Vec<&Point3> = samples.iter().filter(|p| on(&plane, p)).collect();
        let mean = inliers.iter().map(|p| p.coords).sum::<Vec3>() / inliers.len() as f64;
        let cov = inliers.iter().fold(nalgebra::Matrix3::zeros(), |acc, p| {
            let d = p.coords - mean;
            acc + d * d.transpose()
        });
        let eig = nalgebra::SymmetricEigen::new(cov);
        let k = eig.eigenvalues.imin();
        let refined = orient(eig.eigenvectors.column(k).into_owned(), &Point3::from(mean));
        Some(if acceptable(&refined) { refined } else { plane })
    }

    /// Marks the plane's points and everything below it, by the smoothed depth's height.
    fn remove_plane(&mut self, frame: &FrameInput<'_>, roi: Rect, plane: &Plane) {
        let w = frame.camera.width as usize;
        let (thr, per_m2) = (self.config.plane_threshold_m, self.config.plane_threshold_per_m2);
        let n = [plane.normal.x as f32, plane.normal.y as f32, plane.normal.z as f32];
        let offset = plane.offset as f32;
        for y in roi.y0..roi.y1 {
            for x in roi.x0..roi.x1 {
                let i = y * w + x;
                let zs = self.smooth[i];
                if self.state[i] != FREE || zs <= 0.0 {
                    continue;
                }
                let [rx, ry] = frame.rays.rays[i];
                // Height of the point on the ray at depth z: z · (n · ray) − offset.
                let along = n[0] * rx + n[1] * ry + n[2];
                let limit = thr.max(per_m2 * zs * zs);
                let smoothed = zs * along - offset;
                // Next to the object the window mixes in its heights and lifts table pixels
                // off the plane, so a pixel's own height on the plane is enough too (the
                // closing takes back object pixels that noise brought down to it).
                let own = self.z[i] * along - offset;
                if smoothed < -limit {
                    self.state[i] = REMOVED;
                } else if smoothed <= limit || own <= limit {
                    self.state[i] = PLANE;
                }
            }
        }
    }

    /// The mean depth of the valid pixels in a `(2r+1)²` window about each pixel of `roi`.
    fn smooth_depth(&mut self, roi: Rect, w: usize, r: usize) {
        let (rw, rh) = (roi.width(), roi.height());
        let mut z = Vec::with_capacity(rw * rh);
        let mut valid = Vec::with_capacity(rw * rh);
        for y in roi.y0..roi.y1 {
            let row = &self.z[y * w + roi.x0..y * w + roi.x1];
            z.extend_from_slice(row);
            valid.extend(row.iter().map(|&v| if v > 0.0 { 1.0f32 } else { 0.0 }));
        }
        let sums = box_sums(&z, rw, rh, r);
        let counts = box_sums(&valid, rw, rh, r);
        self.smooth.clear();
        self.smooth.resize(self.z.len(), 0.0);
        for y in 0..rh {
            for x in 0..rw {
                let k = y * rw + x;
                if z[k] > 0.0 {
                    self.smooth[(roi.y0 + y) * w + roi.x0 + x] = sums[k] / counts[k];
                }
            }
        }
    }

    /// The surface normal at pixel `(x, y)` from its neighbours `k` pixels away, when they
    /// have depth.
    fn normal_at(&self, frame: &FrameInput<'_>, x: usize, y: usize, k: usize) -> Option<Vec3> {
        let w = frame.camera.width as usize;
        let h = frame.camera.height as usize;
        if x < k || y < k || x + k >= w || y + k >= h {
            return None;
        }
        let at = |xx: usize, yy: usize| {
            let i = yy * w + xx;
            (self.smooth[i] > 0.0).then(|| point(frame.rays.rays[i], self.smooth[i]))
        };
        let (l, r, u, d) = (at(x - k, y)?, at(x + k, y)?, at(x, y - k)?, at(x, y + k)?);
        (r - l).cross(&(d - u)).try_normalize(1e-12)
    }

    /// The translation that fits one hand's bones to the depth: Gauss–Newton on the
    /// distance of the depth points from the bones' surfaces, with a robust weight whose
    /// scale shrinks from `REGISTER_SEARCH_M` to `REGISTER_SCALE_M`. Only points on a
    /// bone's camera-facing side count (what the camera can see of a hand); the surface a
    /// finger rests on lies on its far side. `None` when too few points fit.
    fn register_hand(&self, frame: &FrameInput<'_>, roi: Rect, bones: &[Capsule]) -> Option<Vec3> {
        self.register_bones(frame, roi, bones, REGISTER_SEARCH_M, REGISTER_MIN_INLIERS)
    }

    /// [`Self::register_hand`] for any set of bones, within `search` of them, needing
    /// `min_inliers` points that fit.
    fn register_bones(
        &self,
        frame: &FrameInput<'_>,
        roi: Rect,
        bones: &[Capsule],
        search: f64,
        min_inliers: usize,
    ) -> Option<Vec3> {
        let camera = frame.camera;
        let w = camera.width as usize;
        // The hand's pixel box, grown by the search radius.
        let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for bone in bones {
            let r = bone.radius_m + search;
            let near = bone.a.z.min(bone.b.z) - r;
            if near < f64::from(self.config.min_depth_m) * 0.5 {
                return None;
            }
            let (Some(pa), Some(pb)) = (camera.project(&bone.a), camera.project(&bone.b)) else {
                return None;
            };
            let pad = camera.fx.max(camera.fy) * r / near + 1.0;
            x0 = x0.min(pa[0].min(pb[0]) - pad);
            x1 = x1.max(pa[0].max(pb[0]) + pad + 1.0);
            y0 = y0.min(pa[1].min(pb[1]) - pad);
            y1 = y1.max(pa[1].max(pb[1]) + pad + 1.0);
        }
        let clamp_x = |v: f64| (v.max(roi.x0 as f64) as usize).min(roi.x1);
        let clamp_y = |v: f64| (v.max(roi.y0 as f64) as usize).min(roi.y1);
        let (x0, x1, y0, y1) = (clamp_x(x0), clamp_x(x1), clamp_y(y0), clamp_y(y1));
        if x1 <= x0 || y1 <= y0 {
            return None;
        }
        // At most about REGISTER_POINTS points near the bones, evenly spaced.
        let area = (x1 - x0) * (y1 - y0);
        let stride = ((area as f64 / REGISTER_POINTS as f64).sqrt().ceil() as usize).max(1);
        let mut points = Vec::new();
        for y in (y0..y1).step_by(stride) {
            for x in (x0..x1).step_by(stride) {
                let i = y * w + x;
                if self.z[i] <= 0.0 {
                    continue;
                }
                let q = point(frame.rays.rays[i], self.z[i]);
                let near = bones.iter().any(|b| b.segment_distance(&q) <= b.radius_m + search);
                if near {
                    points.push(q);
                }
            }
        }
        let mut offset = Vec3::zeros();
        let mut inliers = 0usize;
        for k in 0..REGISTER_ITERATIONS {
            let t = k as f64 / (REGISTER_ITERATIONS - 1) as f64;
            let scale = search * (REGISTER_SCALE_M / search).powf(t);
            let (mut a, mut b) = (nalgebra::Matrix3::<f64>::zeros(), Vec3::zeros());
            inliers = 0;
            for q in &points {
                let moved = q - offset;
                // The nearest bone's surface (each distance taken once).
                let Some((c, r, _)) = bones
                    .iter()
                    .map(|bone| {
                        let c = bone.closest_point(&moved);
                        (c, bone.radius_m, (moved - c).norm() - bone.radius_m)
                    })
                    .min_by(|x, y| x.2.total_cmp(&y.2))
                else {
                    continue;
                };
                let v = moved - c;
                let d = v.norm();
                if d < 1e-6 {
                    continue;
                }
                let n = v / d;
                // The camera is at the origin: the side of the bone facing it.
                let towards_camera = -(c.coords + offset) / (c.coords + offset).norm();
                if n.dot(&towards_camera) < REGISTER_FACING {
                    continue;
                }
                let e = d - r;
                if e.abs() >= scale {
                    continue;
                }
                let u = e / scale;
                let weight = (1.0 - u * u).powi(2);
                a += weight * n * n.transpose();
                b += weight * n * e;
                inliers += usize::from(e.abs() < REGISTER_SCALE_M);
            }
            // A weak pull towards the tracked position, so directions the points do not
            // constrain stay where tracking put them.
            let prior = REGISTER_PRIOR_POINTS;
            a += nalgebra::Matrix3::identity() * prior;
            b -= offset * prior;
            let step = a.lu().solve(&b)?;
            offset += step;
            if offset.norm() > 2.0 * search {
                return None;
            }
        }
        (inliers >= min_inliers).then_some(offset)
    }

    /// After the whole hand's fit, each finger's own: a tracker errs per finger, most at
    /// the tips, and a frozen finger is where it was last seen. A finger whose points do
    /// not fit keeps the hand's offset.
    fn register_fingers(&self, frame: &FrameInput<'_>, roi: Rect, bones: &mut [Capsule]) {
        if bones.len() != vrgps_label::HAND_BONES.len() {
            return;
        }
        for joints in FINGER_JOINTS {
            let members: Vec<usize> = vrgps_label::HAND_BONES
                .iter()
                .enumerate()
                .filter(|(_, (a, b))| joints.contains(a) && joints.contains(b))
                .map(|(k, _)| k)
                .collect();
            let finger: Vec<Capsule> = members.iter().map(|&k| bones[k]).collect();
            if let Some(offset) =
                self.register_bones(frame, roi, &finger, FINGER_SEARCH_M, FINGER_MIN_INLIERS)
            {
                for &k in &members {
                    bones[k] = bones[k].translated(&offset);
                }
            }
        }
    }

    /// Marks the hands' pixels; returns how many.
    fn remove_hands(&mut self, frame: &FrameInput<'_>, roi: Rect) -> usize {
        let camera = frame.camera;
        let w = camera.width as usize;
        let mut count = 0;
        let mut moved = Vec::with_capacity(frame.prior.hands.len());
        let centre = |bones: &[Capsule]| {
            bones.iter().map(|b| b.a.coords).sum::<Vec3>() / bones.len().max(1) as f64
        };
        // The hands the tracker lost since: removed where they were last, for a moment.
        let mut held: Vec<(Vec<Capsule>, u32)> =
            std::mem::take(&mut self.held_hands)
                .into_iter()
                .filter(|(bones, age)| {
                    *age < HOLD_FRAMES
                        && frame.prior.hands.iter().all(|h| {
                            h.is_empty() || (centre(h) - centre(bones)).norm() > SAME_HAND_M
                        })
                })
                .map(|(bones, age)| (bones, age + 1))
                .collect();
        let mut hands: Vec<(Vec<Capsule>, bool)> =
            frame.prior.hands.iter().map(|h| (h.clone(), true)).collect();
        hands.extend(held.iter().map(|(bones, _)| (bones.clone(), false)));
        let mut now_held = Vec::new();
        let mut held_seen = 0usize;
        // Each hand fitted to the depth where it can be, with the smaller margin then.
        for (hand, tracked) in &hands {
            let fitted = if self.config.register_hands {
                self.register_hand(frame, roi, hand)
            } else {
                None
            };
            if !tracked {
                held[held_seen].1 += if fitted.is_some() { 1 } else { HOLD_MISS };
            }
            let bones: Vec<Capsule> = match fitted {
                Some(offset) => {
                    let mut bones: Vec<Capsule> =
                        hand.iter().map(|b| b.translated(&offset)).collect();
                    if self.config.register_fingers {
                        self.register_fingers(frame, roi, &mut bones);
                    }
                    moved.extend(bones.iter().map(|b| (*b, self.config.registered_hand_margin_m)));
                    bones
                }
                None => {
                    moved.extend(hand.iter().map(|b| (*b, self.config.hand_margin_m)));
                    hand.clone()
                }
            };
            if *tracked {
                now_held.push((bones, 0));
            } else {
                // A held hand follows its fit (held hands come after the tracked ones).
                held[held_seen].0 = bones;
                held_seen += 1;
            }
        }
        now_held.extend(held);
        self.held_hands = now_held;
        for (bone, margin) in &moved {
            let margin = f64::from(*margin);
            let r = bone.radius_m + margin;
            // The bone's pixel box: its ends projected, grown by its radius at the nearer end.
            let near = bone.a.z.min(bone.b.z) - r;
            if near < f64::from(self.config.min_depth_m) * 0.5 {
                continue;
            }
            let (Some(pa), Some(pb)) = (camera.project(&bone.a), camera.project(&bone.b)) else {
                continue;
            };
            let pad = camera.fx.max(camera.fy) * r / near + 1.0;
            let clamp_x = |v: f64| (v.max(roi.x0 as f64) as usize).min(roi.x1);
            let clamp_y = |v: f64| (v.max(roi.y0 as f64) as usize).min(roi.y1);
            let (x0, x1) = (clamp_x(pa[0].min(pb[0]) - pad), clamp_x(pa[0].max(pb[0]) + pad + 1.0));
            let (y0, y1) = (clamp_y(pa[1].min(pb[1]) - pad), clamp_y(pa[1].max(pb[1]) + pad + 1.0));
            for y in y0..y1 {
                for x in x0..x1 {
                    let i = y * w + x;
                    let inside = match self.state[i] {
                        HAND => continue,
                        INVALID => {
                            let [rx, ry] = frame.rays.rays[i];
                            bone.ray_distance(&Vec3::new(f64::from(rx), f64::from(ry), 1.0)) <= r
                        }
                        _ => bone.contains(&point(frame.rays.rays[i], self.z[i]), margin),
                    };
                    if inside {
                        self.state[i] = HAND;
                        count += 1;
                    }
                }
            }
        }
        count
    }

    /// Grows the object from the pixels on the stack across depth-continuous neighbours.
    fn grow(&mut self, roi: Rect, w: usize, gap: usize) {
        let (step, per_m) = (self.config.step_m, self.config.step_per_m);
        for &i in &self.stack {
            self.state[i as usize] = OBJECT;
        }
        let (x_lo, x_hi, y_lo, y_hi) =
            (roi.x0 as isize, roi.x1 as isize, roi.y0 as isize, roi.y1 as isize);
        while let Some(i) = self.stack.pop() {
            let i = i as usize;
            let (x, y) = ((i % w) as isize, (i / w) as isize);
            let z = self.z[i];
            let tol = step + per_m * z;
            for (dx, dy) in [(-1isize, 0isize), (1, 0), (0, -1), (0, 1)] {
                // Up to `gap` pixels without depth may lie between: the step allowed
                // grows with the gap (a surface sloping away keeps its slope).
                for k in 1..=gap as isize + 1 {
                    let (nx, ny) = (x + dx * k, y + dy * k);
                    if nx < x_lo || nx >= x_hi || ny < y_lo || ny >= y_hi {
                        break;
                    }
                    let j = ny as usize * w + nx as usize;
                    if self.state[j] == FREE && self.z[j] > 0.0 {
                        if (self.z[j] - z).abs() <= tol * k as f32 {
                            self.state[j] = OBJECT;
                            self.stack.push(j as u32);
                            // The pixels stepped over are the surface's too.
                            for m in 1..k {
                                let g = (y + dy * m) as usize * w + (x + dx * m) as usize;
                                self.state[g] = OBJECT;
                            }
                        }
                        break;
                    }
                    // Only pixels without depth that nothing else has claimed are stepped
                    // over (never a hand's, never the plane's).
                    if !(self.state[j] == INVALID || (self.state[j] == FREE && self.z[j] <= 0.0)) {
                        break;
                    }
                }
            }
        }
    }

    /// Clusters the object's points and the hands' in 3D (a hand holding a part joins it
    /// to what it holds) and keeps the clusters that `seed_pixels` are in, and those
    /// mostly inside the previous mask that are near a kept one or border a hand in front
    /// of them; the other object pixels with depth are free again. Nothing changes when
    /// no seed's point is in a cluster, or there is one cluster.
    fn keep_seeded_clusters(&mut self, frame: &FrameInput<'_>, roi: Rect, seed_pixels: &[u32]) {
        let w = frame.camera.width as usize;
        let at = |i: usize| {
            let [rx, ry] = frame.rays.rays[i];
            let z = self.z[i];
            [rx * z, ry * z, z]
        };
        // The points: object and hand pixels with depth.
        let mut members: Vec<(u32, u32)> = Vec::new();
        let mut lo = [f32::INFINITY; 3];
        let mut hi = [f32::NEG_INFINITY; 3];
        for y in roi.y0..roi.y1 {
            for x in roi.x0..roi.x1 {
                let i = y * w + x;
                if matches!(self.state[i], OBJECT | HAND) && self.z[i] > 0.0 {
                    let p = at(i);
                    for k in 0..3 {
                        lo[k] = lo[k].min(p[k]);
                        hi[k] = hi[k].max(p[k]);
                    }
                    members.push((i as u32, 0));
                }
            }
        }
        if members.is_empty() {
            return;
        }
        let mut voxel = self.config.cluster_voxel_m;
        let dims = |voxel: f32| [0, 1, 2].map(|k| ((hi[k] - lo[k]) / voxel) as usize + 1);
        while dims(voxel).iter().product::<usize>() > CLUSTER_MAX_VOXELS {
            voxel *= 1.5;
        }
        let [nx, ny, nz] = dims(voxel);
        let cell = |p: [f32; 3]| -> usize {
            let c = [0, 1, 2].map(|k| (((p[k] - lo[k]) / voxel) as usize).min([nx, ny, nz][k] - 1));
            (c[2] * ny + c[1]) * nx + c[0]
        };
        // Counts first; then a voxel's cluster as u32::MAX - label (counts stay below).
        self.voxels.clear();
        self.voxels.resize(nx * ny * nz, 0);
        for m in &mut members {
            m.1 = cell(at(m.0 as usize)) as u32;
            self.voxels[m.1 as usize] += 1;
        }
        let neighbours = |c: usize| {
            let (cx, cy, cz) = ((c % nx) as i64, ((c / nx) % ny) as i64, (c / (nx * ny)) as i64);
            (0..27).filter_map(move |k| {
                let (x, y, z) = (cx + k % 3 - 1, cy + (k / 3) % 3 - 1, cz + k / 9 - 1);
                let inside =
                    x >= 0 && y >= 0 && z >= 0 && x < nx as i64 && y < ny as i64 && z < nz as i64;
                inside.then(|| (z as usize * ny + y as usize) * nx + x as usize)
            })
        };
        let min_points = self.config.cluster_min_points.max(1);
        let unlabelled = |v: u32| v >= min_points && voxel_cluster(v).is_none();
        let mut label = 0u32;
        let mut queue: Vec<usize> = Vec::new();
        for &(_, start) in &members {
            let start = start as usize;
            if !unlabelled(self.voxels[start]) {
                continue;
            }
            label += 1;
            self.voxels[start] = u32::MAX - label;
            queue.push(start);
            while let Some(c) = queue.pop() {
                for n in neighbours(c) {
                    if unlabelled(self.voxels[n]) {
                        self.voxels[n] = u32::MAX - label;
                        queue.push(n);
                    }
                }
            }
        }
        if label <= 1 {
            return;
        }
        // A point's cluster (1-based, 0 none): its voxel's, or (a sparse voxel) a
        // neighbouring voxel's.
        let voxels = &self.voxels;
        // Each voxel's answer found once (a voxel holds many points).
        let found = &mut self.voxel_clusters;
        found.clear();
        found.resize(voxels.len(), u32::MAX);
        let mut cluster_of = |c: usize| -> usize {
            if found[c] == u32::MAX {
                found[c] = voxel_cluster(voxels[c])
                    .or_else(|| neighbours(c).find_map(|n| voxel_cluster(voxels[n])))
                    .unwrap_or(0) as u32;
            }
            found[c] as usize
        };
        for m in &mut members {
            m.1 = cluster_of(m.1 as usize) as u32;
        }
        let mut keep = vec![false; label as usize + 1];
        for &i in seed_pixels {
            let i = i as usize;
            if self.z[i] > 0.0 {
                keep[cluster_of(cell(at(i)))] = true;
            }
        }
        keep[0] = false;
        if !keep.contains(&true) {
            return;
        }
        // A cluster mostly inside the previous frame's mask stays too when it lies within a
        // finger's width of a seeded cluster, or when a hand in front of it borders it in
        // the image: a hand across a part splits its visible surface in space, and the
        // seeds may all lie on one side. (A second object stands further off, and was not
        // in the mask.)
        if let Some((_, _, prev)) = &self.previous
            && prev.len() == self.state.len()
        {
            // Per cluster: object pixels in the previous mask, all its object pixels,
            // whether a hand in front borders it.
            let mut inside = vec![(0u32, 0u32, false); label as usize + 1];
            let h = frame.camera.height as usize;
            for &(i, c) in &members {
                let i = i as usize;
                if self.state[i] != OBJECT {
                    continue;
                }
                let entry = &mut inside[c as usize];
                entry.0 += u32::from(prev[i] == 1);
                entry.1 += 1;
                if !entry.2 {
                    let (x, y, z) = (i % w, i / w, self.z[i]);
                    let in_front =
                        |j: usize| self.state[j] == HAND && self.z[j] > 0.0 && self.z[j] < z - 0.01;
                    entry.2 = (x >= 2 && in_front(i - 2))
                        || (x + 2 < w && in_front(i + 2))
                        || (y >= 2 && in_front(i - 2 * w))
                        || (y + 2 < h && in_front(i + 2 * w));
                }
            }
            let near = self.near_clusters(&keep, [nx, ny, nz], CLUSTER_BRIDGE_VOXELS);
            for (k, (was, all, behind_hand)) in inside.into_iter().enumerate().skip(1) {
                if 2 * was >= all && all > 0 && (near[k] || behind_hand) {
                    keep[k] = true;
                }
            }
        }
        for &(i, c) in &members {
            let i = i as usize;
            if self.state[i] == OBJECT && !keep[c as usize] {
                self.state[i] = FREE;
            }
        }
    }

    /// Frees the object's pixels with depth whose point, relative to `origin` (camera
    /// frame), `cut` says are not the object's.
    fn cut_object_points(
        &mut self,
        frame: &FrameInput<'_>,
        roi: Rect,
        origin: &Point3,
        cut: impl Fn([f32; 3]) -> bool,
    ) {
        let w = frame.camera.width as usize;
        let o = [origin.x as f32, origin.y as f32, origin.z as f32];
        for y in roi.y0..roi.y1 {
            for x in roi.x0..roi.x1 {
                let i = y * w + x;
                let z = self.z[i];
                if self.state[i] != OBJECT || z <= 0.0 {
                    continue;
                }
                let [rx, ry] = frame.rays.rays[i];
                if cut([rx * z - o[0], ry * z - o[1], z - o[2]]) {
                    self.state[i] = FREE;
                }
            }
        }
    }

    /// Frees the object's pixels with depth that lie beyond q1 or q2 along the axis by more
    /// than `margin` plus what the axis' direction error allows at their distance from it
    /// (q1 and q2 each misplaced by `AXIS_PLACEMENT_M`: a short axis bounds little).
    fn cut_beyond_axis_ends(
        &mut self,
        frame: &FrameInput<'_>,
        roi: Rect,
        q1: &Point3,
        q2: &Point3,
        margin: f64,
    ) {
        let axis = q2 - q1;
        let length = axis.norm();
        let [dx, dy, dz] = f32s(&(axis / length));
        let (lo, hi) = (-margin as f32, (length + margin) as f32);
        let tilt = (2.0 * AXIS_PLACEMENT_M / length) as f32;
        self.cut_object_points(frame, roi, q1, |p| {
            let t = p[0] * dx + p[1] * dy + p[2] * dz;
            let off_axis = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2] - t * t).max(0.0).sqrt();
            let slack = tilt * off_axis;
            t < lo - slack || t > hi + slack
        });
    }

    /// Cuts what rises more than `above_axis_m` above a lying revolute axis (at most 60°
    /// from horizontal) unless it lies on the part: within `part_plane_m` of the half-plane
    /// from the axis through p, no further from the axis than p by that much, and between
    /// q1 and q2 along it by that much (a part is as wide as its hinge). For a lid
    /// (`rest`, the part point at rest), what is not on the part and lies, across the
    /// axis and level, behind the hinge or beyond the rest point by that much goes too.
    fn cut_above_lying_axis(
        &mut self,
        frame: &FrameInput<'_>,
        roi: Rect,
        [q1, q2, p]: [&Point3; 3],
        rest: Option<&Point3>,
        up: &Vec3,
    ) {
        let (above, plane) = (self.config.above_axis_m, self.config.part_plane_m);
        let dir = (q2 - q1).normalize();
        if dir.dot(up).abs() > 0.5 {
            return;
        }
        let off = (p - q1) - dir * (p - q1).dot(&dir);
        let radius = off.norm();
        if radius < 0.02 {
            return;
        }
        let e = off / radius;
        let mid = Point3::from((q1.coords + q2.coords) / 2.0);
        let half_length = ((q2 - q1).norm() / 2.0) as f32 + plane;
        let ([ux, uy, uz], [ex, ey, ez]) = (f32s(up), f32s(&e));
        let ([nx, ny, nz], [ax, ay, az]) = (f32s(&dir.cross(&e)), f32s(&dir));
        let reach = radius as f32 + plane;
        // A lid's body: level and across the axis, from the hinge to the rest point.
        let body = rest.and_then(|rest| {
            let off = rest - q1;
            let level = off - dir * off.dot(&dir) - up * off.dot(up);
            let extent = level.norm();
            (extent >= 0.02).then(|| (f32s(&(level / extent)), extent as f32 + plane))
        });
        self.cut_object_points(frame, roi, &mid, |d| {
            let height = d[0] * ux + d[1] * uy + d[2] * uz;
            let across = d[0] * ex + d[1] * ey + d[2] * ez;
            let from_plane = (d[0] * nx + d[1] * ny + d[2] * nz).abs();
            let along = (d[0] * ax + d[1] * ay + d[2] * az).abs();
            let on_part =
                from_plane <= plane && across >= -plane && across <= reach && along <= half_length;
            let off_body = body.is_some_and(|([sx, sy, sz], extent)| {
                let side = d[0] * sx + d[1] * sy + d[2] * sz;
                side < -plane || side > extent
            });
            !on_part && (height > above || off_body)
        });
    }

    /// Which clusters have a voxel within `reach` voxels (a cube) of a cluster in `of`.
    fn near_clusters(&self, of: &[bool], [nx, ny, nz]: [usize; 3], reach: i64) -> Vec<bool> {
        let mut near = of.to_vec();
        for (c, &v) in self.voxels.iter().enumerate() {
            if !voxel_cluster(v).is_some_and(|k| of[k]) {
                continue;
            }
            let (cx, cy, cz) = ((c % nx) as i64, ((c / nx) % ny) as i64, (c / (nx * ny)) as i64);
            for z in (cz - reach).max(0)..=(cz + reach).min(nz as i64 - 1) {
                for y in (cy - reach).max(0)..=(cy + reach).min(ny as i64 - 1) {
                    for x in (cx - reach).max(0)..=(cx + reach).min(nx as i64 - 1) {
                        let n = (z as usize * ny + y as usize) * nx + x as usize;
                        if let Some(k) = voxel_cluster(self.voxels[n]) {
                            near[k] = true;
                        }
                    }
                }
            }
        }
        near
    }

    /// The share of the mask's rim (pixels outside it within `rim` pixels, a square, in
    /// `roi`) that has no depth.
    fn rim_without_depth(&self, roi: Rect, w: usize, rim: usize) -> f32 {
        let Some(b) = self.object_bounds(roi, w) else { return 0.0 };
        let grown = b.grown(rim, roi);
        let (gw, gh) = (grown.width(), grown.height());
        let at = |x: usize, y: usize| (grown.y0 + y) * w + grown.x0 + x;
        let mask: Vec<f32> = (0..gw * gh)
            .map(|k| f32::from(u8::from(self.state[at(k % gw, k / gw)] == OBJECT)))
            .collect();
        // A pixel is on the rim when the mask has a pixel within `rim` of it (a square).
        let near = box_sums(&mask, gw, gh, rim);
        let (mut rim_px, mut without) = (0usize, 0usize);
        for (k, (&m, &n)) in mask.iter().zip(&near).enumerate() {
            if m == 0.0 && n > 0.0 {
                rim_px += 1;
                without += usize::from(self.z[at(k % gw, k / gw)] <= 0.0);
            }
        }
        without as f32 / rim_px.max(1) as f32
    }

    /// The bounding rectangle of the object's pixels in `roi`.
    fn object_bounds(&self, roi: Rect, w: usize) -> Option<Rect> {
        let mut b: Option<Rect> = None;
        for y in roi.y0..roi.y1 {
            let row = &self.state[y * w + roi.x0..y * w + roi.x1];
            let (Some(first), Some(last)) =
                (row.iter().position(|&s| s == OBJECT), row.iter().rposition(|&s| s == OBJECT))
            else {
                continue;
            };
            let (x0, x1) = (roi.x0 + first, roi.x0 + last + 1);
            b = Some(match b {
                None => Rect { x0, y0: y, x1, y1: y + 1 },
                Some(r) => Rect { x0: r.x0.min(x0), y0: r.y0, x1: r.x1.max(x1), y1: y + 1 },
            });
        }
        b
    }

    /// Fills pixels without depth that the object encloses (not reachable from the region's
    /// border without crossing it).
    fn fill_enclosed(&mut self, roi: Rect, w: usize) {
        // Mark what the border reaches through non-object pixels with a temporary bit.
        const REACHED: u8 = 0x80;
        self.stack.clear();
        let push = |state: &mut [u8], stack: &mut Vec<u32>, i: usize| {
            if state[i] != OBJECT && state[i] & REACHED == 0 {
                state[i] |= REACHED;
                stack.push(i as u32);
            }
        };
        for x in roi.x0..roi.x1 {
            push(&mut self.state, &mut self.stack, roi.y0 * w + x);
            push(&mut self.state, &mut self.stack, (roi.y1 - 1) * w + x);
        }
        for y in roi.y0..roi.y1 {
            push(&mut self.state, &mut self.stack, y * w + roi.x0);
            push(&mut self.state, &mut self.stack, y * w + roi.x1 - 1);
        }
        while let Some(i) = self.stack.pop() {
            let i = i as usize;
            let (x, y) = (i % w, i / w);
            if x > roi.x0 {
                push(&mut self.state, &mut self.stack, i - 1);
            }
            if x + 1 < roi.x1 {
                push(&mut self.state, &mut self.stack, i + 1);
            }
            if y > roi.y0 {
                push(&mut self.state, &mut self.stack, i - w);
            }
            if y + 1 < roi.y1 {
                push(&mut self.state, &mut self.stack, i + w);
            }
        }
        for y in roi.y0..roi.y1 {
            for x in roi.x0..roi.x1 {
                let i = y * w + x;
                let s = self.state[i];
                if s & REACHED != 0 {
                    self.state[i] = s & !REACHED;
                } else if s == INVALID {
                    self.state[i] = OBJECT;
                }
            }
        }
    }

    /// Gives the object its pixels without depth along its rim: a depth edge loses pixels
    /// on both of its sides, and a pixel without depth whose neighbours with depth are
    /// mostly the object's is the object's (one pass, so the mask grows by a pixel at most).
    fn fill_edge_holes(&mut self, roi: Rect, w: usize) {
        let mut fill = Vec::new();
        for y in roi.y0.max(1)..roi.y1.saturating_sub(1) {
            for x in roi.x0.max(1)..roi.x1.saturating_sub(1) {
                let i = y * w + x;
                if self.state[i] != INVALID {
                    continue;
                }
                let (mut object, mut other) = (0, 0);
                for j in [i - w - 1, i - w, i - w + 1, i - 1, i + 1, i + w - 1, i + w, i + w + 1] {
                    match self.state[j] {
                        OBJECT => object += 1,
                        INVALID => {}
                        _ => other += 1,
                    }
                }
                if object >= 2 && object > other {
                    fill.push(i);
                }
            }
        }
        for i in fill {
            self.state[i] = OBJECT;
        }
    }

    /// A closing of the mask (dilate, then erode, by `r` pixels, square) whose new pixels
    /// are kept unless a hand, or below the plane (gaps this narrow are depth edges, not
    /// background).
    fn close_gaps(&mut self, roi: Rect, w: usize, r: usize) {
        let (rw, rh) = (roi.width(), roi.height());
        let mut m: Vec<u8> = Vec::with_capacity(rw * rh);
        for y in roi.y0..roi.y1 {
            m.extend(
                self.state[y * w + roi.x0..y * w + roi.x1].iter().map(|&s| u8::from(s == OBJECT)),
            );
        }
        let dilated = box_filter(&m, rw, rh, r, |count, _| count > 0);
        let closed = box_filter(&dilated, rw, rh, r, |count, full| count == full);
        for y in 0..rh {
            for x in 0..rw {
                let i = (roi.y0 + y) * w + roi.x0 + x;
                if closed[y * rw + x] == 1 && matches!(self.state[i], INVALID | PLANE | FREE) {
                    self.state[i] = OBJECT;
                }
            }
        }
    }

    /// The moving part's centre: the middle of the object's face across the motion (the
    /// face whose normal is along `dir`, the most populated slab near p along it).
    fn part_centre(
        &self,
        frame: &FrameInput<'_>,
        roi: Rect,
        dir: &Vec3,
        p: &Point3,
    ) -> Option<[f64; 3]> {
        let w = frame.camera.width as usize;
        let step = ((w as f64 / 424.0).round() as usize).max(1);
        let s_p = dir.dot(&p.coords);
        const BIN_M: f64 = 0.005;
        const HALF_RANGE_M: f64 = 0.1;
        let bins = (2.0 * HALF_RANGE_M / BIN_M) as usize;
        let mut hist = vec![0u32; bins];
        let mut face: Vec<(f64, Point3)> = Vec::new();
        for y in (roi.y0..roi.y1).step_by(step) {
            for x in (roi.x0..roi.x1).step_by(step) {
                let i = y * w + x;
                if self.state[i] != OBJECT || self.z[i] <= 0.0 {
                    continue;
                }
                let q = point(frame.rays.rays[i], self.z[i]);
                let s = dir.dot(&q.coords) - s_p;
                if s.abs() >= HALF_RANGE_M {
                    continue;
                }
                let Some(n) = self.normal_at(frame, x, y, 2 * step) else { continue };
                if n.dot(dir).abs() < 0.85 {
                    continue;
                }
                hist[((s + HALF_RANGE_M) / BIN_M) as usize] += 1;
                face.push((s, q));
            }
        }
        let smoothed = |b: usize| hist[b.saturating_sub(1)..(b + 2).min(bins)].iter().sum::<u32>();
        let peak = (0..bins).max_by_key(|&b| smoothed(b))?;
        let s_peak = (peak as f64 + 0.5) * BIN_M - HALF_RANGE_M;
        let on: Vec<&Point3> =
            face.iter().filter(|(s, _)| (s - s_peak).abs() <= 0.012).map(|(_, q)| q).collect();
        if on.len() < 30 {
            return None;
        }
        // The middle of the face's extent across the motion, not its centroid: the hand
        // and the handle cut holes in the face on one side, which would pull a centroid
        // away from them. Any two directions across the motion do for a centrally
        // symmetric face; the 2nd to 98th percentiles ignore flying pixels at its rim.
        let helper = if dir.x.abs() < 0.9 { Vec3::x() } else { Vec3::y() };
        let u = dir.cross(&helper).try_normalize(1e-9)?;
        let v = dir.cross(&u);
        let middle = |axis: &Vec3| {
            let mut c: Vec<f64> = on.iter().map(|q| q.coords.dot(axis)).collect();
            c.sort_by(f64::total_cmp);
            let k = c.len() / 50;
            (c[k] + c[c.len() - 1 - k]) / 2.0
        };
        let along = on.iter().map(|q| q.coords.dot(dir)).sum::<f64>() / on.len() as f64;
        let c = u * middle(&u) + v * middle(&v) + dir * along;
        Some([c.x, c.y, c.z])
    }
}

/// The region of interest: the pixels a sphere of `radius` about `centre` can cover.
fn roi_of(frame: &FrameInput<'_>, centre: &Point3, radius: f64) -> Rect {
    let camera = frame.camera;
    let (w, h) = (camera.width as usize, camera.height as usize);
    let whole = Rect { x0: 0, y0: 0, x1: w, y1: h };
    let (mut u0, mut v0, mut u1, mut v1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for corner in 0..8 {
        let sign = |bit: usize| if corner & bit == 0 { -radius } else { radius };
        let c = centre + Vec3::new(sign(1), sign(2), sign(4));
        if c.z < 0.05 {
            return whole;
        }
        let Some([u, v]) = camera.project(&c) else { return whole };
        (u0, v0, u1, v1) = (u0.min(u), v0.min(v), u1.max(u), v1.max(v));
    }
    let cx = |v: f64| (v.max(0.0) as usize).min(w);
    let cy = |v: f64| (v.max(0.0) as usize).min(h);
    let r = Rect {
        x0: cx(u0.floor()),
        y0: cy(v0.floor()),
        x1: cx(u1.ceil() + 1.0),
        y1: cy(v1.ceil() + 1.0),
    };
    if r.x1 <= r.x0 || r.y1 <= r.y0 { whole } else { r }
}

/// Sums over the square `(2r+1)²` window about each pixel (clipped at the border).
fn box_sums(m: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
    // Column sums over the vertical window, then a running sum along each row. Sums of
    // whole numbers below 2²⁴ are exact in f32.
    let mut col = vec![0f32; w];
    let mut out = vec![0f32; w * h];
    let row = |y: usize| &m[y * w..(y + 1) * w];
    for y in 0..r.min(h) {
        for (c, v) in col.iter_mut().zip(row(y)) {
            *c += *v;
        }
    }
    for y in 0..h {
        if y + r < h {
            for (c, v) in col.iter_mut().zip(row(y + r)) {
                *c += *v;
            }
        }
        if y > r {
            for (c, v) in col.iter_mut().zip(row(y - r - 1)) {
                *c -= *v;
            }
        }
        let mut sum: f32 = col[..r.min(w)].iter().sum();
        let out_row = &mut out[y * w..(y + 1) * w];
        // Left edge, middle (no bounds to test), right edge.
        let left = (r + 1).min(w);
        for x in 0..left {
            if x + r < w {
                sum += col[x + r];
            }
            out_row[x] = sum;
        }
        let right = w.saturating_sub(r).max(left);
        for x in left..right {
            sum += col[x + r] - col[x - r - 1];
            out_row[x] = sum;
        }
        for x in right..w {
            if x > r {
                sum -= col[x - r - 1];
            }
            out_row[x] = sum;
        }
    }
    out
}

/// A square `(2r+1)²` window filter of a 0/1 image: `keep(count, full)` decides each
/// output pixel from the count of ones in its window (clipped at the border) and the
/// window's size.
fn box_filter(m: &[u8], w: usize, h: usize, r: usize, keep: impl Fn(u32, u32) -> bool) -> Vec<u8> {
    let ones: Vec<f32> = m.iter().map(|&v| f32::from(v)).collect();
    let sums = box_sums(&ones, w, h, r);
    let mut out = vec![0u8; w * h];
    for y in 0..h {
        let rows = (y + r).min(h - 1) + 1 - y.saturating_sub(r);
        for x in 0..w {
            let cols = (x + r).min(w - 1) + 1 - x.saturating_sub(r);
            out[y * w + x] = u8::from(keep(sums[y * w + x] as u32, (rows * cols) as u32));
        }
    }
    out
}

/// Intersection over union of two 0/1 masks of one size.
pub fn iou(a: &[u8], b: &[u8]) -> f32 {
    let (mut inter, mut union) = (0u32, 0u32);
    for (x, y) in a.iter().zip(b) {
        inter += u32::from(x & y);
        union += u32::from(x | y);
    }
    if union == 0 { 1.0 } else { inter as f32 / union as f32 }
}

/// The box from the 1st to the 99th percentile of the points on each axis (flying pixels
/// at depth edges would otherwise stretch it).
fn robust_box(points: &[[f32; 3]]) -> Option<BoundingBox> {
    if points.len() < 10 {
        return None;
    }
    let mut min = [0.0; 3];
    let mut max = [0.0; 3];
    let mut axis: Vec<f32> = Vec::with_capacity(points.len());
    for k in 0..3 {
        axis.clear();
        axis.extend(points.iter().map(|p| p[k]));
        let lo = points.len() / 100;
        let hi = points.len() - 1 - lo;
        min[k] = f64::from(*axis.select_nth_unstable_by(lo, f32::total_cmp).1);
        max[k] = f64::from(*axis.select_nth_unstable_by(hi, f32::total_cmp).1);
    }
    Some(BoundingBox { min, max })
}

/// SplitMix64: the RANSAC sampler's deterministic randomness.
fn splitmix(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_filter_dilates_and_erodes() {
        let (w, h) = (7, 5);
        let mut m = vec![0u8; w * h];
        m[2 * w + 3] = 1;
        let d = box_filter(&m, w, h, 1, |c, _| c > 0);
        let ones: Vec<usize> = (0..w * h).filter(|&i| d[i] == 1).collect();
        assert_eq!(
            ones,
            vec![
                w + 2,
                w + 3,
                w + 4,
                2 * w + 2,
                2 * w + 3,
                2 * w + 4,
                3 * w + 2,
                3 * w + 3,
                3 * w + 4
            ]
        );
        let e = box_filter(&d, w, h, 1, |c, full| c == full);
        assert_eq!(e, m, "erosion undoes the dilation of a single pixel");
    }

    #[test]
    fn iou_of_known_masks() {
        assert_eq!(iou(&[1, 1, 0, 0], &[1, 0, 1, 0]), 1.0 / 3.0);
        assert_eq!(iou(&[0, 0], &[0, 0]), 1.0);
    }
}
