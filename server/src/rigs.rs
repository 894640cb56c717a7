//! Per-rig state: which streams are live, when each was last heard from, what was counted.
//!
//! Plain synchronous state behind one mutex; the server's watchdog calls [`RigRegistry::tick`]
//! to turn silence into "gone" transitions, which it logs.

use std::collections::BTreeMap;
use std::sync::Mutex;

use serde::Serialize;
use vrgps_protocol::{CameraInfo, Message};
use vrgps_transport::Source;

use crate::config::Config;
use crate::metrics::{Metrics, RigLabels, RigSourceLabels};

/// One stream of a rig (headset or camera).
#[derive(Debug, Clone, Default, Serialize)]
pub struct StreamState {
    /// Heard from within its timeout.
    pub live: bool,
    /// Host clock, nanoseconds, of the last accepted message.
    pub last_seen_host_ns: Option<i64>,
    /// Times the stream went from live to gone.
    pub gone_count: u64,
}

/// What the headset said in its last `Hello`.
#[derive(Debug, Clone, Serialize)]
pub struct HeadsetInfo {
    /// Device id.
    pub device_id: String,
    /// App version.
    pub app_version: String,
    /// Tracking origin, as in the protocol.
    pub tracking_origin: vrgps_protocol::TrackingOrigin,
    /// Interacting hand.
    pub interacting_hand: vrgps_protocol::Handedness,
}

/// One rig's state as `/api/v1/rigs` shows it.
#[derive(Debug, Clone, Default, Serialize)]
pub struct RigState {
    /// Rig id.
    pub id: String,
    /// The headset stream.
    pub headset: StreamState,
    /// The camera stream.
    pub camera: StreamState,
    /// Open headset WebSockets.
    pub websocket_connections: u32,
    /// From the last `Hello`.
    pub headset_info: Option<HeadsetInfo>,
    /// The camera node's last `CameraInfo`.
    pub camera_info: Option<CameraInfo>,
    /// Frame counting of the camera stream.
    pub camera_frames: FrameCount,
    /// Accepted messages by type name.
    pub received: BTreeMap<&'static str, u64>,
    /// Rejected messages.
    pub rejected: u64,
}

/// Frame numbers of the camera stream, for drop counting.
#[derive(Debug, Clone, Default, Serialize)]
pub struct FrameCount {
    /// `RgbdFrame`s accepted.
    pub frames: u64,
    /// Colour frame number of the last one.
    pub last_colour_frame_number: Option<u64>,
    /// Frames missing between consecutive frame numbers (the camera's or the network's
    /// drops), summed.
    pub dropped: u64,
    /// Frames whose number did not increase (a camera restart or reordering).
    pub restarts: u64,
}

impl FrameCount {
    fn add(&mut self, colour_frame_number: u64) {
        self.frames += 1;
        match self.last_colour_frame_number {
            Some(last) if colour_frame_number > last => {
                self.dropped += colour_frame_number - last - 1
            }
            Some(_) => self.restarts += 1,
            None => {}
        }
        self.last_colour_frame_number = Some(colour_frame_number);
    }
}

/// A stream that changed between live and gone.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Transition {
    /// Rig id.
    pub rig: String,
    /// Which stream.
    pub source: Source,
    /// Now live (true) or gone (false).
    pub live: bool,
}

/// All configured rigs.
pub struct RigRegistry {
    rigs: Mutex<BTreeMap<String, RigState>>,
    headset_timeout_ns: i64,
    camera_timeout_ns: i64,
}

