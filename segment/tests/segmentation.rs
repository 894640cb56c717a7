//! Segmentation of simulated takes against the simulator's true object mask, all six part
//! classes with the hand in view, beside a plain baseline; and frames that cannot be
//! segmented (no depth, object out of view, hand covering it).
//!
//! Run with `--nocapture` for the per-class table of the README; `VRGPS_SEGMENT_SIZE=848x480`,
//! `VRGPS_SEGMENT_CLASS`, `VRGPS_SEGMENT_SEEDS` (comma-separated), `VRGPS_SEGMENT_CONFIG`
//! (TOML) and `VRGPS_SEGMENT_DUMP` (a directory for PPM pictures of some frames: the mask
//! against the truth, the depth, the colour) are for tuning.

#![allow(clippy::print_stdout)]

use std::collections::HashMap;

use vrgps_geometry::{CameraModel, Capsule, Point3};
use vrgps_label::{FramePrior, LabelConfig, Labeller, TakeFacts, Timing};
use vrgps_protocol::{Message, PartClass, RgbdFrame};
use vrgps_segment::{
    GeometricSegmenter, SegmentConfig, SegmentFlag, Segmenter, TakeCamera, depth_of, iou,
    segment_frame,
};
use vrgps_sim::scene::Label;
use vrgps_sim::session::{FrameTruth, HardParts, Session, SimConfig, World};

const HOST_START_NS: i64 = 1_800_000_000_000_000_000;

/// Per-frame results of one class.
#[derive(Default)]
struct ClassResult {
    /// Frames with a hand in view.
    iou: Vec<f64>,
    /// Every recorded frame with the object in view.
    all_iou: Vec<f64>,
    baseline_iou: Vec<f64>,
    hand_px: u64,
    hand_in_mask_px: u64,
    confidence: Vec<f64>,
    /// Every recorded frame with the object in view: IoU below 0.8 (the tenth
    /// percentile's target), and whether its mask is in doubt (empty, flagged, or below
    /// `LOW_SEGMENT_CONFIDENCE`).
    trust: Vec<(bool, bool)>,
}

impl ClassResult {
    /// Of the frames whose IoU is below 0.8, the share in doubt; of the rest, the share in
    /// doubt.
    fn doubts(&self) -> (f64, f64) {
        let share = |bad: bool| {
            let frames: Vec<bool> =
                self.trust.iter().filter(|(b, _)| *b == bad).map(|(_, d)| *d).collect();
            if frames.is_empty() {
                return if bad { 1.0 } else { 0.0 };
            }
            frames.iter().filter(|d| **d).count() as f64 / frames.len() as f64
        };
        (share(true), share(false))
    }

    fn bad_frames(&self) -> usize {
        self.trust.iter().filter(|(b, _)| *b).count()
    }
}

fn median(v: &[f64]) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    if v.is_empty() { f64::NAN } else { v[v.len() / 2] }
}

fn truth_labels(truth: &FrameTruth) -> Vec<u8> {
    let mut labels = Vec::new();
    for pair in truth.label_runs.chunks_exact(2) {
        labels.extend(std::iter::repeat_n(pair[0] as u8, pair[1] as usize));
    }
    labels
}

/// A simulated take: its frames with their priors and truth, and its camera.
struct Take {
    frames: Vec<(RgbdFrame, FramePrior, FrameTruth)>,
    camera: TakeCamera,
    /// The labeller's own axis (q1, q2) of each frame, before segmentation.
    axes: HashMap<u64, (Point3, Point3)>,
}

fn take(class: PartClass, seed: u64, width: u32, height: u32) -> Take {
    take_of(class, seed, 1, width, height)
}

/// The kind world (the simulator before issue 24), where the single-frame cases below are
/// about the segmenter's own logic, not the world's difficulty.
const KIND: (World, HardParts) =
    (World::Kind, HardParts { hands: false, sensor: false, scene: false, shapes: false });

/// The recorded frames of a session of `takes` takes in the kind world.
fn take_of(class: PartClass, seed: u64, takes: u32, width: u32, height: u32) -> Take {
    take_in(KIND, class, seed, takes, width, height)
}

