//! End-to-end: the real `vrgps serve` binary on loopback, fed over a real zenoh session and a
//! real WebSocket, watched through `/healthz`, `/metrics` and its log.

use crate::common;

use std::time::Duration;

use bytes::Bytes;
use common::{RunningServer, metric, wait_for_metric};
use futures_util::{SinkExt, StreamExt};
use tokio_tungstenite::tungstenite::{self, client::IntoClientRequest};
use vrgps_protocol::{
    ClockPing, ControlCommand, Message, MessageType, RejectCode, SessionControl, decode, encode,
    samples,
};
use vrgps_transport::{Source, ZenohSettings, clock_key, stream_key};
use zenoh::qos::CongestionControl;

const RIG: &str = "rig-1";
const TOKEN: &str = "rig-1-dev-token";
const WAIT: Duration = Duration::from_secs(20);

fn frame(m: &Message) -> Vec<u8> {
    encode(m).expect("encodes")
}

async fn zenoh_client(server: &RunningServer) -> zenoh::Session {
    vrgps_transport::open(&ZenohSettings::loopback(0, &[server.zenoh_port]))
        .await
        .expect("zenoh opens")
}

/// A publisher that has seen the server's subscriber, so the first put is not lost.
async fn publisher(session: &zenoh::Session, key: String) -> zenoh::pubsub::Publisher<'static> {
    let publisher = session
        .declare_publisher(key)
        .congestion_control(CongestionControl::Block)
        .await
        .expect("publisher");
    let deadline = tokio::time::Instant::now() + WAIT;
    while !publisher.matching_status().await.expect("status").matching() {
        assert!(tokio::time::Instant::now() < deadline, "server subscriber never matched");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    publisher
}

