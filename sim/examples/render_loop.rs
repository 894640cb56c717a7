//! Renders the benchmark's door scene in a loop, for profilers:
//! `cargo run --release -p vrgps-sim --example render_loop [FRAMES]`.
use vrgps_protocol::PartClass;
use vrgps_sim::{RenderedFrame, Renderer, d435_colour, framed_scene};

fn main() {
    let frames: u64 = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(100);
    let renderer = Renderer::new(d435_colour(848, 480));
    let Some((scene, pose)) = framed_scene(PartClass::Door, 1, 0.6) else { return };
    let mut frame = RenderedFrame::default();
    let start = std::time::Instant::now();
    for k in 0..frames {
        renderer.render(&scene, &pose, k, &mut frame);
    }
    eprintln!("{:?} per frame", start.elapsed() / frames as u32);
}
