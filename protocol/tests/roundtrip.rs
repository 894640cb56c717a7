//! Property tests: every message survives encode → decode, whole or fed one byte (or any
//! chunking) at a time; arbitrary bytes never panic the decoder.

use bytes::Bytes;
use proptest::collection::vec;
use proptest::prelude::*;
use vrgps_protocol::*;

fn finite() -> impl Strategy<Value = f32> {
    -1000.0f32..1000.0
}

fn vec3() -> impl Strategy<Value = [f32; 3]> {
    [finite(), finite(), finite()]
}

fn unit_quat() -> impl Strategy<Value = [f32; 4]> {
    [-1.0f32..1.0, -1.0f32..1.0, -1.0f32..1.0, -1.0f32..1.0]
        .prop_filter("not near zero", |q| q.iter().map(|c| c * c).sum::<f32>() > 0.01)
        .prop_map(|q| {
            let n = q.iter().map(|c| c * c).sum::<f32>().sqrt();
            [q[0] / n, q[1] / n, q[2] / n, q[3] / n]
        })
}

fn text() -> impl Strategy<Value = String> {
    "\\PC{0,24}"
}

fn unit_interval() -> impl Strategy<Value = f32> {
    0.0f32..=1.0
}

fn joint() -> impl Strategy<Value = Joint> {
    (vec3(), unit_quat(), 0.0f32..0.05, 0u8..=joint_flags::ALL).prop_map(
        |(position, rotation, radius_m, flags)| Joint { position, rotation, radius_m, flags },
    )
}

fn hand() -> impl Strategy<Value = Hand> {
    (any::<bool>(), unit_interval(), unit_interval(), vec(joint(), JOINT_COUNT)).prop_map(
        |(tracked, confidence, pinch_strength, joints)| Hand {
            tracked,
            confidence,
            pinch_strength,
            joints: joints.try_into().expect("26 joints"),
        },
    )
}

fn part_class() -> impl Strategy<Value = PartClass> {
    prop::sample::select(PartClass::ALL.to_vec())
}

fn command() -> impl Strategy<Value = ControlCommand> {
    prop_oneof![
        (text(), part_class()).prop_map(|(object_id, part_class)| ControlCommand::SelectObject {
            object_id,
            part_class
        }),
        any::<u16>().prop_map(|view_index| ControlCommand::SetView { view_index }),
        Just(ControlCommand::StartRecording),
        Just(ControlCommand::StopRecording),
        Just(ControlCommand::DiscardLastTake),
    ]
}

fn intrinsics() -> impl Strategy<Value = Intrinsics> {
    (
        1u16..2000,
        1u16..2000,
        1.0f32..2000.0,
        1.0f32..2000.0,
        finite(),
        finite(),
        [finite(), finite(), finite(), finite(), finite()],
    )
        .prop_map(|(width, height, fx, fy, cx, cy, coeffs)| Intrinsics {
            width,
            height,
            fx,
            fy,
            cx,
            cy,
            model: DistortionModel::InverseBrownConrady,
            coeffs,
        })
}

fn rgbd() -> impl Strategy<Value = RgbdFrame> {
    (1u16..24, 1u16..24, any::<bool>(), any::<u64>(), any::<i64>(), any::<bool>()).prop_flat_map(
        |(w, h, jpeg, frame_number, host_ns, aligned)| {
            let pixels = usize::from(w) * usize::from(h);
            let colour_len = if jpeg { 2..64 } else { pixels * 3..pixels * 3 + 1 };
            (vec(any::<u8>(), colour_len), vec(any::<u8>(), pixels * 2)).prop_map(
                move |(mut colour, depth)| {
                    if jpeg {
                        colour.splice(0..0, [0xff, 0xd8]);
                    }
                    RgbdFrame {
                        host_ns,
                        sensor_timestamp_us: frame_number as f64 * 0.5,
                        colour_frame_number: frame_number,
                        depth_frame_number: frame_number.wrapping_add(1),
                        colour: ColourImage {
                            encoding: if jpeg {
                                ColourEncoding::Jpeg
                            } else {
                                ColourEncoding::Rgb8
                            },
                            width: w,
                            height: h,
                            data: Bytes::from(colour),
                        },
                        depth: DepthImage {
                            encoding: DepthEncoding::Z16,
                            width: w,
                            height: h,
                            aligned_to_colour: aligned,
                            data: Bytes::from(depth),
                        },
                    }
                },
            )
        },
    )
}

