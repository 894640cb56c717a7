//! A librealsense recording's messages, in file order, into protocol messages: no I/O here.
//!
//! librealsense 2.59 writes a rosbag2 `.db3` file whose topics are
//! `/device_0/sensor_<s>/<Stream>_<i>/…`: per stream an `info` string (`encoding=Z16;fps=30`),
//! a `camera_info` string (`width=…;fx=…;model=Brown Conrady;coeffs=…`) and `tf/ref_<n>`
//! strings (`rotation=…;translation=…`), the device's `info` (`Name=…;Serial Number=…`), the
//! `Depth_Units` option, and per frame an image (`image/data` as `sensor_msgs/Image`, or
//! `image/data/compressed[Depth]` as PNG in `sensor_msgs/CompressedImage`) followed by its
//! `image/metadata` string (`Frame number=…;timestamp_domain=Global Time;timestamp=…;
//! Frame Timestamp=…;Sensor Timestamp=…`).

use std::collections::BTreeMap;

use bytes::Bytes;
use vrgps_protocol::{
    CameraInfo, ColourEncoding, ColourImage, DepthEncoding, DepthImage, DistortionModel,
    Extrinsics, Intrinsics, RgbdFrame, TimeSource,
};

use crate::RealsenseError;
use crate::cdr::Cdr;
use crate::timing::{Clock, Domain, FrameFacts, Pairer, Stream, Timed};

/// One message of the recording.
#[derive(Debug, Clone, Copy)]
pub struct Row<'a> {
    /// Topic name.
    pub topic: &'a str,
    /// ROS message type, e.g. `sensor_msgs/msg/CompressedImage`.
    pub msg_type: &'a str,
    /// CDR bytes.
    pub data: &'a [u8],
}

/// What a stream's static topics say.
#[derive(Debug, Clone, Default)]
struct StreamInfo {
    fps: Option<u16>,
    intrinsics: Option<Intrinsics>,
    /// `stream_from_reference` (the extrinsics from the reference stream to this one):
    /// rotation (librealsense's column-major order) and translation.
    tf: Option<([f32; 9], [f32; 3])>,
    /// The reference of `tf` (`tf/ref_<n>`): streams with different references have no
    /// extrinsics between them.
    tf_reference: Option<String>,
}

/// The device's description, from the static topics that open a recording.
#[derive(Debug, Clone, Default)]
pub struct Description {
    serial: String,
    model: String,
    firmware: String,
    depth_units_m: Option<f32>,
    streams: BTreeMap<Stream, StreamInfo>,
}

fn field_error(topic: &str, reason: impl Into<String>) -> RealsenseError {
    RealsenseError::Field { topic: topic.to_owned(), reason: reason.into() }
}

/// `key=value;key=value` strings, as librealsense writes them.
fn key_values(s: &str) -> BTreeMap<&str, &str> {
    s.split(';').filter_map(|kv| kv.split_once('=')).map(|(k, v)| (k.trim(), v.trim())).collect()
}

fn parse<T: std::str::FromStr>(
    topic: &str,
    kv: &BTreeMap<&str, &str>,
    key: &str,
) -> Result<T, RealsenseError> {
    let raw = kv.get(key).ok_or_else(|| field_error(topic, format!("no {key}")))?;
    raw.parse().map_err(|_| field_error(topic, format!("{key}={raw} is not a number")))
}

fn floats<const N: usize>(topic: &str, raw: &str) -> Result<[f32; N], RealsenseError> {
    let values: Vec<f32> = raw
        .split(',')
        .map(|v| v.trim().parse().map_err(|_| field_error(topic, format!("bad number list {raw}"))))
        .collect::<Result<_, _>>()?;
    values.try_into().map_err(|_| field_error(topic, format!("expected {N} numbers in {raw}")))
}

