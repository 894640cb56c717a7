//! Renders the benchmark's door scene in a loop, for profilers:
//! `cargo run --release -p vrgps-sim --example render_loop [FRAMES]`.
use vrgps_geometry::Point3;
use vrgps_protocol::PartClass;
use vrgps_sim::{
    Articulated, RenderedFrame, Renderer, camera_looking_at, d435_colour, surroundings,
};

fn main() {
    let frames: u64 = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(100);
    let renderer = Renderer::new(d435_colour(848, 480));
    let object = Articulated::generate(PartClass::Door, 1);
    let mut scene = surroundings(1);
    scene.primitives.extend(object.primitives(0.6));
    let target = object.world_from_object * Point3::new(0.0, -0.2, 0.0);
    let eye = target + vrgps_geometry::Vec3::new(0.15, -0.35, -0.55);
    let Some(pose) = camera_looking_at(&eye, &target) else { return };
    let mut frame = RenderedFrame::default();
    let start = std::time::Instant::now();
    for k in 0..frames {
        renderer.render(&scene, &pose, k, &mut frame);
    }
    eprintln!("{:?} per frame", start.elapsed() / frames as u32);
}
