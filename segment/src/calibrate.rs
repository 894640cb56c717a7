//! Headset–camera calibration as a robot-world-hand-eye problem (AX = ZB): unknown
//! `camera_from_headset` (X) and `world_from_board` (Z), from views where the headset is
//! held still with a chessboard in the camera's view.
//!
//! 1. The board's inner corners are found in each view (OpenCV `findChessboardCorners`,
//!    refined by `cornerSubPix`) and its pose in the camera solved (`solvePnP`). A board
//!    whose corner grid is symmetric can be found in either of two orders (a half turn
//!    apart); each view's order is the one whose motion from the first view turns by the
//!    same angle as the headset did (the angle of a rigid motion does not change under
//!    AX = XB).
//! 2. An initial solution from OpenCV: `calibrateRobotWorldHandEye` (Shah, Li) and
//!    `calibrateHandEye` (Tsai, Park, Horaud, Andreff, Daniilidis) are all run; the one
//!    with the lowest reprojection error starts the refinement.
//! 3. Refinement: a bundle adjustment of X, Z and a small correction of each view's head
//!    pose, by Levenberg–Marquardt, on the reprojection error of every corner of the
//!    training views and each correction against its pose's uncertainty. It is run again
//!    with each view's corner accuracy as the last run measured it, until that settles,
//!    so a view whose corners are poorer (a grazing board, say) weighs less.
//! 4. A quarter of the views is held out and reprojected. The refinement is kept only
//!    where it reprojects the held-out views better than its start did; otherwise the
//!    start is the result (and `refined` says so). Rotation and translation residuals (the
//!    spread of `world_from_board` as each view alone implies it) are reported too, and a
//!    calibration over the limits is rejected with the reason.

use nalgebra::{DMatrix, DVector, Rotation3};
use opencv::core::{Mat, Point2f, Point3f, Size, TermCriteria, Vector};
use opencv::prelude::*;
use serde::Serialize;
use vrgps_geometry::camera::CameraModel;
use vrgps_geometry::{Iso3, Point3, UnitQuat, Vec3};

use vrgps_protocol::{ColourImage, RgbdFrame};

use crate::SegmentError;

/// A chessboard: inner corners per row and rows, and the square size.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BoardSpec {
    /// Inner corners along a row (x) and the number of rows (y).
    pub inner: (u32, u32),
    /// Square size, metres.
    pub square_m: f64,
}

impl BoardSpec {
    /// The inner corners in the board frame (centred, z = 0), row-major.
    pub fn object_points(&self) -> Vec<Point3> {
        let (nx, ny) = self.inner;
        let (cx, cy) = (f64::from(nx - 1) / 2.0, f64::from(ny - 1) / 2.0);
        (0..ny)
            .flat_map(|j| (0..nx).map(move |i| (i, j)))
            .map(|(i, j)| {
                Point3::new(
                    (f64::from(i) - cx) * self.square_m,
                    (f64::from(j) - cy) * self.square_m,
                    0.0,
                )
            })
            .collect()
    }
}

/// One still view: the headset's pose (averaged over the still stretch) and a frame.
#[derive(Debug, Clone)]
pub struct StillView {
    /// `world_from_headset` (right-handed; `geometry::unity`).
    pub world_from_headset: Iso3,
    /// The camera frame in the middle of the stretch.
    pub frame: RgbdFrame,
    /// The uncertainty of `world_from_headset` (its still stretch's scatter over √n):
    /// metres and radians.
    pub pose_sd: (f64, f64),
}

/// A view with the board found.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    /// `world_from_headset`.
    pub world_from_headset: Iso3,
    /// The inner corners, pixels, in the board's order.
    pub corners_px: Vec<[f64; 2]>,
    /// The board's pose in the camera (`solvePnP`).
    pub camera_from_board: Iso3,
    /// The uncertainty of `world_from_headset`: metres and radians (1σ per axis).
    pub pose_sd: (f64, f64),
}

