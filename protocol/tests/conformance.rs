//! What docs/protocol.md promises, checked where the code once disagreed with it: the
//! order of the header checks on short frames, the JPEG rule, image sizes of at least 1,
//! `colour_from_depth` a rotation, the `request_id` of a malformed command, and the JSON
//! names the fixtures use.

use bytes::Bytes;
use vrgps_protocol::samples;
use vrgps_protocol::{
    ColourEncoding, ColourImage, Message, MessageType, RejectCode, decode, encode, encode_raw,
    peek_request_id,
};

fn code_of(frame: &[u8]) -> RejectCode {
    decode(Bytes::copy_from_slice(frame)).expect_err("refused").code()
}

#[test]
fn a_short_frame_is_judged_magic_first_then_version() {
    let good = encode(&samples::all()[0].1).expect("encode");
    for len in [1, 3, 10, 11] {
        let mut bad = good[..len].to_vec();
        bad[0] = b'X';
        assert_eq!(code_of(&bad), RejectCode::BadMagic, "{len} bytes");
    }
    let mut old = good[..10].to_vec();
    old[4] = 9;
    assert_eq!(code_of(&old), RejectCode::UnsupportedVersion);
    assert_eq!(code_of(&good[..10]), RejectCode::Truncated, "a good start, cut short");
}

fn frame_with_colour(data: &'static [u8]) -> Vec<u8> {
    let mut f = samples::rgbd_frame(2, 2, 7);
    f.colour = ColourImage {
        encoding: ColourEncoding::Jpeg,
        width: 2,
        height: 2,
        data: Bytes::from_static(data),
    };
    encode(&Message::RgbdFrame(f)).expect("encode")
}

#[test]
fn a_jpeg_needs_only_its_documented_start() {
    assert!(decode(Bytes::from(frame_with_colour(&[0xff, 0xd8]))).is_ok(), "FF D8 meets the rule");
    let e = decode(Bytes::from(frame_with_colour(&[0xff]))).expect_err("one byte");
    assert_eq!(e.code(), RejectCode::ImageSizeMismatch);
    assert!(e.to_string().contains("FF D8"), "{e}");
    assert_eq!(code_of(&frame_with_colour(&[0x89, 0x50])), RejectCode::ImageSizeMismatch);
}

#[test]
fn an_image_of_no_pixels_is_an_invalid_value() {
    let mut f = samples::rgbd_frame(2, 2, 7);
    f.colour.width = 0;
    f.colour.height = 0;
    f.colour.data = Bytes::new();
    f.depth.aligned_to_colour = false;
    assert_eq!(
        code_of(&encode(&Message::RgbdFrame(f.clone())).expect("encode")),
        RejectCode::InvalidValue
    );
    let mut g = samples::rgbd_frame(2, 2, 7);
    g.depth.width = 0;
    g.depth.data = Bytes::new();
    g.depth.aligned_to_colour = false;
    assert_eq!(code_of(&encode(&Message::RgbdFrame(g)).expect("encode")), RejectCode::InvalidValue);
}

#[test]
fn colour_from_depth_must_be_a_rotation() {
    let good = samples::camera_info(4, 2);
    assert!(decode(Bytes::from(encode(&Message::CameraInfo(good.clone())).expect("e"))).is_ok());
    let scaled = [2.0, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 2.0];
    let mirrored = [-1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
    let sheared = [1.0, 0.1, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
    for rotation in [scaled, mirrored, sheared, [0.0; 9]] {
        let mut info = good.clone();
        info.colour_from_depth.rotation = rotation;
        let frame = encode(&Message::CameraInfo(info)).expect("encode");
        assert_eq!(code_of(&frame), RejectCode::InvalidValue, "{rotation:?}");
    }
}

#[test]
fn a_malformed_command_keeps_its_readable_request_id() {
    // headset_ns (8), request_id (4), command byte 9: no such command.
    let mut payload = 5i64.to_le_bytes().to_vec();
    payload.extend_from_slice(&77u32.to_le_bytes());
    payload.push(9);
    let frame = encode_raw(MessageType::SessionControl.id(), &payload);
    assert_eq!(code_of(&frame), RejectCode::InvalidValue);
    assert_eq!(peek_request_id(&frame), 77);
    assert_eq!(peek_request_id(&frame[..20]), 0, "the id is not all there");
    let pose = encode(&samples::headset_pose(1, false)).expect("encode");
    assert_eq!(peek_request_id(&pose), 0, "not a command");
}

/// Every enum value's JSON name, as serde writes it, is in the doc's *JSON names* table.
#[test]
fn the_doc_gives_every_json_name() {
    let doc = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/protocol.md"))
        .expect("docs/protocol.md");
    let section = doc.split("## JSON names").nth(1).and_then(|s| s.split("\n## ").next());
    let rejections = doc.split("## Rejections").nth(1).and_then(|s| s.split("\n## ").next());
    // RejectCode's names are the Rejections table's, as the JSON names table says.
    let section =
        format!("{}{}", section.expect("a JSON names section"), rejections.expect("codes"));
    let mut names = Vec::new();
    for (_, message) in samples::all() {
        let json = serde_json::to_value(&message).expect("json");
        collect_strings(&json["body"], &mut names);
    }
    for name in names {
        // Strings in the fixtures that are enum names are snake_case words; free text is not.
        let is_enum = name.starts_with(|c: char| c.is_ascii_lowercase())
            && name.chars().all(|c| c.is_ascii_lowercase() || c == '_' || c.is_ascii_digit());
        if is_enum && !["hello", "sim"].contains(&name.as_str()) {
            let spelled = format!("`{name}`");
            let in_table = format!("| {name} |");
            assert!(
                section.contains(&spelled) || section.contains(&in_table),
                "the doc does not spell {spelled}"
            );
        }
    }
}

fn collect_strings(v: &serde_json::Value, out: &mut Vec<String>) {
    match v {
        serde_json::Value::String(s) => out.push(s.clone()),
        serde_json::Value::Array(a) => a.iter().for_each(|x| collect_strings(x, out)),
        serde_json::Value::Object(o) => o.values().for_each(|x| collect_strings(x, out)),
        _ => {}
    }
}
