//! Linear least-squares triangulation, the interactive-grasp paper's eq. 3–5.
//!
//! For each view with A = K [I|0] T_cw (rows a1, a2, a3) and pixel (u, v), the projection
//! equations u (a3·X̃) = a1·X̃, v (a3·X̃) = a2·X̃ give two rows of B x = q:
//! `(u a3 − a1)[0..3] · x = a1[3] − u a3[3]` (and likewise for v with a2). The solution
//! x = (BᵀB)⁻¹ Bᵀ q is computed by Cholesky of the 3x3 normal matrix, after checking its
//! condition number. Noise-free, this equals the homogeneous DLT (`triangulate_dlt`).

use crate::GeometryError;
use nalgebra::{Matrix3, Matrix3x4, Matrix4, Point2, Point3, RowVector4, Vector3};

/// Above this condition number of BᵀB (≈ cond(B)²) the depth along the rays is not
/// determined to better than ~1e-5 relative precision in pixel units: rays are parallel.
pub const MAX_CONDITION: f64 = 1e12;

/// One view of a point: the 3x4 projection matrix and the measured pixel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    pub projection: Matrix3x4<f64>,
    pub pixel: Point2<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Triangulation {
    pub point: Point3<f64>,
    /// RMS over views of the reprojection distance (px).
    pub residual_px: f64,
    pub max_residual_px: f64,
    /// Condition number of the normal matrix BᵀB.
    pub condition: f64,
    /// Smallest a3·X̃ over the views: the depth in metres for A = K [I|0] T_cw; ≤ 0 means
    /// the point lies behind some camera.
    pub min_depth: f64,
}

fn rows(o: &Observation) -> [(Vector3<f64>, f64); 2] {
    let a = &o.projection;
    let (u, v) = (o.pixel.x, o.pixel.y);
    let r = |i: usize, c: f64| {
        let lhs = Vector3::new(
            c * a[(2, 0)] - a[(i, 0)],
            c * a[(2, 1)] - a[(i, 1)],
            c * a[(2, 2)] - a[(i, 2)],
        );
        (lhs, a[(i, 3)] - c * a[(2, 3)])
    };
    [r(0, u), r(1, v)]
}

/// Pixel where `point` projects under `projection`; `None` on or behind the camera plane.
pub fn project(projection: &Matrix3x4<f64>, point: &Point3<f64>) -> Option<Point2<f64>> {
    let h = projection * point.to_homogeneous();
    (h.z > 0.0).then(|| Point2::new(h.x / h.z, h.y / h.z))
}

/// Reprojection distance (px) of `point` in one view; infinite behind the camera.
pub fn reprojection_error(obs: &Observation, point: &Point3<f64>) -> f64 {
    project(&obs.projection, point).map_or(f64::INFINITY, |p| (p - obs.pixel).norm())
}

fn check_inputs(obs: &[Observation]) -> Result<(), GeometryError> {
    if obs.len() < 2 {
        return Err(GeometryError::TooFewViews { got: obs.len() });
    }
    let finite = obs.iter().all(|o| {
        o.projection.iter().all(|x| x.is_finite()) && o.pixel.x.is_finite() && o.pixel.y.is_finite()
    });
    if !finite {
        return Err(GeometryError::NonFinite {
            what: "triangulation input",
        });
    }
    Ok(())
}

/// Eq. 5: x = (BᵀB)⁻¹ Bᵀ q over all views (≥ 2).
pub fn triangulate_linear(obs: &[Observation]) -> Result<Triangulation, GeometryError> {
    check_inputs(obs)?;
    let mut n = Matrix3::<f64>::zeros();
    let mut rhs = Vector3::<f64>::zeros();
    for o in obs {
        for (b, q) in rows(o) {
            n += b * b.transpose();
            rhs += b * q;
        }
    }
    let eig = n.symmetric_eigenvalues();
    let (lo, hi) = (eig.min(), eig.max());
    let condition = if lo > 0.0 { hi / lo } else { f64::INFINITY };
    if condition.is_nan() || condition > MAX_CONDITION {
        return Err(GeometryError::IllConditioned { condition });
    }
    let chol = n
        .cholesky()
        .ok_or(GeometryError::IllConditioned { condition })?;
    let point = Point3::from(chol.solve(&rhs));
    Ok(summarise(obs, point, condition))
}

