//! The simulated D435: ray-cast colour and depth aligned to colour, with Intel's depth-noise
//! model, 1 mm quantisation, holes at grazing angles, depth edges and the minimum range,
//! and ground-truth labels per pixel.
//!
//! Each primitive is cast only over the pixels of its projected bounding box, so a frame
//! costs about one room intersection per pixel plus the objects' screen area.

use nalgebra::Vector3;
use vrgps_geometry::{CameraModel, Iso3, Point3, Vec3};

use crate::rng::{NormalTable, mix};
use crate::scene::{Label, Material, Scene, Shape};

/// Depth-noise and hole parameters (defaults from Intel's figures, `../shared/FACTS.md`).
#[derive(Debug, Clone, PartialEq)]
pub struct DepthNoise {
    /// Multiple of Intel's RMS floor `z² · subpixel / (f · baseline)`; measured noise is 3–5×.
    pub scale: f64,
    /// Subpixel disparity accuracy, pixels.
    pub subpixel: f64,
    /// Stereo baseline, metres.
    pub baseline_m: f64,
    /// Focal length of the depth (stereo) imagers, pixels: about 424 at 848×480. Depth is
    /// aligned to colour afterwards, but its noise is set by the stereo pair.
    pub depth_fx_px: f64,
    /// Nearest depth the sensor reports, metres (about 0.195 m at 848×480).
    pub min_range_m: f64,
    /// Farthest depth reported, metres.
    pub max_range_m: f64,
    /// Surfaces seen at a cosine below this (grazing) give no depth.
    pub grazing_cos: f64,
    /// A depth jump larger than this between neighbours is a depth edge, metres.
    pub edge_jump_m: f64,
    /// Probability that a depth-edge pixel has no depth.
    pub edge_hole_probability: f64,
    /// Standard deviation of colour noise, 8-bit levels.
    pub colour_noise: f64,
}

impl Default for DepthNoise {
    fn default() -> Self {
        DepthNoise {
            scale: 3.0,
            subpixel: 0.08,
            baseline_m: 0.05,
            depth_fx_px: 424.0,
            min_range_m: 0.195,
            max_range_m: 10.0,
            grazing_cos: 0.12,
            edge_jump_m: 0.03,
            edge_hole_probability: 0.5,
            colour_noise: 2.0,
        }
    }
}

impl DepthNoise {
    /// RMS depth noise at `z_m`, metres.
    pub fn sigma_m(&self, z_m: f64) -> f64 {
        self.scale * z_m * z_m * self.subpixel / (self.depth_fx_px * self.baseline_m)
    }
}

/// One rendered frame with its ground truth.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RenderedFrame {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Packed RGB, row-major.
    pub rgb: Vec<u8>,
    /// Depth in millimetres, 0 = no depth (aligned to colour).
    pub depth_mm: Vec<u16>,
    /// True depth (camera z) before noise and holes, metres.
    pub true_depth_m: Vec<f32>,
    /// [`Label`] of each pixel.
    pub labels: Vec<u8>,
    /// Which surface each pixel shows: 0 the room, else primitive index + 1.
    surface: Vec<u16>,
    /// Which face: `axis * 2 + (1 if the +side)`, or [`CURVED`] for capsules.
    face: Vec<u8>,
}

/// Face code of a curved surface, whose normal is computed per pixel.
const CURVED: u8 = 255;

/// Renders scenes through one camera.
pub struct Renderer {
    camera: CameraModel,
    /// Unit-depth ray `(x, y)` of every pixel, distortion included, and `1 / |(x, y, 1)|`.
    rays: Vec<[f32; 3]>,
    normals: NormalTable,
    /// 64 × 64 texture cells with values in `[−1, 1]`, tiled over every textured surface.
    texture: Vec<f32>,
    /// The largest distance, pixels, between a pixel and where it would be without lens
    /// distortion, plus a safety pixel: screen bounds are widened by it.
    distortion_margin_px: f64,
    /// The noise model.
    pub noise: DepthNoise,
}

