//! Calibration from a simulated session (realistic noise) against the simulator's true
//! bracket, beside every OpenCV hand-eye method on the same views.

use vrgps_geometry::Iso3;
use vrgps_protocol::Message;
use vrgps_segment::{BoardSpec, CalibrationLimits, StillLimits, calibrate, observe, session_views};
use vrgps_sim::session::{Session, SimConfig};

const HOST_START_NS: i64 = 1_800_000_000_000_000_000;

/// The messages of a simulated calibration session as the server receives them.
fn session_messages(config: &SimConfig) -> Vec<(i64, Message)> {
    Session::calibration(config.clone(), HOST_START_NS).received_messages().0
}

fn errors(estimate: &Iso3, truth: &Iso3) -> (f64, f64) {
    let d = estimate.inverse() * truth;
    (
        d.rotation.angle().to_degrees(),
        estimate.translation.vector.metric_distance(&truth.translation.vector) * 1e3,
    )
}

/// Errors of every method on one session: (name, rotation °, translation mm).
fn session_errors(seed: u64) -> Vec<(String, f64, f64)> {
    let config = SimConfig { seed, ..SimConfig::default() };
    let truth = config.camera_from_headset();
    let messages = session_messages(&config);
    let (views, camera) = session_views(&messages, &StillLimits::default());
    let camera = camera.expect("CameraInfo");
    assert!(views.len() >= 18, "seed {seed}: {} still views found of 20", views.len());
    let spec = BoardSpec { inner: (9, 7), square_m: 0.03 };
    let observations: Vec<_> =
        views.iter().filter_map(|v| observe(v, &spec, &camera).expect("opencv")).collect();
    assert!(observations.len() >= 15, "seed {seed}: board found in {} views", observations.len());
    let c =
        calibrate(observations, &spec, &camera, &CalibrationLimits::default()).expect("calibrated");
    eprintln!(
        "seed {seed}: vrgps from {:?}: reprojection {:.3} px (held out {:.3}), residuals {:.4}° {:.3} mm",
        c.initial_method,
        c.training_px,
        c.validation_px,
        c.rotation_residual_deg,
        c.translation_residual_mm
    );
    let mut out: Vec<(String, f64, f64)> = c
        .methods
        .iter()
        .map(|(m, x, _)| {
            let (r, t) = errors(x, &truth);
            (format!("OpenCV {m:?}"), r, t)
        })
        .collect();
    let (r, t) = errors(&c.camera_from_headset, &truth);
    out.push(("vrgps (refined)".into(), r, t));
    out
}

/// Two simulated sessions with the simulator's realistic noise. Asserted: within 1 mm and
/// 0.1° of the true bracket in each, and a translation error, on average, no worse than
/// the best OpenCV method's. Rotation is printed beside OpenCV's, not asserted: it is
/// about 0.01° worse on average (README).
#[test]
fn simulated_sessions_calibrate_within_a_millimetre_and_a_tenth_of_a_degree() {
    let seeds = [11u64, 12];
    let runs: Vec<Vec<(String, f64, f64)>> = seeds.iter().map(|s| session_errors(*s)).collect();
    eprintln!("| method | rotation error ° (per session) | translation error mm (per session) |");
    eprintln!("|---|---|---|");
    let mut means = Vec::new();
    for (k, (name, ..)) in runs[0].iter().enumerate() {
        let rot: Vec<f64> = runs.iter().map(|r| r[k].1).collect();
        let tr: Vec<f64> = runs.iter().map(|r| r[k].2).collect();
        let fmt = |v: &[f64], d: usize| {
            v.iter().map(|x| format!("{x:.d$}")).collect::<Vec<_>>().join(", ")
        };
        eprintln!("| {name} | {} | {} |", fmt(&rot, 4), fmt(&tr, 3));
        means.push((name.clone(), rot.iter().sum::<f64>() / 2.0, tr.iter().sum::<f64>() / 2.0));
    }
    for run in &runs {
        let (_, rot, tr) = run.last().expect("ours");
        assert!(*rot < 0.1 && *tr < 1.0, "{rot}° {tr} mm");
    }
    let ours = means.last().expect("ours").2;
    let best = means[..means.len() - 1].iter().map(|m| m.2).fold(f64::MAX, f64::min);
    assert!(ours <= best, "mean translation error {ours} mm vs OpenCV's best {best} mm");
}

#[test]
fn too_few_views_are_refused_with_the_reason() {
    let spec = BoardSpec { inner: (9, 7), square_m: 0.03 };
    let camera = vrgps_geometry::camera::CameraModel {
        width: 848,
        height: 480,
        fx: 600.0,
        fy: 600.0,
        cx: 424.0,
        cy: 240.0,
        model: vrgps_protocol::DistortionModel::None,
        coeffs: [0.0; 5],
    };
    let err =
        calibrate(Vec::new(), &spec, &camera, &CalibrationLimits::default()).expect_err("no views");
    assert!(err.to_string().contains("0 views with the board found"), "{err}");
}
