//! Prints per-call cost of the reconstructor's building blocks (release build):
//! `cargo bench -p geometry --bench reconstruct`. No assertions: figures only.

use geometry::camera::CameraView;
use geometry::head::HeadModel;
use geometry::rng::XorShift64;
use geometry::{
    AxisConfig, EllipseObservation, Observation, StereoViews, reconstruct_axis, triangulate_linear,
};
use nalgebra::{Point2, Point3, Vector3};
use std::hint::black_box;
use std::time::Instant;

fn px(v: &CameraView, x: &Point3<f64>) -> Point2<f64> {
    v.project(x).unwrap_or(Point2::origin())
}

fn time<F: FnMut()>(name: &str, n: u32, mut f: F) {
    let t = Instant::now();
    for _ in 0..n {
        f();
    }
    println!(
        "{name:<44} {:>10.2} us/call",
        t.elapsed().as_secs_f64() * 1e6 / f64::from(n)
    );
}

fn main() {
    let head = HeadModel::ptu_default();
    let q = [0.0, -0.2, 0.0, -0.2];
    let Ok(views) = StereoViews::from_head(&head, &q) else {
        return;
    };
    let mut rng = XorShift64::new(1);
    let c = Point3::new(0.0, 1.2, -0.25);
    let l = Vector3::new(0.1, 0.0, 1.0).normalize();
    let m = Vector3::new(-0.7, -0.7, 0.07).normalize();
    let m = (m - l * l.dot(&m)).normalize();
    let (a, b) = (c + l * 0.08, c - l * 0.08);
    let (ma, mb) = (c + m * 0.035, c - m * 0.035);
    let obs = |v: &CameraView, rng: &mut XorShift64| {
        let mut j =
            |p: Point2<f64>| Point2::new(p.x + 0.3 * rng.normal(), p.y + 0.3 * rng.normal());
        EllipseObservation {
            major: [j(px(v, &a)), j(px(v, &b))],
            minor: Some([j(px(v, &ma)), j(px(v, &mb))]),
        }
    };
    let (ol, or) = (obs(&views.left, &mut rng), obs(&views.right, &mut rng));
    let cfg = AxisConfig::default();
    let tri = [
        Observation {
            projection: views.left.projection(),
            pixel: ol.major[0],
        },
        Observation {
            projection: views.right.projection(),
            pixel: or.major[0],
        },
    ];
    time("head.view x2 (forward kinematics)", 200_000, || {
        black_box(StereoViews::from_head(black_box(&head), black_box(&q)).ok());
    });
    time("triangulate_linear (2 views)", 200_000, || {
        black_box(triangulate_linear(black_box(&tri)).ok());
    });
    let major_only = (
        EllipseObservation { minor: None, ..ol },
        EllipseObservation { minor: None, ..or },
    );
    time("reconstruct_axis, major only", 100_000, || {
        black_box(reconstruct_axis(&views, &major_only.0, &major_only.1, &cfg).ok());
    });
    time("reconstruct_axis, with minor-axis fit", 200, || {
        black_box(reconstruct_axis(&views, &ol, &or, &cfg).ok());
    });
    let Ok(start) = head.fixate(&c, &[0.0; 4]) else {
        return;
    };
    time("head.gaze (one camera, from zero)", 20_000, || {
        black_box(
            head.gaze(
                geometry::CameraId::Left,
                &(c + Vector3::new(0.1, 0.0, 0.0)),
                start.joints.as_slice(),
            )
            .ok(),
        );
    });
}