#[test]
fn healthz_answers_and_sigterm_stops_cleanly() {
    let server = RunningServer::start();
    let (status, body) = server.get("/healthz");
    assert_eq!(status, 200);
    let health: serde_json::Value = serde_json::from_str(&body).expect("json");
    assert_eq!(health["status"], "ok");
    assert_eq!(health["protocol_version"], 1);
    assert!(server.data_path().is_dir(), "the data directory is created");
    let (status, body) = server.get("/no/such/route");
    assert_eq!(status, 404);
    assert!(body.contains("no such route"), "{body}");
    let (exit, log) = server.terminate();
    assert!(exit.success(), "exit {exit:?}; log:\n{log}");
    assert!(log.contains("SIGTERM received") && log.contains("stopped"), "{log}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn frames_over_zenoh_are_counted_and_malformed_ones_rejected_with_a_reason() {
    let server = RunningServer::start();
    let session = zenoh_client(&server).await;
    let rejects = session
        .declare_subscriber(stream_key(RIG, Source::Server, MessageType::Reject))
        .await
        .expect("subscribe to rejections");

    let pose =
        publisher(&session, stream_key(RIG, Source::Headset, MessageType::HeadsetPose)).await;
    pose.put(frame(&samples::headset_pose(1, false))).await.expect("put");
    let rgbd = publisher(&session, stream_key(RIG, Source::Camera, MessageType::RgbdFrame)).await;
    rgbd.put(frame(&Message::RgbdFrame(samples::rgbd_frame(848, 480, 1)))).await.expect("put");

    // A bit flipped inside the payload: the checksum catches it.
    let mut corrupt = frame(&samples::headset_pose(2, false));
    corrupt[30] ^= 0x04;
    pose.put(corrupt).await.expect("put");

    let reject = tokio::time::timeout(WAIT, rejects.recv_async())
        .await
        .expect("a rejection arrives")
        .expect("sample");
    let Ok(Message::Reject(reject)) = decode(Bytes::from(reject.payload().to_bytes().into_owned()))
    else {
        panic!("the rejection is a Reject frame")
    };
    assert_eq!(reject.code, RejectCode::BadChecksum);
    assert_eq!(reject.rejected_type, MessageType::HeadsetPose.id());
    assert!(reject.reason.contains("bad checksum"), "{}", reject.reason);

    // The server goes on: a good frame after the bad one is still counted.
    pose.put(frame(&samples::headset_pose(3, false))).await.expect("put");
    let series =
        r#"vrgps_messages_received_total{rig="rig-1",kind="headset_pose",transport="Zenoh"}"#;
    let text = wait_for_metric(&server, series, 2.0, WAIT);
    assert_eq!(metric(&text, series), 2.0, "{text}");
    assert_eq!(
        metric(
            &text,
            r#"vrgps_messages_received_total{rig="rig-1",kind="rgbd_frame",transport="Zenoh"}"#
        ),
        1.0
    );
    assert_eq!(
        metric(
            &text,
            r#"vrgps_bytes_received_total{rig="rig-1",kind="rgbd_frame",transport="Zenoh"}"#
        ),
        (2_035_251 + 16) as f64
    );
    assert_eq!(metric(&text, r#"vrgps_decode_errors_total{reason="bad_checksum"}"#), 1.0, "{text}");
    assert_eq!(
        metric(
            &text,
            r#"vrgps_messages_rejected_total{rig="rig-1",kind="headset_pose",transport="Zenoh",reason="bad_checksum"}"#
        ),
        1.0
    );
    assert!(
        server.wait_for_log("reason=\"bad_checksum\"", WAIT)
            || server.log().contains("bad_checksum"),
        "{}",
        server.log()
    );
    assert!(server.log().contains("rejected message: bad checksum"), "{}", server.log());

    // A frame on a key that names another type, and a rig the server does not know.
    pose.put(frame(&Message::ClockPing(ClockPing { seq: 1, t1_headset_ns: 1 })))
        .await
        .expect("put");
    let stranger =
        publisher(&session, stream_key("rig-zz", Source::Headset, MessageType::HeadsetPose)).await;
    stranger.put(frame(&samples::headset_pose(1, false))).await.expect("put");
    let series = r#"vrgps_messages_rejected_total{rig="_unknown",kind="headset_pose",transport="Zenoh",reason="unauthorized"}"#;
    let text = wait_for_metric(&server, series, 1.0, WAIT);
    assert_eq!(metric(&text, series), 1.0, "{text}");
    assert_eq!(
        metric(
            &text,
            r#"vrgps_messages_rejected_total{rig="rig-1",kind="clock_ping",transport="Zenoh",reason="not_allowed"}"#
        ),
        1.0,
        "{text}"
    );

    // Clock sync as a zenoh query: T1 echoed, T2 ≤ T3 on the host clock.
    let replies = session
        .get(clock_key(RIG))
        .payload(frame(&Message::ClockPing(ClockPing { seq: 77, t1_headset_ns: 123 })))
        .await
        .expect("query");
    let reply =
        tokio::time::timeout(WAIT, replies.recv_async()).await.expect("a reply").expect("reply");
    let sample = reply.result().expect("an ok reply");
    let Ok(Message::ClockPong(pong)) =
        decode(Bytes::from(sample.payload().to_bytes().into_owned()))
    else {
        panic!("the reply is a ClockPong")
    };
    assert_eq!((pong.seq, pong.t1_headset_ns, pong.t4_headset_ns), (77, 123, 0));
    assert!(
        pong.t2_host_ns > 1_700_000_000_000_000_000 && pong.t2_host_ns <= pong.t3_host_ns,
        "{pong:?}"
    );

    let (rigs_status, rigs) = server.get("/api/v1/rigs");
    assert_eq!(rigs_status, 200);
    let rigs: serde_json::Value = serde_json::from_str(&rigs).expect("json");
    assert_eq!(rigs[0]["camera"]["live"], true, "{rigs}");
    assert_eq!(server.get("/healthz").0, 200);
    session.close().await.expect("close");
}

/// The next reply that is not the recording state (which the server repeats every second).
async fn next_answer<S>(ws: &mut S) -> Message
where
    S: StreamExt<Item = Result<tungstenite::Message, tungstenite::Error>> + Unpin,
{
    loop {
        match next_reply(ws).await {
            Message::RecordingState(_) => {}
            other => return other,
        }
    }
}

async fn next_reply<S>(ws: &mut S) -> Message
where
    S: StreamExt<Item = Result<tungstenite::Message, tungstenite::Error>> + Unpin,
{
    loop {
        let msg = tokio::time::timeout(WAIT, ws.next())
            .await
            .expect("a reply in time")
            .expect("open")
            .expect("ok");
        if let tungstenite::Message::Binary(b) = msg {
            return decode(b).expect("the server sends valid frames");
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_headset_websocket_needs_its_token_answers_and_republishes_on_zenoh() {
    let server = RunningServer::start();
    let url = format!("ws://{}/v1/rigs/{RIG}/headset", server.http);

    // No token, a wrong token, an unknown rig. The last two get one answer, so rig ids
    // cannot be probed, and count as failed checks.
    let mut answers = Vec::new();
    for (url, bearer) in [
        (url.clone(), None),
        (url.clone(), Some("wrong-token")),
        (format!("ws://{}/v1/rigs/rig-zz/headset", server.http), Some(TOKEN)),
    ] {
        let mut request = url.into_client_request().expect("request");
        if let Some(token) = bearer {
            request
                .headers_mut()
                .insert("Authorization", format!("Bearer {token}").parse().expect("header"));
        }
        match tokio_tungstenite::connect_async(request).await {
            Err(tungstenite::Error::Http(response)) => {
                assert_eq!(response.status().as_u16(), 401);
                answers.push(response.body().clone().unwrap_or_default());
            }
            other => panic!("expected HTTP 401, got {other:?}"),
        }
    }
    assert_eq!(answers[1], answers[2], "a wrong token and an unknown rig differ");
    let (_, text) = server.get("/metrics");
    assert_eq!(common::metric(&text, r#"vrgps_auth_failures_total{surface="websocket"}"#), 2.0);

    // Another zenoh participant sees what the headset sends over the WebSocket.
    let session = zenoh_client(&server).await;
    let poses = session
        .declare_subscriber(stream_key(RIG, Source::Headset, MessageType::HeadsetPose))
        .await
        .expect("subscribe");

    let (mut ws, _) =
        tokio_tungstenite::connect_async(format!("{url}?token={TOKEN}")).await.expect("connects");
    ws.send(tungstenite::Message::Binary(
        frame(&Message::Hello(match &samples::all()[0].1 {
            Message::Hello(h) => h.clone(),
            _ => unreachable!("the first sample is Hello"),
        }))
        .into(),
    ))
    .await
    .expect("send");

    ws.send(tungstenite::Message::Binary(
        frame(&Message::ClockPing(ClockPing { seq: 5, t1_headset_ns: 99 })).into(),
    ))
    .await
    .expect("send");
    let Message::ClockPong(pong) = next_answer(&mut ws).await else { panic!("a pong") };
    assert_eq!((pong.seq, pong.t1_headset_ns), (5, 99));

    let control = Message::SessionControl(SessionControl {
        headset_ns: 1,
        request_id: 41,
        command: ControlCommand::SetView { view_index: 0 },
    });
    ws.send(tungstenite::Message::Binary(frame(&control).into())).await.expect("send");
    let Message::Ack(ack) = next_answer(&mut ws).await else { panic!("an ack") };
    assert_eq!(ack.request_id, 41);

    // The pose is republished on zenoh; wait until the zenoh subscriber is known to the server.
    let mut seen = None;
    for seq in 0..100 {
        ws.send(tungstenite::Message::Binary(frame(&samples::headset_pose(seq, true)).into()))
            .await
            .expect("send");
        if let Ok(Ok(sample)) =
            tokio::time::timeout(Duration::from_millis(100), poses.recv_async()).await
        {
            seen = Some(sample);
            break;
        }
    }
    let sample = seen.expect("the WebSocket pose reaches zenoh subscribers");
    assert!(matches!(
        decode(Bytes::from(sample.payload().to_bytes().into_owned())),
        Ok(Message::HeadsetPose(_))
    ));

    // Malformed: a camera frame from a headset, a truncated frame, a text message.
    ws.send(tungstenite::Message::Binary(
        frame(&Message::RgbdFrame(samples::rgbd_frame(4, 2, 1))).into(),
    ))
    .await
    .expect("send");
    let Message::Reject(reject) = next_answer(&mut ws).await else { panic!("a rejection") };
    assert_eq!(reject.code, RejectCode::NotAllowed, "{}", reject.reason);
    let truncated = frame(&samples::headset_pose(1, false))[..30].to_vec();
    ws.send(tungstenite::Message::Binary(truncated.into())).await.expect("send");
    let Message::Reject(reject) = next_answer(&mut ws).await else { panic!("a rejection") };
    assert_eq!(reject.code, RejectCode::Truncated, "{}", reject.reason);
    ws.send(tungstenite::Message::Text("hello".into())).await.expect("send");
    let Message::Reject(reject) = next_answer(&mut ws).await else { panic!("a rejection") };
    assert!(reject.reason.contains("binary"), "{}", reject.reason);

    let series = r#"vrgps_messages_received_total{rig="rig-1",kind="session_control",transport="Websocket"}"#;
    let text = wait_for_metric(&server, series, 1.0, WAIT);
    assert_eq!(metric(&text, series), 1.0, "{text}");
    assert!(
        metric(
            &text,
            r#"vrgps_messages_received_total{rig="rig-1",kind="headset_pose",transport="Websocket"}"#
        ) >= 1.0
    );
    assert_eq!(
        metric(
            &text,
            r#"vrgps_messages_received_total{rig="rig-1",kind="headset_pose",transport="Zenoh"}"#
        ),
        0.0,
        "republished frames are not counted twice"
    );
    assert_eq!(
        metric(
            &text,
            r#"vrgps_messages_rejected_total{rig="rig-1",kind="headset_pose",transport="Websocket",reason="truncated"}"#
        ),
        1.0,
        "{text}"
    );
    assert_eq!(
        metric(
            &text,
            r#"vrgps_messages_rejected_total{rig="rig-1",kind="text",transport="Websocket",reason="not_allowed"}"#
        ),
        1.0,
        "{text}"
    );
    assert_eq!(metric(&text, r#"vrgps_websocket_connections{rig="rig-1"}"#), 1.0, "{text}");

    let (_, rigs) = server.get("/api/v1/rigs");
    let rigs: serde_json::Value = serde_json::from_str(&rigs).expect("json");
    assert_eq!(rigs[0]["headset_info"]["device_id"], "quest3-2G0YC5ZF9B0123", "{rigs}");

    // A graceful stop closes the socket with a reason.
    let (exit, log) = server.terminate();
    assert!(exit.success(), "{log}");
    let mut closed = false;
    while let Ok(Some(msg)) = tokio::time::timeout(WAIT, ws.next()).await {
        match msg {
            Ok(tungstenite::Message::Close(Some(frame))) => {
                assert_eq!(frame.reason.as_str(), "server shutting down");
                closed = true;
                break;
            }
            Ok(_) => continue,
            Err(_) => break,
        }
    }
    assert!(closed, "the server closes the WebSocket on shutdown; log:\n{log}");
    session.close().await.expect("close");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flood_of_malformed_frames_is_counted_and_the_server_goes_on() {
    let server = RunningServer::start();
    let session = zenoh_client(&server).await;
    let pose =
        publisher(&session, stream_key(RIG, Source::Headset, MessageType::HeadsetPose)).await;
    let good = frame(&samples::headset_pose(1, false));
    let n = 3000u32;
    for i in 0..n {
        // Every kind of damage in turn: payload bit, header length, magic, truncation.
        pose.put(common::damaged(&good, u64::from(i))).await.expect("put");
    }
    pose.put(good).await.expect("put");
    let received =
        r#"vrgps_messages_received_total{rig="rig-1",kind="headset_pose",transport="Zenoh"}"#;
    let text = wait_for_metric(&server, received, 1.0, WAIT);
    assert_eq!(metric(&text, received), 1.0, "{text}");
    let rejected: f64 = text
        .lines()
        .filter(|l| l.starts_with("vrgps_messages_rejected_total{rig=\"rig-1\""))
        .filter_map(|l| l.rsplit(' ').next().and_then(|v| v.parse::<f64>().ok()))
        .sum();
    assert_eq!(rejected, f64::from(n), "every bad frame is counted once:\n{text}");
    assert_eq!(server.get("/healthz").0, 200);
    let warnings = server.log().matches("rejected message").count();
    assert!(warnings < 20, "rejections are logged once per reason per 10 s, not {warnings} times");
    session.close().await.expect("close");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_headset_is_acknowledged_after_the_state_machine_and_told_the_recording_state() {
    use vrgps_protocol::{AxisPoint, PartClass, PointAction, RecState, VirtualPoint};
    let server = RunningServer::start();
    let url = format!("ws://{}/v1/rigs/{RIG}/headset?token={TOKEN}", server.http);
    let (mut ws, _) = tokio_tungstenite::connect_async(url).await.expect("connects");
    let mut send = async |m: Message| {
        ws.send(tungstenite::Message::Binary(frame(&m).into())).await.expect("send");
    };
    let control = |request_id, command| {
        Message::SessionControl(SessionControl {
            headset_ns: 10 * i64::from(request_id),
            request_id,
            command,
        })
    };
    send(control(
        1,
        ControlCommand::SelectObject { object_id: "box-7".into(), part_class: PartClass::Lid },
    ))
    .await;
    send(control(2, ControlCommand::SetView { view_index: 0 })).await;
    for (point, x) in [(AxisPoint::Q1, 0.1), (AxisPoint::Q2, 0.3)] {
        send(Message::VirtualPoint(VirtualPoint {
            headset_ns: 30,
            point,
            action: PointAction::Placed,
            position: [x, 0.8, 0.5],
        }))
        .await;
    }
    send(control(3, ControlCommand::StartRecording)).await;
    // Acks for 1, 2, 3 in order; Armed once q2 is placed, Recording after the start.
    let mut acks = Vec::new();
    let mut states = Vec::new();
    while states.last() != Some(&RecState::Recording) || acks.len() < 3 {
        match next_reply(&mut ws).await {
            Message::Ack(a) => acks.push(a.request_id),
            Message::RecordingState(s) => {
                states.push(s.state);
                if s.state == RecState::Recording {
                    assert_eq!(s.take_count, 1);
                    assert!(s.episode_id.starts_with("rig-1-"), "{}", s.episode_id);
                }
            }
            other => panic!("unexpected {other:?}"),
        }
    }
    assert_eq!(acks, [1, 2, 3]);
    // Every change once, in order (a state may also be repeated: it is sent every second).
    states.dedup();
    assert_eq!(states, [RecState::Armed, RecState::Recording]);
}

/// A client that speaks only zenoh gets what a WebSocket headset gets: the Ack of its
/// command once applied, on `server/ack`, and the recording state on every change and
/// every second, on `server/recording_state`, as the key table in docs/protocol.md says.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_zenoh_only_client_is_acknowledged_and_told_the_state_every_second() {
    let server = RunningServer::start();
    let session = zenoh_client(&server).await;
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
    let _subscriber = session
        .declare_subscriber(format!("vrgps/rig/{RIG}/server/**"))
        .callback(move |sample| {
            let key = sample.key_expr().as_str().to_owned();
            let message = decode(Bytes::from(sample.payload().to_bytes().into_owned()));
            let _ = tx.send((key, message.expect("the server's frames decode")));
        })
        .await
        .expect("subscribe");
    let control =
        publisher(&session, stream_key(RIG, Source::Headset, MessageType::SessionControl)).await;
    let select = Message::SessionControl(SessionControl {
        headset_ns: 1_000,
        request_id: 41,
        command: ControlCommand::SetView { view_index: 2 },
    });
    control.put(frame(&select)).await.expect("put");
    let started = tokio::time::Instant::now();
    let (mut ack, mut states) = (None, Vec::new());
    while ack.is_none() || states.len() < 3 {
        let left = (started + WAIT).saturating_duration_since(tokio::time::Instant::now());
        let Ok(Some((key, message))) = tokio::time::timeout(left, rx.recv()).await else {
            panic!("ack {ack:?}, {} states within {WAIT:?}", states.len());
        };
        match message {
            Message::Ack(a) => {
                assert_eq!(key, format!("vrgps/rig/{RIG}/server/ack"));
                ack = Some(a.request_id);
            }
            Message::RecordingState(s) => {
                assert_eq!(key, format!("vrgps/rig/{RIG}/server/recording_state"));
                states.push((tokio::time::Instant::now(), s.state));
            }
            other => panic!("unexpected {other:?} on {key}"),
        }
    }
    assert_eq!(ack, Some(41));
    // Idle, repeated about every second while nothing changes.
    assert!(states.iter().all(|(_, s)| *s == vrgps_protocol::RecState::Idle), "{states:?}");
    let gap = states[2].0 - states[1].0;
    assert!(gap >= Duration::from_millis(900) && gap <= Duration::from_millis(2500), "{gap:?}");
    session.close().await.expect("close");
}

/// An Ack means "applied": a command the state machine cannot apply is answered with a
/// Reject `wrong_state` carrying its request id (and the client stops retrying it).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_command_that_cannot_be_applied_is_refused_not_acknowledged() {
    let server = RunningServer::start();
    let url = format!("ws://{}/v1/rigs/{RIG}/headset?token={TOKEN}", server.http);
    let (mut ws, _) = tokio_tungstenite::connect_async(url).await.expect("connects");
    for (request_id, command) in
        [(5, ControlCommand::StartRecording), (6, ControlCommand::DiscardLastTake)]
    {
        let m = Message::SessionControl(SessionControl { headset_ns: 100, request_id, command });
        ws.send(tungstenite::Message::Binary(frame(&m).into())).await.expect("send");
        loop {
            match next_reply(&mut ws).await {
                Message::RecordingState(_) => continue,
                Message::Reject(r) => {
                    assert_eq!((r.request_id, r.code), (request_id, RejectCode::WrongState));
                    assert_eq!(r.rejected_type, MessageType::SessionControl.id());
                    break;
                }
                other => panic!("request {request_id}: {other:?}"),
            }
        }
    }
    let select = Message::SessionControl(SessionControl {
        headset_ns: 200,
        request_id: 7,
        command: ControlCommand::SetView { view_index: 1 },
    });
    ws.send(tungstenite::Message::Binary(frame(&select).into())).await.expect("send");
    loop {
        match next_reply(&mut ws).await {
            Message::RecordingState(_) => continue,
            Message::Ack(a) => {
                assert_eq!(a.request_id, 7);
                break;
            }
            other => panic!("{other:?}"),
        }
    }
}
