//! Simulated sessions labelled and compared with the simulator's ground truth: shared by
//! the accuracy tests and the accuracy report (`cargo bench -p vrgps-label --bench accuracy`).

#![allow(dead_code)]

use vrgps_geometry::{Point3, iso_from_parts};
use vrgps_label::{LabelConfig, Labeller, TakeFacts, Timing};
use vrgps_protocol::{Message, PartClass};
pub(crate) use vrgps_sim::session::{FrameTruth, Session, SimConfig};

/// Host clock at session time 0.
pub(crate) const HOST_START_NS: i64 = 1_800_000_000_000_000_000;

/// The simulator with every source of error off: exact hands, exact placement, no SLAM
/// jitter, a symmetric network (so a clock exchange has no asymmetry), nothing lost. The
/// clock offset and drift and the hand tracker's 40 ms delay stay on: they are not noise,
/// the clock model and the labeller's hand latency remove them.
pub(crate) fn noise_free(part_class: PartClass, seed: u64) -> SimConfig {
    SimConfig {
        seed,
        part_class,
        takes: 1,
        width: 212,
        height: 120,
        hand_noise_m: 0.0,
        slam_jitter_m: 0.0,
        slam_jitter_rad: 0.0,
        placement_error_m: 0.0,
        wifi_latency_s: (0.005, 0.005),
        wifi_loss: 0.0,
        camera_drop: 0.0,
        world: vrgps_sim::session::World::Kind,
        ..SimConfig::default()
    }
}

/// The simulator's defaults (realistic noise), one take, a small image. The environment
/// variable `VRGPS_HEAD_SWAY_DEG` sets the head's turning instead of the default (the
/// README's sensitivity figures), `VRGPS_SIM_WORLD` (`hard` or `kind`) the world.
pub(crate) fn realistic(part_class: PartClass, seed: u64) -> SimConfig {
    let world = match std::env::var("VRGPS_SIM_WORLD").as_deref() {
        Ok("hard") => vrgps_sim::session::World::Hard,
        Ok("kind") => vrgps_sim::session::World::Kind,
        _ => SimConfig::default().world,
    };
    realistic_in(part_class, seed, world)
}

/// [`realistic`] in `world`, whatever the environment says.
pub(crate) fn realistic_in(
    part_class: PartClass,
    seed: u64,
    world: vrgps_sim::session::World,
) -> SimConfig {
    let defaults = SimConfig::default();
    let head_sway_deg = std::env::var("VRGPS_HEAD_SWAY_DEG")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(defaults.head_sway_deg);
    SimConfig {
        seed,
        part_class,
        takes: 1,
        width: 212,
        height: 120,
        head_sway_deg,
        world,
        ..defaults
    }
}

/// Per-frame errors against the truth.
#[derive(Debug, Clone, Default)]
pub(crate) struct Errors {
    /// |q1 − true q1|, |q2 − true q2|, metres (revolute: the true axis points; prismatic:
    /// the true axis through the part's centre).
    pub(crate) q1_m: Vec<f64>,
    /// See `q1_m`.
    pub(crate) q2_m: Vec<f64>,
    /// q1 and q2 against where the annotator placed them, carried by the true camera pose:
    /// what the system adds, without the annotator's placement error.
    pub(crate) q_as_placed_m: Vec<f64>,
    /// Axis direction error, degrees.
    pub(crate) direction_deg: Vec<f64>,
    /// |p − true p| while the hand holds the part, metres.
    pub(crate) p_m: Vec<f64>,
    /// The same, only where the hand has held the part for 0.1 s either side.
    pub(crate) p_steady_m: Vec<f64>,
    /// |host time the model gives a headset time − the true one|, seconds (for arrival
    /// stamping: |stamp − mid-exposure| of the frames).
    pub(crate) clock_s: Vec<f64>,
    /// |p − true p| in every recorded frame with a p, held or not, metres.
    pub(crate) p_all_m: Vec<f64>,
    /// The same, only where the hand does not hold the part (before the grasp, after the
    /// release), metres.
    pub(crate) p_unheld_m: Vec<f64>,
    /// Recorded frames without p.
    pub(crate) p_missing: usize,
    /// Frames with p more than 100 mm off.
    pub(crate) p_far: usize,
    /// Frames whose contact decision agrees with the truth, and frames decided.
    pub(crate) contact_agrees: usize,
    /// See `contact_agrees`.
    pub(crate) contact_decided: usize,
    /// |joint value − true joint value|, both from the first tracked frame, degrees or mm.
    pub(crate) joint_err: Vec<f64>,
    /// Frames whose clock error is larger than the fit's stated bound.
    pub(crate) clock_uncovered: usize,
    /// Frames in takes without a label (pose or hand missing).
    pub(crate) unlabelled: usize,
    /// Frames in takes.
    pub(crate) frames: usize,
}