/// What shading needs of one surface, in the camera frame.
struct SurfaceInfo {
    material: Material,
    label: Label,
    /// For a face along each axis, the two `shape_from_camera` rows (and offsets) that give
    /// its in-plane coordinates, for texture cells.
    plane_rows: [[Vector3<f32>; 2]; 3],
    plane_offsets: [[f32; 2]; 3],
    /// `1 / texture_m` of the material (0 when untextured).
    inv_texture: f32,
    /// Lambert shading of the six faces under the scene's light.
    face_shade: [f32; 6],
    /// Camera-frame normals of the six faces (−x, +x, −y, +y, −z, +z).
    face_normals: [Vector3<f32>; 6],
    /// Capsule segment in the camera frame (curved surfaces only).
    capsule: Option<(Vector3<f32>, Vector3<f32>, f32)>,
}

impl Renderer {
    /// A renderer for `camera` with the default noise model.
    pub fn new(camera: CameraModel) -> Self {
        let mut rays = Vec::with_capacity((camera.width * camera.height) as usize);
        for v in 0..camera.height {
            for u in 0..camera.width {
                let [x, y] = camera.ray([f64::from(u), f64::from(v)]);
                let inv_norm = 1.0 / (x * x + y * y + 1.0).sqrt();
                rays.push([x as f32, y as f32, inv_norm as f32]);
            }
        }
        let mut margin: f64 = 0.0;
        for (i, ray) in rays.iter().enumerate() {
            let (u, v) = ((i as u32 % camera.width) as f64, (i as u32 / camera.width) as f64);
            let (pu, pv) = (
                f64::from(ray[0]) * camera.fx + camera.cx,
                f64::from(ray[1]) * camera.fy + camera.cy,
            );
            margin = margin.max((pu - u).abs()).max((pv - v).abs());
        }
        Renderer {
            camera,
            rays,
            normals: NormalTable::new(),
            texture: (0..64 * 64).map(|i| (mix(i) & 0xffff) as f32 / 32768.0 - 1.0).collect(),
            distortion_margin_px: margin + 2.0,
            noise: DepthNoise::default(),
        }
    }

    /// The camera model.
    pub fn camera(&self) -> &CameraModel {
        &self.camera
    }

    /// Renders `scene` seen from `world_from_camera`; `noise_key` (seed and frame index)
    /// decides the noise, so equal keys give equal bytes.
    pub fn render(
        &self,
        scene: &Scene,
        world_from_camera: &Iso3,
        noise_key: u64,
        out: &mut RenderedFrame,
    ) {
        let n = (self.camera.width * self.camera.height) as usize;
        out.width = self.camera.width;
        out.height = self.camera.height;
        out.true_depth_m.resize(n, 0.0);
        out.surface.resize(n, 0);
        out.face.resize(n, 0);
        out.labels.resize(n, 0);
        out.rgb.resize(n * 3, 0);
        out.depth_mm.resize(n, 0);
        let camera_from_world = world_from_camera.inverse();
        let light = (camera_from_world.rotation * scene.light_dir).cast::<f32>();
        let mut surfaces = Vec::with_capacity(scene.primitives.len() + 1);
        surfaces.push(surface_info(&camera_from_world, &light, scene.room.wall, Label::Room, None));
        self.cast_room(scene, world_from_camera, out);
        for (index, prim) in scene.primitives.iter().enumerate() {
            let id = index as u16 + 1;
            let camera_from_shape = camera_from_world * prim.world_from_shape;
            let capsule = match prim.shape {
                Shape::Box { half } => {
                    self.cast_box(&camera_from_shape, &half, id, out);
                    None
                }
                Shape::Capsule { a, b, radius } => {
                    let a = camera_from_shape * Point3::from(a);
                    let b = camera_from_shape * Point3::from(b);
                    self.cast_capsule(&a, &b, radius, id, out);
                    Some((a.coords.cast::<f32>(), b.coords.cast::<f32>(), radius as f32))
                }
            };
            surfaces.push(surface_info(
                &camera_from_shape,
                &light,
                prim.material,
                prim.label,
                capsule,
            ));
        }
        self.finish(scene, &surfaces, &light, noise_key, out);
    }

