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
}

/// Renders scenes through one camera.
pub struct Renderer {
    camera: CameraModel,
    /// Unit-depth ray `(x, y)` of every pixel, distortion included.
    rays: Vec<[f32; 2]>,
    normals: NormalTable,
    srgb: Vec<u8>,
    /// The noise model.
    pub noise: DepthNoise,
}

/// Per-pixel nearest hit during a render.
#[derive(Clone, Copy)]
struct Hit {
    t: f32,
    normal: [f32; 3],
    point: [f32; 3],
    label: Label,
    material: Material,
}

const LUT_SIZE: usize = 1024;

impl Renderer {
    /// A renderer for `camera` with the default noise model.
    pub fn new(camera: CameraModel) -> Self {
        let mut rays = Vec::with_capacity((camera.width * camera.height) as usize);
        for v in 0..camera.height {
            for u in 0..camera.width {
                let [x, y] = camera.ray([f64::from(u), f64::from(v)]);
                rays.push([x as f32, y as f32]);
            }
        }
        let srgb = (0..LUT_SIZE)
            .map(|i| {
                let linear = i as f64 / (LUT_SIZE - 1) as f64;
                let s = if linear <= 0.003_130_8 {
                    12.92 * linear
                } else {
                    1.055 * linear.powf(1.0 / 2.4) - 0.055
                };
                (s * 255.0).round().clamp(0.0, 255.0) as u8
            })
            .collect();
        Renderer { camera, rays, normals: NormalTable::new(), srgb, noise: DepthNoise::default() }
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
        let (w, h) = (self.camera.width as usize, self.camera.height as usize);
        let n = w * h;
        let camera_from_world = world_from_camera.inverse();
        let mut hits = vec![
            Hit {
                t: f32::INFINITY,
                normal: [0.0; 3],
                point: [0.0; 3],
                label: Label::Room,
                material: scene.room.wall
            };
            n
        ];
        self.cast_room(scene, world_from_camera, &mut hits);
        for prim in &scene.primitives {
            let camera_from_shape = camera_from_world * prim.world_from_shape;
            match prim.shape {
                Shape::Box { half } => {
                    self.cast_box(&camera_from_shape, &half, prim.label, prim.material, &mut hits)
                }
                Shape::Capsule { a, b, radius } => {
                    let a = camera_from_shape * Point3::from(a);
                    let b = camera_from_shape * Point3::from(b);
                    self.cast_capsule(&a, &b, radius, prim.label, prim.material, &mut hits);
                }
            }
        }
        let light = camera_from_world.rotation * scene.light_dir;
        self.finish(&hits, &light, noise_key, out);
    }

    /// The room seen from inside: the exit point of each ray from the room's box.
    fn cast_room(&self, scene: &Scene, world_from_camera: &Iso3, hits: &mut [Hit]) {
        let rot = world_from_camera.rotation.to_rotation_matrix();
        let r = rot.matrix().cast::<f32>();
        let o = world_from_camera.translation.vector.cast::<f32>();
        let (lo, hi) = (scene.room.min.cast::<f32>(), scene.room.max.cast::<f32>());
        for (hit, ray) in hits.iter_mut().zip(&self.rays) {
            let d = r * Vector3::new(ray[0], ray[1], 1.0);
            let mut best = f32::INFINITY;
            let mut axis = 0;
            for k in 0..3 {
                if d[k].abs() > 1e-9 {
                    let wall = if d[k] > 0.0 { hi[k] } else { lo[k] };
                    let t = (wall - o[k]) / d[k];
                    if t > 0.0 && t < best {
                        best = t;
                        axis = k;
                    }
                }
            }
            let mut normal_world = Vector3::zeros();
            normal_world[axis] = -d[axis].signum();
            let normal = r.transpose() * normal_world;
            let p = o + d * best;
            hit.t = best;
            hit.normal = [normal.x, normal.y, normal.z];
            hit.point = [p.x, p.y, p.z];
            hit.material = if axis == 1 && d[1] > 0.0 { scene.room.floor } else { scene.room.wall };
        }
    }

