//! A simulated session as a stream of protocol messages in delivery order, with the sensor
//! and network realism of a real rig, and the ground truth of every camera frame.
//!
//! Times are session nanoseconds from 0 (`t`); the host clock is `host_start_ns + t`; the
//! headset clock is `offset + t · (1 + drift)`. Headset packets are delivered in send order
//! (one WebSocket), each after a random Wi-Fi latency; lost packets are not sent at all.
//! Camera frames arrive in order after a random USB/driver lag; dropped frames are skipped
//! (their frame numbers are not sent).

use std::collections::{BTreeMap, VecDeque};

use bytes::Bytes;
use serde::{Deserialize, Serialize};
use vrgps_geometry::unity::{position_to_unity, rotation_to_unity};
use vrgps_geometry::{Iso3, Point3, UnitQuat, Vec3};
use vrgps_protocol::{
    CameraInfo, ClockPong, ColourEncoding, ColourImage, DepthEncoding, DepthImage, Extrinsics,
    Hand, Handedness, Hands, HeadsetPose, Hello, Joint, Message, PartClass, PointAction, RgbdFrame,
    SessionControl, Status, TimeSource, TrackingOrigin, TrackingState, VirtualPoint, joint_flags,
};

use crate::annotator::{Annotator, TrueState};
use crate::calibration::CalibrationScript;
use crate::objects::{Articulated, surroundings};
use crate::render::{DepthNoise, Exposure, RenderedFrame, Renderer};
use crate::rng::Rng;
use crate::scene::{Material, Scene};
use crate::tracker::{HandTracker, ReportedHand, TrackerConfig};

/// Every knob of a simulated session, with defaults from the figures in `../shared/FACTS.md`.
/// `docs/sim-config.toml` lists every key with its default; `vrgps simulate --sim-config
/// FILE` reads such a file (keys left out keep their defaults).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimConfig {
    /// Seed of everything random: object, noise, timing.
    pub seed: u64,
    /// Part class of the object.
    pub part_class: PartClass,
    /// Number of takes (one view each, 9 s per take).
    pub takes: u32,
    /// Camera resolution.
    pub width: u32,
    /// Camera resolution.
    pub height: u32,
    /// Camera frame rate.
    pub fps: u32,
    /// Headset pose rate, Hz (72–90 on a Quest 3).
    pub pose_hz: f64,
    /// Hand-tracking rate, Hz (30, or 60 in fast-motion mode).
    pub hand_hz: f64,
    /// Hand-tracking error, metres RMS (about 1 cm).
    pub hand_noise_m: f64,
    /// Hand-tracking delay, seconds (about 40 ms).
    pub hand_delay_s: f64,
    /// SLAM jitter of the head pose, metres RMS.
    pub slam_jitter_m: f64,
    /// SLAM jitter of the head pose's rotation, radians RMS per axis.
    pub slam_jitter_rad: f64,
    /// Placement error of q1 and q2, metres RMS.
    pub placement_error_m: f64,
    /// Amplitude of the annotator's natural head turning (yaw; pitch 0.6 of it), degrees:
    /// at the default the head turns at up to about 25°/s, an ordinary glance.
    pub head_sway_deg: f64,
    /// Headset clock minus host clock at the session start, seconds.
    pub clock_offset_s: f64,
    /// Headset clock rate error, parts per million.
    pub clock_drift_ppm: f64,
    /// Wi-Fi latency range, seconds.
    pub wifi_latency_s: (f64, f64),
    /// Probability that a headset pose or hands packet is lost.
    pub wifi_loss: f64,
    /// Camera arrival lag range, seconds (15–50 ms).
    pub camera_lag_s: (f64, f64),
    /// Probability that a camera frame is dropped.
    pub camera_drop: f64,
    /// A tracking-origin jump: (session time s, translation m, yaw rad); none by default.
    pub origin_jump: Option<(f64, f64, f64)>,
    /// `camera_from_headset` of the bracket: translation (m) and rotation vector (rad).
    pub camera_from_headset: ([f64; 3], [f64; 3]),
    /// The hand that touches the object.
    pub interacting_hand: Handedness,
    /// How hard the world is: `hard` (a tracker's hand errors, the sensor's failures, the
    /// scene's clutter) or `kind` (the world before issue 24: one smooth shift of each hand,
    /// depth that fails only at grazing angles and edges).
    pub world: World,
    /// The hand tracker's error model in the hard world.
    pub tracker: TrackerConfig,
    /// The sensor's failures in the hard world.
    pub sensor: SensorConfig,
    /// Which parts of the hard world are on (all by default): to see what each breaks.
    pub hard: HardParts,
    /// JPEG quality of the colour images, as the camera node sends them (its default is
    /// 90); 0 sends rgb8.
    pub colour_jpeg_quality: u8,
}

