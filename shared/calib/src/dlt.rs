//! A camera's projection matrix from 2D–3D correspondences: Hartley-normalised direct
//! linear transform (the smallest singular vector of the stacked `x × P X = 0` rows,
//! after moving both point sets to their centroids and scaling them to unit spread),
//! and its split `P = K [R | t]` into intrinsics and the camera's pose.

use crate::CalibError;
use nalgebra::{
    DMatrix, Isometry3, Matrix3, Matrix3x4, Matrix4, Point2, Point3, Rotation3, Translation3,
    UnitQuaternion, Vector3,
};

/// At least this many correspondences (11 unknowns, two equations each, and a margin
/// so one bad point does not fit exactly).
pub const MIN_POINTS: usize = 6;

/// Points whose spread in their thinnest direction is below this share of the widest
/// are coplanar: a plane does not determine P.
const COPLANAR_RATIO: f64 = 1e-3;

/// The 3×4 matrix mapping world points (homogeneous) to pixels, scaled so the
/// world points lie in front of the camera (positive depth) and ‖P₃,₁..₃‖ = 1.
pub fn projection_dlt(
    world: &[Point3<f64>],
    pixels: &[Point2<f64>],
) -> Result<Matrix3x4<f64>, CalibError> {
    if world.len() != pixels.len() {
        return Err(CalibError::Degenerate {
            what: "as many pixels as world points",
        });
    }
    if world.len() < MIN_POINTS {
        return Err(CalibError::TooFew {
            what: "2D-3D correspondences",
            need: MIN_POINTS,
            got: world.len(),
        });
    }
    if !world.iter().all(|p| p.coords.iter().all(|v| v.is_finite()))
        || !pixels
            .iter()
            .all(|p| p.coords.iter().all(|v| v.is_finite()))
    {
        return Err(CalibError::NonFinite {
            what: "correspondence",
        });
    }
    let (t3, spread) = normalise_3d(world)?;
    if spread[2] < COPLANAR_RATIO * spread[0] {
        return Err(CalibError::Degenerate {
            what: "the 3D points are coplanar",
        });
    }
    let t2 = normalise_2d(pixels)?;
    let n = world.len();
    let mut a = DMatrix::zeros(2 * n, 12);
    for (i, (w, p)) in world.iter().zip(pixels).enumerate() {
        let x = t3 * w.to_homogeneous();
        let u = t2 * p.to_homogeneous();
        let (u, v) = (u[0] / u[2], u[1] / u[2]);
        for k in 0..4 {
            a[(2 * i, 4 + k)] = -x[k];
            a[(2 * i, 8 + k)] = v * x[k];
            a[(2 * i + 1, k)] = x[k];
            a[(2 * i + 1, 8 + k)] = -u * x[k];
        }
    }
    // The right singular vector of the smallest singular value (of AᵀA, 12 × 12).
    let ata = a.transpose() * &a;
    let eig = ata.symmetric_eigen();
    let (k, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))
        .ok_or(CalibError::Degenerate {
            what: "no solution",
        })?;
    let h = eig.eigenvectors.column(k);
    let pn = Matrix3x4::from_fn(|r, c| h[4 * r + c]);
    let t2_inv = t2.try_inverse().ok_or(CalibError::Degenerate {
        what: "pixel normalisation",
    })?;
    let mut p = t2_inv * pn * t3;
    let scale = Vector3::new(p[(2, 0)], p[(2, 1)], p[(2, 2)]).norm();
    if !(scale > 0.0) {
        return Err(CalibError::Degenerate {
            what: "projection matrix",
        });
    }
    p /= scale;
    // Positive depth for the points (P and −P project alike).
    let depth: f64 = world
        .iter()
        .map(|w| (p * w.to_homogeneous())[2].signum())
        .sum();
    if depth < 0.0 {
        p = -p;
    }
    Ok(p)
}

/// `P = K [R | t]`: K upper triangular with a positive diagonal and K₃₃ = 1, and the
/// camera's pose `camera_from_world`. `Degenerate` if P's left 3×3 is singular or the
/// split needs a reflection.
pub fn decompose(p: &Matrix3x4<f64>) -> Result<(Matrix3<f64>, Isometry3<f64>), CalibError> {
    let m = p.fixed_view::<3, 3>(0, 0).into_owned();
    let row = |i: usize| Vector3::new(m[(i, 0)], m[(i, 1)], m[(i, 2)]);
    let bad = CalibError::Degenerate {
        what: "projection matrix cannot be split into K [R | t]",
    };
    // Rows of M = K R from the last up (RQ by Gram–Schmidt): m₃ = k₃₃ r₃, ….
    let k33 = row(2).norm();
    if !(k33 > 0.0) {
        return Err(bad);
    }
    let r3 = row(2) / k33;
    let k23 = row(1).dot(&r3);
    let v2 = row(1) - r3 * k23;
    let k22 = v2.norm();
    if !(k22 > 0.0) {
        return Err(bad);
    }
    let r2 = v2 / k22;
    let (k13, k12) = (row(0).dot(&r3), row(0).dot(&r2));
    let v1 = row(0) - r2 * k12 - r3 * k13;
    let k11 = v1.norm();
    if !(k11 > 0.0) {
        return Err(bad);
    }
    let r1 = v1 / k11;
    let r = Matrix3::from_rows(&[r1.transpose(), r2.transpose(), r3.transpose()]);
    if r.determinant() < 0.0 {
        return Err(bad);
    }
    let k = Matrix3::new(k11, k12, k13, 0.0, k22, k23, 0.0, 0.0, k33) / k33;
    let p4 = Vector3::new(p[(0, 3)], p[(1, 3)], p[(2, 3)]) / k33;
    let t = k.try_inverse().ok_or(bad)? * p4;
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    Ok((k, Isometry3::from_parts(Translation3::from(t), rot)))
}

