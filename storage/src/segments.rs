//! A take's segmentation as episode channels: the mask (1-bit PNG, so Foxglove shows it as
//! an image and can blend it over the colour), its outlines (image annotations drawn over
//! the colour image), the object's points, and per-frame facts (JSON).

use foxglove::Encode as _;
use foxglove::schemas::{
    Color, CompressedImage, ImageAnnotations, PackedElementField, Point2, PointCloud,
    PointsAnnotation, packed_element_field::NumericType, points_annotation::Type,
};
use serde::Serialize;

use crate::episode::{frames, stamp, topics};
use crate::recover::ExtraChannel;

/// Schema name of `/segment/info`; `docs/segmentation.md` describes every field.
pub const SEGMENT_INFO_SCHEMA: &str = "vrgps.Segmentation";

const SEGMENT_INFO_JSON_SCHEMA: &str = r#"{"type":"object","properties":{
"frame_number":{"type":"integer"},"host_ns":{"type":"integer"},"pixels":{"type":"integer"},
"points":{"type":"integer"},"confidence":{"type":"number"},
"part_centre":{"type":["array","null"],"items":{"type":"number"}},
"object_box":{"type":["object","null"]},"flags":{"type":"array","items":{"type":"string"}},
"mask_runs":{"type":"array","items":{"type":"integer"}}}}"#;

/// One frame's segmentation, as stored.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SegmentFrame {
    /// The camera's colour frame number.
    pub frame_number: u64,
    /// The frame's host time (mid-exposure), nanoseconds.
    pub host_ns: i64,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Pixels in the mask.
    pub pixels: usize,
    /// Confidence, 0–1.
    pub confidence: f32,
    /// The moving part's centre, camera frame, metres.
    pub part_centre: Option<[f64; 3]>,
    /// The object's box, camera frame, metres.
    pub object_box: Option<vrgps_label::metrics::BoundingBox>,
    /// Why the mask is empty or doubtful.
    pub flags: Vec<String>,
    /// The mask as runs `[zeros, ones, zeros, …]`, row-major, starting with zeros (empty
    /// when the frame failed).
    pub mask_runs: Vec<u32>,
    /// Outlines, pixel coordinates.
    #[serde(skip)]
    pub outlines: Vec<Vec<[f32; 2]>>,
    /// The object's points (thinned), camera frame, metres.
    #[serde(skip)]
    pub points: Vec<[f32; 3]>,
}

/// The mask of `runs` as a 1-bit grayscale PNG (255 inside), or `None` when empty.
pub fn mask_png(width: u32, height: u32, runs: &[u32]) -> Option<Vec<u8>> {
    let n = (width * height) as usize;
    if runs.iter().map(|r| *r as usize).sum::<usize>() != n || n == 0 {
        return None;
    }
    let (w, row_bytes) = (width as usize, (width as usize).div_ceil(8));
    let mut packed = vec![0u8; row_bytes * height as usize];
    let mut i = 0usize;
    for (k, r) in runs.iter().enumerate() {
        let end = i + *r as usize;
        // An object run, row by row: its columns [x0, x1) set, whole bytes at once.
        while k % 2 == 1 && i < end {
            let y = i / w;
            let (x0, x1) = (i - y * w, end.min((y + 1) * w) - y * w);
            let row = &mut packed[y * row_bytes..(y + 1) * row_bytes];
            let (b0, b1) = (x0 / 8, (x1 - 1) / 8);
            let (first, last) = (0xFFu8 >> (x0 % 8), 0xFFu8 << (7 - (x1 - 1) % 8));
            if b0 == b1 {
                row[b0] |= first & last;
            } else {
                row[b0] |= first;
                row[b0 + 1..b1].fill(0xFF);
                row[b1] |= last;
            }
            i = (y + 1) * w;
        }
        i = end;
    }
    let mut out = Vec::new();
    let mut encoder = png::Encoder::new(&mut out, width, height);
    encoder.set_color(png::ColorType::Grayscale);
    encoder.set_depth(png::BitDepth::One);
    encoder.set_compression(png::Compression::Fast);
    let mut writer = encoder.write_header().ok()?;
    writer.write_image_data(&packed).ok()?;
    writer.finish().ok()?;
    Some(out)
}

fn channel<M: foxglove::Encode>(topic: &str, messages: Vec<(u64, Vec<u8>)>) -> ExtraChannel {
    let schema = M::get_schema();
    ExtraChannel {
        topic: topic.into(),
        schema_name: schema.as_ref().map(|s| s.name.clone()).unwrap_or_default(),
        schema_encoding: schema.as_ref().map(|s| s.encoding.clone()).unwrap_or_default(),
        schema_data: schema.map(|s| s.data.into_owned()).unwrap_or_default(),
        message_encoding: M::get_message_encoding(),
        messages,
    }
}