    /// The room seen from inside: the exit point of each ray from the room's box.
    fn cast_room(&self, scene: &Scene, world_from_camera: &Iso3, out: &mut RenderedFrame) {
        let r = world_from_camera.rotation.to_rotation_matrix().matrix().cast::<f32>();
        let o = world_from_camera.translation.vector.cast::<f32>();
        let (lo, hi) = (scene.room.min.cast::<f32>(), scene.room.max.cast::<f32>());
        for (i, ray) in self.rays.iter().enumerate() {
            let d = r * Vector3::new(ray[0], ray[1], 1.0);
            let mut best = f32::INFINITY;
            let mut face = 0u8;
            for k in 0..3 {
                if d[k].abs() > 1e-9 {
                    let positive = d[k] > 0.0;
                    let wall = if positive { hi[k] } else { lo[k] };
                    let t = (wall - o[k]) / d[k];
                    if t > 0.0 && t < best {
                        best = t;
                        // Seen from inside, the wall's normal points back along −d.
                        face = k as u8 * 2 + u8::from(!positive);
                    }
                }
            }
            out.true_depth_m[i] = best;
            out.surface[i] = 0;
            out.face[i] = face;
        }
    }

    /// The pixel rectangle covering a box given by its 8 camera-frame corners (corner `i`
    /// has bit 0, 1, 2 for its x, y, z side), clipped to the near plane so boxes that reach
    /// behind the camera are still bounded tightly. `None` if nothing is in front.
    fn bbox(&self, corners: &[Point3; 8]) -> Option<(usize, usize, usize, usize)> {
        const NEAR: f64 = 0.02;
        let (mut x0, mut y0, mut x1, mut y1) =
            (f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY);
        let mut add = |p: &Point3| {
            let (x, y) = (p.x / p.z, p.y / p.z);
            x0 = x0.min(x);
            y0 = y0.min(y);
            x1 = x1.max(x);
            y1 = y1.max(y);
        };
        for (i, c) in corners.iter().enumerate() {
            if c.z >= NEAR {
                add(c);
            }
            for bit in [1, 2, 4] {
                let j = i ^ bit;
                let d = &corners[j];
                if j > i && (c.z >= NEAR) != (d.z >= NEAR) {
                    let t = (NEAR - c.z) / (d.z - c.z);
                    add(&(c + (d - c) * t));
                }
            }
        }
        if x0 > x1 {
            return None;
        }
        // Bounds in undistorted pixels, widened by the most the lens moves any pixel.
        let m = self.distortion_margin_px;
        let cam = &self.camera;
        let (w, h) = (f64::from(cam.width), f64::from(cam.height));
        let clamp = |x: f64, hi: f64| x.clamp(0.0, hi) as usize;
        let (a, b) = (clamp(x0 * cam.fx + cam.cx - m, w), clamp(y0 * cam.fy + cam.cy - m, h));
        let (c, d) =
            (clamp(x1 * cam.fx + cam.cx + m + 1.0, w), clamp(y1 * cam.fy + cam.cy + m + 1.0, h));
        (a < c && b < d).then_some((a, b, c, d))
    }

