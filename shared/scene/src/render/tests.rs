use super::*;
use crate::model::{Lighting, Noise, Object, Role};
use crate::{look_at_angles, look_pose};
use nalgebra::{Translation3, Unit, UnitQuaternion};

fn intr() -> Intrinsics {
    // Off-centre principal point so a half-pixel convention slip cannot hide.
    Intrinsics {
        fx: 600.0,
        fy: 590.0,
        cx: 320.3,
        cy: 241.7,
        width: 640,
        height: 480,
    }
}

fn flat_scene(objects: Vec<Object>) -> Scene {
    Scene {
        background: [0, 0, 0],
        lighting: Lighting {
            to_light: Vector3::z_axis(),
            diffuse: 0.0,
            ambient: 1.0,
        },
        noise: Noise {
            std_dn: 0.0,
            seed: 0,
        },
        planes: Vec::new(),
        objects,
        hand: None,
    }
}

fn object(shape: Shape, size: [f64; 3], pose: Isometry3<f64>, color: Rgb) -> Object {
    Object {
        name: String::new(),
        role: Role::Clutter,
        primitive: Primitive {
            shape,
            size: Vector3::from(size),
            color,
        },
        world_from_object: pose,
    }
}

fn render(r: &mut Renderer, scene: &Scene, cam: &Isometry3<f64>, k: &Intrinsics) -> Vec<u8> {
    let stride = 3 * k.width as usize + 5;
    let mut buf = vec![0u8; stride * k.height as usize];
    r.render(scene, None, cam, k, 7, &mut buf, stride)
        .expect("renders");
    // Repack without the stride padding.
    let w = 3 * k.width as usize;
    buf.chunks(stride)
        .flat_map(|row| row[..w].to_vec())
        .collect()
}

fn mask(img: &[u8], color: Rgb) -> Vec<(usize, usize)> {
    img.chunks_exact(3)
        .enumerate()
        .filter(|(_, px)| **px == color)
        .map(|(i, _)| (i % 640, i / 640))
        .collect()
}

#[test]
fn sphere_centroids_match_projection_from_several_head_poses() {
    let colors: [Rgb; 5] = [
        [255, 0, 0],
        [0, 255, 0],
        [0, 0, 255],
        [255, 255, 0],
        [0, 255, 255],
    ];
    let centres = [
        Point3::new(-0.05, 1.3, -0.33),
        Point3::new(0.25, 1.2, -0.2),
        Point3::new(-0.3, 1.5, -0.1),
        Point3::new(0.1, 1.0, -0.45),
        Point3::new(-0.15, 1.1, 0.05),
    ];
    let objects = centres
        .iter()
        .zip(colors)
        .map(|(c, col)| {
            object(
                Shape::Ellipsoid,
                [0.03; 3],
                Isometry3::translation(c.x, c.y, c.z),
                col,
            )
        })
        .collect();
    let scene = flat_scene(objects);
    let k = intr();
    let mut r = Renderer::new();
    let mut checked = 0;
    for (pos, pan, tilt) in [
        (Point3::new(-0.1, 0.0, 0.0), 0.0, 0.0),
        (Point3::new(0.1, 0.0, 0.0), -0.05, -0.15),
        (Point3::new(-0.1, 0.0, 0.0), 0.12, -0.25),
        (Point3::new(0.1, 0.02, -0.01), -0.2, 0.08),
        (Point3::new(0.0, -0.1, 0.1), 0.07, -0.3),
    ] {
        let cam = look_pose(pos, pan, tilt);
        let img = render(&mut r, &scene, &cam, &k);
        let cam_from_world = cam.inverse();
        for (c, col) in centres.iter().zip(colors) {
            let Some(expected) = k.project(&(cam_from_world * c)) else {
                continue;
            };
            if expected.x < 20.0 || expected.x > 620.0 || expected.y < 20.0 || expected.y > 460.0 {
                continue;
            }
            let m = mask(&img, col);
            assert!(m.len() > 100, "sphere too small: {}", m.len());
            let n = m.len() as f64;
            let cu = m.iter().map(|p| p.0 as f64).sum::<f64>() / n;
            let cv = m.iter().map(|p| p.1 as f64).sum::<f64>() / n;
            let err = ((cu - expected.x).powi(2) + (cv - expected.y).powi(2)).sqrt();
            // Spec is 0.5 px; 0.2 px also catches a half-pixel convention error.
            assert!(err < 0.2, "centroid ({cu}, {cv}) vs {expected}: {err}");
            checked += 1;
        }
    }
    assert!(checked >= 20, "only {checked} spheres in view");
}