/// Hand-eye solvers of OpenCV.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Method {
    /// `calibrateHandEye`, Tsai–Lenz.
    Tsai,
    /// `calibrateHandEye`, Park–Martin.
    Park,
    /// `calibrateHandEye`, Horaud.
    Horaud,
    /// `calibrateHandEye`, Andreff.
    Andreff,
    /// `calibrateHandEye`, Daniilidis (dual quaternions).
    Daniilidis,
    /// `calibrateRobotWorldHandEye`, Shah.
    Shah,
    /// `calibrateRobotWorldHandEye`, Li.
    Li,
}

impl Method {
    /// Every method.
    pub const ALL: [Method; 7] = [
        Method::Tsai,
        Method::Park,
        Method::Horaud,
        Method::Andreff,
        Method::Daniilidis,
        Method::Shah,
        Method::Li,
    ];
}

/// Limits a calibration must meet.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CalibrationLimits {
    /// Fewest views with the board found.
    pub min_views: usize,
    /// Largest RMS reprojection error on the held-out views, pixels.
    pub max_validation_px: f64,
    /// Largest rotation residual, degrees.
    pub max_rotation_deg: f64,
    /// Largest translation residual, millimetres.
    pub max_translation_mm: f64,
}

impl Default for CalibrationLimits {
    fn default() -> Self {
        CalibrationLimits {
            min_views: 12,
            max_validation_px: 1.5,
            max_rotation_deg: 0.5,
            max_translation_mm: 5.0,
        }
    }
}

/// The result.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Calibration {
    /// The calibration.
    #[serde(skip)]
    pub camera_from_headset: Iso3,
    /// Where the board stood.
    #[serde(skip)]
    pub world_from_board: Iso3,
    /// `camera_from_headset` as translation (m) and rotation vector (rad).
    pub camera_from_headset_translation_m: [f64; 3],
    /// See `camera_from_headset_translation_m`.
    pub camera_from_headset_rotation_rad: [f64; 3],
    /// The OpenCV method that started the refinement.
    pub initial_method: Method,
    /// The refinement was kept: it reprojected the held-out views better than its start.
    pub refined: bool,
    /// The start's held-out RMS reprojection error, pixels (what the refinement had to beat).
    pub unrefined_validation_px: f64,
    /// Views used for the fit and held out.
    pub training_views: usize,
    /// See `training_views`.
    pub validation_views: usize,
    /// RMS reprojection error, pixels, on the training and held-out views.
    pub training_px: f64,
    /// See `training_px`.
    pub validation_px: f64,
    /// RMS spread of the board's pose as each view implies it: rotation, degrees.
    pub rotation_residual_deg: f64,
    /// The same, translation, millimetres.
    pub translation_residual_mm: f64,
    /// Every OpenCV method's own result, with its training reprojection error (pixels).
    #[serde(skip)]
    pub methods: Vec<(Method, Iso3, f64)>,
    /// The refinement's own `camera_from_headset`, kept or not (for comparison).
    #[serde(skip)]
    pub refinement: Iso3,
}

fn iso_from_rt(r: &Mat, t: &Mat) -> Result<Iso3, SegmentError> {
    let mut m = [[0.0f64; 3]; 3];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = *r.at_2d::<f64>(i as i32, j as i32)?;
        }
    }
    let rot = Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_fn(|i, j| m[i][j]));
    let tv = Vec3::new(*t.at::<f64>(0)?, *t.at::<f64>(1)?, *t.at::<f64>(2)?);
    Ok(Iso3::from_parts(tv.into(), UnitQuat::from_rotation_matrix(&rot)))
}

fn rt_from_iso(iso: &Iso3) -> Result<(Mat, Mat), SegmentError> {
    let r = iso.rotation.to_rotation_matrix();
    let rows: Vec<[f64; 3]> = (0..3).map(|i| [r[(i, 0)], r[(i, 1)], r[(i, 2)]]).collect();
    let t = iso.translation.vector;
    Ok((Mat::from_slice_2d(&rows)?, Mat::from_slice_2d(&[[t.x], [t.y], [t.z]])?))
}

fn camera_matrix(camera: &CameraModel) -> Result<(Mat, Mat), SegmentError> {
    let k = Mat::from_slice_2d(&[
        [camera.fx, 0.0, camera.cx],
        [0.0, camera.fy, camera.cy],
        [0.0, 0.0, 1.0],
    ])?;
    // librealsense's Brown–Conrady is OpenCV's (k1, k2, p1, p2, k3) model.
    let d = Mat::from_slice_2d(&[camera.coeffs])?;
    Ok((k, d))
}

