//! A reviewer's view of a frame: the colour image with the q1–q2 axis, p and the mask's
//! outlines drawn on it, as JPEG; and strips of small frames (OpenCV drawing and codecs).

use opencv::core::{Mat, Point, Scalar, Size, Vector};
use opencv::prelude::*;
use opencv::{imgcodecs, imgproc};
use vrgps_geometry::{CameraModel, Point3};
use vrgps_protocol::{ColourEncoding, ColourImage};

use crate::SegmentError;

/// What to draw on a frame, camera frame (metres) and pixels.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Overlay {
    /// First axis point.
    pub q1: Option<[f64; 3]>,
    /// Second axis point.
    pub q2: Option<[f64; 3]>,
    /// Part point.
    pub p: Option<[f64; 3]>,
    /// Mask outlines, pixels of the full image.
    pub outlines: Vec<Vec<[f32; 2]>>,
}

/// A frame's colour as a BGR `Mat` (JPEG decoded; rgb8 converted).
fn bgr_of(colour: &ColourImage) -> Result<Mat, SegmentError> {
    let (w, h) = (u32::from(colour.width), u32::from(colour.height));
    let bad = || SegmentError::BadImage { len: colour.data.len(), width: w, height: h };
    match colour.encoding {
        ColourEncoding::Jpeg => {
            let buf: Vector<u8> = Vector::from_slice(&colour.data);
            let m = imgcodecs::imdecode(&buf, imgcodecs::IMREAD_COLOR)?;
            if m.empty() {
                return Err(bad());
            }
            Ok(m)
        }
        ColourEncoding::Rgb8 => {
            if colour.data.len() != (w * h * 3) as usize || w == 0 {
                return Err(bad());
            }
            let flat = Mat::new_rows_cols_with_data(1, (w * h * 3) as i32, &colour.data)?;
            let rgb = flat.reshape(3, h as i32)?;
            let mut bgr = Mat::default();
            imgproc::cvt_color_def(&rgb, &mut bgr, imgproc::COLOR_RGB2BGR)?;
            Ok(bgr)
        }
    }
}

fn jpeg(m: &Mat, quality: i32) -> Result<Vec<u8>, SegmentError> {
    let mut out: Vector<u8> = Vector::new();
    let params: Vector<i32> = Vector::from_slice(&[imgcodecs::IMWRITE_JPEG_QUALITY, quality]);
    imgcodecs::imencode(".jpg", m, &mut out, &params)?;
    Ok(out.to_vec())
}

/// The frame with `overlay` drawn (axis and its points red, p green, outlines yellow),
/// scaled to at most `max_width` pixels wide, as JPEG.
pub fn preview_jpeg(
    colour: &ColourImage,
    camera: &CameraModel,
    overlay: &Overlay,
    max_width: u32,
) -> Result<Vec<u8>, SegmentError> {
    let mut image = bgr_of(colour)?;
    let scale = if image.cols() as u32 > max_width && max_width > 0 {
        f64::from(max_width) / f64::from(image.cols())
    } else {
        1.0
    };
    if scale < 1.0 {
        let mut small = Mat::default();
        let size = Size::new(
            (f64::from(image.cols()) * scale).round() as i32,
            (f64::from(image.rows()) * scale).round() as i32,
        );
        imgproc::resize(&image, &mut small, size, 0.0, 0.0, imgproc::INTER_AREA)?;
        image = small;
    }
    // Camera pixels of the colour image as stored (the model may be of another size).
    let sx = scale * f64::from(colour.width.max(1)) / f64::from(camera.width.max(1));
    let sy = scale * f64::from(colour.height.max(1)) / f64::from(camera.height.max(1));
    let px = |p: &[f64; 3]| {
        camera
            .project(&Point3::new(p[0], p[1], p[2]))
            .filter(|_| p[2] > 0.0)
            .map(|[u, v]| Point::new((u * sx).round() as i32, (v * sy).round() as i32))
    };
    let yellow = Scalar::new(0.0, 220.0, 255.0, 0.0);
    let red = Scalar::new(40.0, 40.0, 230.0, 0.0);
    let green = Scalar::new(60.0, 200.0, 60.0, 0.0);
    let outlines: Vector<Vector<Point>> = overlay
        .outlines
        .iter()
        .map(|o| {
            o.iter()
                .map(|q| {
                    Point::new(
                        (f64::from(q[0]) * scale).round() as i32,
                        (f64::from(q[1]) * scale).round() as i32,
                    )
                })
                .collect()
        })
        .collect();
    imgproc::polylines(&mut image, &outlines, true, yellow, 2, imgproc::LINE_AA, 0)?;
    let (a, b) = (overlay.q1.as_ref().and_then(px), overlay.q2.as_ref().and_then(px));
    if let (Some(a), Some(b)) = (a, b) {
        imgproc::line(&mut image, a, b, red, 3, imgproc::LINE_AA, 0)?;
    }
    for q in [a, b].into_iter().flatten() {
        imgproc::circle(&mut image, q, 6, red, -1, imgproc::LINE_AA, 0)?;
    }
    if let Some(p) = overlay.p.as_ref().and_then(px) {
        imgproc::circle(&mut image, p, 7, green, -1, imgproc::LINE_AA, 0)?;
        imgproc::circle(&mut image, p, 8, Scalar::all(255.0), 2, imgproc::LINE_AA, 0)?;
    }
    jpeg(&image, 85)
}

