//! How well a calibration predicts sightings it was not solved from: each held-out
//! marker reprojected through the calibrated chain (px), and triangulated from both
//! cameras against where the arm put it through the solved T_wm (m).

use crate::ptu::{CameraCalibration, HeadCalibration, Sighting};
use geometry::camera::Intrinsics;
use geometry::head::Radial;
use nalgebra::{Point2, Point3, Vector3};

/// Held-out sightings: every `every`-th of those given (by their order), the rest to
/// solve from.
pub fn split(s: &[Sighting], every: usize) -> (Vec<Sighting>, Vec<Sighting>) {
    let every = every.max(2);
    let (mut solve, mut held) = (Vec::new(), Vec::new());
    for (i, x) in s.iter().enumerate() {
        if i % every == every - 1 {
            held.push(*x);
        } else {
            solve.push(*x);
        }
    }
    (solve, held)
}

/// The errors on held-out sightings.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct HeldOut {
    /// Pixels reprojected (one per camera that saw a sighting).
    pub pixels: usize,
    pub rms_px: f64,
    pub max_px: f64,
    /// Sightings seen by both cameras, triangulated.
    pub points: usize,
    pub rms_3d_m: f64,
    pub max_3d_m: f64,
}

/// The camera's pixel of a world point at the head's encoder angles.
fn project(c: &CameraCalibration, pan: f64, tilt: f64, p: &Point3<f64>) -> Option<Point2<f64>> {
    c.lens
        .project(&(c.world_from_camera(pan, tilt).inverse() * p))
}

/// The world ray (origin, unit direction) of a pixel.
fn ray(
    c: &CameraCalibration,
    pan: f64,
    tilt: f64,
    px: &Point2<f64>,
) -> (Point3<f64>, Vector3<f64>) {
    let l = c.lens;
    let k = Intrinsics {
        fx: l.fx,
        fy: l.fy,
        cx: l.cx,
        cy: l.cy,
        width: 0,
        height: 0,
    };
    let u = Radial { k1: l.k1, k2: l.k2 }.undistort(&k, *px);
    let d = Vector3::new((u.x - l.cx) / l.fx, (u.y - l.cy) / l.fy, 1.0);
    let pose = c.world_from_camera(pan, tilt);
    (
        Point3::from(pose.translation.vector),
        (pose.rotation * d).normalize(),
    )
}

/// The midpoint of the shortest segment between two rays; `None` when parallel.
fn midpoint(a: (Point3<f64>, Vector3<f64>), b: (Point3<f64>, Vector3<f64>)) -> Option<Point3<f64>> {
    let w = a.0 - b.0;
    let (ab, aw, bw) = (a.1.dot(&b.1), a.1.dot(&w), b.1.dot(&w));
    let den = 1.0 - ab * ab;
    if den < 1e-12 {
        return None;
    }
    let s = (ab * bw - aw) / den;
    let t = (bw - ab * aw) / den;
    Some(Point3::from(
        0.5 * ((a.0 + a.1 * s).coords + (b.0 + b.1 * t).coords),
    ))
}

/// T_wm as the interactive-grasp paper takes it (eq. 1–2): the markers both cameras
/// saw, triangulated through the calibrated head, against where the arm put them, by
/// absolute orientation; and the RMS of its fit (m). The solve's T_wm comes out of the
/// reprojection fit over every sighting; this one, from the same data by the paper's
/// route, says how far the two agree.
pub fn absolute_world_from_arm(
    cal: &HeadCalibration,
    sightings: &[Sighting],
) -> Option<(nalgebra::Isometry3<f64>, f64)> {
    let (mut arm, mut world) = (Vec::new(), Vec::new());
    for s in sightings {
        let rays: Vec<_> = cal
            .cameras
            .iter()
            .enumerate()
            .filter_map(|(c, cam)| {
                let px = s.pixels[c]?;
                Some(ray(cam, s.joints[2 * c], s.joints[2 * c + 1], &px))
            })
            .collect();
        if let [a, b] = rays[..]
            && let Some(p) = midpoint(a, b)
        {
            arm.push(s.marker);
            world.push(p);
        }
    }
    crate::absolute::rigid_transform(&arm, &world).ok()
}

