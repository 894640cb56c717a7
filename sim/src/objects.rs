//! Parametric articulated objects, one per part class of the paper, with sizes and colours
//! drawn from a seed, standing on a table in a room with some clutter.
//!
//! Object frame: origin at the centre of the object's footprint on the table top, axes as
//! the world's (+x right, +y down, +z away from the default viewer). Its front faces −z.

use std::f64::consts::FRAC_PI_2;

use nalgebra::{Translation3, Unit};
use vrgps_geometry::{Iso3, Point3, UnitQuat, Vec3};
use vrgps_protocol::PartClass;

use crate::rng::Rng;
use crate::scene::{Label, Material, Primitive, Room, Scene, Shape};

/// Height of the table top above the floor, metres (world y of the top is its negative).
pub const TABLE_TOP_M: f64 = 0.75;

/// A door knob's radius in the hard world's shapes, metres.
const KNOB_RADIUS_M: f64 = 0.018;

/// How wide the frame around a door is, metres (the knob stays clear of it).
const DOOR_FRAME_M: f64 = 0.02;

/// A box or a capsule in a parent frame: what objects are built from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Piece {
    /// `parent_from_piece` (a box's centre and orientation; a capsule's ends are in it).
    pub parent_from_piece: Iso3,
    /// A box or a capsule, in the piece's frame.
    pub shape: Shape,
    /// Appearance.
    pub material: Material,
}

impl Piece {
    /// Its volume, cubic metres.
    fn volume(&self) -> f64 {
        match self.shape {
            Shape::Box { half } => 8.0 * half.x * half.y * half.z,
            Shape::Capsule { a, b, radius } => {
                std::f64::consts::PI * radius * radius * ((b - a).norm() + 4.0 / 3.0 * radius)
            }
            Shape::Cylinder { half_height, radius } => {
                std::f64::consts::PI * radius * radius * 2.0 * half_height
            }
        }
    }

    /// How far it reaches along the parent's x either way, metres.
    fn half_width(&self, parent_from_frame: &Iso3) -> f64 {
        let at = parent_from_frame * self.parent_from_piece;
        // A cylinder reaches as far as the box about it, along the frame's axes.
        let half = match self.shape {
            Shape::Box { half } => Some(half),
            Shape::Cylinder { half_height, radius } => Some(Vec3::new(radius, half_height, radius)),
            Shape::Capsule { .. } => None,
        };
        match (self.shape, half) {
            (_, Some(half)) => {
                // The farthest of its eight corners.
                (0..8)
                    .map(|i| {
                        let s = |bit: usize| if i & bit == 0 { -1.0 } else { 1.0 };
                        (at * Point3::new(s(1) * half.x, s(2) * half.y, s(4) * half.z)).x.abs()
                    })
                    .fold(0.0, f64::max)
            }
            (Shape::Capsule { a, b, radius }, None) => {
                (at * Point3::from(a)).x.abs().max((at * Point3::from(b)).x.abs()) + radius
            }
            (_, None) => 0.0,
        }
    }
}

/// How the part moves.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum JointKind {
    /// Rotation about the axis, radians.
    Revolute,
    /// Translation along the axis, metres.
    Prismatic,
}

/// The ground-truth GPS of one instant, in the world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GpsWorld {
    /// First axis point.
    pub q1: Point3,
    /// Second axis point.
    pub q2: Point3,
    /// The part point (where thumb and index meet on the part).
    pub p: Point3,
    /// The contact point on the part's surface.
    pub m: Point3,
}