    /// The pixel rectangle covering the camera-frame points, or everything if one is near
    /// or behind the camera.
    fn bbox(
        &self,
        corners: impl Iterator<Item = Point3>,
        margin: f64,
    ) -> Option<(usize, usize, usize, usize)> {
        let (w, h) = (f64::from(self.camera.width), f64::from(self.camera.height));
        let (mut u0, mut v0, mut u1, mut v1) =
            (f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY);
        let mut any_in_front = false;
        for c in corners {
            if c.z < 0.05 {
                if c.z > -10.0 {
                    // Straddles the camera: cast over the whole image.
                    return Some((0, 0, w as usize, h as usize));
                }
                continue;
            }
            any_in_front = true;
            let Some([u, v]) = self.camera.project(&c) else { continue };
            u0 = u0.min(u);
            v0 = v0.min(v);
            u1 = u1.max(u);
            v1 = v1.max(v);
        }
        if !any_in_front {
            return None;
        }
        let clamp = |x: f64, hi: f64| (x.max(0.0).min(hi)) as usize;
        let (a, b) = (clamp(u0 - margin, w), clamp(v0 - margin, h));
        let (c, d) = (clamp(u1 + margin + 1.0, w), clamp(v1 + margin + 1.0, h));
        (a < c && b < d).then_some((a, b, c, d))
    }

    fn cast_box(
        &self,
        camera_from_box: &Iso3,
        half: &Vec3,
        label: Label,
        material: Material,
        hits: &mut [Hit],
    ) {
        let corners = (0..8).map(|i| {
            let s = |bit: i32| if i & bit == 0 { -1.0 } else { 1.0 };
            camera_from_box * Point3::new(s(1) * half.x, s(2) * half.y, s(4) * half.z)
        });
        let Some((u0, v0, u1, v1)) = self.bbox(corners, 3.0) else { return };
        let box_from_camera = camera_from_box.inverse();
        let r = box_from_camera.rotation.to_rotation_matrix().matrix().cast::<f32>();
        let o = box_from_camera.translation.vector.cast::<f32>();
        let rc = camera_from_box.rotation.to_rotation_matrix().matrix().cast::<f32>();
        let hb = half.cast::<f32>();
        let w = self.camera.width as usize;
        for v in v0..v1 {
            for u in u0..u1 {
                let i = v * w + u;
                let ray = self.rays[i];
                let d = r * Vector3::new(ray[0], ray[1], 1.0);
                let (mut t_near, mut t_far, mut axis, mut sign) =
                    (0.0f32, hits[i].t, 3usize, 0.0f32);
                let mut missed = false;
                for k in 0..3 {
                    if d[k].abs() < 1e-12 {
                        if o[k].abs() > hb[k] {
                            missed = true;
                            break;
                        }
                        continue;
                    }
                    let inv = 1.0 / d[k];
                    let (mut t0, mut t1) = ((-hb[k] - o[k]) * inv, (hb[k] - o[k]) * inv);
                    let mut s = -1.0;
                    if t0 > t1 {
                        std::mem::swap(&mut t0, &mut t1);
                        s = 1.0;
                    }
                    if t0 > t_near {
                        t_near = t0;
                        axis = k;
                        sign = s;
                    }
                    t_far = t_far.min(t1);
                    if t_near > t_far {
                        missed = true;
                        break;
                    }
                }
                if missed || axis == 3 || t_near >= hits[i].t {
                    continue;
                }
                let mut n_box = Vector3::zeros();
                n_box[axis] = sign;
                let n = rc * n_box;
                let p = o + d * t_near;
                hits[i] = Hit {
                    t: t_near,
                    normal: [n.x, n.y, n.z],
                    point: [p.x, p.y, p.z],
                    label,
                    material,
                };
            }
        }
    }