/// The parts of the hard world, each on or off.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HardParts {
    /// The tracker's hand errors (`[tracker]`).
    pub hands: bool,
    /// The D435's failures (`[sensor]`) and the objects' dark, glossy, clear and metal
    /// surfaces.
    pub sensor: bool,
    /// A box touching the object, a second object of its class beside it, and the other
    /// hand crossing in front of it.
    pub scene: bool,
    /// The objects built from rounded plates, bars and arcs where the kind world has boxes
    /// (`Articulated::reshape`).
    pub shapes: bool,
}

impl Default for HardParts {
    fn default() -> Self {
        HardParts { hands: true, sensor: true, scene: true, shapes: true }
    }
}

impl SimConfig {
    /// Whether a part of the hard world is on.
    fn hard_on(&self, part: fn(&HardParts) -> bool) -> bool {
        self.world == World::Hard && part(&self.hard)
    }
}

/// The D435's failures and the colour camera's exposure in the hard world.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorConfig {
    /// Colour exposure time, seconds: motion blur is the image's motion over it.
    pub exposure_s: f64,
    /// RMS of auto-exposure's gain changes (relative, correlated over 1 s).
    pub gain_rms: f64,
    /// Probability that a depth-edge pixel with depth is a flying pixel.
    pub flying_probability: f64,
    /// RMS of the IR pattern's correlated depth error, as a multiple of the pixel noise.
    pub ir_pattern: f64,
}

impl Default for SensorConfig {
    fn default() -> Self {
        let hard = DepthNoise::hard();
        SensorConfig {
            exposure_s: 0.02,
            gain_rms: 0.1,
            flying_probability: hard.flying_probability,
            ir_pattern: hard.ir_pattern,
        }
    }
}

/// How hard the simulated world is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum World {
    /// A lab as it is.
    Hard,
    /// The simulator before issue 24.
    Kind,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            seed: 1,
            part_class: PartClass::Lid,
            takes: 2,
            width: 848,
            height: 480,
            fps: 30,
            pose_hz: 72.0,
            hand_hz: 30.0,
            hand_noise_m: 0.01,
            hand_delay_s: 0.04,
            slam_jitter_m: 0.002,
            slam_jitter_rad: 0.0009,
            placement_error_m: 0.005,
            head_sway_deg: 6.0,
            clock_offset_s: 12.5,
            clock_drift_ppm: 80.0,
            wifi_latency_s: (0.001, 0.04),
            wifi_loss: 0.002,
            camera_lag_s: (0.015, 0.05),
            camera_drop: 0.01,
            origin_jump: None,
            // The camera sits 6 cm above and 3 cm in front of the eyes, tilted 12° down.
            camera_from_headset: ([0.0, 0.06, -0.03], [-0.21, 0.0, 0.0]),
            interacting_hand: Handedness::Right,
            world: World::Hard,
            tracker: TrackerConfig::default(),
            sensor: SensorConfig::default(),
            hard: HardParts::default(),
            colour_jpeg_quality: 0,
        }
    }
}

impl SimConfig {
    /// `camera_from_headset` as a transform.
    pub fn camera_from_headset(&self) -> Iso3 {
        let (t, r) = self.camera_from_headset;
        Iso3::new(Vec3::from(t), Vec3::from(r))
    }
}

/// Where an event goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    /// The headset's WebSocket.
    Headset,
    /// The camera node's zenoh publisher.
    Camera,
}

/// Ground truth of one camera frame, camera frame of reference, metres.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FrameTruth {
    /// The frame number the camera gave it.
    pub frame_number: u64,
    /// Session time of mid-exposure, seconds.
    pub t_s: f64,
    /// Host clock of mid-exposure, nanoseconds.
    pub host_ns: i64,
    /// Whether the frame was dropped (never sent).
    pub dropped: bool,
    /// Whether a take was being recorded.
    pub recording: bool,
    /// Whether the interacting hand holds the part (p is on the contact point).
    pub contact: bool,
    /// Joint state (radians or metres).
    pub joint_q: f64,
    /// True q1, q2, p and contact point m (none in a calibration session).
    pub q1: Option<[f64; 3]>,
    /// See `q1`.
    pub q2: Option<[f64; 3]>,
    /// See `q1`.
    pub p: Option<[f64; 3]>,
    /// See `q1`.
    pub m: Option<[f64; 3]>,
    /// Calibration sessions: the board's inner corners, camera frame, row-major, and
    /// whether the headset is held still.
    pub board_corners: Option<Vec<[f64; 3]>>,
    /// See `board_corners`.
    pub still: Option<bool>,
    /// `world_from_camera` translation and rotation (x, y, z, w).
    pub world_from_camera: vrgps_geometry::IsoParts,
    /// Pixel labels as runs `[label, count, label, count, …]`, row-major (labels in
    /// `scene::Label`).
    pub label_runs: Vec<u32>,
}