    fn cast_box(&self, camera_from_box: &Iso3, half: &Vec3, id: u16, out: &mut RenderedFrame) {
        let corners: [Point3; 8] = std::array::from_fn(|i| {
            let s = |bit: usize| if i & bit == 0 { -1.0 } else { 1.0 };
            camera_from_box * Point3::new(s(1) * half.x, s(2) * half.y, s(4) * half.z)
        });
        let Some((u0, v0, u1, v1)) = self.bbox(&corners) else { return };
        let box_from_camera = camera_from_box.inverse();
        let r = box_from_camera.rotation.to_rotation_matrix().matrix().cast::<f32>();
        let (ca, cb, cc) =
            (r.column(0).into_owned(), r.column(1).into_owned(), r.column(2).into_owned());
        let o = box_from_camera.translation.vector.cast::<f32>();
        let hb = half.cast::<f32>();
        let (lo, hi) = (-hb - o, hb - o);
        let w = self.camera.width as usize;
        for v in v0..v1 {
            let row = v * w;
            for u in u0..u1 {
                let i = row + u;
                let ray = self.rays[i];
                // Box-frame direction of the ray (x, y, 1); slab test without branches.
                let d = ca * ray[0] + cb * ray[1] + cc;
                let inv = Vector3::new(1.0 / d.x, 1.0 / d.y, 1.0 / d.z);
                let ta = lo.component_mul(&inv);
                let tb = hi.component_mul(&inv);
                let (nx, ny, nz) = (fmin(ta.x, tb.x), fmin(ta.y, tb.y), fmin(ta.z, tb.z));
                let t_near = fmax(fmax(nx, ny), nz);
                let t_far = fmin(fmin(fmax(ta.x, tb.x), fmax(ta.y, tb.y)), fmax(ta.z, tb.z));
                let best = out.true_depth_m[i];
                if !(t_near > 0.0 && t_near <= t_far && t_near < best) {
                    continue;
                }
                // The entry face is the slab whose entry distance is t_near; entering
                // through the +side means the ray runs towards −axis.
                let k = if nx == t_near {
                    0
                } else if ny == t_near {
                    1
                } else {
                    2
                };
                out.true_depth_m[i] = t_near;
                out.surface[i] = id;
                out.face[i] = k as u8 * 2 + u8::from(d[k] < 0.0);
            }
        }
    }

    fn cast_capsule(&self, a: &Point3, b: &Point3, radius: f64, id: u16, out: &mut RenderedFrame) {
        // The axis-aligned box around both end spheres.
        let lo = a.coords.inf(&b.coords) - Vec3::repeat(radius);
        let hi = a.coords.sup(&b.coords) + Vec3::repeat(radius);
        let corners: [Point3; 8] = std::array::from_fn(|i| {
            Point3::new(
                if i & 1 == 0 { lo.x } else { hi.x },
                if i & 2 == 0 { lo.y } else { hi.y },
                if i & 4 == 0 { lo.z } else { hi.z },
            )
        });
        let Some((u0, v0, u1, v1)) = self.bbox(&corners) else { return };
        let (pa, pb) = (a.coords.cast::<f32>(), b.coords.cast::<f32>());
        let ba = pb - pa;
        let baba = ba.dot(&ba);
        let r = radius as f32;
        let w = self.camera.width as usize;
        // The ray starts at the camera centre, so the vector from `a` to the origin is −a.
        let oa = -pa;
        let baoa = ba.dot(&oa);
        let oaoa = oa.dot(&oa);
        for v in v0..v1 {
            for u in u0..u1 {
                let i = v * w + u;
                let ray = self.rays[i];
                let d = Vector3::new(ray[0], ray[1], 1.0f32);
                let bard = ba.dot(&d);
                let rdoa = d.dot(&oa);
                let dd = d.dot(&d);
                let qa = baba * dd - bard * bard;
                let qb = baba * rdoa - baoa * bard;
                let qc = baba * oaoa - baoa * baoa - r * r * baba;
                let disc = qb * qb - qa * qc;
                if disc < 0.0 {
                    continue;
                }
                let mut t = if qa.abs() > 1e-12 { (-qb - disc.sqrt()) / qa } else { f32::INFINITY };
                let y = baoa + t * bard;
                if !(y > 0.0 && y < baba) {
                    // The caps: spheres at the ends.
                    let c = if y <= 0.0 { oa } else { oa - ba };
                    let sb = d.dot(&c);
                    let sc = c.dot(&c) - r * r;
                    let sdisc = sb * sb - dd * sc;
                    if sdisc < 0.0 {
                        continue;
                    }
                    t = (-sb - sdisc.sqrt()) / dd;
                }
                if !(t > 0.0 && t < out.true_depth_m[i]) {
                    continue;
                }
                out.true_depth_m[i] = t;
                out.surface[i] = id;
                out.face[i] = CURVED;
            }
        }
    }

