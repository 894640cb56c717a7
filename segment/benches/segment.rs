//! Segmenting 848×480 frames of a simulated take (door, hand in view) on one core, against
//! the 60 frames per second target, at full size and at the server's working width; and a
//! lid's frames where the hand holds it, with and without the cut above its hinge (its
//! cost).

use std::collections::{HashMap, HashSet};

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use vrgps_geometry::CameraModel;
use vrgps_label::{FramePrior, LabelConfig, Labeller, TakeFacts, Timing};
use vrgps_protocol::{Message, PartClass, RgbdFrame};
use vrgps_segment::{
    DEFAULT_MAX_WIDTH_PX, GeometricSegmenter, SegmentConfig, TakeCamera, segment_frame,
};
use vrgps_sim::session::{Session, SimConfig};

/// 60 recorded frames of a simulated take of `class` (hard world) with their priors, from
/// the first where `keep` holds, and the take's camera.
fn take_of(
    class: PartClass,
    seed: u64,
    keep: impl Fn(&vrgps_label::FramePrior) -> bool,
) -> (Vec<(RgbdFrame, vrgps_label::FramePrior)>, TakeCamera, (u32, u32)) {
    let config = SimConfig { seed, part_class: class, takes: 1, ..SimConfig::default() };
    let mut session = Session::new(config.clone(), 1_800_000_000_000_000_000);
    let (messages, truths) = session.received_messages();
    let mut labeller = Labeller::new(LabelConfig::default());
    let mut frames: HashMap<u64, RgbdFrame> = HashMap::new();
    let mut camera = None;
    for (t, m) in &messages {
        labeller.push(*t, m);
        match m {
            Message::RgbdFrame(f) => {
                frames.insert(f.colour_frame_number, f.clone());
            }
            Message::CameraInfo(i) => camera = Some(i.clone()),
            _ => {}
        }
    }
    let facts = TakeFacts {
        part_class: config.part_class,
        interacting: config.interacting_hand,
        camera_from_headset: config.camera_from_headset(),
    };
    let labels = labeller.label(&facts, Timing::ClockModel);
    let recording: HashSet<u64> =
        truths.iter().filter(|t| t.recording).map(|t| t.frame_number).collect();
    let take: Vec<_> = labeller
        .frame_priors(&labels)
        .into_iter()
        .filter(|p| recording.contains(&p.frame_number))
        .skip_while(|p| !keep(p))
        .filter_map(|p| Some((frames.remove(&p.frame_number)?, p)))
        .take(60)
        .collect();
    let info = camera.expect("CameraInfo");
    let model = CameraModel::from_intrinsics(&info.colour).expect("camera model");
    (
        take,
        TakeCamera::new(model, info.depth_scale_m),
        (info.colour.width.into(), info.colour.height.into()),
    )
}

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("segment");
    group.sample_size(10);
    // The door: the defaults, and without the 3D clustering, side by side (its cost).
    let (take, camera, (w, h)) = take_of(PartClass::Door, 31, |_| true);
    let name = format!("geometric/{w}x{h}/{}_frames", take.len());
    let unclustered = SegmentConfig { cluster_voxel_m: 0.0, ..SegmentConfig::default() };
    let mut runs = vec![(name.clone(), SegmentConfig::default(), &take, &camera)];
    runs.push((format!("{name}/unclustered"), unclustered, &take, &camera));
    // Without the check of the mask's rim for missing depth (its cost).
    let no_rim = SegmentConfig { max_rim_without_depth: 1.0, ..SegmentConfig::default() };
    runs.push((format!("{name}/no_rim_check"), no_rim, &take, &camera));
    // At the server's default working width (every second pixel of every second row of
    // an 848-wide frame), the mask scaled back to the frame.
    let working =
        TakeCamera::at_most(camera.camera.clone(), camera.depth_scale_m, DEFAULT_MAX_WIDTH_PX);
    let working_name =
        format!("{name}/working_{}x{}", working.working.width, working.working.height);
    runs.push((working_name, SegmentConfig::default(), &take, &working));
    // A lid while the hand holds it (its part point is p): the cut above its hinge, and
    // without it.
    let held = |p: &FramePrior| p.part_point.zip(p.p).is_some_and(|(a, b)| (a - b).norm() < 0.005);
    let (lid, lid_camera, _) = take_of(PartClass::Lid, 31, held);
    let uncut = SegmentConfig { above_axis_m: 0.0, ..SegmentConfig::default() };
    let lid_name = format!("geometric/{w}x{h}/lid_held_{}_frames", lid.len());
    runs.push((lid_name.clone(), SegmentConfig::default(), &lid, &lid_camera));
    runs.push((format!("{lid_name}/no_cut_above_axis"), uncut, &lid, &lid_camera));
    for (label, config, take, camera) in runs {
        group.throughput(Throughput::Elements(take.len() as u64));
        group.bench_function(label, |b| {
            b.iter(|| {
                let mut s = GeometricSegmenter::new(config);
                take.iter()
                    .map(|(f, p)| segment_frame(&mut s, camera, f, p, false).pixels)
                    .sum::<usize>()
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