/// The same check through the project's head model (the chain the reconstructor
/// uses): both cameras of the pan/tilt head at several joint settings.
#[test]
fn sphere_centroids_match_head_model_projection_at_several_pan_tilt() {
    use geometry::{CameraId, HeadModel};
    let centres = [
        Point3::new(-0.05, 1.3, -0.33),
        Point3::new(0.2, 1.2, -0.2),
        Point3::new(-0.25, 1.5, -0.1),
    ];
    let colors: [Rgb; 3] = [[255, 0, 0], [0, 255, 0], [0, 0, 255]];
    let objects = centres
        .iter()
        .zip(colors)
        .map(|(c, col)| {
            object(
                Shape::Ellipsoid,
                [0.03; 3],
                Isometry3::translation(c.x, c.y, c.z),
                col,
            )
        })
        .collect();
    let scene = flat_scene(objects);
    let head = HeadModel::ptu_default();
    let mut r = Renderer::new();
    let mut checked = 0;
    for deg in [
        [0.0, -10.0, 0.0, -10.0],
        [5.0, -15.0, -5.0, -14.0],
        [-8.0, -5.0, 3.0, -20.0],
        [10.0, -12.0, 12.0, -12.0],
    ] {
        let joints: Vec<f64> = deg.iter().map(|d: &f64| d.to_radians()).collect();
        for cam in CameraId::BOTH {
            let view = head.view(cam, &joints).expect("valid joints");
            let k = view.intrinsics;
            let img = render(&mut r, &scene, &view.world_from_camera, &k);
            let cam_from_world = view.world_from_camera.inverse();
            for (c, col) in centres.iter().zip(colors) {
                let Some(expected) = k.project(&(cam_from_world * c)) else {
                    continue;
                };
                if expected.x < 20.0
                    || expected.x > 620.0
                    || expected.y < 20.0
                    || expected.y > 460.0
                {
                    continue;
                }
                let m = mask(&img, col);
                let n = m.len() as f64;
                assert!(n > 100.0, "sphere too small: {n}");
                let cu = m.iter().map(|p| p.0 as f64).sum::<f64>() / n;
                let cv = m.iter().map(|p| p.1 as f64).sum::<f64>() / n;
                let err = ((cu - expected.x).powi(2) + (cv - expected.y).powi(2)).sqrt();
                assert!(
                    err < 0.5,
                    "{cam:?} {deg:?}: centroid ({cu}, {cv}) vs {expected}: {err}"
                );
                checked += 1;
            }
        }
    }
    assert!(checked >= 16, "only {checked} spheres in view");
}

#[test]
fn box_seen_head_on_has_expected_extent() {
    // Front face at y = 0.95, x ∈ [−0.08, 0.12], z ∈ [−0.04, 0.06]; it straddles the
    // optical axis so no side face is visible from the origin.
    let b = object(
        Shape::Box,
        [0.2, 0.1, 0.1],
        Isometry3::translation(0.02, 1.0, 0.01),
        [200, 10, 10],
    );
    let scene = flat_scene(vec![b]);
    let k = intr();
    let img = render(
        &mut Renderer::new(),
        &scene,
        &look_pose(Point3::origin(), 0.0, 0.0),
        &k,
    );
    let m = mask(&img, [200, 10, 10]);
    let z = 0.95;
    let (u0, u1) = (k.cx + k.fx * -0.08 / z, k.cx + k.fx * 0.12 / z);
    // Image y = −world z.
    let (v0, v1) = (k.cy + k.fy * -0.06 / z, k.cy + k.fy * 0.04 / z);
    let (eu0, eu1) = (u0.ceil() as usize, u1.floor() as usize);
    let (ev0, ev1) = (v0.ceil() as usize, v1.floor() as usize);
    assert_eq!(m.iter().map(|p| p.0).min(), Some(eu0));
    assert_eq!(m.iter().map(|p| p.0).max(), Some(eu1));
    assert_eq!(m.iter().map(|p| p.1).min(), Some(ev0));
    assert_eq!(m.iter().map(|p| p.1).max(), Some(ev1));
    assert_eq!(
        m.len(),
        (eu1 - eu0 + 1) * (ev1 - ev0 + 1),
        "face fully filled"
    );
}

