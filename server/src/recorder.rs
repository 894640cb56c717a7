//! The recorder: per rig, the episode state machine and the pinch detector (sans-IO, in
//! `vrgps-record`) fed from the pipeline, a pre-roll buffer, and one writer thread that
//! owns the catalog and the open MCAP files (`vrgps-storage`), fed by a bounded channel.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::path::{Path, PathBuf};
use std::time::Duration;

use std::sync::Arc;
use tokio::sync::mpsc;

use vrgps_protocol::{Ack, Handedness, Message, RecState, RecordingState, Reject, RejectCode};
use vrgps_record::{Action, EpisodeConfig, EpisodeMachine, Input, PinchConfig, PinchDetector};
use vrgps_storage::{Catalog, EpisodeFacts, EpisodeWriter, StorageError, WriterOptions};

use crate::config::{Config, RecordingConfig};
use crate::ingest::Ingested;
use crate::labelling::{LabelJob, LabelSettings};
use crate::outbox::HeadsetOutbox;
use crate::rigs::ms_to_ns;

/// Finished takes waiting to be labelled.
const LABEL_QUEUE: usize = 64;

/// What the writer thread is asked to do.
#[derive(Debug)]
enum WriterCommand {
    Open {
        facts: EpisodeFacts,
        interacting_right: bool,
    },
    Write {
        rig: String,
        host_ns: i64,
        message: Box<Message>,
    },
    /// A message from before the take, logged at `log_ns` (the take's timeline start),
    /// received at `host_ns`.
    Context {
        rig: String,
        log_ns: i64,
        host_ns: i64,
        message: Box<Message>,
    },
    Close {
        rig: String,
        state: &'static str,
        reason: String,
    },
    Discard {
        rig: String,
        take: u32,
    },
}

/// One rig's recording state.
struct RigRecorder {
    machine: EpisodeMachine,
    pinch: PinchDetector,
    interacting: Handedness,
    pre_roll: VecDeque<(i64, Message)>,
    recording: bool,
    /// The state last told to the headset, and when (host clock).
    told: Option<RecState>,
    told_ns: Option<i64>,
    episode_id: String,
    camera_serial: String,
    headset_device: String,
    /// What a take needs from before its pre-roll.
    context: TakeContext,
    /// The camera's last frame number: one not above it is a camera that started again.
    last_frame_number: Option<u64>,
}

/// Messages from before a take that its file needs to be labelled from the file alone: the
/// last placement of each axis point, the last `Hello` and `CameraInfo`, and the recent
/// clock exchanges (which the clock fit uses).
#[derive(Default)]
struct TakeContext {
    hello: Option<(i64, Message)>,
    camera_info: Option<(i64, Message)>,
    points: [Option<(i64, Message)>; 2],
    clock: VecDeque<(i64, Message)>,
}

/// Why a command cannot be applied in the state it left the rig in (`None`: applied).
fn refusal(
    command: &vrgps_protocol::ControlCommand,
    state: RecState,
    action: Option<&Action>,
) -> Option<&'static str> {
    use vrgps_protocol::ControlCommand as C;
    match command {
        C::StartRecording if state == RecState::Idle => {
            Some("not armed: choose the object and the view and place q1 and q2 first")
        }
        C::StartRecording if state != RecState::Recording => {
            Some("a start this soon after the last stop is the same gesture seen again")
        }
        C::DiscardLastTake if action.is_none() => Some("no finished take to discard"),
        _ => None,
    }
}

/// The recording state is repeated at least this often, host nanoseconds.
const STATE_EVERY_NS: i64 = 1_000_000_000;

/// Clock exchanges kept for the next take.
const CLOCK_CONTEXT: usize = 64;

impl TakeContext {
    fn note(&mut self, at: i64, message: &Message) {
        let slot = match message {
            Message::Hello(_) => {
                // A new headset session: the last one's clock exchanges were made with a
                // clock that may have started again; none of them is context any more.
                self.clock.clear();
                &mut self.hello
            }
            Message::CameraInfo(_) => &mut self.camera_info,
            Message::VirtualPoint(p) => {
                &mut self.points[usize::from(p.point == vrgps_protocol::AxisPoint::Q2)]
            }
            Message::ClockPong(p) if p.t4_headset_ns != 0 => {
                self.clock.push_back((at, message.clone()));
                if self.clock.len() > CLOCK_CONTEXT {
                    self.clock.pop_front();
                }
                return;
            }
            _ => return,
        };
        *slot = Some((at, message.clone()));
    }

