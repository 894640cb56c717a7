//! Render speed of one RGB-D frame at 848×480 on one core, against the 30 fps real time.

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use vrgps_protocol::PartClass;
use vrgps_sim::render::Exposure;
use vrgps_sim::{
    DepthNoise, RenderedFrame, Renderer, d435_colour, framed_hard_scene, framed_scene,
};

fn render(c: &mut Criterion) {
    let renderer = Renderer::new(d435_colour(848, 480));
    let (scene, world_from_camera) = framed_scene(PartClass::Door, 1, 0.6).expect("a view");
    let mut frame = RenderedFrame::default();
    let mut group = c.benchmark_group("sim");
    group.throughput(Throughput::Elements(1));
    let mut key = 0;
    group.bench_function("render/rgbd_frame/848x480", |b| {
        b.iter(|| {
            key += 1;
            renderer.render(black_box(&scene), &world_from_camera, key, &mut frame);
            black_box(frame.depth_mm[1000])
        })
    });
    // The same frame without the run-time choice of instruction set (SSE2 only), for CPUs
    // without AVX2.
    group.bench_function("render/rgbd_frame/848x480/baseline", |b| {
        b.iter(|| {
            key += 1;
            renderer.render_baseline(black_box(&scene), &world_from_camera, key, &mut frame);
            black_box(frame.depth_mm[1000])
        })
    });
    // The hard world's sensor (issue 24): material holes, flying pixels, the IR pattern,
    // auto-exposure gain and a 4 px motion blur along x and 2 px along y (a brisk head
    // turn at a 20 ms exposure).
    let mut hard = Renderer::new(d435_colour(848, 480));
    hard.noise = DepthNoise::hard();
    let exposure = Exposure { gain: 1.1, blur_px: [4.0, 2.0] };
    group.bench_function("render/rgbd_frame/848x480/hard", |b| {
        b.iter(|| {
            key += 1;
            hard.render_exposed(black_box(&scene), &world_from_camera, key, &exposure, &mut frame);
            black_box(frame.depth_mm[1000])
        })
    });
    // The hard world's whole frame: the same sensor on a hard scene (a bucket: a cylinder
    // body and an arc of capsule links, its box, and its twin with its own).
    let (hard_scene, hard_view) = framed_hard_scene(PartClass::Handle, 1, -0.6).expect("a view");
    group.bench_function("render/rgbd_frame/848x480/hard_scene", |b| {
        b.iter(|| {
            key += 1;
            hard.render_exposed(black_box(&hard_scene), &hard_view, key, &exposure, &mut frame);
            black_box(frame.depth_mm[1000])
        })
    });
    group.finish();
}

criterion_group!(benches, render);
criterion_main!(benches);
