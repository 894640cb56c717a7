//! Segmenting 848×480 frames of a simulated take (door, hand in view) on one core, against
//! the 60 frames per second target.

use std::collections::{HashMap, HashSet};

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use vrgps_geometry::CameraModel;
use vrgps_label::{LabelConfig, Labeller, TakeFacts, Timing};
use vrgps_protocol::{Message, PartClass, RgbdFrame};
use vrgps_segment::{GeometricSegmenter, SegmentConfig, TakeCamera, segment_frame};
use vrgps_sim::session::{Session, SimConfig};

fn bench(c: &mut Criterion) {
    let config =
        SimConfig { seed: 31, part_class: PartClass::Door, takes: 1, ..SimConfig::default() };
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
        .filter_map(|p| Some((frames.remove(&p.frame_number)?, p)))
        .take(60)
        .collect();
    let info = camera.expect("CameraInfo");
    let model = CameraModel::from_intrinsics(&info.colour).expect("camera model");
    let camera = TakeCamera::new(model, info.depth_scale_m);
    let mut group = c.benchmark_group("segment");
    group.throughput(Throughput::Elements(take.len() as u64));
    group.sample_size(10);
    let name =
        format!("geometric/{}x{}/{}_frames", info.colour.width, info.colour.height, take.len());
    // The defaults, and without the 3D clustering, side by side (its cost).
    let unclustered = SegmentConfig { cluster_voxel_m: 0.0, ..SegmentConfig::default() };
    for (label, config) in [("", SegmentConfig::default()), ("/unclustered", unclustered)] {
        group.bench_function(format!("{name}{label}"), |b| {
            b.iter(|| {
                let mut s = GeometricSegmenter::new(config);
                take.iter()
                    .map(|(f, p)| segment_frame(&mut s, &camera, f, p, false).pixels)
                    .sum::<usize>()
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
