//! Segmenting a whole take: its frames decoded, split into two halves segmented on two
//! threads (each half in time order, so each keeps its previous-frame prior), results in
//! frame order.

use std::borrow::Cow;

use opencv::core::Vector;
use opencv::imgcodecs;
use opencv::prelude::*;
use vrgps_geometry::{CameraModel, RayTable};
use vrgps_label::FramePrior;
use vrgps_protocol::{ColourEncoding, ColourImage, DepthEncoding, RgbdFrame};

use crate::SegmentError;
use crate::segmenter::{FrameInput, SegmentFlag, Segmentation, Segmenter};

/// A frame's depth as `u16`s (z16, aligned to colour), or why it cannot be used.
pub fn depth_of(frame: &RgbdFrame) -> Result<Vec<u16>, SegmentError> {
    Ok(depth_bytes(frame)?.chunks_exact(2).map(|b| u16::from_le_bytes([b[0], b[1]])).collect())
}

/// A frame's depth as sent (z16, little-endian, aligned to colour), its size checked.
pub fn depth_bytes(frame: &RgbdFrame) -> Result<&[u8], SegmentError> {
    let d = &frame.depth;
    let (width, height) = (u32::from(d.width), u32::from(d.height));
    if d.encoding != DepthEncoding::Z16
        || !d.aligned_to_colour
        || d.data.len() != (width * height * 2) as usize
    {
        return Err(SegmentError::BadImage { len: d.data.len(), width, height });
    }
    Ok(&d.data)
}

/// The pixels of `colour`: rgb8 as sent (its length checked), JPEG decoded by OpenCV with
/// `jpeg_flag` (`IMREAD_COLOR` gives BGR, `IMREAD_GRAYSCALE` gray) and checked against the
/// size the message states. `rgb8` turns rgb8 bytes into the caller's form.
pub(crate) fn pixels_of<'a>(
    colour: &'a ColourImage,
    jpeg_flag: i32,
    rgb8: impl FnOnce(&'a [u8]) -> Cow<'a, [u8]>,
) -> Result<Cow<'a, [u8]>, SegmentError> {
    let (width, height) = (u32::from(colour.width), u32::from(colour.height));
    let bad = || SegmentError::BadImage { len: colour.data.len(), width, height };
    match colour.encoding {
        ColourEncoding::Rgb8 => {
            if colour.data.len() != (width * height * 3) as usize {
                return Err(bad());
            }
            Ok(rgb8(&colour.data))
        }
        ColourEncoding::Jpeg => {
            let buf: Vector<u8> = Vector::from_slice(&colour.data);
            let m = imgcodecs::imdecode(&buf, jpeg_flag)?;
            if m.cols() != width as i32 || m.rows() != height as i32 {
                return Err(bad());
            }
            Ok(Cow::Owned(m.data_bytes()?.to_vec()))
        }
    }
}

/// A frame's colour as packed 8-bit pixels (RGB as sent, BGR when decoded from JPEG: only
/// colour statistics use it).
pub fn colour_of(colour: &ColourImage) -> Result<Vec<u8>, SegmentError> {
    pixels_of(colour, imgcodecs::IMREAD_COLOR, Cow::Borrowed).map(Cow::into_owned)
}

/// A frame's colour as packed RGB pixels: rgb8 as sent (borrowed, not copied), JPEG
/// decoded and turned from OpenCV's BGR (exports use it).
pub fn rgb_pixels(colour: &ColourImage) -> Result<Cow<'_, [u8]>, SegmentError> {
    let mut pixels = pixels_of(colour, imgcodecs::IMREAD_COLOR, Cow::Borrowed)?;
    if colour.encoding == ColourEncoding::Jpeg {
        for p in pixels.to_mut().chunks_exact_mut(3) {
            p.swap(0, 2);
        }
    }
    Ok(pixels)
}

/// Frames wider than this are segmented at a whole fraction of their size (README,
/// "Segmentation"): 848×480 at 424×240, a quarter of the pixels.
pub const DEFAULT_MAX_WIDTH_PX: u32 = 424;

/// The camera a take's frames are segmented with.
///
/// A frame wider than the largest width asked for is segmented at `1/step` of its size:
/// every `step`-th pixel of every `step`-th row, which is a camera of `fx/step`,
/// `cx/step` (pixel `u` of the working image is pixel `step·u` of the frame, and its ray
/// is that pixel's ray, so every point is where the full frame puts it). The mask and
/// outlines are scaled back to the frame's size; points, boxes and part centres are
/// 3-D and need nothing.
#[derive(Debug, Clone)]
pub struct TakeCamera {
    /// The colour camera (the frames' size).
    pub camera: CameraModel,
    /// The camera of the working image (`camera` when `step` is 1).
    pub working: CameraModel,
    /// The working camera's rays.
    pub rays: RayTable,
    /// Metres per depth unit.
    pub depth_scale_m: f32,
    /// Pixels of the frame per pixel of the working image, along each axis.
    pub step: u32,
}

