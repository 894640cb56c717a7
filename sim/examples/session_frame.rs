//! Writes the colour image of one frame of a simulated session (with the hands) as PNG.
//!
//! `cargo run --release -p vrgps-sim --example session_frame CLASS|calibration FRAME PATH`
use std::io::BufWriter;
use vrgps_protocol::{Message, PartClass};
use vrgps_sim::session::{Session, SimConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let class = PartClass::ALL
        .into_iter()
        .find(|c| Some(c.name()) == args.get(1).map(String::as_str))
        .unwrap_or(PartClass::Door);
    let wanted: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(150);
    let path = args.get(3).cloned().unwrap_or_else(|| "session-frame.png".into());
    let config = SimConfig { part_class: class, takes: 1, ..SimConfig::default() };
    let session = if args.get(1).map(String::as_str) == Some("calibration") {
        Session::calibration(config, 0)
    } else {
        Session::new(config, 0)
    };
    for event in session {
        if let Message::RgbdFrame(f) = &event.message
            && f.colour_frame_number >= wanted
        {
            let file = std::fs::File::create(&path)?;
            let mut encoder = png::Encoder::new(
                BufWriter::new(file),
                u32::from(f.colour.width),
                u32::from(f.colour.height),
            );
            encoder.set_color(png::ColorType::Rgb);
            encoder.set_depth(png::BitDepth::Eight);
            encoder.write_header()?.write_image_data(&f.colour.data)?;
            return Ok(());
        }
    }
    Err("session ended before that frame".into())
}