    /// The context from before `t`, in time order.
    fn before(&self, t: i64) -> Vec<(i64, Message)> {
        let mut out: Vec<(i64, Message)> =
            [&self.hello, &self.camera_info, &self.points[0], &self.points[1]]
                .into_iter()
                .flatten()
                .chain(self.clock.iter())
                .filter(|(at, _)| *at < t)
                .cloned()
                .collect();
        out.sort_by_key(|(at, _)| *at);
        out
    }
}

/// The async side: turns pipeline items into writer commands.
pub(crate) struct Recorder {
    config: RecordingConfig,
    rigs: BTreeMap<String, RigRecorder>,
    tx: mpsc::Sender<WriterCommand>,
    outbox: Arc<HeadsetOutbox>,
}

impl Recorder {
    /// Starts the writer thread (after recovering torn episodes) and returns the recorder
    /// and the thread's handle.
    pub(crate) fn start(
        config: &Config,
        location: &vrgps_storage::CatalogLocation,
        outbox: Arc<HeadsetOutbox>,
        backlog: Arc<crate::labelling::LabelBacklog>,
    ) -> Result<(Recorder, std::thread::JoinHandle<()>), StorageError> {
        let data_dir = config.data_dir.clone();
        let mut catalog = Catalog::connect(location)?;
        let limits = vrgps_storage::Limits {
            max_chunk_bytes: config.recording.max_chunk_mib.saturating_mul(1 << 20),
        };
        let own_rigs: BTreeSet<String> = config.rigs.keys().cloned().collect();
        recover_torn(
            &data_dir,
            &mut catalog,
            &own_rigs,
            config.recording.flush_interval_ms,
            &limits,
        );
        let (tx, rx) = mpsc::channel(config.recording.writer_capacity.max(1));
        let config_json = effective_config_json(config);
        let flush = Duration::from_millis(config.recording.flush_interval_ms.max(1));
        let labeller = if config.labels.enabled {
            Some(crate::labelling::spawn(
                &data_dir,
                location,
                &own_rigs,
                LabelSettings::from_config(config),
                LABEL_QUEUE,
                Arc::clone(&backlog),
            )?)
        } else {
            None
        };
        let handle = std::thread::Builder::new()
            .name("episode-writer".into())
            .spawn({
                let outbox = outbox.clone();
                let setup = WriterSetup {
                    catalog,
                    data_dir,
                    config_json,
                    flush,
                    zstd: config.recording.zstd,
                    labeller,
                    calibration: calibration_of(&config.labels),
                    backlog,
                };
                move || writer_thread(rx, setup, &outbox)
            })
            .map_err(|e| StorageError::Io { path: "episode-writer thread".into(), source: e })?;
        Ok((
            Recorder { config: config.recording.clone(), rigs: BTreeMap::new(), tx, outbox },
            handle,
        ))
    }

    fn rig(&mut self, rig: &str) -> &mut RigRecorder {
        let c = &self.config;
        self.rigs.entry(rig.to_owned()).or_insert_with(|| RigRecorder {
            machine: EpisodeMachine::new(EpisodeConfig {
                merge_ns: ms_to_ns(c.merge_ms),
                silence_ns: ms_to_ns(c.silence_ms),
                max_take_ns: ms_to_ns(c.max_take_ms),
            }),
            pinch: PinchDetector::new(PinchConfig::default()),
            interacting: Handedness::Right,
            pre_roll: VecDeque::new(),
            recording: false,
            told: Some(RecState::Idle), // where a headset starts too
            told_ns: None,
            episode_id: String::new(),
            camera_serial: String::new(),
            headset_device: String::new(),
            context: TakeContext::default(),
            last_frame_number: None,
        })
    }

