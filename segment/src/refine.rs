//! Colour refinement where depth is missing: OpenCV's GrabCut, told what depth already
//! decided (object pixels with depth are certain foreground; pixels whose depth says "not
//! the object" and hand pixels are certain background) and left to decide the pixels
//! without depth near the mask from colour.

use opencv::core::{CV_8UC1, CV_8UC3, Mat, Rect as CvRect, Scalar};
use opencv::imgproc;
use opencv::prelude::*;

use crate::geometric::Rect;

/// Pixels without depth this close to the mask are decided by colour, pixels at 848 wide.
const BAND_PX: usize = 12;

/// Refines `state` (the segmenter's per-pixel classes) inside `roi` by colour. Returns
/// whether GrabCut ran. OpenCV errors leave the mask as it was.
pub(crate) fn refine_by_colour(
    colour: &[u8],
    z: &[f32],
    w: usize,
    roi: Rect,
    state: &mut [u8],
    min_share: f32,
) -> bool {
    run(colour, z, w, roi, state, min_share).unwrap_or(false)
}

fn run(
    colour: &[u8],
    z: &[f32],
    w: usize,
    roi: Rect,
    state: &mut [u8],
    min_share: f32,
) -> Result<bool, opencv::Error> {
    use crate::geometric::{INVALID, OBJECT};
    let (rw, rh) = (roi.x1 - roi.x0, roi.y1 - roi.y0);
    let band = ((BAND_PX as f64 * w as f64 / 848.0).round() as usize).max(2);
    // Unknown: no depth, not hand, within the band of the mask.
    let mut near = vec![0u8; rw * rh];
    let mut object = 0usize;
    for y in 0..rh {
        for x in 0..rw {
            if state[(roi.y0 + y) * w + roi.x0 + x] == OBJECT {
                object += 1;
                let (ya, yb) = (y.saturating_sub(band), (y + band + 1).min(rh));
                for yy in ya..yb {
                    let (xa, xb) = (x.saturating_sub(band), (x + band + 1).min(rw));
                    near[yy * rw + xa..yy * rw + xb].fill(1);
                }
            }
        }
    }
    // Decided by colour: no depth, not a hand, near the mask (filled or not).
    let undecided: Vec<bool> = (0..rw * rh)
        .map(|k| {
            let i = (roi.y0 + k / rw) * w + roi.x0 + k % rw;
            near[k] == 1 && z[i] <= 0.0 && (state[i] == INVALID || state[i] == OBJECT)
        })
        .collect();
    let unknown = undecided.iter().filter(|u| **u).count();
    if object == 0 || (unknown as f32) < min_share * object as f32 {
        return Ok(false);
    }
    let mut image =
        Mat::new_rows_cols_with_default(rh as i32, rw as i32, CV_8UC3, Scalar::all(0.0))?;
    {
        let bytes = image.data_bytes_mut()?;
        for y in 0..rh {
            let src = &colour[((roi.y0 + y) * w + roi.x0) * 3..((roi.y0 + y) * w + roi.x1) * 3];
            bytes[y * rw * 3..(y + 1) * rw * 3].copy_from_slice(src);
        }
    }
    let mut mask =
        Mat::new_rows_cols_with_default(rh as i32, rw as i32, CV_8UC1, Scalar::all(0.0))?;
    {
        let m = mask.data_bytes_mut()?;
        for y in 0..rh {
            for x in 0..rw {
                let k = y * rw + x;
                let s = state[(roi.y0 + y) * w + roi.x0 + x];
                m[k] = if undecided[k] {
                    if s == OBJECT { imgproc::GC_PR_FGD } else { imgproc::GC_PR_BGD }
                } else if s == OBJECT {
                    imgproc::GC_FGD
                } else {
                    // Depth says "not the object", or a hand.
                    imgproc::GC_BGD
                } as u8;
            }
        }
    }
    let (mut bgd, mut fgd) = (Mat::default(), Mat::default());
    imgproc::grab_cut(
        &image,
        &mut mask,
        CvRect::new(0, 0, rw as i32, rh as i32),
        &mut bgd,
        &mut fgd,
        3,
        imgproc::GC_INIT_WITH_MASK,
    )?;
    let m = mask.data_bytes()?;
    for k in 0..rw * rh {
        if undecided[k] {
            let i = (roi.y0 + k / rw) * w + roi.x0 + k % rw;
            let fg = m[k] == imgproc::GC_FGD as u8 || m[k] == imgproc::GC_PR_FGD as u8;
            state[i] = if fg { OBJECT } else { INVALID };
        }
    }
    Ok(true)
}