/// A colour image as 8-bit gray (rgb8 by luma; JPEG decoded by OpenCV).
pub fn gray_of(colour: &ColourImage) -> Result<Vec<u8>, SegmentError> {
    crate::take::pixels_of(colour, opencv::imgcodecs::IMREAD_GRAYSCALE, |rgb| {
        std::borrow::Cow::Owned(
            rgb.chunks_exact(3)
                .map(|p| {
                    ((299 * u32::from(p[0]) + 587 * u32::from(p[1]) + 114 * u32::from(p[2])) / 1000)
                        as u8
                })
                .collect(),
        )
    })
    .map(std::borrow::Cow::into_owned)
}

/// The board's inner corners in an 8-bit gray image (sub-pixel), or `None` when not found.
pub fn detect_board(
    gray: &[u8],
    width: u32,
    height: u32,
    spec: &BoardSpec,
) -> Result<Option<Vec<[f64; 2]>>, SegmentError> {
    if gray.len() != (width * height) as usize {
        return Err(SegmentError::BadImage { len: gray.len(), width, height });
    }
    let image = Mat::new_rows_cols_with_data(height as i32, width as i32, gray)?;
    let pattern = Size::new(spec.inner.0 as i32, spec.inner.1 as i32);
    let mut corners: Vector<Point2f> = Vector::new();
    // The sector-based detector first (robust to blur and perspective, sub-pixel itself);
    // the classic one where it fails.
    let sb = opencv::calib3d::CALIB_CB_NORMALIZE_IMAGE
        | opencv::calib3d::CALIB_CB_EXHAUSTIVE
        | opencv::calib3d::CALIB_CB_ACCURACY;
    if opencv::calib3d::find_chessboard_corners_sb(&image, pattern, &mut corners, sb)? {
        return Ok(Some(corners.iter().map(|c| [f64::from(c.x), f64::from(c.y)]).collect()));
    }
    let flags =
        opencv::calib3d::CALIB_CB_ADAPTIVE_THRESH | opencv::calib3d::CALIB_CB_NORMALIZE_IMAGE;
    if !opencv::calib3d::find_chessboard_corners(&image, pattern, &mut corners, flags)? {
        return Ok(None);
    }
    let criteria = TermCriteria::new(
        opencv::core::TermCriteria_COUNT + opencv::core::TermCriteria_EPS,
        50,
        0.001,
    )?;
    opencv::imgproc::corner_sub_pix(
        &image,
        &mut corners,
        Size::new(5, 5),
        Size::new(-1, -1),
        criteria,
    )?;
    Ok(Some(corners.iter().map(|c| [f64::from(c.x), f64::from(c.y)]).collect()))
}

/// The board's pose in the camera from its corners (`solvePnP`, iterative).
fn board_pose(
    corners: &[[f64; 2]],
    spec: &BoardSpec,
    camera: &CameraModel,
) -> Result<Iso3, SegmentError> {
    let object: Vector<Point3f> = spec
        .object_points()
        .iter()
        .map(|p| Point3f::new(p.x as f32, p.y as f32, p.z as f32))
        .collect();
    let image: Vector<Point2f> =
        corners.iter().map(|c| Point2f::new(c[0] as f32, c[1] as f32)).collect();
    let (k, d) = camera_matrix(camera)?;
    let (mut rvec, mut tvec) = (Mat::default(), Mat::default());
    opencv::calib3d::solve_pnp(
        &object,
        &image,
        &k,
        &d,
        &mut rvec,
        &mut tvec,
        false,
        opencv::calib3d::SOLVEPNP_ITERATIVE,
    )?;
    let r = Vec3::new(*rvec.at::<f64>(0)?, *rvec.at::<f64>(1)?, *rvec.at::<f64>(2)?);
    let t = Vec3::new(*tvec.at::<f64>(0)?, *tvec.at::<f64>(1)?, *tvec.at::<f64>(2)?);
    Ok(Iso3::new(t, r))
}

