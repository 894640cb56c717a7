//! What the simulated camera sees: oriented boxes and capsules with materials and labels,
//! inside a room. All poses are in the simulator's world frame (right-handed, +x right,
//! +y down, +z forward, metres: Unity's world with y flipped; the floor is y = 0).

use nalgebra::Vector3;
use vrgps_geometry::{Iso3, Point3, Vec3};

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
    /// Share of the surface's pixels a D435 gets depth on where the renderer models
    /// material failures: 1 for matte surfaces; lower for dark (the IR pattern is absorbed),
    /// specular (reflected away) and transparent ones (seen through).
    pub depth_return: f32,
}

impl Material {
    /// A plain, untextured surface.
    pub fn plain(albedo: [f32; 3]) -> Self {
        Material { albedo, texture_m: 0.0, contrast: 0.0, checker: false, depth_return: 1.0 }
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
    /// A cylinder with flat caps about the frame's y axis, centred on the origin (a
    /// bucket's or a kettle's body).
    Cylinder {
        /// Half its height along y, metres.
        half_height: f64,
        /// Its radius, metres.
        radius: f64,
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

impl Primitive {
    /// The distance along the ray from `origin` in unit direction `dir` (world frame) to
    /// the first point of this primitive, if the ray meets it in front of the origin: the
    /// occlusion test of the hand tracker, a few hundred rays a frame (the renderer has
    /// its own vectorised casts).
    pub fn ray_distance(&self, origin: &Point3, dir: &Vec3) -> Option<f64> {
        let shape_from_world = self.world_from_shape.inverse();
        let o = shape_from_world * origin;
        let d = shape_from_world.rotation * dir;
        match self.shape {
            Shape::Box { half } => {
                let (mut near, mut far) = (f64::NEG_INFINITY, f64::INFINITY);
                for k in 0..3 {
                    if d[k].abs() < 1e-12 {
                        if o[k].abs() > half[k] {
                            return None;
                        }
                        continue;
                    }
                    let (a, b) = ((-half[k] - o[k]) / d[k], (half[k] - o[k]) / d[k]);
                    near = near.max(a.min(b));
                    far = far.min(a.max(b));
                }
                (near <= far && far > 0.0).then_some(near.max(0.0))
            }
            Shape::Capsule { a, b, radius } => capsule_distance(&o, &d, &a, &b, radius),
            Shape::Cylinder { half_height, radius } => {
                cylinder_distance(&o, &d, half_height, radius)
            }
        }
    }
}

/// The nearest `t ≥ 0` where `o + t·d` (cylinder frame) meets a cylinder about y of
/// `half_height` and `radius` (side or caps); 0 from inside.
fn cylinder_distance(o: &Point3, d: &Vec3, half_height: f64, radius: f64) -> Option<f64> {
    let inside = |p: &Point3| p.x * p.x + p.z * p.z <= radius * radius && p.y.abs() <= half_height;
    if inside(o) {
        return Some(0.0);
    }
    let mut best: Option<f64> = None;
    let mut keep = |t: f64| {
        if t >= 0.0 && best.is_none_or(|b| t < b) {
            best = Some(t);
        }
    };
    // The side: (ox + t dx)² + (oz + t dz)² = r², within the height.
    let (a, b, c) =
        (d.x * d.x + d.z * d.z, o.x * d.x + o.z * d.z, o.x * o.x + o.z * o.z - radius * radius);
    if a > 1e-12 {
        let disc = b * b - a * c;
        if disc >= 0.0 {
            let t = (-b - disc.sqrt()) / a;
            if (o.y + t * d.y).abs() <= half_height {
                keep(t);
            }
        }
    }
    // The caps.
    if d.y.abs() > 1e-12 {
        for y in [-half_height, half_height] {
            let t = (y - o.y) / d.y;
            let (x, z) = (o.x + t * d.x, o.z + t * d.z);
            if x * x + z * z <= radius * radius {
                keep(t);
            }
        }
    }
    best
}

/// Ray (unit `d`) against the capsule `a`–`b` of `radius`: the body, then the end spheres.
fn capsule_distance(o: &Point3, d: &Vec3, a: &Vec3, b: &Vec3, radius: f64) -> Option<f64> {
    let ba = b - a;
    let oa = o.coords - a;
    let baba = ba.dot(&ba);
    let bard = ba.dot(d);
    let baoa = ba.dot(&oa);
    let qa = baba - bard * bard;
    let qb = baba * d.dot(&oa) - baoa * bard;
    let qc = baba * oa.dot(&oa) - baoa * baoa - radius * radius * baba;
    let mut best: Option<f64> = None;
    let mut keep = |t: f64| {
        if t >= 0.0 && best.is_none_or(|b| t < b) {
            best = Some(t);
        }
    };
    if qa.abs() > 1e-12 {
        let disc = qb * qb - qa * qc;
        if disc >= 0.0 {
            let t = (-qb - disc.sqrt()) / qa;
            let y = baoa + t * bard;
            if y > 0.0 && y < baba {
                keep(t);
            }
        }
    }
    for c in [oa, oa - ba] {
        let sb = d.dot(&c);
        let sc = c.dot(&c) - radius * radius;
        let disc = sb * sb - sc;
        if disc >= 0.0 {
            keep(-sb - disc.sqrt());
        }
    }
    // From inside the capsule the ray meets it at once.
    if best.is_none() {
        let along = (oa.dot(&ba) / baba).clamp(0.0, 1.0);
        if (oa - ba * along).norm() <= radius {
            best = Some(0.0);
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    fn prim(shape: Shape, world_from_shape: Iso3) -> Primitive {
        Primitive {
            world_from_shape,
            shape,
            material: Material::plain([0.5; 3]),
            label: Label::Clutter,
        }
    }

    #[test]
    fn rays_meet_boxes_capsules_and_cylinders_where_they_are() {
        let z = Vec3::z();
        let b =
            prim(Shape::Box { half: Vec3::new(0.1, 0.1, 0.1) }, Iso3::translation(0.0, 0.0, 1.0));
        let hit = b.ray_distance(&Point3::origin(), &z).expect("hits the box");
        assert!((hit - 0.9).abs() < 1e-12);
        assert!(b.ray_distance(&Point3::new(0.2, 0.0, 0.0), &z).is_none(), "beside it");
        assert!(b.ray_distance(&Point3::new(0.0, 0.0, 2.0), &z).is_none(), "behind the origin");
        let c = prim(
            Shape::Capsule {
                a: Vec3::new(-0.2, 0.0, 1.0),
                b: Vec3::new(0.2, 0.0, 1.0),
                radius: 0.05,
            },
            Iso3::identity(),
        );
        assert!((c.ray_distance(&Point3::origin(), &z).expect("body") - 0.95).abs() < 1e-12);
        // Beyond the segment's end but within the end sphere.
        let cap = c.ray_distance(&Point3::new(0.23, 0.0, 0.0), &z).expect("cap");
        assert!((cap - (1.0 - (0.05f64.powi(2) - 0.03f64.powi(2)).sqrt())).abs() < 1e-12);
        assert!(c.ray_distance(&Point3::new(0.0, 0.06, 0.0), &z).is_none());
        // A cylinder about y, 0.2 tall, radius 0.1, at z = 1: the side from the front, the
        // top cap from above, nothing beside it or past its height.
        let cyl = prim(
            Shape::Cylinder { half_height: 0.1, radius: 0.1 },
            Iso3::translation(0.0, 0.0, 1.0),
        );
        assert!((cyl.ray_distance(&Point3::origin(), &z).expect("side") - 0.9).abs() < 1e-12);
        let off = cyl.ray_distance(&Point3::new(0.06, 0.0, 0.0), &z).expect("side, off centre");
        assert!((off - (1.0 - (0.01f64 - 0.0036).sqrt())).abs() < 1e-12);
        let down = -Vec3::y();
        let top = cyl.ray_distance(&Point3::new(0.05, 1.0, 1.0), &down).expect("cap");
        assert!((top - 0.9).abs() < 1e-12);
        assert!(cyl.ray_distance(&Point3::new(0.11, 0.0, 0.0), &z).is_none(), "beside");
        assert!(cyl.ray_distance(&Point3::new(0.0, 0.11, 0.0), &z).is_none(), "above");
        assert_eq!(cyl.ray_distance(&Point3::new(0.0, 0.0, 1.0), &z), Some(0.0), "inside");
    }
}