/// One message to deliver.
#[derive(Debug, Clone)]
pub struct Event {
    /// Session time of delivery, nanoseconds.
    pub deliver_ns: i64,
    /// Where it goes.
    pub target: Target,
    /// The message.
    pub message: Message,
    /// Truth, for camera frames.
    pub truth: Option<FrameTruth>,
}

/// Counts per message type name.
pub type Counts = BTreeMap<&'static str, u64>;

/// What the simulated person does.
#[derive(Debug, Clone)]
pub enum Script {
    /// Annotates an articulated object.
    Annotate(Box<Annotator>),
    /// Holds the headset still at poses around a calibration board.
    Calibrate(CalibrationScript),
}

impl Script {
    /// The true state at `t_s`.
    pub fn state(&self, t_s: f64) -> TrueState {
        match self {
            Script::Annotate(a) => a.state(t_s),
            Script::Calibrate(c) => c.state(t_s),
        }
    }

    /// Length, seconds.
    pub fn duration_s(&self) -> f64 {
        match self {
            Script::Annotate(a) => a.duration_s(),
            Script::Calibrate(c) => c.duration_s(),
        }
    }

    /// The object being annotated, if any.
    pub fn object(&self) -> Option<&Articulated> {
        match self {
            Script::Annotate(a) => Some(&a.object),
            Script::Calibrate(_) => None,
        }
    }

    /// Where q1 and q2 were placed, world frame, if this is an annotation session.
    pub fn placed(&self) -> Option<[Point3; 2]> {
        match self {
            Script::Annotate(a) => Some(a.placed),
            Script::Calibrate(_) => None,
        }
    }
}

/// Frames rendered once and shared by sessions of one script (the same configuration): a
/// load test's rigs and its repeated takes play identical sessions, so each frame index is
/// rendered (and encoded) once and its bytes shared, and the simulator costs next to
/// nothing beside the server it loads.
#[derive(Clone, Default)]
pub struct FrameCache(std::sync::Arc<std::sync::Mutex<std::collections::HashMap<u64, Made>>>);

/// A frame's bytes as sent, and its labels for the truth.
type Made = std::sync::Arc<(ColourImage, Bytes, Vec<u8>)>;

impl FrameCache {
    fn get(&self, k: u64) -> Option<Made> {
        self.0.lock().ok()?.get(&k).cloned()
    }

    fn put(&self, k: u64, made: Made) {
        if let Ok(mut c) = self.0.lock() {
            c.insert(k, made);
        }
    }
}

/// The session: an iterator of [`Event`]s in delivery order.
pub struct Session {
    /// The configuration.
    pub config: SimConfig,
    /// What the simulated person does.
    pub script: Script,
    /// Host clock at session time 0, nanoseconds.
    pub host_start_ns: i64,
    headset: VecDeque<Event>,
    renderer: Renderer,
    surroundings: Scene,
    skin: Material,
    next_frame: u64,
    frame_count: u64,
    last_camera_deliver_ns: i64,
    camera_rng: Rng,
    /// Auto-exposure's gain changes (hard world).
    exposure_rng: Rng,
    gain_error: f64,
    pending_frame: Option<Event>,
    frame: RenderedFrame,
    cache: Option<FrameCache>,
    /// What was dropped or lost, by message type.
    pub dropped: Counts,
    /// Truth of dropped frames (they never become events).
    pub dropped_truth: Vec<FrameTruth>,
}

/// The simulated headset's clock: `offset + t · (1 + drift)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeadsetClock {
    /// Headset minus host at session time 0, seconds.
    pub offset_s: f64,
    /// Rate error, parts per million.
    pub drift_ppm: f64,
}

impl HeadsetClock {
    /// The headset clock at session time `t_s`, nanoseconds.
    pub fn at(&self, t_s: f64) -> i64 {
        ns(self.offset_s + t_s * (1.0 + self.drift_ppm * 1e-6))
    }
}

fn ns(s: f64) -> i64 {
    (s * 1e9).round() as i64
}

/// A tracker's hand as the protocol carries it, in the world the headset reports.
fn to_protocol(hand: &ReportedHand, reported_from_world: &Iso3) -> Hand {
    if !hand.tracked {
        return Hand::default();
    }
    let mut out = Hand {
        tracked: true,
        confidence: hand.confidence,
        pinch_strength: hand.pinch_strength,
        ..Hand::default()
    };
    for (joint, r) in out.joints.iter_mut().zip(&hand.joints) {
        let p = reported_from_world * r.position;
        *joint = Joint {
            position: position_to_unity(&p.coords),
            rotation: rotation_to_unity(&(reported_from_world.rotation * r.rotation)),
            radius_m: r.radius as f32,
            flags: r.flags,
        };
    }
    out
}

fn arr(p: &Point3) -> [f64; 3] {
    [p.x, p.y, p.z]
}

