//! The zenoh edge: subscribers for every rig's headset and camera streams, the clock-sync
//! queryable, rejections published back to the sender's rig, and the headset outbox (acks,
//! recording state, storage failures) published on each rig's `server/<message>` keys.

use std::sync::Arc;

use bytes::Bytes;
use tokio::sync::mpsc;
use tokio::sync::mpsc::error::TrySendError;
use tokio_util::sync::CancellationToken;
use vrgps_protocol::{ClockPong, Message, MessageType, encode};
use vrgps_transport::{Source, StreamKey, clock_wildcard, stream_key, validate_rig_id};
use zenoh::bytes::ZBytes;
use zenoh::handlers::FifoChannel;

use crate::ServerError;
use crate::ingest::{Ingest, Ingested, Origin, Rejection, host_now_ns};
use crate::metrics::Transport;

/// Receives one wildcard's samples until cancelled. Each sample goes through intake in
/// zenoh's receive callback, with no hop through another queue; accepted messages go into
/// the pipeline. When the pipeline is full the callback waits, which pushes back on the
/// zenoh session and, with congestion control "block", on publishers.
pub(crate) async fn run_subscriber(
    session: zenoh::Session,
    key: &'static str,
    ingest: Arc<Ingest>,
    pipeline: mpsc::Sender<Ingested>,
    cancel: CancellationToken,
) -> Result<(), ServerError> {
    let runtime = tokio::runtime::Handle::current();
    let replies = session.clone();
    // At most this many rejection replies in flight: a flood of bad frames gets its
    // rejections counted and logged, but cannot pile up unbounded reply tasks.
    let in_flight = Arc::new(tokio::sync::Semaphore::new(MAX_REPLIES_IN_FLIGHT));
    let subscriber = session
        .declare_subscriber(key)
        .callback(move |sample| {
            let now = host_now_ns();
            let frame = frame_bytes(sample.payload());
            let stream = match StreamKey::parse(sample.key_expr().as_str()) {
                Ok(k) => k,
                Err(e) => {
                    ingest.reject_unroutable(Transport::Zenoh, frame.len(), &e.to_string());
                    return;
                }
            };
            let origin = Origin {
                rig: stream.rig.as_str().into(),
                source: stream.source,
                transport: Transport::Zenoh,
                key_kind: Some(stream.kind),
            };
            match ingest.accept(&origin, frame, now) {
                Ok(ingested) => deliver(&pipeline, ingested),
                Err(rejection) => {
                    let Ok(permit) = in_flight.clone().try_acquire_owned() else { return };
                    let session = replies.clone();
                    runtime.spawn(async move {
                        reply_rejection(&session, &stream.rig, &rejection).await;
                        drop(permit);
                    });
                }
            }
        })
        .await
        .map_err(|e| ServerError::Zenoh(format!("subscribe {key}: {e}")))?;
    cancel.cancelled().await;
    if let Err(e) = subscriber.undeclare().await {
        tracing::debug!("undeclaring {key}: {e}");
    }
    Ok(())
}

/// Rejection replies that may be in flight at once (see [`run_subscriber`]).
const MAX_REPLIES_IN_FLIGHT: usize = 64;

/// Hands a message to the pipeline from a zenoh callback, waiting while the pipeline is full.
fn deliver(pipeline: &mpsc::Sender<Ingested>, item: Ingested) {
    match pipeline.try_send(item) {
        Ok(()) => {}
        // Blocking this zenoh thread is the backpressure, as zenoh's own FIFO handler does.
        Err(TrySendError::Full(item)) => {
            let _ = futures_executor::block_on(pipeline.send(item));
        }
        // The pipeline is gone only during shutdown.
        Err(TrySendError::Closed(_)) => {}
    }
}

/// A zenoh payload as one contiguous [`Bytes`]: shared without a copy when zenoh holds it in
/// one slice, copied once when it arrived in fragments (large frames do: a 2 MB RGB-D frame
/// comes in about 40 slices on TCP).
fn frame_bytes(payload: &ZBytes) -> Bytes {
    let mut slices = payload.slices();
    match (slices.next(), slices.next()) {
        (Some(_), None) => Bytes::from_owner(SingleSlice(payload.clone())),
        _ => Bytes::from(payload.to_bytes().into_owned()),
    }
}

/// Keeps a one-slice zenoh payload alive behind a [`Bytes`].
struct SingleSlice(ZBytes);

impl AsRef<[u8]> for SingleSlice {
    fn as_ref(&self) -> &[u8] {
        self.0.slices().next().unwrap_or_default()
    }
}