/// An articulated object.
#[derive(Debug, Clone, PartialEq)]
pub struct Articulated {
    /// Its part class.
    pub class: PartClass,
    /// A stable id, e.g. `lid-0042`.
    pub object_id: String,
    /// `world_from_object`.
    pub world_from_object: Iso3,
    /// The static body, in the object frame.
    pub base: Vec<Piece>,
    /// The moving part, in the part frame.
    pub part: Vec<Piece>,
    /// `object_from_part` at joint state 0.
    pub object_from_part0: Iso3,
    /// Revolute or prismatic.
    pub kind: JointKind,
    /// A point on the axis, object frame (revolute: the hinge line).
    pub axis_point: Vec3,
    /// The axis direction, object frame.
    pub axis_dir: Unit<Vec3>,
    /// Length of the q1–q2 segment, metres (the hinge length).
    pub axis_length: f64,
    /// Joint range `(closed, open)`: radians or metres.
    pub range: (f64, f64),
    /// Contact point on the part's surface, part frame.
    pub grasp_in_part: Vec3,
    /// Centre of the part's geometry, part frame.
    pub part_centre: Vec3,
}

fn material(rng: &mut Rng, base: [f32; 3], spread: f32, texture_m: f32) -> Material {
    let mut albedo = base;
    for c in &mut albedo {
        *c = (*c + spread * (rng.unit() as f32 - 0.5)).clamp(0.05, 0.95);
    }
    Material {
        albedo,
        texture_m,
        contrast: 0.12 + 0.1 * rng.unit() as f32,
        checker: false,
        depth_return: 1.0,
    }
}

fn at(x: f64, y: f64, z: f64) -> Iso3 {
    Iso3::translation(x, y, z)
}

fn boxed(parent_from_box: Iso3, w: f64, h: f64, d: f64, material: Material) -> Piece {
    Piece {
        parent_from_piece: parent_from_box,
        shape: Shape::Box { half: Vec3::new(w / 2.0, h / 2.0, d / 2.0) },
        material,
    }
}

/// A capsule from `a` to `b` (parent frame) of `radius`: a pole, a bar, a rounded edge.
fn capsule(a: Vec3, b: Vec3, radius: f64, material: Material) -> Piece {
    Piece { parent_from_piece: Iso3::identity(), shape: Shape::Capsule { a, b, radius }, material }
}

/// A plate with fully rounded edges (the Minkowski sum of a rectangle and a ball of half its
/// thickness): a box inset by the radius and a capsule along each of its four edges. `half`
/// is the plate's half extents, thinnest along y, centred at `centre` (parent frame).
fn rounded_plate(centre: Vec3, half: Vec3, material: Material) -> Vec<Piece> {
    let r = half.y;
    let (x, z) = (half.x - r, half.z - r);
    let c = |dx: f64, dz: f64| centre + Vec3::new(dx, 0.0, dz);
    vec![
        Piece {
            parent_from_piece: Iso3::translation(centre.x, centre.y, centre.z),
            shape: Shape::Box { half: Vec3::new(x, r, z) },
            material,
        },
        capsule(c(-x, -z), c(x, -z), r, material),
        capsule(c(-x, z), c(x, z), r, material),
        capsule(c(-x, -z), c(-x, z), r, material),
        capsule(c(x, -z), c(x, z), r, material),
    ]
}

/// A box piece as a round bar along its axis `along`, as thick as its extent along
/// `across` (the radius is that half extent), the same length; `None` for other pieces.
fn round_bar(piece: &Piece, along: usize, across: usize) -> Option<Piece> {
    let (centre, half) = box_of(piece)?;
    let r = half[across];
    let mut end = Vec3::zeros();
    end[along] = half[along] - r;
    Some(capsule(centre - end, centre + end, r, piece.material))
}

/// The centre and half extents of a box piece.
fn box_of(piece: &Piece) -> Option<(Vec3, Vec3)> {
    match piece.shape {
        Shape::Box { half } => Some((piece.parent_from_piece.translation.vector, half)),
        Shape::Capsule { .. } | Shape::Cylinder { .. } => None,
    }
}