impl Session {
    /// An annotation session for `config`, with the host clock reading `host_start_ns` at
    /// its start.
    pub fn new(config: SimConfig, host_start_ns: i64) -> Session {
        let mut object = Articulated::generate(config.part_class, config.seed);
        let shapes = config.hard_on(|h| h.shapes);
        if shapes {
            object.reshape();
        }
        if config.hard_on(|h| h.sensor) {
            object.harden(config.seed);
        }
        let hard_scene = config.hard_on(|h| h.scene);
        let head_from_camera = config.camera_from_headset().inverse();
        let mut annotator = Annotator::new(
            object,
            config.interacting_hand,
            head_from_camera,
            config.takes,
            config.placement_error_m,
            config.seed,
        );
        annotator.head_sway_rad = config.head_sway_deg.to_radians();
        annotator.other_hand_crosses = hard_scene;
        let neighbours =
            if hard_scene { annotator.object.neighbours(config.seed, shapes) } else { Vec::new() };
        let mut session =
            Self::with_script(config, Script::Annotate(Box::new(annotator)), host_start_ns);
        session.surroundings.primitives.extend(neighbours);
        session
    }

    /// A calibration session: the board in view, the headset still at 20 poses.
    pub fn calibration(config: SimConfig, host_start_ns: i64) -> Session {
        let script = CalibrationScript::new(config.camera_from_headset().inverse(), config.seed);
        Self::with_script(config, Script::Calibrate(script), host_start_ns)
    }

    fn with_script(config: SimConfig, script: Script, host_start_ns: i64) -> Session {
        let mut renderer = Renderer::new(crate::d435_colour(config.width, config.height));
        if config.hard_on(|h| h.sensor) {
            renderer.noise = DepthNoise {
                flying_probability: config.sensor.flying_probability,
                ir_pattern: config.sensor.ir_pattern,
                ..DepthNoise::hard()
            };
        }
        let mut session = Session {
            renderer,
            exposure_rng: Rng::new(config.seed, 52),
            gain_error: 0.0,
            surroundings: surroundings(config.seed),
            skin: Material::plain([0.8, 0.6, 0.5]),
            frame_count: (script.duration_s() * f64::from(config.fps)) as u64,
            next_frame: 0,
            last_camera_deliver_ns: 0,
            camera_rng: Rng::new(config.seed, 51),
            pending_frame: None,
            frame: RenderedFrame::default(),
            cache: None,
            dropped: Counts::new(),
            dropped_truth: Vec::new(),
            headset: VecDeque::new(),
            script,
            host_start_ns,
            config,
        };
        session.headset = session.headset_events();
        session
    }

    /// The object's id as the annotator selects it.
    pub fn object_id(&self) -> &str {
        self.script.object().map_or("calibration-board", |o| o.object_id.as_str())
    }

    /// The camera description the camera node sends.
    pub fn camera_info(&self) -> CameraInfo {
        let intrinsics = self.renderer.camera().to_intrinsics();
        CameraInfo {
            host_ns: self.host_start_ns,
            serial: format!("SIM{:09}", self.config.seed % 1_000_000_000),
            model: "Intel RealSense D435 (simulated)".into(),
            firmware: "sim".into(),
            fps: self.config.fps as u16,
            colour: intrinsics.clone(),
            depth: intrinsics,
            depth_scale_m: 0.001,
            colour_from_depth: Extrinsics {
                rotation: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                translation_m: [0.0; 3],
            },
            time_source: TimeSource::SensorMidExposure,
        }
    }

    /// Headset clock at session time `t_s`, nanoseconds.
    pub fn headset_ns(&self, t_s: f64) -> i64 {
        self.headset_clock().at(t_s)
    }

    /// The headset clock, to read apart from the session.
    pub fn headset_clock(&self) -> HeadsetClock {
        HeadsetClock {
            offset_s: self.config.clock_offset_s,
            drift_ppm: self.config.clock_drift_ppm,
        }
    }

    /// Every message of the session as a server receives it, `(received_host_ns, message)`:
    /// the camera's `CameraInfo` first, then the clock exchanges every 0.5 s
    /// ([`Session::clock_exchanges`]), then everything the session sends, with the frames'
    /// truth. Consumes the session's events (the session itself stays usable for its
    /// script and counts).
    pub fn received_messages(&mut self) -> (Vec<(i64, Message)>, Vec<FrameTruth>) {
        let mut messages = vec![(self.host_start_ns, Message::CameraInfo(self.camera_info()))];
        messages.extend(self.clock_exchanges(0.5));
        let mut truths = Vec::new();
        let start = self.host_start_ns;
        for event in self.by_ref() {
            // Delivery times are session times; the host clock is offset from them.
            messages.push((start + event.deliver_ns, event.message));
            truths.extend(event.truth);
        }
        (messages, truths)
    }