fn summarise(obs: &[Observation], point: Point3<f64>, condition: f64) -> Triangulation {
    let mut sum2 = 0.0;
    let mut max = 0.0f64;
    let mut min_depth = f64::INFINITY;
    for o in obs {
        let e = reprojection_error(o, &point);
        sum2 += e * e;
        max = max.max(e);
        let depth = (o.projection.row(2) * point.to_homogeneous())[0];
        min_depth = min_depth.min(depth);
    }
    Triangulation {
        point,
        residual_px: (sum2 / obs.len() as f64).sqrt(),
        max_residual_px: max,
        condition,
        min_depth,
    }
}

/// Homogeneous DLT (as `cv2.triangulatePoints`): the unit X̃ minimising ‖M X̃‖ with rows
/// u a3 − a1, v a3 − a2; solved as the smallest eigenvector of MᵀM. For comparison.
pub fn triangulate_dlt(obs: &[Observation]) -> Result<Point3<f64>, GeometryError> {
    check_inputs(obs)?;
    let mut m = Matrix4::<f64>::zeros();
    for o in obs {
        let a = &o.projection;
        for (i, c) in [(0, o.pixel.x), (1, o.pixel.y)] {
            let row: RowVector4<f64> = a.row(2) * c - a.row(i);
            m += row.transpose() * row;
        }
    }
    let eig = m.symmetric_eigen();
    let (imin, _) = eig.eigenvalues.argmin();
    let x = eig.eigenvectors.column(imin);
    if x[3].abs() < 1e-12 * x.norm() {
        return Err(GeometryError::IllConditioned {
            condition: f64::INFINITY,
        });
    }
    Ok(Point3::new(x[0] / x[3], x[1] / x[3], x[2] / x[3]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Intrinsics;
    use crate::head::{CameraId, HeadModel, PtuHeadSpec};
    use crate::rng::XorShift64;

    fn views(head: &HeadModel, q: &[f64]) -> [Matrix3x4<f64>; 2] {
        let (Ok(l), Ok(r)) = (
            head.projection(CameraId::Left, q),
            head.projection(CameraId::Right, q),
        ) else {
            panic!("valid joints")
        };
        [l, r]
    }

    fn observe(a: &[Matrix3x4<f64>; 2], x: &Point3<f64>) -> [Observation; 2] {
        a.map(|projection| {
            let Some(pixel) = project(&projection, x) else {
                panic!("in front")
            };
            Observation { projection, pixel }
        })
    }

    #[test]
    fn noise_free_points_are_recovered_exactly() {
        let head = HeadModel::ptu_default();
        let mut rng = XorShift64::new(11);
        for _ in 0..200 {
            let x = Point3::new(
                rng.range(-0.4, 0.4),
                rng.range(0.6, 2.0),
                rng.range(-0.5, 0.2),
            );
            let q = [
                rng.range(-0.2, 0.2),
                rng.range(-0.4, 0.1),
                rng.range(-0.2, 0.2),
                rng.range(-0.4, 0.1),
            ];
            let a = views(&head, &q);
            let obs = observe(&a, &x);
            let Ok(t) = triangulate_linear(&obs) else {
                panic!("well posed")
            };
            assert!((t.point - x).norm() < 1e-9, "{} vs {x}", t.point);
            assert!(t.residual_px < 1e-6 && t.min_depth > 0.0);
            let Ok(d) = triangulate_dlt(&obs) else {
                panic!()
            };
            assert!((d - x).norm() < 1e-9, "dlt {d} vs {x}");
        }
    }

    #[test]
    fn three_views_and_input_errors() {
        let head = HeadModel::ptu_default();
        let x = Point3::new(0.1, 1.3, -0.2);
        let a = views(&head, &[0.0; 4]);
        let b = views(&head, &[0.1, -0.1, -0.1, -0.2]);
        let mut obs = observe(&a, &x).to_vec();
        obs.push(observe(&b, &x)[0]);
        let Ok(t) = triangulate_linear(&obs) else {
            panic!()
        };
        assert!((t.point - x).norm() < 1e-9);
        assert!(matches!(
            triangulate_linear(&obs[..1]),
            Err(GeometryError::TooFewViews { got: 1 })
        ));
        let mut bad = obs.clone();
        bad[0].pixel.x = f64::NAN;
        assert!(triangulate_linear(&bad).is_err());
    }

    #[test]
    fn parallel_rays_are_ill_conditioned() {
        // Same camera twice: both rays coincide, depth is undetermined.
        let head = HeadModel::ptu_default();
        let a = views(&head, &[0.0; 4]);
        let x = Point3::new(0.0, 1.0, 0.0);
        let o = observe(&a, &x)[0];
        assert!(matches!(
            triangulate_linear(&[o, o]),
            Err(GeometryError::IllConditioned { .. })
        ));
        // A point very far away is nearly as bad but still solvable: its condition is huge.
        let far = Point3::new(0.0, 5.0e3, 0.0);
        let Ok(t) = triangulate_linear(&observe(&a, &far)) else {
            panic!()
        };
        assert!(t.condition > 1e6, "{}", t.condition);
        let Ok(near) = triangulate_linear(&observe(&a, &x)) else {
            panic!()
        };
        assert!(near.condition < 1e3, "{}", near.condition);
    }

    #[test]
    fn behind_camera_is_reported_by_depth() {
        let head = HeadModel::ptu_default();
        let a = views(&head, &[0.0; 4]);
        // Pixels of a point behind both cameras (the projection is still defined).
        let x = Point3::new(0.05, -1.0, 0.1);
        let obs = a.map(|projection| {
            let h = projection * x.to_homogeneous();
            Observation {
                projection,
                pixel: Point2::new(h.x / h.z, h.y / h.z),
            }
        });
        let Ok(t) = triangulate_linear(&obs) else {
            panic!()
        };
        assert!(t.min_depth < 0.0);
        assert!(t.residual_px.is_infinite());
    }

    fn percentile(sorted: &[f64], p: f64) -> f64 {
        let i = ((sorted.len() - 1) as f64 * p).round() as usize;
        sorted[i]
    }

    /// The paper's geometry: f = 600 px, 0.32 m baseline, ~1.5 m depth, 0.5 px noise.
    /// Prints mean / p95 errors of both solvers (`cargo test -p geometry accuracy -- --nocapture`).
    #[test]
    fn accuracy_at_paper_geometry() {
        let head = HeadModel::ptu(&PtuHeadSpec {
            intrinsics: Intrinsics::DEFAULT_VGA,
            ..PtuHeadSpec::default()
        });
        let mut rng = XorShift64::new(2024);
        for sigma in [0.5, 1.0] {
            let (mut lin, mut dlt, mut diff, mut depth_err) = (vec![], vec![], vec![], vec![]);
            for _ in 0..4000 {
                let x = Point3::new(
                    rng.range(-0.2, 0.2),
                    rng.range(1.3, 1.7),
                    rng.range(-0.4, 0.0),
                );
                // Each camera fixates near the point, as the gaze controller would.
                let aim = x + Vector3::new(rng.range(-0.1, 0.1), 0.0, rng.range(-0.1, 0.1));
                let Ok(g) = head.fixate(&aim, &[0.0; 4]) else {
                    panic!()
                };
                let a = views(&head, g.joints.as_slice());
                let mut obs = observe(&a, &x);
                for o in &mut obs {
                    o.pixel.x += sigma * rng.normal();
                    o.pixel.y += sigma * rng.normal();
                }
                let Ok(t) = triangulate_linear(&obs) else {
                    panic!()
                };
                let Ok(d) = triangulate_dlt(&obs) else {
                    panic!()
                };
                lin.push((t.point - x).norm());
                dlt.push((d - x).norm());
                diff.push((t.point - d).norm());
                depth_err.push((t.point.y - x.y).abs());
            }
            for v in [&mut lin, &mut dlt, &mut diff, &mut depth_err] {
                v.sort_by(f64::total_cmp);
            }
            let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
            println!(
                "sigma {sigma} px: linear LS mean {:.2} mm p95 {:.2} mm | DLT mean {:.2} mm p95 {:.2} mm | \
                 |LS-DLT| mean {:.3} mm p95 {:.3} mm | depth (y) error mean {:.2} mm",
                1e3 * mean(&lin),
                1e3 * percentile(&lin, 0.95),
                1e3 * mean(&dlt),
                1e3 * percentile(&dlt, 0.95),
                1e3 * mean(&diff),
                1e3 * percentile(&diff, 0.95),
                1e3 * mean(&depth_err),
            );
            // First-order prediction of the depth error: Z² σ_disparity / (f b), with the
            // disparity noise σ√2: at Z = 1.5 m, 0.5 px → 10.0 mm (std), mean |.| ≈ 0.8 std.
            let z2 = 1.5f64 * 1.5;
            let predicted_std = z2 * sigma * 2f64.sqrt() / (600.0 * 0.32);
            let m = mean(&depth_err);
            assert!(
                m > 0.6 * 0.8 * predicted_std && m < 1.4 * 0.8 * predicted_std,
                "depth error mean {m} vs predicted std {predicted_std}"
            );
            // Depth dominates: the 3D error is only slightly larger than the depth error.
            assert!(mean(&lin) < 1.25 * m);
            // The two solvers differ far less than either differs from the truth.
            assert!(percentile(&diff, 0.95) < 0.1 * percentile(&lin, 0.95));
        }
    }
}