impl Articulated {
    /// A random object of `class` from `seed`, centred at `x, z` on the table top.
    pub fn generate(class: PartClass, seed: u64) -> Articulated {
        let mut rng = Rng::new(seed, class as u64 + 100);
        let body = material(&mut rng, [0.55, 0.35, 0.2], 0.4, 0.02);
        let accent = material(&mut rng, [0.3, 0.45, 0.6], 0.5, 0.01);
        let metal = Material::plain([0.7, 0.7, 0.72]);
        let yaw = rng.range(-0.35, 0.35);
        let world_from_object = Iso3::from_parts(
            Translation3::new(rng.range(-0.08, 0.08), -TABLE_TOP_M, rng.range(0.45, 0.6)),
            UnitQuat::from_axis_angle(&Vec3::y_axis(), yaw),
        );
        let x = Vec3::x_axis();
        let minus_x = -Vec3::x_axis();
        let minus_z = -Vec3::z_axis();
        let y = Vec3::y_axis();
        let (
            base,
            part,
            object_from_part0,
            kind,
            axis_point,
            axis_dir,
            axis_length,
            range,
            grasp,
            centre,
        );
        match class {
            PartClass::Lid => {
                let (w, d, h) =
                    (rng.range(0.2, 0.34), rng.range(0.15, 0.28), rng.range(0.09, 0.18));
                let t = 0.015;
                base = vec![boxed(at(0.0, -h / 2.0, 0.0), w, h, d, body)];
                // Part frame: on the hinge (back top edge); the lid extends towards −z.
                object_from_part0 = at(0.0, -h, d / 2.0);
                part = vec![boxed(at(0.0, -t / 2.0, -d / 2.0), w + 0.01, t, d + 0.01, accent)];
                // Rotating about −x lifts the lid (−y is up).
                (kind, axis_point, axis_dir, axis_length) =
                    (JointKind::Revolute, Vec3::new(0.0, -h, d / 2.0), minus_x, w);
                range = (0.0, rng.range(1.4, 1.9));
                grasp = Vec3::new(0.0, -t, -d);
                centre = Vec3::new(0.0, -t / 2.0, -d / 2.0);
            }
            PartClass::LidThin => {
                let (w, d, h) = (0.05, rng.range(0.05, 0.08), rng.range(0.03, 0.05));
                let len = rng.range(0.22, 0.34);
                base = vec![
                    boxed(at(0.0, -h / 2.0, 0.0), w, h, d, body),
                    boxed(at(0.0, -0.006, -len / 2.0 + d / 2.0), w * 1.2, 0.012, len, body),
                ];
                object_from_part0 = at(0.0, -h - 0.012, d / 2.0);
                part = vec![boxed(at(0.0, -0.012, -len / 2.0), 0.035, 0.024, len, accent)];
                (kind, axis_point, axis_dir, axis_length) =
                    (JointKind::Revolute, Vec3::new(0.0, -h - 0.012, d / 2.0), minus_x, w);
                range = (0.0, rng.range(0.8, 1.2));
                grasp = Vec3::new(0.0, -0.024, -len + 0.02);
                centre = Vec3::new(0.0, -0.012, -len / 2.0);
            }
            PartClass::LidBook => {
                let (w, d, h) =
                    (rng.range(0.16, 0.24), rng.range(0.22, 0.3), rng.range(0.02, 0.04));
                let t = 0.006;
                base = vec![boxed(
                    at(0.0, -h / 2.0, 0.0),
                    w,
                    h,
                    d,
                    Material { albedo: [0.9, 0.88, 0.82], ..body },
                )];
                // The spine is the left edge (−x), along z; the cover opens to the left.
                object_from_part0 = at(-w / 2.0, -h, 0.0);
                part = vec![boxed(at(w / 2.0, -t / 2.0, 0.0), w + 0.006, t, d + 0.006, accent)];
                (kind, axis_point, axis_dir, axis_length) =
                    (JointKind::Revolute, Vec3::new(-w / 2.0, -h, 0.0), minus_z, d);
                range = (0.0, rng.range(2.0, 2.8));
                grasp = Vec3::new(w, -t, -d / 4.0);
                centre = Vec3::new(w / 2.0, -t / 2.0, 0.0);
            }
            PartClass::Handle => {
                let (w, h) = (rng.range(0.2, 0.28), rng.range(0.18, 0.26));
                base = vec![boxed(at(0.0, -h / 2.0, 0.0), w, h, w, body)];
                // Pivots on the left and right faces near the top; the handle is a U of
                // three bars. At state 0 it stands upright; it folds forward (towards −z).
                let pivot_y = -h + 0.03;
                let rise = rng.range(0.1, 0.16);
                object_from_part0 = at(0.0, pivot_y, 0.0);
                let bar = 0.012;
                part = vec![
                    boxed(at(0.0, -rise, 0.0), w + 2.0 * bar, bar, bar, metal),
                    boxed(at(-w / 2.0 - bar / 2.0, -rise / 2.0, 0.0), bar, rise, bar, metal),
                    boxed(at(w / 2.0 + bar / 2.0, -rise / 2.0, 0.0), bar, rise, bar, metal),
                ];
                (kind, axis_point, axis_dir, axis_length) =
                    (JointKind::Revolute, Vec3::new(0.0, pivot_y, 0.0), x, w + 2.0 * bar);
                range = (-rng.range(1.2, 1.5), 0.0);
                grasp = Vec3::new(0.0, -rise - bar / 2.0, 0.0);
                centre = Vec3::new(0.0, -rise / 2.0, 0.0);
            }
            PartClass::Door => {
                let (w, d, h) = (rng.range(0.3, 0.45), rng.range(0.25, 0.35), rng.range(0.35, 0.5));
                let t = 0.018;
                base = vec![boxed(at(0.0, -h / 2.0, 0.0), w, h, d, body)];
                // Hinge on the front-left vertical edge; the door covers the front face.
                object_from_part0 = at(-w / 2.0, -h / 2.0, -d / 2.0);
                part = vec![
                    boxed(at(w / 2.0, 0.0, -t / 2.0), w, h - 0.01, t, accent),
                    boxed(at(w - 0.04, 0.0, -t - 0.012), 0.015, 0.08, 0.024, metal),
                ];
                (kind, axis_point, axis_dir, axis_length) =
                    (JointKind::Revolute, Vec3::new(-w / 2.0, -h / 2.0, -d / 2.0), y, h - 0.01);
                range = (0.0, rng.range(1.3, 1.8));
                grasp = Vec3::new(w - 0.04, 0.0, -t - 0.024);
                centre = Vec3::new(w / 2.0, 0.0, -t / 2.0);
            }
            PartClass::Drawer => {
                let (w, d, h) = (rng.range(0.3, 0.45), rng.range(0.3, 0.4), rng.range(0.15, 0.25));
                base = vec![boxed(at(0.0, -h / 2.0, 0.0), w, h, d, body)];
                // The drawer box sits inside the cabinet; its front panel is flush with the
                // cabinet's front at state 0 and it slides out along −z.
                object_from_part0 = at(0.0, -h / 2.0, -d / 2.0);
                part = vec![
                    boxed(at(0.0, 0.0, -0.01), w - 0.01, h - 0.01, 0.02, accent),
                    boxed(at(0.0, 0.0, (d - 0.04) / 2.0), w - 0.04, h - 0.04, d - 0.04, accent),
                    boxed(at(0.0, 0.0, -0.032), 0.1, 0.015, 0.024, metal),
                ];
                (kind, axis_point, axis_dir, axis_length) =
                    (JointKind::Prismatic, Vec3::new(0.0, -h / 2.0, -d / 2.0), minus_z, 0.2);
                range = (0.0, rng.range(0.18, 0.28));
                grasp = Vec3::new(0.0, 0.0, -0.044);
                centre = Vec3::new(0.0, 0.0, 0.0);
            }
        }
        let object_id = format!("{}-{:04}", class.name(), seed % 10_000);
        Articulated {
            class,
            object_id,
            world_from_object,
            base,
            part,
            object_from_part0,
            kind,
            axis_point,
            axis_dir,
            axis_length,
            range,
            grasp_in_part: grasp,
            part_centre: centre,
        }
    }