#[test]
fn lambert_shading_darkens_toward_grazing() {
    let k = intr();
    let cam = look_pose(Point3::origin(), 0.0, 0.0);
    let mut r = Renderer::new();
    let mut last = 256.0;
    for deg in [0.0, 30.0, 60.0, 80.0_f64] {
        // Thin plate facing the head, turned about the vertical by `deg`.
        let pose = Isometry3::from_parts(
            Translation3::new(0.0, 1.0, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, deg.to_radians()),
        );
        let mut scene = flat_scene(vec![object(
            Shape::Box,
            [0.2, 0.02, 0.2],
            pose,
            [200, 200, 200],
        )]);
        // Light from the head: the face normal makes `deg` with it.
        scene.lighting = Lighting {
            to_light: -Vector3::y_axis(),
            diffuse: 0.8,
            ambient: 0.2,
        };
        let img = render(&mut r, &scene, &cam, &k);
        let centre = (k.cy.round() as usize * 640 + k.cx.round() as usize) * 3;
        let got = img[centre] as f64;
        let want = 200.0 * (0.2 + 0.8 * deg.to_radians().cos());
        assert!((got - want).abs() <= 0.5 + 1e-9, "{deg}°: {got} vs {want}");
        assert!(got < last);
        last = got;
    }
}

#[test]
fn plane_shading_follows_lambert_and_occlusion_holds() {
    let k = intr();
    let cam = look_pose(Point3::origin(), 0.0, -0.3);
    let mut scene = flat_scene(vec![object(
        Shape::Ellipsoid,
        [0.1; 3],
        Isometry3::translation(0.0, 1.2, -0.3),
        [10, 200, 10],
    )]);
    let to_light = Unit::new_normalize(Vector3::new(0.3, -0.5, 1.0));
    scene.lighting = Lighting {
        to_light,
        diffuse: 0.6,
        ambient: 0.3,
    };
    scene.planes.push(Plane {
        name: "table".into(),
        point: Point3::new(0.0, 1.2, -0.35),
        normal: Vector3::z_axis(),
        u_axis: Vector3::x_axis(),
        v_axis: Vector3::y_axis(),
        size: None,
        color: [100, 150, 200],
        stripes: None,
        patches: Vec::new(),
    });
    let img = render(&mut Renderer::new(), &scene, &cam, &k);
    let shade = 0.3 + 0.6 * to_light.z;
    let want = [100.0 * shade, 150.0 * shade, 200.0 * shade].map(|x: f64| x.round() as u8);
    // Bottom-left corner: table, no object.
    let px = &img[(470 * 640 + 10) * 3..(470 * 640 + 10) * 3 + 3];
    assert_eq!(px, want);
    // The sphere (above the table) covers the table where it projects.
    let c = k
        .project(&(cam.inverse() * Point3::new(0.0, 1.2, -0.3)))
        .expect("in front");
    let i = (c.y.round() as usize * 640 + c.x.round() as usize) * 3;
    assert!(img[i + 1] > 100 && img[i] < 40, "{:?}", &img[i..i + 3]);
}

