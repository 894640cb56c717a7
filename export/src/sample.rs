//! One training sample from one stored frame (sans-IO): the square crop around the
//! object's mask (colour, depth, mask, resized to the export's size, with the crop's
//! intrinsics), the object's points sampled to a fixed count, and the GPS labels in the
//! camera frame and in the paper's unit-cube normalisation.

use std::borrow::Cow;

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use vrgps_geometry::RayTable;
use vrgps_protocol::{CameraInfo, DistortionModel, PartClass};
use vrgps_storage::StoredFrame;

use crate::files::{npy, npy_filled};
use crate::plan::SourceEpisode;
use crate::split::Split;

/// Why a frame gives no sample.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Skip {
    /// In a trimmed frame range.
    Trimmed,
    /// No labels, or no q1 or q2, or no p without a reason.
    NoLabel,
    /// No p: the hand never held the part in this take.
    NoGrasp,
    /// No p: the part's points do not match this frame.
    PartNotTracked,
    /// No p: the take's part tracking disagrees with its held frames.
    TrackingInaccurate,
    /// No mask, or an empty one.
    NoMask,
    /// The mask has no pixel with depth.
    NoPoints,
    /// The images cannot be read.
    BadImage,
}

impl Skip {
    /// Its name in the manifest.
    pub fn name(&self) -> &'static str {
        match self {
            Skip::Trimmed => "trimmed",
            Skip::NoLabel => "no_label",
            Skip::NoGrasp => "no_p:no_grasp",
            Skip::PartNotTracked => "no_p:part_not_tracked",
            Skip::TrackingInaccurate => "no_p:tracking_inaccurate",
            Skip::NoMask => "no_mask",
            Skip::NoPoints => "no_points",
            Skip::BadImage => "bad_image",
        }
    }
}

/// Revolute or prismatic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Joint {
    /// About the axis q1–q2.
    Revolute,
    /// Along it.
    Prismatic,
}

/// What every sample of one episode shares.
#[derive(Debug, Clone)]
pub struct EpisodeContext {
    /// The episode.
    pub episode: SourceEpisode,
    /// Its split.
    pub split: Split,
    /// Its joint.
    pub joint: Joint,
    /// Its camera.
    pub camera: CameraInfo,
    /// The colour camera's rays.
    pub rays: std::sync::Arc<RayTable>,
}

impl EpisodeContext {
    /// The context of `episode`, seen by `camera` (whose colour rays `rays` are, if
    /// known); `None` when the camera cannot be modelled.
    pub fn new(
        episode: SourceEpisode,
        split: Split,
        camera: CameraInfo,
        rays: Option<std::sync::Arc<RayTable>>,
    ) -> Option<EpisodeContext> {
        let rays = match rays {
            Some(r) => r,
            None => std::sync::Arc::new(rays_of(&camera)?),
        };
        let joint = match PartClass::ALL.iter().find(|c| c.name() == episode.part_class) {
            Some(c) if c.is_prismatic() => Joint::Prismatic,
            _ => Joint::Revolute,
        };
        Some(EpisodeContext { episode, split, joint, camera, rays })
    }
}

/// The rays of `camera`'s colour stream; `None` when it cannot be modelled.
pub fn rays_of(camera: &CameraInfo) -> Option<RayTable> {
    let model = vrgps_geometry::CameraModel::from_intrinsics(&camera.colour).ok()?;
    Some(RayTable::new(&model))
}

/// A sample's files, `(field, bytes)`, in the order they are stored.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// `<episode>_<frame index, 6 digits>`: the WebDataset key.
    pub key: String,
    /// `colour.png`, `depth.npy`, `mask.png`, `xyz.npy`, `rgb.npy`, `json`.
    pub files: Vec<(&'static str, Vec<u8>)>,
}

/// The fields of a `/gps/labels` message an export uses.
#[derive(Debug, Default, Deserialize)]
#[serde(default)]
struct LabelView {
    frame_number: u64,
    q1: Option<[f64; 3]>,
    q2: Option<[f64; 3]>,
    p: Option<[f64; 3]>,
    m: Option<[f64; 3]>,
    pose: Option<String>,
    hand: Option<String>,
    pose_degraded: bool,
    hand_confidence: f32,
    p_in_image: Option<bool>,
    axis_centre: Option<String>,
    object_box: Option<BoxView>,
    contact: Option<serde_json::Value>,
    p_source: Option<String>,
    p_missing: Option<String>,
    joint_deg: Option<f64>,
    joint_mm: Option<f64>,
}

/// The fields of a `/segment/info` message an export uses.
#[derive(Debug, Default, Deserialize)]
#[serde(default)]
struct SegmentView {
    width: u32,
    height: u32,
    confidence: f32,
    flags: Vec<String>,
    mask_runs: Vec<u32>,
}

#[derive(Debug, Clone, Copy, Default, Deserialize, Serialize)]
struct BoxView {
    min: [f64; 3],
    max: [f64; 3],
}

/// Where the crop lies in the source image: a square of `side` pixels at `(x0, y0)`
/// (either may be negative, or the square larger than the image: padded with zeros).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Crop {
    /// Left edge, source pixels.
    pub x0: i64,
    /// Top edge.
    pub y0: i64,
    /// Side, source pixels.
    pub side: u32,
    /// Side of the stored crop, pixels.
    pub size: u32,
}

