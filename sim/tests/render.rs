//! The renderer against analytic truth: depth of a known plane within the noise model,
//! object pixels on the object's surfaces, and byte-for-byte determinism.

use vrgps_geometry::{Iso3, Point3, Vec3};
use vrgps_protocol::PartClass;
use vrgps_sim::objects::TABLE_TOP_M;
use vrgps_sim::render::Exposure;
use vrgps_sim::{
    Articulated, DepthNoise, Label, RenderedFrame, Renderer, Shape, camera_looking_at, d435_colour,
    framed_hard_scene, framed_scene, surroundings,
};

fn view_of(object: &Articulated, offset: Vec3) -> Iso3 {
    let target = object.world_from_object * Point3::new(0.0, -0.12, 0.0);
    camera_looking_at(&(target + offset), &target).expect("a view")
}

#[test]
fn the_table_top_is_where_it_should_be_within_the_noise_model() {
    let renderer = Renderer::new(d435_colour(848, 480));
    let scene = surroundings(5);
    // Looking down at the bare table from 0.5 m, tilted so no surface is at a grazing angle.
    let target = Point3::new(0.0, -TABLE_TOP_M, 0.55);
    let eye = target + Vec3::new(0.0, -0.45, -0.2);
    let world_from_camera = camera_looking_at(&eye, &target).expect("view");
    let mut frame = RenderedFrame::default();
    renderer.render(&scene, &world_from_camera, 1, &mut frame);

    let cam = renderer.camera();
    let mut residuals_mm = Vec::new();
    for v in (0..frame.height).step_by(2) {
        for u in (0..frame.width).step_by(2) {
            let i = (v * frame.width + u) as usize;
            if frame.labels[i] != Label::Table as u8 || frame.depth_mm[i] == 0 {
                continue;
            }
            // Independent of the renderer: intersect the pixel's ray with the plane y = −0.75.
            let ray_cam = cam.deproject([f64::from(u), f64::from(v)], 1.0);
            let dir_world = world_from_camera.rotation * ray_cam.coords;
            let t = (-TABLE_TOP_M - eye.y) / dir_world.y;
            let hit = eye + dir_world * t;
            if hit.x.abs() > 0.68 || (hit.z - 0.55).abs() > 0.43 {
                continue; // near the table's edge, where the top plane ends
            }
            residuals_mm.push(f64::from(frame.depth_mm[i]) - t * 1000.0);
        }
    }
    assert!(residuals_mm.len() > 20_000, "most of the image is table: {}", residuals_mm.len());
    let n = residuals_mm.len() as f64;
    let mean = residuals_mm.iter().sum::<f64>() / n;
    let std = (residuals_mm.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n).sqrt();
    // Depths here span about 0.45–0.6 m; the expected spread is the noise model at those
    // depths plus 1 mm quantisation (variance 1/12 mm²).
    let z_mid = 0.5;
    let sigma_mm = renderer.noise.sigma_m(z_mid) * 1000.0;
    let expected = (sigma_mm * sigma_mm + 1.0 / 12.0).sqrt();
    assert!(mean.abs() < 0.2, "bias {mean:.3} mm");
    assert!(
        std > 0.7 * expected && std < 1.4 * expected,
        "std {std:.3} mm, model {expected:.3} mm"
    );
}

fn on_a_box_surface(p: &Point3, world_from_box: &Iso3, half: &Vec3, tol: f64) -> bool {
    let q = world_from_box.inverse() * p;
    let inside = (0..3).all(|k| q[k].abs() <= half[k] + tol);
    let on_face = (0..3).any(|k| (q[k].abs() - half[k]).abs() <= tol);
    inside && on_face
}

/// Whether `p` (world) lies on the surface of `prim`, within `tol`.
fn on_surface(p: &Point3, prim: &vrgps_sim::Primitive, tol: f64) -> bool {
    match prim.shape {
        Shape::Box { half } => on_a_box_surface(p, &prim.world_from_shape, &half, tol),
        Shape::Capsule { a, b, radius } => {
            let q = prim.world_from_shape.inverse() * p;
            (distance_to_segment(&q, &a, &b) - radius).abs() <= tol
        }
        Shape::Cylinder { half_height, radius } => {
            let q = prim.world_from_shape.inverse() * p;
            let r = (q.x * q.x + q.z * q.z).sqrt();
            let inside = r <= radius + tol && q.y.abs() <= half_height + tol;
            inside && ((r - radius).abs() <= tol || (q.y.abs() - half_height).abs() <= tol)
        }
    }
}

