//! A calibration session: a chessboard stands on the table, and the annotator holds the
//! headset still at 20 poses around it, with wide rotations about all three axes, one
//! second each, as the headset–camera calibration needs.

use nalgebra::Translation3;
use vrgps_geometry::{Iso3, Point3, UnitQuat, Vec3};
use vrgps_protocol::Handedness;

use crate::annotator::TrueState;
use crate::camera_looking_at;
use crate::hands::HandPose;
use crate::objects::TABLE_TOP_M;
use crate::rng::Rng;
use crate::scene::{Label, Material, Primitive, Shape};

/// Seconds the headset is held still at each pose.
pub const HOLD_S: f64 = 1.0;
/// Seconds to move between poses.
pub const MOVE_S: f64 = 0.5;
/// Number of still poses.
pub const POSES: usize = 20;

/// A chessboard: `squares.0 × squares.1` squares of `square_m`, printed on its −z face.
#[derive(Debug, Clone, PartialEq)]
pub struct Board {
    /// Squares along x and y (both even, so the centre is a square corner).
    pub squares: (u32, u32),
    /// Square size, metres.
    pub square_m: f64,
    /// `world_from_board` (board centre; +x, +y along the rows and columns).
    pub world_from_board: Iso3,
}

const THICKNESS_M: f64 = 0.004;

impl Board {
    /// A 10 × 8 board of 30 mm squares on the table, leaning back 30° towards the viewer.
    pub fn on_table() -> Board {
        let square_m = 0.03;
        let half_height = 4.0 * square_m;
        let lean: f64 = 0.5;
        Board {
            squares: (10, 8),
            square_m,
            world_from_board: Iso3::from_parts(
                Translation3::new(0.0, -TABLE_TOP_M - half_height * lean.cos(), 0.55),
                UnitQuat::from_axis_angle(&Vec3::x_axis(), -lean),
            ),
        }
    }

    /// The inner corners (the points a chessboard detector finds), world frame, row-major.
    pub fn inner_corners(&self) -> Vec<Point3> {
        let (nx, ny) = self.squares;
        let (x0, y0) = (-f64::from(nx) / 2.0 * self.square_m, -f64::from(ny) / 2.0 * self.square_m);
        (1..ny)
            .flat_map(|j| (1..nx).map(move |i| (i, j)))
            .map(|(i, j)| {
                let local = Point3::new(
                    x0 + f64::from(i) * self.square_m,
                    y0 + f64::from(j) * self.square_m,
                    -THICKNESS_M / 2.0,
                );
                self.world_from_board * local
            })
            .collect()
    }

    /// The board as primitives: the printed pattern, and the white plate it is glued to,
    /// one square wider on every side (the quiet zone a chessboard detector needs) and
    /// 1 mm behind the print.
    pub fn primitives(&self) -> [Primitive; 2] {
        let (nx, ny) = self.squares;
        let plate = Primitive {
            world_from_shape: self.world_from_board * Iso3::translation(0.0, 0.0, 0.001),
            shape: Shape::Box {
                half: Vec3::new(
                    (f64::from(nx) / 2.0 + 1.0) * self.square_m,
                    (f64::from(ny) / 2.0 + 1.0) * self.square_m,
                    THICKNESS_M / 2.0,
                ),
            },
            material: Material::plain([0.92, 0.92, 0.9]),
            label: Label::Board,
        };
        [self.pattern(), plate]
    }

    fn pattern(&self) -> Primitive {
        let (nx, ny) = self.squares;
        Primitive {
            world_from_shape: self.world_from_board,
            shape: Shape::Box {
                half: Vec3::new(
                    f64::from(nx) * self.square_m / 2.0,
                    f64::from(ny) * self.square_m / 2.0,
                    THICKNESS_M / 2.0,
                ),
            },
            material: Material {
                albedo: [0.92, 0.92, 0.9],
                texture_m: self.square_m as f32,
                contrast: 0.0,
                checker: true,
                depth_return: 1.0,
            },
            label: Label::Board,
        }
    }
}

/// The headset's still poses around the board.
#[derive(Debug, Clone)]
pub struct CalibrationScript {
    /// The board.
    pub board: Board,
    /// `head_from_camera`: the bracket.
    pub head_from_camera: Iso3,
    /// `world_from_head` at each still pose.
    pub poses: Vec<Iso3>,
}

