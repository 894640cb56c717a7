//! Labelling plus quality checks of simulated takes at 848×480, 30 fps: how many times
//! faster than real time, on one core. The messages are made once (the renderer is not
//! timed); the labeller then takes every message, labels every frame (a drawer's also
//! reads depth around p) and runs the checks.

#[path = "../tests/harness/mod.rs"]
mod harness;

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use vrgps_label::{LabelConfig, Labeller, QaLimits, Timing, assess};
use vrgps_protocol::PartClass;

fn label(c: &mut Criterion) {
    let mut group = c.benchmark_group("label");
    group.sample_size(10).measurement_time(Duration::from_secs(10));
    for class in [PartClass::Door, PartClass::Drawer] {
        let config = harness::SimConfig {
            takes: 3,
            width: 848,
            height: 480,
            ..harness::realistic(class, 1)
        };
        let (messages, facts, _, session) = harness::session_messages(&config);
        let seconds = session.script.duration_s();
        eprintln!("{}: {} messages, {seconds} s of session", class.name(), messages.len());
        // Throughput in seconds of session: elements/s is "times real time".
        group.throughput(Throughput::Elements(seconds as u64));
        group.bench_function(format!("{}/{seconds}s_of_session", class.name()), |b| {
            b.iter(|| {
                let mut labeller = Labeller::new(LabelConfig::default());
                for (received, message) in &messages {
                    labeller.push(*received, message);
                }
                let labels = labeller.label(&facts, Timing::ClockModel);
                black_box(assess(&labels, &QaLimits::default()).score)
            })
        });
    }
    group.finish();
}

criterion_group!(benches, label);
criterion_main!(benches);