#[test]
fn every_class_renders_its_object_and_only_its_object_is_labelled_so() {
    let renderer = Renderer::new(d435_colour(424, 240));
    let cam = renderer.camera().clone();
    // Each class built of boxes (the kind world) and of the hard world's shapes.
    for (class, shaped) in PartClass::ALL.into_iter().flat_map(|c| [(c, false), (c, true)]) {
        let mut object = Articulated::generate(class, 11);
        if shaped {
            object.reshape();
        }
        let q = 0.5 * (object.range.0 + object.range.1);
        let mut scene = surroundings(11);
        scene.primitives.extend(object.primitives(q));
        // Far enough back that the whole part and its axis are in view.
        let gps = object.gps(q);
        let (eye, target) = object.framing_view(0.17, 0.45);
        let world_from_camera = camera_looking_at(&eye, &target).expect("view");
        let mut frame = RenderedFrame::default();
        renderer.render(&scene, &world_from_camera, 3, &mut frame);

        let object_prims: Vec<_> = object.primitives(q);
        let mut object_pixels = 0;
        let mut part_pixels = 0;
        for (i, label) in frame.labels.iter().enumerate() {
            if *label != Label::ObjectBase as u8 && *label != Label::ObjectPart as u8 {
                continue;
            }
            object_pixels += 1;
            part_pixels += usize::from(*label == Label::ObjectPart as u8);
            let (u, v) = ((i as u32 % frame.width) as f64, (i as u32 / frame.width) as f64);
            let p = world_from_camera * cam.deproject([u, v], f64::from(frame.true_depth_m[i]));
            let on_surface = object_prims.iter().any(|prim| on_surface(&p, prim, 1e-3));
            assert!(
                on_surface,
                "{class:?} (shaped {shaped}): object pixel ({u}, {v}) is not on the object"
            );
        }
        // The stapler's round arm shows less than its box did (1944 pixels at seed 11, 424
        // wide), so the shaped objects are held to 1500.
        let least = if shaped { 1500 } else { 2000 };
        assert!(object_pixels > least, "{class:?}: object visible ({object_pixels} px)");
        assert!(part_pixels > 100, "{class:?}: moving part visible ({part_pixels} px)");

        // The true GPS points project into the image.
        let camera_from_world = world_from_camera.inverse();
        for point in [gps.q1, gps.q2, gps.p] {
            let px = cam.project(&(camera_from_world * point)).expect("in front");
            assert!(
                px[0] >= 0.0 && px[0] < 424.0 && px[1] >= 0.0 && px[1] < 240.0,
                "{class:?}: {px:?}"
            );
        }
    }
}

#[test]
fn the_same_key_gives_the_same_bytes() {
    let renderer = Renderer::new(d435_colour(212, 120));
    let object = Articulated::generate(PartClass::Lid, 2);
    let mut scene = surroundings(2);
    scene.primitives.extend(object.primitives(0.4));
    let pose = view_of(&object, Vec3::new(0.0, -0.3, -0.5));
    let (mut a, mut b, mut c) =
        (RenderedFrame::default(), RenderedFrame::default(), RenderedFrame::default());
    renderer.render(&scene, &pose, 42, &mut a);
    renderer.render(&scene, &pose, 42, &mut b);
    renderer.render(&scene, &pose, 43, &mut c);
    assert_eq!(a, b);
    assert_ne!(a.depth_mm, c.depth_mm, "another frame has other noise");
    assert_eq!(a.labels, c.labels, "but the same truth");
}

