//! The simulated rig's IO edge: it plays a [`Session`] into a server the way the real rig
//! would: camera frames over zenoh as the camera node publishes them, headset streams over
//! the WebSocket as the Quest sends them (with clock pings answered and completed), and
//! the ground truth written beside it. The only module of this crate that does IO.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use bytes::Bytes;
use futures_util::{SinkExt, StreamExt};
use serde::Serialize;
use tokio_tungstenite::tungstenite::{self, client::IntoClientRequest};
use vrgps_protocol::{ClockPing, ClockPong, Message, MessageType, decode, encode};
use vrgps_transport::{Source, ZenohSettings, host_now_ns, stream_key};

use crate::session::{Counts, Session, SimConfig, Target};

/// Where and how to play the session.
#[derive(Debug, Clone)]
pub struct RigOptions {
    /// Rig id on the server.
    pub rig: String,
    /// The rig's WebSocket token.
    pub token: String,
    /// The server's HTTP address (for the headset WebSocket).
    pub server: SocketAddr,
    /// The camera node's zenoh session.
    pub zenoh: ZenohSettings,
    /// Deliver each message at its time (true), or as fast as the server takes them.
    pub real_time: bool,
    /// Where to write the ground truth (`session.json`, `frames.jsonl`); none to skip.
    pub truth_dir: Option<PathBuf>,
    /// Play the headset's streams too (false: the camera only, for a real or another
    /// headset client that brings its own).
    pub headset: bool,
    /// Play the camera's streams too (false: the headset only, for a camera node of its
    /// own).
    pub camera: bool,
}

/// What the rig did.
#[derive(Debug, Clone, Default, Serialize)]
pub struct RigReport {
    /// Messages sent, by type.
    pub sent: Counts,
    /// Messages the simulated sensors or network dropped (never sent), by type.
    pub dropped: Counts,
    /// `Ack`s received for control messages.
    pub acks: u64,
    /// `Reject`s received, with their reasons.
    pub rejects: Vec<String>,
    /// Completed clock exchanges reported back to the server.
    pub clock_exchanges: u64,
    /// Headset WebSocket connections made (more than one: it reconnected).
    pub connections: u64,
    /// Headset messages not sent because the WebSocket was down, by type (controls are
    /// kept and sent again instead).
    pub lost_offline: Counts,
    /// Controls never answered (neither acknowledged nor rejected) by the end.
    pub unanswered: u64,
    /// Wall time taken, seconds.
    pub wall_s: f64,
}

/// Why the rig stopped.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// Zenoh failed.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// The server's zenoh subscriber did not appear.
    #[error("no server is subscribed to {0} (is `vrgps serve` running and connected?)")]
    NoSubscriber(String),
    /// The WebSocket failed.
    #[error("headset WebSocket: {0}")]
    WebSocket(String),
    /// Writing the truth failed.
    #[error("writing ground truth: {0}")]
    Io(#[from] std::io::Error),
}

/// The session-level truth written to `session.json`.
#[derive(Serialize)]
struct SessionTruth<'a> {
    format: &'static str,
    config: &'a SimConfig,
    object_id: &'a str,
    host_start_ns: i64,
    clock_offset_s: f64,
    clock_drift_ppm: f64,
    camera_from_headset: ([f64; 3], [f64; 3]),
    placed_q1_world: Option<[f64; 3]>,
    placed_q2_world: Option<[f64; 3]>,
    calibration_board: Option<BoardTruth>,
}

/// The board of a calibration session.
#[derive(Serialize)]
struct BoardTruth {
    squares: (u32, u32),
    square_m: f64,
    world_from_board: vrgps_geometry::IsoParts,
}

/// Which session to play.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SessionKind {
    /// Annotation takes of an articulated object.
    Annotate,
    /// A calibration session with a board.
    Calibrate,
}

/// Plays a session into a server and returns what was sent.
pub async fn run(
    config: SimConfig,
    kind: SessionKind,
    options: RigOptions,
) -> Result<RigReport, SimError> {
    let host_start_ns = host_now_ns();
    let session = match kind {
        SessionKind::Annotate => Session::new(config, host_start_ns),
        SessionKind::Calibrate => Session::calibration(config, host_start_ns),
    };
    run_session(session, options).await
}