/// The stream a topic belongs to: `Depth_0` or `Color_0` as its third segment.
fn stream_of(topic: &str) -> Option<Stream> {
    let segment = topic.split('/').nth(3)?;
    if segment.starts_with("Depth_") {
        Some(Stream::Depth)
    } else if segment.starts_with("Color_") {
        Some(Stream::Colour)
    } else {
        None
    }
}

fn cdr_string<'a>(row: &Row<'a>) -> Result<&'a str, RealsenseError> {
    Cdr::new(row.data, row.topic)?.string()
}

impl Description {
    /// Takes in one static (non-image) message; others are ignored.
    pub fn push(&mut self, row: &Row<'_>) -> Result<(), RealsenseError> {
        if row.msg_type != "std_msgs/msg/String" || row.topic.contains("/image/") {
            return Ok(());
        }
        let topic = row.topic;
        let text = cdr_string(row)?;
        if topic == "/device_0/info" {
            let kv = key_values(text);
            let get = |k: &str| kv.get(k).map(|v| (*v).to_owned()).unwrap_or_default();
            self.serial = get("Serial Number");
            self.model = get("Name");
            self.firmware = get("Firmware Version");
        } else if topic.ends_with("/option/Depth_Units/value") {
            self.depth_units_m = Some(
                text.trim()
                    .parse()
                    .map_err(|_| field_error(topic, format!("depth units {text}")))?,
            );
        } else if let Some(stream) = stream_of(topic) {
            let info = self.streams.entry(stream).or_default();
            let kv = key_values(text);
            if topic.ends_with("/info") {
                info.fps = Some(parse(topic, &kv, "fps")?);
            } else if topic.ends_with("/camera_info") {
                info.intrinsics = Some(intrinsics(topic, &kv)?);
            } else if let Some((_, reference)) = topic.split_once("/tf/") {
                let rotation = floats::<9>(topic, kv.get("rotation").copied().unwrap_or(""))?;
                let translation = floats::<3>(topic, kv.get("translation").copied().unwrap_or(""))?;
                info.tf = Some((rotation, translation));
                info.tf_reference = Some(reference.to_owned());
            }
        }
        Ok(())
    }

    fn stream(&self, stream: Stream) -> Result<&StreamInfo, RealsenseError> {
        self.streams.get(&stream).ok_or(RealsenseError::MissingStream(stream.name()))
    }

    /// Whether depth is registered to colour already: the same intrinsics and the same pose.
    pub fn aligned(&self) -> bool {
        let (Ok(c), Ok(d)) = (self.stream(Stream::Colour), self.stream(Stream::Depth)) else {
            return false;
        };
        c.intrinsics.is_some()
            && c.intrinsics == d.intrinsics
            && c.tf == d.tf
            && c.tf_reference.is_some()
            && c.tf_reference == d.tf_reference
    }

    /// Depth to colour extrinsics: both streams' `tf` relative to one reference stream;
    /// `None` when the recording has none between them.
    fn extrinsics(&self) -> Option<Extrinsics> {
        let (c, d) = (self.stream(Stream::Colour).ok()?, self.stream(Stream::Depth).ok()?);
        let same_reference = c.tf_reference.is_some() && c.tf_reference == d.tf_reference;
        if !same_reference {
            return None;
        }
        Some(colour_from_depth(c.tf?, d.tf?))
    }

    /// Frames per second of the colour stream.
    pub fn fps(&self) -> Result<u16, RealsenseError> {
        self.stream(Stream::Colour)?.fps.ok_or_else(|| field_error("Color_0/info", "no fps"))
    }