impl CalibrationScript {
    /// 20 poses from `seed`: 0.45–0.75 m from the board, azimuth ±35°, elevation 20–55°,
    /// roll ±25° about the view axis.
    pub fn new(head_from_camera: Iso3, seed: u64) -> Self {
        let board = Board::on_table();
        let mut rng = Rng::new(seed, 61);
        let centre = board.world_from_board * Point3::origin();
        let normal = board.world_from_board.rotation * -Vec3::z();
        let poses = (0..POSES)
            .map(|k| {
                let azimuth = -0.6 + 1.2 * (k as f64 + rng.unit()) / POSES as f64;
                let elevation = rng.range(0.35, 0.95);
                let distance = rng.range(0.45, 0.75);
                let roll = rng.range(-0.45, 0.45);
                let dir = Vec3::new(
                    azimuth.sin() * elevation.cos(),
                    -elevation.sin(),
                    -azimuth.cos() * elevation.cos(),
                );
                // Stay on the printed side of the board.
                let dir = if dir.dot(&normal) < 0.2 { (dir + normal).normalize() } else { dir };
                let eye = centre + dir * distance;
                let look = camera_looking_at(&eye, &centre)
                    .unwrap_or_else(|| Iso3::translation(eye.x, eye.y, eye.z));
                let world_from_camera = look * Iso3::rotation(Vec3::z() * roll);
                world_from_camera * head_from_camera.inverse()
            })
            .collect();
        CalibrationScript { board, head_from_camera, poses }
    }

    /// Length of the session, seconds.
    pub fn duration_s(&self) -> f64 {
        POSES as f64 * (HOLD_S + MOVE_S)
    }

    /// Whether the headset is held still at `t_s`, and at which pose.
    pub fn still_pose(&self, t_s: f64) -> Option<usize> {
        let k = (t_s / (HOLD_S + MOVE_S)) as usize;
        let tau = t_s - k as f64 * (HOLD_S + MOVE_S);
        (k < POSES && tau < HOLD_S).then_some(k)
    }

    /// The true state at `t_s`: still, or moving to the next pose; hands resting out of view.
    pub fn state(&self, t_s: f64) -> TrueState {
        let t_s = t_s.clamp(0.0, self.duration_s());
        let k = ((t_s / (HOLD_S + MOVE_S)) as usize).min(POSES - 1);
        let tau = t_s - k as f64 * (HOLD_S + MOVE_S);
        let here = &self.poses[k];
        let world_from_head = if tau <= HOLD_S || k + 1 == POSES {
            *here
        } else {
            let s = (tau - HOLD_S) / MOVE_S;
            let next = &self.poses[k + 1];
            Iso3::from_parts(
                here.translation.vector.lerp(&next.translation.vector, s).into(),
                here.rotation.slerp(&next.rotation, s),
            )
        };
        let hands = [Handedness::Left, Handedness::Right].map(|side| {
            let x = if side == Handedness::Left { -0.25 } else { 0.25 };
            HandPose {
                side,
                world_from_wrist: world_from_head * Iso3::translation(x, 0.5, 0.1),
                curl: 0.4,
                pinch: 0.0,
            }
        });
        TrueState {
            t_s,
            take: k as u32,
            world_from_head,
            world_from_camera: world_from_head * self.head_from_camera,
            joint_q: 0.0,
            hands,
            recording: false,
            contact: false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn poses_are_still_distinct_and_widely_rotated() {
        let script = CalibrationScript::new(Iso3::translation(0.0, -0.06, 0.03), 1);
        assert_eq!(script.poses.len(), POSES);
        assert_eq!(script.still_pose(0.5), Some(0));
        assert_eq!(script.still_pose(1.2), None);
        assert_eq!(script.state(0.1).world_from_head, script.state(0.9).world_from_head);
        // Rotations between poses span well over 20° about more than one axis.
        let mut max_angle: f64 = 0.0;
        let mut axes = Vec::new();
        for a in &script.poses {
            for b in &script.poses {
                let rel = a.rotation.inverse() * b.rotation;
                max_angle = max_angle.max(rel.angle());
                if let Some(axis) = rel.axis() {
                    axes.push(axis.into_inner());
                }
            }
        }
        assert!(max_angle > 0.6, "{max_angle}");
        let spread = axes.iter().map(|a| a.x.abs()).fold(0.0, f64::max) > 0.5
            && axes.iter().map(|a| a.y.abs()).fold(0.0, f64::max) > 0.5;
        assert!(spread, "rotations about at least two axes");
        assert_eq!(script.board.inner_corners().len(), 9 * 7);
    }
}