#[test]
fn every_instruction_set_gives_the_same_bytes() {
    // `render` runs the widest SIMD copy this CPU has; the baseline copy must agree bit for
    // bit (exactly rounded arithmetic only), or recordings would depend on the machine.
    let renderer = Renderer::new(d435_colour(424, 240));
    for (k, class) in PartClass::ALL.into_iter().enumerate() {
        // The kind world's scene, and the hard world's (rounded plates, arcs, cylinders).
        for hard in [false, true] {
            let framed = if hard { framed_hard_scene } else { framed_scene };
            let (scene, pose) = framed(class, k as u64 + 11, 0.5).expect("a view");
            let (mut wide, mut baseline) = (RenderedFrame::default(), RenderedFrame::default());
            renderer.render(&scene, &pose, 7, &mut wide);
            renderer.render_baseline(&scene, &pose, 7, &mut baseline);
            assert!(wide.labels.contains(&(Label::ObjectPart as u8)), "{class:?} part in view");
            assert_eq!(wide, baseline, "{class:?} (hard {hard})");
        }
    }
}

fn distance_to_segment(p: &Point3, a: &Vec3, b: &Vec3) -> f64 {
    let ab = b - a;
    let s = ((p.coords - a).dot(&ab) / ab.dot(&ab)).clamp(0.0, 1.0);
    (p.coords - (a + ab * s)).norm()
}

#[test]
fn a_grasping_hand_is_labelled_hand_and_kept_out_of_the_object_mask() {
    use vrgps_protocol::Handedness;
    use vrgps_sim::annotator::Annotator;
    let renderer = Renderer::new(d435_colour(424, 240));
    let cam = renderer.camera().clone();
    for class in PartClass::ALL {
        let object = Articulated::generate(class, 21);
        let annotator = Annotator::new(
            object.clone(),
            Handedness::Right,
            Iso3::translation(0.0, -0.06, 0.03),
            1,
            0.005,
            21,
        );
        let state = annotator.state(5.6); // mid-opening, hand on the part
        let mut scene = surroundings(21);
        scene.primitives.extend(object.primitives(state.joint_q));
        let skin = vrgps_sim::Material::plain([0.8, 0.6, 0.5]);
        let hand_prims = state.hands[1].primitives(skin);
        scene.primitives.extend(hand_prims.iter().cloned());
        let mut frame = RenderedFrame::default();
        renderer.render(&scene, &state.world_from_camera, 9, &mut frame);
        let mut hand_pixels = 0;
        for (i, label) in frame.labels.iter().enumerate() {
            let (u, v) = ((i as u32 % frame.width) as f64, (i as u32 / frame.width) as f64);
            let p =
                state.world_from_camera * cam.deproject([u, v], f64::from(frame.true_depth_m[i]));
            let on_hand = hand_prims.iter().any(|prim| match prim.shape {
                Shape::Capsule { a, b, radius } => {
                    (distance_to_segment(&p, &a, &b) - radius).abs() < 1e-3
                }
                Shape::Box { .. } | Shape::Cylinder { .. } => false,
            });
            if *label == Label::RightHand as u8 {
                hand_pixels += 1;
                assert!(on_hand, "{class:?}: hand pixel ({u}, {v}) is not on the hand");
            } else if *label == Label::ObjectBase as u8 || *label == Label::ObjectPart as u8 {
                // Where skin touches the part a point can be on both; an object pixel must
                // at least be on the object.
                let on_object =
                    object.primitives(state.joint_q).iter().any(|prim| on_surface(&p, prim, 1e-3));
                assert!(
                    on_object,
                    "{class:?}: object pixel ({u}, {v}) is not on the object (on the hand: {on_hand})"
                );
            }
        }
        assert!(hand_pixels > 150, "{class:?}: the hand is in view ({hand_pixels} px)");
    }
}

/// A plain wall of one material filling most of the view, rendered with `noise`.
fn wall_frame(depth_return: f32, noise: DepthNoise, exposure: &Exposure) -> RenderedFrame {
    let mut scene = surroundings(5);
    scene.primitives.push(vrgps_sim::Primitive {
        world_from_shape: Iso3::translation(0.0, -1.0, 1.2),
        shape: vrgps_sim::Shape::Box { half: Vec3::new(0.6, 0.4, 0.01) },
        material: vrgps_sim::Material {
            texture_m: 0.01,
            contrast: 0.5,
            depth_return,
            ..vrgps_sim::Material::plain([0.5, 0.4, 0.3])
        },
        label: vrgps_sim::Label::Board,
    });
    // The box's upper edge in view, with the room's far wall behind it.
    let camera = Iso3::translation(0.0, -1.3, 0.0);
    let mut renderer = Renderer::new(d435_colour(424, 240));
    renderer.noise = noise;
    let mut frame = RenderedFrame::default();
    renderer.render_exposed(&scene, &camera, 7, exposure, &mut frame);
    frame
}

