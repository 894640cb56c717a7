//! The key-expression scheme, one function per direction, and its parser.

use vrgps_protocol::MessageType;

use crate::TransportError;

/// Who publishes a stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Source {
    /// The headset (directly, or bridged from the WebSocket by the server).
    Headset,
    /// The camera node.
    Camera,
    /// The server, towards the headset.
    Server,
}

impl Source {
    /// The key segment for this source.
    pub fn segment(self) -> &'static str {
        match self {
            Source::Headset => "headset",
            Source::Camera => "camera",
            Source::Server => "server",
        }
    }

    fn from_segment(s: &str) -> Option<Self> {
        match s {
            "headset" => Some(Source::Headset),
            "camera" => Some(Source::Camera),
            "server" => Some(Source::Server),
            _ => None,
        }
    }

    /// Whether this source may send `kind`.
    pub fn may_send(self, kind: MessageType) -> bool {
        use MessageType as T;
        match self {
            Source::Headset => matches!(
                kind,
                T::Hello
                    | T::HeadsetPose
                    | T::Hands
                    | T::VirtualPoint
                    | T::SessionControl
                    | T::ClockPing
                    | T::ClockPong
                    | T::Status
            ),
            Source::Camera => matches!(kind, T::CameraInfo | T::RgbdFrame),
            Source::Server => matches!(kind, T::Ack | T::RecordingState | T::Reject | T::ClockPong),
        }
    }
}

/// A parsed stream key: `vrgps/rig/<rig>/<source>/<message>`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StreamKey {
    /// The rig id.
    pub rig: String,
    /// Who publishes.
    pub source: Source,
    /// The message type the key is for.
    pub kind: MessageType,
}

impl StreamKey {
    /// Parses a concrete key expression.
    pub fn parse(key: &str) -> Result<StreamKey, TransportError> {
        let bad = |problem| TransportError::BadKey { key: key.to_owned(), problem };
        let mut parts = key.split('/');
        if parts.next() != Some("vrgps") || parts.next() != Some("rig") {
            return Err(bad("does not start with vrgps/rig/"));
        }
        let rig = parts.next().ok_or_else(|| bad("no rig segment"))?;
        validate_rig_id(rig)?;
        let source = parts
            .next()
            .and_then(Source::from_segment)
            .ok_or_else(|| bad("source must be headset, camera or server"))?;
        let kind = parts
            .next()
            .and_then(|name| MessageType::ALL.into_iter().find(|t| t.name() == name))
            .ok_or_else(|| bad("unknown message segment"))?;
        if parts.next().is_some() {
            return Err(bad("too many segments"));
        }
        Ok(StreamKey { rig: rig.to_owned(), source, kind })
    }

    /// The key expression string.
    pub fn to_key(&self) -> String {
        stream_key(&self.rig, self.source, self.kind)
    }
}

/// The key on which `source` publishes messages of `kind` for `rig`.
pub fn stream_key(rig: &str, source: Source, kind: MessageType) -> String {
    format!("vrgps/rig/{rig}/{}/{}", source.segment(), kind.name())
}

/// The clock-sync queryable of one rig.
pub fn clock_key(rig: &str) -> String {
    format!("vrgps/rig/{rig}/clock")
}

/// The clock-sync queryables of all rigs, as the server declares them.
pub fn clock_wildcard() -> &'static str {
    "vrgps/rig/*/clock"
}

/// What the server subscribes to: every headset and camera stream of every rig.
pub fn ingest_wildcards() -> [&'static str; 2] {
    ["vrgps/rig/*/headset/*", "vrgps/rig/*/camera/*"]
}

/// Checks a rig id: 1 to 64 characters of `[A-Za-z0-9_-]`, so it is safe in keys, metrics
/// labels, URLs and file names.
pub fn validate_rig_id(rig: &str) -> Result<(), TransportError> {
    let ok = !rig.is_empty()
        && rig.len() <= 64
        && rig.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
    if ok { Ok(()) } else { Err(TransportError::BadRigId { rig: rig.to_owned() }) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_key_round_trips() {
        for kind in MessageType::ALL {
            for source in [Source::Headset, Source::Camera, Source::Server] {
                let key = stream_key("rig-1", source, kind);
                let parsed = StreamKey::parse(&key).expect("own keys parse");
                assert_eq!(parsed, StreamKey { rig: "rig-1".into(), source, kind });
                assert_eq!(parsed.to_key(), key);
            }
        }
    }

    #[test]
    fn malformed_keys_are_refused() {
        for key in [
            "",
            "vrgps",
            "vrgps/rig",
            "other/rig/r/headset/hello",
            "vrgps/rig/r/elsewhere/hello",
            "vrgps/rig/r/headset/nothing",
            "vrgps/rig/r/headset/hello/extra",
            "vrgps/rig/bad rig/headset/hello",
            "vrgps/rig//headset/hello",
        ] {
            assert!(StreamKey::parse(key).is_err(), "{key:?} must not parse");
        }
    }

    #[test]
    fn rig_ids_are_restricted() {
        assert!(validate_rig_id("rig_01-a").is_ok());
        assert!(validate_rig_id(&"a".repeat(64)).is_ok());
        for bad in ["", "a/b", "../x", "é", &"a".repeat(65)] {
            assert!(validate_rig_id(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn sources_send_only_their_messages() {
        assert!(Source::Headset.may_send(MessageType::HeadsetPose));
        assert!(!Source::Headset.may_send(MessageType::RgbdFrame));
        assert!(Source::Camera.may_send(MessageType::RgbdFrame));
        assert!(!Source::Camera.may_send(MessageType::Hands));
        assert!(!Source::Headset.may_send(MessageType::Ack));
    }
}