/// The hard world, with only the parts `VRGPS_SIM_HARD` names (e.g. "hands,sensor": hands,
/// sensor, scene, shapes) when it is set.
fn hard_world() -> (World, HardParts) {
    let hard = std::env::var("VRGPS_SIM_HARD").map_or(HardParts::default(), |parts| HardParts {
        hands: parts.contains("hands"),
        sensor: parts.contains("sensor"),
        scene: parts.contains("scene"),
        shapes: parts.contains("shapes"),
    });
    (World::Hard, hard)
}

/// The recorded frames of a session of `takes` takes in `world`.
fn take_in(
    (world, hard): (World, HardParts),
    class: PartClass,
    seed: u64,
    takes: u32,
    width: u32,
    height: u32,
) -> Take {
    let config = SimConfig {
        hard,
        seed,
        part_class: class,
        takes,
        width,
        height,
        world,
        ..SimConfig::default()
    };
    let mut session = Session::new(config.clone(), HOST_START_NS);
    let (messages, truths) = session.received_messages();
    let mut labeller = Labeller::new(LabelConfig::default());
    let mut frames: HashMap<u64, RgbdFrame> = HashMap::new();
    let mut camera = None;
    for (received, message) in &messages {
        labeller.push(*received, message);
        match message {
            Message::RgbdFrame(f) => {
                frames.insert(f.colour_frame_number, f.clone());
            }
            Message::CameraInfo(c) => camera = Some(c.clone()),
            _ => {}
        }
    }
    let facts = TakeFacts {
        part_class: class,
        interacting: config.interacting_hand,
        camera_from_headset: config.camera_from_headset(),
    };
    let labels = labeller.label(&facts, Timing::ClockModel);
    let priors = labeller.frame_priors(&labels);
    let axes = labels
        .frames
        .iter()
        .filter_map(|f| Some((f.frame_number, (Point3::from(f.q1?), Point3::from(f.q2?)))))
        .collect();
    let truth: HashMap<u64, FrameTruth> = truths.into_iter().map(|t| (t.frame_number, t)).collect();
    let info = camera.expect("CameraInfo");
    let model = CameraModel::from_intrinsics(&info.colour).expect("intrinsics");
    let frames = priors
        .into_iter()
        .filter_map(|prior| {
            let t = truth.get(&prior.frame_number)?.clone();
            let f = frames.remove(&prior.frame_number)?;
            t.recording.then_some((f, prior, t))
        })
        .collect();
    Take { frames, camera: TakeCamera::at_most(model, info.depth_scale_m, max_width()), axes }
}

/// The widest frame segmented at full size: the server's default, or
/// `VRGPS_SEGMENT_MAX_WIDTH` (0: every frame at full size).
fn max_width() -> u32 {
    std::env::var("VRGPS_SEGMENT_MAX_WIDTH")
        .map(|v| v.parse().expect("VRGPS_SEGMENT_MAX_WIDTH"))
        .unwrap_or(vrgps_segment::DEFAULT_MAX_WIDTH_PX)
}

/// The plain baseline: every pixel whose depth is within the object's reach (0.15 m) of
/// the depth at the projected part point.
fn baseline(depth: &[u16], scale: f32, camera: &CameraModel, p: &Point3) -> Vec<u8> {
    let Some([u, v]) = camera.project(p) else { return vec![0; depth.len()] };
    let (w, h) = (camera.width as i64, camera.height as i64);
    let (u, v) = (u.round() as i64, v.round() as i64);
    if u < 0 || v < 0 || u >= w || v >= h {
        return vec![0; depth.len()];
    }
    // The nearest valid depth around p (p itself is often on the fingers).
    let mut zs: Vec<f32> = Vec::new();
    for y in (v - 4).max(0)..(v + 5).min(h) {
        for x in (u - 4).max(0)..(u + 5).min(w) {
            let d = depth[(y * w + x) as usize];
            if d > 0 {
                zs.push(f32::from(d) * scale);
            }
        }
    }
    zs.sort_by(f32::total_cmp);
    let Some(&z) = zs.get(zs.len() / 2) else { return vec![0; depth.len()] };
    depth.iter().map(|&d| u8::from(d > 0 && (f32::from(d) * scale - z).abs() <= 0.15)).collect()
}