fn share_with_depth(frame: &RenderedFrame, label: vrgps_sim::Label) -> f64 {
    let on: Vec<usize> =
        (0..frame.labels.len()).filter(|&i| frame.labels[i] == label as u8).collect();
    on.iter().filter(|&&i| frame.depth_mm[i] > 0).count() as f64 / on.len() as f64
}

#[test]
fn dark_glossy_and_clear_surfaces_lose_depth_in_the_hard_world_only() {
    for depth_return in [0.25f32, 0.55, 1.0] {
        let hard = wall_frame(depth_return, DepthNoise::hard(), &Exposure::default());
        let kind = wall_frame(depth_return, DepthNoise::default(), &Exposure::default());
        let (h, k) = (
            share_with_depth(&hard, vrgps_sim::Label::Board),
            share_with_depth(&kind, vrgps_sim::Label::Board),
        );
        assert!(k > 0.97, "kind world: {k}");
        assert!((h - f64::from(depth_return)).abs() < 0.08, "return {depth_return}: {h}");
    }
}

#[test]
fn flying_pixels_lie_between_the_two_sides_of_an_edge() {
    // The same frame with and without flying pixels: they are the only difference.
    let flying = DepthNoise { flying_probability: 0.35, ..DepthNoise::default() };
    let with = wall_frame(1.0, flying, &Exposure::default());
    let without = wall_frame(1.0, DepthNoise::default(), &Exposure::default());
    let w = with.width as usize;
    let mut moved = 0;
    for i in 0..with.depth_mm.len() {
        if with.depth_mm[i] == without.depth_mm[i] {
            continue;
        }
        moved += 1;
        let z = f64::from(with.true_depth_m[i]);
        let neighbours =
            [i + 1, i + w].map(|j| with.true_depth_m.get(j).map_or(z, |d| f64::from(*d)));
        let measured = f64::from(with.depth_mm[i]) / 1000.0;
        let sigma = 5.0 * DepthNoise::default().sigma_m(z.max(neighbours[0]).max(neighbours[1]));
        assert!(
            neighbours.iter().any(|n| (n - z).abs() > 0.03
                && measured > z.min(*n) - sigma
                && measured < z.max(*n) + sigma),
            "pixel {i}: true {z:.3}, neighbours {neighbours:?}, measured {measured:.3}"
        );
    }
    assert!(moved > 100, "{moved} flying pixels");
}

#[test]
fn exposure_gain_scales_the_colour_and_blur_smooths_it() {
    let plain = wall_frame(1.0, DepthNoise::default(), &Exposure::default());
    let brighter =
        wall_frame(1.0, DepthNoise::default(), &Exposure { gain: 1.3, blur_px: [0.0; 2] });
    let blurred =
        wall_frame(1.0, DepthNoise::default(), &Exposure { gain: 1.0, blur_px: [8.0, 0.0] });
    let mean =
        |f: &RenderedFrame| f.rgb.iter().map(|&c| f64::from(c)).sum::<f64>() / f.rgb.len() as f64;
    assert!(mean(&brighter) > mean(&plain) * 1.08, "{} {}", mean(&brighter), mean(&plain));
    // Horizontal differences shrink under a horizontal blur; depth is untouched.
    let roughness = |f: &RenderedFrame| {
        f.rgb
            .chunks_exact(3)
            .collect::<Vec<_>>()
            .windows(2)
            .map(|p| (i32::from(p[0][1]) - i32::from(p[1][1])).unsigned_abs() as u64)
            .sum::<u64>()
    };
    assert!(
        roughness(&blurred) * 2 < roughness(&plain),
        "{} {}",
        roughness(&blurred),
        roughness(&plain)
    );
    assert_eq!(blurred.depth_mm, plain.depth_mm);
}