    /// The object's materials as a lab's objects are (issue 24): metal (handles, knobs)
    /// returns depth on about half its pixels; some bodies are black (a laptop, a safe) and
    /// return a third; some moving parts are glossy (an iPad's glass, a lacquered door) or
    /// clear (a glass door, a clear lid) and return less. Darkness also shows in colour.
    pub fn harden(&mut self, seed: u64) {
        let mut rng = Rng::new(seed, self.class as u64 + 200);
        let is_metal = |m: &Material| m.texture_m == 0.0;
        for b in self.base.iter_mut().chain(self.part.iter_mut()) {
            if is_metal(&b.material) {
                b.material.depth_return = 0.55;
            }
        }
        if rng.unit() < 0.35 {
            for b in self.base.iter_mut().filter(|b| !is_metal(&b.material)) {
                b.material.albedo = b.material.albedo.map(|c| c * 0.12 + 0.02);
                b.material.depth_return = 0.35;
            }
        }
        let kind = rng.unit();
        let part_return = if kind < 0.2 {
            Some(0.6)
        } else if kind < 0.3 {
            Some(0.25)
        } else {
            None
        };
        if let Some(r) = part_return {
            // The largest piece's material is the glossy or clear one, on every piece made
            // of it (a rounded plate is five pieces, a handle's arc twelve, a drawer's front
            // and box one material).
            if let Some(big) =
                self.part.iter().max_by(|a, b| a.volume().total_cmp(&b.volume())).copied()
            {
                for piece in self.part.iter_mut().filter(|p| p.material == big.material) {
                    piece.material.depth_return = r;
                }
            }
        }
    }