impl Crop {
    /// The crop around the box `[bx0, bx1) × [by0, by1)` of an image `width × height`: the
    /// box's larger side plus 10 % each way, at least `size` (so an object that fits is
    /// cropped at its own resolution) or the image's larger side if smaller, centred on the
    /// box and moved inside the image where it fits.
    pub fn around(bbox: [u32; 4], width: u32, height: u32, size: u32) -> Crop {
        let [bx0, by0, bx1, by1] = bbox.map(i64::from);
        let longest = (bx1 - bx0).max(by1 - by0) as f64;
        let floor = size.min(width.max(height));
        let side = ((longest * 1.2).ceil() as u32).max(floor).max(1);
        let place = |lo: i64, hi: i64, extent: u32| -> i64 {
            let (s, e) = (i64::from(side), i64::from(extent));
            let start = (lo + hi - s).div_euclid(2);
            if s <= e { start.clamp(0, e - s) } else { (e - s).div_euclid(2) }
        };
        Crop { x0: place(bx0, bx1, width), y0: place(by0, by1, height), side, size }
    }

    /// Stored pixels per source pixel.
    pub fn scale(&self) -> f64 {
        f64::from(self.size) / f64::from(self.side)
    }

    /// The source coordinate of a stored pixel's centre (pixel centres at integers).
    fn source(&self, origin: i64, out: u32) -> f64 {
        origin as f64 + (f64::from(out) + 0.5) / self.scale() - 0.5
    }
}

/// The crop's pinhole: the source intrinsics shifted and scaled (distortion coefficients
/// act on normalised coordinates and carry over unchanged).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CropIntrinsics {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Focal length x, pixels.
    pub fx: f64,
    /// Focal length y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// Distortion model.
    pub model: DistortionModel,
    /// Its coefficients `[k1, k2, p1, p2, k3]`.
    pub coeffs: [f32; 5],
}

/// The intrinsics of `crop` of an image with `camera`'s colour intrinsics.
pub fn crop_intrinsics(camera: &CameraInfo, crop: &Crop) -> CropIntrinsics {
    let c = &camera.colour;
    let s = crop.scale();
    CropIntrinsics {
        width: crop.size,
        height: crop.size,
        fx: f64::from(c.fx) * s,
        fy: f64::from(c.fy) * s,
        cx: (f64::from(c.cx) - crop.x0 as f64 + 0.5) * s - 0.5,
        cy: (f64::from(c.cy) - crop.y0 as f64 + 0.5) * s - 0.5,
        model: c.model,
        coeffs: c.coeffs,
    }
}

/// One output pixel's two source pixels along an axis and their weights in 1/256 (a tap
/// outside the image has weight 0: zeros are blended in at the edges).
#[derive(Clone, Copy)]
struct Tap {
    i0: usize,
    i1: usize,
    w0: u32,
    w1: u32,
}

fn taps(crop: &Crop, origin: i64, extent: u32) -> Vec<Tap> {
    (0..crop.size)
        .map(|o| {
            let s = crop.source(origin, o);
            let f = s.floor();
            let w = ((s - f) * 256.0).round() as u32;
            let inside = |i: f64| i >= 0.0 && i < f64::from(extent);
            let (a, b) = (inside(f), inside(f + 1.0));
            Tap {
                i0: if a { f as usize } else { 0 },
                i1: if b { (f + 1.0) as usize } else { 0 },
                w0: if a { 256 - w } else { 0 },
                w1: if b { w } else { 0 },
            }
        })
        .collect()
}

impl Crop {
    /// Whether the crop is the image's own pixels, shifted (no resampling).
    fn is_copy(&self) -> bool {
        self.side == self.size
    }

    /// Row `oy` of a copy crop of `image` (`width × height` elements) into `row` (`size`
    /// elements): the image's pixels where they fall, zeros elsewhere.
    fn copy_row<T: Copy + Default>(
        &self,
        image: &[T],
        width: u32,
        height: u32,
        oy: u32,
        row: &mut [T],
    ) {
        let (from, to, src_x) = self.copied_columns(width);
        let y = self.y0 + i64::from(oy);
        if (0..i64::from(height)).contains(&y) && to > from {
            row[..from].fill(T::default());
            let src = &image[y as usize * width as usize + src_x..][..to - from];
            row[from..to].copy_from_slice(src);
            row[to..].fill(T::default());
        } else {
            row.fill(T::default());
        }
    }

    /// For a copy: the output columns `[from, to)` that fall inside an image `width` wide,
    /// and the source column of `from`.
    fn copied_columns(&self, width: u32) -> (usize, usize, usize) {
        let from = (-self.x0).clamp(0, i64::from(self.size)) as usize;
        let to = (i64::from(width) - self.x0).clamp(0, i64::from(self.size)) as usize;
        (from, to.max(from), (self.x0 + from as i64).max(0) as usize)
    }
}

