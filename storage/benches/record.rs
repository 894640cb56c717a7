//! The recording path for one rig at 848×480, 30 fps: re-encode, Foxglove views, zstd
//! chunks, write (criterion group `record`); a plain sequential write of as many bytes to
//! the same disk beside it; and the depth encodings considered (group `depth`).
//!
//! Frames are rendered by the simulator (a door scene, moving), so compression sees
//! realistic content. Colour is rgb8 (the simulator's; the camera node sends JPEG, which
//! is smaller and cheaper here).

use std::hint::black_box;
use std::io::Write as _;
use std::time::Duration;

use bytes::Bytes;
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use vrgps_protocol::{
    ColourEncoding, ColourImage, DepthEncoding, DepthImage, Hand, Hands, HeadsetPose, Message,
    PartClass, RgbdFrame, TrackingState,
};
use vrgps_sim::{RenderedFrame, Renderer, d435_colour, framed_scene};
use vrgps_storage::{EpisodeFacts, EpisodeWriter};

const SECONDS: usize = 4;
const FPS: usize = 30;

/// One second of distinct rendered frames, the part opening, colour as JPEG (quality 90,
/// as the camera node sends it) or rgb8 (as the simulator does).
fn frames(jpeg: bool) -> Vec<RgbdFrame> {
    let renderer = Renderer::new(d435_colour(848, 480));
    let mut out = Vec::new();
    let mut r = RenderedFrame::default();
    for k in 0..FPS {
        let q = 0.2 + 0.02 * k as f64;
        let (scene, pose) = framed_scene(PartClass::Door, 3, q).expect("view");
        renderer.render(&scene, &pose, k as u64, &mut r);
        out.push(RgbdFrame {
            host_ns: 1_800_000_000_000_000_000 + k as i64 * 33_333_333,
            sensor_timestamp_us: k as f64 * 33_333.0,
            colour_frame_number: k as u64,
            depth_frame_number: k as u64,
            colour: if jpeg {
                let mut out = Vec::new();
                jpeg_encoder::Encoder::new(&mut out, 90)
                    .encode(&r.rgb, 848, 480, jpeg_encoder::ColorType::Rgb)
                    .expect("jpeg");
                ColourImage {
                    encoding: ColourEncoding::Jpeg,
                    width: 848,
                    height: 480,
                    data: Bytes::from(out),
                }
            } else {
                ColourImage {
                    encoding: ColourEncoding::Rgb8,
                    width: 848,
                    height: 480,
                    data: Bytes::from(r.rgb.clone()),
                }
            },
            depth: DepthImage {
                encoding: DepthEncoding::Z16,
                width: 848,
                height: 480,
                aligned_to_colour: true,
                data: Bytes::from(
                    r.depth_mm.iter().flat_map(|d| d.to_le_bytes()).collect::<Vec<_>>(),
                ),
            },
        });
    }
    out
}

/// The messages of `SECONDS` of one rig: frames at 30 Hz, poses at 72 Hz, hands at 30 Hz.
fn take(frames: &[RgbdFrame]) -> Vec<(i64, Message)> {
    let mut out = Vec::new();
    let t0 = 1_800_000_000_000_000_000i64;
    for i in 0..SECONDS * FPS {
        let t = t0 + i as i64 * 33_333_333;
        let mut f = frames[i % FPS].clone();
        f.host_ns = t;
        f.colour_frame_number = i as u64;
        out.push((t, Message::RgbdFrame(f)));
        out.push((
            t,
            Message::Hands(Hands {
                headset_ns: t,
                seq: i as u32,
                left: Hand { tracked: true, ..Hand::default() },
                right: Hand { tracked: true, ..Hand::default() },
            }),
        ));
    }
    for i in 0..SECONDS * 72 {
        let t = t0 + i as i64 * 13_888_889;
        out.push((
            t,
            Message::HeadsetPose(HeadsetPose {
                headset_ns: t,
                seq: i as u32,
                position: [0.0, 1.6, 0.0],
                rotation: [0.0, 0.0, 0.0, 1.0],
                tracking: TrackingState::Tracked,
                recording: true,
            }),
        ));
    }
    out.sort_by_key(|(t, _)| *t);
    out
}

fn facts() -> EpisodeFacts {
    EpisodeFacts {
        episode_id: "bench".into(),
        rig: "rig-1".into(),
        take: 1,
        object_id: "door-1".into(),
        part_class: "door".into(),
        view_index: 0,
        annotator: "bench".into(),
        camera_serial: String::new(),
        headset_device: String::new(),
        started_host_ns: 0,
        calibration_id: String::new(),
    }
}

