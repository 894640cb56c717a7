//! Quality checks on simulated takes: clean takes pass, broken ones are flagged.

mod harness;

use harness::{label_session, realistic, realistic_in};
use vrgps_label::{QaLimits, Timing, assess};
use vrgps_protocol::PartClass;
use vrgps_sim::session::World;

#[test]
fn clean_takes_raise_no_flag_and_measure_the_swept_motion() {
    clean_takes_in(World::Kind);
}

/// The same on the hard world. A bucket's metal handle under the fingers once left too
/// few depth points to model the part at the grasp, and the contact decision then found
/// no hold at all: the pinch alone now decides there.
#[test]
fn clean_takes_on_the_hard_world_raise_no_flag() {
    clean_takes_in(World::Hard);
}

fn clean_takes_in(world: World) {
    let mut failures = Vec::new();
    for class in PartClass::ALL {
        let config = realistic_in(class, 5, world);
        let (labels, _, session) = label_session(&config, Timing::ClockModel);
        let report = assess(&labels, &QaLimits::default());
        let summary: Vec<String> =
            report.checks.iter().map(|c| format!("{} {:.3} {}", c.name, c.value, c.unit)).collect();
        eprintln!("{class:?}: score {:.2}, {summary:?}", report.score);
        if !report.flags().is_empty() {
            failures.push(format!("{class:?}: {:?}", report.flags()));
            continue;
        }
        assert_eq!(report.score, 1.0);
        // The swept motion against the simulated joint's range.
        let object = session.script.object().expect("object");
        let swept = report.checks.iter().find(|c| c.name == "swept").expect("swept").value;
        let truth = object.range.1 - object.range.0;
        if class.is_prismatic() {
            assert!((swept - truth * 1e3).abs() < 25.0, "{class:?}: {swept} mm of {truth} m");
        } else {
            assert!((swept - truth.to_degrees()).abs() < 8.0, "{class:?}: {swept}° of {truth} rad");
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

#[test]
fn a_tracking_jump_and_a_silent_clock_are_flagged() {
    // The tracking origin jumps 0.5 m and 40° in the middle of the take.
    let config =
        harness::SimConfig { origin_jump: Some((5.0, 0.5, 0.7)), ..realistic(PartClass::Door, 2) };
    let (mut labels, _, _) = label_session(&config, Timing::ClockModel);
    let report = assess(&labels, &QaLimits::default());
    assert!(report.flags().contains(&"tracking_jumps"), "{:?}", report.flags());
    assert!(report.score < 1.0);
    labels.clock = None;
    let report = assess(&labels, &QaLimits::default());
    assert!(report.flags().contains(&"clock_uncertainty"), "{:?}", report.flags());
}

#[test]
fn a_short_axis_is_flagged() {
    let (mut labels, _, _) = label_session(&realistic(PartClass::Lid, 4), Timing::ClockModel);
    for f in &mut labels.frames {
        if let (Some(a), Some(b)) = (f.q1, f.q2) {
            // Move q2 to 3 cm from q1 along the same direction.
            let d: Vec<f64> = (0..3).map(|i| b[i] - a[i]).collect();
            let len = d.iter().map(|x| x * x).sum::<f64>().sqrt();
            f.q2 = Some([0, 1, 2].map(|i| a[i] + d[i] / len * 0.03));
        }
    }
    let report = assess(&labels, &QaLimits::default());
    assert!(report.flags().contains(&"axis_too_short"), "{:?}", report.flags());
}

#[test]
fn head_tracking_lost_for_a_while_is_flagged() {
    let (mut labels, _, _) = label_session(&realistic(PartClass::Drawer, 3), Timing::ClockModel);
    assert!(!assess(&labels, &QaLimits::default()).flags().contains(&"head_tracking"));
    // A second of the take with the head not tracked, as the headset reports it.
    let n = labels.frames.len();
    for f in &mut labels.frames[n / 2..n / 2 + 30] {
        f.pose_degraded = true;
    }
    let report = assess(&labels, &QaLimits::default());
    assert!(report.flags().contains(&"head_tracking"), "{:?}", report.flags());
    let check = report.checks.iter().find(|c| c.name == "head_tracking").expect("check");
    assert!((check.value - 30.0 / n as f64).abs() < 1e-9 && check.bound == "at_most");
}