/// The PNG of `crop` of an RGB image: a copy's rows go from the image straight into the
/// encoder; a resampled crop is made first ([`crop_rgb`]).
pub fn crop_rgb_png(rgb: &[u8], width: u32, height: u32, crop: &Crop) -> Vec<u8> {
    if !crop.is_copy() {
        return crate::png::rgb8(&crop_rgb(rgb, width, height, crop), crop.size, crop.size);
    }
    let pixels = rgb.as_chunks::<3>().0;
    crate::png::rgb8_rows(crop.size, crop.size, |oy, row| {
        crop.copy_row(pixels, width, height, oy, row.as_chunks_mut::<3>().0);
    })
}

/// The bilinear resampling of `crop` of an RGB image (zeros outside it; a crop at the
/// image's own scale is a copy).
pub fn crop_rgb(rgb: &[u8], width: u32, height: u32, crop: &Crop) -> Vec<u8> {
    let (n, stride) = (crop.size as usize, width as usize * 3);
    let mut out = vec![0u8; n * n * 3];
    if crop.is_copy() {
        // A copy moves whole pixels: the one-channel copy over three-byte pixels.
        crop_nearest_into(rgb.as_chunks::<3>().0, width, height, crop, out.as_chunks_mut::<3>().0);
        return out;
    }
    let (xs, ys) = (taps(crop, crop.x0, width), taps(crop, crop.y0, height));
    for (ty, row_out) in ys.iter().zip(out.chunks_exact_mut(n * 3)) {
        if ty.w0 == 0 && ty.w1 == 0 {
            continue;
        }
        let (r0, r1) = (&rgb[ty.i0 * stride..][..stride], &rgb[ty.i1 * stride..][..stride]);
        for (tx, px) in xs.iter().zip(row_out.chunks_exact_mut(3)) {
            let (a, b) = (tx.i0 * 3, tx.i1 * 3);
            for c in 0..3 {
                let top = u32::from(r0[a + c]) * tx.w0 + u32::from(r0[b + c]) * tx.w1;
                let bottom = u32::from(r1[a + c]) * tx.w0 + u32::from(r1[b + c]) * tx.w1;
                px[c] = ((top * ty.w0 + bottom * ty.w1 + (1 << 15)) >> 16) as u8;
            }
        }
    }
    out
}

/// The nearest-neighbour resampling of `crop` of a one-channel image (zeros outside it):
/// depth values are never mixed.
pub fn crop_nearest<T: Copy + Default>(
    image: &[T],
    width: u32,
    height: u32,
    crop: &Crop,
) -> Vec<T> {
    let n = crop.size as usize;
    let mut out = vec![T::default(); n * n];
    crop_nearest_into(image, width, height, crop, &mut out);
    out
}

/// [`crop_nearest`] into `out` (`crop.size²` elements, already zero where nothing falls).
pub fn crop_nearest_into<T: Copy + Default>(
    image: &[T],
    width: u32,
    height: u32,
    crop: &Crop,
    out: &mut [T],
) {
    let n = crop.size as usize;
    if crop.is_copy() {
        for (oy, row) in out.chunks_exact_mut(n).enumerate() {
            crop.copy_row(image, width, height, oy as u32, row);
        }
        return;
    }
    let index = |origin: i64, extent: u32| -> Vec<Option<usize>> {
        (0..crop.size)
            .map(|o| {
                let s = crop.source(origin, o).round();
                (s >= 0.0 && s < f64::from(extent)).then_some(s as usize)
            })
            .collect()
    };
    let (xs, ys) = (index(crop.x0, width), index(crop.y0, height));
    for (oy, y) in ys.iter().enumerate() {
        let Some(y) = y else { continue };
        let src = &image[y * width as usize..(y + 1) * width as usize];
        for (o, x) in out[oy * n..(oy + 1) * n].iter_mut().zip(&xs) {
            if let Some(x) = x {
                *o = src[*x];
            }
        }
    }
}

/// The runs (`vrgps_segment::mask_runs`: zeros first, then alternating) of the
/// nearest-neighbour crop of the mask whose runs are `runs`. A copy crop is made from the
/// runs without the mask's pixels; a resampled one through them.
pub fn crop_runs(runs: &[u32], width: u32, height: u32, crop: &Crop) -> Vec<u32> {
    if !crop.is_copy() {
        let mask = vrgps_segment::mask_from_runs(runs);
        return vrgps_segment::mask_runs(&crop_nearest(&mask, width, height, crop));
    }
    let (w, h, n) = (width as usize, height as usize, crop.size as usize);
    // Each image row's object columns `[x0, x1)`.
    let mut rows: Vec<Vec<(usize, usize)>> = vec![Vec::new(); h];
    let mut at = 0usize;
    for (k, run) in runs.iter().enumerate() {
        let (mut start, end) = (at, (at + *run as usize).min(w * h));
        at += *run as usize;
        while k % 2 == 1 && start < end {
            let y = start / w;
            let stop = end.min((y + 1) * w);
            rows[y].push((start - y * w, stop - y * w));
            start = stop;
        }
    }
    let mut out = RunBuilder::default();
    let (from, to, src_x) = crop.copied_columns(width);
    for oy in 0..n {
        let y = crop.y0 + oy as i64;
        let mut x = 0usize;
        if (0..h as i64).contains(&y) && to > from {
            for &(a, b) in &rows[y as usize] {
                // Image columns to crop columns, clipped to the copied ones.
                let a = (a as i64 - src_x as i64 + from as i64).clamp(from as i64, to as i64);
                let b = (b as i64 - src_x as i64 + from as i64).clamp(from as i64, to as i64);
                let (a, b) = (a as usize, b as usize);
                if b > a {
                    out.push(0, a - x);
                    out.push(1, b - a);
                    x = b;
                }
            }
        }
        out.push(0, n - x);
    }
    out.finish()
}

