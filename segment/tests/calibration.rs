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

/// Every method's errors on one session: (name, rotation °, translation mm).
type SessionErrors = Vec<(String, f64, f64)>;

/// Errors of every method on one session.
fn session_errors(seed: u64) -> SessionErrors {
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
        "seed {seed}: vrgps from {:?} ({}): reprojection {:.3} px (held out {:.3}, unrefined {:.3}), residuals {:.4}° {:.3} mm",
        c.initial_method,
        if c.refined { "refined" } else { "refinement not kept" },
        c.training_px,
        c.validation_px,
        c.unrefined_validation_px,
        c.rotation_residual_deg,
        c.translation_residual_mm
    );
    let mut out: SessionErrors = c
        .methods
        .iter()
        .map(|(m, x, _)| {
            let (r, t) = errors(x, &truth);
            (format!("OpenCV {m:?}"), r, t)
        })
        .collect();
    let (r, t) = errors(&c.refinement, &truth);
    out.push(("vrgps, refinement always kept (for comparison)".into(), r, t));
    let (r, t) = errors(&c.camera_from_headset, &truth);
    out.push(("vrgps".into(), r, t));
    out
}

/// The sessions: twenty seeds, so that the comparison of means is not decided by the
/// luck of one or two sessions (one session's errors vary by 3× between seeds). The
/// method was developed on 11–30; `VRGPS_CALIBRATION_SEEDS=FIRST..=LAST` runs others (the
/// README's table is of 101–120, which nothing was tuned on).
fn seeds() -> Vec<u64> {
    std::env::var("VRGPS_CALIBRATION_SEEDS")
        .ok()
        .and_then(|s| {
            let (a, b) = s.split_once("..=")?;
            Some((a.trim().parse().ok()?..=b.trim().parse().ok()?).collect())
        })
        .unwrap_or_else(|| (11..=30).collect())
}

/// Twenty simulated sessions with the simulator's realistic noise, every method on the
/// same views. Asserted: ours within 1 mm and 0.1° of the true bracket in every session,
/// and our mean rotation and mean translation errors no worse than those of each of
/// OpenCV's methods. Means, because the best of seven methods picked per session, after
/// the fact, is not an estimator anyone can run.
#[test]
fn simulated_sessions_calibrate_within_a_millimetre_and_a_tenth_of_a_degree() {
    let seeds = seeds();
    // Both cores: each thread takes every other session.
    let runs: Vec<SessionErrors> = std::thread::scope(|scope| {
        let halves: Vec<_> = (0..2)
            .map(|half| {
                let seeds = &seeds;
                scope.spawn(move || {
                    seeds
                        .iter()
                        .skip(half)
                        .step_by(2)
                        .map(|s| (*s, session_errors(*s)))
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        let mut all: Vec<(u64, SessionErrors)> =
            halves.into_iter().flat_map(|h| h.join().expect("session thread")).collect();
        all.sort_by_key(|(s, _)| *s);
        all.into_iter().map(|(_, r)| r).collect()
    });
    let n = runs.len() as f64;
    eprintln!("| method | rotation error °: mean / max | translation error mm: mean / max |");
    eprintln!("|---|---|---|");
    let mut means = Vec::new();
    for (k, (name, ..)) in runs[0].iter().enumerate() {
        let rot: Vec<f64> = runs.iter().map(|r| r[k].1).collect();
        let tr: Vec<f64> = runs.iter().map(|r| r[k].2).collect();
        let max = |v: &[f64]| v.iter().copied().fold(0.0, f64::max);
        let (rot_mean, tr_mean) = (rot.iter().sum::<f64>() / n, tr.iter().sum::<f64>() / n);
        eprintln!("| {name} | {rot_mean:.4} / {:.4} | {tr_mean:.3} / {:.3} |", max(&rot), max(&tr));
        means.push((name.clone(), rot_mean, tr_mean));
    }
    for (seed, run) in seeds.iter().zip(&runs) {
        let (_, rot, tr) = run.last().expect("ours");
        assert!(*rot < 0.1 && *tr < 1.0, "seed {seed}: {rot}° {tr} mm");
    }
    let (_, rot, tr) = means.last().expect("ours").clone();
    for (name, opencv_rot, opencv_tr) in means[..means.len() - 2].iter() {
        assert!(rot <= *opencv_rot, "mean rotation error {rot}° vs {name}'s {opencv_rot}°");
        assert!(tr <= *opencv_tr, "mean translation error {tr} mm vs {name}'s {opencv_tr} mm");
    }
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