impl TakeCamera {
    /// The camera, segmented at full size.
    pub fn new(camera: CameraModel, depth_scale_m: f32) -> TakeCamera {
        TakeCamera::at_most(camera, depth_scale_m, 0)
    }

    /// The camera, segmented at no more than `max_width_px` wide (0: at full size).
    pub fn at_most(camera: CameraModel, depth_scale_m: f32, max_width_px: u32) -> TakeCamera {
        let step = if max_width_px == 0 { 1 } else { camera.width.div_ceil(max_width_px).max(1) };
        let k = f64::from(step);
        let working = CameraModel {
            width: camera.width / step,
            height: camera.height / step,
            fx: camera.fx / k,
            fy: camera.fy / k,
            cx: camera.cx / k,
            cy: camera.cy / k,
            ..camera.clone()
        };
        let rays = RayTable::new(&working);
        TakeCamera { camera, working, rays, depth_scale_m, step }
    }

    /// Every `step`-th value of every `step`-th row of a frame-sized image of `channels`
    /// values a pixel.
    fn subsample<T: Copy>(&self, image: &[T], channels: usize) -> Vec<T> {
        let (step, w) = (self.step as usize, self.camera.width as usize);
        let (ww, wh) = (self.working.width as usize, self.working.height as usize);
        let mut out = Vec::with_capacity(ww * wh * channels);
        for y in 0..wh {
            let row = &image[y * step * w * channels..];
            for x in 0..ww {
                out.extend_from_slice(&row[x * step * channels..(x * step + 1) * channels]);
            }
        }
        out
    }

    /// The value at frame pixel `(x, y)` of the working `mask` where its nearest samples
    /// differ: the sample's nearest it in depth (the one it follows when it has none).
    fn edge_pixel(&self, mask: &[u8], depth: &[u16], x: usize, y: usize) -> u8 {
        let (step, w) = (self.step as usize, self.camera.width as usize);
        let (ww, wh) = (self.working.width as usize, self.working.height as usize);
        let (x0, y0) = ((x / step).min(ww - 1), (y / step).min(wh - 1));
        let x1 = if x.is_multiple_of(step) { x0 } else { (x0 + 1).min(ww - 1) };
        let y1 = if y.is_multiple_of(step) { y0 } else { (y0 + 1).min(wh - 1) };
        let d = depth[y * w + x];
        if d == 0 {
            return mask[y0 * ww + x0];
        }
        let gap = |&(sx, sy): &(usize, usize)| {
            let ds = depth[sy * step * w + sx * step];
            if ds == 0 { u16::MAX } else { ds.abs_diff(d) }
        };
        [(x0, y0), (x1, y0), (x0, y1), (x1, y1)]
            .iter()
            .min_by_key(|s| gap(s))
            .map_or(0, |&(sx, sy)| mask[sy * ww + sx])
    }

    /// A working-size segmentation at the frame's size, `depth` the frame's (its
    /// samples' and every other pixel's). A pixel whose nearest samples (up to two along
    /// each axis) agree takes their value; where they differ (the mask's edge), the value
    /// of the sample nearest it in depth, since an object's edge is mostly a step in
    /// depth (the hand in front of it, the room behind it). A pixel without depth takes
    /// the sample it follows. Outlines are scaled.
    fn to_frame(&self, mut seg: Segmentation, depth: &[u16]) -> Segmentation {
        if self.step == 1 {
            return seg;
        }
        let (step, w, h) =
            (self.step as usize, self.camera.width as usize, self.camera.height as usize);
        let ww = self.working.width as usize;
        let wh = self.working.height as usize;
        if !seg.mask.is_empty() && depth.len() == w * h {
            let mut mask = vec![0u8; w * h];
            let mut pixels = 0usize;
            let at = |sx: usize, sy: usize| seg.mask[sy.min(wh - 1) * ww + sx.min(ww - 1)];
            // A block of pixels from one sample up to the next: its pixels' nearest
            // samples are the block's four corners.
            let blocks_x = w.div_ceil(step);
            for by in 0..h.div_ceil(step) {
                for bx in 0..blocks_x {
                    let corners = [(bx, by), (bx + 1, by), (bx, by + 1), (bx + 1, by + 1)];
                    let first = at(bx, by);
                    let agree = corners.iter().all(|&(sx, sy)| at(sx, sy) == first);
                    // Most blocks agree, and are left zero (the mask's background).
                    if agree && first == 0 {
                        continue;
                    }
                    for y in by * step..((by + 1) * step).min(h) {
                        let x0 = bx * step;
                        let run = &mut mask[y * w + x0..y * w + ((bx + 1) * step).min(w)];
                        if agree {
                            run.fill(first);
                            pixels += run.len();
                            continue;
                        }
                        for (dx, v) in run.iter_mut().enumerate() {
                            *v = self.edge_pixel(&seg.mask, depth, x0 + dx, y);
                            pixels += usize::from(*v != 0);
                        }
                    }
                }
            }
            seg.pixels = pixels;
            seg.mask = mask;
        }
        let k = step as f32;
        for outline in &mut seg.contours {
            for p in outline.iter_mut() {
                *p = [p[0] * k, p[1] * k];
            }
        }
        seg.width = self.camera.width;
        seg.height = self.camera.height;
        seg
    }
}