    /// Completed clock exchanges every `period_s` over the session, as the headset sends
    /// them back, each with the host time the server receives it: one-way delays drawn from
    /// the Wi-Fi latency range, 0.1 ms between ping and pong. The pure counterpart of the
    /// exchange the rig runs in real time, for tests that feed a labeller directly.
    pub fn clock_exchanges(&self, period_s: f64) -> Vec<(i64, Message)> {
        let mut rng = Rng::new(self.config.seed, 77);
        let (lo, hi) = self.config.wifi_latency_s;
        let duration = self.script.duration_s();
        let mut out = Vec::new();
        let mut t = period_s;
        while t < duration {
            let (up, down) = (rng.range(lo, hi), rng.range(lo, hi));
            let t2 = self.host_start_ns + ns(t + up);
            let pong = ClockPong {
                seq: out.len() as u32,
                t1_headset_ns: self.headset_ns(t),
                t2_host_ns: t2,
                t3_host_ns: t2 + 100_000,
                t4_headset_ns: self.headset_ns(t + up + 0.0001 + down),
            };
            out.push((t2, Message::ClockPong(pong)));
            t += period_s;
        }
        out
    }

    /// The transform from the true world to the world the headset reports at `t_s` (the
    /// tracking-origin jump, if configured and past).
    fn reported_from_world(&self, t_s: f64) -> Iso3 {
        match self.config.origin_jump {
            Some((at, metres, yaw)) if t_s >= at => Iso3::from_parts(
                nalgebra::Translation3::new(metres, 0.0, 0.0),
                UnitQuat::from_axis_angle(&Vec3::y_axis(), yaw),
            ),
            _ => Iso3::identity(),
        }
    }

    fn count_drop(&mut self, kind: &'static str) {
        *self.dropped.entry(kind).or_default() += 1;
    }