/// Plays `session` (made just now: its host start is the clock's reading) into a server.
pub async fn run_session(mut session: Session, options: RigOptions) -> Result<RigReport, SimError> {
    let started = std::time::Instant::now();
    let host_start_ns = session.host_start_ns;
    let mut report = RigReport::default();

    let camera = if options.camera {
        let zenoh = vrgps_transport::open(&options.zenoh)
            .await
            .map_err(|e| SimError::Zenoh(e.to_string()))?;
        let key = |m| stream_key(&options.rig, Source::Camera, m);
        let frames = publisher(&zenoh, key(MessageType::RgbdFrame)).await?;
        let info = publisher(&zenoh, key(MessageType::CameraInfo)).await?;
        Some((zenoh, frames, info))
    } else {
        None
    };

    let mut headset = if options.headset {
        Some(HeadsetLink::connect(&options, session.headset_clock()).await?)
    } else {
        None
    };

    let mut truth = match &options.truth_dir {
        Some(dir) => {
            std::fs::create_dir_all(dir)?;
            let c = &session.config;
            let placed = session.script.placed();
            let calibration_board = match &session.script {
                crate::session::Script::Calibrate(c) => Some(BoardTruth {
                    squares: c.board.squares,
                    square_m: c.board.square_m,
                    world_from_board: vrgps_geometry::iso_to_parts(&c.board.world_from_board),
                }),
                crate::session::Script::Annotate(_) => None,
            };
            let header = SessionTruth {
                format: "vrgps-sim-truth/1",
                config: c,
                object_id: session.object_id(),
                host_start_ns,
                clock_offset_s: c.clock_offset_s,
                clock_drift_ppm: c.clock_drift_ppm,
                camera_from_headset: c.camera_from_headset,
                placed_q1_world: placed.map(|p| p[0].coords.into()),
                placed_q2_world: placed.map(|p| p[1].coords.into()),
                calibration_board,
            };
            std::fs::write(
                dir.join("session.json"),
                serde_json::to_vec_pretty(&header).map_err(std::io::Error::other)?,
            )?;
            Some(std::io::BufWriter::new(std::fs::File::create(dir.join("frames.jsonl"))?))
        }
        None => None,
    };

    // Session time 0 is `host_start_ns` on the host clock, for the frames' stamps and for the
    // clock exchanges alike; connecting took some of it already.
    let since_start = Duration::from_nanos((host_now_ns() - host_start_ns).max(0) as u64);
    let t0 = tokio::time::Instant::now() - since_start;
    let mut next_info_ns = 0i64;
    let mut next_ping_ns = 0i64;
    let mut ping_seq = 0u32;
    let elapsed_s = |t0: tokio::time::Instant| t0.elapsed().as_secs_f64();
    if let Some(h) = headset.as_mut() {
        h.t0 = t0;
        h.start_reading();
    }
    loop {
        let Some(event) = session.next() else { break };
        if options.real_time {
            tokio::time::sleep_until(t0 + Duration::from_nanos(event.deliver_ns.max(0) as u64))
                .await;
            // Clock sync every 0.5 s, as the headset app does, on the real host clock.
            if let Some(h) = headset.as_mut()
                && event.deliver_ns >= next_ping_ns
            {
                next_ping_ns += 500_000_000;
                ping_seq += 1;
                let ping = Message::ClockPing(ClockPing {
                    seq: ping_seq,
                    t1_headset_ns: session.headset_ns(elapsed_s(t0)),
                });
                h.send(&ping, &mut report).await;
            }
        }
        if let Some((_, _, info)) = &camera
            && event.deliver_ns >= next_info_ns
        {
            next_info_ns += 5_000_000_000;
            let camera_info = Message::CameraInfo(vrgps_protocol::CameraInfo {
                host_ns: host_now_ns(),
                ..session.camera_info()
            });
            put(info, &camera_info, &mut report).await?;
        }
        match (event.target, headset.as_mut(), &camera) {
            (Target::Headset, Some(h), _) => h.send(&event.message, &mut report).await,
            (Target::Camera, _, Some((_, frames, _))) => {
                put(frames, &event.message, &mut report).await?
            }
            _ => {}
        }
        if let (Some(out), Some(t)) = (truth.as_mut(), &event.truth) {
            serde_json::to_writer(&mut *out, t).map_err(std::io::Error::other)?;
            std::io::Write::write_all(out, b"\n")?;
        }
        // Take what the server said so far without waiting.
        if let Some(h) = headset.as_mut() {
            h.take_replies(&mut report).await;
        }
    }
    if let Some(out) = truth.as_mut() {
        for t in &session.dropped_truth {
            serde_json::to_writer(&mut *out, t).map_err(std::io::Error::other)?;
            std::io::Write::write_all(out, b"\n")?;
        }
        std::io::Write::flush(out)?;
    }
    // Wait for the answers to every control message, then close.
    if let Some(h) = headset.as_mut() {
        h.finish(tokio::time::Instant::now() + Duration::from_secs(10), &mut report).await;
        report.connections = h.connections;
        report.unanswered = h.pending.len() as u64;
    }
    if let Some((zenoh, frames, info)) = camera {
        drop(frames);
        drop(info);
        let _ = zenoh.close().await;
    }
    report.dropped = session.dropped.clone();
    report.wall_s = started.elapsed().as_secs_f64();
    Ok(report)
}

