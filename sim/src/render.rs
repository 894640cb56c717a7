//! The simulated D435: ray-cast colour and depth aligned to colour, with Intel's depth-noise
//! model, 1 mm quantisation, holes at grazing angles, depth edges and the minimum range,
//! and ground-truth labels per pixel. The hard world (issue 24, [`DepthNoise::hard`] and
//! [`Exposure`]) adds holes on dark, glossy and clear materials, flying pixels, the IR
//! pattern's correlated error, motion blur and auto-exposure gain.
//!
//! Each primitive is cast only over the pixels of its projected bounding box, so a frame
//! costs about one room intersection per pixel plus the objects' screen area.

use nalgebra::Vector3;
use vrgps_geometry::{CameraModel, Iso3, Point3, Vec3};

use crate::rng::{mix, normal_from_bytes};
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
    /// Whether materials' `depth_return` is applied (holes on dark, specular and
    /// transparent surfaces, in blobs of 4×4 pixels).
    pub material_holes: bool,
    /// Probability that a depth-edge pixel that keeps its depth is a flying pixel: a depth
    /// between its own surface's and its neighbour's across the edge.
    pub flying_probability: f64,
    /// RMS of the IR pattern's spatially correlated error (blocks of 8×8 pixels), as a
    /// multiple of the pixel noise `sigma_m(z)`.
    pub ir_pattern: f64,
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
            material_holes: false,
            flying_probability: 0.0,
            ir_pattern: 0.0,
        }
    }
}

/// What the colour camera's exposure does to one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Exposure {
    /// Auto-exposure's gain on linear intensity (1: as lit).
    pub gain: f32,
    /// Motion blur during the exposure, pixels along image x and y (the image's motion
    /// over the exposure time).
    pub blur_px: [f32; 2],
}

impl Default for Exposure {
    fn default() -> Self {
        Exposure { gain: 1.0, blur_px: [0.0; 2] }
    }
}

impl DepthNoise {
    /// The D435 as it fails in a lab (issue 24): materials without depth, flying pixels at
    /// edges and the IR pattern's correlated error on top of the defaults.
    pub fn hard() -> Self {
        DepthNoise {
            material_holes: true,
            flying_probability: 0.35,
            ir_pattern: 0.7,
            ..DepthNoise::default()
        }
    }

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
    /// What each pixel shows: `surface << 8 | face`, where surface 0 is the room and
    /// otherwise primitive index + 1, and face is `axis * 2 + (1 if the −side is seen)`, or
    /// [`CURVED`] for capsules. One 32-bit word, so the casting loops stay one lane wide.
    hit: Vec<u32>,
}

/// The eight corners, in the camera frame, of the box of half extents `half` centred in
/// the frame `camera_from_box` (corner `i` has bit 0, 1, 2 for its x, y, z side), as
/// [`Renderer::bbox`] takes them.
fn box_corners(camera_from_box: &Iso3, half: &Vec3) -> [Point3; 8] {
    std::array::from_fn(|i| {
        let s = |bit: usize| if i & bit == 0 { -1.0 } else { 1.0 };
        camera_from_box * Point3::new(s(1) * half.x, s(2) * half.y, s(4) * half.z)
    })
}

/// Face code of a curved surface, whose normal is computed per pixel.
const CURVED: u32 = 255;

/// Renders scenes through one camera.
pub struct Renderer {
    camera: CameraModel,
    /// Unit-depth ray `(x, y)` of every pixel, distortion included, as separate arrays so
    /// that the per-pixel loops vectorise.
    ray_x: Vec<f32>,
    ray_y: Vec<f32>,
    /// `1 / |(x, y, 1)|` of every pixel's ray.
    ray_inv_norm: Vec<f32>,
    /// The largest distance, pixels, between a pixel and where it would be without lens
    /// distortion, plus a safety pixel: screen bounds are widened by it.
    distortion_margin_px: f64,
    /// The widest SIMD instruction set of this CPU, chosen once. Every operation is exactly
    /// rounded IEEE arithmetic (no fused multiply-add, no approximate reciprocals), so each
    /// instruction set gives the same bytes.
    arch: pulp::Arch,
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
    /// Lambert shading of the six faces under the scene's light.
    face_shade: [f32; 6],
    /// Camera-frame normals of the six faces (−x, +x, −y, +y, −z, +z).
    face_normals: [Vector3<f32>; 6],
    /// Capsule segment in the camera frame (curved surfaces only).
    capsule: Option<(Vector3<f32>, Vector3<f32>, f32)>,
}

