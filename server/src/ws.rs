//! The headset WebSocket (`/v1/rigs/<rig>/headset`): the Quest cannot run zenoh, so it sends
//! the same binary frames here. Each goes through intake, is answered where the protocol
//! says so (clock pings and rejections here; acks and recording state from the recorder), fed to the pipeline and republished on
//! the rig's zenoh keys for other subscribers.

use std::collections::HashMap;
use std::sync::Arc;

use axum::extract::ws::{CloseFrame, Message as WsMessage, WebSocket, WebSocketUpgrade};
use axum::extract::{Path, Query, State};
use axum::http::HeaderMap;
use axum::response::Response;
use bytes::Bytes;
use serde::Deserialize;
use vrgps_protocol::{Message, MessageType, RejectCode, encode};
use vrgps_transport::{Source, stream_key, validate_rig_id};
use zenoh::sample::Locality;

use crate::AppState;
use crate::http::ApiError;
use crate::ingest::{Origin, host_now_ns};
use crate::metrics::Transport;
use crate::zenoh_edge::answer_ping;

/// `?token=` for clients that cannot set headers.
#[derive(Debug, Deserialize)]
pub(crate) struct TokenQuery {
    token: Option<String>,
}

/// Checks the rig and its token, then upgrades.
pub(crate) async fn headset_socket(
    State(state): State<AppState>,
    Path(rig): Path<String>,
    Query(query): Query<TokenQuery>,
    headers: HeaderMap,
    peer: crate::http::Peer,
    upgrade: WebSocketUpgrade,
) -> Result<Response, ApiError> {
    let client = peer.0;
    state.review.check_not_blocked(client)?;
    let presented = crate::review::bearer(&headers).or(query.token);
    let Some(presented) = presented else {
        return Err(ApiError::unauthorized(
            "a rig token is required (Authorization: Bearer, or ?token=)",
        ));
    };
    // An unknown rig and a wrong token get the same answer, after the same work: rig ids
    // cannot be probed.
    let expected = validate_rig_id(&rig)
        .ok()
        .and_then(|()| state.config.rigs.get(&rig))
        .map(|r| r.token.as_bytes().to_vec());
    let matches = match &expected {
        Some(expected) => constant_time_eq(presented.as_bytes(), expected),
        None => {
            let _ = constant_time_eq(presented.as_bytes(), presented.as_bytes());
            false
        }
    };
    if !matches {
        state.review.failed_on(client, "websocket");
        return Err(ApiError::unauthorized("no such rig, or not its token"));
    }
    let max = state.config.http.max_ws_message_bytes;
    Ok(upgrade
        .max_message_size(max)
        .max_frame_size(max)
        .on_upgrade(move |socket| serve_socket(state, rig.into(), socket)))
}

/// Compares without an early exit, so the time taken does not reveal the matching prefix.
pub(crate) fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

async fn serve_socket(state: AppState, rig: Arc<str>, mut socket: WebSocket) {
    let ingest = state.ingest.clone();
    ingest.rigs().websocket(&rig, 1, ingest.metrics());
    tracing::info!(rig = %rig, "headset WebSocket connected");
    let origin = Origin {
        rig: rig.clone(),
        source: Source::Headset,
        transport: Transport::Websocket,
        key_kind: None,
    };
    let mut publishers: HashMap<MessageType, zenoh::pubsub::Publisher<'static>> = HashMap::new();
    let mut outbox = state.outbox.subscribe(&rig);
    let close_reason = loop {
        let incoming = tokio::select! {
            () = state.shutdown.cancelled() => break "server shutting down",
            m = socket.recv() => m,
            out = outbox.recv() => {
                match out {
                    Ok(message) => {
                        if send(&mut socket, &message).await.is_err() {
                            break "send failed";
                        }
                    }
                    Err(tokio::sync::broadcast::error::RecvError::Lagged(n)) => {
                        tracing::warn!(rig = %rig, "headset fell {n} server messages behind");
                    }
                    Err(tokio::sync::broadcast::error::RecvError::Closed) => {}
                }
                continue;
            }
        };
        let frame: Bytes = match incoming {
            Some(Ok(WsMessage::Binary(b))) => b,
            Some(Ok(WsMessage::Text(_))) => {
                let rejection = ingest.reject_at_edge(
                    &origin,
                    "text",
                    RejectCode::NotAllowed,
                    "text messages are not part of the protocol; send binary frames".into(),
                );
                if send(&mut socket, &rejection.to_message()).await.is_err() {
                    break "send failed";
                }
                continue;
            }
            Some(Ok(WsMessage::Ping(_) | WsMessage::Pong(_))) => continue,
            Some(Ok(WsMessage::Close(_))) => break "closed by headset",
            None => break "ended without a close frame",
            Some(Err(e)) => {
                tracing::info!(rig = %rig, "headset WebSocket error: {e}");
                break "transport error";
            }
        };
        let now = host_now_ns();
        let reply = match ingest.accept(&origin, frame.clone(), now) {
            Err(rejection) => Some(rejection.to_message()),
            Ok(ingested) => {
                let reply = match &ingested.message {
                    Message::ClockPing(ping) => {
                        Some(Message::ClockPong(answer_ping(ping, now, host_now_ns())))
                    }
                    _ => None,
                };
                let kind = ingested.message.message_type();
                if kind != MessageType::ClockPing {
                    republish(&state.zenoh, &mut publishers, &rig, kind, frame).await;
                }
                if state.pipeline.send(ingested).await.is_err() {
                    break "server shutting down";
                }
                reply
            }
        };
        if let Some(reply) = reply
            && send(&mut socket, &reply).await.is_err()
        {
            break "send failed";
        }
    };
    let _ = socket
        .send(WsMessage::Close(Some(CloseFrame { code: 1000, reason: close_reason.into() })))
        .await;
    ingest.rigs().websocket(&rig, -1, ingest.metrics());
    tracing::info!(rig = %rig, reason = close_reason, "headset WebSocket closed");
}

async fn send(socket: &mut WebSocket, message: &Message) -> Result<(), axum::Error> {
    match encode(message) {
        Ok(frame) => socket.send(WsMessage::Binary(frame.into())).await,
        Err(e) => {
            tracing::error!("could not encode a reply: {e}");
            Ok(())
        }
    }
}

/// Puts an accepted headset frame on the rig's zenoh key, for remote subscribers only: the
/// server's own subscriber must not count it a second time.
async fn republish(
    session: &zenoh::Session,
    publishers: &mut HashMap<MessageType, zenoh::pubsub::Publisher<'static>>,
    rig: &str,
    kind: MessageType,
    frame: Bytes,
) {
    let publisher = match publishers.entry(kind) {
        std::collections::hash_map::Entry::Occupied(e) => e.into_mut(),
        std::collections::hash_map::Entry::Vacant(slot) => {
            let key = stream_key(rig, Source::Headset, kind);
            match session.declare_publisher(key).allowed_destination(Locality::Remote).await {
                Ok(p) => slot.insert(p),
                Err(e) => {
                    tracing::warn!("cannot republish {} on zenoh: {e}", kind.name());
                    return;
                }
            }
        }
    };
    if let Err(e) = publisher.put(frame).await {
        tracing::debug!("republish of {} failed: {e}", kind.name());
    }
}

#[cfg(test)]
mod tests {
    use super::constant_time_eq;

    #[test]
    fn token_comparison() {
        assert!(constant_time_eq(b"abc", b"abc"));
        assert!(!constant_time_eq(b"abc", b"abd"));
        assert!(!constant_time_eq(b"abc", b"abcd"));
    }
}
