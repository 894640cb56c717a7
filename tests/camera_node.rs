//! The camera path with Intel's own library: a recording written by `pyrealsense2`'s
//! software device and recorder is played through the camera node (`camera/`) into a running
//! server, and imported by `vrgps import-realsense`; both give the frames that were written.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use common::{RunningServer, free_port};
use vrgps_protocol::{
    CameraInfo, ColourEncoding, DistortionModel, Message, RgbdFrame, TimeSource, decode_slice,
};
use vrgps_transport::ZenohSettings;

const WIDTH: usize = 320;
const HEIGHT: usize = 240;
const FRAMES: usize = 60;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn venv_bin(name: &str) -> PathBuf {
    let path = root().join(".venv/bin").join(name);
    assert!(
        path.exists(),
        "{} missing: run scripts/test.sh (it installs ./camera)",
        path.display()
    );
    path
}

/// The formulas of `tests/python/make_recording.py`.
fn expected_depth(i: usize) -> Vec<u8> {
    let mut out = Vec::with_capacity(WIDTH * HEIGHT * 2);
    for v in 0..HEIGHT {
        for u in 0..WIDTH {
            let d = if (u + v + i).is_multiple_of(29) {
                0
            } else {
                300 + (7 * u + 13 * v + 17 * i) % 2000
            };
            out.extend((d as u16).to_le_bytes());
        }
    }
    out
}

fn expected_colour(i: usize) -> Vec<u8> {
    let mut out = Vec::with_capacity(WIDTH * HEIGHT * 3);
    for v in 0..HEIGHT {
        for u in 0..WIDTH {
            out.extend([
                ((3 * u + i) % 256) as u8,
                ((5 * v) % 256) as u8,
                ((u + v + 9 * i) % 256) as u8,
            ]);
        }
    }
    out
}

fn make_recording(dir: &Path) -> PathBuf {
    let path = dir.join("take.db3");
    let out = Command::new(venv_bin("python"))
        .arg(root().join("tests/python/make_recording.py"))
        .arg(&path)
        .args([WIDTH.to_string(), HEIGHT.to_string(), FRAMES.to_string()])
        .output()
        .expect("run make_recording.py");
    assert!(out.status.success(), "make_recording: {}", String::from_utf8_lossy(&out.stderr));
    path
}

/// A zenoh peer of the test's own that listens for the camera streams.
struct Listener {
    port: u16,
    rx: std::sync::mpsc::Receiver<Message>,
    _session: zenoh::Session,
}

impl Listener {
    async fn start() -> Listener {
        let port = free_port();
        let session =
            vrgps_transport::open(&ZenohSettings::loopback(port, &[])).await.expect("zenoh opens");
        let (tx, rx) = std::sync::mpsc::channel();
        session
            .declare_subscriber("vrgps/rig/rig-1/camera/**")
            .callback(move |sample| {
                let bytes = sample.payload().to_bytes();
                let message = decode_slice(&bytes).expect("the node's frames decode");
                let _ = tx.send(message);
            })
            .background()
            .await
            .expect("subscribe");
        Listener { port, rx, _session: session }
    }

    /// Every message until `frames` RgbdFrames have arrived.
    fn take(&self, frames: usize) -> (Vec<CameraInfo>, Vec<RgbdFrame>) {
        let (mut infos, mut got) = (Vec::new(), Vec::new());
        while got.len() < frames {
            match self.rx.recv_timeout(Duration::from_secs(20)) {
                Ok(Message::CameraInfo(i)) => infos.push(i),
                Ok(Message::RgbdFrame(f)) => got.push(f),
                Ok(other) => panic!("unexpected {other:?}"),
                Err(e) => panic!("only {} frames arrived: {e}", got.len()),
            }
        }
        (infos, got)
    }
}

fn check_info(info: &CameraInfo) {
    assert_eq!(
        (info.serial.as_str(), info.model.as_str()),
        ("832112070255", "Intel RealSense D435")
    );
    assert_eq!(info.firmware, "5.16.0.1");
    assert_eq!(info.fps, 30);
    let c = &info.colour;
    assert_eq!(
        (c.width, c.height, c.fx, c.fy, c.cx, c.cy),
        (320, 240, 421.5, 420.25, 212.75, 119.5)
    );
    assert_eq!(c.model, DistortionModel::BrownConrady);
    assert_eq!(c.coeffs, [-0.0552, 0.0631, -0.0004, 0.0009, -0.0201]);
    assert_eq!(&info.depth, c, "depth is registered to colour in this recording");
    assert_eq!(info.depth_scale_m, 0.001);
    assert_eq!(info.time_source, TimeSource::SensorMidExposure);
}

