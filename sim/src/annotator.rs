//! The simulated annotator: where the head and both hands truly are at any time of a
//! scripted session, the joint state of the object, and when commands and axis points are
//! given.
//!
//! A session is `takes` takes of [`TAKE_S`] seconds, one view each. Within a take (local
//! time τ): the head moves to the view (0–1 s), the other hand pinches to start recording
//! (2.4–2.8 s, command at 2.6 s), the interacting hand reaches for the part (3.0–3.6 s),
//! opens it from closed to open (3.6–7.6 s), lets go (7.6–8.2 s), and the other hand
//! pinches to stop (8.4–8.8 s, command at 8.6 s). q1 and q2 are placed once, in the first
//! take, before the first recording.

use vrgps_geometry::{Iso3, Point3, UnitQuat, Vec3};
use vrgps_protocol::{AxisPoint, ControlCommand, Handedness};

use crate::camera_looking_at;
use crate::hands::HandPose;
use crate::objects::Articulated;
use crate::rng::Rng;

/// Length of one take, seconds.
pub const TAKE_S: f64 = 9.0;
/// Take-local time of the start command, seconds.
pub const START_S: f64 = 2.6;
/// Take-local time of the stop command, seconds.
pub const STOP_S: f64 = 8.6;

/// The true state at one instant.
#[derive(Debug, Clone, PartialEq)]
pub struct TrueState {
    /// Session time, seconds.
    pub t_s: f64,
    /// Take index.
    pub take: u32,
    /// `world_from_head` (head frame: +x right, +y down, +z forward).
    pub world_from_head: Iso3,
    /// `world_from_camera` through the bracket.
    pub world_from_camera: Iso3,
    /// Joint state of the object.
    pub joint_q: f64,
    /// Left and right hands.
    pub hands: [HandPose; 2],
    /// A take is being recorded.
    pub recording: bool,
    /// The interacting hand holds the part (its pinch point is on the contact point).
    pub contact: bool,
}

/// A scripted annotator for one object.
#[derive(Debug, Clone)]
pub struct Annotator {
    /// The object.
    pub object: Articulated,
    /// The hand that touches the object.
    pub interacting: Handedness,
    /// `head_from_camera`: the bracket (the inverse of the calibration's
    /// `camera_from_headset`).
    pub head_from_camera: Iso3,
    /// Number of takes (views).
    pub takes: u32,
    /// Where the annotator put q1 and q2 (true axis plus placement error), world frame.
    pub placed: [Point3; 2],
    /// Amplitude of the head's natural turning (yaw; pitch is 0.6 of it), radians: people
    /// glance between the object and their hand. 0 holds the head still.
    pub head_sway_rad: f64,
    /// Whether the other hand crosses in front of the object while the part is opened
    /// (5.0–6.4 s of each take), as it does when an annotator steadies themself or points.
    pub other_hand_crosses: bool,
    views: Vec<Iso3>,
}