/// The settings under test: the defaults, or `VRGPS_SEGMENT_CONFIG` (TOML) for tuning.
fn config() -> SegmentConfig {
    std::env::var("VRGPS_SEGMENT_CONFIG")
        .map(|t| toml::from_str(&t).expect("VRGPS_SEGMENT_CONFIG"))
        .unwrap_or_default()
}

fn evaluate_takes(
    class: PartClass,
    seeds: &[u64],
    takes: u32,
    width: u32,
    height: u32,
) -> ClassResult {
    evaluate_in(KIND, config(), class, seeds, takes, width, height)
}

fn evaluate_in(
    world: (World, HardParts),
    settings: SegmentConfig,
    class: PartClass,
    seeds: &[u64],
    takes: u32,
    width: u32,
    height: u32,
) -> ClassResult {
    evaluate_with(world, settings, class, seeds, (takes, width, height), |_| {})
}

/// [`evaluate_in`] with every frame's prior changed by `change` first.
fn evaluate_with(
    world: (World, HardParts),
    settings: SegmentConfig,
    class: PartClass,
    seeds: &[u64],
    (takes, width, height): (u32, u32, u32),
    change: impl Fn(&mut FramePrior),
) -> ClassResult {
    let mut r = ClassResult::default();
    for &seed in seeds {
        let take = take_in(world, class, seed, takes, width, height);
        let mut segmenter = GeometricSegmenter::new(settings);
        let mut last_frame = None;
        for (frame, prior, truth) in &take.frames {
            // Each take is its own episode, segmented afresh (no mask carried over).
            if last_frame.is_some_and(|n| frame.colour_frame_number > n + 15) {
                segmenter = GeometricSegmenter::new(settings);
            }
            last_frame = Some(frame.colour_frame_number);
            let mut prior = prior.clone();
            change(&mut prior);
            let prior = &prior;
            let seg = segment_frame(&mut segmenter, &take.camera, frame, prior, false);
            let labels = truth_labels(truth);
            let hand_in_view =
                labels.iter().any(|&l| l == Label::LeftHand as u8 || l == Label::RightHand as u8);
            let object: Vec<u8> = labels
                .iter()
                .map(|&l| u8::from(l == Label::ObjectBase as u8 || l == Label::ObjectPart as u8))
                .collect();
            if object.iter().all(|&o| o == 0) {
                continue;
            }
            let mask = if seg.mask.is_empty() { vec![0; object.len()] } else { seg.mask.clone() };
            r.all_iou.push(f64::from(iou(&mask, &object)));
            let doubt = seg.mask.is_empty()
                || !seg.flags.is_empty()
                || seg.confidence < vrgps_label::LOW_SEGMENT_CONFIDENCE;
            r.trust.push((iou(&mask, &object) < 0.8, doubt));
            if std::env::var_os("VRGPS_SEGMENT_UNTRUSTED").is_some()
                && iou(&mask, &object) < 0.8
                && !doubt
            {
                println!(
                    "{} {seed} frame {}: iou {:.3}, confidence {:.2}, hand in view {hand_in_view}",
                    class.name(),
                    frame.colour_frame_number,
                    iou(&mask, &object),
                    seg.confidence
                );
            }
            if !hand_in_view {
                continue;
            }
            r.iou.push(f64::from(iou(&mask, &object)));
            let hand_inside = labels
                .iter()
                .zip(&mask)
                .filter(|(l, m)| {
                    (**l == Label::LeftHand as u8 || **l == Label::RightHand as u8) && **m == 1
                })
                .count();
            if let Ok(dir) = std::env::var("VRGPS_SEGMENT_DUMP")
                && (r.iou.len() % 60 == 30
                    || (*r.iou.last().expect("pushed") < 0.6 && r.iou.len() % 7 == 0)
                    || (hand_inside > 300 && r.iou.len() % 3 == 0))
            {
                dump(&dir, class, seed, r.iou.len(), width, height, &mask, &labels, frame);
                println!(
                    "{} {seed} {}: iou {:.3} flags {:?} conf {:.2} hand inside {hand_inside} px, {} hands tracked",
                    class.name(),
                    r.iou.len(),
                    r.iou.last().expect("pushed"),
                    seg.flags,
                    seg.confidence,
                    prior.hands.len()
                );
            }
            r.confidence.push(f64::from(seg.confidence));
            for (l, m) in labels.iter().zip(&mask) {
                if *l == Label::LeftHand as u8 || *l == Label::RightHand as u8 {
                    r.hand_px += 1;
                    r.hand_in_mask_px += u64::from(*m);
                }
            }
            if let Some(p) = prior.p {
                let depth = depth_of(frame).expect("depth");
                let b = baseline(&depth, take.camera.depth_scale_m, &take.camera.camera, &p);
                r.baseline_iou.push(f64::from(iou(&b, &object)));
            }
        }
    }
    r
}