    /// The shapes of the paper's objects (issue 24), in place of some boxes: a laptop's lid,
    /// an iPad's or a book's cover are plates with rounded edges; a stapler's arm is a
    /// round bar; a bucket's or kettle's body is a cylinder and its handle an arc (a chain
    /// of capsules) from pivot to pivot; a door has a round knob and sits in a frame; a
    /// drawer has a round pull and a front wider than its cabinet. The grasp points stay on
    /// the surface.
    pub fn reshape(&mut self) {
        match self.class {
            PartClass::Lid | PartClass::LidBook => {
                // The part is one plate: its box becomes a rounded plate of the same size.
                if let Some((centre, half)) = self.part.first().and_then(box_of) {
                    let material = self.part[0].material;
                    self.part = rounded_plate(centre, half, material);
                }
            }
            PartClass::LidThin => {
                // The arm: a round bar as thick as the box was tall, the same length.
                if let Some(arm) = self.part.first().and_then(|p| round_bar(p, 2, 1)) {
                    self.part = vec![arm];
                }
            }
            PartClass::Handle => {
                // The body: a cylinder as wide and tall as its box (a bucket, a kettle).
                if let Some((centre, half)) = self.base.first().and_then(box_of) {
                    self.base[0] = Piece {
                        parent_from_piece: Iso3::translation(centre.x, centre.y, centre.z),
                        shape: Shape::Cylinder { half_height: half.y, radius: half.x },
                        material: self.base[0].material,
                    };
                }
                // Three bars of a U become an arc through the same pivots and top, 12 links:
                // half a superellipse (exponent 4), so it rises clear of the body's top
                // edges as a bucket's handle does.
                let Some((top, top_half)) = self.part.first().and_then(box_of) else { return };
                let material = self.part[0].material;
                let (a, b, r) = (top_half.x - top_half.y, -top.y, top_half.y);
                let at = |k: usize| {
                    let t = std::f64::consts::PI * k as f64 / 12.0;
                    let (c, s) = (t.cos(), t.sin());
                    Vec3::new(-a * c.signum() * c.abs().sqrt(), -b * s.abs().sqrt(), 0.0)
                };
                self.part = (0..12).map(|k| capsule(at(k), at(k + 1), r, material)).collect();
            }
            PartClass::Door => {
                // A round knob (a cylinder across the door, its front face where the box's
                // was) in place of the box.
                if let Some((centre, half)) = self.part.get(1).and_then(box_of) {
                    let across = UnitQuat::from_axis_angle(&Vec3::x_axis(), FRAC_PI_2);
                    self.part[1] = Piece {
                        parent_from_piece: Iso3::from_parts(Translation3::from(centre), across),
                        shape: Shape::Cylinder { half_height: half.z, radius: KNOB_RADIUS_M },
                        material: self.part[1].material,
                    };
                }
                // A frame the door sits in, flush with its front: a strip along the
                // cabinet's top and one down its side away from the hinge. The door is
                // narrower and shorter by the strips (on its free side and its top), so it
                // swings clear of them; its hinge, knob and grasp stay.
                if let (
                    Some((body, size)),
                    Some(Piece { shape: Shape::Box { half }, parent_from_piece, .. }),
                ) = (self.base.first().and_then(box_of), self.part.first_mut())
                {
                    let f = DOOR_FRAME_M;
                    let door_t = 2.0 * half.z;
                    half.x -= f / 2.0;
                    half.y -= f / 2.0;
                    parent_from_piece.translation.vector += Vec3::new(-f / 2.0, f / 2.0, 0.0);
                    let material = self.base[0].material;
                    let front = body.z - size.z - door_t / 2.0;
                    let (right, top, bottom) = (body.x + size.x, body.y - size.y, body.y + size.y);
                    self.base.extend([
                        boxed(at(body.x, top + f / 2.0, front), 2.0 * size.x, f, door_t, material),
                        boxed(
                            at(right - f / 2.0, (top + f + bottom) / 2.0, front),
                            f,
                            bottom - top - f,
                            door_t,
                            material,
                        ),
                    ]);
                }
            }
            PartClass::Drawer => {
                // A front 2 cm wider than the cabinet (1 cm over each side), and a round
                // pull.
                if let Some(Piece { shape: Shape::Box { half }, .. }) = self.part.first_mut() {
                    half.x += 0.015;
                }
                if let Some(pull) = self.part.get(2).and_then(|p| round_bar(p, 0, 2)) {
                    self.part[2] = pull;
                }
            }
        }
    }