    /// All headset messages with send times, then delivery times in send order.
    fn headset_events(&mut self) -> VecDeque<Event> {
        let c = self.config.clone();
        let mut rng = Rng::new(c.seed, 41);
        let duration = self.script.duration_s();
        let mut sends: Vec<(f64, Message)> = Vec::new();
        sends.push((
            0.0,
            Message::Hello(Hello {
                protocol_version: vrgps_protocol::PROTOCOL_VERSION,
                device_id: format!("sim-quest3-{}", c.seed),
                app_version: concat!("vrgps-sim ", env!("CARGO_PKG_VERSION")).into(),
                tracking_origin: TrackingOrigin::Stage,
                interacting_hand: c.interacting_hand,
            }),
        ));
        if let Script::Annotate(annotator) = &self.script {
            let object_id = self.object_id().to_owned();
            for (i, (t, command)) in annotator.commands(&object_id).into_iter().enumerate() {
                sends.push((
                    t,
                    Message::SessionControl(SessionControl {
                        headset_ns: self.headset_ns(t),
                        request_id: i as u32 + 1,
                        command,
                    }),
                ));
            }
            for (t, point, position) in annotator.placements() {
                let reported = self.reported_from_world(t) * position;
                sends.push((
                    t,
                    Message::VirtualPoint(VirtualPoint {
                        headset_ns: self.headset_ns(t),
                        point,
                        action: PointAction::Placed,
                        position: position_to_unity(&reported.coords),
                    }),
                ));
            }
        }
        let mut t = 0.0;
        let mut status_k = 0u32;
        while t <= duration {
            let recentre = u32::from(c.origin_jump.is_some_and(|(at, ..)| t >= at));
            sends.push((
                t,
                Message::Status(Status {
                    headset_ns: self.headset_ns(t),
                    battery_level: (0.9 - 0.001 * f64::from(status_k)) as f32,
                    charging: false,
                    tracking_lost: false,
                    recentre_count: recentre,
                }),
            ));
            status_k += 1;
            t += 5.0;
        }
        // Poses at pose_hz, with SLAM jitter.
        let n_poses = (duration * c.pose_hz) as u32;
        let mut lost_poses = 0u32;
        for i in 0..n_poses {
            let t = f64::from(i) / c.pose_hz;
            if rng.unit() < c.wifi_loss {
                lost_poses += 1;
                continue;
            }
            let state = self.script.state(t);
            let jitter = Vec3::new(rng.normal(), rng.normal(), rng.normal())
                * (c.slam_jitter_m / 3f64.sqrt());
            let rot_jitter = UnitQuat::new(
                Vec3::new(rng.normal(), rng.normal(), rng.normal()) * c.slam_jitter_rad,
            );
            let mut reported = self.reported_from_world(t) * state.world_from_head;
            reported.translation.vector += jitter;
            reported.rotation = rot_jitter * reported.rotation;
            sends.push((
                t,
                Message::HeadsetPose(HeadsetPose {
                    headset_ns: self.headset_ns(t),
                    seq: i,
                    position: position_to_unity(&reported.translation.vector),
                    rotation: rotation_to_unity(&reported.rotation),
                    tracking: TrackingState::Tracked,
                    recording: state.recording,
                }),
            ));
        }
        // Hands at hand_hz, delayed and with slowly varying error (AR(1), 0.2 s).
        let n_hands = (duration * c.hand_hz) as u32;
        let alpha = (-1.0 / (c.hand_hz * 0.2)).exp();
        let sigma = c.hand_noise_m / 3f64.sqrt();
        let mut error = [Vec3::zeros(); 2];
        let mut lost_hands = 0u32;
        let mut tracker =
            c.hard_on(|h| h.hands).then(|| HandTracker::new(c.tracker.clone(), c.hand_hz));
        let mut tracker_rng = Rng::new(c.seed, 43);
        for j in 0..n_hands {
            let t = f64::from(j) / c.hand_hz;
            for e in &mut error {
                let fresh = Vec3::new(rng.normal(), rng.normal(), rng.normal()) * sigma;
                *e = *e * alpha + fresh * (1.0 - alpha * alpha).sqrt();
            }
            if rng.unit() < c.wifi_loss {
                lost_hands += 1;
                continue;
            }
            let seen = self.script.state((t - c.hand_delay_s).max(0.0));
            let reported_from_world = self.reported_from_world(t);
            let shifted = |k: usize| {
                let pose = &seen.hands[k];
                let mut out = Hand {
                    tracked: true,
                    confidence: 0.9,
                    pinch_strength: pose.pinch.clamp(0.0, 1.0) as f32,
                    ..Hand::default()
                };
                for (joint, truth) in out.joints.iter_mut().zip(pose.joints()) {
                    let p = reported_from_world * (truth.position + error[k]);
                    *joint = Joint {
                        position: position_to_unity(&p.coords),
                        rotation: rotation_to_unity(
                            &(reported_from_world.rotation * truth.rotation),
                        ),
                        radius_m: truth.radius as f32,
                        flags: joint_flags::ALL,
                    };
                }
                out
            };
            let (left, right) = match &mut tracker {
                None => (shifted(0), shifted(1)),
                Some(tracker) => {
                    let eye = Point3::from(seen.world_from_head.translation.vector);
                    let occluders = self
                        .script
                        .object()
                        .map(|o| o.primitives(seen.joint_q))
                        .unwrap_or_default();
                    let [l, r] = tracker.report(
                        (t - c.hand_delay_s).max(0.0),
                        &seen.hands,
                        &eye,
                        &occluders,
                        self.skin,
                        &mut tracker_rng,
                    );
                    (to_protocol(&l, &reported_from_world), to_protocol(&r, &reported_from_world))
                }
            };
            sends.push((
                t,
                Message::Hands(Hands { headset_ns: self.headset_ns(t), seq: j, left, right }),
            ));
        }
        for _ in 0..lost_poses {
            self.count_drop("headset_pose");
        }
        for _ in 0..lost_hands {
            self.count_drop("hands");
        }
        sends.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut last = 0i64;
        sends
            .into_iter()
            .map(|(t, message)| {
                let latency = rng.range(c.wifi_latency_s.0, c.wifi_latency_s.1);
                last = last.max(ns(t + latency));
                Event { deliver_ns: last, target: Target::Headset, message, truth: None }
            })
            .collect()
    }

    fn state_scene(&self, state: &TrueState) -> Scene {
        let mut scene = self.surroundings.clone();
        match &self.script {
            Script::Annotate(a) => scene.primitives.extend(a.object.primitives(state.joint_q)),
            Script::Calibrate(c) => scene.primitives.extend(c.board.primitives()),
        }
        for hand in &state.hands {
            scene.primitives.extend(hand.primitives(self.skin));
        }
        scene
    }

    fn truth_of(
        &self,
        frame_number: u64,
        t_s: f64,
        state: &TrueState,
        dropped: bool,
        labels: &[u8],
    ) -> FrameTruth {
        let camera_from_world = state.world_from_camera.inverse();
        let in_camera = |p: Point3| Some(arr(&(camera_from_world * p)));
        let gps = self.script.object().map(|o| o.gps(state.joint_q));
        let mut label_runs = Vec::new();
        for chunk in labels.chunk_by(|a, b| a == b) {
            label_runs.extend([u32::from(chunk[0]), chunk.len() as u32]);
        }
        FrameTruth {
            frame_number,
            t_s,
            host_ns: self.host_start_ns + ns(t_s),
            dropped,
            recording: state.recording,
            contact: state.contact,
            joint_q: state.joint_q,
            q1: gps.and_then(|g| in_camera(g.q1)),
            q2: gps.and_then(|g| in_camera(g.q2)),
            p: gps.and_then(|g| in_camera(g.p)),
            m: gps.and_then(|g| in_camera(g.m)),
            board_corners: match &self.script {
                Script::Calibrate(c) => Some(
                    c.board
                        .inner_corners()
                        .into_iter()
                        .map(|p| arr(&(camera_from_world * p)))
                        .collect(),
                ),
                Script::Annotate(_) => None,
            },
            still: match &self.script {
                Script::Calibrate(c) => Some(c.still_pose(t_s).is_some()),
                Script::Annotate(_) => None,
            },
            world_from_camera: vrgps_geometry::iso_to_parts(&state.world_from_camera),
            label_runs,
        }
    }