/// Straightforward per-pixel ray–plane reference for the span-based background.
fn reference_background(scene: &Scene, cam: &Isometry3<f64>, k: &Intrinsics) -> Vec<u8> {
    let mut img = vec![0u8; 3 * (k.width * k.height) as usize];
    let origin = Point3::from(cam.translation.vector);
    for v in 0..k.height as usize {
        for u in 0..k.width as usize {
            let dc = Vector3::new((u as f64 - k.cx) / k.fx, (v as f64 - k.cy) / k.fy, 1.0);
            let d = cam.rotation * dc;
            let mut best = f64::INFINITY;
            let mut color = unshaded_fix(scene.background);
            for p in &scene.planes {
                let t = p.normal.dot(&(p.point - origin)) / p.normal.dot(&d);
                if !(t > 0.0 && t < best) {
                    continue;
                }
                let x = origin + d * t - p.point;
                let (su, sv) = (x.dot(&p.u_axis), x.dot(&p.v_axis));
                if let Some([a, b]) = p.size
                    && (su.abs() > 0.5 * a || sv.abs() > 0.5 * b)
                {
                    continue;
                }
                best = t;
                let side = if (origin - p.point).dot(&p.normal) >= 0.0 {
                    1.0
                } else {
                    -1.0
                };
                let l = &scene.lighting;
                let shade = l.ambient + l.diffuse * (side * p.normal.dot(&l.to_light)).max(0.0);
                color = shade_fix(p.color_at(su, sv), shade);
            }
            for c in 0..3 {
                img[3 * (v * k.width as usize + u) + c] = ((color[c] as u32 + 128) >> 8) as u8;
            }
        }
    }
    img
}

#[test]
fn span_background_matches_per_pixel_reference() {
    let mut rng = SplitMix64::new(5);
    let k = intr();
    let mut r = Renderer::new();
    let mut total = 0usize;
    let mut wrong = 0usize;
    for trial in 0..12 {
        let mut scene = flat_scene(Vec::new());
        scene.background = [3, 4, 5];
        scene.lighting = Lighting {
            to_light: Unit::new_normalize(Vector3::new(0.3, -0.5, 1.0)),
            diffuse: 0.6,
            ambient: 0.4,
        };
        for j in 0..3 {
            let normal = Unit::new_normalize(Vector3::new(
                rng.next_f64() - 0.5,
                -rng.next_f64(),
                rng.next_f64() - 0.5,
            ));
            let guess = Vector3::new(1.0, 0.3, 0.2);
            let u_axis = Unit::new_normalize(guess - normal.into_inner() * guess.dot(&normal));
            let v_axis = Unit::new_normalize(normal.cross(&u_axis));
            let stripes = (trial % 2 == 0).then(|| crate::model::Stripes {
                along: if j % 2 == 0 {
                    crate::model::StripeAxis::U
                } else {
                    crate::model::StripeAxis::V
                },
                width: 0.03 + 0.2 * rng.next_f64(),
                colors: vec![[200, 10, 10], [10, 200, 10], [10, 10, 200]],
            });
            let patches = (0..3)
                .map(|q| crate::model::Patch {
                    center: [rng.next_f64() - 0.5, rng.next_f64() - 0.5],
                    size: [0.05 + 0.3 * rng.next_f64(), 0.05 + 0.3 * rng.next_f64()],
                    color: [(60 * q + 20) as u8, 250, (90 * j) as u8],
                })
                .collect();
            scene.planes.push(Plane {
                name: String::new(),
                point: Point3::new(
                    rng.next_f64() - 0.5,
                    1.0 + 2.0 * rng.next_f64(),
                    rng.next_f64() - 0.5,
                ),
                normal,
                u_axis,
                v_axis,
                size: (j != 2).then(|| [0.3 + rng.next_f64(), 0.3 + rng.next_f64()]),
                color: [120, 120, (40 * j) as u8],
                stripes,
                patches,
            });
        }
        let cam = look_pose(
            Point3::new(0.1, 0.0, 0.0),
            0.3 * (rng.next_f64() - 0.5),
            0.3 * (rng.next_f64() - 0.5),
        );
        let got = render(&mut r, &scene, &cam, &k);
        let want = reference_background(&scene, &cam, &k);
        total += got.len() / 3;
        wrong += got
            .chunks_exact(3)
            .zip(want.chunks_exact(3))
            .filter(|(a, b)| a != b)
            .count();
        let distinct: std::collections::HashSet<_> = got.chunks_exact(3).collect();
        assert!(
            distinct.len() >= 4,
            "trial {trial}: too plain to test anything"
        );
    }
    // Only exact boundary ties may differ.
    assert!(
        (wrong as f64) < 1e-4 * total as f64,
        "{wrong} of {total} pixels differ"
    );
}