/// Writes a PPM for looking at: true positives white, missed object pixels red, wrong
/// pixels blue, hand pixels green, the rest the colour image darkened.
#[allow(clippy::too_many_arguments)]
fn dump(
    dir: &str,
    class: PartClass,
    seed: u64,
    k: usize,
    w: u32,
    h: u32,
    mask: &[u8],
    labels: &[u8],
    frame: &RgbdFrame,
) {
    let mut out = format!("P6 {w} {h} 255\n").into_bytes();
    for (i, (&m, &l)) in mask.iter().zip(labels).enumerate() {
        let obj = l == 3 || l == 4;
        let px = match (m == 1, obj) {
            (true, true) => [255, 255, 255],
            (false, true) => [255, 0, 0],
            (true, false) => [0, 0, 255],
            _ if l == 5 || l == 6 => [0, 200, 0],
            _ => [
                frame.colour.data[3 * i] / 3,
                frame.colour.data[3 * i + 1] / 3,
                frame.colour.data[3 * i + 2] / 3,
            ],
        };
        out.extend(px);
    }
    std::fs::write(format!("{dir}/{}-{seed}-{k}.ppm", class.name()), out).expect("dump");
    // The depth beside it: magenta by depth (near bright, 0.2–1.2 m), black without depth.
    let depth = depth_of(frame).expect("depth");
    let mut out = format!("P6 {w} {h} 255\n").into_bytes();
    for &d in &depth {
        let z = f32::from(d) * 0.001;
        let g = if d == 0 { 0 } else { (255.0 * (1.2 - z).clamp(0.0, 1.0)) as u8 };
        // Green repeats every 5 cm, so a surface's continuity shows.
        let fine = if d == 0 { 0 } else { ((d % 50) * 5) as u8 };
        out.extend([g, fine, g]);
    }
    std::fs::write(format!("{dir}/{}-{seed}-{k}-depth.ppm", class.name()), out).expect("dump");
    let mut out = format!("P6 {w} {h} 255\n").into_bytes();
    out.extend(vrgps_segment::rgb_pixels(&frame.colour).expect("colour").iter());
    std::fs::write(format!("{dir}/{}-{seed}-{k}-colour.ppm", class.name()), out).expect("dump");
}

/// Before the hand reaches a drawer, p is in the air and the drawer's axis inside its
/// cabinet: the surface hiding the axis starts the region, so a take's first frames are
/// segmented too (seed 131071's second take once had 57 empty masks, `too_small`).
#[test]
fn a_drawer_is_segmented_before_the_hand_arrives() {
    let r = evaluate_takes(PartClass::Drawer, &[131071], 2, 424, 240);
    assert!(r.all_iou.len() > 300, "{} frames", r.all_iou.len());
    let empty = r.all_iou.iter().filter(|v| **v < 0.05).count();
    assert!(empty * 100 <= r.all_iou.len(), "{empty} of {} frames unsegmented", r.all_iou.len());
    let all = median(&r.all_iou);
    assert!(all >= 0.9, "median IoU over every frame {all:.3}");
}

/// The kind world: every class meets the targets.
#[test]
fn masks_match_the_true_object_with_the_hand_taken_out() {
    check_classes(KIND, &PartClass::ALL);
}

