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