#[test]
fn culling_rectangles_are_conservative() {
    let mut rng = SplitMix64::new(42);
    let mut objects = Vec::new();
    for i in 0..24 {
        let shape = [Shape::Box, Shape::Cylinder, Shape::Ellipsoid][i % 3];
        let size = [
            0.02 + 0.15 * rng.next_f64(),
            0.02 + 0.1 * rng.next_f64(),
            0.02 + 0.2 * rng.next_f64(),
        ];
        let pose = Isometry3::from_parts(
            Translation3::new(
                rng.next_f64() - 0.5,
                0.6 + rng.next_f64(),
                0.6 * rng.next_f64() - 0.4,
            ),
            UnitQuaternion::from_euler_angles(
                6.0 * rng.next_f64(),
                6.0 * rng.next_f64(),
                6.0 * rng.next_f64(),
            ),
        );
        let color = [(40 + 8 * i) as u8, (250 - 9 * i) as u8, (17 * i) as u8];
        objects.push(object(shape, size, pose, color));
    }
    let mut scene = flat_scene(objects);
    scene.lighting = Lighting {
        to_light: Unit::new_normalize(Vector3::new(0.3, -0.5, 1.0)),
        diffuse: 0.7,
        ambient: 0.3,
    };
    let k = intr();
    let cam = look_pose(Point3::new(0.1, 0.0, 0.0), -0.05, -0.2);
    let culled = render(&mut Renderer::new(), &scene, &cam, &k);
    let mut brute = Renderer::new();
    brute.no_cull = true;
    let full = render(&mut brute, &scene, &cam, &k);
    let non_background = full.chunks_exact(3).filter(|p| **p != [0, 0, 0]).count();
    assert!(
        non_background > 5_000,
        "objects must be visible: {non_background}"
    );
    assert!(culled == full, "culling changed the image");
}

