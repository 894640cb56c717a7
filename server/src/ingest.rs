//! Intake: every frame from every transport goes through [`Ingest::accept`], which decodes,
//! checks that the sender may send it, counts it and logs rejections (once per rig and
//! reason every ten seconds, so a flood cannot flood the log).
//!
//! Synchronous and transport-agnostic: the zenoh and WebSocket edges call it and do the IO.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use bytes::Bytes;
use vrgps_protocol::{Message, MessageType, RejectCode, codec::peek_type_id, decode};
use vrgps_transport::Source;

use crate::metrics::{MessageLabels, Metrics, ReasonLabels, RejectLabels, RigLabels, Transport};
use crate::rigs::{RigRegistry, Transition};

/// Label for rigs that are not configured.
pub const UNKNOWN_RIG: &str = "_unknown";
/// Label for keys that do not parse.
pub const INVALID_RIG: &str = "_invalid";

pub use vrgps_transport::host_now_ns;

/// Where a frame came from.
#[derive(Debug, Clone)]
pub struct Origin {
    /// The rig id from the key or URL (already checked for format).
    pub rig: Arc<str>,
    /// Who sent it.
    pub source: Source,
    /// How it came.
    pub transport: Transport,
    /// The message type the zenoh key names; `None` on the WebSocket, which carries all.
    pub key_kind: Option<MessageType>,
}

/// An accepted message on its way down the pipeline.
#[derive(Debug, Clone)]
pub struct Ingested {
    /// Rig id.
    pub rig: Arc<str>,
    /// Who sent it.
    pub source: Source,
    /// How it came.
    pub transport: Transport,
    /// Host clock, nanoseconds, when intake received it.
    pub received_host_ns: i64,
    /// The message.
    pub message: Message,
}

/// A refused frame, with what to tell the sender.
#[derive(Debug, Clone, PartialEq)]
pub struct Rejection {
    /// Machine-readable reason.
    pub code: RejectCode,
    /// Human-readable reason.
    pub reason: String,
    /// The frame's type id from its header (0 if unreadable).
    pub rejected_type: u16,
    /// The refused `SessionControl`'s request id, so the headset can match it; else 0.
    pub request_id: u32,
}

impl Rejection {
    /// The protocol message that tells the sender.
    pub fn to_message(&self) -> Message {
        Message::Reject(vrgps_protocol::Reject {
            request_id: self.request_id,
            rejected_type: self.rejected_type,
            code: self.code,
            reason: self.reason.clone(),
        })
    }
}

/// The intake stage shared by every transport.
pub struct Ingest {
    metrics: Arc<Metrics>,
    rigs: Arc<RigRegistry>,
    log_limiter: Mutex<HashMap<(String, RejectCode), (Instant, u64)>>,
}

const LOG_EVERY: Duration = Duration::from_secs(10);

impl Ingest {
    /// An intake stage counting into `metrics` and `rigs`.
    pub fn new(metrics: Arc<Metrics>, rigs: Arc<RigRegistry>) -> Self {
        Ingest { metrics, rigs, log_limiter: Mutex::new(HashMap::new()) }
    }

    /// The metrics it counts into.
    pub fn metrics(&self) -> &Arc<Metrics> {
        &self.metrics
    }

    /// The rig registry it updates.
    pub fn rigs(&self) -> &Arc<RigRegistry> {
        &self.rigs
    }