/// Per-row working arrays of the finishing pass: what the surface runs of a row hand to the
/// per-pixel noise and colour loop.
#[derive(Default)]
struct RowScratch {
    /// Cosine between the surface normal and the ray back to the camera.
    cos: Vec<f32>,
    /// Lighting times texture.
    shade: Vec<f32>,
    /// Linear albedo per channel.
    albedo: [Vec<f32>; 3],
    /// Depth of the right-hand neighbour (the pixel itself at the row's end).
    right: Vec<f32>,
    /// 8-bit colour per channel, before interleaving.
    colour: [Vec<u8>; 3],
    /// The surface's depth return.
    depth_return: Vec<f32>,
}

impl RowScratch {
    fn new(w: usize) -> Self {
        let v = || vec![0.0f32; w];
        RowScratch {
            cos: v(),
            shade: v(),
            albedo: [v(), v(), v()],
            right: v(),
            colour: [vec![0; w], vec![0; w], vec![0; w]],
            depth_return: v(),
        }
    }
}

impl Renderer {
    /// A renderer for `camera` with the default noise model.
    pub fn new(camera: CameraModel) -> Self {
        let n = (camera.width * camera.height) as usize;
        let (mut ray_x, mut ray_y, mut ray_inv_norm) =
            (Vec::with_capacity(n), Vec::with_capacity(n), Vec::with_capacity(n));
        let mut margin: f64 = 0.0;
        for v in 0..camera.height {
            for u in 0..camera.width {
                let [x, y] = camera.ray([f64::from(u), f64::from(v)]);
                ray_x.push(x as f32);
                ray_y.push(y as f32);
                ray_inv_norm.push((1.0 / (x * x + y * y + 1.0).sqrt()) as f32);
                let (pu, pv) = (x * camera.fx + camera.cx, y * camera.fy + camera.cy);
                margin = margin.max((pu - f64::from(u)).abs()).max((pv - f64::from(v)).abs());
            }
        }
        Renderer {
            camera,
            ray_x,
            ray_y,
            ray_inv_norm,
            distortion_margin_px: margin + 2.0,
            arch: pulp::Arch::new(),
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
        self.render_exposed(scene, world_from_camera, noise_key, &Exposure::default(), out);
    }

    /// [`Renderer::render`] with the colour camera's exposure: its gain and motion blur.
    pub fn render_exposed(
        &self,
        scene: &Scene,
        world_from_camera: &Iso3,
        noise_key: u64,
        exposure: &Exposure,
        out: &mut RenderedFrame,
    ) {
        let exposure = *exposure;
        self.arch.dispatch(RenderOp {
            renderer: self,
            scene,
            world_from_camera,
            noise_key,
            exposure,
            out,
        });
    }

    /// [`Renderer::render`] on the baseline instruction set, for the test that every
    /// instruction set gives the same bytes.
    #[doc(hidden)]
    pub fn render_baseline(
        &self,
        scene: &Scene,
        world_from_camera: &Iso3,
        noise_key: u64,
        out: &mut RenderedFrame,
    ) {
        self.render_inlined(scene, world_from_camera, noise_key, &Exposure::default(), out);
    }

    /// The whole frame, inlined into the dispatcher's instruction-set-specific copy.
    #[inline(always)]
    fn render_inlined(
        &self,
        scene: &Scene,
        world_from_camera: &Iso3,
        noise_key: u64,
        exposure: &Exposure,
        out: &mut RenderedFrame,
    ) {
        let n = (self.camera.width * self.camera.height) as usize;
        out.width = self.camera.width;
        out.height = self.camera.height;
        out.true_depth_m.resize(n, 0.0);
        out.hit.resize(n, 0);
        out.labels.resize(n, 0);
        out.rgb.resize(n * 3, 0);
        out.depth_mm.resize(n, 0);
        let camera_from_world = world_from_camera.inverse();
        let light = (camera_from_world.rotation * scene.light_dir).cast::<f32>();
        let mut surfaces = Vec::with_capacity(scene.primitives.len() + 1);
        surfaces.push(surface_info(&camera_from_world, &light, scene.room.wall, Label::Room, None));
        self.cast_room(scene, world_from_camera, out);
        for (index, prim) in scene.primitives.iter().enumerate() {
            let id = index as u32 + 1;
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
                Shape::Cylinder { half_height, radius } => {
                    self.cast_cylinder(&camera_from_shape, half_height, radius, id, out);
                    // The side's normals are the capsule's along the axis; the caps are
                    // faces ±y.
                    let a = camera_from_shape * Point3::new(0.0, -half_height, 0.0);
                    let b = camera_from_shape * Point3::new(0.0, half_height, 0.0);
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
        self.finish(scene, &surfaces, &light, noise_key, exposure.gain, out);
        motion_blur(out, exposure.blur_px);
    }

    /// The room seen from inside: the exit point of each ray from the room's box.
    #[inline(always)]
    fn cast_room(&self, scene: &Scene, world_from_camera: &Iso3, out: &mut RenderedFrame) {
        let r = world_from_camera.rotation.to_rotation_matrix().matrix().cast::<f32>();
        let o = world_from_camera.translation.vector.cast::<f32>();
        let (lo, hi) = (scene.room.min.cast::<f32>(), scene.room.max.cast::<f32>());
        // Distances from the camera to the walls on either side, both positive inside.
        let (to_hi, to_lo) = (hi - o, o - lo);
        let n = self.ray_x.len();
        let (rx, ry) = (&self.ray_x[..n], &self.ray_y[..n]);
        let (depth, hit) = (&mut out.true_depth_m[..n], &mut out.hit[..n]);
        for i in 0..n {
            let (x, y) = (rx[i], ry[i]);
            let mut best = f32::INFINITY;
            let mut face = 0u32;
            for k in 0..3 {
                let d = r[(k, 0)] * x + r[(k, 1)] * y + r[(k, 2)];
                let positive = d > 0.0;
                // A ray parallel to the walls divides by +0 and gets +∞.
                let t = if positive { to_hi[k] } else { to_lo[k] } / d.abs();
                // Seen from inside, the wall's normal points back along −d.
                let code = k as u32 * 2 + u32::from(!positive);
                face = if t < best { code } else { face };
                best = fmin(t, best);
            }
            depth[i] = best;
            hit[i] = face;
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

    #[inline(always)]
    fn cast_box(&self, camera_from_box: &Iso3, half: &Vec3, id: u32, out: &mut RenderedFrame) {
        let Some((u0, v0, u1, v1)) = self.bbox(&box_corners(camera_from_box, half)) else {
            return;
        };
        let box_from_camera = camera_from_box.inverse();
        let r = box_from_camera.rotation.to_rotation_matrix().matrix().cast::<f32>();
        let (ca, cb, cc) =
            (r.column(0).into_owned(), r.column(1).into_owned(), r.column(2).into_owned());
        let o = box_from_camera.translation.vector.cast::<f32>();
        let hb = half.cast::<f32>();
        let (lo, hi) = (-hb - o, hb - o);
        let w = self.camera.width as usize;
        let id = id << 8;
        for v in v0..v1 {
            let (a, b) = (v * w + u0, v * w + u1);
            let (rx, ry) = (&self.ray_x[a..b], &self.ray_y[a..b]);
            let depth = &mut out.true_depth_m[a..b];
            let hit = &mut out.hit[a..b];
            let len = rx.len().min(ry.len()).min(depth.len()).min(hit.len());
            for j in 0..len {
                let (x, y) = (rx[j], ry[j]);
                // Box-frame direction of the ray (x, y, 1); slab test without branches.
                let (dx, dy, dz) = (
                    ca.x * x + cb.x * y + cc.x,
                    ca.y * x + cb.y * y + cc.y,
                    ca.z * x + cb.z * y + cc.z,
                );
                let (ix, iy, iz) = (1.0 / dx, 1.0 / dy, 1.0 / dz);
                let (ax, bx) = (lo.x * ix, hi.x * ix);
                let (ay, by) = (lo.y * iy, hi.y * iy);
                let (az, bz) = (lo.z * iz, hi.z * iz);
                let (nx, ny, nz) = (fmin(ax, bx), fmin(ay, by), fmin(az, bz));
                let t_near = fmax(fmax(nx, ny), nz);
                let t_far = fmin(fmin(fmax(ax, bx), fmax(ay, by)), fmax(az, bz));
                let best = depth[j];
                let seen = (t_near > 0.0) & (t_near <= t_far) & (t_near < best);
                // The entry face is the slab whose entry distance is t_near; entering
                // through the +side means the ray runs towards −axis.
                let fx = u32::from(dx < 0.0);
                let fy = 2 + u32::from(dy < 0.0);
                let fz = 4 + u32::from(dz < 0.0);
                let face = if nx == t_near {
                    fx
                } else if ny == t_near {
                    fy
                } else {
                    fz
                };
                depth[j] = if seen { t_near } else { best };
                hit[j] = if seen { id | face } else { hit[j] };
            }
        }
    }

    /// A cylinder about its frame's y axis: the side is [`CURVED`], the caps faces ±y.
    fn cast_cylinder(
        &self,
        camera_from_shape: &Iso3,
        half_height: f64,
        radius: f64,
        id: u32,
        out: &mut RenderedFrame,
    ) {
        let around = Vec3::new(radius, half_height, radius);
        let Some((u0, v0, u1, v1)) = self.bbox(&box_corners(camera_from_shape, &around)) else {
            return;
        };
        let shape_from_camera = camera_from_shape.inverse();
        let r = shape_from_camera.rotation.to_rotation_matrix().matrix().cast::<f32>();
        let (ca, cb, cc) =
            (r.column(0).into_owned(), r.column(1).into_owned(), r.column(2).into_owned());
        let o = shape_from_camera.translation.vector.cast::<f32>();
        let (hh, rr) = (half_height as f32, (radius * radius) as f32);
        let w = self.camera.width as usize;
        let (side, top, bottom) = (id << 8 | CURVED, id << 8 | 3, id << 8 | 2);
        for v in v0..v1 {
            for u in u0..u1 {
                let i = v * w + u;
                let (x, y) = (self.ray_x[i], self.ray_y[i]);
                let d = ca * x + cb * y + cc;
                let mut best = out.true_depth_m[i];
                let mut code = None;
                let a = d.x * d.x + d.z * d.z;
                if a > 1e-12 {
                    let b = o.x * d.x + o.z * d.z;
                    let c = o.x * o.x + o.z * o.z - rr;
                    let disc = b * b - a * c;
                    if disc >= 0.0 {
                        let t = (-b - disc.sqrt()) / a;
                        if t > 0.0 && t < best && (o.y + t * d.y).abs() <= hh {
                            best = t;
                            code = Some(side);
                        }
                    }
                }
                if d.y.abs() > 1e-12 {
                    for (cap, face) in [(hh, top), (-hh, bottom)] {
                        let t = (cap - o.y) / d.y;
                        let (px, pz) = (o.x + t * d.x, o.z + t * d.z);
                        if t > 0.0 && t < best && px * px + pz * pz <= rr {
                            best = t;
                            code = Some(face);
                        }
                    }
                }
                if let Some(code) = code {
                    out.true_depth_m[i] = best;
                    out.hit[i] = code;
                }
            }
        }
    }

    #[inline(always)]
    fn cast_capsule(&self, a: &Point3, b: &Point3, radius: f64, id: u32, out: &mut RenderedFrame) {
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
        let code = id << 8 | CURVED;
        for v in v0..v1 {
            for u in u0..u1 {
                let i = v * w + u;
                let d = Vector3::new(self.ray_x[i], self.ray_y[i], 1.0f32);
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
                out.hit[i] = code;
            }
        }
    }

    /// Labels, shading, texture, noise, holes and quantisation, row by row: first each run
    /// of pixels that show the same face (whose constants are then loop-invariant), then one
    /// uniform per-pixel loop for noise and colour.
    #[inline(always)]
    fn finish(
        &self,
        scene: &Scene,
        surfaces: &[SurfaceInfo],
        light: &Vector3<f32>,
        noise_key: u64,
        gain: f32,
        out: &mut RenderedFrame,
    ) {
        let w = self.camera.width as usize;
        let h = self.camera.height as usize;
        let noise = &self.noise;
        let sigma_k = noise.sigma_m(1.0) as f32;
        let (min_z, max_z) = (noise.min_range_m as f32, noise.max_range_m as f32);
        let grazing = noise.grazing_cos as f32;
        let edge = noise.edge_jump_m as f32;
        let edge_p = (noise.edge_hole_probability * 256.0).round() as u32;
        let colour_sigma = noise.colour_noise as f32 / 255.0;
        let material_holes = noise.material_holes;
        let flying_p = (noise.flying_probability * 256.0).round() as u32;
        let pattern_k = (noise.ir_pattern * noise.sigma_m(1.0)) as f32;
        let blocks_per_row = (w / 4 + 1) as u32;
        let hard_failures = material_holes || flying_p > 0 || pattern_k != 0.0;
        let key = {
            let k = mix(noise_key);
            (k ^ (k >> 32)) as u32
        };
        let floor = scene.room.floor;
        let mut scratch = RowScratch::new(w);
        let RenderedFrame { true_depth_m, hit, labels, depth_mm, rgb, .. } = out;
        for v in 0..h {
            let row = v * w;
            let depth_row = &true_depth_m[row..row + w];
            let below_row = if v + 1 < h { &true_depth_m[row + w..row + 2 * w] } else { depth_row };
            let hit_row = &hit[row..row + w];
            let rx = &self.ray_x[row..row + w];
            let ry = &self.ray_y[row..row + w];
            let inv_norm = &self.ray_inv_norm[row..row + w];
            let labels_row = &mut labels[row..row + w];
            // The runs of one face.
            let mut start = 0;
            while start < w {
                let code = hit_row[start];
                let mut end = start + 1;
                while end < w && hit_row[end] == code {
                    end += 1;
                }
                let s = &surfaces[(code >> 8) as usize];
                let face = code & 0xff;
                // The floor is the room's +y wall, seen with its normal −y (face 2).
                let material = if code == 2 { &floor } else { &s.material };
                labels_row[start..end].fill(s.label as u8);
                scratch.depth_return[start..end].fill(if material_holes {
                    material.depth_return
                } else {
                    1.0
                });
                for (c, albedo) in scratch.albedo.iter_mut().enumerate() {
                    albedo[start..end].fill(material.albedo[c]);
                }
                let run = Run {
                    rx: &rx[start..end],
                    ry: &ry[start..end],
                    inv_norm: &inv_norm[start..end],
                    z: &depth_row[start..end],
                    cos: &mut scratch.cos[start..end],
                    shade: &mut scratch.shade[start..end],
                };
                if face == CURVED {
                    if let Some(capsule) = s.capsule {
                        run.curved(capsule, light);
                    }
                } else {
                    let face = face as usize;
                    let axis = face / 2;
                    let inv_texture =
                        if material.texture_m > 0.0 { 1.0 / material.texture_m } else { 0.0 };
                    let texture = (material.texture_m > 0.0).then_some(TextureRun {
                        rows: &s.plane_rows[axis],
                        offsets: s.plane_offsets[axis],
                        inv_cell: inv_texture,
                        material,
                    });
                    run.flat(&s.face_normals[face], s.face_shade[face], texture);
                }
                start = end;
            }

            // Noise, holes, quantisation and colour: the same work for every pixel.
            scratch.right[..w - 1].copy_from_slice(&depth_row[1..]);
            scratch.right[w - 1] = depth_row[w - 1];
            let out_depth = &mut depth_mm[row..row + w];
            let cos = &scratch.cos[..w];
            let shade = &scratch.shade[..w];
            let right = &scratch.right[..w];
            let [ar, ag, ab] = &scratch.albedo;
            let (ar, ag, ab) = (&ar[..w], &ag[..w], &ab[..w]);
            let [cr, cg, cb] = &mut scratch.colour;
            let (cr, cg, cb) = (&mut cr[..w], &mut cg[..w], &mut cb[..w]);
            for u in 0..w {
                let z = depth_row[u];
                let hash = pixel_hash(key, (row + u) as u32);
                let hash2 = rehash(hash);
                let measured = (z >= min_z) & (z <= max_z) & (cos[u] >= grazing);
                let noisy = z + sigma_k * z * z * normal_from_bytes(hash);
                let depth = round_bits(fmax(noisy * 1000.0, 0.0));
                let at_edge = ((right[u] - z).abs() > edge) | ((below_row[u] - z).abs() > edge);
                let hole = at_edge & (rehash(hash2) >> 24 < edge_p);
                out_depth[u] = if measured & !hole { depth as u16 } else { 0 };
                // One grain sample per pixel: sensor noise is mostly in luminance.
                let grain = colour_sigma * normal_from_bytes(hash2);
                cr[u] = encode_colour((ar[u] * shade[u] + grain) * gain);
                cg[u] = encode_colour((ag[u] * shade[u] + grain) * gain);
                cb[u] = encode_colour((ab[u] * shade[u] + grain) * gain);
            }
            // The hard world's failures, in a pass of their own so that the kind world's
            // loop stays as fast as it was.
            if hard_failures {
                let depth_return = &scratch.depth_return[..w];
                let block_row = (v / 4) as u32 * blocks_per_row;
                let pattern_row = (v / 8) as u32 * blocks_per_row;
                for u in 0..w {
                    let d = out_depth[u];
                    if d == 0 {
                        continue;
                    }
                    let z = depth_row[u];
                    let hash3 = rehash(rehash(pixel_hash(key, (row + u) as u32)));
                    // The IR pattern's error is shared by a block of 8×8 pixels.
                    let pattern = normal_from_bytes(pixel_hash(
                        key ^ 0x2545_f491,
                        pattern_row + (u / 8) as u32,
                    ));
                    let (dr, db) = (right[u] - z, below_row[u] - z);
                    let at_edge = (dr.abs() > edge) | (db.abs() > edge);
                    // A flying pixel: part way across the edge, towards the larger jump.
                    let across = if dr.abs() > db.abs() { dr } else { db };
                    let flying = at_edge & ((hash3 >> 16) & 0xff < flying_p);
                    let share = (hash3 & 0xffff) as f32 * (1.0 / 65536.0);
                    let moved =
                        pattern_k * z * z * pattern + if flying { across * share } else { 0.0 };
                    // Materials: three pixels in four follow their 4×4 blob's coin, the
                    // rest their own (each coin uniform: the share with depth is the
                    // return).
                    let blob = pixel_hash(key ^ 0x68e3_1da4, block_row + (u / 4) as u32) >> 24;
                    let own = (hash3 >> 8) & 0xff;
                    let coin = (if hash3 & 3 != 0 { blob } else { own }) as f32 * (1.0 / 256.0);
                    let mm = round_bits(fmax(f32::from(d) + moved * 1000.0, 0.0)) as u16;
                    out_depth[u] = if coin >= depth_return[u] { 0 } else { mm.max(1) };
                }
            }
            let rgb_row = &mut rgb[row * 3..(row + w) * 3];
            for (px, ((r, g), b)) in rgb_row.chunks_exact_mut(3).zip(cr.iter().zip(&*cg).zip(&*cb))
            {
                px[0] = *r;
                px[1] = *g;
                px[2] = *b;
            }
        }
    }
}

/// One [`Renderer::render`] call as a `pulp` operation: `with_simd` is compiled once per
/// instruction set and everything below it is inlined into that copy.
struct RenderOp<'a> {
    renderer: &'a Renderer,
    scene: &'a Scene,
    world_from_camera: &'a Iso3,
    noise_key: u64,
    exposure: Exposure,
    out: &'a mut RenderedFrame,
}

impl pulp::WithSimd for RenderOp<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) {
        let RenderOp { renderer, scene, world_from_camera, noise_key, exposure, out } = self;
        renderer.render_inlined(scene, world_from_camera, noise_key, &exposure, out);
    }
}

/// The pixels of one row that show the same face, and where their shading goes.
struct Run<'a> {
    rx: &'a [f32],
    ry: &'a [f32],
    inv_norm: &'a [f32],
    z: &'a [f32],
    cos: &'a mut [f32],
    shade: &'a mut [f32],
}

/// What a textured flat face needs to find its texture cells.
struct TextureRun<'a> {
    rows: &'a [Vector3<f32>; 2],
    offsets: [f32; 2],
    inv_cell: f32,
    material: &'a Material,
}

