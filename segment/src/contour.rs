//! The mask's outlines as polygons (OpenCV's border following), for the image overlay.

use opencv::core::{Mat, Point, Vector};
use opencv::imgproc;

use crate::SegmentError;

/// The outer outlines of a 0/1 mask, simplified to within a pixel (Douglas–Peucker), in
/// pixel coordinates.
pub fn contours(mask: &[u8], width: u32, height: u32) -> Result<Vec<Vec<[f32; 2]>>, SegmentError> {
    if mask.len() != (width * height) as usize {
        return Err(SegmentError::BadImage { len: mask.len(), width, height });
    }
    let image = Mat::new_rows_cols_with_data(height as i32, width as i32, mask)?;
    let mut found: Vector<Vector<Point>> = Vector::new();
    imgproc::find_contours(
        &image,
        &mut found,
        imgproc::RETR_EXTERNAL,
        imgproc::CHAIN_APPROX_SIMPLE,
        Point::new(0, 0),
    )?;
    let mut out = Vec::with_capacity(found.len());
    for c in &found {
        if c.len() < 3 {
            continue;
        }
        let mut simple: Vector<Point> = Vector::new();
        imgproc::approx_poly_dp(&c, &mut simple, 1.0, true)?;
        out.push(simple.iter().map(|p| [p.x as f32, p.y as f32]).collect());
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_rectangle_has_four_corners() {
        let (w, h) = (20u32, 10u32);
        let mut m = vec![0u8; 200];
        for y in 2..7 {
            for x in 3..15 {
                m[y * 20 + x] = 1;
            }
        }
        let c = contours(&m, w, h).expect("contours");
        assert_eq!(c.len(), 1);
        let mut corners = c[0].clone();
        corners.sort_by(|a, b| a.partial_cmp(b).expect("finite"));
        assert_eq!(corners, vec![[3.0, 2.0], [3.0, 6.0], [14.0, 2.0], [14.0, 6.0]]);
        assert!(contours(&m[..10], w, h).is_err());
    }
}
