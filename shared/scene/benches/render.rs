//! Renderer throughput on the default scene: stereo pairs of 640×480 per second on one core.
//!
//! Run: `cargo bench -p scene --bench render` (release). Prints the figure for the full
//! scene and for reduced variants, plus a plain buffer-fill baseline measured in the same
//! run so the figures can be judged against the machine's state.

use std::hint::black_box;
use std::time::{Duration, Instant};

use geometry::camera::Intrinsics;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use scene::{Renderer, Scene, look_at_angles, look_pose};

const MIN_TIME: Duration = Duration::from_secs(3);

fn intr() -> Intrinsics {
    Intrinsics {
        fx: 600.0,
        fy: 600.0,
        cx: 319.5,
        cy: 239.5,
        width: 640,
        height: 480,
    }
}

/// Renders left/right pairs until MIN_TIME has passed; returns pairs per second.
fn bench_pairs(scene: &Scene, tool: Option<&Isometry3<f64>>, buf: &mut [u8]) -> f64 {
    let k = intr();
    let target = scene
        .target_truth()
        .map_or(Point3::new(0.0, 1.3, -0.3), |t| t.centre);
    let eyes = [Point3::new(-0.1, 0.0, 0.0), Point3::new(0.1, 0.0, 0.0)];
    let mut r = Renderer::new();
    let stride = 3 * k.width as usize;
    let start = Instant::now();
    let mut pairs = 0u64;
    while start.elapsed() < MIN_TIME {
        for (i, eye) in eyes.iter().enumerate() {
            let (pan, tilt) = look_at_angles(eye, &target);
            // A small per-frame wobble: the head moves, so nothing may be cached.
            let wobble = 0.002 * ((pairs % 17) as f64 - 8.0);
            let cam = look_pose(*eye, pan + wobble, tilt - wobble);
            r.render(scene, tool, &cam, &k, 2 * pairs + i as u64, buf, stride)
                .unwrap_or_else(|e| panic!("render failed: {e}"));
            black_box(&buf[..]);
        }
        pairs += 1;
    }
    pairs as f64 / start.elapsed().as_secs_f64()
}

fn fill_baseline(buf: &mut [u8]) -> f64 {
    let start = Instant::now();
    let mut images = 0u64;
    while start.elapsed() < Duration::from_secs(1) {
        for (i, b) in buf.iter_mut().enumerate() {
            *b = (i as u64 ^ images) as u8;
        }
        black_box(&buf[..]);
        images += 1;
    }
    images as f64 / start.elapsed().as_secs_f64()
}

fn main() {
    let text = include_str!("../../../config/scenes/default.toml");
    let scene =
        Scene::from_toml_str(text, "config/scenes/default.toml").unwrap_or_else(|e| panic!("{e}"));
    let tool = Isometry3::from_parts(
        Translation3::new(0.12, 1.24, -0.15),
        UnitQuaternion::rotation_between(&Vector3::z(), &Vector3::new(-1.0, 0.3, -0.6))
            .unwrap_or_else(UnitQuaternion::identity),
    );
    let mut buf = vec![0u8; 640 * 480 * 3];

    let fill = fill_baseline(&mut buf);
    println!("baseline: byte-wise fill of one 640x480 RGB8 image: {fill:.0} images/s");

    let full = bench_pairs(&scene, Some(&tool), &mut buf);
    println!(
        "default scene + hand, noise {} DN: {full:.1} pairs/s ({:.2} ms/image)",
        scene.noise.std_dn,
        1000.0 / (2.0 * full)
    );

    let mut quiet = scene.clone();
    quiet.noise.std_dn = 0.0;
    let q = bench_pairs(&quiet, Some(&tool), &mut buf);
    println!(
        "  without noise: {q:.1} pairs/s ({:.2} ms/image)",
        1000.0 / (2.0 * q)
    );

    let mut bare = quiet.clone();
    bare.objects.retain(|o| o.role == scene::Role::Target);
    bare.planes.clear();
    let b = bench_pairs(&bare, None, &mut buf);
    println!(
        "  target only, no planes, no noise: {b:.1} pairs/s ({:.2} ms/image)",
        1000.0 / (2.0 * b)
    );
}