/// A view's board corners and pose, or `None` when the board is not found.
pub fn observe(
    view: &StillView,
    spec: &BoardSpec,
    camera: &CameraModel,
) -> Result<Option<Observation>, SegmentError> {
    let c = &view.frame.colour;
    let gray = gray_of(c)?;
    let Some(corners_px) = detect_board(&gray, u32::from(c.width), u32::from(c.height), spec)?
    else {
        return Ok(None);
    };
    let camera_from_board = board_pose(&corners_px, spec, camera)?;
    Ok(Some(Observation {
        world_from_headset: view.world_from_headset,
        corners_px,
        camera_from_board,
        pose_sd: view.pose_sd,
    }))
}

/// A half turn about the board's normal: the other order of a symmetric corner grid.
fn half_turn() -> Iso3 {
    Iso3::rotation(Vec3::z() * std::f64::consts::PI)
}

/// Puts every view's corners in the order of the first view's (see the module docs).
fn consistent_order(observations: &mut [Observation], spec: &BoardSpec) {
    if observations.len() < 2 {
        return;
    }
    let n = observations[0].corners_px.len();
    let (first_world_from_headset, first_camera_from_board) =
        (observations[0].world_from_headset, observations[0].camera_from_board);
    for o in observations.iter_mut().skip(1) {
        let headset_motion = o.world_from_headset.inverse() * first_world_from_headset;
        let angle = |camera_from_board: &Iso3| {
            (camera_from_board * first_camera_from_board.inverse()).rotation.angle()
        };
        let a = headset_motion.rotation.angle();
        let flipped = o.camera_from_board * half_turn();
        if (angle(&flipped) - a).abs() < (angle(&o.camera_from_board) - a).abs() {
            o.camera_from_board = flipped;
            // Corner k of one order is corner n − 1 − k of the other (row-major grid).
            debug_assert_eq!(n, (spec.inner.0 * spec.inner.1) as usize);
            o.corners_px.reverse();
        }
    }
}

/// One OpenCV method's `(camera_from_headset, world_from_board)`.
fn opencv_solve(
    observations: &[Observation],
    method: Method,
) -> Result<(Iso3, Iso3), SegmentError> {
    use opencv::calib3d as c;
    let mats = |isos: Vec<Iso3>| -> Result<(Vector<Mat>, Vector<Mat>), SegmentError> {
        let mut rs = Vector::new();
        let mut ts = Vector::new();
        for iso in isos {
            let (r, t) = rt_from_iso(&iso)?;
            rs.push(r);
            ts.push(t);
        }
        Ok((rs, ts))
    };
    let (r_board, t_board) = mats(observations.iter().map(|o| o.camera_from_board).collect())?;
    match method {
        Method::Shah | Method::Li => {
            let (r_base, t_base) =
                mats(observations.iter().map(|o| o.world_from_headset.inverse()).collect())?;
            let (mut rbw, mut tbw, mut rgc, mut tgc) =
                (Mat::default(), Mat::default(), Mat::default(), Mat::default());
            let m = if method == Method::Shah {
                c::RobotWorldHandEyeCalibrationMethod::CALIB_ROBOT_WORLD_HAND_EYE_SHAH
            } else {
                c::RobotWorldHandEyeCalibrationMethod::CALIB_ROBOT_WORLD_HAND_EYE_LI
            };
            c::calibrate_robot_world_hand_eye(
                &r_board, &t_board, &r_base, &t_base, &mut rbw, &mut tbw, &mut rgc, &mut tgc, m,
            )?;
            // base2world: tracking world into the board frame; gripper2cam: headset into camera.
            let board_from_world = iso_from_rt(&rbw, &tbw)?;
            Ok((iso_from_rt(&rgc, &tgc)?, board_from_world.inverse()))
        }
        _ => {
            let (r_headset, t_headset) =
                mats(observations.iter().map(|o| o.world_from_headset).collect())?;
            let (mut r, mut t) = (Mat::default(), Mat::default());
            let m = match method {
                Method::Tsai => c::HandEyeCalibrationMethod::CALIB_HAND_EYE_TSAI,
                Method::Park => c::HandEyeCalibrationMethod::CALIB_HAND_EYE_PARK,
                Method::Horaud => c::HandEyeCalibrationMethod::CALIB_HAND_EYE_HORAUD,
                Method::Andreff => c::HandEyeCalibrationMethod::CALIB_HAND_EYE_ANDREFF,
                _ => c::HandEyeCalibrationMethod::CALIB_HAND_EYE_DANIILIDIS,
            };
            c::calibrate_hand_eye(&r_headset, &t_headset, &r_board, &t_board, &mut r, &mut t, m)?;
            let camera_from_headset = iso_from_rt(&r, &t)?.inverse();
            Ok((camera_from_headset, mean_world_from_board(observations, &camera_from_headset)))
        }
    }
}