impl Run<'_> {
    /// A flat face: one normal and one lighting value for the whole run.
    #[inline(always)]
    fn flat(self, normal: &Vector3<f32>, lit: f32, texture: Option<TextureRun<'_>>) {
        let n = self.rx.len();
        let (rx, ry, inv_norm, z) =
            (&self.rx[..n], &self.ry[..n], &self.inv_norm[..n], &self.z[..n]);
        let (cos, shade) = (&mut self.cos[..n], &mut self.shade[..n]);
        for j in 0..n {
            cos[j] = -(normal.x * rx[j] + normal.y * ry[j] + normal.z) * inv_norm[j];
        }
        let Some(t) = texture else {
            shade.fill(lit);
            return;
        };
        // Cells on the face's own plane: the two local axes other than its normal.
        let [ra, rb] = t.rows;
        let [oa, ob] = t.offsets;
        let (checker, contrast) = (t.material.checker, t.material.contrast);
        for j in 0..n {
            let (px, py, pz) = (rx[j] * z[j], ry[j] * z[j], z[j]);
            let a = (ra.x * px + ra.y * py + ra.z * pz + oa) * t.inv_cell;
            let b = (rb.x * px + rb.y * py + rb.z * pz + ob) * t.inv_cell;
            let (ca, cb) = (fast_floor(a), fast_floor(b));
            let tex = if checker {
                if (ca + cb) & 1 == 0 { 1.0 } else { 0.06 }
            } else {
                1.0 + contrast * texture_cell(ca, cb)
            };
            shade[j] = lit * tex;
        }
    }

    /// A capsule: the normal and lighting of every pixel from the segment.
    #[inline(always)]
    fn curved(self, (a, b, r): (Vector3<f32>, Vector3<f32>, f32), light: &Vector3<f32>) {
        let ba = b - a;
        let inv_baba = 1.0 / ba.dot(&ba);
        let inv_r = 1.0 / r;
        for j in 0..self.rx.len() {
            let (rx, ry, z) = (self.rx[j], self.ry[j], self.z[j]);
            let p = Vector3::new(rx * z, ry * z, z);
            let along = ((p - a).dot(&ba) * inv_baba).clamp(0.0, 1.0);
            let normal = (p - (a + ba * along)) * inv_r;
            self.cos[j] = -(normal.x * rx + normal.y * ry + normal.z) * self.inv_norm[j];
            self.shade[j] = 0.35 + 0.65 * fmax(-normal.dot(light), 0.0);
        }
    }
}

