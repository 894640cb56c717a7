//! The episode state machine of one rig: Idle → Armed (object, part class and view chosen,
//! q1 and q2 placed) → Recording (start) → Finishing (stop) → Armed again for the next take.
//!
//! Start and stop come from three sources that may each be lost or late: the headset's
//! `StartRecording` / `StopRecording` commands, the server's own pinch detector on the
//! non-interacting hand, and the recording flag repeated in every pose. The first one
//! toggles; the others that follow within `merge_ns` are the same gesture and are ignored,
//! so one pinch is one transition however many of the three arrive. A headset or camera
//! silent for longer than `silence_ns` ends a take as incomplete. The headset may not know
//! (a Wi-Fi dropout): until its poses stop saying "recording", what it sends belongs to the
//! take that was ended, so neither the flag nor the server's pinch detector starts another.
//! A camera whose frame numbers start again (a restarted camera node, a replugged camera:
//! its frames could not be told from the take's earlier ones) ends the take as incomplete
//! too, and the same holds. The same holds for a headset whose first pose in a session already says "recording" (a
//! server restarted under a take): the rest of that take is not a take of its own.
//! The first evidence of the user's stop (the flag going off, the stop command, the pinch)
//! stands for that take's stop, so the rest of the same gesture is merged with it; a
//! `StartRecording` command starts the next take at any time.
//!
//! Times: start/stop evidence is stamped with the headset's clock (so network jitter and a
//! backlog cannot stretch or squeeze one gesture), liveness and ticks with the host's. The
//! two are never compared. Sans-IO: inputs in, actions out.

use serde::{Deserialize, Serialize};
use vrgps_protocol::{AxisPoint, ControlCommand, PartClass, PointAction, RecState};

/// Settings of the machine (the `[recording]` config table).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeConfig {
    /// Start/stop evidence this close to the last transition is the same gesture.
    pub merge_ns: i64,
    /// A stream silent this long ends a take as incomplete.
    pub silence_ns: i64,
    /// A take longer than this (host clock, from its first tick) is ended as incomplete;
    /// 0: no limit.
    pub max_take_ns: i64,
}

impl Default for EpisodeConfig {
    fn default() -> Self {
        EpisodeConfig {
            merge_ns: 1_500_000_000,
            silence_ns: 3_000_000_000,
            max_take_ns: 60_000_000_000,
        }
    }
}

/// Where a start or stop came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Trigger {
    /// A `StartRecording` / `StopRecording` command.
    Command,
    /// The server's pinch detector.
    Pinch,
    /// The recording flag of a pose.
    PoseFlag,
    /// A stream went silent.
    Silence,
    /// The camera started again (its frame numbers did: a restarted camera node, a
    /// replugged camera).
    CameraRestart,
    /// The take reached the longest a take may be.
    TooLong,
}

/// What the machine is told.
#[derive(Debug, Clone, PartialEq)]
pub enum Input {
    /// A session command from the headset.
    Command(ControlCommand),
    /// q1 or q2 placed, moved or deleted (world frame, Unity coordinates as sent).
    Point {
        /// Which point.
        point: AxisPoint,
        /// What happened to it.
        action: PointAction,
    },
    /// A pose arrived with this recording flag.
    PoseFlag(bool),
    /// The non-interacting hand pinched.
    Pinch,
    /// The headset began a session (its `Hello`, on every connection): its clock may have
    /// started again (a restarted app), so evidence after this is never merged with
    /// evidence before it.
    HeadsetSession,
    /// The headset was heard from.
    HeadsetAlive,
    /// The camera was heard from.
    CameraAlive,
    /// The camera's frame numbers started again.
    CameraRestarted,
    /// Time passes (checks silence).
    Tick,
}

/// What the recorder must do.
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    /// Open a new episode (with the pre-roll the recorder keeps).
    Start {
        /// Take number on this rig, from 1.
        take: u32,
        /// The chosen object.
        object_id: String,
        /// Its part class.
        part_class: PartClass,
        /// The chosen view.
        view_index: u16,
        /// What started it.
        trigger: Trigger,
    },
    /// Close the open episode.
    Stop {
        /// Take number.
        take: u32,
        /// False when a stream went silent.
        complete: bool,
        /// What stopped it.
        trigger: Trigger,
    },
    /// Mark the last finished take discarded.
    Discard {
        /// Take number.
        take: u32,
    },
}