    /// The colour exposure of the frame at `t_s` (hard world; none in the kind one): the
    /// blur is the image's motion over the exposure time from the camera's rotation (a
    /// turn about the camera's y moves the image along x by fx · angle), the gain a slowly
    /// varying auto-exposure correction.
    fn exposure(&mut self, t_s: f64) -> Exposure {
        if !self.config.hard_on(|h| h.sensor) {
            return Exposure::default();
        }
        let s = &self.config.sensor;
        let alpha = (-1.0 / f64::from(self.config.fps)).exp();
        self.gain_error = self.gain_error * alpha
            + self.exposure_rng.normal() * s.gain_rms * (1.0 - alpha * alpha).sqrt();
        let half = s.exposure_s / 2.0;
        let before = self.script.state((t_s - half).max(0.0)).world_from_camera;
        let after = self.script.state(t_s + half).world_from_camera;
        let turn = (before.rotation.inverse() * after.rotation).scaled_axis();
        let camera = self.renderer.camera();
        Exposure {
            gain: (1.0 + self.gain_error).clamp(0.6, 1.4) as f32,
            blur_px: [(camera.fx * turn.y) as f32, (camera.fy * turn.x) as f32],
        }
    }

    /// Shares rendered frames with the other sessions given `cache` (each of the same
    /// configuration).
    pub fn with_frame_cache(mut self, cache: FrameCache) -> Session {
        self.cache = Some(cache);
        self
    }

    /// Renders frame `k` and encodes it as sent.
    fn render(&mut self, k: u64, state: &TrueState, exposure: &Exposure) -> Made {
        let scene = self.state_scene(state);
        let mut frame = std::mem::take(&mut self.frame);
        self.renderer.render_exposed(
            &scene,
            &state.world_from_camera,
            self.config.seed ^ (k << 20),
            exposure,
            &mut frame,
        );
        let depth: Vec<u8> = frame.depth_mm.iter().flat_map(|d| d.to_le_bytes()).collect();
        let (width, height) = (frame.width as u16, frame.height as u16);
        let quality = self.config.colour_jpeg_quality;
        let jpeg = (quality > 0).then(|| {
            let mut out = Vec::new();
            jpeg_encoder::Encoder::new(&mut out, quality.min(100))
                .encode(&frame.rgb, width, height, jpeg_encoder::ColorType::Rgb)
                .ok()
                .map(|()| out)
        });
        let colour = match jpeg.flatten() {
            Some(out) => ColourImage {
                encoding: ColourEncoding::Jpeg,
                width,
                height,
                data: Bytes::from(out),
            },
            None => ColourImage {
                encoding: ColourEncoding::Rgb8,
                width,
                height,
                data: Bytes::copy_from_slice(&frame.rgb),
            },
        };
        let made = std::sync::Arc::new((colour, Bytes::from(depth), frame.labels.clone()));
        self.frame = frame;
        made
    }

    /// The next camera frame to deliver, rendering it; skips (and records) dropped frames.
    fn next_camera_event(&mut self) -> Option<Event> {
        while self.next_frame < self.frame_count {
            let k = self.next_frame;
            self.next_frame += 1;
            let t_s = (k as f64 + 0.5) / f64::from(self.config.fps);
            let state = self.script.state(t_s);
            let dropped = self.camera_rng.unit() < self.config.camera_drop;
            let lag = self.camera_rng.range(self.config.camera_lag_s.0, self.config.camera_lag_s.1);
            if dropped {
                // Truth without pixels: the frame never existed for the server.
                let truth = self.truth_of(k, t_s, &state, true, &[]);
                self.dropped_truth.push(truth);
                self.count_drop("rgbd_frame");
                continue;
            }
            let exposure = self.exposure(t_s);
            let made = match self.cache.as_ref().and_then(|c| c.get(k)) {
                Some(made) => made,
                None => {
                    let made = self.render(k, &state, &exposure);
                    if let Some(cache) = &self.cache {
                        cache.put(k, std::sync::Arc::clone(&made));
                    }
                    made
                }
            };
            let truth = self.truth_of(k, t_s, &state, false, &made.2);
            let (width, height) = (made.0.width, made.0.height);
            let message = Message::RgbdFrame(RgbdFrame {
                host_ns: self.host_start_ns + ns(t_s),
                sensor_timestamp_us: t_s * 1e6,
                colour_frame_number: k,
                depth_frame_number: k,
                colour: made.0.clone(),
                depth: DepthImage {
                    encoding: DepthEncoding::Z16,
                    width,
                    height,
                    aligned_to_colour: true,
                    data: made.1.clone(),
                },
            });
            self.last_camera_deliver_ns = self.last_camera_deliver_ns.max(ns(t_s + lag));
            return Some(Event {
                deliver_ns: self.last_camera_deliver_ns,
                target: Target::Camera,
                message,
                truth: Some(truth),
            });
        }
        None
    }
}