async fn publisher(
    session: &zenoh::Session,
    key: String,
) -> Result<zenoh::pubsub::Publisher<'static>, SimError> {
    vrgps_transport::matched_publisher(session, key, Duration::from_secs(15)).await.map_err(|e| {
        match e {
            vrgps_transport::TransportError::NoSubscriber { key } => SimError::NoSubscriber(key),
            other => SimError::Zenoh(other.to_string()),
        }
    })
}

fn count(report: &mut RigReport, message: &Message) {
    *report.sent.entry(message.message_type().name()).or_default() += 1;
}

async fn put(
    publisher: &zenoh::pubsub::Publisher<'static>,
    message: &Message,
    report: &mut RigReport,
) -> Result<(), SimError> {
    let frame = encode(message).map_err(|e| SimError::Zenoh(e.to_string()))?;
    publisher.put(Bytes::from(frame)).await.map_err(|e| SimError::Zenoh(e.to_string()))?;
    count(report, message);
    Ok(())
}

type WsSink = futures_util::stream::SplitSink<
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>,
    tungstenite::Message,
>;

type WsStream = futures_util::stream::SplitStream<
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>,
>;

/// Request ids of the controls a new connection carries again (object and view): far
/// above the session's own.
const REPLAY_IDS: u32 = 1 << 30;

/// How often a dropped headset WebSocket is tried again.
const RECONNECT_EVERY: Duration = Duration::from_millis(250);

/// The headset's WebSocket as the headset app keeps it (`unity-client`'s `HeadsetClient`
/// and `Session`): when it drops (a restarted server, a cut link) it is made again every
/// [`RECONNECT_EVERY`], and each new connection carries the session's context first (the
/// `Hello`, the object, the view, the two placed points), then every control not yet
/// answered. While it is down, streams are lost (counted in `lost_offline`) and controls
/// are kept.
struct HeadsetLink {
    url: String,
    token: String,
    clock: crate::session::HeadsetClock,
    /// Session time 0, for the pongs' T4.
    t0: tokio::time::Instant,
    sink: Option<WsSink>,
    /// The stream of a connection made, until its reader starts.
    stream: Option<WsStream>,
    replies: Option<tokio::sync::mpsc::Receiver<Reply>>,
    retry_at: tokio::time::Instant,
    connections: u64,
    hello: Option<Message>,
    object: Option<vrgps_protocol::ControlCommand>,
    view: Option<vrgps_protocol::ControlCommand>,
    points: std::collections::BTreeMap<u8, Message>,
    /// Controls sent and not yet answered, by request id.
    pending: std::collections::BTreeMap<u32, Message>,
    replayed: u32,
}

impl HeadsetLink {
    /// The first connection: failing it is an error (no server to play into).
    async fn connect(
        options: &RigOptions,
        clock: crate::session::HeadsetClock,
    ) -> Result<HeadsetLink, SimError> {
        let mut link = HeadsetLink {
            url: format!("ws://{}/v1/rigs/{}/headset", options.server, options.rig),
            token: options.token.clone(),
            clock,
            t0: tokio::time::Instant::now(),
            sink: None,
            stream: None,
            replies: None,
            retry_at: tokio::time::Instant::now(),
            connections: 0,
            hello: None,
            object: None,
            view: None,
            points: Default::default(),
            pending: Default::default(),
            replayed: 0,
        };
        let (sink, stream) = link.open().await?;
        link.sink = Some(sink);
        link.stream = Some(stream);
        Ok(link)
    }