/// Runs built from stretches of equal values.
#[derive(Default)]
struct RunBuilder {
    runs: Vec<u32>,
    value: u8,
    count: u32,
}

impl RunBuilder {
    fn push(&mut self, value: u8, len: usize) {
        if len == 0 {
            return;
        }
        if value == self.value {
            self.count += len as u32;
        } else {
            self.runs.push(self.count);
            (self.value, self.count) = (value, len as u32);
        }
    }

    fn finish(mut self) -> Vec<u32> {
        self.runs.push(self.count);
        self.runs
    }
}

/// A small deterministic generator (SplitMix64) for the point sampling.
struct SplitMix(u64);

impl SplitMix {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `0..n` (n > 0), by Lemire's multiply-shift.
    fn below(&mut self, n: usize) -> usize {
        ((u128::from(self.next()) * n as u128) >> 64) as usize
    }
}

/// `count` picks among `n` candidates (n > 0), as `(candidate, slot)` pairs in increasing
/// candidate order, so the candidates' data is read front to back. The candidates are a
/// uniformly random subset when `n ≥ count`, else every candidate once and the rest drawn
/// again at random; the slots (where each pick is stored) are a uniformly random
/// permutation of `0..count`, so the stored order is random too.
pub fn sample_picks(n: usize, count: usize, seed: u64) -> Vec<(u32, u32)> {
    let mut rng = SplitMix(seed);
    let candidates: Vec<u32> = if n >= count {
        // Marks for the fewer of the picked and the left out, drawn until distinct (at most
        // half are marked, so about 1.4 draws a mark), then read in order.
        let marked = count.min(n - count);
        let keep_marked = marked == count;
        let mut bits = vec![0u64; n.div_ceil(64)];
        let mut drawn = 0;
        while drawn < marked {
            let r = rng.below(n);
            let (word, bit) = (r / 64, 1u64 << (r % 64));
            if bits[word] & bit == 0 {
                bits[word] |= bit;
                drawn += 1;
            }
        }
        let mut out = Vec::with_capacity(count);
        for (w, word) in bits.iter().enumerate() {
            let valid = if (w + 1) * 64 <= n { u64::MAX } else { (1u64 << (n % 64)) - 1 };
            let mut picked = if keep_marked { *word } else { !*word & valid };
            while picked != 0 {
                out.push((w * 64) as u32 + picked.trailing_zeros());
                picked &= picked - 1;
            }
        }
        out
    } else {
        let mut out: Vec<u32> = (0..n as u32).collect();
        out.extend((n..count).map(|_| rng.below(n) as u32));
        out.sort_unstable();
        out
    };
    let mut slots: Vec<u32> = (0..count as u32).collect();
    for i in (1..count).rev() {
        slots.swap(i, rng.below(i + 1));
    }
    candidates.into_iter().zip(slots).collect()
}

/// The seed of one frame's point sampling.
fn frame_seed(seed: u64, episode: &str, index: u64) -> u64 {
    let mut h = Sha256::new();
    h.update(b"vrgps-points\0");
    h.update(seed.to_le_bytes());
    h.update(episode.as_bytes());
    h.update(index.to_le_bytes());
    let mut top = [0u8; 8];
    top.copy_from_slice(&h.finalize()[..8]);
    u64::from_le_bytes(top)
}

/// The paper's unit-cube normalisation: the object box's centre to 0, its largest
/// half-extent to 1.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Normalisation {
    /// The box's centre, camera frame, metres.
    pub centre: [f64; 3],
    /// Its largest half-extent, metres.
    pub scale: f64,
    /// The box's smallest corner.
    pub box_min: [f64; 3],
    /// Its largest corner.
    pub box_max: [f64; 3],
}

impl Normalisation {
    fn of(b: BoxView) -> Option<Normalisation> {
        let centre = [0, 1, 2].map(|i| (b.min[i] + b.max[i]) / 2.0);
        let scale = (0..3).map(|i| (b.max[i] - b.min[i]) / 2.0).fold(0.0, f64::max);
        (scale > 0.0 && scale.is_finite()).then_some(Normalisation {
            centre,
            scale,
            box_min: b.min,
            box_max: b.max,
        })
    }

    /// `p` in the cube.
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        [0, 1, 2].map(|i| (p[i] - self.centre[i]) / self.scale)
    }
}

#[derive(Serialize)]
struct Points4<T> {
    q1: T,
    q2: T,
    p: Option<T>,
    m: Option<T>,
}