    /// Half the object's footprint along its x (the base, and the part where it is closed),
    /// metres.
    fn base_half_width(&self) -> f64 {
        let part_frame = self.object_from_part(self.range.0);
        self.base
            .iter()
            .map(|b| b.half_width(&Iso3::identity()))
            .chain(self.part.iter().map(|p| p.half_width(&part_frame)))
            .fold(0.0, f64::max)
    }

    /// What stands near the object in a lab (issue 24): a box touching its side on the
    /// table, and a second object of the same class, closed, beside it. All clutter.
    pub fn neighbours(&self, seed: u64, shapes: bool) -> Vec<Primitive> {
        let mut rng = Rng::new(seed, self.class as u64 + 300);
        let mut out = Vec::new();
        let half_w = self.base_half_width();
        let side = if rng.unit() < 0.5 { -1.0 } else { 1.0 };
        let size = Vec3::new(rng.range(0.03, 0.06), rng.range(0.04, 0.12), rng.range(0.05, 0.1));
        out.push(Primitive {
            world_from_shape: self.world_from_object
                * at(side * (half_w + size.x), -size.y, rng.range(-0.05, 0.05)),
            shape: Shape::Box { half: size },
            material: material(&mut rng, [0.5, 0.5, 0.5], 0.8, 0.02),
            label: Label::Clutter,
        });
        let mut twin = Articulated::generate(self.class, seed.wrapping_add(7919));
        if shapes {
            twin.reshape();
        }
        let twin_w = twin.base_half_width();
        let gap = rng.range(0.06, 0.15);
        twin.world_from_object =
            self.world_from_object * at(-side * (half_w + gap + twin_w), 0.0, rng.range(0.0, 0.1));
        out.extend(twin.primitives(twin.range.0).into_iter().map(|mut p| {
            p.label = Label::Clutter;
            p
        }));
        out
    }

    /// `object_from_part` at joint state `q` (radians or metres).
    pub fn object_from_part(&self, q: f64) -> Iso3 {
        let motion = match self.kind {
            JointKind::Revolute => {
                let pivot =
                    Iso3::translation(self.axis_point.x, self.axis_point.y, self.axis_point.z);
                pivot * Iso3::rotation(self.axis_dir.into_inner() * q) * pivot.inverse()
            }
            JointKind::Prismatic => {
                let t = self.axis_dir.into_inner() * q;
                Iso3::translation(t.x, t.y, t.z)
            }
        };
        motion * self.object_from_part0
    }