    /// The `CameraInfo` this recording gives, stamped `host_ns`.
    pub fn camera_info(
        &self,
        host_ns: i64,
        time_source: TimeSource,
    ) -> Result<CameraInfo, RealsenseError> {
        let colour = self.stream(Stream::Colour)?;
        let depth = self.stream(Stream::Depth)?;
        let missing = |what: &'static str| field_error(what, "no camera_info in the recording");
        let colour_intrinsics = colour.intrinsics.clone().ok_or_else(|| missing("Color_0"))?;
        let aligned = self.aligned();
        let (depth_intrinsics, colour_from_depth) = if aligned {
            (colour_intrinsics.clone(), Extrinsics { rotation: IDENTITY, translation_m: [0.0; 3] })
        } else {
            let d = depth.intrinsics.clone().ok_or_else(|| missing("Depth_0"))?;
            (d, self.extrinsics().ok_or(RealsenseError::NoExtrinsics)?)
        };
        Ok(CameraInfo {
            host_ns,
            serial: self.serial.clone(),
            model: self.model.clone(),
            firmware: self.firmware.clone(),
            fps: self.fps()?,
            colour: colour_intrinsics,
            depth: depth_intrinsics,
            depth_scale_m: self.depth_units_m.unwrap_or(0.001),
            colour_from_depth,
            time_source,
        })
    }
}

const IDENTITY: [f32; 9] = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];

/// `colour_from_depth = colour_from_reference · reference_from_depth`, row-major out.
///
/// librealsense writes each stream's `tf` as its extrinsics *from* the reference stream
/// *to* it (`stream_from_reference`: `p_stream = R · p_reference + t`, the rotation
/// column-major as in `rs2_extrinsics`), which is what its playback's
/// `get_extrinsics_to` composes; `tests/camera_node.rs` checks this against pyrealsense2's
/// own playback. So `colour_from_depth = Tc · Td⁻¹`: `R = Rc · Rdᵀ`, `t = tc − R · td`.
fn colour_from_depth((rc, tc): ([f32; 9], [f32; 3]), (rd, td): ([f32; 9], [f32; 3])) -> Extrinsics {
    // Row-major element (r, c) of a column-major matrix m is m[c * 3 + r].
    let at = |m: &[f32; 9], r: usize, c: usize| f64::from(m[c * 3 + r]);
    let mut rotation = [0.0f64; 9];
    for r in 0..3 {
        for c in 0..3 {
            // (Rc · Rdᵀ)[r][c]
            rotation[r * 3 + c] = (0..3).map(|k| at(&rc, r, k) * at(&rd, c, k)).sum();
        }
    }
    let mut translation = [0.0f32; 3];
    for r in 0..3 {
        let rotated: f64 = (0..3).map(|k| rotation[r * 3 + k] * f64::from(td[k])).sum();
        translation[r] = (f64::from(tc[r]) - rotated) as f32;
    }
    Extrinsics { rotation: rotation.map(|v| v as f32), translation_m: translation }
}

fn intrinsics(topic: &str, kv: &BTreeMap<&str, &str>) -> Result<Intrinsics, RealsenseError> {
    let model = match kv.get("model").copied().unwrap_or("") {
        "None" => DistortionModel::None,
        "Brown Conrady" => DistortionModel::BrownConrady,
        "Inverse Brown Conrady" => DistortionModel::InverseBrownConrady,
        "Modified Brown Conrady" => DistortionModel::ModifiedBrownConrady,
        other => return Err(field_error(topic, format!("unsupported distortion model {other:?}"))),
    };
    Ok(Intrinsics {
        width: parse(topic, kv, "width")?,
        height: parse(topic, kv, "height")?,
        fx: parse(topic, kv, "fx")?,
        fy: parse(topic, kv, "fy")?,
        cx: parse(topic, kv, "ppx")?,
        cy: parse(topic, kv, "ppy")?,
        model,
        coeffs: floats::<5>(topic, kv.get("coeffs").copied().unwrap_or(""))?,
    })
}

/// Decoded pixels of one image message.
struct Pixels {
    width: u16,
    height: u16,
    /// rgb8 for colour, little-endian z16 for depth.
    data: Vec<u8>,
}