    /// Decodes and checks one frame, counting it either way.
    pub fn accept(
        &self,
        origin: &Origin,
        frame: Bytes,
        now_host_ns: i64,
    ) -> Result<Ingested, Rejection> {
        let frame_len = frame.len() as u64;
        let type_id = peek_type_id(&frame);
        let known_rig = self.rigs.contains(&origin.rig);
        let rig_label = if known_rig { origin.rig.to_string() } else { UNKNOWN_RIG.to_owned() };
        let reject = |code: RejectCode, reason: String, kind: &str, request_id: u32| {
            self.count_rejection(&rig_label, kind, origin.transport, code, frame_len, &reason);
            if known_rig {
                self.rigs.rejected(&origin.rig);
            }
            Rejection { code, reason, rejected_type: type_id, request_id }
        };
        let header_kind = MessageType::from_id(type_id).map_or("unknown", MessageType::name);
        if !known_rig {
            return Err(reject(
                RejectCode::Unauthorized,
                format!("rig {:?} is not configured on this server", &*origin.rig),
                header_kind,
                0,
            ));
        }
        let readable_request_id = vrgps_protocol::peek_request_id(&frame);
        let message = match decode(frame) {
            Ok(m) => m,
            Err(e) => {
                let code = e.code();
                self.metrics
                    .decode_errors
                    .get_or_create(&ReasonLabels { reason: code.name().to_owned() })
                    .inc();
                return Err(reject(code, e.to_string(), header_kind, readable_request_id));
            }
        };
        let kind = message.message_type();
        let request_id = match &message {
            Message::SessionControl(c) => c.request_id,
            _ => 0,
        };
        if !origin.source.may_send(kind) {
            return Err(reject(
                RejectCode::NotAllowed,
                format!("a {} may not send {}", origin.source.segment(), kind.name()),
                kind.name(),
                request_id,
            ));
        }
        if let Some(key_kind) = origin.key_kind
            && key_kind != kind
        {
            return Err(reject(
                RejectCode::NotAllowed,
                format!("key is for {} but the frame holds {}", key_kind.name(), kind.name()),
                kind.name(),
                request_id,
            ));
        }
        let labels = MessageLabels {
            rig: rig_label,
            kind: kind.name().to_owned(),
            transport: origin.transport,
        };
        self.metrics.received.get_or_create(&labels).inc();
        self.metrics.received_bytes.get_or_create(&labels).inc_by(frame_len);
        if let Message::RgbdFrame(f) = &message {
            let lag_s = (now_host_ns - f.host_ns) as f64 * 1e-9;
            self.metrics
                .camera_lag
                .get_or_create(&RigLabels { rig: origin.rig.to_string() })
                .observe(lag_s);
        }
        if let Some(t) = self.rigs.accepted(&origin.rig, origin.source, &message, now_host_ns) {
            log_transition(&t);
        }
        Ok(Ingested {
            rig: origin.rig.clone(),
            source: origin.source,
            transport: origin.transport,
            received_host_ns: now_host_ns,
            message,
        })
    }

    /// Counts and logs a rejection that happened before a rig was known (a bad key).
    pub fn reject_unroutable(&self, transport: Transport, frame_len: usize, reason: &str) {
        self.count_rejection(
            INVALID_RIG,
            "unknown",
            transport,
            RejectCode::NotAllowed,
            frame_len as u64,
            reason,
        );
    }

    /// Counts and logs a message an edge refused before it reached [`Ingest::accept`]
    /// (a WebSocket text message, say), under its rig and the label `kind`.
    pub fn reject_at_edge(
        &self,
        origin: &Origin,
        kind: &str,
        code: RejectCode,
        reason: String,
    ) -> Rejection {
        let known = self.rigs.contains(&origin.rig);
        let rig = if known { origin.rig.to_string() } else { UNKNOWN_RIG.to_owned() };
        self.count_rejection(&rig, kind, origin.transport, code, 0, &reason);
        self.rigs.rejected(&origin.rig);
        Rejection { code, reason, rejected_type: 0, request_id: 0 }
    }

    fn count_rejection(
        &self,
        rig: &str,
        kind: &str,
        transport: Transport,
        code: RejectCode,
        bytes: u64,
        reason: &str,
    ) {
        let labels = RejectLabels {
            rig: rig.to_owned(),
            kind: kind.to_owned(),
            transport,
            reason: code.name().to_owned(),
        };
        self.metrics.rejected.get_or_create(&labels).inc();
        self.metrics
            .rejected_bytes
            .get_or_create(&MessageLabels { rig: rig.to_owned(), kind: kind.to_owned(), transport })
            .inc_by(bytes);
        let mut limiter = self.log_limiter.lock().unwrap_or_else(|p| p.into_inner());
        let now = Instant::now();
        let entry = limiter.entry((rig.to_owned(), code)).or_insert((now - LOG_EVERY, 0));
        if now.duration_since(entry.0) >= LOG_EVERY {
            let suppressed = entry.1;
            *entry = (now, 0);
            tracing::warn!(
                rig,
                kind,
                ?transport,
                reason = code.name(),
                suppressed,
                "rejected message: {reason}"
            );
        } else {
            entry.1 += 1;
        }
    }
}

