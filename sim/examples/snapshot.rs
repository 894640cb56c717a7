//! Renders one frame of each part class and writes colour and depth side by side, with the
//! true q1 (red), q2 (red) and p (green) drawn on, to `PATH` (default `docs/sim-frames.png`).
//!
//! `cargo run --release -p vrgps-sim --example snapshot [PATH]`

use std::io::BufWriter;

use vrgps_protocol::PartClass;
use vrgps_sim::{Articulated, RenderedFrame, Renderer, d435_colour, framed_scene};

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
    let path = std::env::args().nth(1).unwrap_or_else(|| "docs/sim-frames.png".into());
    let (w, h) = (424usize, 240usize);
    let renderer = Renderer::new(d435_colour(w as u32, h as u32));
    let cam = renderer.camera().clone();
    let classes = PartClass::ALL;
    let stride = w * 2 * 3;
    let mut sheet = vec![0u8; stride * h * classes.len()];
    for (row, class) in classes.into_iter().enumerate() {
        let object = Articulated::generate(class, 11);
        let q = 0.6 * object.range.1 + 0.4 * object.range.0;
        let (scene, world_from_camera) = framed_scene(class, 11, q).ok_or("no view")?;
        let gps = object.gps(q);
        let mut frame = RenderedFrame::default();
        renderer.render(&scene, &world_from_camera, row as u64, &mut frame);
        let image = &mut sheet[row * stride * h..(row + 1) * stride * h];
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                let o = y * stride + x * 3;
                image[o..o + 3].copy_from_slice(&frame.rgb[i * 3..i * 3 + 3]);
                let d = frame.depth_mm[i];
                let g = if d == 0 {
                    0
                } else {
                    (255.0 * (1.0 - (f64::from(d) - 300.0) / 2500.0).clamp(0.05, 1.0)) as u8
                };
                let o = o + w * 3;
                image[o..o + 3].copy_from_slice(&[g, g, g]);
            }
        }
        let camera_from_world = world_from_camera.inverse();
        for (point, colour) in
            [(gps.q1, [230, 20, 20]), (gps.q2, [230, 20, 20]), (gps.p, [20, 220, 20])]
        {
            if let Some(px) = cam.project(&(camera_from_world * point)) {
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