fn image_error(topic: &str, reason: impl Into<String>) -> RealsenseError {
    RealsenseError::Image { topic: topic.to_owned(), reason: reason.into() }
}

/// Decodes an image message of either type into rgb8 or z16 little-endian.
fn decode_image(row: &Row<'_>, stream: Stream) -> Result<Pixels, RealsenseError> {
    let mut c = Cdr::new(row.data, row.topic)?;
    c.header()?;
    if row.msg_type == "sensor_msgs/msg/CompressedImage" {
        let format = c.string()?;
        let mut data = c.bytes()?;
        if !format.contains("png") {
            return Err(image_error(row.topic, format!("unsupported compression {format:?}")));
        }
        if stream == Stream::Depth {
            // compressed_depth_image_transport: a 12-byte header (format, two floats) first.
            data = data.get(12..).ok_or_else(|| image_error(row.topic, "no depth header"))?;
        }
        decode_png(row.topic, data, stream)
    } else if row.msg_type == "sensor_msgs/msg/Image" {
        let height = c.u32()?;
        let width = c.u32()?;
        let encoding = c.string()?;
        let big_endian = c.u8()? != 0;
        let step = c.u32()? as usize;
        let data = c.bytes()?;
        let (w, h) = (dimension(row.topic, width)?, dimension(row.topic, height)?);
        let bpp = match (stream, encoding) {
            (Stream::Depth, "16UC1" | "mono16" | "z16") => 2,
            (Stream::Colour, "rgb8" | "bgr8") => 3,
            (Stream::Colour, "rgba8" | "bgra8") => 4,
            _ => return Err(image_error(row.topic, format!("unsupported encoding {encoding:?}"))),
        };
        let row_bytes = usize::from(w) * bpp;
        if step < row_bytes || data.len() < step * usize::from(h) {
            return Err(image_error(row.topic, "data shorter than height × step"));
        }
        let mut out = Vec::with_capacity(usize::from(w) * usize::from(h) * bpp.min(3));
        for line in data.chunks(step).take(usize::from(h)) {
            let line = &line[..row_bytes];
            match bpp {
                2 if big_endian => out.extend(line.chunks_exact(2).flat_map(|p| [p[1], p[0]])),
                2 => out.extend_from_slice(line),
                _ => {
                    let bgr = encoding.starts_with("bgr");
                    for p in line.chunks_exact(bpp) {
                        out.extend(if bgr { [p[2], p[1], p[0]] } else { [p[0], p[1], p[2]] });
                    }
                }
            }
        }
        Ok(Pixels { width: w, height: h, data: out })
    } else {
        Err(image_error(row.topic, format!("unexpected message type {}", row.msg_type)))
    }
}

fn dimension(topic: &str, n: u32) -> Result<u16, RealsenseError> {
    u16::try_from(n).ok().filter(|n| *n > 0).ok_or_else(|| image_error(topic, format!("size {n}")))
}

fn decode_png(topic: &str, data: &[u8], stream: Stream) -> Result<Pixels, RealsenseError> {
    let mut decoder = png::Decoder::new(std::io::Cursor::new(data));
    decoder.set_transformations(png::Transformations::IDENTITY);
    let mut reader = decoder.read_info().map_err(|e| image_error(topic, e.to_string()))?;
    let mut buf = vec![0; reader.output_buffer_size().unwrap_or(0)];
    let info = reader.next_frame(&mut buf).map_err(|e| image_error(topic, e.to_string()))?;
    buf.truncate(info.buffer_size());
    let (w, h) = (dimension(topic, info.width)?, dimension(topic, info.height)?);
    use png::{BitDepth, ColorType};
    let data = match (stream, info.color_type, info.bit_depth) {
        // PNG stores 16-bit samples big-endian.
        (Stream::Depth, ColorType::Grayscale, BitDepth::Sixteen) => {
            buf.chunks_exact(2).flat_map(|p| [p[1], p[0]]).collect()
        }
        (Stream::Colour, ColorType::Rgb, BitDepth::Eight) => buf,
        (Stream::Colour, ColorType::Rgba, BitDepth::Eight) => {
            buf.chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect()
        }
        (s, t, d) => {
            return Err(image_error(
                topic,
                format!("unsupported PNG {t:?} {d:?} for {}", s.name()),
            ));
        }
    };
    Ok(Pixels { width: w, height: h, data })
}

