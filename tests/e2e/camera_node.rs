//! The camera path with Intel's own library: a recording written by `pyrealsense2`'s
//! software device and recorder is played through the camera node (`camera/`) into a running
//! server, and imported by `vrgps import-realsense`; both give the frames that were written.

use crate::common;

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

/// What `tests/python/extrinsics_oracle.py` printed.
fn oracle(dir: &Path, extrinsics: bool) -> (PathBuf, serde_json::Value) {
    let path = dir.join(if extrinsics { "unregistered.db3" } else { "no-extrinsics.db3" });
    let out = Command::new(venv_bin("python"))
        .arg(root().join("tests/python/extrinsics_oracle.py"))
        .arg(&path)
        .args((!extrinsics).then_some("--no-extrinsics"))
        .output()
        .expect("run extrinsics_oracle.py");
    assert!(out.status.success(), "oracle: {}", String::from_utf8_lossy(&out.stderr));
    (path, serde_json::from_slice(&out.stdout).expect("the oracle's JSON"))
}

/// A depth pixel through the published numbers: deprojected with the depth intrinsics,
/// moved by `colour_from_depth`, projected with the colour intrinsics.
fn depth_pixel_in_colour(info: &CameraInfo, u: f64, v: f64, depth_m: f64) -> [f64; 2] {
    use vrgps_geometry::camera::CameraModel;
    let depth = CameraModel::from_intrinsics(&info.depth).expect("depth intrinsics");
    let colour = CameraModel::from_intrinsics(&info.colour).expect("colour intrinsics");
    let p = depth.deproject([u, v], depth_m);
    let e = &info.colour_from_depth;
    let r = |i: usize| f64::from(e.rotation[i]);
    let t = |i: usize| f64::from(e.translation_m[i]);
    let q = vrgps_geometry::math::Point3::new(
        r(0) * p.x + r(1) * p.y + r(2) * p.z + t(0),
        r(3) * p.x + r(4) * p.y + r(5) * p.z + t(1),
        r(6) * p.x + r(7) * p.y + r(8) * p.z + t(2),
    );
    colour.project(&q).expect("in front of the colour camera")
}

/// librealsense's own playback is the judge of its conventions: for a recording whose depth
/// has its own intrinsics and a depth-to-colour extrinsic of 1.2° and 15 mm, the importer
/// and the node must publish exactly the extrinsics pyrealsense2's playback returns, and a
/// depth pixel carried into colour with the published numbers must land within 0.01 px of
/// where librealsense puts it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unregistered_depth_is_placed_in_colour_as_librealsense_places_it() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (recording, truth) = oracle(dir.path(), true);
    let listener = Listener::start().await;
    let endpoint = format!("tcp/127.0.0.1:{}", listener.port);
    let import = Command::new(env!("CARGO_BIN_EXE_vrgps"))
        .arg("import-realsense")
        .arg(&recording)
        .args(["--zenoh-connect", &endpoint])
        .output()
        .expect("run the importer");
    assert!(import.status.success(), "import: {}", String::from_utf8_lossy(&import.stderr));
    let (by_import, _) = listener.take(6);
    let node = Command::new(venv_bin("vrgps-camera"))
        .arg("--playback")
        .arg(&recording)
        .args(["--fast", "--colour", "rgb8", "--connect", &endpoint])
        .output()
        .expect("run the camera node");
    assert!(node.status.success(), "node: {}", String::from_utf8_lossy(&node.stderr));
    let (by_node, _) = listener.take(6);
    let playback = &truth["playback"];
    let number = |v: &serde_json::Value| v.as_f64().expect("a number");
    for (who, info) in [("importer", &by_import[0]), ("node", &by_node[0])] {
        let e = &info.colour_from_depth;
        for (k, want) in playback["rotation"].as_array().expect("rotation").iter().enumerate() {
            let got = f64::from(e.rotation[k]);
            assert!((got - number(want)).abs() < 1e-6, "{who}: rotation[{k}] {got} vs {want}");
        }
        for (k, want) in playback["translation_m"].as_array().expect("t").iter().enumerate() {
            let got = f64::from(e.translation_m[k]);
            assert!((got - number(want)).abs() < 1e-7, "{who}: translation[{k}] {got} vs {want}");
        }
        assert_eq!((info.depth.fx, info.depth.cx), (385.0, 158.25), "{who}: depth's own");
        let mut worst = 0.0f64;
        for px in truth["pixels"].as_array().expect("pixels") {
            let px: Vec<f64> = px.as_array().expect("row").iter().map(number).collect();
            let [u, v] = depth_pixel_in_colour(info, px[0], px[1], px[2]);
            worst = worst.max((u - px[3]).hypot(v - px[4]));
        }
        assert!(worst < 0.01, "{who}: {worst} px from where librealsense puts depth pixels");
    }
}

/// A recording whose depth is not registered to colour and whose streams have no
/// extrinsics between them: the importer and the node both refuse it, with one line and
/// exit 2, and publish nothing.
#[test]
fn a_recording_with_no_depth_to_colour_extrinsics_is_refused_by_both() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (recording, _) = oracle(dir.path(), false);
    let port = free_port();
    for (who, mut command) in [
        ("importer", Command::new(env!("CARGO_BIN_EXE_vrgps"))),
        ("node", Command::new(venv_bin("vrgps-camera"))),
    ] {
        if who == "importer" {
            command.arg("import-realsense").arg(&recording);
            command.args(["--zenoh-connect", &format!("tcp/127.0.0.1:{port}")]);
        } else {
            command.arg("--playback").arg(&recording);
            command.args(["--fast", "--connect", &format!("tcp/127.0.0.1:{port}")]);
        }
        let out = command.output().expect("run");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{who}: {stderr}");
        let lines: Vec<&str> = stderr.lines().filter(|l| !l.trim().is_empty()).collect();
        assert_eq!(lines.len(), 1, "{who}: one line: {stderr}");
        assert!(lines[0].contains("no depth-to-colour extrinsics"), "{who}: {stderr}");
        assert!(!stderr.contains("Traceback"), "{who}: {stderr}");
    }
}