    /// Takes one accepted message.
    pub(crate) async fn on_message(&mut self, item: &Ingested) {
        let now = item.received_host_ns;
        let rig_id = item.rig.to_string();
        let pre_roll_ns = ms_to_ns(self.config.pre_roll_ms);
        // (input, its time): the headset's clock for evidence, the host's for liveness.
        let mut inputs = Vec::new();
        let rig = self.rig(&rig_id);
        rig.context.note(now, &item.message);
        match &item.message {
            Message::Hello(h) => {
                rig.interacting = h.interacting_hand;
                rig.headset_device = h.device_id.clone();
                // A new headset session: its clock may start again (a restarted app), so
                // neither the pinch detector nor the state machine compares it with the
                // last session's times.
                rig.pinch = PinchDetector::new(PinchConfig::default());
                inputs.push((Input::HeadsetSession, now));
            }
            Message::CameraInfo(info) => rig.camera_serial = info.serial.clone(),
            Message::RgbdFrame(f) => {
                let number = f.colour_frame_number;
                if rig.last_frame_number.is_some_and(|last| number <= last) {
                    tracing::warn!(
                        rig = rig_id,
                        number,
                        last = rig.last_frame_number,
                        "camera frame numbers started again (a restarted camera)"
                    );
                    // The old camera's frames are no pre-roll of the new one's.
                    rig.pre_roll.retain(|(_, m)| !matches!(m, Message::RgbdFrame(_)));
                    inputs.push((Input::CameraRestarted, now));
                }
                rig.last_frame_number = Some(number);
            }
            Message::HeadsetPose(p) => inputs.push((Input::PoseFlag(p.recording), p.headset_ns)),
            Message::Hands(h) => {
                // The pinch that starts and stops is made by the other hand.
                let other = match rig.interacting {
                    Handedness::Right => &h.left,
                    Handedness::Left => &h.right,
                };
                if rig.pinch.push(h.headset_ns, other).is_some() {
                    inputs.push((Input::Pinch, h.headset_ns));
                }
            }
            Message::SessionControl(c) => {
                inputs.push((Input::Command(c.command.clone()), c.headset_ns))
            }
            Message::VirtualPoint(p) => {
                inputs.push((Input::Point { point: p.point, action: p.action }, p.headset_ns));
            }
            _ => {}
        }
        let alive = match item.source {
            vrgps_transport::Source::Camera => Input::CameraAlive,
            _ => Input::HeadsetAlive,
        };
        inputs.insert(0, (alive, now));
        let mut command_action = None;
        for (input, t) in inputs {
            let is_command = matches!(input, Input::Command(_));
            let action = self.rig(&rig_id).machine.apply(t, input);
            if is_command {
                command_action = action.clone();
            }
            if let Some(action) = action {
                self.act(&rig_id, now, action).await;
            }
        }
        // A command is acknowledged once the state machine has applied it, and refused
        // (`wrong_state`) when it cannot be.
        if let Message::SessionControl(c) = &item.message {
            let state = self.rig(&rig_id).machine.state();
            let answer = match refusal(&c.command, state, command_action.as_ref()) {
                None => Message::Ack(Ack { request_id: c.request_id }),
                Some(reason) => Message::Reject(Reject {
                    request_id: c.request_id,
                    rejected_type: vrgps_protocol::MessageType::SessionControl.id(),
                    code: RejectCode::WrongState,
                    reason: reason.to_owned(),
                }),
            };
            self.outbox.send(&rig_id, answer);
        }
        self.tell_state(&rig_id, now);
        let rig = self.rig(&rig_id);
        if rig.recording {
            let _ = self
                .tx
                .send(WriterCommand::Write {
                    rig: rig_id,
                    host_ns: now,
                    message: Box::new(item.message.clone()),
                })
                .await;
        } else {
            rig.pre_roll.push_back((now, item.message.clone()));
            while rig.pre_roll.front().is_some_and(|(t, _)| now - t > pre_roll_ns) {
                rig.pre_roll.pop_front();
            }
        }
    }

    /// Sends the rig's recording state to its headset when it changed, and at least every
    /// second (`docs/protocol.md`): a client that joined late, or lost one, learns it.
    fn tell_state(&mut self, rig_id: &str, now: i64) {
        let rig = self.rig(rig_id);
        let state = rig.machine.state();
        let told_ns = *rig.told_ns.get_or_insert(now);
        if rig.told == Some(state) && now - told_ns < STATE_EVERY_NS {
            return;
        }
        rig.told = Some(state);
        rig.told_ns = Some(now);
        let message = Message::RecordingState(RecordingState {
            host_ns: now,
            state,
            take_count: rig.machine.take_count(),
            episode_id: rig.episode_id.clone(),
        });
        self.outbox.send(rig_id, message);
    }

