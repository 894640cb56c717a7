//! The RealSense pinhole camera model with librealsense's distortion conventions.
//!
//! Pixel `(0, 0)` is the centre of the top-left pixel; camera frame +x right, +y down,
//! +z forward, metres. Brown–Conrady (`[k1, k2, p1, p2, k3]`) distorts when projecting and
//! is inverted iteratively when deprojecting; inverse Brown–Conrady the other way round.

use vrgps_protocol::{DistortionModel, Intrinsics};

use crate::math::{Point3, Real};

/// Geometry errors.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GeometryError {
    /// Intrinsics with a focal length that is not positive or finite.
    #[error("invalid intrinsics: {0}")]
    BadIntrinsics(&'static str),
}

/// A calibrated camera.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraModel {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Focal length x, pixels.
    pub fx: Real,
    /// Focal length y, pixels.
    pub fy: Real,
    /// Principal point x, pixels.
    pub cx: Real,
    /// Principal point y, pixels.
    pub cy: Real,
    /// Distortion model.
    pub model: DistortionModel,
    /// `[k1, k2, p1, p2, k3]`.
    pub coeffs: [Real; 5],
}

/// Fixed-point iterations for inverting the distortion; converges to well under 0.01 px
/// for D435 coefficients across the image.
const UNDISTORT_ITERATIONS: usize = 20;

impl CameraModel {
    /// The model of a stream's wire intrinsics.
    pub fn from_intrinsics(i: &Intrinsics) -> Result<CameraModel, GeometryError> {
        if !(i.fx > 0.0 && i.fy > 0.0) {
            return Err(GeometryError::BadIntrinsics("focal lengths must be positive"));
        }
        Ok(CameraModel {
            width: u32::from(i.width),
            height: u32::from(i.height),
            fx: f64::from(i.fx),
            fy: f64::from(i.fy),
            cx: f64::from(i.cx),
            cy: f64::from(i.cy),
            model: i.model,
            coeffs: i.coeffs.map(f64::from),
        })
    }

    /// The wire form.
    pub fn to_intrinsics(&self) -> Intrinsics {
        Intrinsics {
            width: self.width as u16,
            height: self.height as u16,
            fx: self.fx as f32,
            fy: self.fy as f32,
            cx: self.cx as f32,
            cy: self.cy as f32,
            model: self.model,
            coeffs: self.coeffs.map(|c| c as f32),
        }
    }

    #[inline]
    fn brown_conrady(&self, x: Real, y: Real) -> (Real, Real) {
        let [k1, k2, p1, p2, k3] = self.coeffs;
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        (
            x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * radial + 2.0 * p2 * x * y + p1 * (r2 + 2.0 * y * y),
        )
    }

    /// Solves `brown_conrady(x, y) = (xd, yd)` by fixed-point iteration.
    fn invert_brown_conrady(&self, xd: Real, yd: Real) -> (Real, Real) {
        let [k1, k2, p1, p2, k3] = self.coeffs;
        let (mut x, mut y) = (xd, yd);
        for _ in 0..UNDISTORT_ITERATIONS {
            let r2 = x * x + y * y;
            let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
            let dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
            let dy = 2.0 * p2 * x * y + p1 * (r2 + 2.0 * y * y);
            x = (xd - dx) / radial;
            y = (yd - dy) / radial;
        }
        (x, y)
    }

    /// The pixel of a point in the camera frame, or `None` behind (or on) the image plane.
    #[inline]
    pub fn project(&self, p: &Point3) -> Option<[Real; 2]> {
        if p.z <= 0.0 {
            return None;
        }
        let (x, y) = (p.x / p.z, p.y / p.z);
        let (xd, yd) = match self.model {
            DistortionModel::None => (x, y),
            DistortionModel::BrownConrady | DistortionModel::ModifiedBrownConrady => {
                self.brown_conrady(x, y)
            }
            DistortionModel::InverseBrownConrady => self.invert_brown_conrady(x, y),
        };
        Some([xd * self.fx + self.cx, yd * self.fy + self.cy])
    }