fn record(c: &mut Criterion) {
    let dir = tempfile::tempdir_in(env!("CARGO_TARGET_TMPDIR")).expect("tempdir");
    let mut group = c.benchmark_group("record");
    group.sample_size(10).measurement_time(Duration::from_secs(20));
    for (name, jpeg, zstd) in [
        ("jpeg_colour", true, true),
        ("rgb8_colour", false, true),
        ("jpeg_colour_no_zstd", true, false),
    ] {
        let messages = take(&frames(jpeg));
        let options = vrgps_storage::WriterOptions::new(Duration::from_secs(1), true, zstd);
        let mut size = 0;
        group.throughput(Throughput::Elements(SECONDS as u64));
        group.bench_function(format!("episode/848x480/{name}/4s_of_one_rig"), |b| {
            b.iter(|| {
                let mut w = EpisodeWriter::create(dir.path(), &facts(), "", None, &options)
                    .expect("create");
                for (t, m) in &messages {
                    w.write(*t, m).expect("write");
                }
                let finished = w.finish().expect("finish");
                size = finished.size_bytes;
                black_box(finished.stats.frames)
            })
        });
        eprintln!("episode file, {name}: {size} bytes for {SECONDS} s");
        // As many bytes, written plainly in 1 MiB blocks and synced, to the same disk.
        group.throughput(Throughput::Bytes(size));
        group.bench_function(format!("plain_write/same_bytes_as/{name}"), |b| {
            b.iter(|| plain_write(&dir.path().join("plain.bin"), size))
        });
    }
    group.finish();
}

fn plain_write(path: &std::path::Path, bytes: u64) {
    let block = vec![0x5au8; 1 << 20];
    let mut f = std::fs::File::create(path).expect("create");
    let mut left = bytes as usize;
    while left > 0 {
        let n = left.min(block.len());
        f.write_all(&block[..n]).expect("write");
        left -= n;
    }
    f.sync_all().expect("sync");
}

/// RVL (Wilson 2017): zero runs and zig-zag deltas as 4-bit variable-length nibbles.
fn rvl_encode(depth: &[u16], out: &mut Vec<u8>) {
    let mut word = 0u32;
    let mut nibbles = 0;
    let mut put = |value: u32, out: &mut Vec<u8>| {
        let mut v = value;
        loop {
            let mut nibble = v & 7;
            v >>= 3;
            if v != 0 {
                nibble |= 8;
            }
            word = (word << 4) | nibble;
            nibbles += 1;
            if nibbles == 8 {
                out.extend(word.to_le_bytes());
                word = 0;
                nibbles = 0;
            }
            if v == 0 {
                break;
            }
        }
    };
    let (mut previous, mut i) = (0i32, 0);
    while i < depth.len() {
        let zeros = depth[i..].iter().take_while(|d| **d == 0).count();
        put(zeros as u32, out);
        i += zeros;
        let nonzeros = depth[i..].iter().take_while(|d| **d != 0).count();
        put(nonzeros as u32, out);
        for d in &depth[i..i + nonzeros] {
            let delta = i32::from(*d) - previous;
            put(((delta << 1) ^ (delta >> 31)) as u32, out);
            previous = i32::from(*d);
        }
        i += nonzeros;
    }
    if nibbles > 0 {
        out.extend((word << (4 * (8 - nibbles))).to_le_bytes());
    }
}

fn depth(c: &mut Criterion) {
    let frames = frames(false);
    let depth: Vec<u16> =
        frames[0].depth.data.chunks_exact(2).map(|b| u16::from_le_bytes([b[0], b[1]])).collect();
    let raw = frames[0].depth.data.to_vec();
    let mut group = c.benchmark_group("depth");
    group.throughput(Throughput::Bytes(raw.len() as u64));
    let mut sizes = Vec::new();
    let zstd_size = zstd_len(&raw, 1);
    sizes.push(("zstd-1 (raw z16 in an MCAP chunk)", zstd_size));
    group.bench_function("zstd_level1", |b| b.iter(|| black_box(zstd_len(&raw, 1))));
    for level in [-1, -3, -5] {
        sizes.push((
            ["zstd-fast-1", "zstd-fast-3", "zstd-fast-5"][(-level as usize - 1) / 2],
            zstd_len(&raw, level),
        ));
        group.bench_function(format!("zstd_level{level}"), |b| {
            b.iter(|| black_box(zstd_len(&raw, level)))
        });
    }
    let mut png_out = Vec::new();
    group.bench_function("png16", |b| {
        b.iter(|| {
            png_out = png16(&depth);
            black_box(png_out.len())
        })
    });
    sizes.push(("PNG-16 (fast)", png16(&depth).len()));
    let mut rvl_out = Vec::new();
    group.bench_function("rvl", |b| {
        b.iter(|| {
            rvl_out.clear();
            rvl_encode(&depth, &mut rvl_out);
            black_box(rvl_out.len())
        })
    });
    rvl_out.clear();
    rvl_encode(&depth, &mut rvl_out);
    sizes.push(("RVL", rvl_out.len()));
    sizes.push(("RVL then zstd-1", zstd_len(&rvl_out, 1)));
    for (name, size) in sizes {
        eprintln!(
            "depth {name}: {size} bytes of {} ({:.1} %)",
            raw.len(),
            100.0 * size as f64 / raw.len() as f64
        );
    }
    group.finish();
}

fn png16(depth: &[u16]) -> Vec<u8> {
    let mut out = Vec::new();
    let mut enc = png::Encoder::new(&mut out, 848, 480);
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(png::BitDepth::Sixteen);
    enc.set_compression(png::Compression::Fast);
    let mut w = enc.write_header().expect("png");
    let be: Vec<u8> = depth.iter().flat_map(|d| d.to_be_bytes()).collect();
    w.write_image_data(&be).expect("png");
    drop(w);
    out
}

fn zstd_len(data: &[u8], level: i32) -> usize {
    zstd::bulk::compress(data, level).map(|v| v.len()).unwrap_or(0)
}

criterion_group!(benches, record, depth);
criterion_main!(benches);