fn frame_facts(row: &Row<'_>, stream: Stream) -> Result<FrameFacts, RealsenseError> {
    let text = cdr_string(row)?;
    let kv = key_values(text);
    let topic = row.topic;
    let domain = match kv.get("timestamp_domain").copied() {
        Some("Global Time") => Domain::GlobalTime,
        Some("System Time") => Domain::SystemTime,
        _ => Domain::HardwareClock,
    };
    let optional = |key: &str| kv.get(key).and_then(|v| v.parse::<i64>().ok());
    let arrival_ms = optional("Time Of Arrival");
    Ok(FrameFacts {
        stream,
        frame_number: parse(topic, &kv, "Frame number")?,
        timestamp_ms: parse(topic, &kv, "timestamp")?,
        domain,
        sensor_timestamp_us: optional("Sensor Timestamp"),
        frame_timestamp_us: optional("Frame Timestamp"),
        arrival_host_ns: arrival_ms.map(|ms| ms.saturating_mul(1_000_000)),
    })
}

/// Turns a recording's frame messages, in file order, into `RgbdFrame`s.
pub struct Frames {
    clock: Clock,
    pairer: Pairer<Pixels>,
    pending: BTreeMap<Stream, Pixels>,
    aligned: bool,
    /// Time source of the last frame made.
    pub time_source: Option<TimeSource>,
}

impl Frames {
    /// For a recording described by `description`; `now_host_ns` anchors hardware-clock-only
    /// streams that carry no arrival time.
    pub fn new(description: &Description) -> Result<Self, RealsenseError> {
        let fps = description.fps()?;
        Ok(Frames {
            clock: Clock::default(),
            pairer: Pairer::new(fps, 2 * usize::from(fps)),
            pending: BTreeMap::new(),
            aligned: description.aligned(),
            time_source: None,
        })
    }

    /// Frames that never found a partner so far.
    pub fn unpaired(&self) -> u64 {
        self.pairer.unpaired
    }

    /// Takes in one message; returns a frame when a colour and depth pair is complete.
    pub fn push(
        &mut self,
        row: &Row<'_>,
        now_host_ns: i64,
    ) -> Result<Option<RgbdFrame>, RealsenseError> {
        let Some(stream) = stream_of(row.topic) else { return Ok(None) };
        if row.topic.contains("/image/data") {
            let pixels = decode_image(row, stream)?;
            self.pending.insert(stream, pixels);
            return Ok(None);
        }
        if !row.topic.ends_with("/image/metadata") {
            return Ok(None);
        }
        let Some(pixels) = self.pending.remove(&stream) else { return Ok(None) };
        let facts = frame_facts(row, stream)?;
        let (host_ns, source) = self.clock.host_time(&facts, now_host_ns);
        let Some((colour, depth)) =
            self.pairer.push(Timed { facts, host_ns, source, payload: pixels })
        else {
            return Ok(None);
        };
        self.time_source = Some(colour.source);
        let sensor_timestamp_us = colour
            .facts
            .sensor_timestamp_us
            .map_or(colour.facts.timestamp_ms * 1000.0, |us| us as f64);
        Ok(Some(RgbdFrame {
            host_ns: colour.host_ns,
            sensor_timestamp_us,
            colour_frame_number: colour.facts.frame_number,
            depth_frame_number: depth.facts.frame_number,
            colour: ColourImage {
                encoding: ColourEncoding::Rgb8,
                width: colour.payload.width,
                height: colour.payload.height,
                data: Bytes::from(colour.payload.data),
            },
            depth: DepthImage {
                encoding: DepthEncoding::Z16,
                width: depth.payload.width,
                height: depth.payload.height,
                aligned_to_colour: self.aligned,
                data: Bytes::from(depth.payload.data),
            },
        }))
    }