/// The hard world (the simulator's default) against the targets, which it does not
/// meet yet for every class (README, "Segmentation"): run with `--ignored` to measure it.
#[test]
#[ignore = "the hard world's targets are not all met yet (README, Segmentation)"]
fn masks_on_the_hard_world_meet_the_targets() {
    check_classes(hard_world(), &PartClass::ALL);
}

/// The server's working size: 848×480 frames segmented at 424×240 (every second pixel of
/// every second row), their masks scaled back to 848×480 guided by its depth. The thin lid
/// is the class whose edge is the largest share of its mask (0.922 at full size, 0.909
/// this way; README, "Segmentation").
#[test]
fn an_848_frame_segmented_at_half_its_size_meets_the_targets() {
    assert_eq!(848u32.div_ceil(vrgps_segment::DEFAULT_MAX_WIDTH_PX), 2, "half size at 848");
    check_classes_at(KIND, &[PartClass::LidThin], (848, 480));
}

/// Every class's table row in `world`, and the targets held: median IoU ≥ 0.9 (frames with
/// the hand in view, and all frames), 10th percentile ≥ 0.8, at most 2 % of the hand's
/// pixels inside the mask, and every frame below 0.8 in doubt.
fn check_classes(world: (World, HardParts), classes: &[PartClass]) {
    // 424×240 keeps the debug test quick; the README's table is this test's output.
    let size = match std::env::var("VRGPS_SEGMENT_SIZE").as_deref() {
        Ok("848x480") => (848, 480),
        _ => (424, 240),
    };
    check_classes_at(world, classes, size);
}

