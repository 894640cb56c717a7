//! Hand tracking as a headset's tracker errs: a slowly varying error of the whole hand, a
//! per-finger error that grows towards the fingertips, per-joint jitter, fingers frozen
//! (reported where they were last seen, not tracked) while the object or the other hand
//! hides them from the headset, the whole hand lost when most of it is hidden or at random
//! dropouts, and the pinch strength computed from the reported tips as the runtime does.
//!
//! Sans-IO: [`HandTracker::report`] is a pure function of its state, the true hands, the
//! occluders and the random stream. The session turns its output into protocol messages.
//! The magnitudes are in [`TrackerConfig`] and `docs/sim-config.toml`, with their sources.

use serde::{Deserialize, Serialize};
use vrgps_geometry::{Point3, UnitQuat, Vec3};
use vrgps_protocol::{INDEX_TIP, JOINT_COUNT, THUMB_TIP, joint_flags};

use crate::hands::HandPose;
use crate::rng::Rng;
use crate::scene::Primitive;

/// The tracker's error model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackerConfig {
    /// RMS (3D) of the slowly varying error every joint of a hand shares, metres.
    pub hand_error_m: f64,
    /// RMS (3D) of a finger's own slowly varying error at its tip, metres; it falls to a
    /// fifth at the thumb's metacarpal and to nothing at the other metacarpals.
    pub fingertip_error_m: f64,
    /// Correlation time of both slowly varying errors, seconds.
    pub error_correlation_s: f64,
    /// RMS (3D) of each joint's frame-to-frame jitter, metres.
    pub jitter_m: f64,
    /// A finger with at least this share of its joints hidden from the headset is frozen.
    pub finger_hidden_share: f64,
    /// A hand with at least this share of its joints hidden is lost (not tracked).
    pub hand_hidden_share: f64,
    /// Random whole-hand dropouts per second and hand.
    pub dropout_per_s: f64,
    /// Length range of a random dropout, seconds.
    pub dropout_s: (f64, f64),
}

impl Default for TrackerConfig {
    fn default() -> Self {
        TrackerConfig {
            hand_error_m: 0.008,
            fingertip_error_m: 0.008,
            error_correlation_s: 0.2,
            jitter_m: 0.002,
            finger_hidden_share: 0.5,
            hand_hidden_share: 0.5,
            dropout_per_s: 0.05,
            dropout_s: (0.15, 0.5),
        }
    }
}

/// The joints of each finger in OpenXR order, palm side first, with the share of the
/// finger's own error each carries.
const FINGERS: [&[(usize, f64)]; 5] = [
    &[(2, 0.2), (3, 0.5), (4, 0.8), (5, 1.0)],
    &[(6, 0.0), (7, 0.35), (8, 0.6), (9, 0.85), (10, 1.0)],
    &[(11, 0.0), (12, 0.35), (13, 0.6), (14, 0.85), (15, 1.0)],
    &[(16, 0.0), (17, 0.35), (18, 0.6), (19, 0.85), (20, 1.0)],
    &[(21, 0.0), (22, 0.35), (23, 0.6), (24, 0.85), (25, 1.0)],
];

/// One reported joint, world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReportedJoint {
    /// Position, metres.
    pub position: Point3,
    /// Orientation.
    pub rotation: UnitQuat,
    /// Radius, metres.
    pub radius: f64,
    /// `joint_flags` bits: valid always; tracked only while seen.
    pub flags: u8,
}

/// One reported hand.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportedHand {
    /// Whether the runtime tracks the hand at all.
    pub tracked: bool,
    /// The runtime's confidence, 0 to 1.
    pub confidence: f32,
    /// Pinch strength from the reported thumb and index tips (XR Hands' finger-shape rule
    /// on OpenXR: 1 at a 10 mm tip gap, 0 at 45 mm).
    pub pinch_strength: f32,
    /// The 26 joints (meaningless when not tracked).
    pub joints: [ReportedJoint; JOINT_COUNT],
    /// How many fingers are frozen.
    pub frozen_fingers: u32,
    /// Share of the joints hidden from the headset.
    pub hidden_share: f64,
}