    async fn open(&mut self) -> Result<(WsSink, WsStream), SimError> {
        let mut request = self
            .url
            .as_str()
            .into_client_request()
            .map_err(|e| SimError::WebSocket(e.to_string()))?;
        let bearer = format!("Bearer {}", self.token)
            .parse()
            .map_err(|_| SimError::WebSocket("token is not a valid header".into()))?;
        request.headers_mut().insert("Authorization", bearer);
        let (ws, _) =
            tokio::time::timeout(Duration::from_secs(2), tokio_tungstenite::connect_async(request))
                .await
                .map_err(|_| SimError::WebSocket("connecting timed out".into()))?
                .map_err(|e| SimError::WebSocket(e.to_string()))?;
        self.connections += 1;
        Ok(ws.split())
    }

    /// Starts reading the connection's replies: as the headset app's receive loop does, a
    /// pong gets its T4 the moment it is read, not when the sender next looks.
    fn start_reading(&mut self) {
        if let Some(stream) = self.stream.take() {
            self.replies = Some(read_replies(stream, self.clock, self.t0));
        }
    }

    fn drop_connection(&mut self) {
        if self.sink.take().is_some() {
            tracing::warn!(url = self.url, "headset WebSocket lost; reconnecting");
        }
        self.replies = None;
        self.stream = None;
        self.retry_at = tokio::time::Instant::now() + RECONNECT_EVERY;
    }

    /// Remembers what a new connection must carry again.
    fn note(&mut self, message: &Message) {
        match message {
            Message::Hello(_) => self.hello = Some(message.clone()),
            Message::SessionControl(c) => {
                match &c.command {
                    command @ vrgps_protocol::ControlCommand::SelectObject { .. } => {
                        self.object = Some(command.clone())
                    }
                    command @ vrgps_protocol::ControlCommand::SetView { .. } => {
                        self.view = Some(command.clone())
                    }
                    _ => {}
                }
                self.pending.insert(c.request_id, message.clone());
            }
            Message::VirtualPoint(v) => {
                if v.action == vrgps_protocol::PointAction::Removed {
                    self.points.remove(&(v.point as u8));
                } else {
                    self.points.insert(v.point as u8, message.clone());
                }
            }
            _ => {}
        }
    }

    /// Tries to connect again when it is time; on success sends the context and the
    /// unanswered controls.
    async fn reconnect(&mut self, report: &mut RigReport) {
        if self.sink.is_some() || tokio::time::Instant::now() < self.retry_at {
            return;
        }
        let Ok((sink, stream)) = self.open().await else {
            self.retry_at = tokio::time::Instant::now() + RECONNECT_EVERY;
            return;
        };
        tracing::info!(url = self.url, connection = self.connections, "headset WebSocket back");
        self.sink = Some(sink);
        self.stream = Some(stream);
        self.start_reading();
        let now_ns = self.clock.at(self.t0.elapsed().as_secs_f64());
        let mut replay: Vec<Message> = self.hello.iter().cloned().collect();
        // The object and the view, unless a control waiting for its answer carries them.
        for command in [self.object.clone(), self.view.clone()].into_iter().flatten() {
            let kind = std::mem::discriminant(&command);
            let carried = self.pending.values().any(|m| {
                matches!(m, Message::SessionControl(c) if std::mem::discriminant(&c.command) == kind)
            });
            if !carried {
                self.replayed += 1;
                let control = Message::SessionControl(vrgps_protocol::SessionControl {
                    headset_ns: now_ns,
                    request_id: REPLAY_IDS + self.replayed,
                    command,
                });
                self.pending.insert(REPLAY_IDS + self.replayed, control.clone());
                replay.push(control);
            }
        }
        replay.extend(self.points.values().cloned());
        replay.extend(
            self.pending.values().filter(|m| !replay.contains(m)).cloned().collect::<Vec<_>>(),
        );
        for m in &replay {
            if !self.write(m, report).await {
                return;
            }
        }
    }