    /// Labels, shading, texture, noise, holes and quantisation.
    fn finish(
        &self,
        scene: &Scene,
        surfaces: &[SurfaceInfo],
        light: &Vector3<f32>,
        noise_key: u64,
        out: &mut RenderedFrame,
    ) {
        let w = self.camera.width as usize;
        let noise = &self.noise;
        let sigma_k = noise.sigma_m(1.0) as f32;
        let (min_z, max_z) = (noise.min_range_m as f32, noise.max_range_m as f32);
        let grazing = noise.grazing_cos as f32;
        let edge = noise.edge_jump_m as f32;
        let edge_p = (noise.edge_hole_probability * 65536.0) as u64;
        let colour_sigma = noise.colour_noise as f32 / 255.0;
        let key = mix(noise_key);
        let floor = scene.room.floor;
        let floor_inv = if floor.texture_m > 0.0 { 1.0 / floor.texture_m } else { 0.0 };
        let h = self.camera.height as usize;
        let n = w * h;
        let RenderedFrame { true_depth_m, surface, face: faces, labels, depth_mm, rgb, .. } = out;
        let (true_depth, surface, faces) = (&true_depth_m[..n], &surface[..n], &faces[..n]);
        let (labels, depth_mm, rgb) = (&mut labels[..n], &mut depth_mm[..n], &mut rgb[..n * 3]);
        for v in 0..h {
            let row = v * w;
            // Row slices of length w let the compiler drop the bounds checks below.
            let depth_row = &true_depth[row..row + w];
            let below_row = if v + 1 < h { &true_depth[row + w..row + 2 * w] } else { depth_row };
            let rays_row = &self.rays[row..row + w];
            let (surface_row, face_row) = (&surface[row..row + w], &faces[row..row + w]);
            let labels_row = &mut labels[row..row + w];
            let out_depth_row = &mut depth_mm[row..row + w];
            let rgb_row = &mut rgb[row * 3..(row + w) * 3];
            for (u, px) in rgb_row.chunks_exact_mut(3).enumerate().take(w) {
                let i = row + u;
                let z = depth_row[u];
                let ray = rays_row[u];
                let id = surface_row[u];
                let s = &surfaces[id as usize];
                let face = face_row[u];
                let p_cam = Vector3::new(ray[0] * z, ray[1] * z, z);
                let normal = if face == CURVED {
                    match s.capsule {
                        Some((a, b, r)) => {
                            let ba = b - a;
                            let along = ((p_cam - a).dot(&ba) / ba.dot(&ba)).clamp(0.0, 1.0);
                            (p_cam - (a + ba * along)) / r
                        }
                        None => Vector3::zeros(),
                    }
                } else {
                    s.face_normals[face as usize]
                };
                labels_row[u] = s.label as u8;
                let hash = pixel_hash(key, i as u64);
                let cos = -(normal.x * ray[0] + normal.y * ray[1] + normal.z) * ray[2];
                let mut depth = 0u16;
                if z >= min_z && z <= max_z && cos >= grazing {
                    let noisy = z + sigma_k * z * z * self.normals.sample(hash);
                    depth = round_bits(fmax(noisy * 1000.0, 0.0)) as u16;
                }
                // The depth-edge test first: it is rarely true and so predictable, the coin
                // toss after it is not.
                let right = if u + 1 < w { depth_row[u + 1] } else { z };
                let at_edge = (right - z).abs() > edge || (below_row[u] - z).abs() > edge;
                if at_edge && (hash >> 16) & 0xffff < edge_p {
                    depth = 0;
                }
                out_depth_row[u] = depth;

                // The floor is the room's +y wall, seen with its normal −y (face 2).
                let m = if id == 0 && face == 2 { &floor } else { &s.material };
                let tex = if m.texture_m > 0.0 && face != CURVED {
                    // Cells on the face's own plane: the two local axes other than its normal.
                    let axis = face as usize / 2;
                    let [ra, rb] = &s.plane_rows[axis];
                    let [oa, ob] = s.plane_offsets[axis];
                    let inv = if id == 0 && face == 2 { floor_inv } else { s.inv_texture };
                    let a = (ra.dot(&p_cam) + oa) * inv;
                    let b = (rb.dot(&p_cam) + ob) * inv;
                    let (ca, cb) = (fast_floor(a), fast_floor(b));
                    if m.checker {
                        if (ca + cb) & 1 == 0 { 1.0 } else { 0.06 }
                    } else {
                        1.0 + m.contrast * self.texture[((ca & 63) << 6 | (cb & 63)) as usize]
                    }
                } else {
                    1.0
                };
                let lit = if face == CURVED {
                    0.35 + 0.65 * fmax(-normal.dot(light), 0.0)
                } else {
                    s.face_shade[face as usize]
                };
                let shade = lit * tex;
                // One grain sample per pixel: sensor noise is mostly in luminance.
                let grain = colour_sigma * self.normals.sample(hash >> 40);
                for (c, out) in px.iter_mut().enumerate() {
                    let linear = fmin(fmax(m.albedo[c] * shade + grain, 0.0), 1.0);
                    // Display gamma 2 (a square root, one instruction) instead of the sRGB
                    // curve: within a few levels of it, and the camera's own curve is not
                    // sRGB either.
                    *out = round_bits(linear.sqrt() * 255.0) as u8;
                }
            }
        }
    }
}