    /// Time passes: silence checks, and the state repeated every second.
    pub(crate) async fn tick(&mut self, now: i64) {
        let ids: Vec<String> = self.rigs.keys().cloned().collect();
        for id in ids {
            if let Some(action) = self.rig(&id).machine.apply(now, Input::Tick) {
                self.act(&id, now, action).await;
            }
            self.tell_state(&id, now);
        }
    }

    async fn act(&mut self, rig_id: &str, now: i64, action: Action) {
        let rig = self.rig(rig_id);
        let command = match action {
            Action::Start { take, object_id, part_class, view_index, trigger } => {
                let pre_roll_from_ns = now - ms_to_ns(self.config.pre_roll_ms);
                let rig = self.rig(rig_id);
                rig.recording = true;
                let facts = EpisodeFacts {
                    episode_id: format!("{rig_id}-{}-t{take:03}", now / 1_000_000),
                    rig: rig_id.to_owned(),
                    take,
                    object_id,
                    part_class: part_class.name().to_owned(),
                    view_index,
                    annotator: if rig.headset_device.is_empty() {
                        "unknown".to_owned()
                    } else {
                        rig.headset_device.clone()
                    },
                    camera_serial: rig.camera_serial.clone(),
                    headset_device: rig.headset_device.clone(),
                    started_host_ns: now,
                    calibration_id: String::new(),
                };
                tracing::info!(
                    rig = rig_id,
                    take,
                    episode = facts.episode_id,
                    ?trigger,
                    "take started"
                );
                let context: Vec<(i64, Message)> = rig.context.before(pre_roll_from_ns);
                let pre_roll: Vec<(i64, Message)> =
                    rig.pre_roll.drain(..).filter(|(t, _)| *t >= pre_roll_from_ns).collect();
                // The take's timeline starts at its pre-roll: the context from before it is
                // logged just before the pre-roll's first record (a frame logs its
                // mid-exposure time, earlier than its arrival), with its arrival time kept
                // as the publish time.
                let timeline_ns = pre_roll
                    .iter()
                    .map(|(t, m)| match m {
                        Message::RgbdFrame(f) => f.host_ns.min(*t),
                        _ => *t,
                    })
                    .fold(pre_roll_from_ns, i64::min)
                    - 1;
                let interacting_right = rig.interacting == Handedness::Right;
                rig.episode_id = facts.episode_id.clone();
                let _ = self.tx.send(WriterCommand::Open { facts, interacting_right }).await;
                for (host_ns, message) in context {
                    let _ = self
                        .tx
                        .send(WriterCommand::Context {
                            rig: rig_id.to_owned(),
                            log_ns: timeline_ns,
                            host_ns,
                            message: Box::new(message),
                        })
                        .await;
                }
                for (host_ns, message) in pre_roll {
                    let _ = self
                        .tx
                        .send(WriterCommand::Write {
                            rig: rig_id.to_owned(),
                            host_ns,
                            message: Box::new(message),
                        })
                        .await;
                }
                return;
            }
            Action::Stop { take, complete, trigger } => {
                rig.recording = false;
                tracing::info!(rig = rig_id, take, complete, ?trigger, "take stopped");
                let state = if complete { "complete" } else { "incomplete" };
                WriterCommand::Close {
                    rig: rig_id.to_owned(),
                    state,
                    reason: match trigger {
                        vrgps_record::Trigger::CameraRestart => "camera_restart".into(),
                        vrgps_record::Trigger::TooLong => "too_long".into(),
                        other => format!("{other:?}").to_lowercase(),
                    },
                }
            }
            Action::Discard { take } => {
                if rig.recording {
                    // Discarding the take in progress: finish its file first, then mark it.
                    rig.recording = false;
                    let close = WriterCommand::Close {
                        rig: rig_id.to_owned(),
                        state: "complete",
                        reason: "discarded while recording".into(),
                    };
                    let _ = self.tx.send(close).await;
                }
                WriterCommand::Discard { rig: rig_id.to_owned(), take }
            }
        };
        let _ = self.tx.send(command).await;
    }
}

/// The configured calibration and its JSON (attached to each episode as
/// `calibration.json`).
fn calibration_of(labels: &crate::config::LabelsConfig) -> (vrgps_geometry::Iso3, String) {
    calibration_json(
        "config [labels] camera_from_headset",
        "",
        labels.camera_from_headset_translation_m,
        labels.camera_from_headset_rotation_rad,
    )
}

