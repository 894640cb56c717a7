//! `docs/protocol.md` must follow the code: it names every message with its type id, states
//! the payload length of every fixed-size message correctly, and carries the fingerprint of
//! the protocol source, so a change to the source without a change to the doc fails here.
//!
//! After updating the doc for a protocol change:
//! `VRGPS_BLESS=1 cargo test -p vrgps-protocol --test doc`.

use std::path::Path;

use sha2::{Digest, Sha256};
use vrgps_protocol::{HEADER_LEN, Message, MessageType, encode, samples};

const SOURCES: [&str; 3] = ["src/messages.rs", "src/codec.rs", "src/wire.rs"];
const FINGERPRINT_KEY: &str = "protocol-source-sha256: ";

fn doc_path() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/protocol.md")
}

fn fingerprint() -> String {
    let mut hasher = Sha256::new();
    for file in SOURCES {
        let text = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join(file))
            .expect("source");
        // Line endings must not change the fingerprint.
        hasher.update(text.replace("\r\n", "\n").as_bytes());
    }
    hasher.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

fn camel(kind: MessageType) -> String {
    kind.name()
        .split('_')
        .map(|w| {
            let mut c = w.chars();
            c.next().map(|f| f.to_ascii_uppercase().to_string() + c.as_str()).unwrap_or_default()
        })
        .collect()
}

/// The line "Payload length: ..." under the section of `kind`.
fn stated_length(doc: &str, kind: MessageType) -> String {
    let heading = format!("### {} (0x{:04x})", camel(kind), kind.id());
    let section = doc
        .split(&heading)
        .nth(1)
        .unwrap_or_else(|| panic!("docs/protocol.md has no section {heading:?}"));
    let section = section.split("\n### ").next().unwrap_or_default();
    let line = section
        .lines()
        .find_map(|l| l.split("Payload length: ").nth(1))
        .unwrap_or_else(|| panic!("section {heading:?} states no payload length"));
    line.trim_end_matches('.').to_owned()
}

fn payload_len(m: &Message) -> usize {
    encode(m).expect("encodes").len() - HEADER_LEN
}

#[test]
fn the_doc_follows_the_protocol_source() {
    let path = doc_path();
    let doc = std::fs::read_to_string(&path).expect("docs/protocol.md");
    let current = fingerprint();
    if std::env::var_os("VRGPS_BLESS").is_some() {
        let updated: String = doc
            .lines()
            .map(|l| {
                if l.starts_with(FINGERPRINT_KEY) {
                    format!("{FINGERPRINT_KEY}{current}")
                } else {
                    l.to_owned()
                }
            })
            .collect::<Vec<_>>()
            .join("\n")
            + "\n";
        std::fs::write(&path, updated).expect("write doc");
        return;
    }
    let recorded =
        doc.lines().find_map(|l| l.strip_prefix(FINGERPRINT_KEY)).expect("fingerprint line");
    assert_eq!(
        recorded, current,
        "the protocol source changed but docs/protocol.md did not: update the doc, then run VRGPS_BLESS=1 cargo test -p vrgps-protocol --test doc"
    );
}

#[test]
fn the_doc_states_every_message_and_its_size() {
    let doc = std::fs::read_to_string(doc_path()).expect("docs/protocol.md");
    let samples = samples::all();
    for kind in MessageType::ALL {
        let stated = stated_length(&doc, kind);
        let sample =
            samples.iter().find(|(_, m)| m.message_type() == kind).map(|(_, m)| m).expect("sample");
        let variable = matches!(
            sample,
            Message::Hello(_)
                | Message::SessionControl(_)
                | Message::CameraInfo(_)
                | Message::RgbdFrame(_)
                | Message::RecordingState(_)
                | Message::Reject(_)
        );
        if variable {
            assert!(stated.starts_with("variable"), "{kind:?}: doc says {stated:?}");
        } else {
            assert_eq!(stated, format!("{} bytes", payload_len(sample)), "{kind:?}");
        }
        assert!(
            doc.contains(&format!("| `0x{:04x}` | {} |", kind.id(), camel(kind))),
            "{kind:?} missing from the type table"
        );
    }
    let full = Message::RgbdFrame(samples::rgbd_frame(848, 480, 1));
    assert!(
        stated_length(&doc, MessageType::RgbdFrame)
            .contains(&format!("848×480 rgb8 + z16: {} bytes", payload_len(&full))),
        "the 848×480 RgbdFrame size in the doc is wrong"
    );
    for code in vrgps_protocol::RejectCode::ALL {
        assert!(
            doc.contains(&format!("| {} | {} |", code as u16, code.name())),
            "{code:?} missing from the rejections table"
        );
    }
}
