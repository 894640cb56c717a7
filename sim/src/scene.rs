//! What the simulated camera sees: oriented boxes and capsules with materials and labels,
//! inside a room. All poses are in the simulator's world frame (right-handed, +x right,
//! +y down, +z forward, metres: Unity's world with y flipped; the floor is y = 0).

use nalgebra::Vector3;
use vrgps_geometry::{Iso3, Vec3};

/// What a pixel shows, for the ground-truth masks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Label {
    /// Walls, floor, ceiling.
    Room = 0,
    /// The table the object stands on.
    Table = 1,
    /// Other objects in the room.
    Clutter = 2,
    /// The object's static body.
    ObjectBase = 3,
    /// The object's moving part.
    ObjectPart = 4,
    /// The left hand.
    LeftHand = 5,
    /// The right hand.
    RightHand = 6,
    /// A calibration board.
    Board = 7,
}

impl Label {
    /// Whether the label belongs to the articulated object (its mask).
    pub fn is_object(self) -> bool {
        matches!(self, Label::ObjectBase | Label::ObjectPart)
    }

    /// Whether the label is a hand.
    pub fn is_hand(self) -> bool {
        matches!(self, Label::LeftHand | Label::RightHand)
    }
}

/// Surface appearance: a base colour modulated by a procedural texture.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Material {
    /// Linear RGB albedo in `[0, 1]`.
    pub albedo: [f32; 3],
    /// Texture cell size, metres (wood grain, cardboard, fabric...); 0 for a plain surface.
    pub texture_m: f32,
    /// Texture contrast in `[0, 1]`.
    pub contrast: f32,
    /// A chessboard instead: black and white squares of `texture_m`, aligned with the
    /// face's local axes and its centre on a square corner.
    pub checker: bool,
}

impl Material {
    /// A plain, untextured surface.
    pub fn plain(albedo: [f32; 3]) -> Self {
        Material { albedo, texture_m: 0.0, contrast: 0.0, checker: false }
    }
}

/// A shape in its own frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// A box centred on the origin with these half extents, metres.
    Box {
        /// Half extents along x, y, z.
        half: Vec3,
    },
    /// A capsule: the segment from `a` to `b` (in the parent frame) swept by a sphere.
    Capsule {
        /// Segment start.
        a: Vec3,
        /// Segment end.
        b: Vec3,
        /// Radius, metres.
        radius: f64,
    },
}

/// One renderable primitive.
#[derive(Debug, Clone, PartialEq)]
pub struct Primitive {
    /// `world_from_shape` (for capsules, the frame `a` and `b` are given in).
    pub world_from_shape: Iso3,
    /// The shape.
    pub shape: Shape,
    /// Its appearance.
    pub material: Material,
    /// Its mask label.
    pub label: Label,
}

/// The room: an axis-aligned box seen from inside.
#[derive(Debug, Clone, PartialEq)]
pub struct Room {
    /// Minimum corner (x, y = ceiling, z), metres.
    pub min: Vec3,
    /// Maximum corner (x, y = floor = 0, z), metres.
    pub max: Vec3,
    /// Walls.
    pub wall: Material,
    /// Floor.
    pub floor: Material,
}

/// Everything a camera sees at one instant.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// The room.
    pub room: Room,
    /// Boxes and capsules.
    pub primitives: Vec<Primitive>,
    /// Direction the light travels, world frame (unit).
    pub light_dir: Vec3,
}

impl Scene {
    /// A scene with just the room and a light from above and behind the viewer.
    pub fn empty(room: Room) -> Self {
        let light = Vector3::new(0.3, 1.0, 0.5);
        Scene { room, primitives: Vec::new(), light_dir: light / light.norm() }
    }
}