/// [`check_classes`] at `width`×`height`.
fn check_classes_at(world: (World, HardParts), classes: &[PartClass], (width, height): (u32, u32)) {
    println!(
        "| class | frames | median IoU | p10 IoU | hand inside | baseline median IoU | all frames | all median IoU | all p10 IoU | IoU < 0.8: frames, in doubt | IoU ≥ 0.8: in doubt |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    let mut failures = Vec::new();
    let only = std::env::var("VRGPS_SEGMENT_CLASS").ok();
    // The test's seeds are 21 and 22; `VRGPS_SEGMENT_SEEDS=101,102` measures on others
    // (the README's tables use seeds nothing was tuned on).
    let seeds: Vec<u64> = std::env::var("VRGPS_SEGMENT_SEEDS").map_or(vec![21, 22], |list| {
        list.split(',').map(|s| s.trim().parse().expect("VRGPS_SEGMENT_SEEDS")).collect()
    });
    for &class in classes.iter().filter(|c| only.as_deref().is_none_or(|o| o == c.name())) {
        let r = evaluate_in(world, config(), class, &seeds, 1, width, height);
        assert!(r.iou.len() > 50, "{class:?}: {} frames with the hand in view", r.iou.len());
        let mut sorted = r.iou.clone();
        sorted.sort_by(f64::total_cmp);
        let hand_share = r.hand_in_mask_px as f64 / r.hand_px.max(1) as f64;
        let mut all = r.all_iou.clone();
        all.sort_by(f64::total_cmp);
        let (bad_doubted, good_doubted) = r.doubts();
        println!(
            "| {} | {} | {:.3} | {:.3} | {:.2} % | {:.3} | {} | {:.3} | {:.3} | {}, {:.0} % | {:.0} % |",
            class.name(),
            r.iou.len(),
            median(&r.iou),
            sorted[sorted.len() / 10],
            100.0 * hand_share,
            median(&r.baseline_iou),
            all.len(),
            median(&all),
            all[all.len() / 10],
            r.bad_frames(),
            100.0 * bad_doubted,
            100.0 * good_doubted,
        );
        if median(&all) < 0.9 {
            failures
                .push(format!("{class:?}: median IoU over all frames {:.3} < 0.9", median(&all)));
        }
        if median(&r.iou) < 0.9 {
            failures.push(format!("{class:?}: median IoU {:.3} < 0.9", median(&r.iou)));
        }
        if sorted[sorted.len() / 10] < 0.8 {
            failures.push(format!("{class:?}: p10 IoU {:.3} < 0.8", sorted[sorted.len() / 10]));
        }
        if hand_share > 0.02 {
            failures.push(format!(
                "{class:?}: {:.2} % of the hand inside the mask",
                100.0 * hand_share
            ));
        }
        if bad_doubted < 1.0 {
            failures.push(format!(
                "{class:?}: {:.0} % of {} frames below 0.8 not in doubt",
                100.0 * (1.0 - bad_doubted),
                r.bad_frames()
            ));
        }
        assert!(median(&r.confidence) > 0.5, "{class:?}: confidence {}", median(&r.confidence));
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

/// The hard world's scene alone: a second object of the class beside the object, a box
/// touching its side, the other hand crossing. The 3D clustering keeps the second object
/// out, and the cut at a revolute axis' ends the box beside a lid's hinge or a handle's
/// pivot; without the two the mask takes them in (seed 21: lid 0.886 with them, 0.610
/// without; handle 0.884 and 0.486).
#[test]
fn a_second_object_and_a_box_beside_the_hinge_stay_out_of_the_mask() {
    let scene =
        (World::Hard, HardParts { hands: false, sensor: false, scene: true, shapes: false });
    // The cut above a lying hinge (the next test) off in both, to see these two alone.
    let base = SegmentConfig { above_axis_m: 0.0, ..SegmentConfig::default() };
    let without = SegmentConfig { cluster_voxel_m: 0.0, axis_end_margin_m: 0.0, ..base };
    for class in [PartClass::Lid, PartClass::Handle] {
        let with = evaluate_in(scene, base, class, &[21], 1, 424, 240);
        let before = evaluate_in(scene, without, class, &[21], 1, 424, 240);
        let (now, then) = (median(&with.all_iou), median(&before.all_iou));
        println!("{class:?}: median IoU {now:.3} (without {then:.3})");
        assert!(now >= 0.85, "{class:?}: median IoU {now:.3}");
        assert!(then < 0.75, "{class:?}: without them {then:.3}");
    }
}

/// The same scene with a box standing against a book or a stapler: what rises above the
/// hinge but for the part is cut (seed 21: lid-book 0.869, 0.634 without the cut; lid-thin
/// 0.631 and 0.448; with the lid's body off too, the next test, 0.764 and 0.575).
#[test]
fn a_box_against_a_book_or_a_stapler_is_cut_above_the_hinge() {
    let scene =
        (World::Hard, HardParts { hands: false, sensor: false, scene: true, shapes: false });
    let without = SegmentConfig { above_axis_m: 0.0, ..SegmentConfig::default() };
    for class in [PartClass::LidBook, PartClass::LidThin] {
        let with = evaluate_in(scene, SegmentConfig::default(), class, &[21], 1, 424, 240);
        let before = evaluate_in(scene, without, class, &[21], 1, 424, 240);
        let (now, then) = (median(&with.all_iou), median(&before.all_iou));
        println!("{class:?}: median IoU {now:.3} (without the cut {then:.3})");
        assert!(now >= then + 0.1, "{class:?}: median IoU {now:.3}, without the cut {then:.3}");
    }
}

/// A box standing against a booklet's spine touches it below the hinge, where the cut
/// above the axis cannot reach; a lid's body lies on one side of its hinge, out to where
/// the part rested, so what lies behind the spine goes (seed 22, scene alone: the box on
/// the spine's side).
#[test]
fn a_box_behind_a_books_spine_is_cut_at_any_height() {
    let scene =
        (World::Hard, HardParts { hands: false, sensor: false, scene: true, shapes: false });
    let run = |strip: bool| {
        let r = evaluate_with(
            scene,
            SegmentConfig::default(),
            PartClass::LidBook,
            &[22],
            (1, 424, 240),
            |p| {
                if strip {
                    p.lid_rest = None;
                }
            },
        );
        median(&r.all_iou)
    };
    let (now, then) = (run(false), run(true));
    println!("median IoU {now:.3} (without the lid's body {then:.3})");
    assert!(now >= 0.85, "median IoU {now:.3}");
    assert!(now >= then + 0.05, "median IoU {now:.3}, without the lid's body {then:.3}");
}

/// One frame of a take with the hand in view, for the bad-frame cases.
fn a_frame() -> (RgbdFrame, FramePrior, TakeCamera) {
    let mut t = take(PartClass::Door, 23, 212, 120);
    let k = t.frames.len() / 2;
    let (f, p, _) = t.frames.swap_remove(k);
    (f, p, t.camera)
}

#[test]
fn bad_frames_give_an_empty_mask_a_low_confidence_and_a_flag() {
    let (frame, prior, camera) = a_frame();
    let mut s = GeometricSegmenter::new(SegmentConfig::default());
    let good = segment_frame(&mut s, &camera, &frame, &prior, false);
    assert!(good.pixels > 0 && good.confidence > 0.5, "the frame itself segments: {good:?}");

    // All depth missing.
    let mut no_depth = frame.clone();
    no_depth.depth.data = vec![0u8; no_depth.depth.data.len()].into();
    s.reset();
    let seg = segment_frame(&mut s, &camera, &no_depth, &prior, false);
    assert!(seg.mask.is_empty() && seg.confidence == 0.0, "{:?}", seg.flags);
    assert_eq!(seg.flags, vec![SegmentFlag::NoDepth]);

    // The object out of view: every seed behind the camera.
    let mut away = prior.clone();
    for s in &mut away.seeds {
        s.z = -s.z;
    }
    away.p = away.p.map(|p| Point3::new(p.x, p.y, -p.z));
    let seg = segment_frame(&mut s, &camera, &frame, &away, false);
    assert_eq!((seg.pixels, seg.flags.clone()), (0, vec![SegmentFlag::OutOfView]));

    // A hand covering the object: one big capsule through every seed.
    let mut covered = prior.clone();
    let (a, b) = (prior.seeds[0], prior.seeds[prior.seeds.len() - 1]);
    covered.hands = vec![vec![Capsule { a, b, radius_m: 0.5 }]];
    s.reset();
    let seg = segment_frame(&mut s, &camera, &frame, &covered, false);
    assert!(seg.mask.is_empty() && seg.confidence == 0.0);
    assert_eq!(seg.flags.first(), Some(&SegmentFlag::HandCovers));

    // Depth of the wrong size.
    let mut short = frame.clone();
    short.depth.data = short.depth.data.slice(..10);
    let seg = segment_frame(&mut s, &camera, &short, &prior, false);
    assert_eq!(seg.flags, vec![SegmentFlag::BadInput]);
}

/// A door frame of seed 24 at 424×240 (a third into the take), its true object mask, and
/// the object's first and last image columns.
fn door_frame() -> (RgbdFrame, FramePrior, TakeCamera, Vec<u8>, (usize, usize)) {
    let mut t = take(PartClass::Door, 24, 424, 240);
    let k = t.frames.len() / 3;
    let (frame, prior, truth) = t.frames.swap_remove(k);
    let object: Vec<u8> =
        truth_labels(&truth).iter().map(|&l| u8::from(l == 3 || l == 4)).collect();
    let w = 424usize;
    let cols: Vec<usize> = (0..w).filter(|x| (0..240).any(|y| object[y * w + x] == 1)).collect();
    let columns = (cols[0], *cols.last().expect("object in view"));
    (frame, prior, t.camera, object, columns)
}

/// `frame` with no depth from column `from` to the right edge (424 wide).
fn without_depth_from(frame: &mut RgbdFrame, from: usize) {
    let w = 424usize;
    let mut data = frame.depth.data.to_vec();
    for y in 0..240 {
        for x in from..w {
            data[(y * w + x) * 2] = 0;
            data[(y * w + x) * 2 + 1] = 0;
        }
    }
    frame.depth.data = data.into();
}

#[test]
fn colour_refinement_recovers_object_pixels_without_depth() {
    // Knock the depth out of a band across the object: the depth-only mask loses what is
    // not enclosed; GrabCut gets much of it back from colour.
    let (mut frame, prior, camera, object, (_, right)) = door_frame();
    without_depth_from(&mut frame, right.saturating_sub(25));
    let mut plain = GeometricSegmenter::new(SegmentConfig::default());
    let without = segment_frame(&mut plain, &camera, &frame, &prior, false);
    let mut refined =
        GeometricSegmenter::new(SegmentConfig { colour_refine: true, ..SegmentConfig::default() });
    let with = segment_frame(&mut refined, &camera, &frame, &prior, true);
    let (a, b) = (iou(&without.mask, &object), iou(&with.mask, &object));
    println!("IoU without colour {a:.3}, with GrabCut {b:.3}");
    assert!(b > a + 0.02, "GrabCut should recover pixels: {a:.3} → {b:.3}");
}

/// A mask that stops where the depth does is not trusted: knock the depth out of the
/// object's right side (as a black surface does) and the mask's rim runs along pixels
/// without depth, so the frame is flagged `depth_holes` and its confidence is low; the
/// same frame whole is not.
#[test]
fn a_mask_that_ends_at_missing_depth_is_flagged() {
    let (mut frame, prior, camera, object, (left, right)) = door_frame();
    let whole = segment_frame(
        &mut GeometricSegmenter::new(SegmentConfig::default()),
        &camera,
        &frame,
        &prior,
        false,
    );
    assert!(!whole.flags.contains(&SegmentFlag::DepthHoles), "{:?}", whole.flags);
    assert!(whole.confidence >= vrgps_label::LOW_SEGMENT_CONFIDENCE, "{}", whole.confidence);
    without_depth_from(&mut frame, (left + right) / 2 + 20);
    let holed = segment_frame(
        &mut GeometricSegmenter::new(SegmentConfig::default()),
        &camera,
        &frame,
        &prior,
        false,
    );
    println!(
        "IoU whole {:.3}, holed {:.3}; flags {:?}, confidence {:.2}",
        iou(&whole.mask, &object),
        iou(&holed.mask, &object),
        holed.flags,
        holed.confidence
    );
    assert!(iou(&holed.mask, &object) < 0.8, "the hole should cost the mask");
    assert!(holed.flags.contains(&SegmentFlag::DepthHoles), "{:?}", holed.flags);
    assert!(holed.confidence < vrgps_label::LOW_SEGMENT_CONFIDENCE, "{}", holed.confidence);
}

/// Distance between the line through `a`, `b` and the point `c`, metres.
fn line_point_distance(a: &Point3, b: &Point3, c: &Point3) -> f64 {
    let u = (b - a).normalize();
    let d = c - a;
    (d - u * d.dot(&u)).norm()
}

#[test]
fn a_drawers_axis_passes_through_its_centre_from_the_mask() {
    // The labeller alone puts a prismatic axis through the depth points near p (the hand
    // is among them); with the mask, through the drawer front's centre. Measured across the
    // axis (a line's position along itself is not observable), against the simulator's
    // axis through the drawer's centre.
    let mut before = Vec::new();
    let mut after = Vec::new();
    for seed in [21, 22, 25] {
        let t = take(PartClass::Drawer, seed, 424, 240);
        let mut s = GeometricSegmenter::new(SegmentConfig::default());
        for (frame, prior, truth) in &t.frames {
            let (Some(tq1), Some(tq2)) = (truth.q1, truth.q2) else { continue };
            if !truth.contact {
                continue;
            }
            let (tq1, tq2) = (Point3::from(tq1), Point3::from(tq2));
            let seg = segment_frame(&mut s, &t.camera, frame, prior, false);
            let Some(c) = seg.part_centre else { continue };
            after.push(line_point_distance(&tq1, &tq2, &Point3::from(c)) * 1e3);
            let _ = prior;
            // The labeller's line against the true centre point.
            if let Some((q1, q2)) = t.axes.get(&frame.colour_frame_number) {
                let centre = Point3::from((tq1.coords + tq2.coords) / 2.0);
                before.push(line_point_distance(q1, q2, &centre) * 1e3);
            }
        }
    }
    let (b, a) = (median(&before), median(&after));
    println!(
        "drawer axis offset across the axis: depth near p {b:.1} mm, mask {a:.1} mm ({} frames)",
        after.len()
    );
    assert!(after.len() > 200, "{} frames with a part centre", after.len());
    assert!(a < 10.0, "median offset {a:.1} mm");
    assert!(a < b / 2.0, "the mask halves the offset at least: {b:.1} → {a:.1} mm");
}