/// A calibration and its `calibration.json`, which `labelling` reads back.
pub(crate) fn calibration_json(
    source: &str,
    id: &str,
    translation_m: [f64; 3],
    rotation_vector_rad: [f64; 3],
) -> (vrgps_geometry::Iso3, String) {
    let json = serde_json::json!({
        "id": id,
        "source": source,
        "camera_from_headset": {
            "translation_m": translation_m,
            "rotation_vector_rad": rotation_vector_rad,
        },
        "frames": "headset: Unity's head frame with y flipped; camera: librealsense colour",
    });
    (
        vrgps_geometry::Iso3::new(translation_m.into(), rotation_vector_rad.into()),
        serde_json::to_string_pretty(&json).unwrap_or_default(),
    )
}

fn effective_config_json(config: &Config) -> String {
    // As JSON (no TOML serialiser is linked), tokens redacted.
    let mut value = serde_json::to_value(config).unwrap_or_default();
    if let Some(rigs) = value.get_mut("rigs").and_then(|r| r.as_object_mut()) {
        for rig in rigs.values_mut() {
            if let Some(t) = rig.get_mut("token") {
                *t = serde_json::Value::String("<redacted>".into());
            }
        }
    }
    serde_json::to_string_pretty(&value).unwrap_or_default()
}

struct Open {
    id: String,
    rel_path: String,
    writer: EpisodeWriter,
}

/// What the writer thread owns.
struct WriterSetup {
    catalog: Catalog,
    data_dir: PathBuf,
    config_json: String,
    flush: Duration,
    zstd: bool,
    labeller: Option<(std::sync::mpsc::SyncSender<LabelJob>, std::thread::JoinHandle<()>)>,
    /// `camera_from_headset` and its `calibration.json`.
    calibration: (vrgps_geometry::Iso3, String),
    backlog: Arc<crate::labelling::LabelBacklog>,
}