/// Motion blur of the colour image: a box filter of the blur's length along x, then along
/// y (a separable stand-in for a blur along the motion's direction). Depth is not blurred:
/// the D435's global-shutter IR imagers expose for far shorter.
fn motion_blur(out: &mut RenderedFrame, blur_px: [f32; 2]) {
    let (w, h) = (out.width as usize, out.height as usize);
    let taps = |b: f32| (b.abs().round() as usize).min(63);
    let (tx, ty) = (taps(blur_px[0]), taps(blur_px[1]));
    if tx >= 2 {
        // Each row padded with its end pixels, then a sliding sum over it.
        let before = tx / 2;
        let inverse = reciprocal(tx);
        let mut padded = vec![0u8; (w + tx) * 3];
        for v in 0..h {
            let row = &mut out.rgb[v * w * 3..(v + 1) * w * 3];
            for (k, px) in padded.chunks_exact_mut(3).enumerate() {
                let u = k.saturating_sub(before).min(w - 1);
                px.copy_from_slice(&row[u * 3..u * 3 + 3]);
            }
            let mut sum = [0u32; 3];
            for k in 0..tx {
                for c in 0..3 {
                    sum[c] += u32::from(padded[k * 3 + c]);
                }
            }
            for u in 0..w {
                for c in 0..3 {
                    row[u * 3 + c] = mean(sum[c], inverse);
                    sum[c] += u32::from(padded[(u + tx) * 3 + c]);
                    sum[c] -= u32::from(padded[u * 3 + c]);
                }
            }
        }
    }
    if ty >= 2 {
        // A sliding sum of whole rows: memory is read in order.
        let before = ty / 2;
        let inverse = reciprocal(ty);
        let source = out.rgb.clone();
        let row = |v: isize| {
            let v = v.clamp(0, h as isize - 1) as usize;
            &source[v * w * 3..(v + 1) * w * 3]
        };
        let mut sum = vec![0u32; w * 3];
        for k in 0..ty as isize {
            for (s, &b) in sum.iter_mut().zip(row(k - before as isize)) {
                *s += u32::from(b);
            }
        }
        for v in 0..h {
            let dst = &mut out.rgb[v * w * 3..(v + 1) * w * 3];
            for (d, s) in dst.iter_mut().zip(&sum) {
                *d = mean(*s, inverse);
            }
            let (add, sub) = (row((v + ty - before) as isize), row(v as isize - before as isize));
            for ((s, &a), &b) in sum.iter_mut().zip(add).zip(sub) {
                *s = *s + u32::from(a) - u32::from(b);
            }
        }
    }
}