    /// Writes one frame on the connection; false (and the connection dropped) if it failed.
    async fn write(&mut self, message: &Message, report: &mut RigReport) -> bool {
        let Some(sink) = self.sink.as_mut() else { return false };
        let Ok(frame) = encode(message) else { return false };
        match sink.send(tungstenite::Message::Binary(frame.into())).await {
            Ok(()) => {
                count(report, message);
                true
            }
            Err(_) => {
                self.drop_connection();
                false
            }
        }
    }

    /// Sends a headset message, reconnecting first if the link is down and it is time.
    async fn send(&mut self, message: &Message, report: &mut RigReport) {
        self.note(message);
        if self.sink.is_none() {
            self.reconnect(report).await;
            if let Message::SessionControl(_) = message {
                // Sent by the replay, or kept for the next one.
                return;
            }
        }
        if !self.write(message, report).await {
            if let Message::SessionControl(_) = message {
                return;
            }
            *report.lost_offline.entry(message.message_type().name()).or_default() += 1;
        }
    }

    /// Handles what the server said so far, without waiting.
    async fn take_replies(&mut self, report: &mut RigReport) {
        loop {
            let Some(replies) = self.replies.as_mut() else { return };
            match replies.try_recv() {
                Ok(reply) => self.handle(reply, report).await,
                Err(tokio::sync::mpsc::error::TryRecvError::Empty) => return,
                Err(tokio::sync::mpsc::error::TryRecvError::Disconnected) => {
                    self.drop_connection();
                    return;
                }
            }
        }
    }

    async fn handle(&mut self, reply: Reply, report: &mut RigReport) {
        match reply {
            Reply::Pong(completed) => {
                if self.write(&Message::ClockPong(completed), report).await {
                    report.clock_exchanges += 1;
                }
            }
            Reply::Other(message) => match *message {
                Message::Ack(a) => {
                    report.acks += 1;
                    self.pending.remove(&a.request_id);
                }
                Message::Reject(r) => {
                    tracing::warn!(
                        code = r.code.name(),
                        "server rejected a headset message: {}",
                        r.reason
                    );
                    if r.request_id != 0 {
                        self.pending.remove(&r.request_id);
                    }
                    report.rejects.push(r.reason);
                }
                _ => {}
            },
        }
    }

    /// Waits until every control is answered (reconnecting as needed) or `deadline`, then
    /// closes the connection.
    async fn finish(&mut self, deadline: tokio::time::Instant, report: &mut RigReport) {
        while !self.pending.is_empty() && tokio::time::Instant::now() < deadline {
            if self.sink.is_none() {
                self.reconnect(report).await;
                tokio::time::sleep(Duration::from_millis(20)).await;
                continue;
            }
            let Some(replies) = self.replies.as_mut() else { break };
            match tokio::time::timeout_at(deadline, replies.recv()).await {
                Ok(Some(reply)) => self.handle(reply, report).await,
                Ok(None) => self.drop_connection(),
                Err(_) => break,
            }
        }
        if let Some(sink) = self.sink.as_mut() {
            let _ = sink.send(tungstenite::Message::Close(None)).await;
        }
    }
}

/// A message from the server, a pong already completed with its T4.
enum Reply {
    Pong(ClockPong),
    Other(Box<Message>),
}

/// Reads the server's frames until the socket closes, completing each pong on arrival.
fn read_replies(
    mut rx: WsStream,
    clock: crate::session::HeadsetClock,
    t0: tokio::time::Instant,
) -> tokio::sync::mpsc::Receiver<Reply> {
    let (tx, replies) = tokio::sync::mpsc::channel(1024);
    tokio::spawn(async move {
        while let Some(Ok(frame)) = rx.next().await {
            let tungstenite::Message::Binary(bytes) = frame else { continue };
            let reply = match decode(bytes) {
                Ok(Message::ClockPong(pong)) => Reply::Pong(ClockPong {
                    t4_headset_ns: clock.at(t0.elapsed().as_secs_f64()),
                    ..pong
                }),
                Ok(other) => Reply::Other(Box::new(other)),
                Err(e) => {
                    tracing::warn!("undecodable frame from the server: {e}");
                    continue;
                }
            };
            if tx.send(reply).await.is_err() {
                break;
            }
        }
    });
    replies
}