impl Iterator for Session {
    type Item = Event;

    fn next(&mut self) -> Option<Event> {
        if self.pending_frame.is_none() {
            self.pending_frame = self.next_camera_event();
        }
        let headset_first = match (&self.headset.front(), &self.pending_frame) {
            (Some(h), Some(c)) => h.deliver_ns <= c.deliver_ns,
            (Some(_), None) => true,
            (None, _) => false,
        };
        if headset_first { self.headset.pop_front() } else { self.pending_frame.take() }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small() -> SimConfig {
        SimConfig { width: 106, height: 60, takes: 1, ..SimConfig::default() }
    }

    #[test]
    fn sessions_sharing_a_frame_cache_send_the_same_frames_as_one_alone() {
        let config = SimConfig { colour_jpeg_quality: 90, ..small() };
        let alone: Vec<Event> = Session::new(config.clone(), 1_000_000_000_000).collect();
        let cache = FrameCache::default();
        let first: Vec<Event> = Session::new(config.clone(), 1_000_000_000_000)
            .with_frame_cache(cache.clone())
            .collect();
        let rendered = cache.0.lock().expect("cache").len();
        assert!(rendered > 200, "{rendered} frames cached");
        let second: Vec<Event> =
            Session::new(config, 1_000_000_000_000).with_frame_cache(cache.clone()).collect();
        assert_eq!(cache.0.lock().expect("cache").len(), rendered, "nothing rendered again");
        for events in [&first, &second] {
            assert_eq!(events.len(), alone.len());
            for (a, b) in alone.iter().zip(events.iter()) {
                assert_eq!(a.message, b.message);
                assert_eq!(a.deliver_ns, b.deliver_ns);
            }
        }
        let Some(Message::RgbdFrame(f)) =
            alone.iter().map(|e| &e.message).find(|m| matches!(m, Message::RgbdFrame(_)))
        else {
            panic!("no frame");
        };
        assert_eq!(f.colour.encoding, ColourEncoding::Jpeg);
        assert_eq!(&f.colour.data[..2], &[0xff, 0xd8], "a JPEG's start of image");
    }

    #[test]
    fn events_come_in_delivery_order_and_counts_add_up() {
        let config = small();
        let session = Session::new(config.clone(), 1_000_000_000_000);
        let dropped = session.dropped.clone();
        let events: Vec<Event> = Session::new(config.clone(), 1_000_000_000_000).collect();
        assert!(events.windows(2).all(|w| w[0].deliver_ns <= w[1].deliver_ns));
        let count = |kind: &str| {
            events.iter().filter(|e| e.message.message_type().name() == kind).count() as u64
        };
        let poses = (9.0 * config.pose_hz) as u64;
        assert_eq!(
            count("headset_pose") + dropped.get("headset_pose").copied().unwrap_or(0),
            poses
        );
        assert_eq!(
            count("hands") + dropped.get("hands").copied().unwrap_or(0),
            (9.0 * config.hand_hz) as u64
        );
        let frames = count("rgbd_frame");
        assert!(frames > 250 && frames <= 270, "{frames}");
        assert_eq!(count("session_control"), 4);
        assert_eq!(count("virtual_point"), 2);
        // Every message is valid on the wire.
        for e in &events {
            let frame = vrgps_protocol::encode(&e.message).expect("encodes");
            vrgps_protocol::decode(Bytes::from(frame)).expect("decodes");
        }
    }

    #[test]
    fn the_same_seed_gives_the_same_bytes() {
        let run = || -> Vec<Vec<u8>> {
            Session::new(small(), 5)
                .take(400)
                .map(|e| vrgps_protocol::encode(&e.message).expect("encodes"))
                .collect()
        };
        assert_eq!(run(), run());
    }

    #[test]
    fn the_documented_settings_file_is_the_default() {
        use figment::providers::Format as _;
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/sim-config.toml");
        let parsed: SimConfig = figment::Figment::from(figment::providers::Toml::file_exact(path))
            .extract()
            .expect("docs/sim-config.toml parses");
        assert_eq!(parsed, SimConfig::default());
    }

    #[test]
    fn the_headset_clock_runs_fast_by_the_drift() {
        let s = Session::new(small(), 0);
        let elapsed = s.headset_ns(60.0) - s.headset_ns(0.0);
        assert_eq!(elapsed, 60_004_800_000, "80 ppm over a minute is 4.8 ms");
    }
}
