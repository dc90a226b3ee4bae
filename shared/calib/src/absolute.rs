//! Absolute orientation: the rigid transform `b_from_a` that best maps points given in
//! frame a onto the same points in frame b (least squares, Kabsch: the SVD of the
//! centred cross-covariance, its reflection removed). For T_wm, the arm's reported
//! marker positions (arm frame) against the triangulated ones (world frame).

use crate::CalibError;
use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// The rigid `b_from_a` and the RMS of its residuals (m). Needs three points that are
/// not on one line.
pub fn rigid_transform(
    a: &[Point3<f64>],
    b: &[Point3<f64>],
) -> Result<(Isometry3<f64>, f64), CalibError> {
    if a.len() != b.len() {
        return Err(CalibError::Degenerate {
            what: "as many points in each frame",
        });
    }
    if a.len() < 3 {
        return Err(CalibError::TooFew {
            what: "matching 3D points",
            need: 3,
            got: a.len(),
        });
    }
    if !a
        .iter()
        .chain(b)
        .all(|p| p.coords.iter().all(|v| v.is_finite()))
    {
        return Err(CalibError::NonFinite { what: "3D point" });
    }
    let n = a.len() as f64;
    let ca = a.iter().fold(Vector3::zeros(), |s, p| s + p.coords) / n;
    let cb = b.iter().fold(Vector3::zeros(), |s, p| s + p.coords) / n;
    let h = a.iter().zip(b).fold(Matrix3::zeros(), |s, (p, q)| {
        s + (p.coords - ca) * (q.coords - cb).transpose()
    });
    let svd = h.svd(true, true);
    let (Some(u), Some(vt)) = (svd.u, svd.v_t) else {
        return Err(CalibError::Degenerate {
            what: "cross-covariance",
        });
    };
    let s = svd.singular_values;
    let mut sorted = [s[0], s[1], s[2]];
    sorted.sort_by(|x, y| y.total_cmp(x));
    if !(sorted[1] > 1e-9 * sorted[0].max(1e-300)) {
        return Err(CalibError::Degenerate {
            what: "the points lie on one line",
        });
    }
    let v = vt.transpose();
    let d = (v * u.transpose()).determinant().signum();
    let r = v * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * u.transpose();
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let t = cb - rot * ca;
    let iso = Isometry3::from_parts(Translation3::from(t), rot);
    let rms = (a
        .iter()
        .zip(b)
        .map(|(p, q)| (iso * p - q).norm_squared())
        .sum::<f64>()
        / n)
        .sqrt();
    Ok((iso, rms))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use geometry::rng::XorShift64;

    #[test]
    fn a_known_transform_is_recovered_and_noise_stays_in_the_residual() {
        let truth = Isometry3::from_parts(
            Translation3::new(0.28, 1.6, -0.35),
            UnitQuaternion::from_euler_angles(0.01, -0.02, 1.2),
        );
        let mut rng = XorShift64::new(5);
        let a: Vec<Point3<f64>> = (0..40)
            .map(|_| {
                Point3::new(
                    rng.range(-0.3, 0.3),
                    rng.range(0.2, 0.6),
                    rng.range(0.0, 0.4),
                )
            })
            .collect();
        let b: Vec<Point3<f64>> = a.iter().map(|p| truth * p).collect();
        let (t, rms) = rigid_transform(&a, &b).unwrap();
        assert!(rms < 1e-12 && t.rotation.angle_to(&truth.rotation) < 1e-12);
        assert!((t.translation.vector - truth.translation.vector).norm() < 1e-12);
        // 1 mm of noise: the transform within a millimetre and a tenth of a degree.
        let noisy: Vec<Point3<f64>> = b
            .iter()
            .map(|p| p + Vector3::new(rng.normal(), rng.normal(), rng.normal()) * 0.001)
            .collect();
        let (t, rms) = rigid_transform(&a, &noisy).unwrap();
        assert!((rms - 0.001 * 3f64.sqrt()).abs() < 0.0006, "{rms}");
        assert!((t.translation.vector - truth.translation.vector).norm() < 0.001);
        assert!(t.rotation.angle_to(&truth.rotation).to_degrees() < 0.1);
    }

    #[test]
    fn collinear_points_do_not_fix_a_rotation() {
        let a: Vec<Point3<f64>> = (0..5).map(|i| Point3::new(i as f64, 0.0, 0.0)).collect();
        assert!(matches!(
            rigid_transform(&a, &a),
            Err(CalibError::Degenerate { what }) if what.contains("line")
        ));
    }
}