    /// `world_from_part` at joint state `q`.
    pub fn world_from_part(&self, q: f64) -> Iso3 {
        self.world_from_object * self.object_from_part(q)
    }

    /// The true GPS at joint state `q`, world frame, following the paper: q1, q2 on the
    /// axis; for prismatic parts the axis passes through the part's geometric centre.
    pub fn gps(&self, q: f64) -> GpsWorld {
        let dir = self.world_from_object.rotation * self.axis_dir.into_inner();
        let half = dir * (self.axis_length / 2.0);
        let world_from_part = self.world_from_part(q);
        let through = match self.kind {
            JointKind::Revolute => self.world_from_object * Point3::from(self.axis_point),
            JointKind::Prismatic => world_from_part * Point3::from(self.part_centre),
        };
        let m = world_from_part * Point3::from(self.grasp_in_part);
        GpsWorld { q1: through - half, q2: through + half, p: m, m }
    }

    /// A viewpoint `(eye, target)`, world frame, that keeps the whole part, its axis and
    /// the hand's reach in the D435's 43° vertical field of view: it looks at the middle of
    /// the GPS points (closed and open) from `azimuth` (radians, 0 = straight in front) and
    /// `elevation` (radians above horizontal).
    pub fn framing_view(&self, azimuth: f64, elevation: f64) -> (Point3, Point3) {
        let closed = self.gps(self.range.0);
        let open = self.gps(self.range.1);
        let points = [closed.q1, closed.q2, closed.p, open.p];
        let target =
            Point3::from(points.iter().map(|p| p.coords).sum::<Vec3>() / points.len() as f64);
        let extent = points.iter().map(|p| (p - target).norm()).fold(0.0, f64::max);
        let distance = 0.45 + 2.2 * extent;
        let flat = distance * elevation.cos();
        let eye = target
            + Vec3::new(flat * azimuth.sin(), -distance * elevation.sin(), -flat * azimuth.cos());
        (eye, target)
    }

    /// The object's primitives at joint state `q`.
    pub fn primitives(&self, q: f64) -> Vec<Primitive> {
        let world_from_part = self.world_from_part(q);
        let place = |frame: &Iso3, b: &Piece, label| Primitive {
            world_from_shape: frame * b.parent_from_piece,
            shape: b.shape,
            material: b.material,
            label,
        };
        self.base
            .iter()
            .map(|b| place(&self.world_from_object, b, Label::ObjectBase))
            .chain(self.part.iter().map(|b| place(&world_from_part, b, Label::ObjectPart)))
            .collect()
    }
}