impl RigRegistry {
    /// A registry with every rig of the config, none heard from yet.
    pub fn new(config: &Config) -> Self {
        let rigs = config
            .rigs
            .keys()
            .map(|id| (id.clone(), RigState { id: id.clone(), ..RigState::default() }))
            .collect();
        RigRegistry {
            rigs: Mutex::new(rigs),
            headset_timeout_ns: ms_to_ns(config.ingest.headset_timeout_ms),
            camera_timeout_ns: ms_to_ns(config.ingest.camera_timeout_ms),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, BTreeMap<String, RigState>> {
        // A panic while holding the lock leaves counters, which stay usable.
        self.rigs.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
    }

    /// Whether `rig` is configured.
    pub fn contains(&self, rig: &str) -> bool {
        self.lock().contains_key(rig)
    }

    /// Records an accepted message; returns a transition if the stream came back.
    pub fn accepted(
        &self,
        rig: &str,
        source: Source,
        message: &Message,
        now_host_ns: i64,
    ) -> Option<Transition> {
        let mut rigs = self.lock();
        let state = rigs.get_mut(rig)?;
        *state.received.entry(message.message_type().name()).or_default() += 1;
        match message {
            Message::Hello(h) => {
                state.headset_info = Some(HeadsetInfo {
                    device_id: h.device_id.clone(),
                    app_version: h.app_version.clone(),
                    tracking_origin: h.tracking_origin,
                    interacting_hand: h.interacting_hand,
                });
            }
            Message::CameraInfo(info) => state.camera_info = Some(info.clone()),
            Message::RgbdFrame(frame) => state.camera_frames.add(frame.colour_frame_number),
            _ => {}
        }
        let stream = match source {
            Source::Headset => &mut state.headset,
            Source::Camera => &mut state.camera,
            Source::Server => return None,
        };
        stream.last_seen_host_ns = Some(now_host_ns);
        let came_back = !stream.live;
        stream.live = true;
        came_back.then(|| Transition { rig: rig.to_owned(), source, live: true })
    }

    /// Records a rejected message.
    pub fn rejected(&self, rig: &str) {
        if let Some(state) = self.lock().get_mut(rig) {
            state.rejected += 1;
        }
    }

    /// Adds `delta` (±1) to the rig's open WebSockets.
    pub fn websocket(&self, rig: &str, delta: i32, metrics: &Metrics) {
        if let Some(state) = self.lock().get_mut(rig) {
            state.websocket_connections = state.websocket_connections.saturating_add_signed(delta);
            metrics
                .websocket_connections
                .get_or_create(&RigLabels { rig: rig.to_owned() })
                .set(i64::from(state.websocket_connections));
        }
    }

    /// Marks streams silent past their timeout as gone, updates the per-rig gauges and
    /// returns the streams that went.
    pub fn tick(&self, now_host_ns: i64, metrics: &Metrics) -> Vec<Transition> {
        let mut gone = Vec::new();
        for (id, state) in self.lock().iter_mut() {
            for (source, stream, timeout) in [
                (Source::Headset, &mut state.headset, self.headset_timeout_ns),
                (Source::Camera, &mut state.camera, self.camera_timeout_ns),
            ] {
                let age_ns = stream.last_seen_host_ns.map(|t| now_host_ns.saturating_sub(t));
                if stream.live && age_ns.is_none_or(|age| age > timeout) {
                    stream.live = false;
                    stream.gone_count += 1;
                    gone.push(Transition { rig: id.clone(), source, live: false });
                }
                let labels =
                    RigSourceLabels { rig: id.clone(), source: source.segment().to_owned() };
                metrics.connected.get_or_create(&labels).set(i64::from(stream.live));
                if let Some(age) = age_ns {
                    metrics.last_seen_age.get_or_create(&labels).set(age as f64 * 1e-9);
                }
            }
        }
        gone
    }

    /// A snapshot of every rig.
    pub fn snapshot(&self) -> Vec<RigState> {
        self.lock().values().cloned().collect()
    }
}

/// Milliseconds of the config as nanoseconds, saturating.
pub(crate) fn ms_to_ns(ms: u64) -> i64 {
    i64::try_from(ms).unwrap_or(i64::MAX / 1_000_000).saturating_mul(1_000_000)
}

#[cfg(test)]
mod tests {
    use super::*;

    use vrgps_protocol::samples;

    fn frame(number: u64) -> Message {
        Message::RgbdFrame(samples::rgbd_frame(4, 2, number))
    }

    #[test]
    fn silence_past_the_timeout_is_gone_and_a_message_brings_it_back() {
        let config = crate::Config::defaults().expect("defaults");
        let registry = RigRegistry::new(&config);
        let metrics = Metrics::new();
        let t0 = 1_000_000_000_000;
        let back = registry.accepted("rig-1", Source::Camera, &frame(1), t0);
        assert_eq!(
            back,
            Some(Transition { rig: "rig-1".into(), source: Source::Camera, live: true })
        );
        assert!(registry.tick(t0 + 1_000_000_000, &metrics).is_empty(), "1 s is within 2 s");
        let gone = registry.tick(t0 + 2_500_000_000, &metrics);
        assert_eq!(
            gone,
            vec![Transition { rig: "rig-1".into(), source: Source::Camera, live: false }]
        );
        assert!(registry.tick(t0 + 3_000_000_000, &metrics).is_empty(), "reported once");
        let back = registry.accepted("rig-1", Source::Camera, &frame(2), t0 + 4_000_000_000);
        assert!(back.is_some_and(|t| t.live));
        let snap = registry.snapshot();
        assert_eq!(snap[0].camera.gone_count, 1);
        assert_eq!(snap[0].received.get("rgbd_frame"), Some(&2));
        assert!(registry.accepted("nope", Source::Camera, &frame(3), t0).is_none());
    }

    #[test]
    fn gaps_in_frame_numbers_are_drops_and_a_decrease_is_a_restart() {
        let config = crate::Config::defaults().expect("defaults");
        let registry = RigRegistry::new(&config);
        for n in [10, 11, 14, 15, 3, 4] {
            registry.accepted("rig-1", Source::Camera, &frame(n), 0);
        }
        let info = Message::CameraInfo(samples::camera_info(4, 2));
        registry.accepted("rig-1", Source::Camera, &info, 0);
        let snap = registry.snapshot();
        let count = &snap[0].camera_frames;
        assert_eq!((count.frames, count.dropped, count.restarts), (6, 2, 1));
        assert_eq!(count.last_colour_frame_number, Some(4));
        assert_eq!(snap[0].camera_info.as_ref().map(|c| c.fps), Some(30));
    }
}