fn message() -> impl Strategy<Value = Message> {
    prop_oneof![
        (text(), text(), any::<bool>()).prop_map(|(device_id, app_version, right)| Message::Hello(
            Hello {
                protocol_version: PROTOCOL_VERSION,
                device_id,
                app_version,
                tracking_origin: TrackingOrigin::Stage,
                interacting_hand: if right { Handedness::Right } else { Handedness::Left },
            }
        )),
        (any::<i64>(), any::<u32>(), vec3(), unit_quat(), any::<bool>()).prop_map(
            |(headset_ns, seq, position, rotation, recording)| {
                Message::HeadsetPose(HeadsetPose {
                    headset_ns,
                    seq,
                    position,
                    rotation,
                    tracking: TrackingState::Limited,
                    recording,
                })
            }
        ),
        (any::<i64>(), any::<u32>(), hand(), hand()).prop_map(|(headset_ns, seq, left, right)| {
            Message::Hands(Hands { headset_ns, seq, left, right })
        }),
        (any::<i64>(), any::<bool>(), vec3()).prop_map(|(headset_ns, q1, position)| {
            Message::VirtualPoint(VirtualPoint {
                headset_ns,
                point: if q1 { AxisPoint::Q1 } else { AxisPoint::Q2 },
                action: PointAction::Moved,
                position,
            })
        }),
        (any::<i64>(), any::<u32>(), command()).prop_map(|(headset_ns, request_id, command)| {
            Message::SessionControl(SessionControl { headset_ns, request_id, command })
        }),
        (any::<u32>(), any::<i64>())
            .prop_map(|(seq, t1_headset_ns)| Message::ClockPing(ClockPing { seq, t1_headset_ns })),
        (any::<u32>(), any::<[i64; 4]>()).prop_map(|(seq, t)| Message::ClockPong(ClockPong {
            seq,
            t1_headset_ns: t[0],
            t2_host_ns: t[1],
            t3_host_ns: t[2],
            t4_headset_ns: t[3]
        })),
        (any::<i64>(), unit_interval(), any::<bool>(), any::<u32>()).prop_map(
            |(headset_ns, battery_level, charging, recentre_count)| Message::Status(Status {
                headset_ns,
                battery_level,
                charging,
                tracking_lost: !charging,
                recentre_count,
            })
        ),
        (text(), intrinsics(), intrinsics(), 0.0001f32..0.01).prop_map(
            |(serial, colour, depth, depth_scale_m)| {
                let mut info = samples::camera_info(4, 2);
                info.serial = serial;
                info.colour = colour;
                info.depth = depth;
                info.depth_scale_m = depth_scale_m;
                Message::CameraInfo(info)
            }
        ),
        rgbd()
            .prop_filter("aligned depth matches colour", |f| !f.depth.aligned_to_colour
                || (f.depth.width, f.depth.height) == (f.colour.width, f.colour.height))
            .prop_map(Message::RgbdFrame),
        any::<u32>().prop_map(|request_id| Message::Ack(Ack { request_id })),
        (any::<i64>(), any::<u32>(), text()).prop_map(|(host_ns, take_count, episode_id)| {
            Message::RecordingState(RecordingState {
                host_ns,
                state: RecState::Armed,
                take_count,
                episode_id,
            })
        }),
        (any::<u32>(), any::<u16>(), prop::sample::select(RejectCode::ALL.to_vec()), text())
            .prop_map(|(request_id, rejected_type, code, reason)| Message::Reject(Reject {
                request_id,
                rejected_type,
                code,
                reason,
            })),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn encode_then_decode_is_identity(msg in message()) {
        let frame = encode(&msg).expect("valid messages encode");
        prop_assert!(frame.len() <= encoded_len(&msg));
        prop_assert_eq!(decode(Bytes::from(frame)).expect("decodes"), msg);
    }

    #[test]
    fn any_chunking_gives_the_same_messages(msgs in vec(message(), 1..6), chunk in 1usize..64) {
        let mut stream = Vec::new();
        for m in &msgs {
            encode_into(m, &mut stream).expect("encodes");
        }
        let mut decoder = FrameDecoder::new();
        let mut out = Vec::new();
        for piece in stream.chunks(chunk) {
            decoder.push(piece);
            while let Some(m) = decoder.next_message() {
                out.push(m.expect("valid stream"));
            }
        }
        prop_assert_eq!(decoder.buffered(), 0);
        prop_assert_eq!(out, msgs);
    }

    #[test]
    fn arbitrary_bytes_never_panic(bytes in vec(any::<u8>(), 0..4096)) {
        let _ = decode_slice(&bytes);
        let mut decoder = FrameDecoder::new();
        decoder.push(&bytes);
        let mut steps = 0;
        while decoder.next_message().is_some() {
            steps += 1;
            prop_assert!(steps <= bytes.len() + 1, "the stream decoder always makes progress");
        }
    }

    #[test]
    fn flipping_any_byte_is_detected(msg in message(), at in any::<prop::sample::Index>(), bit in 0u8..8) {
        let mut frame = encode(&msg).expect("encodes");
        let i = at.index(frame.len());
        frame[i] ^= 1 << bit;
        prop_assert!(decode_slice(&frame).is_err(), "flip at {} went unnoticed", i);
    }
}

#[test]
fn one_byte_at_a_time_through_every_sample() {
    let samples = samples::all();
    let mut stream = Vec::new();
    for (_, m) in &samples {
        encode_into(m, &mut stream).expect("encodes");
    }
    let mut decoder = FrameDecoder::new();
    let mut out = Vec::new();
    for b in &stream {
        decoder.push(std::slice::from_ref(b));
        while let Some(m) = decoder.next_message() {
            out.push(m.expect("valid"));
        }
    }
    assert_eq!(out, samples.into_iter().map(|(_, m)| m).collect::<Vec<_>>());
}

#[test]
fn the_stream_decoder_resynchronises_after_garbage_and_a_corrupt_frame() {
    let good = encode(&samples::headset_pose(1, false)).expect("encodes");
    let mut corrupt = good.clone();
    corrupt[30] ^= 0x40;
    let mut stream = b"noise!".to_vec();
    stream.extend_from_slice(&corrupt);
    stream.extend_from_slice(&good);
    let mut decoder = FrameDecoder::new();
    decoder.push(&stream);
    let mut results = Vec::new();
    while let Some(r) = decoder.next_message() {
        results.push(r);
    }
    assert!(matches!(results.first(), Some(Err(DecodeError::BadMagic { .. }))), "{results:?}");
    assert!(
        results.iter().any(|r| matches!(r, Err(DecodeError::BadChecksum { .. }))),
        "{results:?}"
    );
    assert!(matches!(results.last(), Some(Ok(Message::HeadsetPose(_)))), "{results:?}");
}

#[test]
fn decoding_does_not_copy_image_data() {
    let frame =
        Bytes::from(encode(&Message::RgbdFrame(samples::rgbd_frame(8, 4, 1))).expect("encodes"));
    let range = frame.as_ptr_range();
    let Ok(Message::RgbdFrame(f)) = decode(frame.clone()) else { panic!("decodes") };
    assert!(range.contains(&f.colour.data.as_ptr()), "colour is a slice of the input");
    assert!(range.contains(&f.depth.data.as_ptr()), "depth is a slice of the input");
}

#[test]
fn strings_over_the_limit_are_refused_by_the_encoder() {
    let msg = Message::Reject(Reject {
        request_id: 0,
        rejected_type: 0,
        code: RejectCode::NotAllowed,
        reason: "x".repeat(MAX_STRING_LEN + 1),
    });
    assert!(matches!(encode(&msg), Err(EncodeError::StringTooLong { .. })));
}

#[test]
fn every_prefix_of_every_sample_is_truncated() {
    for (name, m) in samples::all() {
        let frame = encode(&m).expect("encodes");
        for len in 0..frame.len() {
            let err = decode_slice(&frame[..len]).expect_err(name);
            assert_eq!(err.code(), RejectCode::Truncated, "{name} cut at {len}: {err}");
        }
    }
}