    /// The unit-depth ray `(x, y, 1)` through a pixel.
    pub fn ray(&self, pixel: [Real; 2]) -> [Real; 2] {
        let xd = (pixel[0] - self.cx) / self.fx;
        let yd = (pixel[1] - self.cy) / self.fy;
        match self.model {
            DistortionModel::None => (xd, yd),
            DistortionModel::BrownConrady | DistortionModel::ModifiedBrownConrady => {
                self.invert_brown_conrady(xd, yd)
            }
            DistortionModel::InverseBrownConrady => self.brown_conrady(xd, yd),
        }
        .into()
    }

    /// The point at depth `depth_m` (its z, metres) seen at `pixel`.
    pub fn deproject(&self, pixel: [Real; 2], depth_m: Real) -> Point3 {
        let [x, y] = self.ray(pixel);
        Point3::new(x * depth_m, y * depth_m, depth_m)
    }
}

/// The unit-depth ray of every pixel of a camera, computed once: deprojecting a whole
/// depth image then costs two multiplications per pixel instead of a distortion inversion.
#[derive(Debug, Clone, PartialEq)]
pub struct RayTable {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// `(x, y)` of the ray `(x, y, 1)` through each pixel, row-major.
    pub rays: Vec<[f32; 2]>,
}

impl RayTable {
    /// The table of `camera`.
    pub fn new(camera: &CameraModel) -> RayTable {
        let mut rays = Vec::with_capacity((camera.width * camera.height) as usize);
        for v in 0..camera.height {
            for u in 0..camera.width {
                let [x, y] = camera.ray([f64::from(u), f64::from(v)]);
                rays.push([x as f32, y as f32]);
            }
        }
        RayTable { width: camera.width, height: camera.height, rays }
    }

    /// The point at depth `depth_m` seen at pixel `(u, v)`, or `None` outside the image.
    pub fn deproject(&self, u: u32, v: u32, depth_m: Real) -> Option<Point3> {
        if u >= self.width || v >= self.height {
            return None;
        }
        let [x, y] = self.rays[(v * self.width + u) as usize];
        Some(Point3::new(f64::from(x) * depth_m, f64::from(y) * depth_m, depth_m))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn d435(model: DistortionModel) -> CameraModel {
        CameraModel {
            width: 848,
            height: 480,
            fx: 424.0,
            fy: 424.0,
            cx: 423.5,
            cy: 239.5,
            model,
            coeffs: [0.12, -0.25, 0.001, -0.0005, 0.08],
        }
    }

    #[test]
    fn the_principal_point_is_on_the_axis() {
        let cam = d435(DistortionModel::BrownConrady);
        let px = cam.project(&Point3::new(0.0, 0.0, 2.0)).expect("in front");
        assert!((px[0] - 423.5).abs() < 1e-12 && (px[1] - 239.5).abs() < 1e-12);
        assert!(cam.project(&Point3::new(0.0, 0.0, -1.0)).is_none());
    }

    #[test]
    fn the_ray_table_deprojects_as_the_model_does() {
        let cam = d435(DistortionModel::BrownConrady);
        let table = RayTable::new(&cam);
        for (u, v) in [(0u32, 0u32), (423, 239), (847, 479), (100, 400)] {
            let a = table.deproject(u, v, 1.5).expect("inside");
            let b = cam.deproject([f64::from(u), f64::from(v)], 1.5);
            // f32 rays: well under a micrometre at 1.5 m.
            assert!((a - b).norm() < 1e-6, "{a} vs {b}");
        }
        assert!(table.deproject(848, 0, 1.0).is_none());
    }

    proptest! {
        #[test]
        fn project_after_deproject_is_identity(
            u in 0.0f64..848.0, v in 0.0f64..480.0, z in 0.2f64..5.0,
            model in prop::sample::select(vec![DistortionModel::None, DistortionModel::BrownConrady, DistortionModel::InverseBrownConrady]),
        ) {
            let cam = d435(model);
            let p = cam.deproject([u, v], z);
            prop_assert!((p.z - z).abs() < 1e-12);
            let back = cam.project(&p).expect("in front");
            prop_assert!((back[0] - u).abs() < 1e-3 && (back[1] - v).abs() < 1e-3, "{:?} -> {:?}", (u, v), back);
        }
    }
}
