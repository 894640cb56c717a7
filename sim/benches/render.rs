//! Render speed of one RGB-D frame at 848×480 on one core, against the 30 fps real time.

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use vrgps_geometry::Point3;
use vrgps_protocol::PartClass;
use vrgps_sim::{
    Articulated, RenderedFrame, Renderer, camera_looking_at, d435_colour, surroundings,
};

fn render(c: &mut Criterion) {
    let renderer = Renderer::new(d435_colour(848, 480));
    let object = Articulated::generate(PartClass::Door, 1);
    let mut scene = surroundings(1);
    scene.primitives.extend(object.primitives(0.6));
    let target = object.world_from_object * Point3::new(0.0, -0.2, 0.0);
    let eye = target + vrgps_geometry::Vec3::new(0.15, -0.35, -0.55);
    let world_from_camera = camera_looking_at(&eye, &target).expect("a view");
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
    group.finish();
}

criterion_group!(benches, render);
criterion_main!(benches);