/// The sample's JSON (`docs/dataset.md` lists every field).
#[derive(Serialize)]
struct SampleJson<'a> {
    key: &'a str,
    episode_id: &'a str,
    frame_index: u64,
    frame_number: u64,
    host_ns: i64,
    object_id: &'a str,
    part_class: &'a str,
    joint_type: Joint,
    split: Split,
    annotator: &'a str,
    gps: Points4<[f64; 3]>,
    gps_normalised: Points4<[f64; 3]>,
    normalisation: Normalisation,
    intrinsics: CropIntrinsics,
    crop: Crop,
    depth_scale_m: f32,
    points: PointsJson,
    segment_confidence: f32,
    axis_centre: Option<String>,
    hand_confidence: f32,
    contact: Option<serde_json::Value>,
    p_source: Option<String>,
    p_missing: Option<String>,
    joint_deg: Option<f64>,
    joint_mm: Option<f64>,
    qa_flags: &'a [String],
    qa_score: Option<f64>,
    frame_flags: Vec<String>,
}

#[derive(Serialize)]
struct PointsJson {
    count: usize,
    distinct: usize,
}

/// A frame decoded: its labels, images, the mask's box and the object's pixels with depth. The
/// images are the stored frame's own bytes where they can be (rgb8 colour, z16 depth).
pub struct DecodedFrame<'a> {
    label: LabelView,
    seg: SegmentView,
    /// q1, q2 and p, camera frame, metres.
    pub gps: [[f64; 3]; 2],
    /// p, when the frame has one.
    pub p: Option<[f64; 3]>,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Depth, depth units, row-major, as little-endian pairs of bytes.
    pub depth: &'a [[u8; 2]],
    /// Colour, packed RGB.
    pub rgb: Cow<'a, [u8]>,
    /// The mask's box `[x0, y0, x1, y1)`.
    pub bbox: [u32; 4],
    /// The mask's pixels with depth (row-major indexes).
    pub inside: Vec<u32>,
}

impl DecodedFrame<'_> {
    /// Depth at pixel `i`, depth units.
    pub fn depth_at(&self, i: usize) -> u16 {
        u16::from_le_bytes(self.depth[i])
    }

    /// The object's points at `picks` (`(index into inside, slot)`, as
    /// [`sample_picks`] gives them), each at its slot: camera frame, metres, and their
    /// colours.
    pub fn points(
        &self,
        ctx: &EpisodeContext,
        picks: &[(u32, u32)],
    ) -> Result<(Vec<f32>, Vec<u8>), Skip> {
        let scale_m = f64::from(ctx.camera.depth_scale_m);
        let mut xyz = vec![0f32; picks.len() * 3];
        let mut colours = vec![0u8; picks.len() * 3];
        for &(k, slot) in picks {
            let (i, slot) = (self.inside[k as usize] as usize, slot as usize * 3);
            let (u, v) = ((i as u32) % self.width, (i as u32) / self.width);
            let Some(q) = ctx.rays.deproject(u, v, f64::from(self.depth_at(i)) * scale_m) else {
                return Err(Skip::BadImage);
            };
            xyz[slot..slot + 3].copy_from_slice(&[q.x as f32, q.y as f32, q.z as f32]);
            colours[slot..slot + 3].copy_from_slice(&self.rgb[i * 3..i * 3 + 3]);
        }
        Ok((xyz, colours))
    }
}

/// Decodes `frame` of the episode of `ctx`, or says why it gives no sample.
pub fn decode_frame<'a>(
    ctx: &EpisodeContext,
    frame: &'a StoredFrame,
    keep_without_p: bool,
) -> Result<DecodedFrame<'a>, Skip> {
    if ctx.episode.trimmed(frame.index) {
        return Err(Skip::Trimmed);
    }
    let label: LabelView =
        frame.label.as_ref().and_then(|b| serde_json::from_slice(b).ok()).ok_or(Skip::NoLabel)?;
    let (Some(q1), Some(q2)) = (label.q1, label.q2) else {
        return Err(Skip::NoLabel);
    };
    let p = label.p;
    if p.is_none() {
        let reason = match label.p_missing.as_deref() {
            Some("no_grasp") => Skip::NoGrasp,
            Some("part_not_tracked") => Skip::PartNotTracked,
            Some("tracking_inaccurate") => Skip::TrackingInaccurate,
            _ => Skip::NoLabel,
        };
        if !keep_without_p || reason == Skip::NoLabel {
            return Err(reason);
        }
    }
    let seg: SegmentView =
        frame.segment.as_ref().and_then(|b| serde_json::from_slice(b).ok()).ok_or(Skip::NoMask)?;
    let (width, height) =
        (u32::from(frame.frame.colour.width), u32::from(frame.frame.colour.height));
    let n = (width * height) as usize;
    if seg.width != width
        || seg.height != height
        || seg.mask_runs.iter().map(|r| *r as usize).sum::<usize>() != n
    {
        return Err(Skip::NoMask);
    }
    let depth = vrgps_segment::depth_bytes(&frame.frame).map_err(|_| Skip::BadImage)?;
    let (depth, _) = depth.as_chunks::<2>();
    let rgb = vrgps_segment::rgb_pixels(&frame.frame.colour).map_err(|_| Skip::BadImage)?;
    if ctx.rays.width != width || ctx.rays.height != height || depth.len() != n {
        return Err(Skip::BadImage);
    }
    // The mask's box and the object's pixels with depth, run by run (odd runs are the
    // object's).
    let mut bbox = [u32::MAX, u32::MAX, 0, 0];
    let object: usize = seg.mask_runs.iter().skip(1).step_by(2).map(|r| *r as usize).sum();
    let mut inside: Vec<u32> = Vec::with_capacity(object);
    let mut at = 0usize;
    for (k, run) in seg.mask_runs.iter().enumerate() {
        let (start, end) = (at, at + *run as usize);
        at = end;
        if k % 2 == 0 || start == end {
            continue;
        }
        let (y0, y1) = ((start as u32) / width, ((end - 1) as u32) / width);
        let (x0, x1) = if y0 == y1 {
            ((start as u32) % width, ((end - 1) as u32) % width + 1)
        } else {
            (0, width)
        };
        bbox = [bbox[0].min(x0), bbox[1].min(y0), bbox[2].max(x1), bbox[3].max(y1 + 1)];
        inside.extend((start..end).filter(|i| depth[*i] != [0, 0]).map(|i| i as u32));
    }
    if bbox[0] == u32::MAX {
        return Err(Skip::NoMask);
    }
    if inside.is_empty() {
        return Err(Skip::NoPoints);
    }
    Ok(DecodedFrame { label, seg, gps: [q1, q2], p, width, height, depth, rgb, bbox, inside })
}