fn point(a: [f64; 3]) -> Point3 {
    Point3::new(a[0], a[1], a[2])
}

/// Plays `config` through the labeller with `timing` and compares every recorded frame
/// with the truth. Clock exchanges run every 0.5 s, with one-way delays drawn from the
/// session's Wi-Fi latency range.
pub(crate) fn run(config: &SimConfig, timing: Timing) -> Errors {
    let (labels, truths, session) = label_session(config, timing);
    compare(config, timing, &labels, &truths, &session)
}

/// Plays `config` through the labeller: the labels, the frames' truth and the session.
pub(crate) fn label_session(
    config: &SimConfig,
    timing: Timing,
) -> (vrgps_label::TakeLabels, Vec<FrameTruth>, Session) {
    let (messages, facts, truths, session) = session_messages(config);
    let mut labeller = Labeller::new(LabelConfig::default());
    for (received, message) in &messages {
        labeller.push(*received, message);
    }
    let mut labels = labeller.label(&facts, timing);
    if timing == Timing::ClockModel {
        labeller.track_part(&mut labels, &vrgps_label::MotionConfig::default());
    }
    (labels, truths, session)
}

/// The messages of a simulated session as the server receives them `(received_host_ns,
/// message)`: the camera's `CameraInfo` first, then clock exchanges every 0.5 s
/// (`Session::clock_exchanges`), then everything the session sends. Also the take's facts, the frames' truth and the session.
pub(crate) fn session_messages(
    config: &SimConfig,
) -> (Vec<(i64, Message)>, TakeFacts, Vec<FrameTruth>, Session) {
    let mut session = Session::new(config.clone(), HOST_START_NS);
    let (messages, truths) = session.received_messages();
    let facts = TakeFacts {
        part_class: config.part_class,
        interacting: config.interacting_hand,
        camera_from_headset: config.camera_from_headset(),
    };
    (messages, facts, truths, session)
}