/// One rig's machine.
#[derive(Debug, Clone)]
pub struct EpisodeMachine {
    config: EpisodeConfig,
    object: Option<(String, PartClass)>,
    view_index: Option<u16>,
    q1: bool,
    q2: bool,
    recording: bool,
    take: u32,
    last_finished: Option<u32>,
    /// Headset clock of the last start or stop.
    last_transition_ns: Option<i64>,
    /// Host clock of the first tick of the take in progress.
    take_first_tick_ns: Option<i64>,
    headset_seen_ns: Option<i64>,
    camera_seen_ns: Option<i64>,
    /// A take was ended by silence, and the headset's poses have not yet said "not
    /// recording" since.
    ended_under_headset: bool,
    /// A pose's recording flag was seen in this headset session.
    flag_seen: bool,
}

impl EpisodeMachine {
    /// A machine in Idle.
    pub fn new(config: EpisodeConfig) -> Self {
        EpisodeMachine {
            config,
            object: None,
            view_index: None,
            q1: false,
            q2: false,
            recording: false,
            take: 0,
            last_finished: None,
            last_transition_ns: None,
            take_first_tick_ns: None,
            headset_seen_ns: None,
            camera_seen_ns: None,
            ended_under_headset: false,
            flag_seen: false,
        }
    }

    /// The state the headset is shown.
    pub fn state(&self) -> RecState {
        if self.recording {
            RecState::Recording
        } else if self.armed() {
            RecState::Armed
        } else {
            RecState::Idle
        }
    }

    /// Takes started so far.
    pub fn take_count(&self) -> u32 {
        self.take
    }

    fn armed(&self) -> bool {
        self.object.is_some() && self.view_index.is_some() && self.q1 && self.q2
    }

    fn merged(&self, now_ns: i64) -> bool {
        self.last_transition_ns.is_some_and(|t| now_ns - t < self.config.merge_ns)
    }

    fn start(&mut self, now_ns: i64, trigger: Trigger) -> Option<Action> {
        if self.recording || !self.armed() || self.merged(now_ns) {
            return None;
        }
        let (object_id, part_class) = self.object.clone()?;
        self.recording = true;
        self.take += 1;
        self.last_transition_ns = Some(now_ns);
        self.take_first_tick_ns = None;
        Some(Action::Start {
            take: self.take,
            object_id,
            part_class,
            view_index: self.view_index.unwrap_or(0),
            trigger,
        })
    }

    fn stop(&mut self, now_ns: i64, trigger: Trigger, complete: bool) -> Option<Action> {
        if !self.recording || (complete && self.merged(now_ns)) {
            return None;
        }
        self.recording = false;
        if complete {
            self.last_transition_ns = Some(now_ns);
        }
        self.last_finished = Some(self.take);
        Some(Action::Stop { take: self.take, complete, trigger })
    }

    /// Evidence of a stop after silence ended the take: the stop of that take, as far as
    /// merging goes.
    fn late_stop(&mut self, now_ns: i64) {
        if self.ended_under_headset && !self.recording {
            self.ended_under_headset = false;
            self.last_transition_ns = Some(now_ns);
        }
    }