/// The mean of 8-bit samples from their sum and `reciprocal(taps)`: a multiply and a
/// shift, not a division (which would not vectorise). Within one level of the exact mean.
#[inline(always)]
fn mean(sum: u32, inverse: u32) -> u8 {
    ((sum * inverse + (1 << 15)) >> 16).min(255) as u8
}

/// `2¹⁶ / taps`, for [`mean`].
fn reciprocal(taps: usize) -> u32 {
    (65536 + taps as u32 / 2) / taps as u32
}

/// Linear intensity to an 8-bit level: clamped, then display gamma 2 (a square root, one
/// instruction) instead of the sRGB curve: within a few levels of it, and the camera's own
/// curve is not sRGB either.
#[inline(always)]
fn encode_colour(linear: f32) -> u8 {
    round_bits(fmin(fmax(linear, 0.0), 1.0).sqrt() * 255.0) as u8
}

/// A cheap per-pixel hash of the frame's noise key (two multiplies and folds, 32-bit so that
/// it vectorises): enough to decorrelate neighbouring pixels' noise, and a pure function of
/// its inputs. Its four bytes give the depth noise.
#[inline(always)]
fn pixel_hash(key: u32, i: u32) -> u32 {
    let mut h = (key ^ i).wrapping_mul(0x9e37_79b9);
    h ^= h >> 16;
    h = h.wrapping_mul(0x85eb_ca6b);
    h ^ (h >> 13)
}

