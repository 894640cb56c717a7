//! Renders one frame of each part class and writes colour and depth side by side, with the
//! true q1 (red), q2 (red) and p (green) drawn on, to `PATH` (default `docs/sim-frames.png`).
//! With `--hard`, the frames are from hard-world sessions (issue 24), 5.5 s into the first
//! take: the part opening, the other hand crossing, clutter and a second object beside it,
//! the sensor's failures (default path `docs/sim-frames-hard.png`).
//!
//! `cargo run --release -p vrgps-sim --example snapshot [--hard] [PATH]`

use std::io::BufWriter;

use vrgps_geometry::Point3;
use vrgps_protocol::Message;
use vrgps_protocol::PartClass;
use vrgps_sim::session::{Session, SimConfig, World};
use vrgps_sim::{Articulated, RenderedFrame, Renderer, d435_colour, framed_scene};

/// The frame of a hard-world session nearest `t_s`, with its true q1, q2 and p (camera
/// frame).
fn hard_frame(
    class: PartClass,
    seed: u64,
    t_s: f64,
    w: u32,
    h: u32,
) -> Option<(Vec<u8>, Vec<u16>, [Point3; 3])> {
    let config = SimConfig {
        seed,
        part_class: class,
        takes: 1,
        width: w,
        height: h,
        world: World::Hard,
        ..SimConfig::default()
    };
    for event in Session::new(config, 0) {
        let (Message::RgbdFrame(f), Some(truth)) = (&event.message, &event.truth) else { continue };
        if truth.t_s < t_s {
            continue;
        }
        let point = |p: Option<[f64; 3]>| p.map(Point3::from);
        let depth_mm =
            f.depth.data.chunks_exact(2).map(|b| u16::from_le_bytes([b[0], b[1]])).collect();
        let points = [point(truth.q1)?, point(truth.q2)?, point(truth.p)?];
        return Some((f.colour.data.to_vec(), depth_mm, points));
    }
    None
}

fn dot(img: &mut [u8], stride: usize, w: usize, h: usize, at: [f64; 2], rgb: [u8; 3]) {
    for dy in -4i64..=4 {
        for dx in -4i64..=4 {
            if dx * dx + dy * dy > 16 {
                continue;
            }
            let (x, y) = (at[0].round() as i64 + dx, at[1].round() as i64 + dy);
            if x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h {
                let i = y as usize * stride + x as usize * 3;
                img[i..i + 3].copy_from_slice(&rgb);
            }
        }
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let hard = std::env::args().any(|a| a == "--hard");
    let path = std::env::args().skip(1).find(|a| a != "--hard").unwrap_or_else(|| {
        if hard { "docs/sim-frames-hard.png" } else { "docs/sim-frames.png" }.into()
    });
    let (w, h) = (424usize, 240usize);
    let renderer = Renderer::new(d435_colour(w as u32, h as u32));
    let cam = renderer.camera().clone();
    let classes = PartClass::ALL;
    let stride = w * 2 * 3;
    let mut sheet = vec![0u8; stride * h * classes.len()];
    for (row, class) in classes.into_iter().enumerate() {
        let (rgb, depth_mm, points) = if hard {
            hard_frame(class, 11, 5.5, w as u32, h as u32).ok_or("no frame")?
        } else {
            let object = Articulated::generate(class, 11);
            let q = 0.6 * object.range.1 + 0.4 * object.range.0;
            let (scene, world_from_camera) = framed_scene(class, 11, q).ok_or("no view")?;
            let gps = object.gps(q);
            let mut frame = RenderedFrame::default();
            renderer.render(&scene, &world_from_camera, row as u64, &mut frame);
            let camera_from_world = world_from_camera.inverse();
            let points = [gps.q1, gps.q2, gps.p].map(|p| camera_from_world * p);
            (frame.rgb, frame.depth_mm, points)
        };
        let image = &mut sheet[row * stride * h..(row + 1) * stride * h];
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                let o = y * stride + x * 3;
                image[o..o + 3].copy_from_slice(&rgb[i * 3..i * 3 + 3]);
                let d = depth_mm[i];
                let g = if d == 0 {
                    0
                } else {
                    (255.0 * (1.0 - (f64::from(d) - 300.0) / 2500.0).clamp(0.05, 1.0)) as u8
                };
                let o = o + w * 3;
                image[o..o + 3].copy_from_slice(&[g, g, g]);
            }
        }
        let [q1, q2, p] = points;
        for (point, colour) in [(q1, [230, 20, 20]), (q2, [230, 20, 20]), (p, [20, 220, 20])] {
            if let Some(px) = cam.project(&point) {
                dot(image, stride, w, h, px, colour);
                dot(image, stride, w * 2, h, [px[0] + w as f64, px[1]], colour);
            }
        }
    }
    let file = std::fs::File::create(&path)?;
    let mut encoder =
        png::Encoder::new(BufWriter::new(file), (w * 2) as u32, (h * classes.len()) as u32);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    encoder.write_header()?.write_image_data(&sheet)?;
    eprintln!("wrote {path}");
    Ok(())
}