    /// At the end of the file: counts what never paired.
    pub fn finish(&mut self) {
        self.pairer.drain();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn string_message(s: &str) -> Vec<u8> {
        let mut out = vec![0, 1, 0, 0];
        out.extend(((s.len() + 1) as u32).to_le_bytes());
        out.extend(s.as_bytes());
        out.push(0);
        out
    }

    const IDENTITY_TF: &str = "rotation=1,0,0,0,1,0,0,0,1;translation=0,0,0";

    #[test]
    fn static_topics_describe_the_camera() {
        let mut d = Description::default();
        let rows = [
            ("/device_0/info", "Name=Intel RealSense D435;Serial Number=42;Firmware Version=5.16"),
            ("/device_0/sensor_0/Depth_0/info", "encoding=Z16;fps=30"),
            ("/device_0/sensor_1/Color_0/info", "encoding=RGB8;fps=30"),
            (
                "/device_0/sensor_0/Depth_0/camera_info",
                "width=4;height=2;fx=5;ppx=1.5;fy=6;ppy=0.5;model=Brown Conrady;coeffs=0.1,0,0,0,0",
            ),
            (
                "/device_0/sensor_1/Color_0/camera_info",
                "width=4;height=2;fx=5;ppx=1.5;fy=6;ppy=0.5;model=Brown Conrady;coeffs=0.1,0,0,0,0",
            ),
            ("/device_0/sensor_0/option/Depth_Units/value", "0.000100"),
            // Both streams relative to one reference (as librealsense writes them).
            ("/device_0/sensor_0/Depth_0/tf/ref_1", IDENTITY_TF),
            ("/device_0/sensor_1/Color_0/tf/ref_1", IDENTITY_TF),
        ];
        for (topic, text) in rows {
            let data = string_message(text);
            d.push(&Row { topic, msg_type: "std_msgs/msg/String", data: &data }).expect("row");
        }
        assert!(d.aligned());
        let info = d.camera_info(7, TimeSource::GlobalTimestamp).expect("info");
        assert_eq!(
            (info.serial.as_str(), info.fps, info.colour.fx, info.colour.cx),
            ("42", 30, 5.0, 1.5)
        );
        assert_eq!(info.depth_scale_m, 0.0001);
        assert_eq!(info.colour.model, DistortionModel::BrownConrady);

        let bad = string_message(
            "width=4;height=x;fx=5;ppx=1;fy=6;ppy=0;model=Brown Conrady;coeffs=0,0,0,0,0",
        );
        let row = Row {
            topic: "/device_0/sensor_0/Depth_0/camera_info",
            msg_type: "std_msgs/msg/String",
            data: &bad,
        };
        let err = d.push(&row).expect_err("bad height");
        assert!(err.to_string().contains("height=x"), "{err}");
    }

    #[test]
    fn colour_from_depth_composes_the_streams_extrinsics_from_the_reference() {
        // Depth is the reference; colour's tf is depth → colour: published as it is.
        let e = colour_from_depth((IDENTITY, [0.015, 0.0, 0.0]), (IDENTITY, [0.0; 3]));
        assert_eq!(e.rotation, IDENTITY);
        assert!((e.translation_m[0] - 0.015).abs() < 1e-7);
        // Both relative to a third stream: the depth's part is undone.
        let e = colour_from_depth((IDENTITY, [0.020, 0.001, 0.0]), (IDENTITY, [0.005, 0.001, 0.0]));
        assert!((e.translation_m[0] - 0.015).abs() < 1e-7 && e.translation_m[1].abs() < 1e-7);
    }
}