/// Segments one frame, decoding it first; a frame that cannot be decoded gets an empty
/// mask flagged [`SegmentFlag::BadInput`].
pub fn segment_frame(
    segmenter: &mut dyn Segmenter,
    camera: &TakeCamera,
    frame: &RgbdFrame,
    prior: &FramePrior,
    with_colour: bool,
) -> Segmentation {
    let (w, h) = (camera.camera.width, camera.camera.height);
    let n = (w * h) as usize;
    let Ok(depth) = depth_of(frame).and_then(|d| {
        if d.len() == n {
            Ok(d)
        } else {
            Err(SegmentError::BadImage { len: d.len(), width: w, height: h })
        }
    }) else {
        return Segmentation::failed(w, h, SegmentFlag::BadInput);
    };
    let colour = if with_colour { colour_of(&frame.colour).ok() } else { None };
    let colour = colour.filter(|c| c.len() == 3 * n);
    let (working_depth, working_colour) = if camera.step > 1 {
        (Cow::Owned(camera.subsample(&depth, 1)), colour.map(|c| camera.subsample(&c, 3)))
    } else {
        (Cow::Borrowed(&depth[..]), colour)
    };
    let seg = segmenter.segment(&FrameInput {
        camera: &camera.working,
        rays: &camera.rays,
        depth: &working_depth,
        depth_scale_m: camera.depth_scale_m,
        colour: working_colour.as_deref(),
        prior,
    });
    camera.to_frame(seg, &depth)
}

/// Segments `frames` (in time order, each with its prior) on `threads` threads, each with
/// its own segmenter from `make`; `each` turns a frame's segmentation into what the caller
/// keeps (masks are large: keep runs or summaries, not every mask of a take).
pub fn segment_take<T: Send>(
    frames: &[(&RgbdFrame, &FramePrior)],
    camera: &TakeCamera,
    threads: usize,
    with_colour: bool,
    make: &(dyn Fn() -> Box<dyn Segmenter> + Sync),
    each: &(dyn Fn(&RgbdFrame, Segmentation) -> T + Sync),
) -> Vec<T> {
    let threads = threads.clamp(1, frames.len().max(1));
    let chunk = frames.len().div_ceil(threads).max(1);
    std::thread::scope(|scope| {
        let handles: Vec<_> = frames
            .chunks(chunk)
            .map(|part| {
                scope.spawn(move || {
                    let mut segmenter = make();
                    part.iter()
                        .map(|(f, prior)| {
                            each(
                                f,
                                segment_frame(segmenter.as_mut(), camera, f, prior, with_colour),
                            )
                        })
                        .collect::<Vec<T>>()
                })
            })
            .collect();
        // A panic in a segmenter is a bug; it propagates rather than losing frames silently.
        handles
            .into_iter()
            .flat_map(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)))
            .collect()
    })
}

/// A 0/1 mask as runs: `[zeros, ones, zeros, ones, …]` row-major, starting with zeros.
pub fn mask_runs(mask: &[u8]) -> Vec<u32> {
    let mut runs = Vec::new();
    let mut current = 0u8;
    let mut count = 0u32;
    for &v in mask {
        let v = u8::from(v != 0);
        if v == current {
            count += 1;
        } else {
            runs.push(count);
            current = v;
            count = 1;
        }
    }
    runs.push(count);
    runs
}

