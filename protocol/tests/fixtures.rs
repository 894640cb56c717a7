//! Golden fixtures: `protocol/fixtures/NAME.bin` (a frame) and `NAME.json` (its message) for
//! every sample, and `protocol/fixtures/invalid/NAME.bin` with the error each must give.
//!
//! Regenerate after a deliberate protocol change with
//! `VRGPS_BLESS=1 cargo test -p vrgps-protocol --test fixtures`; otherwise the test fails
//! when the codec's bytes or the JSON form drift from the files.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use serde_json::{Value, json};
use vrgps_protocol::{Message, MessageType, decode_slice, encode, encode_raw, samples};

fn dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures")
}

fn bless() -> bool {
    std::env::var_os("VRGPS_BLESS").is_some()
}

fn check_or_write(path: &Path, expected: &[u8]) {
    if bless() {
        std::fs::create_dir_all(path.parent().expect("has parent")).expect("mkdir");
        std::fs::write(path, expected).expect("write fixture");
        return;
    }
    let found = std::fs::read(path)
        .unwrap_or_else(|e| panic!("{}: {e} (run with VRGPS_BLESS=1)", path.display()));
    assert!(
        found == expected,
        "{} differs from the codec's output (run with VRGPS_BLESS=1 if the change is deliberate)",
        path.display()
    );
}

fn pretty(value: &Value) -> Vec<u8> {
    let mut text = serde_json::to_string_pretty(value).expect("json");
    text.push('\n');
    text.into_bytes()
}

/// Invalid frames and the reject code (and, where it matters, the offset) each must give.
fn invalid_cases() -> Vec<(&'static str, Vec<u8>, Value)> {
    let pose = encode(&samples::headset_pose(1, false)).expect("encodes");
    let pose_payload = pose[16..].to_vec();
    let mut cases = Vec::new();

    let mut bad_magic = pose.clone();
    bad_magic[0] = b'X';
    cases.push(("bad_magic", bad_magic, json!({"code": "bad_magic"})));

    let mut version = pose.clone();
    version[4] = 2;
    cases.push(("unsupported_version", version, json!({"code": "unsupported_version"})));

    cases.push((
        "unknown_type",
        encode_raw(0x7777, &pose_payload),
        json!({"code": "unknown_type"}),
    ));

    let mut checksum = pose.clone();
    checksum[20] ^= 0x01;
    cases.push(("bad_checksum", checksum, json!({"code": "bad_checksum"})));

    cases.push(("truncated_header", pose[..10].to_vec(), json!({"code": "truncated"})));
    cases.push((
        "truncated_payload",
        pose[..pose.len() - 3].to_vec(),
        json!({"code": "truncated"}),
    ));

    let mut oversize = pose.clone();
    oversize[8..12].copy_from_slice(&u32::MAX.to_le_bytes());
    cases.push(("oversize", oversize, json!({"code": "oversize"})));

    // HeadsetPose payload: headset_ns i64 @16, seq u32 @24, position @28, rotation @40.
    let mut nan = pose_payload.clone();
    nan[12..16].copy_from_slice(&f32::NAN.to_le_bytes());
    cases.push((
        "non_finite_position",
        encode_raw(MessageType::HeadsetPose.id(), &nan),
        json!({"code": "non_finite", "offset": 28}),
    ));

    let mut quat = pose_payload.clone();
    quat[24..28].copy_from_slice(&0.5f32.to_le_bytes()); // rotation.x: norm becomes √1.25
    cases.push((
        "not_unit_quaternion",
        encode_raw(MessageType::HeadsetPose.id(), &quat),
        json!({"code": "not_unit_quaternion", "offset": 40}),
    ));

    let mut tracking = pose_payload.clone();
    tracking[40] = 9; // tracking state @56
    cases.push((
        "invalid_tracking_state",
        encode_raw(MessageType::HeadsetPose.id(), &tracking),
        json!({"code": "invalid_value", "offset": 56}),
    ));

    let mut trailing = pose_payload.clone();
    trailing.push(0);
    cases.push((
        "trailing_bytes",
        encode_raw(MessageType::HeadsetPose.id(), &trailing),
        json!({"code": "trailing_bytes"}),
    ));

    // An rgb8 image whose data is one byte short of width × height × 3.
    let frame = encode(&Message::RgbdFrame(samples::rgbd_frame(4, 2, 1))).expect("encodes");
    let mut payload = frame[16..].to_vec();
    let colour_len_at = 8 + 8 + 8 + 8 + 1 + 2 + 2; // from payload start
    payload[colour_len_at..colour_len_at + 4].copy_from_slice(&23u32.to_le_bytes());
    payload.remove(colour_len_at + 4);
    cases.push((
        "image_size_mismatch",
        encode_raw(MessageType::RgbdFrame.id(), &payload),
        json!({"code": "image_size_mismatch"}),
    ));
    cases
}

fn error_offset(e: &vrgps_protocol::DecodeError) -> Option<usize> {
    use vrgps_protocol::DecodeError as E;
    match e {
        E::NonFinite { offset, .. }
        | E::NotUnitQuaternion { offset, .. }
        | E::InvalidValue { offset, .. } => Some(*offset),
        _ => None,
    }
}

#[test]
fn fixtures_match_the_codec() {
    let mut expected_files = BTreeSet::new();
    let samples = samples::all();
    let covered: BTreeSet<_> = samples.iter().map(|(_, m)| m.message_type()).collect();
    assert_eq!(covered.len(), MessageType::ALL.len(), "every message type has a fixture");
    for (name, message) in &samples {
        let bin = encode(message).expect("samples encode");
        let value = serde_json::to_value(message).expect("samples serialise");
        check_or_write(&dir().join(format!("{name}.bin")), &bin);
        check_or_write(&dir().join(format!("{name}.json")), &pretty(&value));
        expected_files.insert(format!("{name}.bin"));
        expected_files.insert(format!("{name}.json"));

        // The files agree with each other, not only with the code that wrote them.
        let from_json: Message = serde_json::from_slice(
            &std::fs::read(dir().join(format!("{name}.json"))).expect("read"),
        )
        .expect("fixture JSON parses");
        let from_bin =
            decode_slice(&std::fs::read(dir().join(format!("{name}.bin"))).expect("read"))
                .expect("fixture decodes");
        assert_eq!(from_bin, from_json, "{name}");
        assert_eq!(
            encode(&from_json).expect("encodes"),
            bin,
            "{name} re-encodes to the same bytes"
        );
    }
    for (name, frame, expected) in invalid_cases() {
        check_or_write(&dir().join("invalid").join(format!("{name}.bin")), &frame);
        check_or_write(&dir().join("invalid").join(format!("{name}.json")), &pretty(&expected));
        let err = decode_slice(&frame).expect_err(name);
        assert_eq!(json!(err.code()), expected["code"], "{name}: {err}");
        if let Some(offset) = expected.get("offset") {
            assert_eq!(json!(error_offset(&err)), *offset, "{name}: {err}");
        }
    }
    if !bless() {
        let found: BTreeSet<String> = std::fs::read_dir(dir())
            .expect("fixtures dir")
            .filter_map(|e| e.ok())
            .filter(|e| e.path().is_file())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.ends_with(".bin") || n.ends_with(".json"))
            .collect();
        assert_eq!(found, expected_files, "stale or missing fixtures");
    }
}