fn compare(
    config: &SimConfig,
    timing: Timing,
    labels: &vrgps_label::TakeLabels,
    truths: &[FrameTruth],
    session: &Session,
) -> Errors {
    let placed = session.script.placed().expect("an annotation session");
    let clock = labels.clock;
    // In contact for 0.1 s either side: the interpolation's neighbours are all on the part.
    // (The simulated hand starts and stops with a step in acceleration, which no sampled
    // track follows exactly; a real hand does not.)
    let contact_at: Vec<(f64, bool)> = truths.iter().map(|t| (t.t_s, t.contact)).collect();
    let steady =
        |t_s: f64| contact_at.iter().filter(|(t, _)| (t - t_s).abs() <= 0.1).all(|(_, c)| *c);
    let mut e = Errors::default();
    let by_frame: std::collections::BTreeMap<u64, &vrgps_label::FrameLabel> =
        labels.frames.iter().map(|f| (f.frame_number, f)).collect();
    let truth_of: std::collections::BTreeMap<u64, &FrameTruth> =
        truths.iter().map(|t| (t.frame_number, t)).collect();
    let first_joint = labels
        .frames
        .iter()
        .find(|f| f.joint_deg.or(f.joint_mm).is_some())
        .and_then(|f| truth_of.get(&f.frame_number))
        .map(|t| t.joint_q);
    for truth in truths.iter().filter(|t| t.recording && !t.dropped) {
        e.frames += 1;
        let Some(label) = by_frame.get(&truth.frame_number) else {
            e.unlabelled += 1;
            continue;
        };
        let (Some(q1), Some(q2), Some(tq1), Some(tq2)) = (label.q1, label.q2, truth.q1, truth.q2)
        else {
            e.unlabelled += 1;
            continue;
        };
        let (q1, q2, tq1, tq2) = (point(q1), point(q2), point(tq1), point(tq2));
        e.q1_m.push((q1 - tq1).norm());
        e.q2_m.push((q2 - tq2).norm());
        let camera_from_world = iso_from_parts(&truth.world_from_camera).inverse();
        if !config.part_class.is_prismatic() {
            for (q, w) in [(q1, placed[0]), (q2, placed[1])] {
                e.q_as_placed_m.push((q - camera_from_world * w).norm());
            }
        } else {
            // Direction only: the axis's position is moved through the part's centre.
        }
        let cos = (q2 - q1).normalize().dot(&(tq2 - tq1).normalize()).clamp(-1.0, 1.0);
        e.direction_deg.push(cos.acos().to_degrees());
        match (label.p, truth.p) {
            (Some(p), Some(tp)) => {
                let err = (point(p) - point(tp)).norm();
                e.p_all_m.push(err);
                if !truth.contact {
                    e.p_unheld_m.push(err);
                }
                e.p_far += usize::from(err > 0.1);
            }
            _ => e.p_missing += 1,
        }
        if let Some(c) = label.contact {
            e.contact_decided += 1;
            e.contact_agrees += usize::from(c.held == truth.contact);
        }
        if let (Some(ours), Some(q0)) = (label.joint_deg.or(label.joint_mm), first_joint) {
            let truth_rel = truth.joint_q - q0;
            let truth_rel = if config.part_class.is_prismatic() {
                truth_rel * 1e3
            } else {
                truth_rel.to_degrees()
            };
            e.joint_err.push((ours - truth_rel).abs());
        }
        if truth.contact
            && let (Some(p), Some(tp)) = (label.p, truth.p)
        {
            e.p_m.push((point(p) - point(tp)).norm());
            if steady(truth.t_s) {
                e.p_steady_m.push((point(p) - point(tp)).norm());
            }
        }
        match (timing, clock) {
            (Timing::ClockModel, Some(fit)) => {
                let headset = session.headset_ns(truth.t_s);
                let error_ns = (fit.to_host_ns(headset) - truth.host_ns).abs() as f64;
                e.clock_s.push(error_ns * 1e-9);
                e.clock_uncovered += usize::from(error_ns > fit.uncertainty_ns());
            }
            _ => e.clock_s.push((label.host_ns - truth.host_ns).abs() as f64 * 1e-9),
        }
    }
    e
}

/// The `q`-quantile (0..=1) of `values` (nearest rank); NaN when empty.
pub(crate) fn quantile(values: &[f64], q: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let i = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1;
    v[i]
}

/// All errors of several runs together.
pub(crate) fn merge(runs: impl IntoIterator<Item = Errors>) -> Errors {
    let mut all = Errors::default();
    for e in runs {
        all.q1_m.extend(e.q1_m);
        all.q2_m.extend(e.q2_m);
        all.q_as_placed_m.extend(e.q_as_placed_m);
        all.direction_deg.extend(e.direction_deg);
        all.p_m.extend(e.p_m);
        all.p_steady_m.extend(e.p_steady_m);
        all.clock_s.extend(e.clock_s);
        all.unlabelled += e.unlabelled;
        all.clock_uncovered += e.clock_uncovered;
        all.p_all_m.extend(e.p_all_m);
        all.p_unheld_m.extend(e.p_unheld_m);
        all.p_missing += e.p_missing;
        all.p_far += e.p_far;
        all.contact_agrees += e.contact_agrees;
        all.contact_decided += e.contact_decided;
        all.joint_err.extend(e.joint_err);
        all.frames += e.frames;
    }
    all
}