/// The board's pose each view implies with `camera_from_headset`.
fn implied_boards(observations: &[Observation], camera_from_headset: &Iso3) -> Vec<Iso3> {
    observations
        .iter()
        .map(|o| o.world_from_headset * camera_from_headset.inverse() * o.camera_from_board)
        .collect()
}

fn mean_world_from_board(observations: &[Observation], camera_from_headset: &Iso3) -> Iso3 {
    crate::still::mean_pose(implied_boards(observations, camera_from_headset).iter())
}

/// RMS reprojection error (pixels) of `observations` under X and Z.
fn reprojection_rms(
    observations: &[Observation],
    camera_from_headset: &Iso3,
    world_from_board: &Iso3,
    spec: &BoardSpec,
    camera: &CameraModel,
) -> f64 {
    let mut r = Vec::new();
    residuals(observations, camera_from_headset, world_from_board, spec, camera, &mut r);
    (r.iter().map(|x| x * x).sum::<f64>() / (r.len() / 2).max(1) as f64).sqrt()
}

fn residuals(
    observations: &[Observation],
    camera_from_headset: &Iso3,
    world_from_board: &Iso3,
    spec: &BoardSpec,
    camera: &CameraModel,
    out: &mut Vec<f64>,
) {
    out.clear();
    let object = spec.object_points();
    for o in observations {
        let camera_from_board =
            camera_from_headset * o.world_from_headset.inverse() * world_from_board;
        for (p, seen) in object.iter().zip(&o.corners_px) {
            match camera.project(&(camera_from_board * p)) {
                Some([u, v]) => out.extend([u - seen[0], v - seen[1]]),
                None => out.extend([1e3, 1e3]),
            }
        }
    }
}

fn to_params(camera_from_headset: &Iso3, world_from_board: &Iso3) -> DVector<f64> {
    let mut x = DVector::zeros(12);
    for (o, iso) in [(0, camera_from_headset), (6, world_from_board)] {
        let r = iso.rotation.scaled_axis();
        let t = iso.translation.vector;
        for k in 0..3 {
            x[o + k] = r[k];
            x[o + 3 + k] = t[k];
        }
    }
    x
}

/// The corner detector's accuracy assumed at first, pixels; the refinement then measures
/// it in each view (the RMS of that view's image residuals) and runs again with those
/// (`calibrate`).
const CORNER_SD_PX: f64 = 0.1;

fn iso_at(x: &DVector<f64>, o: usize) -> Iso3 {
    Iso3::new(Vec3::new(x[o + 3], x[o + 4], x[o + 5]), Vec3::new(x[o], x[o + 1], x[o + 2]))
}