/// The static surroundings: a room, a table and clutter, from a seed.
pub fn surroundings(seed: u64) -> Scene {
    let mut rng = Rng::new(seed, 7);
    let room = Room {
        min: Vec3::new(-2.5, -2.6, -2.5),
        max: Vec3::new(2.5, 0.0, 3.0),
        wall: material(&mut rng, [0.78, 0.76, 0.7], 0.15, 0.4),
        floor: material(&mut rng, [0.45, 0.4, 0.35], 0.2, 0.25),
    };
    let mut scene = Scene::empty(room);
    let table = material(&mut rng, [0.62, 0.5, 0.38], 0.2, 0.05);
    let (tw, td, tt) = (1.4, 0.9, 0.04);
    scene.primitives.push(Primitive {
        world_from_shape: Iso3::translation(0.0, -TABLE_TOP_M + tt / 2.0, 0.55),
        shape: Shape::Box { half: Vec3::new(tw / 2.0, tt / 2.0, td / 2.0) },
        material: table,
        label: Label::Table,
    });
    for (x, z) in [(-0.65, 0.15), (0.65, 0.15), (-0.65, 0.95), (0.65, 0.95)] {
        scene.primitives.push(Primitive {
            world_from_shape: Iso3::translation(x, -(TABLE_TOP_M - tt) / 2.0, z),
            shape: Shape::Box { half: Vec3::new(0.03, (TABLE_TOP_M - tt) / 2.0, 0.03) },
            material: table,
            label: Label::Table,
        });
    }
    // Clutter away from the object: on the table's sides and on the floor.
    for i in 0..4 {
        let size = Vec3::new(rng.range(0.03, 0.07), rng.range(0.02, 0.08), rng.range(0.03, 0.07));
        let side = if i % 2 == 0 { -1.0 } else { 1.0 };
        let (x, y, z) = if i < 2 {
            (side * rng.range(0.42, 0.62), -TABLE_TOP_M - size.y, rng.range(0.25, 0.9))
        } else {
            (side * rng.range(0.8, 1.6), -size.y, rng.range(0.2, 1.5))
        };
        scene.primitives.push(Primitive {
            world_from_shape: Iso3::from_parts(
                Translation3::new(x, y, z),
                UnitQuat::from_axis_angle(&Vec3::y_axis(), rng.range(-1.0, 1.0)),
            ),
            shape: Shape::Box { half: size },
            material: material(&mut rng, [0.5, 0.5, 0.5], 0.8, 0.02),
            label: Label::Clutter,
        });
    }
    scene
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_class_moves_its_part_and_keeps_the_axis() {
        for class in PartClass::ALL {
            let o = Articulated::generate(class, 3);
            let (lo, hi) = o.range;
            let closed = o.gps(lo);
            let open = o.gps(hi);
            assert!((closed.m - open.m).norm() > 0.03, "{class:?}: the contact point moves");
            let axis = closed.q2 - closed.q1;
            assert!((axis.norm() - o.axis_length).abs() < 1e-9);
            match o.kind {
                JointKind::Revolute => {
                    assert!((closed.q1 - open.q1).norm() < 1e-9, "{class:?}: a hinge stays put");
                    // The contact point keeps its distance to the hinge line.
                    let dist = |p: Point3| (p - closed.q1).cross(&axis).norm() / axis.norm();
                    assert!((dist(closed.m) - dist(open.m)).abs() < 1e-9, "{class:?}");
                }
                JointKind::Prismatic => {
                    let moved = open.m - closed.m;
                    assert!(moved.cross(&axis).norm() < 1e-9, "{class:?}: moves along the axis");
                }
            }
        }
    }

    #[test]
    fn q1_q2_are_the_axis_the_part_really_moves_about() {
        // Independent of how `gps` computes them: moving the joint by δ must equal rotating
        // the part by δ about the line q1 → q2 (revolute), or sliding it along q1 → q2 by δ
        // (prismatic), for every point of the part.
        for class in PartClass::ALL {
            let o = Articulated::generate(class, 8);
            let (lo, hi) = o.range;
            let q = lo + 0.3 * (hi - lo);
            let delta = 0.1 * (hi - lo);
            let gps = o.gps(q);
            let dir = (gps.q2 - gps.q1).normalize();
            let before = o.world_from_part(q);
            let after = o.world_from_part(q + delta);
            for corner in
                [Point3::new(0.05, -0.02, 0.03), Point3::new(-0.1, 0.01, -0.2), Point3::origin()]
            {
                let p0 = before * corner;
                let expected = match o.kind {
                    JointKind::Revolute => {
                        let r = UnitQuat::from_axis_angle(&Unit::new_normalize(dir), delta);
                        gps.q1 + r * (p0 - gps.q1)
                    }
                    JointKind::Prismatic => p0 + dir * delta,
                };
                assert!((after * corner - expected).norm() < 1e-9, "{class:?}");
            }
        }
    }

    #[test]
    fn the_same_seed_gives_the_same_object() {
        assert_eq!(
            Articulated::generate(PartClass::Door, 9),
            Articulated::generate(PartClass::Door, 9)
        );
        assert_ne!(
            Articulated::generate(PartClass::Door, 9),
            Articulated::generate(PartClass::Door, 10)
        );
    }
}