/// Logs a stream coming back or going.
pub fn log_transition(t: &Transition) {
    if t.live {
        tracing::info!(rig = %t.rig, source = t.source.segment(), "stream is live");
    } else {
        tracing::warn!(rig = %t.rig, source = t.source.segment(), "stream gone (silent past its timeout)");
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vrgps_protocol::{ClockPing, encode};

    fn ingest() -> Ingest {
        let config = crate::Config::defaults().expect("defaults");
        Ingest::new(Arc::new(Metrics::new()), Arc::new(RigRegistry::new(&config)))
    }

    fn origin(rig: &str, source: Source, key_kind: Option<MessageType>) -> Origin {
        Origin { rig: rig.into(), source, transport: Transport::Zenoh, key_kind }
    }

    fn ping() -> Bytes {
        Bytes::from(
            encode(&Message::ClockPing(ClockPing { seq: 1, t1_headset_ns: 5 })).expect("encodes"),
        )
    }

    #[test]
    fn a_good_frame_is_counted() {
        let ingest = ingest();
        let got = ingest.accept(
            &origin("rig-1", Source::Headset, Some(MessageType::ClockPing)),
            ping(),
            10,
        );
        assert!(matches!(got.map(|i| i.message), Ok(Message::ClockPing(_))));
        let text = ingest.metrics().render();
        assert!(text.contains(r#"vrgps_messages_received_total{rig="rig-1",kind="clock_ping",transport="Zenoh"} 1"#), "{text}");
    }

    #[test]
    fn a_refused_control_message_keeps_its_request_id() {
        let ingest = ingest();
        let control = Message::SessionControl(vrgps_protocol::SessionControl {
            headset_ns: 0,
            request_id: 77,
            command: vrgps_protocol::ControlCommand::StopRecording,
        });
        let frame = Bytes::from(encode(&control).expect("encodes"));
        let err =
            ingest.accept(&origin("rig-1", Source::Camera, None), frame, 0).expect_err("refused");
        assert_eq!((err.code, err.request_id), (RejectCode::NotAllowed, 77));
        let Message::Reject(reject) = err.to_message() else { panic!("a Reject") };
        assert_eq!(reject.request_id, 77);
        // Malformed (command byte 9), its id still readable: the Reject names it.
        let mut payload = 0i64.to_le_bytes().to_vec();
        payload.extend_from_slice(&78u32.to_le_bytes());
        payload.push(9);
        let frame =
            Bytes::from(vrgps_protocol::encode_raw(MessageType::SessionControl.id(), &payload));
        let err =
            ingest.accept(&origin("rig-1", Source::Headset, None), frame, 0).expect_err("refused");
        assert_eq!((err.code, err.request_id), (RejectCode::InvalidValue, 78));
    }

    #[test]
    fn each_refusal_has_its_reason() {
        let ingest = ingest();
        let cases = [
            (origin("rig-9", Source::Headset, None), ping(), RejectCode::Unauthorized),
            (origin("rig-1", Source::Camera, None), ping(), RejectCode::NotAllowed),
            (
                origin("rig-1", Source::Headset, Some(MessageType::Hello)),
                ping(),
                RejectCode::NotAllowed,
            ),
            (
                origin("rig-1", Source::Headset, None),
                Bytes::from_static(b"garbage-garbage-garbage"),
                RejectCode::BadMagic,
            ),
        ];
        for (origin, frame, code) in cases {
            let err = ingest.accept(&origin, frame, 0).expect_err("refused");
            assert_eq!(err.code, code, "{}", err.reason);
            assert!(!err.reason.is_empty());
        }
        let mut corrupt = ping().to_vec();
        corrupt[20] ^= 0xff;
        let err = ingest
            .accept(&origin("rig-1", Source::Headset, None), corrupt.into(), 0)
            .expect_err("refused");
        assert_eq!(err.code, RejectCode::BadChecksum);
        assert_eq!(err.rejected_type, MessageType::ClockPing.id());
        let text = ingest.metrics().render();
        assert!(text.contains(r#"vrgps_decode_errors_total{reason="bad_checksum"} 1"#), "{text}");
        assert!(
            text.contains(
                r#"rig="_unknown",kind="clock_ping",transport="Zenoh",reason="unauthorized""#
            ),
            "{text}"
        );
    }
}