/// The refinement (module docs, step 3) as a bundle adjustment: X, Z and a small
/// correction of every view's headset pose, minimising the corners' reprojection error
/// (in units of the detector's accuracy in that view, `corner_sd_px`) plus each
/// correction measured against that pose's own uncertainty (from its still stretch).
/// Without the corrections, the head poses' noise, which is larger than the image's, would
/// be pushed into X.
fn refine(
    observations: &[Observation],
    start: (Iso3, Iso3),
    spec: &BoardSpec,
    camera: &CameraModel,
    corner_sd_px: &[f64],
) -> Refined {
    let n = 12 + 6 * observations.len();
    let mut x = DVector::zeros(n);
    x.rows_mut(0, 12).copy_from(&to_params(&start.0, &start.1));
    let object = spec.object_points();
    let eval = |x: &DVector<f64>, out: &mut Vec<f64>| {
        out.clear();
        let (camera_from_headset, world_from_board) = (iso_at(x, 0), iso_at(x, 6));
        for (k, o) in observations.iter().enumerate() {
            let sd = corner_sd_px[k];
            let correction = iso_at(x, 12 + 6 * k);
            let world_from_headset = o.world_from_headset * correction;
            let camera_from_board =
                camera_from_headset * world_from_headset.inverse() * world_from_board;
            for (p, seen) in object.iter().zip(&o.corners_px) {
                match camera.project(&(camera_from_board * p)) {
                    Some([u, v]) => out.extend([(u - seen[0]) / sd, (v - seen[1]) / sd]),
                    None => out.extend([1e4, 1e4]),
                }
            }
            let (sd_m, sd_rad) = o.pose_sd;
            for c in 0..3 {
                out.push(x[12 + 6 * k + c] / sd_rad);
                out.push(x[12 + 6 * k + 3 + c] / sd_m);
            }
        }
        out.iter().map(|v| v * v).sum::<f64>()
    };
    let mut r = Vec::new();
    let mut cost = eval(&x, &mut r);
    let mut lambda = 1e-3;
    let mut rk = Vec::new();
    for _ in 0..100 {
        let base = DVector::from_vec(r.clone());
        let mut jac = DMatrix::zeros(base.len(), n);
        for k in 0..n {
            let h = 1e-8;
            let mut xk = x.clone();
            xk[k] += h;
            eval(&xk, &mut rk);
            for (i, v) in rk.iter().enumerate() {
                jac[(i, k)] = (v - base[i]) / h;
            }
        }
        let jt = jac.transpose();
        let jtj = &jt * &jac;
        let g = &jt * &base;
        let mut improved = false;
        for _ in 0..10 {
            let mut a = jtj.clone();
            for k in 0..n {
                a[(k, k)] *= 1.0 + lambda;
            }
            let Some(step) = a.lu().solve(&(-&g)) else { break };
            let candidate = &x + &step;
            let c = eval(&candidate, &mut rk);
            if c < cost {
                let done = (cost - c) < 1e-10 * cost.max(1e-30);
                x = candidate;
                cost = c;
                std::mem::swap(&mut r, &mut rk);
                lambda = (lambda / 10.0).max(1e-12);
                improved = true;
                if done {
                    return Refined::at(&x, &r, corner_sd_px);
                }
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    Refined::at(&x, &r, corner_sd_px)
}

/// What a refinement found: X, Z, and each view's RMS image residual per coordinate
/// (pixels): the detector's accuracy in that view, as measured.
struct Refined {
    camera_from_headset: Iso3,
    world_from_board: Iso3,
    image_sd_px: Vec<f64>,
}

impl Refined {
    /// From the parameters and the weighted residuals (per view: the corners' u, v, then
    /// the six pose terms).
    fn at(x: &DVector<f64>, r: &[f64], corner_sd_px: &[f64]) -> Refined {
        let per_view = r.len() / corner_sd_px.len().max(1);
        let image_sd_px = r
            .chunks(per_view.max(1))
            .zip(corner_sd_px)
            .map(|(v, sd)| {
                let image = &v[..v.len().saturating_sub(6)];
                sd * (image.iter().map(|e| e * e).sum::<f64>() / image.len().max(1) as f64).sqrt()
            })
            .collect();
        Refined { camera_from_headset: iso_at(x, 0), world_from_board: iso_at(x, 6), image_sd_px }
    }
}

/// The RMS spread (rotation degrees, translation mm) of the board's pose across views.
fn spread(
    observations: &[Observation],
    camera_from_headset: &Iso3,
    world_from_board: &Iso3,
) -> (f64, f64) {
    let boards = implied_boards(observations, camera_from_headset);
    let n = boards.len().max(1) as f64;
    let rot = (boards
        .iter()
        .map(|b| b.rotation.angle_to(&world_from_board.rotation).powi(2))
        .sum::<f64>()
        / n)
        .sqrt();
    let tr = (boards
        .iter()
        .map(|b| (b.translation.vector - world_from_board.translation.vector).norm_squared())
        .sum::<f64>()
        / n)
        .sqrt();
    (rot.to_degrees(), tr * 1e3)
}

/// Calibrates from the observed views (see the module docs).
pub fn calibrate(
    mut observations: Vec<Observation>,
    spec: &BoardSpec,
    camera: &CameraModel,
    limits: &CalibrationLimits,
) -> Result<Calibration, SegmentError> {
    if observations.len() < limits.min_views.max(4) {
        return Err(SegmentError::TooFewViews {
            found: observations.len(),
            needed: limits.min_views.max(4),
        });
    }
    consistent_order(&mut observations, spec);
    // Every fourth view is held out for validation.
    let (mut training, mut validation) = (Vec::new(), Vec::new());
    for (k, o) in observations.into_iter().enumerate() {
        if k % 4 == 3 { validation.push(o) } else { training.push(o) }
    }
    let mut methods = Vec::new();
    for method in Method::ALL {
        if let Ok((x, z)) = opencv_solve(&training, method) {
            let px = reprojection_rms(&training, &x, &z, spec, camera);
            if px.is_finite() {
                methods.push((method, x, px));
            }
        }
    }
    let &(initial_method, x0, _) = methods
        .iter()
        .min_by(|a, b| a.2.total_cmp(&b.2))
        .ok_or_else(|| SegmentError::OpenCv("no hand-eye method gave a solution".into()))?;
    let z0 = mean_world_from_board(&training, &x0);
    // The corners' weight against the head poses' is only right with the detector's real
    // accuracy, which differs from view to view (a board seen at a grazing angle gives
    // poorer corners). So the refinement runs again with each view's accuracy as it
    // measured it, until every one settles (within 5 %); 0.02 px is the floor.
    let mut corner_sd_px = vec![CORNER_SD_PX; training.len()];
    let mut refined = refine(&training, (x0, z0), spec, camera, &corner_sd_px);
    for _ in 0..4 {
        let measured: Vec<f64> = refined.image_sd_px.iter().map(|s| s.max(0.02)).collect();
        let settled = measured.iter().zip(&corner_sd_px).all(|(m, s)| (m - s).abs() <= 0.05 * s);
        if settled {
            break;
        }
        corner_sd_px = measured;
        let start = (refined.camera_from_headset, refined.world_from_board);
        refined = refine(&training, start, spec, camera, &corner_sd_px);
    }
    // Kept only where it does better on the views it never saw: a refinement that fits the
    // training views' noise can move away from the truth.
    let unrefined_validation_px = reprojection_rms(&validation, &x0, &z0, spec, camera);
    let refined_validation_px = reprojection_rms(
        &validation,
        &refined.camera_from_headset,
        &refined.world_from_board,
        spec,
        camera,
    );
    let keep = refined_validation_px < unrefined_validation_px || unrefined_validation_px.is_nan();
    let (x, z) =
        if keep { (refined.camera_from_headset, refined.world_from_board) } else { (x0, z0) };
    let training_px = reprojection_rms(&training, &x, &z, spec, camera);
    let validation_px = if keep { refined_validation_px } else { unrefined_validation_px };
    let (rotation_residual_deg, translation_residual_mm) = spread(&training, &x, &z);
    let calibration = Calibration {
        camera_from_headset: x,
        world_from_board: z,
        camera_from_headset_translation_m: x.translation.vector.into(),
        camera_from_headset_rotation_rad: x.rotation.scaled_axis().into(),
        initial_method,
        refined: keep,
        unrefined_validation_px,
        training_views: training.len(),
        validation_views: validation.len(),
        training_px,
        validation_px,
        rotation_residual_deg,
        translation_residual_mm,
        methods,
        refinement: refined.camera_from_headset,
    };
    let mut reasons = Vec::new();
    if validation_px.is_nan() || validation_px > limits.max_validation_px {
        reasons.push(format!(
            "held-out reprojection {validation_px:.2} px > {} px",
            limits.max_validation_px
        ));
    }
    if rotation_residual_deg.is_nan() || rotation_residual_deg > limits.max_rotation_deg {
        reasons.push(format!(
            "rotation residual {rotation_residual_deg:.3}° > {}°",
            limits.max_rotation_deg
        ));
    }
    if translation_residual_mm.is_nan() || translation_residual_mm > limits.max_translation_mm {
        reasons.push(format!(
            "translation residual {translation_residual_mm:.2} mm > {} mm",
            limits.max_translation_mm
        ));
    }
    if reasons.is_empty() {
        Ok(calibration)
    } else {
        Err(SegmentError::Rejected(reasons.join("; ")))
    }
}