/// `cal`'s errors on `held` (sightings it was not solved from).
pub fn held_out(cal: &HeadCalibration, held: &[Sighting]) -> HeldOut {
    let (mut sq, mut max, mut n) = (0.0, 0.0f64, 0usize);
    let (mut sq3, mut max3, mut n3) = (0.0, 0.0f64, 0usize);
    for s in held {
        let world = cal.world_from_arm * s.marker;
        let mut rays = [None, None];
        for (c, cam) in cal.cameras.iter().enumerate() {
            let (pan, tilt) = (s.joints[2 * c], s.joints[2 * c + 1]);
            let Some(px) = s.pixels[c] else { continue };
            if let Some(q) = project(cam, pan, tilt, &world) {
                let e = (q - px).norm();
                (sq, max, n) = (sq + e * e, max.max(e), n + 1);
            }
            rays[c] = Some(ray(cam, pan, tilt, &px));
        }
        if let [Some(a), Some(b)] = rays
            && let Some(p) = midpoint(a, b)
        {
            let e = (p - world).norm();
            (sq3, max3, n3) = (sq3 + e * e, max3.max(e), n3 + 1);
        }
    }
    let rms = |sq: f64, n: usize| if n == 0 { 0.0 } else { (sq / n as f64).sqrt() };
    HeldOut {
        pixels: n,
        rms_px: rms(sq, n),
        max_px: max,
        points: n3,
        rms_3d_m: rms(sq3, n3),
        max_3d_m: max3,
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use nalgebra::Vector2;

    #[test]
    fn every_fifth_is_held_out() {
        let s = Sighting {
            joints: [0.0; 4],
            marker: Point3::origin(),
            pixels: [None, None],
        };
        let (solve, held) = split(&[s; 12], 5);
        assert_eq!((solve.len(), held.len()), (10, 2));
    }

    /// A level head at ±0.16 m, the arm's base at (0.28, 1.6, −0.35) turned 90°, and
    /// noise-free sightings of markers in front of it.
    fn head_and_sightings() -> (HeadCalibration, Vec<Sighting>) {
        use crate::ptu::{CameraFit, Lens};
        use nalgebra::{Isometry3, Translation3, UnitQuaternion};
        let cam = |x: f64| CameraCalibration {
            lens: Lens {
                fx: 600.0,
                fy: 600.0,
                cx: 319.5,
                cy: 239.5,
                k1: -0.1,
                k2: 0.02,
            },
            world_from_ptu: Isometry3::translation(x, 0.0, 0.0),
            pan_offset: 0.0,
            tilt_offset: 0.0,
            gaze_from_camera: Isometry3::from_parts(
                Translation3::new(0.0, 0.04, 0.03),
                UnitQuaternion::from_axis_angle(&Vector3::x_axis(), -std::f64::consts::FRAC_PI_2),
            ),
        };
        let fit = CameraFit {
            rms_px: 0.0,
            max_px: 0.0,
            sightings: 0,
            rejected: 0,
            head_poses: 0,
            std: [0.0; crate::ptu::PARAMS],
            iterations: 0,
            converged: true,
        };
        let cal = HeadCalibration {
            cameras: [cam(-0.16), cam(0.16)],
            fits: [fit.clone(), fit],
            world_from_arm: Isometry3::from_parts(
                Translation3::new(0.28, 1.6, -0.35),
                UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2),
            ),
        };
        let joints = [0.05, -0.1, -0.05, -0.1];
        let mut s = Vec::new();
        for i in 0..30 {
            let w = Point3::new(
                -0.2 + 0.08 * f64::from(i % 5),
                1.1 + 0.05 * f64::from(i % 3),
                -0.25 + 0.06 * f64::from(i / 5),
            );
            let pixels = [0, 1].map(|c| {
                let cam = &cal.cameras[c];
                project(cam, joints[2 * c], joints[2 * c + 1], &w)
            });
            s.push(Sighting {
                joints,
                marker: cal.world_from_arm.inverse() * w,
                pixels,
            });
        }
        (cal, s)
    }

    #[test]
    fn the_true_head_predicts_its_sightings_and_the_papers_t_wm_is_its_own() {
        let (cal, s) = head_and_sightings();
        let h = held_out(&cal, &s);
        assert_eq!((h.pixels, h.points), (60, 30));
        assert!(h.rms_px < 1e-9 && h.rms_3d_m < 1e-9, "{h:?}");
        let (wm, rms) = absolute_world_from_arm(&cal, &s).unwrap();
        assert!(rms < 1e-9);
        assert!((wm.translation.vector - cal.world_from_arm.translation.vector).norm() < 1e-9);
        assert!(wm.rotation.angle_to(&cal.world_from_arm.rotation) < 1e-9);
        // A camera's pixels a pixel off: the errors say so.
        let off: Vec<Sighting> = s
            .iter()
            .map(|x| Sighting {
                pixels: [x.pixels[0].map(|p| p + Vector2::new(1.0, 0.0)), x.pixels[1]],
                ..*x
            })
            .collect();
        let h = held_out(&cal, &off);
        assert!((h.rms_px - (0.5f64).sqrt()).abs() < 1e-6, "{h:?}");
        assert!(h.rms_3d_m > 1e-3, "{h:?}");
    }

    #[test]
    fn two_rays_meet_at_their_common_point() {
        let p = Point3::new(0.1, 1.2, -0.1);
        let (oa, ob) = (Point3::new(-0.16, 0.0, 0.0), Point3::new(0.16, 0.0, 0.0));
        let a = (oa, (p - oa).normalize());
        let b = (ob, (p - ob).normalize());
        assert!((midpoint(a, b).unwrap() - p).norm() < 1e-12);
        assert_eq!(midpoint(a, a), None);
    }
}