#[test]
fn noise_has_the_configured_std_and_follows_the_seed() {
    let k = intr();
    let mut scene = flat_scene(Vec::new());
    scene.noise = Noise {
        std_dn: 3.0,
        seed: 9,
    };
    scene.planes.push(Plane {
        name: "wall".into(),
        point: Point3::new(0.0, 2.0, 0.0),
        normal: -Vector3::y_axis(),
        u_axis: Vector3::x_axis(),
        v_axis: Vector3::z_axis(),
        size: None,
        color: [128, 100, 160],
        stripes: None,
        patches: Vec::new(),
    });
    let cam = look_pose(Point3::origin(), 0.0, 0.0);
    let mut r = Renderer::new();
    let img = render(&mut r, &scene, &cam, &k);
    for (ch, base) in [128.0, 100.0, 160.0].iter().enumerate() {
        let vals: Vec<f64> = img.iter().skip(ch).step_by(3).map(|&x| x as f64).collect();
        let n = vals.len() as f64;
        let mean = vals.iter().sum::<f64>() / n;
        let std = (vals.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
        // Final rounding to integers adds 1/12 DN² of variance.
        let want = (9.0_f64 + 1.0 / 12.0).sqrt();
        assert!((mean - base).abs() < 0.05, "channel {ch}: mean {mean}");
        assert!(
            (std - want).abs() < 0.03,
            "channel {ch}: std {std} vs {want}"
        );
    }
    // Channels are independent.
    let r_ch: Vec<f64> = img.iter().step_by(3).map(|&x| x as f64 - 128.0).collect();
    let g_ch: Vec<f64> = img
        .iter()
        .skip(1)
        .step_by(3)
        .map(|&x| x as f64 - 100.0)
        .collect();
    let corr = r_ch.iter().zip(&g_ch).map(|(a, b)| a * b).sum::<f64>() / (r_ch.len() as f64 * 9.0);
    assert!(corr.abs() < 0.01, "{corr}");
    let again = render(&mut r, &scene, &cam, &k);
    assert!(img == again, "same frame seed, same image");
    let stride = 3 * 640;
    let mut other = vec![0u8; stride * 480];
    r.render(&scene, None, &cam, &k, 8, &mut other, stride)
        .expect("renders");
    assert!(img != other, "another frame seed, other noise");
}

#[test]
fn hand_follows_the_tool_pose() {
    let text = include_str!("../../../../config/scenes/default.toml");
    let scene = Scene::from_toml_str(text, "default.toml").expect("valid");
    let hand = scene.hand.as_ref().expect("hand").primitive.color;
    let k = intr();
    let target = scene.target_truth().expect("target").centre;
    let eye = Point3::new(-0.1, 0.0, 0.0);
    let (pan, tilt) = look_at_angles(&eye, &target);
    let cam = look_pose(eye, pan, tilt);
    let tool = Isometry3::from_parts(
        Translation3::new(0.12, 1.24, -0.15),
        UnitQuaternion::rotation_between(&Vector3::z(), &Vector3::new(-1.0, 0.3, -0.6))
            .expect("ok"),
    );
    let stride = 3 * 640;
    let mut with = vec![0u8; stride * 480];
    let mut without = vec![0u8; stride * 480];
    let mut r = Renderer::new();
    r.render(&scene, Some(&tool), &cam, &k, 1, &mut with, stride)
        .expect("renders");
    r.render(&scene, None, &cam, &k, 1, &mut without, stride)
        .expect("renders");
    // Blue-dominant pixels appear only with the hand; their centroid is near the
    // projection of the hand centre (noise on, shading on: a loose check).
    let blue = |img: &[u8]| -> Vec<(f64, f64)> {
        img.chunks_exact(3)
            .enumerate()
            .filter(|(_, p)| {
                p[2] as i32 > p[0] as i32 + 80 && p[2] as i32 > p[1] as i32 + 40 && p[2] > 90
            })
            .map(|(i, _)| ((i % 640) as f64, (i / 640) as f64))
            .collect()
    };
    let truth = scene.hand_truth(&tool).expect("hand");
    let p = k.project(&(cam.inverse() * truth.centre)).expect("visible");
    // ±45 px covers the 14 cm hand here; the scene's blue wall poster, its only other
    // blue-dominant surface, comes within 60 px of the hand in this view.
    let near = |v: Vec<(f64, f64)>| -> Vec<(f64, f64)> {
        v.into_iter()
            .filter(|q| (q.0 - p.x).abs() < 45.0 && (q.1 - p.y).abs() < 45.0)
            .collect()
    };
    let hand_px = near(blue(&with));
    assert!(hand_px.len() > 300, "{}", hand_px.len());
    assert!(
        near(blue(&without)).is_empty(),
        "blue around the hand without the hand"
    );
    let n = hand_px.len() as f64;
    let cu = hand_px.iter().map(|q| q.0).sum::<f64>() / n;
    let cv = hand_px.iter().map(|q| q.1).sum::<f64>() / n;
    assert!(
        (cu - p.x).abs() < 3.0 && (cv - p.y).abs() < 3.0,
        "({cu}, {cv}) vs {p}"
    );
    assert_eq!(hand, [30, 90, 230]);
}

#[test]
fn rejects_bad_buffers() {
    let scene = flat_scene(Vec::new());
    let k = intr();
    let cam = look_pose(Point3::origin(), 0.0, 0.0);
    let mut r = Renderer::new();
    let mut small = vec![0u8; 100];
    assert!(matches!(
        r.render(&scene, None, &cam, &k, 0, &mut small, 1920),
        Err(RenderError::BufferTooSmall { .. })
    ));
    assert!(matches!(
        r.render(&scene, None, &cam, &k, 0, &mut small, 100),
        Err(RenderError::StrideTooSmall { .. })
    ));
    let bad = Intrinsics { fx: 0.0, ..k };
    let mut buf = vec![0u8; 1920 * 480];
    assert_eq!(
        r.render(&scene, None, &cam, &bad, 0, &mut buf, 1920),
        Err(RenderError::BadIntrinsics)
    );
    // Exactly stride·(h−1) + 3w bytes is enough.
    let mut exact = vec![0u8; 2000 * 479 + 1920];
    assert!(
        r.render(&scene, None, &cam, &k, 0, &mut exact, 2000)
            .is_ok()
    );
}