/// A cheap per-pixel hash of the frame's noise key (one multiply and a fold): enough to
/// decorrelate neighbouring pixels' noise, and a pure function of its inputs.
#[inline]
fn pixel_hash(key: u64, i: u64) -> u64 {
    let h = (key ^ i).wrapping_mul(0x9e37_79b9_7f4a_7c15);
    h ^ (h >> 29)
}

/// `min` for values that are never NaN here (the IEEE-careful `f32::min` costs several
/// instructions in the innermost loop).
#[inline]
fn fmin(a: f32, b: f32) -> f32 {
    if a < b { a } else { b }
}

/// `max` counterpart of [`fmin`].
#[inline]
fn fmax(a: f32, b: f32) -> f32 {
    if a > b { a } else { b }
}

/// `x` in `[0, 2²²)` rounded to the nearest integer, read from the mantissa of `x + 2²³`:
/// no float-to-integer conversion, whose saturating form costs a handful of instructions
/// in the innermost loop.
#[inline]
fn round_bits(x: f32) -> u32 {
    (x + 8_388_608.0).to_bits() & 0x7f_ffff
}

/// `floor` of `x` in `(−2²¹, 2²¹)` by the same trick, off by one only at exact integers
/// (which does not matter for texture cells): `x − 0.5 + 1.5 · 2²³` holds `round(x − 0.5)`
/// in its mantissa, offset by 2²².
#[inline]
fn fast_floor(x: f32) -> i64 {
    i64::from((x - 0.5 + 12_582_912.0).to_bits() & 0x7f_ffff) - 4_194_304
}

/// The camera-frame facts of one surface.
fn surface_info(
    camera_from_shape: &Iso3,
    light: &Vector3<f32>,
    material: Material,
    label: Label,
    capsule: Option<(Vector3<f32>, Vector3<f32>, f32)>,
) -> SurfaceInfo {
    let shape_from_camera = camera_from_shape.inverse();
    let rc = camera_from_shape.rotation.to_rotation_matrix().matrix().cast::<f32>();
    let mut face_normals = [Vector3::zeros(); 6];
    for (k, n) in face_normals.iter_mut().enumerate() {
        let mut local = Vector3::zeros();
        local[k / 2] = if k % 2 == 1 { 1.0 } else { -1.0 };
        *n = rc * local;
    }
    let rot = shape_from_camera.rotation.to_rotation_matrix().matrix().cast::<f32>();
    let trans = shape_from_camera.translation.vector.cast::<f32>();
    let row = |k: usize| rot.row(k).transpose();
    let plane_axes = [(1, 2), (0, 2), (0, 1)];
    SurfaceInfo {
        plane_rows: plane_axes.map(|(a, b)| [row(a), row(b)]),
        plane_offsets: plane_axes.map(|(a, b)| [trans[a], trans[b]]),
        inv_texture: if material.texture_m > 0.0 { 1.0 / material.texture_m } else { 0.0 },
        face_shade: face_normals.map(|n| 0.35 + 0.65 * fmax(-n.dot(light), 0.0)),
        material,
        label,
        face_normals,
        capsule,
    }
}