fn writer_thread(
    mut rx: mpsc::Receiver<WriterCommand>,
    setup: WriterSetup,
    outbox: &HeadsetOutbox,
) {
    let WriterSetup {
        mut catalog,
        data_dir,
        config_json,
        flush,
        zstd,
        labeller,
        calibration,
        backlog,
    } = setup;
    let (label_tx, label_thread) = labeller.unzip();
    // A finished take goes to the labeller; if its queue is full, the labeller finds it in
    // the catalog (unlabelled) once the queue is empty.
    let label = |id: &str, rel_path: &str| {
        if let Some(tx) = &label_tx {
            let job = LabelJob { id: id.to_owned(), path: data_dir.join(rel_path) };
            // Waiting from now, whether its job brings it to the labeller or the catalog.
            backlog.queued(id);
            if tx.try_send(job).is_err() {
                tracing::warn!(
                    episode = id,
                    "labelling queue full: labelled once the queue is empty"
                );
            }
        }
    };
    // A storage failure stops the take; the headset is told why, as a Reject of nothing.
    let tell = |rig: &str, reason: String| {
        let reject =
            Reject { request_id: 0, rejected_type: 0, code: RejectCode::Unavailable, reason };
        outbox.send(rig, Message::Reject(reject));
    };
    let mut open: BTreeMap<String, Open> = BTreeMap::new();
    // A rig whose writer failed stays failed until its next take.
    let mut failed: BTreeMap<String, String> = BTreeMap::new();
    while let Some(command) = rx.blocking_recv() {
        match command {
            WriterCommand::Open { mut facts, interacting_right } => {
                // The rig's newest stored calibration, else the configured one.
                let calibration = match catalog.latest_calibration(&facts.rig) {
                    Ok(Some(c)) => {
                        facts.calibration_id = c.id.clone();
                        calibration_json(
                            "vrgps calibrate",
                            &c.id,
                            c.translation_m,
                            c.rotation_vector_rad,
                        )
                    }
                    Ok(None) => calibration.clone(),
                    Err(e) => {
                        tracing::error!(rig = facts.rig, "catalog: {e}");
                        calibration.clone()
                    }
                };
                let dir = vrgps_storage::episodes_dir(&data_dir, &facts.rig);
                let rel_path = format!("episodes/{}/{}.mcap", facts.rig, facts.episode_id);
                let rig = facts.rig.clone();
                failed.remove(&rig);
                let options = WriterOptions {
                    camera_from_headset: Some(calibration.0),
                    ..WriterOptions::new(flush, interacting_right, zstd)
                };
                let result = catalog.begin(&facts, &rel_path).and_then(|()| {
                    EpisodeWriter::create(
                        &dir,
                        &facts,
                        &config_json,
                        Some(&calibration.1),
                        &options,
                    )
                });
                match result {
                    Ok(writer) => {
                        open.insert(rig, Open { id: facts.episode_id, rel_path, writer });
                    }
                    Err(e) => {
                        tracing::error!(rig, episode = facts.episode_id, "cannot record: {e}");
                        tell(&rig, format!("cannot record: {e}"));
                        let _ = catalog.set_state(&facts.episode_id, "failed", &e.to_string());
                        failed.insert(rig, e.to_string());
                    }
                }
            }
            WriterCommand::Write { .. } | WriterCommand::Context { .. } => {
                let (rig, written) = match command {
                    WriterCommand::Write { rig, host_ns, message } => {
                        let Some(o) = open.get_mut(&rig) else { continue };
                        let written = o.writer.write(host_ns, &message);
                        (rig, written)
                    }
                    WriterCommand::Context { rig, log_ns, host_ns, message } => {
                        let Some(o) = open.get_mut(&rig) else { continue };
                        let written = o.writer.write_context(log_ns, host_ns, &message);
                        (rig, written)
                    }
                    _ => continue,
                };
                let Some(o) = open.get_mut(&rig) else { continue };
                if let Err(e) = written {
                    tracing::error!(rig, episode = o.id, "recording stopped: {e}");
                    tell(&rig, format!("recording stopped: {e}"));
                    let _ = catalog.set_state(&o.id, "failed", &e.to_string());
                    open.remove(&rig);
                    failed.insert(rig, e.to_string());
                }
            }
            WriterCommand::Close { rig, state, reason } => {
                let Some(o) = open.remove(&rig) else { continue };
                match o.writer.finish() {
                    Ok(finished) => {
                        tracing::info!(
                            rig,
                            episode = o.id,
                            frames = finished.stats.frames,
                            bytes = finished.size_bytes,
                            "episode written"
                        );
                        match catalog.finish(&o.id, state, &reason, &o.rel_path, &finished, None) {
                            Ok(()) => label(&o.id, &o.rel_path),
                            Err(e) => tracing::error!(rig, episode = o.id, "catalog: {e}"),
                        }
                    }
                    Err(e) => {
                        tracing::error!(rig, episode = o.id, "finishing: {e}");
                        let _ = catalog.set_state(&o.id, "failed", &e.to_string());
                    }
                }
            }
            WriterCommand::Discard { rig, take } => match catalog.episode_of_take(&rig, take) {
                Ok(Some(id)) => {
                    let _ = catalog.set_state(&id, "discarded", "discard-last-take");
                    tracing::info!(rig, take, episode = id, "take discarded (file kept)");
                }
                Ok(None) => {}
                Err(e) => tracing::error!(rig, "catalog: {e}"),
            },
        }
    }
    // Shutdown: finish whatever is open, marked incomplete.
    for (rig, o) in open {
        match o.writer.finish() {
            Ok(finished) => {
                let _ =
                    catalog.finish(&o.id, "incomplete", "shutdown", &o.rel_path, &finished, None);
            }
            Err(e) => tracing::error!(rig, episode = o.id, "finishing at shutdown: {e}"),
        }
    }
    // The labeller finishes its queue, then ends.
    drop(label_tx);
    if let Some(handle) = label_thread
        && handle.join().is_err()
    {
        tracing::error!("labeller panicked");
    }
}