fn check_frames(frames: &[RgbdFrame]) {
    for (i, f) in frames.iter().enumerate() {
        assert_eq!(
            (f.colour_frame_number, f.depth_frame_number),
            (1000 + i as u64, 5000 + i as u64)
        );
        assert_eq!(f.colour.encoding, ColourEncoding::Rgb8);
        assert_eq!((usize::from(f.depth.width), usize::from(f.depth.height)), (WIDTH, HEIGHT));
        assert!(f.depth.aligned_to_colour);
        assert!(f.depth.data == expected_depth(i), "depth of frame {i}");
        assert!(f.colour.data == expected_colour(i), "colour of frame {i}");
        // Mid-exposure: global time less the 7 ms from mid-exposure to readout.
        let global_ns = 1_800_000_000_000.0e6 + i as f64 * 1e9 / 30.0;
        let expected = global_ns - 7.0e6;
        assert!(
            (f.host_ns as f64 - expected).abs() < 2e3,
            "frame {i}: {} vs {expected}",
            f.host_ns
        );
        assert_eq!(f.sensor_timestamp_us, 10_000_000.0 + 33_333.0 * i as f64);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_pyrealsense2_recording_reaches_the_server_through_the_node_and_the_importer() {
    let dir = tempfile::tempdir().expect("tempdir");
    let recording = make_recording(dir.path());
    let server = RunningServer::start();
    let listener = Listener::start().await;
    let endpoints = [server.zenoh_port, listener.port].map(|p| format!("tcp/127.0.0.1:{p}"));

    let node = Command::new(venv_bin("vrgps-camera"))
        .arg("--playback")
        .arg(&recording)
        .args([
            "--fast",
            "--colour",
            "rgb8",
            "--connect",
            &endpoints[0],
            "--connect",
            &endpoints[1],
        ])
        .output()
        .expect("run the camera node");
    let stderr = String::from_utf8_lossy(&node.stderr);
    assert!(node.status.success(), "node: {stderr}\nserver:\n{}", server.log());
    assert!(stderr.contains("done: 60 frames"), "{stderr}");
    let (infos, by_node) = listener.take(FRAMES);
    check_info(&infos[0]);
    check_frames(&by_node);

    // The recording ended: the server marks the camera gone once it is silent past its
    // timeout, and back when the next source starts.
    let camera = |key: &str| {
        let rigs: serde_json::Value =
            serde_json::from_str(&server.get("/api/v1/rigs").1).expect("json");
        rigs[0]["camera"][key].clone()
    };
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    while camera("live") == true && std::time::Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert_eq!((camera("live"), camera("gone_count")), (false.into(), 1.into()));

    let import = Command::new(env!("CARGO_BIN_EXE_vrgps"))
        .arg("import-realsense")
        .arg(&recording)
        .args(["--zenoh-connect", &endpoints[0], "--zenoh-connect", &endpoints[1]])
        .output()
        .expect("run the importer");
    assert!(import.status.success(), "import: {}", String::from_utf8_lossy(&import.stderr));
    let (import_infos, by_import) = listener.take(FRAMES);
    // Sent at other times; everything else is equal.
    let node_info = CameraInfo { host_ns: 0, ..infos[0].clone() };
    assert_eq!(CameraInfo { host_ns: 0, ..import_infos[0].clone() }, node_info);
    assert_eq!(by_import, by_node, "the importer gives the node's frames, byte for byte");

    // The server saw all of them, in order, and knows the camera.
    let rigs: serde_json::Value =
        serde_json::from_str(&server.get("/api/v1/rigs").1).expect("json");
    let rig = &rigs[0];
    assert_eq!(rig["camera_frames"]["frames"], 120, "{rig}");
    assert_eq!(rig["camera_frames"]["dropped"], 0, "{rig}");
    assert_eq!(rig["camera_frames"]["restarts"], 1, "the second source starts over: {rig}");
    assert_eq!(rig["camera_frames"]["last_colour_frame_number"], 1059, "{rig}");
    assert_eq!(rig["camera_info"]["colour"]["fx"], 421.5, "{rig}");
    assert_eq!(rig["camera_info"]["serial"], "832112070255", "{rig}");
    assert_eq!(rig["camera"]["live"], true, "back: {rig}");
    assert_eq!(rig["camera"]["gone_count"], 1, "{rig}");
}

#[test]
fn truncated_and_foreign_files_are_refused_with_a_reason() {
    let dir = tempfile::tempdir().expect("tempdir");
    let recording = make_recording(dir.path());
    let bytes = std::fs::read(&recording).expect("read");
    let truncated = dir.path().join("truncated.db3");
    std::fs::write(&truncated, &bytes[..bytes.len() / 3]).expect("write");
    let foreign = dir.path().join("notes.db3");
    std::fs::write(&foreign, "these are not the frames you are looking for\n").expect("write");
    let nowhere = format!("tcp/127.0.0.1:{}", free_port());

    for file in [&truncated, &foreign] {
        let node = Command::new(venv_bin("vrgps-camera"))
            .arg("--playback")
            .arg(file)
            .args(["--fast", "--connect", &nowhere, "--wait-for-server", "0.5"])
            .output()
            .expect("run the node");
        let stderr = String::from_utf8_lossy(&node.stderr);
        assert_eq!(node.status.code(), Some(2), "{}: {stderr}", file.display());
        assert!(stderr.contains("not a readable RealSense recording"), "{stderr}");

        let import = Command::new(env!("CARGO_BIN_EXE_vrgps"))
            .arg("import-realsense")
            .arg(file)
            .args(["--zenoh-connect", &nowhere])
            .output()
            .expect("run the importer");
        let stderr = String::from_utf8_lossy(&import.stderr);
        assert_eq!(import.status.code(), Some(1), "{}: {stderr}", file.display());
        assert!(!stderr.contains("panicked"), "{stderr}");
        assert!(
            stderr.contains("not a librealsense .db3 recording") || stderr.contains("reading"),
            "{stderr}"
        );
    }
}