    /// Applies one input: `now_ns` is the headset clock for commands, points, pose flags and
    /// pinches, the host clock for liveness and ticks.
    pub fn apply(&mut self, now_ns: i64, input: Input) -> Option<Action> {
        match input {
            Input::Command(command) => match command {
                ControlCommand::SelectObject { object_id, part_class } => {
                    self.object = Some((object_id, part_class));
                    None
                }
                ControlCommand::SetView { view_index } => {
                    self.view_index = Some(view_index);
                    None
                }
                ControlCommand::StartRecording => {
                    let started = self.start(now_ns, Trigger::Command);
                    if started.is_some() {
                        self.ended_under_headset = false;
                    }
                    started
                }
                ControlCommand::StopRecording => {
                    self.late_stop(now_ns);
                    self.stop(now_ns, Trigger::Command, true)
                }
                ControlCommand::DiscardLastTake => {
                    if self.recording {
                        // Discarding the take in progress ends it, however young it is.
                        self.recording = false;
                        self.last_transition_ns = Some(now_ns);
                        self.last_finished = Some(self.take);
                    }
                    self.last_finished.take().map(|take| Action::Discard { take })
                }
            },
            Input::Point { point, action } => {
                let placed = action != PointAction::Removed;
                match point {
                    AxisPoint::Q1 => self.q1 = placed,
                    AxisPoint::Q2 => self.q2 = placed,
                }
                None
            }
            // Still the take that silence ended, as far as the headset knows.
            Input::PoseFlag(true) if self.ended_under_headset => None,
            // The session's first flag says "recording": a take this machine never saw
            // start (the server restarted under it, or a connection came back after
            // silence ended it). Its rest is not a take of its own: as after a dropout,
            // nothing starts until the headset's stop.
            Input::PoseFlag(true) if !self.flag_seen && !self.recording => {
                self.flag_seen = true;
                self.ended_under_headset = true;
                None
            }
            Input::PoseFlag(true) => self.start(now_ns, Trigger::PoseFlag),
            Input::PoseFlag(false) => {
                self.flag_seen = true;
                self.late_stop(now_ns);
                self.stop(now_ns, Trigger::PoseFlag, true)
            }
            Input::Pinch => {
                if self.recording {
                    self.stop(now_ns, Trigger::Pinch, true)
                } else if self.ended_under_headset {
                    // The user stopping the take the headset still shows.
                    self.late_stop(now_ns);
                    None
                } else {
                    self.start(now_ns, Trigger::Pinch)
                }
            }
            Input::HeadsetSession => {
                // The last transition's time is on the old session's clock, and a new
                // session starts not recording.
                self.last_transition_ns = None;
                self.ended_under_headset = false;
                self.flag_seen = false;
                None
            }
            Input::HeadsetAlive => {
                self.headset_seen_ns = Some(now_ns);
                None
            }
            Input::CameraAlive => {
                self.camera_seen_ns = Some(now_ns);
                None
            }
            Input::CameraRestarted => {
                if !self.recording {
                    return None;
                }
                // The headset still shows the take: as after silence, its late evidence
                // starts nothing.
                self.ended_under_headset = true;
                self.stop(now_ns, Trigger::CameraRestart, false)
            }
            Input::Tick => {
                if !self.recording {
                    return None;
                }
                let silent =
                    |seen: Option<i64>| seen.is_some_and(|t| now_ns - t > self.config.silence_ns);
                let start = *self.take_first_tick_ns.get_or_insert(now_ns);
                let never =
                    |seen: Option<i64>| seen.is_none() && now_ns - start > self.config.silence_ns;
                let gone = silent(self.headset_seen_ns)
                    || silent(self.camera_seen_ns)
                    || never(self.camera_seen_ns)
                    || never(self.headset_seen_ns);
                let too_long =
                    self.config.max_take_ns > 0 && now_ns - start > self.config.max_take_ns;
                if self.recording && (gone || too_long) {
                    // The headset still shows the take: its late evidence starts nothing.
                    self.ended_under_headset = true;
                    let trigger = if gone { Trigger::Silence } else { Trigger::TooLong };
                    self.stop(now_ns, trigger, false)
                } else {
                    None
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: i64 = 1_000_000_000;

    fn armed() -> EpisodeMachine {
        armed_with(EpisodeConfig::default())
    }

    fn armed_with(config: EpisodeConfig) -> EpisodeMachine {
        let mut m = EpisodeMachine::new(config);
        let select =
            ControlCommand::SelectObject { object_id: "box-1".into(), part_class: PartClass::Lid };
        assert_eq!(m.apply(0, Input::Command(select)), None);
        assert_eq!(m.state(), RecState::Idle);
        m.apply(0, Input::Command(ControlCommand::SetView { view_index: 2 }));
        m.apply(0, Input::Point { point: AxisPoint::Q1, action: PointAction::Placed });
        assert_eq!(m.apply(S, Input::Pinch), None, "not armed without q2");
        m.apply(0, Input::Point { point: AxisPoint::Q2, action: PointAction::Placed });
        assert_eq!(m.state(), RecState::Armed);
        m.apply(0, Input::HeadsetAlive);
        m.apply(0, Input::CameraAlive);
        m
    }

    #[test]
    fn command_pinch_and_flag_of_one_gesture_are_one_start_and_one_stop() {
        let mut m = armed();
        let start = m.apply(2 * S, Input::Command(ControlCommand::StartRecording));
        assert!(matches!(start, Some(Action::Start { take: 1, view_index: 2, .. })));
        assert_eq!(
            m.apply(2 * S + S / 10, Input::Pinch),
            None,
            "the same pinch, seen by the server"
        );
        assert_eq!(m.apply(2 * S + S / 5, Input::PoseFlag(true)), None);
        assert_eq!(m.apply(3 * S, Input::PoseFlag(true)), None);
        assert_eq!(m.state(), RecState::Recording);
        // The stop command is lost; the server's pinch detector catches the stop.
        let stop = m.apply(8 * S, Input::Pinch);
        assert_eq!(stop, Some(Action::Stop { take: 1, complete: true, trigger: Trigger::Pinch }));
        assert_eq!(m.apply(8 * S + S / 10, Input::Command(ControlCommand::StopRecording)), None);
        assert_eq!(m.apply(8 * S + S / 5, Input::PoseFlag(false)), None);
        assert_eq!(m.state(), RecState::Armed);
    }

    #[test]
    fn a_restarted_headset_clock_starts_the_next_take() {
        let mut m = armed();
        assert!(matches!(m.apply(20 * S, Input::Pinch), Some(Action::Start { take: 1, .. })));
        assert!(matches!(m.apply(30 * S, Input::Pinch), Some(Action::Stop { take: 1, .. })));
        // Without a new session, evidence at an earlier headset time is the same gesture.
        assert_eq!(m.clone().apply(2 * S, Input::Pinch), None);
        // The app restarts: its clock starts again from zero.
        m.apply(0, Input::HeadsetSession);
        assert!(matches!(m.apply(2 * S, Input::Pinch), Some(Action::Start { take: 2, .. })));
        assert_eq!(m.apply(2 * S + S / 10, Input::PoseFlag(true)), None, "one gesture still");
        assert!(matches!(m.apply(9 * S, Input::Pinch), Some(Action::Stop { take: 2, .. })));
    }

    #[test]
    fn a_lost_start_is_recovered_from_the_pose_flag() {
        let mut m = armed();
        assert_eq!(m.apply(S, Input::PoseFlag(false)), None);
        let start = m.apply(2 * S, Input::PoseFlag(true));
        assert!(matches!(start, Some(Action::Start { trigger: Trigger::PoseFlag, .. })));
    }

    #[test]
    fn discarding_the_take_in_progress_ends_it() {
        let mut m = armed();
        m.apply(2 * S, Input::Pinch);
        let discard = m.apply(3 * S, Input::Command(ControlCommand::DiscardLastTake));
        assert_eq!(discard, Some(Action::Discard { take: 1 }));
        assert_eq!(m.state(), RecState::Armed);
    }

    #[test]
    fn silence_ends_the_take_incomplete_and_discard_marks_it() {
        let mut m = armed();
        m.apply(2 * S, Input::Pinch);
        m.apply(3 * S, Input::CameraAlive);
        m.apply(4 * S, Input::HeadsetAlive);
        assert_eq!(m.apply(4 * S, Input::Tick), None, "camera silent 1 s of 3");
        m.apply(6 * S, Input::HeadsetAlive);
        let stop = m.apply(7 * S, Input::Tick);
        assert_eq!(
            stop,
            Some(Action::Stop { take: 1, complete: false, trigger: Trigger::Silence })
        );
        let discard = m.apply(8 * S, Input::Command(ControlCommand::DiscardLastTake));
        assert_eq!(discard, Some(Action::Discard { take: 1 }));
        assert_eq!(m.apply(9 * S, Input::Command(ControlCommand::DiscardLastTake)), None, "once");
    }

    #[test]
    fn after_a_dropout_ends_a_take_the_headsets_late_evidence_starts_nothing() {
        let mut m = armed();
        m.apply(S, Input::PoseFlag(false));
        assert!(matches!(m.apply(2 * S, Input::PoseFlag(true)), Some(Action::Start { .. })));
        m.apply(4 * S, Input::HeadsetAlive);
        m.apply(4 * S, Input::CameraAlive);
        m.apply(8 * S, Input::CameraAlive);
        let stop = m.apply(8 * S, Input::Tick);
        assert!(matches!(stop, Some(Action::Stop { complete: false, .. })), "{stop:?}");
        // The link is back: the poses held during the dropout (still "recording"), then
        // the user's stop pinch, seen by the server's detector, and its command.
        assert_eq!(m.apply(5 * S, Input::PoseFlag(true)), None);
        assert_eq!(m.apply(6 * S, Input::PoseFlag(true)), None);
        assert_eq!(m.apply(8 * S, Input::Pinch), None, "the stop pinch starts nothing");
        assert_eq!(m.apply(8 * S, Input::Command(ControlCommand::StopRecording)), None);
        assert_eq!(m.state(), RecState::Armed);
        // After it, the next pinch is a new take.
        assert_eq!(m.apply(9 * S, Input::PoseFlag(false)), None);
        assert!(matches!(m.apply(12 * S, Input::Pinch), Some(Action::Start { take: 2, .. })));
    }

    #[test]
    fn after_a_dropout_the_flag_going_off_and_the_pinch_are_one_late_stop() {
        let mut m = armed();
        m.apply(2 * S, Input::Pinch);
        let stop = m.apply(9 * S, Input::Tick);
        assert!(matches!(stop, Some(Action::Stop { complete: false, .. })), "{stop:?}");
        assert_eq!(m.apply(8 * S, Input::PoseFlag(true)), None);
        // The flag goes off with the stop command; the server's detector sees the pinch
        // when the fingers part, a little later.
        assert_eq!(m.apply(8 * S + S / 2, Input::PoseFlag(false)), None);
        assert_eq!(m.apply(8 * S + S * 7 / 10, Input::Pinch), None, "the same gesture");
        assert!(matches!(m.apply(15 * S, Input::Pinch), Some(Action::Start { take: 2, .. })));
    }

    #[test]
    fn a_headset_that_comes_recording_to_a_restarted_server_starts_nothing_until_its_stop() {
        // A fresh machine (the server restarted): the headset's context comes again, then
        // its poses, still in the take the old server was recording.
        let mut m = armed();
        m.apply(10 * S, Input::HeadsetSession);
        assert_eq!(m.apply(11 * S, Input::PoseFlag(true)), None, "not a take of its own");
        assert_eq!(m.apply(12 * S, Input::PoseFlag(true)), None);
        assert_eq!(m.state(), RecState::Armed);
        // The user's stop: the pinch, its command, the flag going off; one gesture.
        assert_eq!(m.apply(15 * S, Input::Pinch), None, "the stop pinch starts nothing");
        assert_eq!(m.apply(15 * S, Input::Command(ControlCommand::StopRecording)), None);
        assert_eq!(m.apply(15 * S + S / 2, Input::PoseFlag(false)), None);
        // The next take starts as any other.
        assert!(matches!(m.apply(19 * S, Input::Pinch), Some(Action::Start { take: 1, .. })));
        assert_eq!(m.apply(19 * S + S / 5, Input::PoseFlag(true)), None, "the same gesture");
        assert!(matches!(m.apply(25 * S, Input::Pinch), Some(Action::Stop { take: 1, .. })));
    }

    #[test]
    fn a_restarted_camera_ends_the_take_and_the_headsets_stop_starts_nothing() {
        let mut m = armed();
        m.apply(S, Input::PoseFlag(false));
        assert!(matches!(m.apply(2 * S, Input::Pinch), Some(Action::Start { take: 1, .. })));
        let stop = m.apply(4 * S, Input::CameraRestarted);
        assert_eq!(
            stop,
            Some(Action::Stop { take: 1, complete: false, trigger: Trigger::CameraRestart })
        );
        assert_eq!(m.apply(5 * S, Input::PoseFlag(true)), None, "still the ended take");
        assert_eq!(m.apply(8 * S, Input::Pinch), None, "the stop pinch starts nothing");
        assert_eq!(m.apply(8 * S + S / 2, Input::PoseFlag(false)), None);
        assert!(matches!(m.apply(12 * S, Input::Pinch), Some(Action::Start { take: 2, .. })));
        assert_eq!(m.apply(13 * S, Input::CameraRestarted).map(|_| ()), Some(()));
        assert_eq!(m.apply(14 * S, Input::CameraRestarted), None, "not recording");
    }

    #[test]
    fn a_take_past_the_longest_is_ended_and_its_stop_pinch_starts_nothing() {
        let mut m = armed_with(EpisodeConfig { max_take_ns: 10 * S, ..Default::default() });
        m.apply(S, Input::PoseFlag(false));
        assert!(matches!(m.apply(2 * S, Input::Pinch), Some(Action::Start { take: 1, .. })));
        for t in 2..=12 {
            m.apply(t * S, Input::HeadsetAlive);
            m.apply(t * S, Input::CameraAlive);
            assert_eq!(m.apply(t * S, Input::Tick), None, "{t} s: within the limit");
        }
        m.apply(13 * S, Input::HeadsetAlive);
        m.apply(13 * S, Input::CameraAlive);
        assert_eq!(
            m.apply(13 * S, Input::Tick),
            Some(Action::Stop { take: 1, complete: false, trigger: Trigger::TooLong })
        );
        assert_eq!(m.apply(14 * S, Input::PoseFlag(true)), None, "still the ended take");
        assert_eq!(m.apply(20 * S, Input::Pinch), None, "its stop pinch starts nothing");
        assert!(matches!(m.apply(25 * S, Input::Pinch), Some(Action::Start { take: 2, .. })));
    }

    #[test]
    fn after_a_dropout_a_start_command_starts_the_next_take() {
        let mut m = armed();
        m.apply(2 * S, Input::Pinch);
        let stop = m.apply(9 * S, Input::Tick);
        assert!(matches!(stop, Some(Action::Stop { complete: false, .. })), "{stop:?}");
        let start = m.apply(12 * S, Input::Command(ControlCommand::StartRecording));
        assert!(matches!(start, Some(Action::Start { take: 2, trigger: Trigger::Command, .. })));
    }
}