/// The mask of [`mask_runs`].
pub fn mask_from_runs(runs: &[u32]) -> Vec<u8> {
    let mut mask = Vec::with_capacity(runs.iter().map(|r| *r as usize).sum());
    for (k, r) in runs.iter().enumerate() {
        mask.extend(std::iter::repeat_n((k % 2) as u8, *r as usize));
    }
    mask
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_round_trip() {
        for mask in [vec![], vec![0, 0, 1, 1, 1, 0], vec![1, 1, 0], vec![0], vec![1]] {
            assert_eq!(mask_from_runs(&mask_runs(&mask)), mask, "{mask:?}");
        }
        assert_eq!(mask_runs(&[1, 1, 0]), vec![0, 2, 1]);
    }

    fn d435(width: u32, height: u32) -> CameraModel {
        CameraModel {
            width,
            height,
            fx: 615.2 * f64::from(width) / 848.0,
            fy: 615.9 * f64::from(width) / 848.0,
            cx: 421.7 * f64::from(width) / 848.0,
            cy: 243.1 * f64::from(width) / 848.0,
            model: vrgps_protocol::DistortionModel::BrownConrady,
            coeffs: [0.12, -0.25, 0.001, -0.002, 0.1],
        }
    }

    #[test]
    fn a_working_pixel_sees_along_its_frame_pixels_ray() {
        let camera = TakeCamera::at_most(d435(848, 480), 0.001, 424);
        assert_eq!((camera.step, camera.working.width, camera.working.height), (2, 424, 240));
        let full = RayTable::new(&camera.camera);
        for (u, v) in [(0, 0), (211, 17), (423, 239), (100, 200)] {
            let working = camera.rays.rays[v * 424 + u];
            let frame = full.rays[(2 * v) * 848 + 2 * u];
            let d = (working[0] - frame[0]).abs().max((working[1] - frame[1]).abs());
            assert!(d < 1e-6, "({u}, {v}): {working:?} against {frame:?}");
        }
        // Narrow enough: every pixel; 0: every pixel whatever the width.
        assert_eq!(TakeCamera::at_most(d435(424, 240), 0.001, 424).step, 1);
        assert_eq!(TakeCamera::at_most(d435(848, 480), 0.001, 0).step, 1);
        assert_eq!(TakeCamera::at_most(d435(1280, 720), 0.001, 424).working.width, 320);
    }

    #[test]
    fn a_working_mask_scales_back_to_the_frame() {
        let camera = TakeCamera::at_most(d435(8, 4), 0.001, 4);
        let depth: Vec<u16> = (0..32).collect();
        assert_eq!(camera.subsample(&depth, 1), vec![0, 2, 4, 6, 16, 18, 20, 22]);
        let seg = Segmentation {
            width: 4,
            height: 2,
            mask: vec![0, 1, 1, 0, 0, 0, 1, 0],
            pixels: 3,
            contours: vec![vec![[1.0, 0.5], [2.5, 1.0]]],
            ..Default::default()
        };
        let seg = camera.to_frame(seg, &[1; 32]);
        assert_eq!((seg.width, seg.height, seg.pixels), (8, 4, 12));
        #[rustfmt::skip]
        assert_eq!(seg.mask, vec![
            0, 0, 1, 1, 1, 1, 0, 0,
            0, 0, 1, 1, 1, 1, 0, 0,
            0, 0, 0, 0, 1, 1, 0, 0,
            0, 0, 0, 0, 1, 1, 0, 0,
        ]);
        assert_eq!(seg.contours, vec![vec![[2.0, 1.0], [5.0, 2.0]]]);
        // At the edge, a pixel between samples takes the one nearest it in depth: the
        // object (mask 1) at 500, the room behind it at 900.
        let mut depth = vec![900u16; 32];
        for (i, d) in depth.iter_mut().enumerate() {
            if (2..=5).contains(&(i % 8)) || i % 8 == 1 && i / 8 == 0 {
                *d = 500;
            }
        }
        let edge = Segmentation {
            width: 4,
            height: 2,
            mask: vec![0, 1, 1, 0, 0, 1, 1, 0],
            ..Default::default()
        };
        let edge = camera.to_frame(edge, &depth);
        assert_eq!(&edge.mask[..8], &[0, 1, 1, 1, 1, 1, 0, 0], "row 0");
        assert_eq!(&edge.mask[8..16], &[0, 0, 1, 1, 1, 1, 0, 0], "row 1");
        // A failed frame stays empty, at the frame's size.
        let failed = camera.to_frame(Segmentation::failed(4, 2, SegmentFlag::NoDepth), &[1; 32]);
        assert_eq!((failed.width, failed.height, failed.mask.len()), (8, 4, 0));
    }
}