/// The frames side by side, each `thumb_width` wide, as one JPEG.
pub fn strip_jpeg(frames: &[&ColourImage], thumb_width: u32) -> Result<Vec<u8>, SegmentError> {
    let mut tiles: Vector<Mat> = Vector::new();
    for f in frames {
        let image = bgr_of(f)?;
        let h = (f64::from(image.rows()) * f64::from(thumb_width) / f64::from(image.cols().max(1)))
            .round()
            .max(1.0) as i32;
        let mut small = Mat::default();
        imgproc::resize(
            &image,
            &mut small,
            Size::new(thumb_width as i32, h),
            0.0,
            0.0,
            imgproc::INTER_AREA,
        )?;
        tiles.push(small);
    }
    if tiles.is_empty() {
        return Err(SegmentError::BadImage { len: 0, width: 0, height: 0 });
    }
    let mut strip = Mat::default();
    opencv::core::hconcat(&tiles, &mut strip)?;
    jpeg(&strip, 80)
}

#[cfg(test)]
mod tests {
    use super::*;
    use vrgps_protocol::DistortionModel;

    #[test]
    fn draws_on_an_rgb8_frame_and_encodes_jpeg() {
        let (w, h) = (64u16, 48u16);
        let colour = ColourImage {
            encoding: ColourEncoding::Rgb8,
            width: w,
            height: h,
            data: vec![100u8; usize::from(w) * usize::from(h) * 3].into(),
        };
        let camera = CameraModel {
            width: 64,
            height: 48,
            fx: 50.0,
            fy: 50.0,
            cx: 31.5,
            cy: 23.5,
            model: DistortionModel::None,
            coeffs: [0.0; 5],
        };
        let overlay = Overlay {
            q1: Some([-0.4, 0.0, 1.0]),
            q2: Some([0.4, 0.0, 1.0]),
            p: Some([0.0, 0.4, 1.0]),
            outlines: vec![vec![[5.0, 5.0], [20.0, 5.0], [20.0, 20.0]]],
        };
        let jpeg = preview_jpeg(&colour, &camera, &overlay, 32).expect("preview");
        assert_eq!(&jpeg[..2], &[0xFF, 0xD8], "a JPEG");
        let decoded =
            imgcodecs::imdecode(&Vector::<u8>::from_slice(&jpeg), imgcodecs::IMREAD_COLOR)
                .expect("decodes");
        assert_eq!((decoded.cols(), decoded.rows()), (32, 24), "scaled to the width asked");
        // The axis is drawn red across the middle row.
        let px = decoded.at_2d::<opencv::core::Vec3b>(12, 9).expect("pixel");
        assert!(px[2] > 150 && px[1] < 120, "red at the axis: {px:?}");
        let strip = strip_jpeg(&[&colour, &colour], 16).expect("strip");
        let decoded =
            imgcodecs::imdecode(&Vector::<u8>::from_slice(&strip), imgcodecs::IMREAD_COLOR)
                .expect("decodes");
        assert_eq!((decoded.cols(), decoded.rows()), (32, 12));
        let broken = ColourImage { data: vec![1, 2, 3].into(), ..colour };
        assert!(preview_jpeg(&broken, &camera, &overlay, 32).is_err());
    }
}