/// Publishes a rejection on `vrgps/rig/<rig>/server/reject`, so the sender can read why.
async fn reply_rejection(session: &zenoh::Session, rig: &str, rejection: &Rejection) {
    let Ok(frame) = encode(&rejection.to_message()) else { return };
    let key = stream_key(rig, Source::Server, MessageType::Reject);
    if let Err(e) = session.put(key, frame).await {
        tracing::debug!("could not publish a rejection: {e}");
    }
}

/// Publishes every outbox message on `vrgps/rig/<rig>/server/<message>` until cancelled, so
/// a zenoh-only headset client gets its acks and the recording state as a WebSocket one
/// does. A publisher that falls more than the outbox's capacity behind skips (and logs)
/// the oldest; the next state change or retry answers again.
pub(crate) async fn run_outbox_publisher(
    session: zenoh::Session,
    mut outbox: tokio::sync::broadcast::Receiver<(String, Message)>,
    cancel: CancellationToken,
) -> Result<(), ServerError> {
    use tokio::sync::broadcast::error::RecvError;
    loop {
        let (rig, message) = tokio::select! {
            () = cancel.cancelled() => return Ok(()),
            next = outbox.recv() => match next {
                Ok(m) => m,
                Err(RecvError::Lagged(n)) => {
                    tracing::warn!("zenoh outbox publisher skipped {n} messages");
                    continue;
                }
                Err(RecvError::Closed) => return Ok(()),
            },
        };
        let Ok(frame) = encode(&message) else { continue };
        let key = stream_key(&rig, Source::Server, message.message_type());
        if let Err(e) = session.put(key, frame).await {
            tracing::debug!("could not publish a {}: {e}", message.message_type().name());
        }
    }
}

/// Answers clock pings: a query on `vrgps/rig/<rig>/clock` carrying a `ClockPing` frame gets
/// a `ClockPong` frame with T2 (query received) and T3 (reply sent) on the host clock.
pub(crate) async fn run_clock_queryable(
    session: zenoh::Session,
    queue: usize,
    ingest: Arc<Ingest>,
    cancel: CancellationToken,
) -> Result<(), ServerError> {
    let queryable = session
        .declare_queryable(clock_wildcard())
        .with(FifoChannel::new(queue))
        .await
        .map_err(|e| ServerError::Zenoh(format!("queryable {}: {e}", clock_wildcard())))?;
    loop {
        let query = tokio::select! {
            () = cancel.cancelled() => break,
            query = queryable.recv_async() => match query {
                Ok(q) => q,
                Err(_) => break,
            },
        };
        let t2_host_ns = host_now_ns();
        let rig = query
            .key_expr()
            .as_str()
            .strip_prefix("vrgps/rig/")
            .and_then(|rest| rest.strip_suffix("/clock"))
            .filter(|rig| validate_rig_id(rig).is_ok())
            .map(str::to_owned);
        let frame =
            query.payload().map(|p| Bytes::copy_from_slice(&p.to_bytes())).unwrap_or_default();
        let Some(rig) = rig else {
            ingest.reject_unroutable(
                Transport::Zenoh,
                frame.len(),
                "clock query on a key without a valid rig id",
            );
            continue;
        };
        let origin = Origin {
            rig: rig.as_str().into(),
            source: Source::Headset,
            transport: Transport::Zenoh,
            key_kind: Some(MessageType::ClockPing),
        };
        let result = match ingest.accept(&origin, frame, t2_host_ns) {
            Ok(Ingested { message: Message::ClockPing(ping), .. }) => {
                let pong = Message::ClockPong(answer_ping(&ping, t2_host_ns, host_now_ns()));
                match encode(&pong) {
                    Ok(f) => query.reply(query.key_expr().clone(), f).await,
                    Err(_) => continue,
                }
            }
            Ok(_) => continue, // intake checked the key's kind, so only pings get here
            Err(rejection) => match encode(&rejection.to_message()) {
                Ok(f) => query.reply_err(f).await,
                Err(_) => continue,
            },
        };
        if let Err(e) = result {
            tracing::debug!("could not answer a clock query: {e}");
        }
    }
    Ok(())
}

/// The server's half of an NTP exchange: T1 echoed, T2 and T3 from the host clock, T4 left
/// for the headset to fill in.
pub fn answer_ping(
    ping: &vrgps_protocol::ClockPing,
    t2_host_ns: i64,
    t3_host_ns: i64,
) -> ClockPong {
    ClockPong {
        seq: ping.seq,
        t1_headset_ns: ping.t1_headset_ns,
        t2_host_ns,
        t3_host_ns,
        t4_headset_ns: 0,
    }
}