/// The similarity moving the points' centroid to the origin with a mean distance √3,
/// and the points' spread (singular values of the centred set, widest first).
fn normalise_3d(p: &[Point3<f64>]) -> Result<(Matrix4<f64>, [f64; 3]), CalibError> {
    let n = p.len() as f64;
    let c = p.iter().fold(Vector3::zeros(), |a, q| a + q.coords) / n;
    let mean = p.iter().map(|q| (q.coords - c).norm()).sum::<f64>() / n;
    if !(mean > 0.0) {
        return Err(CalibError::Degenerate {
            what: "the 3D points are all one point",
        });
    }
    let cov = p.iter().fold(Matrix3::zeros(), |a, q| {
        a + (q.coords - c) * (q.coords - c).transpose()
    });
    let mut s: Vec<f64> = cov
        .symmetric_eigenvalues()
        .iter()
        .map(|v| v.max(0.0).sqrt())
        .collect();
    s.sort_by(|a, b| b.total_cmp(a));
    let k = 3f64.sqrt() / mean;
    let mut t = Matrix4::identity() * k;
    t[(3, 3)] = 1.0;
    for i in 0..3 {
        t[(i, 3)] = -k * c[i];
    }
    Ok((t, [s[0], s[1], s[2]]))
}

/// The similarity moving the pixels' centroid to the origin with a mean distance √2.
fn normalise_2d(p: &[Point2<f64>]) -> Result<Matrix3<f64>, CalibError> {
    let n = p.len() as f64;
    let c = p
        .iter()
        .fold(nalgebra::Vector2::zeros(), |a, q| a + q.coords)
        / n;
    let mean = p.iter().map(|q| (q.coords - c).norm()).sum::<f64>() / n;
    if !(mean > 0.0) {
        return Err(CalibError::Degenerate {
            what: "the pixels are all one point",
        });
    }
    let k = 2f64.sqrt() / mean;
    Ok(Matrix3::new(
        k,
        0.0,
        -k * c.x,
        0.0,
        k,
        -k * c.y,
        0.0,
        0.0,
        1.0,
    ))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use geometry::rng::XorShift64;

    fn camera() -> (Matrix3<f64>, Isometry3<f64>) {
        let k = Matrix3::new(600.0, 0.0, 321.5, 0.0, 606.0, 238.0, 0.0, 0.0, 1.0);
        let rot = UnitQuaternion::from_euler_angles(-1.75, 0.05, 0.2);
        let pose = Isometry3::from_parts(Translation3::new(0.05, -0.3, 1.2), rot);
        (k, pose)
    }

    /// Points in a box in front of the camera and their pixels, with `noise` px.
    fn data(n: usize, noise: f64, seed: u64) -> (Vec<Point3<f64>>, Vec<Point2<f64>>) {
        let (k, cam_from_world) = camera();
        let mut rng = XorShift64::new(seed);
        let world_from_cam = cam_from_world.inverse();
        let mut w = Vec::new();
        let mut px = Vec::new();
        while w.len() < n {
            let pc = Point3::new(
                rng.range(-0.3, 0.3),
                rng.range(-0.2, 0.2),
                rng.range(0.8, 1.4),
            );
            let q = k * pc.coords;
            w.push(world_from_cam * pc);
            px.push(Point2::new(
                q.x / q.z + noise * rng.normal(),
                q.y / q.z + noise * rng.normal(),
            ));
        }
        (w, px)
    }

    fn reproject(p: &Matrix3x4<f64>, w: &Point3<f64>) -> Point2<f64> {
        let q = p * w.to_homogeneous();
        Point2::new(q.x / q.z, q.y / q.z)
    }

    #[test]
    fn noise_free_correspondences_give_back_the_camera() {
        let (w, px) = data(20, 0.0, 1);
        let p = projection_dlt(&w, &px).unwrap();
        let (k, pose) = decompose(&p).unwrap();
        let (k0, pose0) = camera();
        assert!((k - k0).amax() < 1e-6, "{k}");
        assert!((pose.translation.vector - pose0.translation.vector).norm() < 1e-9);
        assert!(pose.rotation.angle_to(&pose0.rotation) < 1e-9);
    }

    /// Held-out reprojection (against noise-free pixels) at 0.5 px of noise: measured
    /// 0.32 / 0.27 / 0.21 px with 20 / 50 / 200 points; bounds with margin.
    #[test]
    fn with_half_a_pixel_of_noise_held_out_points_reproject_within_a_pixel() {
        for (n, bound) in [(20, 0.6), (50, 0.45), (200, 0.3)] {
            let (w, px) = data(n, 0.5, 7);
            let p = projection_dlt(&w, &px).unwrap();
            let (hw, hpx) = data(100, 0.0, 99);
            let rms = (hw
                .iter()
                .zip(&hpx)
                .map(|(w, x)| (reproject(&p, w) - x).norm_squared())
                .sum::<f64>()
                / hw.len() as f64)
                .sqrt();
            eprintln!("{n} points: held-out rms {rms:.3} px");
            assert!(rms < bound, "{n} points: held-out rms {rms} px");
        }
    }

    #[test]
    fn coplanar_or_too_few_points_are_refused_naming_why() {
        let (w, px) = data(20, 0.0, 2);
        let flat: Vec<Point3<f64>> = w.iter().map(|p| Point3::new(p.x, p.y, 0.3)).collect();
        assert!(matches!(
            projection_dlt(&flat, &px),
            Err(CalibError::Degenerate { what }) if what.contains("coplanar")
        ));
        assert!(matches!(
            projection_dlt(&w[..5], &px[..5]),
            Err(CalibError::TooFew {
                need: 6,
                got: 5,
                ..
            })
        ));
    }
}