    fn cast_capsule(
        &self,
        a: &Point3,
        b: &Point3,
        radius: f64,
        label: Label,
        material: Material,
        hits: &mut [Hit],
    ) {
        let rr = Vec3::new(radius, radius, radius);
        let corners = [a.coords - rr, a.coords + rr, b.coords - rr, b.coords + rr];
        let cube = (0..16).map(|i| {
            let (p, q) = (corners[(i >> 3) * 2], corners[(i >> 3) * 2 + 1]);
            Point3::new(
                if i & 1 == 0 { p.x } else { q.x },
                if i & 2 == 0 { p.y } else { q.y },
                if i & 4 == 0 { p.z } else { q.z },
            )
        });
        let Some((u0, v0, u1, v1)) = self.bbox(cube, 2.0) else { return };
        let (pa, pb) = (a.coords.cast::<f32>(), b.coords.cast::<f32>());
        let ba = pb - pa;
        let baba = ba.dot(&ba);
        let r = radius as f32;
        let w = self.camera.width as usize;
        // Ray origin is the camera centre (0, 0, 0); oa = −pa.
        let oa = -pa;
        for v in v0..v1 {
            for u in u0..u1 {
                let i = v * w + u;
                let ray = self.rays[i];
                let d = Vector3::new(ray[0], ray[1], 1.0f32);
                let bard = ba.dot(&d);
                let baoa = ba.dot(&oa);
                let rdoa = d.dot(&oa);
                let oaoa = oa.dot(&oa);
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
                if !(t > 0.0 && t < hits[i].t) {
                    continue;
                }
                let p = d * t;
                let along = ((p - pa).dot(&ba) / baba).clamp(0.0, 1.0);
                let n = (p - (pa + ba * along)) / r;
                hits[i] =
                    Hit { t, normal: [n.x, n.y, n.z], point: [p.x, p.y, p.z], label, material };
            }
        }
    }

    /// Shading, texture, noise, holes and quantisation.
    fn finish(&self, hits: &[Hit], light: &Vec3, noise_key: u64, out: &mut RenderedFrame) {
        let (w, h) = (self.camera.width as usize, self.camera.height as usize);
        let n = w * h;
        out.width = self.camera.width;
        out.height = self.camera.height;
        out.rgb.resize(n * 3, 0);
        out.depth_mm.resize(n, 0);
        out.true_depth_m.resize(n, 0.0);
        out.labels.resize(n, 0);
        let light = light.cast::<f32>();
        let noise = &self.noise;
        let sigma_k = noise.sigma_m(1.0) as f32;
        let (min_z, max_z) = (noise.min_range_m as f32, noise.max_range_m as f32);
        let grazing = noise.grazing_cos as f32;
        let edge = noise.edge_jump_m as f32;
        let edge_p = (noise.edge_hole_probability * 65536.0) as u64;
        let colour_sigma = noise.colour_noise as f32 / 255.0;
        let key = mix(noise_key);
        for i in 0..n {
            let hit = &hits[i];
            let z = hit.t;
            let ray = self.rays[i];
            out.true_depth_m[i] = z;
            out.labels[i] = hit.label as u8;
            let hash = mix(key ^ (i as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15));
            let nrm = Vector3::new(hit.normal[0], hit.normal[1], hit.normal[2]);
            let d = Vector3::new(ray[0], ray[1], 1.0);
            let cos = -nrm.dot(&d) / d.norm();
            let mut depth = 0u16;
            if z.is_finite() && z >= min_z && z <= max_z && cos >= grazing {
                let noisy = z + sigma_k * z * z * self.normals.sample(hash);
                depth = (noisy * 1000.0).round().clamp(0.0, 65535.0) as u16;
            }
            if depth != 0 && (hash >> 16) & 0xffff < edge_p {
                let right = if (i % w) + 1 < w { hits[i + 1].t } else { z };
                let below = if i + w < n { hits[i + w].t } else { z };
                if (right - z).abs() > edge || (below - z).abs() > edge {
                    depth = 0;
                }
            }
            out.depth_mm[i] = depth;

            let m = &hit.material;
            let tex = if m.texture_m > 0.0 {
                let s = 1.0 / m.texture_m;
                let cell = mix(((hit.point[0] * s).floor() as i64 as u64).wrapping_mul(73_856_093)
                    ^ ((hit.point[1] * s).floor() as i64 as u64).wrapping_mul(19_349_663)
                    ^ ((hit.point[2] * s).floor() as i64 as u64).wrapping_mul(83_492_791));
                1.0 + m.contrast * ((cell & 0xffff) as f32 / 32768.0 - 1.0)
            } else {
                1.0
            };
            let shade = 0.35 + 0.65 * (-nrm.dot(&light)).max(0.0);
            for c in 0..3 {
                let grain = colour_sigma * self.normals.sample(hash >> (20 + 12 * c));
                let linear = (m.albedo[c] * tex * shade + grain).clamp(0.0, 1.0);
                out.rgb[i * 3 + c] = self.srgb[(linear * (LUT_SIZE - 1) as f32) as usize];
            }
        }
    }
}