/// The segmentation channels of a take.
pub fn segment_channels(segments: &[SegmentFrame]) -> Vec<ExtraChannel> {
    let (mut masks, mut outlines, mut clouds, mut info) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let green = Color { r: 0.1, g: 0.9, b: 0.3, a: 1.0 };
    for s in segments {
        let t = s.host_ns.max(0) as u64;
        info.push((t, serde_json::to_vec(s).unwrap_or_default()));
        if let Some(png) = mask_png(s.width, s.height, &s.mask_runs) {
            let image = CompressedImage {
                timestamp: stamp(s.host_ns),
                frame_id: frames::CAMERA.into(),
                data: png.into(),
                format: "png".into(),
            };
            let mut buf = Vec::new();
            if image.encode(&mut buf).is_ok() {
                masks.push((t, buf));
            }
        }
        let annotations = ImageAnnotations {
            timestamp: stamp(s.host_ns),
            circles: Vec::new(),
            points: s
                .outlines
                .iter()
                .map(|o| PointsAnnotation {
                    timestamp: stamp(s.host_ns),
                    r#type: Type::LineLoop as i32,
                    points: o
                        .iter()
                        .map(|p| Point2 { x: f64::from(p[0]), y: f64::from(p[1]) })
                        .collect(),
                    outline_color: Some(green),
                    outline_colors: Vec::new(),
                    fill_color: None,
                    thickness: 2.0,
                    metadata: Vec::new(),
                })
                .collect(),
            texts: Vec::new(),
            metadata: Vec::new(),
        };
        let mut buf = Vec::new();
        if annotations.encode(&mut buf).is_ok() {
            outlines.push((t, buf));
        }
        let mut data = Vec::with_capacity(s.points.len() * 12);
        for p in &s.points {
            for v in p {
                data.extend_from_slice(&v.to_le_bytes());
            }
        }
        let field = |name: &str, offset| PackedElementField {
            name: name.into(),
            offset,
            r#type: NumericType::Float32 as i32,
        };
        let cloud = PointCloud {
            timestamp: stamp(s.host_ns),
            frame_id: frames::CAMERA.into(),
            pose: None,
            point_stride: 12,
            fields: vec![field("x", 0), field("y", 4), field("z", 8)],
            data: data.into(),
        };
        let mut buf = Vec::new();
        if cloud.encode(&mut buf).is_ok() {
            clouds.push((t, buf));
        }
    }
    vec![
        channel::<CompressedImage>(topics::SEGMENT_MASK, masks),
        channel::<ImageAnnotations>(topics::SEGMENT_OUTLINE, outlines),
        channel::<PointCloud>(topics::SEGMENT_POINTS, clouds),
        ExtraChannel {
            topic: topics::SEGMENT_INFO.into(),
            schema_name: SEGMENT_INFO_SCHEMA.into(),
            schema_encoding: "jsonschema".into(),
            schema_data: SEGMENT_INFO_JSON_SCHEMA.as_bytes().to_vec(),
            message_encoding: "json".into(),
            messages: info,
        },
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mask_png_holds_every_pixel_of_random_masks() {
        let mut state = 11u64;
        let mut next = move |n: u32| {
            state = state.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
            ((state >> 33) % u64::from(n)) as u32
        };
        for (w, h) in [(1u32, 1u32), (7, 5), (8, 3), (9, 4), (37, 23), (64, 2)] {
            for _ in 0..20 {
                // Runs of 0 to 2.5 rows, so they start, end and cross rows anywhere.
                let mut runs = Vec::new();
                let mut left = w * h;
                while left > 0 {
                    let r = (next(w * 5 / 2 + 1)).min(left);
                    runs.push(r);
                    left -= r;
                }
                let png = mask_png(w, h, &runs).expect("png");
                let mut reader =
                    png::Decoder::new(std::io::Cursor::new(png)).read_info().expect("png");
                let mut buf = vec![0u8; reader.output_buffer_size().expect("size")];
                let info = reader.next_frame(&mut buf).expect("frame");
                let mut want = Vec::new();
                for (k, r) in runs.iter().enumerate() {
                    want.extend(std::iter::repeat_n((k % 2) as u8, *r as usize));
                }
                for (j, v) in want.iter().enumerate() {
                    let (x, y) = (j % w as usize, j / w as usize);
                    assert_eq!(
                        buf[y * info.line_size + x / 8] >> (7 - x % 8) & 1,
                        *v,
                        "{w}x{h} {runs:?} at {x},{y}"
                    );
                }
            }
        }
    }

    #[test]
    fn mask_png_decodes_to_the_mask() {
        let (w, h) = (11u32, 3u32);
        // Row 0: nothing; row 1: x 2..9; row 2: x 0.
        let runs = vec![11 + 2, 7, 2, 1, 10];
        let png = mask_png(w, h, &runs).expect("png");
        let decoder = png::Decoder::new(std::io::Cursor::new(png));
        let mut reader = decoder.read_info().expect("header");
        let mut buf = vec![0u8; reader.output_buffer_size().expect("size")];
        let info = reader.next_frame(&mut buf).expect("frame");
        assert_eq!((info.width, info.height, info.bit_depth), (w, h, png::BitDepth::One));
        let bit = |x: usize, y: usize| buf[y * info.line_size + x / 8] >> (7 - x % 8) & 1;
        assert_eq!((0..11).map(|x| bit(x, 0)).sum::<u8>(), 0);
        assert_eq!(
            (0..11).map(|x| bit(x, 1)).collect::<Vec<_>>(),
            [0, 0, 1, 1, 1, 1, 1, 1, 1, 0, 0]
        );
        assert_eq!((bit(0, 2), bit(1, 2)), (1, 0));
        assert!(mask_png(w, h, &[5]).is_none(), "runs must cover the image");
    }
}