#[derive(Debug, Clone, Default)]
struct HandState {
    hand_error: Vec3,
    finger_error: [Vec3; 5],
    /// Where each frozen finger's joints were last reported, in the reported wrist's frame.
    frozen: [Option<Vec<Point3>>; 5],
    /// Last reported wrist-frame positions of every joint.
    last_local: Option<Vec<Point3>>,
    dropout_until_s: f64,
}

/// The tracker of both hands.
#[derive(Debug, Clone)]
pub struct HandTracker {
    config: TrackerConfig,
    rate_hz: f64,
    hands: [HandState; 2],
}

fn gauss(rng: &mut Rng, sigma: f64) -> Vec3 {
    Vec3::new(rng.normal(), rng.normal(), rng.normal()) * sigma
}

/// XR Hands' finger-shape pinch for a thumb–index tip gap on OpenXR.
pub fn finger_shape_pinch(gap_m: f64) -> f64 {
    ((0.045 - gap_m) / (0.045 - 0.010)).clamp(0.0, 1.0)
}

impl HandTracker {
    /// A tracker reporting at `rate_hz`.
    pub fn new(config: TrackerConfig, rate_hz: f64) -> Self {
        HandTracker { config, rate_hz, hands: [HandState::default(), HandState::default()] }
    }

    /// The two hands as reported at session time `t_s`, from the true hands (already
    /// delayed by the caller), seen from `eye` (the headset's cameras), with `occluders`
    /// (the object) able to hide joints; each hand also hides the other.
    pub fn report(
        &mut self,
        t_s: f64,
        truth: &[HandPose; 2],
        eye: &Point3,
        occluders: &[Primitive],
        skin: crate::scene::Material,
        rng: &mut Rng,
    ) -> [ReportedHand; 2] {
        let c = &self.config;
        let alpha = (-1.0 / (self.rate_hz * c.error_correlation_s)).exp();
        let keep = (1.0 - alpha * alpha).sqrt();
        let hand_sigma = c.hand_error_m / 3f64.sqrt();
        let finger_sigma = c.fingertip_error_m / 3f64.sqrt();
        let jitter_sigma = c.jitter_m / 3f64.sqrt();
        let joints = [truth[0].joints(), truth[1].joints()];
        let hand_prims = [truth[0].primitives(skin), truth[1].primitives(skin)];
        let mut out: Vec<ReportedHand> = Vec::with_capacity(2);
        for k in 0..2 {
            let st = &mut self.hands[k];
            st.hand_error = st.hand_error * alpha + gauss(rng, hand_sigma) * keep;
            for e in &mut st.finger_error {
                *e = *e * alpha + gauss(rng, finger_sigma) * keep;
            }
            // Touching tips are reported touching: a tracker's hand model keeps the contact,
            // so the thumb's own error follows the index's as the pinch closes.
            let pinch = truth[k].pinch.clamp(0.0, 1.0);
            let thumb = st.finger_error[0] * (1.0 - pinch) + st.finger_error[1] * pinch;
            st.finger_error[0] = thumb;
            // Which joints the headset cannot see.
            let hidden: Vec<bool> = joints[k]
                .iter()
                .map(|j| {
                    let to = j.position - eye;
                    let dist = to.norm();
                    let Some(dir) = to.try_normalize(1e-9) else { return false };
                    let reach = dist - j.radius - 0.005;
                    occluders
                        .iter()
                        .chain(&hand_prims[1 - k])
                        .any(|p| p.ray_distance(eye, &dir).is_some_and(|d| d < reach))
                })
                .collect();
            let hidden_share = hidden.iter().filter(|h| **h).count() as f64 / JOINT_COUNT as f64;
            if st.dropout_until_s <= t_s && rng.unit() < c.dropout_per_s / self.rate_hz {
                st.dropout_until_s = t_s + rng.range(c.dropout_s.0, c.dropout_s.1);
            }
            let lost = hidden_share >= c.hand_hidden_share || t_s < st.dropout_until_s;
            let wrist = truth[k].world_from_wrist;
            if lost {
                st.frozen = Default::default();
                st.last_local = None;
                out.push(ReportedHand {
                    tracked: false,
                    confidence: 0.0,
                    pinch_strength: 0.0,
                    joints: [ReportedJoint {
                        position: Point3::origin(),
                        rotation: UnitQuat::identity(),
                        radius: 0.0,
                        flags: 0,
                    }; JOINT_COUNT],
                    frozen_fingers: 0,
                    hidden_share,
                });
                continue;
            }
            let mut reported: [ReportedJoint; JOINT_COUNT] = std::array::from_fn(|i| {
                let j = &joints[k][i];
                ReportedJoint {
                    position: j.position + st.hand_error + gauss(rng, jitter_sigma),
                    rotation: j.rotation,
                    radius: j.radius,
                    flags: joint_flags::ALL,
                }
            });
            for (f, finger) in FINGERS.iter().enumerate() {
                for &(i, share) in finger.iter() {
                    reported[i].position += st.finger_error[f] * share;
                }
            }
            // The reported wrist frame: the true wrist's rotation at the reported wrist.
            let mut reported_wrist = wrist;
            reported_wrist.translation.vector = reported[1].position.coords;
            let inverse = reported_wrist.inverse();
            let mut frozen_fingers = 0;
            for (f, finger) in FINGERS.iter().enumerate() {
                let seen_joints = &finger[usize::from(f != 0)..];
                let share = seen_joints.iter().filter(|(i, _)| hidden[*i]).count() as f64
                    / seen_joints.len() as f64;
                if share >= c.finger_hidden_share {
                    if st.frozen[f].is_none() {
                        // Frozen where it was last reported (or where it is now, if never).
                        st.frozen[f] = Some(
                            finger
                                .iter()
                                .map(|&(i, _)| {
                                    st.last_local
                                        .as_ref()
                                        .map_or(inverse * reported[i].position, |l| l[i])
                                })
                                .collect(),
                        );
                    }
                    if let Some(frozen) = &st.frozen[f] {
                        for (&(i, _), local) in finger.iter().zip(frozen) {
                            reported[i].position = reported_wrist * local;
                            reported[i].flags =
                                joint_flags::POSITION_VALID | joint_flags::ORIENTATION_VALID;
                        }
                    }
                    frozen_fingers += 1;
                } else {
                    st.frozen[f] = None;
                }
            }
            st.last_local = Some(reported.iter().map(|j| inverse * j.position).collect());
            let gap = (reported[THUMB_TIP].position - reported[INDEX_TIP].position).norm();
            out.push(ReportedHand {
                tracked: true,
                confidence: (0.9 - 0.8 * hidden_share).clamp(0.1, 0.9) as f32,
                pinch_strength: finger_shape_pinch(gap) as f32,
                joints: reported,
                frozen_fingers,
                hidden_share,
            });
        }
        let second = out.pop().expect("two hands");
        let first = out.pop().expect("two hands");
        [first, second]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{Label, Material, Shape};
    use vrgps_geometry::Iso3;
    use vrgps_protocol::Handedness;

    fn hands(pinch: f64) -> [HandPose; 2] {
        let at = |x: f64| Iso3::translation(x, -1.0, 0.5);
        [
            HandPose { side: Handedness::Left, world_from_wrist: at(-0.2), curl: 0.3, pinch },
            HandPose { side: Handedness::Right, world_from_wrist: at(0.2), curl: 0.3, pinch },
        ]
    }

    fn errors(
        config: TrackerConfig,
        occluders: &[Primitive],
    ) -> (Vec<f64>, Vec<f64>, Vec<ReportedHand>) {
        let mut tracker = HandTracker::new(config, 30.0);
        let mut rng = Rng::new(4, 9);
        let truth = hands(0.0);
        let eye = Point3::new(0.0, -1.5, 0.0);
        let (mut wrist, mut tip, mut last) = (Vec::new(), Vec::new(), Vec::new());
        for n in 0..3000 {
            let r = tracker.report(
                f64::from(n) / 30.0,
                &truth,
                &eye,
                occluders,
                Material::plain([0.8, 0.6, 0.5]),
                &mut rng,
            );
            for (k, hand) in r.iter().enumerate() {
                if hand.tracked {
                    let j = truth[k].joints();
                    wrist.push((hand.joints[1].position - j[1].position).norm());
                    tip.push((hand.joints[INDEX_TIP].position - j[INDEX_TIP].position).norm());
                }
            }
            last = r.to_vec();
        }
        (wrist, tip, last)
    }

    fn mean(v: &[f64]) -> f64 {
        v.iter().sum::<f64>() / v.len() as f64
    }

    #[test]
    fn fingertips_err_most_and_as_much_as_measured() {
        let (wrist, tip, _) = errors(TrackerConfig::default(), &[]);
        // Abdlkarim et al. (2023): 1.1 cm mean fingertip error on a Quest 2.
        assert!((0.009..0.013).contains(&mean(&tip)), "tip {}", mean(&tip));
        assert!(mean(&wrist) < 0.8 * mean(&tip), "wrist {} tip {}", mean(&wrist), mean(&tip));
    }

    #[test]
    fn a_pinch_is_reported_as_one_and_an_open_hand_as_none() {
        let mut tracker = HandTracker::new(TrackerConfig::default(), 30.0);
        let mut rng = Rng::new(1, 2);
        let eye = Point3::new(0.0, -1.5, 0.0);
        let skin = Material::plain([0.8, 0.6, 0.5]);
        let (mut closed, mut open) = (0, 0);
        for n in 0..300 {
            let t = f64::from(n) / 30.0;
            let p = tracker.report(t, &hands(1.0), &eye, &[], skin, &mut rng);
            closed += p.iter().filter(|h| h.tracked && h.pinch_strength >= 0.8).count();
            let o = tracker.report(t, &hands(0.0), &eye, &[], skin, &mut rng);
            open += o.iter().filter(|h| h.tracked && h.pinch_strength >= 0.8).count();
        }
        assert!(closed > 560, "closed {closed} of 600");
        assert_eq!(open, 0);
    }

    #[test]
    fn a_hidden_hand_is_lost_and_a_hidden_finger_frozen() {
        let wall = |x: f64, half: Vec3| Primitive {
            world_from_shape: Iso3::translation(x, -1.2, 0.25),
            shape: Shape::Box { half },
            material: Material::plain([0.5; 3]),
            label: Label::ObjectBase,
        };
        // A wall in front of the left hand hides all of it.
        let config = TrackerConfig { dropout_per_s: 0.0, ..TrackerConfig::default() };
        let (_, _, last) = errors(config.clone(), &[wall(-0.2, Vec3::new(0.2, 0.3, 0.01))]);
        assert!(!last[0].tracked && last[1].tracked, "{:?}", (last[0].tracked, last[1].tracked));
        assert!(last[1].joints.iter().all(|j| j.flags == joint_flags::ALL));
        // A thin post hides part of the right hand: some finger is frozen, not tracked.
        let (_, _, last) = errors(config, &[wall(0.065, Vec3::new(0.012, 0.3, 0.01))]);
        assert!(last[1].tracked);
        assert!(last[1].frozen_fingers > 0, "{}", last[1].hidden_share);
        assert!(last[1].joints.iter().any(|j| j.flags & joint_flags::POSITION_TRACKED == 0));
    }
}