fn smoothstep(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

/// 0 before `a`, rising to 1 by `a + 0.15`, falling back to 0 by `b`.
fn bump(t: f64, a: f64, b: f64) -> f64 {
    smoothstep((t - a) / 0.15).min(smoothstep((b - t) / 0.15))
}

fn interpolate(a: &Iso3, b: &Iso3, s: f64) -> Iso3 {
    let t = a.translation.vector.lerp(&b.translation.vector, s);
    let r = a.rotation.slerp(&b.rotation, s);
    Iso3::from_parts(t.into(), r)
}

impl Annotator {
    /// An annotator for `object`, with the bracket `head_from_camera`, `takes` views and q1,
    /// q2 placed with a 3-D RMS error of `placement_error_m`.
    pub fn new(
        object: Articulated,
        interacting: Handedness,
        head_from_camera: Iso3,
        takes: u32,
        placement_error_m: f64,
        seed: u64,
    ) -> Self {
        let mut rng = Rng::new(seed, 31);
        let truth = object.gps(object.range.0);
        let sigma = placement_error_m / 3f64.sqrt();
        let mut err = || Vec3::new(rng.normal(), rng.normal(), rng.normal()) * sigma;
        let placed = [truth.q1 + err(), truth.q2 + err()];
        let takes = takes.max(1);
        let views = (0..takes)
            .map(|k| {
                let azimuth = if takes == 1 {
                    0.0
                } else {
                    -0.45 + 0.9 * f64::from(k) / f64::from(takes - 1)
                };
                // 30° above horizontal, far enough back to keep part, axis and hand in view.
                let (eye, centre) = object.framing_view(azimuth, 0.52);
                let world_from_camera = camera_looking_at(&eye, &centre)
                    .unwrap_or_else(|| Iso3::translation(eye.x, eye.y, eye.z));
                world_from_camera * head_from_camera.inverse()
            })
            .collect();
        Annotator {
            object,
            interacting,
            head_from_camera,
            takes,
            placed,
            views,
            head_sway_rad: 0.0,
            other_hand_crosses: false,
        }
    }

    /// Length of the session, seconds.
    pub fn duration_s(&self) -> f64 {
        f64::from(self.takes) * TAKE_S
    }

    /// The scripted commands with their session times, in order.
    pub fn commands(&self, object_id: &str) -> Vec<(f64, ControlCommand)> {
        let mut out = vec![(
            0.2,
            ControlCommand::SelectObject {
                object_id: object_id.to_owned(),
                part_class: self.object.class,
            },
        )];
        for k in 0..self.takes {
            let t0 = f64::from(k) * TAKE_S;
            out.push((t0 + 0.3, ControlCommand::SetView { view_index: k as u16 }));
            out.push((t0 + START_S, ControlCommand::StartRecording));
            out.push((t0 + STOP_S, ControlCommand::StopRecording));
        }
        out
    }

    /// When q1 and q2 are placed, and where (world frame).
    pub fn placements(&self) -> [(f64, AxisPoint, Point3); 2] {
        [(1.2, AxisPoint::Q1, self.placed[0]), (1.8, AxisPoint::Q2, self.placed[1])]
    }

    fn rest_pose(&self, side: Handedness, world_from_head: &Iso3) -> Iso3 {
        let s = if side == self.interacting { 1.0 } else { -1.0 };
        let lateral = if self.interacting == Handedness::Right { s } else { -s };
        // Low and in front of the body, palm down, fingers forward.
        world_from_head
            * Iso3::from_parts(
                nalgebra::Translation3::new(lateral * 0.2, 0.38, 0.25),
                UnitQuat::from_axis_angle(&Vec3::x_axis(), 0.5),
            )
    }

    fn grasp_pose(&self, hand: &HandPose, world_from_head: &Iso3, contact: &Point3) -> Iso3 {
        let eye = world_from_head.translation.vector;
        let z = (contact.coords - eye).try_normalize(1e-9).unwrap_or_else(Vec3::z);
        let down = Vec3::y();
        let x = down.cross(&z).try_normalize(1e-6).unwrap_or_else(Vec3::x);
        let y = z.cross(&x);
        let rotation =
            UnitQuat::from_rotation_matrix(&nalgebra::Rotation3::from_basis_unchecked(&[x, y, z]));
        let mid = HandPose { pinch: 1.0, ..*hand }.pinch_point_local();
        let position = contact.coords - rotation * mid.coords;
        Iso3::from_parts(position.into(), rotation)
    }

    /// The true state at session time `t_s`.
    pub fn state(&self, t_s: f64) -> TrueState {
        let t_s = t_s.clamp(0.0, self.duration_s());
        let take = ((t_s / TAKE_S) as u32).min(self.takes - 1);
        let tau = t_s - f64::from(take) * TAKE_S;
        let view = &self.views[take as usize];
        let previous = &self.views[take.saturating_sub(1) as usize];
        let mut world_from_head = interpolate(previous, view, smoothstep(tau));
        // A little natural sway of the head, centimetres.
        let sway = Vec3::new(
            0.008 * (1.3 * t_s).sin(),
            0.005 * (0.9 * t_s).sin(),
            0.006 * (1.1 * t_s).cos(),
        );
        world_from_head.translation.vector += sway;
        // And natural turning: yaw at 0.4 Hz, pitch at 0.55 Hz (head frame: y down, x right).
        let yaw = self.head_sway_rad * (std::f64::consts::TAU * 0.4 * t_s).sin();
        let pitch = 0.6 * self.head_sway_rad * (std::f64::consts::TAU * 0.55 * t_s + 1.0).sin();
        world_from_head.rotation = world_from_head.rotation
            * UnitQuat::from_axis_angle(&Vec3::y_axis(), yaw)
            * UnitQuat::from_axis_angle(&Vec3::x_axis(), pitch);
        let (lo, hi) = self.object.range;
        let joint_q = lo + (hi - lo) * smoothstep((tau - 3.6) / 4.0);
        let contact = self.object.gps(joint_q).m;

        let mut holds = false;
        let hands = [Handedness::Left, Handedness::Right].map(|side| {
            let rest = self.rest_pose(side, &world_from_head);
            let mut hand = HandPose { side, world_from_wrist: rest, curl: 0.3, pinch: 0.0 };
            if side == self.interacting {
                let grasp = self.grasp_pose(&hand, &world_from_head, &contact);
                let (reach, hold) =
                    (smoothstep((tau - 3.0) / 0.6), 1.0 - smoothstep((tau - 7.6) / 0.6));
                let s = reach.min(hold);
                holds = s >= 1.0;
                hand.world_from_wrist = interpolate(&rest, &grasp, s);
                hand.pinch = s;
            } else {
                hand.pinch = bump(tau, 2.4, 2.8).max(bump(tau, 8.4, 8.8));
                if self.other_hand_crosses {
                    // Out to a point between the eyes and the moving part's middle where it
                    // is now (an open drawer or door stands nearer the eyes than a closed
                    // one: a hand aimed at the closed part's middle went into it), and back.
                    let centre = self.object.world_from_part(joint_q)
                        * Point3::from(self.object.part_centre)
                        + Vec3::new(0.0, -0.03, 0.0);
                    let eye = Point3::from(world_from_head.translation.vector);
                    let over = eye + (centre - eye) * 0.72;
                    let palm_down = UnitQuat::from_axis_angle(&Vec3::x_axis(), 0.4);
                    let across = Iso3::from_parts(
                        nalgebra::Translation3::from(
                            over.coords - palm_down * Vec3::new(0.0, 0.0, 0.09),
                        ),
                        world_from_head.rotation * palm_down,
                    );
                    let s = smoothstep((tau - 5.0) / 0.5).min(1.0 - smoothstep((tau - 5.9) / 0.5));
                    hand.world_from_wrist = interpolate(&rest, &across, s);
                }
            }
            hand
        });
        TrueState {
            t_s,
            take,
            world_from_head,
            world_from_camera: world_from_head * self.head_from_camera,
            joint_q,
            hands,
            recording: (START_S..STOP_S).contains(&tau),
            contact: holds,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vrgps_protocol::PartClass;

    fn annotator() -> Annotator {
        let object = Articulated::generate(PartClass::Door, 4);
        Annotator::new(object, Handedness::Right, Iso3::translation(0.0, -0.06, 0.03), 2, 0.005, 4)
    }

    #[test]
    fn while_opening_the_pinch_point_is_on_the_contact_point() {
        let a = annotator();
        for t in [4.0, 5.5, 7.0, TAKE_S + 5.0] {
            let s = a.state(t);
            let right = &s.hands[1];
            let mid = right.world_from_wrist * right.pinch_point_local();
            let contact = a.object.gps(s.joint_q).m;
            assert!((mid - contact).norm() < 1e-9, "t = {t}");
            assert!(s.recording);
        }
        let (lo, hi) = a.object.range;
        assert!(
            (a.state(3.0).joint_q - lo).abs() < 1e-12 && (a.state(8.0).joint_q - hi).abs() < 1e-12
        );
    }

    #[test]
    fn the_other_hand_pinches_at_start_and_stop() {
        let a = annotator();
        assert!(a.state(START_S).hands[0].pinch > 0.99);
        assert!(a.state(STOP_S).hands[0].pinch > 0.99);
        assert!(a.state(5.0).hands[0].pinch < 1e-9);
        assert!(!a.state(2.0).recording && !a.state(8.7).recording);
        let commands = a.commands("door-0004");
        assert_eq!(
            commands.iter().filter(|(_, c)| *c == ControlCommand::StartRecording).count(),
            2
        );
    }

    #[test]
    fn the_placed_points_are_near_the_true_axis() {
        let a = annotator();
        let truth = a.object.gps(a.object.range.0);
        let e1 = (a.placed[0] - truth.q1).norm();
        let e2 = (a.placed[1] - truth.q2).norm();
        assert!(e1 > 0.0 && e1 < 0.025 && e2 > 0.0 && e2 < 0.025, "{e1} {e2}");
    }
}