/// At start-up: every episode the catalog still has as `recording` was torn by a crash.
/// Its `.part` file is rebuilt from what verifies into a valid `.mcap`, and verified; the
/// catalog says `recovered` (with the most that can have been lost). A file with nothing
/// usable (damaged, or torn before its first frame) is moved to `quarantine/<rig>/` and
/// the catalog says `failed`, with the reason: no file can stop the server starting.
///
/// Only this server's rigs' episodes: in a lab's shared catalog, the others are other
/// servers' (and their files are on those servers' disks).
fn recover_torn(
    data_dir: &Path,
    catalog: &mut Catalog,
    own_rigs: &BTreeSet<String>,
    flush_interval_ms: u64,
    limits: &vrgps_storage::Limits,
) {
    let torn = match catalog.recording() {
        Ok(t) => t.into_iter().filter(|e| own_rigs.contains(&e.rig)).collect::<Vec<_>>(),
        Err(e) => {
            tracing::error!("catalog: {e}");
            return;
        }
    };
    for episode in torn {
        let final_path = data_dir.join(&episode.file_path);
        let part = PathBuf::from(format!("{}.part", final_path.display()));
        let tmp = PathBuf::from(format!("{}.recovering", final_path.display()));
        if !part.exists() {
            tracing::error!(episode = episode.id, "torn episode has no file");
            let _ = catalog.set_state(&episode.id, "failed", "crash, no file left");
            continue;
        }
        let recovered = vrgps_storage::recover_with(&part, &tmp, limits).and_then(|report| {
            let verified = vrgps_storage::verify_with(&tmp, limits)?;
            Ok((report, verified))
        });
        let (report, verified) = match recovered {
            Ok((report, verified)) if verified.problems.is_empty() => (report, verified),
            Ok((_, verified)) => {
                let _ = std::fs::remove_file(&tmp);
                let reason =
                    format!("what verifies is not an episode: {}", verified.problems.join("; "));
                quarantine(data_dir, catalog, &episode, &part, &reason);
                continue;
            }
            Err(e @ StorageError::Unreadable { .. }) => {
                let _ = std::fs::remove_file(&tmp);
                quarantine(data_dir, catalog, &episode, &part, &e.to_string());
                continue;
            }
            Err(e) => {
                let _ = std::fs::remove_file(&tmp);
                tracing::error!(episode = episode.id, "torn episode not recoverable: {e}");
                let _ = catalog.set_state(
                    &episode.id,
                    "failed",
                    &format!("crash, not recoverable: {e}"),
                );
                continue;
            }
        };
        let placed = std::fs::rename(&tmp, &final_path)
            .map_err(|source| StorageError::Io { path: final_path.display().to_string(), source })
            .and_then(|()| {
                let _ = std::fs::remove_file(&part);
                vrgps_storage::hash_file(&final_path)
            });
        let (size_bytes, sha256) = match placed {
            Ok(h) => h,
            Err(e) => {
                tracing::error!(episode = episode.id, "placing the recovered episode: {e}");
                let _ = catalog.set_state(&episode.id, "failed", &format!("recovery: {e}"));
                continue;
            }
        };
        let finished = vrgps_storage::Finished {
            path: final_path.clone(),
            size_bytes,
            sha256,
            stats: report.stats.clone(),
        };
        let loss = flush_interval_ms as f64 / 1000.0;
        let reason = format!(
            "recovered after a crash: {} frames kept, {} chunks dropped{}",
            report.stats.frames,
            report.chunks_dropped,
            report.stopped_because.map(|s| format!("; {s}")).unwrap_or_default()
        );
        tracing::warn!(
            episode = episode.id,
            frames = report.stats.frames,
            chunks_dropped = report.chunks_dropped,
            problems = ?verified.problems,
            "torn episode recovered"
        );
        if let Err(e) = catalog.finish(
            &episode.id,
            "recovered",
            &reason,
            &episode.file_path,
            &finished,
            Some(loss),
        ) {
            tracing::error!(episode = episode.id, "catalog: {e}");
        }
    }
}

/// Moves a torn file that cannot be recovered to `quarantine/<rig>/` and marks its
/// episode `failed` with the reason.
fn quarantine(
    data_dir: &Path,
    catalog: &mut Catalog,
    episode: &vrgps_storage::EpisodeRow,
    part: &Path,
    reason: &str,
) {
    let name = part.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let rel = format!("quarantine/{}/{name}", episode.rig);
    let dest = data_dir.join(&rel);
    let moved = dest
        .parent()
        .map_or(Ok(()), std::fs::create_dir_all)
        .and_then(|()| std::fs::rename(part, &dest));
    let (rel, why) = match moved {
        Ok(()) => (rel, format!("quarantined: {reason}")),
        Err(e) => (
            format!("{}.part", episode.file_path),
            format!("not recoverable ({reason}); moving it to quarantine failed: {e}"),
        ),
    };
    tracing::error!(episode = episode.id, file = rel, "torn episode quarantined: {reason}");
    if let Err(e) = catalog.quarantine(&episode.id, &rel, &why) {
        tracing::error!(episode = episode.id, "catalog: {e}");
    }
}