/// The sample of `frame`, or why there is none.
pub fn make_sample(
    ctx: &EpisodeContext,
    frame: &StoredFrame,
    options: &crate::ExportOptions,
) -> Result<Sample, Skip> {
    let (crop_px, points, seed) = (options.crop_px, options.points, options.seed);
    let e = &ctx.episode;
    let d = decode_frame(ctx, frame, options.keep_without_p)?;
    let DecodedFrame { ref label, ref seg, gps: [q1, q2], p, width, height, .. } = d;
    let (depth, rgb, bbox) = (&d.depth, &d.rgb, d.bbox);
    // Points: sampled pixels deprojected, with their colour.
    let picks = sample_picks(d.inside.len(), points, frame_seed(seed, &e.id, frame.index));
    let (xyz, colours) = d.points(ctx, &picks)?;
    let inside = &d.inside;
    let distinct = inside.len().min(points);

    let norm = label
        .object_box
        .and_then(Normalisation::of)
        .or_else(|| {
            let mut b = BoxView { min: [f64::INFINITY; 3], max: [f64::NEG_INFINITY; 3] };
            for c in xyz.chunks_exact(3) {
                for (k, v) in c.iter().enumerate() {
                    b.min[k] = b.min[k].min(f64::from(*v));
                    b.max[k] = b.max[k].max(f64::from(*v));
                }
            }
            Normalisation::of(b)
        })
        .ok_or(Skip::NoPoints)?;

    let crop = Crop::around(bbox, width, height, crop_px);
    let colour_png = crop_rgb_png(rgb, width, height, &crop);
    let mask_crop = crop_runs(&seg.mask_runs, width, height, &crop);

    let key = format!("{}_{:06}", e.id, frame.index);
    let mut frame_flags: Vec<String> = seg.flags.iter().map(|f| format!("segment:{f}")).collect();
    for (what, fill) in [("pose", &label.pose), ("hand", &label.hand)] {
        if let Some(fill) = fill.as_deref().filter(|f| *f != "interpolated") {
            frame_flags.push(format!("{what}:{fill}"));
        }
    }
    if label.pose_degraded {
        frame_flags.push("pose:degraded".into());
    }
    if label.hand.as_deref() == Some("interpolated")
        && label.hand_confidence < vrgps_label::LOW_HAND_CONFIDENCE
    {
        frame_flags.push("hand:low_confidence".into());
    }
    if label.p_in_image == Some(false) {
        frame_flags.push("p_outside_image".into());
    }
    if seg.confidence < vrgps_label::LOW_SEGMENT_CONFIDENCE {
        frame_flags.push("segment:low_confidence".into());
    }
    let json = SampleJson {
        key: &key,
        episode_id: &e.id,
        frame_index: frame.index,
        frame_number: label.frame_number,
        host_ns: frame.host_ns,
        object_id: &e.object_id,
        part_class: &e.part_class,
        joint_type: ctx.joint,
        split: ctx.split,
        annotator: &e.annotator,
        gps: Points4 { q1, q2, p, m: label.m },
        gps_normalised: Points4 {
            q1: norm.apply(q1),
            q2: norm.apply(q2),
            p: p.map(|p| norm.apply(p)),
            m: label.m.map(|m| norm.apply(m)),
        },
        normalisation: norm,
        intrinsics: crop_intrinsics(&ctx.camera, &crop),
        crop,
        depth_scale_m: ctx.camera.depth_scale_m,
        points: PointsJson { count: points, distinct },
        segment_confidence: seg.confidence,
        axis_centre: label.axis_centre.clone(),
        hand_confidence: label.hand_confidence,
        contact: label.contact.clone(),
        p_source: label.p_source.clone(),
        p_missing: label.p_missing.clone(),
        joint_deg: label.joint_deg,
        joint_mm: label.joint_mm,
        qa_flags: &e.qa_flags,
        qa_score: e.qa_score,
        frame_flags,
    };
    let side = crop.size as usize;
    let files = vec![
        ("colour.png", colour_png),
        // Cropped straight from the frame's little-endian bytes into the file.
        (
            "depth.npy",
            npy_filled::<u16>(&[side, side], |data| {
                crop_nearest_into(depth, width, height, &crop, data.as_chunks_mut::<2>().0);
            }),
        ),
        // The episode's own 1-bit mask PNG (an empty crop, which cannot happen, gives none).
        ("mask.png", vrgps_storage::mask_png(crop.size, crop.size, &mask_crop).unwrap_or_default()),
        ("xyz.npy", npy::<f32>(&xyz, &[points, 3])),
        ("rgb.npy", npy::<u8>(&colours, &[points, 3])),
        ("json", serde_json::to_vec(&json).unwrap_or_default()),
    ];
    Ok(Sample { key, files })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_crop_fits_the_object_and_its_intrinsics_project_alike() {
        // A 100×60 box in an 848×480 image: the crop is 640 px, at full resolution, inside
        // the image across, padded down.
        let crop = Crop::around([400, 200, 500, 260], 848, 480, 640);
        assert_eq!(crop.side, 640);
        assert_eq!((crop.x0, crop.y0), (130, -80));
        // A box bigger than the crop: scaled down, centred on it.
        let big = Crop::around([0, 0, 800, 400], 848, 480, 640);
        assert_eq!(big.side, 960);
        assert!(big.scale() < 1.0);
        // A small image: the crop is the image's longer side, scaled up.
        let small = Crop::around([100, 100, 140, 130], 424, 240, 640);
        assert_eq!(small.side, 424);
        assert_eq!(small.x0, 0);

        let camera = vrgps_protocol::samples::camera_info(848, 480);
        let c = &camera.colour;
        for crop in [crop, big, small] {
            let k = crop_intrinsics(&camera, &crop);
            // A point that projects to source pixel (u, v) projects in the crop to where
            // the resampling puts that pixel.
            for (x, y, z) in [(0.1, -0.05, 0.8), (-0.2, 0.1, 1.5)] {
                let (u, v) = (
                    f64::from(c.fx) * x / z + f64::from(c.cx),
                    f64::from(c.fy) * y / z + f64::from(c.cy),
                );
                let (cu, cv) = (k.fx * x / z + k.cx, k.fy * y / z + k.cy);
                // Inverse of `Crop::source`.
                let back = |o: f64, origin: i64| origin as f64 + (o + 0.5) / crop.scale() - 0.5;
                assert!((back(cu, crop.x0) - u).abs() < 1e-9, "{crop:?}");
                assert!((back(cv, crop.y0) - v).abs() < 1e-9, "{crop:?}");
            }
        }
    }

    #[test]
    fn cropped_runs_are_the_runs_of_the_cropped_mask() {
        let (w, h) = (37u32, 23u32);
        let mut rng = SplitMix(7);
        for case in 0..200 {
            // Blobs and stripes, so runs cross rows.
            let mask: Vec<u8> = (0..w * h)
                .map(|i| {
                    let (x, y) = (i % w, i / w);
                    u8::from((x + 2 * y + case) % 11 < 4 || rng.below(9) == 0)
                })
                .collect();
            let runs = vrgps_segment::mask_runs(&mask);
            let size = [20, 37, 41, 60][case as usize % 4];
            let side = [size, size + 9][case as usize % 2];
            let (x0, y0) = (rng.below(70) as i64 - 30, rng.below(50) as i64 - 25);
            let crop = Crop { x0, y0, side, size };
            assert_eq!(
                crop_runs(&runs, w, h, &crop),
                vrgps_segment::mask_runs(&crop_nearest(&mask, w, h, &crop)),
                "case {case}: {crop:?}"
            );
        }
    }

    #[test]
    fn resampling_keeps_values_and_pads_with_zeros() {
        // A 4×2 image cropped at its own scale, shifted by one pixel left.
        let image: Vec<u16> = (1..=8).collect();
        let crop = Crop { x0: -1, y0: 0, side: 4, size: 4 };
        let out = crop_nearest(&image, 4, 2, &crop);
        assert_eq!(&out[..4], &[0, 1, 2, 3]);
        assert_eq!(&out[4..8], &[0, 5, 6, 7]);
        assert!(out[8..].iter().all(|v| *v == 0));
        // Bilinear at twice the size: a flat colour stays flat inside, zeros outside.
        let rgb = vec![200u8; 4 * 2 * 3];
        let up = crop_rgb(&rgb, 4, 2, &Crop { x0: 0, y0: 0, side: 4, size: 8 });
        assert_eq!(&up[3 * 8 + 3..3 * 8 + 6], &[200, 200, 200]);
        assert_eq!(&up[7 * 8 * 3..7 * 8 * 3 + 3], &[0, 0, 0], "rows below the image");
    }

    #[test]
    fn a_crop_at_its_own_scale_is_the_same_as_resampling_it() {
        let (w, h) = (37u32, 23u32);
        let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i * 7 % 251) as u8).collect();
        let depth: Vec<u16> = (0..w * h).map(|i| (i * 13 % 4000) as u16).collect();
        for (x0, y0) in [(-5, -3), (0, 0), (10, 4), (30, 20), (-40, 0)] {
            let crop = Crop { x0, y0, side: 16, size: 16 };
            assert!(crop.is_copy());
            // The resampling path of the same crop, by a scale of exactly 1.
            let mut sampled = vec![0u8; 16 * 16 * 3];
            let (xs, ys) = (taps(&crop, x0, w), taps(&crop, y0, h));
            for (oy, ty) in ys.iter().enumerate() {
                for (ox, tx) in xs.iter().enumerate() {
                    if ty.w0 > 0 && tx.w0 > 0 {
                        let i = (ty.i0 * w as usize + tx.i0) * 3;
                        sampled[(oy * 16 + ox) * 3..][..3].copy_from_slice(&rgb[i..i + 3]);
                    }
                }
            }
            assert_eq!(crop_rgb(&rgb, w, h, &crop), sampled, "{crop:?}");
            // The PNG made from the image's rows holds the same pixels.
            let png_bytes = crop_rgb_png(&rgb, w, h, &crop);
            let mut reader =
                png::Decoder::new(std::io::Cursor::new(png_bytes)).read_info().expect("png");
            let mut decoded = vec![0; reader.output_buffer_size().expect("size")];
            reader.next_frame(&mut decoded).expect("frame");
            assert_eq!(decoded, sampled, "{crop:?}");
            let near = crop_nearest(&depth, w, h, &crop);
            for (oy, ty) in ys.iter().enumerate() {
                for (ox, tx) in xs.iter().enumerate() {
                    let want =
                        if ty.w0 > 0 && tx.w0 > 0 { depth[ty.i0 * w as usize + tx.i0] } else { 0 };
                    assert_eq!(near[oy * 16 + ox], want, "{crop:?} at {ox}, {oy}");
                }
            }
        }
    }

    #[test]
    fn point_sampling_is_deterministic_distinct_when_it_can_be() {
        let is_permutation = |picks: &[(u32, u32)]| {
            let mut slots: Vec<u32> = picks.iter().map(|p| p.1).collect();
            slots.sort_unstable();
            slots == (0..picks.len() as u32).collect::<Vec<_>>()
        };
        // Fewer picked than left out, more, all, and every size of the last bit word.
        for (n, count) in [(1000, 300), (1000, 700), (64, 64), (65, 3), (130, 129), (1, 1)] {
            let a = sample_picks(n, count, 5);
            assert_eq!(a, sample_picks(n, count, 5));
            assert_eq!(a.len(), count);
            assert!(a.windows(2).all(|w| w[0].0 < w[1].0), "distinct, in order: {n} {count}");
            assert!(a.iter().all(|p| (p.0 as usize) < n));
            assert!(is_permutation(&a), "{n} {count}");
        }
        assert_ne!(sample_picks(1000, 300, 5), sample_picks(1000, 300, 6));
        let b = sample_picks(10, 25, 1);
        assert_eq!(b.len(), 25);
        assert!(b.windows(2).all(|w| w[0].0 <= w[1].0));
        let seen: std::collections::BTreeSet<u32> = b.iter().map(|p| p.0).collect();
        assert_eq!(seen.len(), 10, "every point at least once");
        assert!(is_permutation(&b));
    }

    #[test]
    fn point_sampling_is_uniform() {
        // Over 20,000 seeds, every candidate is picked count/n of the time and the first
        // candidate lands in every slot alike, within seven binomial standard deviations.
        for (n, count) in [(50usize, 10usize), (50, 40)] {
            let mut picked = vec![0u32; n];
            let mut first_slot = vec![0u32; count];
            let trials = 20_000u32;
            for seed in 0..trials {
                let picks = sample_picks(n, count, u64::from(seed));
                for p in &picks {
                    picked[p.0 as usize] += 1;
                }
                first_slot[picks[0].1 as usize] += 1;
            }
            let want = f64::from(trials) * count as f64 / n as f64;
            let sd = (want * (1.0 - count as f64 / n as f64)).sqrt();
            for (c, got) in picked.iter().enumerate() {
                assert!((f64::from(*got) - want).abs() < 7.0 * sd, "{n} {count}: {c} {got}");
            }
            let want = f64::from(trials) / count as f64;
            let sd = (want * (1.0 - 1.0 / count as f64)).sqrt();
            for (slot, got) in first_slot.iter().enumerate() {
                assert!((f64::from(*got) - want).abs() < 7.0 * sd, "{n} {count}: {slot} {got}");
            }
        }
    }

    #[test]
    fn the_unit_cube_puts_the_box_in_minus_one_to_one() {
        let n = Normalisation::of(BoxView { min: [0.0, -1.0, 2.0], max: [0.4, 1.0, 3.0] })
            .expect("a box");
        assert_eq!(n.scale, 1.0);
        assert_eq!(n.apply([0.2, 1.0, 2.5]), [0.0, 1.0, 0.0]);
        assert!(Normalisation::of(BoxView::default()).is_none(), "a point has no cube");
    }
}