/// A further hash from one: the colour grain's, and from that the edge-hole coin's (its top
/// byte).
#[inline(always)]
fn rehash(h: u32) -> u32 {
    let h = h.wrapping_mul(0xc2b2_ae35);
    h ^ (h >> 16)
}

/// The texture value in `[−1, 1)` of cell `(a, b)`: a hash of the cell, computed rather than
/// looked up because table gathers are slow on current x86 microcode.
#[inline(always)]
fn texture_cell(a: i32, b: i32) -> f32 {
    let mut h = (a as u32).wrapping_mul(0x8da6_b343) ^ (b as u32).wrapping_mul(0xd816_3841);
    h = h.wrapping_mul(0x9e37_79b9);
    h ^= h >> 15;
    (h & 0xffff) as f32 / 32768.0 - 1.0
}

/// `min` for values that are never NaN here (the IEEE-careful `f32::min` costs several
/// instructions in the innermost loop).
#[inline(always)]
fn fmin(a: f32, b: f32) -> f32 {
    if a < b { a } else { b }
}

/// `max` counterpart of [`fmin`].
#[inline(always)]
fn fmax(a: f32, b: f32) -> f32 {
    if a > b { a } else { b }
}

/// `x` in `[0, 2²²)` rounded to the nearest integer, read from the mantissa of `x + 2²³`:
/// no float-to-integer conversion, whose saturating form costs a handful of instructions
/// in the innermost loop.
#[inline(always)]
fn round_bits(x: f32) -> u32 {
    (x + 8_388_608.0).to_bits() & 0x7f_ffff
}

/// `floor` of `x` in `(−2²¹, 2²¹)` by the same trick, off by one only at exact integers
/// (which does not matter for texture cells): `x − 0.5 + 1.5 · 2²³` holds `round(x − 0.5)`
/// in its mantissa, offset by 2²².
#[inline(always)]
fn fast_floor(x: f32) -> i32 {
    ((x - 0.5 + 12_582_912.0).to_bits() & 0x7f_ffff) as i32 - 4_194_304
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
        face_shade: face_normals.map(|n| 0.35 + 0.65 * fmax(-n.dot(light), 0.0)),
        material,
        label,
        face_normals,
        capsule,
    }
}
