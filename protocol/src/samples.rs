//! Deterministic sample messages: the golden fixtures, benchmarks and tests all use these, so
//! the C# client, the Python interop test and the Rust tests agree on the same bytes.
//!
//! Every float here is exactly representable, so the JSON fixtures are exact.

use bytes::Bytes;

use crate::messages::*;

/// One sample of every message (and every `SessionControl` command), with its fixture name.
pub fn all() -> Vec<(&'static str, Message)> {
    vec![
        ("hello", hello()),
        ("headset_pose", headset_pose(42, true)),
        ("hands", hands(7)),
        ("virtual_point", virtual_point()),
        ("session_control_select_object", control(1, select_object())),
        ("session_control_set_view", control(2, ControlCommand::SetView { view_index: 3 })),
        ("session_control_start_recording", control(3, ControlCommand::StartRecording)),
        ("session_control_stop_recording", control(4, ControlCommand::StopRecording)),
        ("session_control_discard_last_take", control(5, ControlCommand::DiscardLastTake)),
        ("clock_ping", Message::ClockPing(ClockPing { seq: 9, t1_headset_ns: 1_000_000_123 })),
        ("clock_pong", clock_pong()),
        ("status", status()),
        ("camera_info", Message::CameraInfo(camera_info(4, 2))),
        ("rgbd_frame", Message::RgbdFrame(rgbd_frame(4, 2, 17))),
        ("rgbd_frame_jpeg", rgbd_frame_jpeg()),
        ("ack", Message::Ack(Ack { request_id: 3 })),
        ("recording_state", recording_state()),
        ("reject", reject()),
    ]
}

fn hello() -> Message {
    Message::Hello(Hello {
        protocol_version: crate::PROTOCOL_VERSION,
        device_id: "quest3-2G0YC5ZF9B0123".into(),
        app_version: "0.1.0".into(),
        tracking_origin: TrackingOrigin::Stage,
        interacting_hand: Handedness::Right,
    })
}

/// A headset pose with sequence number `seq`.
pub fn headset_pose(seq: u32, recording: bool) -> Message {
    Message::HeadsetPose(HeadsetPose {
        headset_ns: 5_000_000_000 + i64::from(seq) * 11_111_111,
        seq,
        position: [0.125, 1.5, -0.25],
        // A half-turn about +y, exact in binary.
        rotation: [0.0, 1.0, 0.0, 0.0],
        tracking: TrackingState::Tracked,
        recording,
    })
}

/// Both hands tracked, joints on a line, identity rotations.
pub fn hands(seq: u32) -> Message {
    let hand = |x0: f32| {
        let mut h =
            Hand { tracked: true, confidence: 0.875, pinch_strength: 0.25, ..Hand::default() };
        for (i, j) in h.joints.iter_mut().enumerate() {
            *j = Joint {
                position: [x0 + i as f32 * 0.0078125, 1.25, 0.5],
                rotation: [0.0, 0.0, 0.0, 1.0],
                radius_m: 0.0078125,
                flags: joint_flags::ALL,
            };
        }
        h
    };
    Message::Hands(Hands { headset_ns: 5_000_000_000, seq, left: hand(-0.25), right: hand(0.25) })
}

fn virtual_point() -> Message {
    Message::VirtualPoint(VirtualPoint {
        headset_ns: 4_000_000_000,
        point: AxisPoint::Q2,
        action: PointAction::Placed,
        position: [0.5, 0.75, 1.0],
    })
}

fn select_object() -> ControlCommand {
    ControlCommand::SelectObject { object_id: "box-017".into(), part_class: PartClass::Lid }
}

fn control(request_id: u32, command: ControlCommand) -> Message {
    Message::SessionControl(SessionControl { headset_ns: 4_500_000_000, request_id, command })
}

fn clock_pong() -> Message {
    Message::ClockPong(ClockPong {
        seq: 9,
        t1_headset_ns: 1_000_000_123,
        t2_host_ns: 1_765_000_000_000_000_000,
        t3_host_ns: 1_765_000_000_000_050_000,
        t4_headset_ns: 1_001_200_000,
    })
}

fn status() -> Message {
    Message::Status(Status {
        headset_ns: 6_000_000_000,
        battery_level: 0.75,
        charging: false,
        tracking_lost: false,
        recentre_count: 1,
    })
}

/// D435-like intrinsics scaled to `width` × `height` (848×480 gives fx = 424, about the
/// D435 depth focal length at that mode).
pub fn intrinsics(width: u16, height: u16) -> Intrinsics {
    let scale = f32::from(width) / 848.0;
    Intrinsics {
        width,
        height,
        fx: 424.0 * scale,
        fy: 424.0 * scale,
        cx: f32::from(width) / 2.0 - 0.5,
        cy: f32::from(height) / 2.0 - 0.5,
        model: DistortionModel::BrownConrady,
        coeffs: [0.125, -0.25, 0.0, 0.0, 0.0625],
    }
}

/// A camera description at `width` × `height`, depth aligned to colour.
pub fn camera_info(width: u16, height: u16) -> CameraInfo {
    CameraInfo {
        host_ns: 1_765_000_000_000_000_000,
        serial: "123456789012".into(),
        model: "Intel RealSense D435".into(),
        firmware: "5.16.0.1".into(),
        fps: 30,
        colour: intrinsics(width, height),
        depth: intrinsics(width, height),
        depth_scale_m: 0.0009765625,
        colour_from_depth: Extrinsics {
            rotation: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            translation_m: [0.015, 0.0, 0.0],
        },
        time_source: TimeSource::GlobalTimestamp,
    }
}

/// An rgb8 + z16 frame of `width` × `height` with a deterministic pattern.
pub fn rgbd_frame(width: u16, height: u16, frame_number: u64) -> RgbdFrame {
    let pixels = usize::from(width) * usize::from(height);
    let colour: Vec<u8> = (0..pixels * 3).map(|i| (i * 7 + frame_number as usize) as u8).collect();
    let depth: Vec<u8> =
        (0..pixels).flat_map(|i| (400 + (i % 1200) as u16).to_le_bytes()).collect();
    RgbdFrame {
        host_ns: 1_765_000_000_000_000_000 + frame_number as i64 * 33_333_333,
        sensor_timestamp_us: 1_234_567.5,
        colour_frame_number: frame_number,
        depth_frame_number: frame_number,
        colour: ColourImage {
            encoding: ColourEncoding::Rgb8,
            width,
            height,
            data: Bytes::from(colour),
        },
        depth: DepthImage {
            encoding: DepthEncoding::Z16,
            width,
            height,
            aligned_to_colour: true,
            data: Bytes::from(depth),
        },
    }
}

fn rgbd_frame_jpeg() -> Message {
    let mut frame = rgbd_frame(2, 2, 18);
    // The codec checks only the JPEG start-of-image marker; these bytes are a marker pair.
    frame.colour = ColourImage {
        encoding: ColourEncoding::Jpeg,
        width: 2,
        height: 2,
        data: Bytes::from_static(&[0xff, 0xd8, 0xff, 0xd9]),
    };
    Message::RgbdFrame(frame)
}

fn recording_state() -> Message {
    Message::RecordingState(RecordingState {
        host_ns: 1_765_000_000_100_000_000,
        state: RecState::Recording,
        take_count: 4,
        episode_id: "ep-20261214-0004".into(),
    })
}

fn reject() -> Message {
    Message::Reject(Reject {
        request_id: 0,
        rejected_type: MessageType::HeadsetPose.id(),
        code: RejectCode::NotUnitQuaternion,
        reason: "rotation at offset 40 is not a unit quaternion (norm 1.5)".into(),
    })
}
