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

/// The camera a take's frames are segmented with.
#[derive(Debug, Clone)]
pub struct TakeCamera {
    /// The colour camera.
    pub camera: CameraModel,
    /// Its rays.
    pub rays: RayTable,
    /// Metres per depth unit.
    pub depth_scale_m: f32,
}

impl TakeCamera {
    /// The camera and its ray table.
    pub fn new(camera: CameraModel, depth_scale_m: f32) -> TakeCamera {
        let rays = RayTable::new(&camera);
        TakeCamera { camera, rays, depth_scale_m }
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
    let Ok(depth) = depth_of(frame) else {
        return Segmentation::failed(w, h, SegmentFlag::BadInput);
    };
    let colour = if with_colour { colour_of(&frame.colour).ok() } else { None };
    segmenter.segment(&FrameInput {
        camera: &camera.camera,
        rays: &camera.rays,
        depth: &depth,
        depth_scale_m: camera.depth_scale_m,
        colour: colour.as_deref(),
        prior,
    })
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
}
