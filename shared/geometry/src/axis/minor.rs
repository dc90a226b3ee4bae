//! The minor axis: the ellipse's 3D width and its tilt out of the image plane, fitted to both images' conics.

use super::*;

pub(super) const SAMPLES: usize = 16;

/// Boundary samples of an observed ellipse: centre at the major-axis midpoint, minor axis
/// perpendicular to the major one in the image with the observed minor length.
pub(super) fn boundary(
    major: &[Point2<f64>; 2],
    minor: &[Point2<f64>; 2],
) -> [Point2<f64>; SAMPLES] {
    let centre = nalgebra::center(&major[0], &major[1]);
    let alpha = (major[0] - major[1]) / 2.0;
    let half_minor = (minor[0] - minor[1]).norm() / 2.0;
    let beta = Vector3::new(-alpha.y, alpha.x, 0.0).xy().normalize() * half_minor;
    std::array::from_fn(|k| {
        let s = std::f64::consts::TAU * k as f64 / SAMPLES as f64;
        centre + alpha * s.cos() + beta * s.sin()
    })
}

/// Image conic of the 3D ellipse C + a cos s ℓ + b sin s m under projection `p`
/// (H maps unit-circle coordinates to the image; conic = H⁻ᵀ diag(1, 1, −1) H⁻¹).
pub(super) fn image_conic(
    p: &Matrix3x4<f64>,
    c: &Point3<f64>,
    major: &Vector3<f64>,
    minor: &Vector3<f64>,
) -> Option<Matrix3<f64>> {
    let m3 = p.fixed_view::<3, 3>(0, 0);
    let h = Matrix3::from_columns(&[m3 * major, m3 * minor, p * c.to_homogeneous()]);
    let hi = h.try_inverse()?;
    Some(hi.transpose() * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, -1.0)) * hi)
}

/// First-order geometric distance (px) of a pixel to a conic.
pub(super) fn conic_distance(q: &Matrix3<f64>, x: &Point2<f64>) -> f64 {
    let xh = Vector3::new(x.x, x.y, 1.0);
    let qx = q * xh;
    let g = 2.0 * qx.xy().norm();
    if g > 0.0 {
        xh.dot(&qx) / g
    } else {
        f64::INFINITY
    }
}

pub(super) struct MinorProblem {
    projections: [Matrix3x4<f64>; 2],
    samples: [[Point2<f64>; SAMPLES]; 2],
    centre: Point3<f64>,
    axis: Vector3<f64>,
    e1: Vector3<f64>,
    e2: Vector3<f64>,
    half_major: f64,
}

/// Parameters of the 3D ellipse, relative to the triangulated axis: centre offset (m),
/// major-direction tilt toward e1/e2 (rad), ln of the semi-major scale, ψ, ln b.
pub(super) type Params = [f64; 8];
pub(super) const PSI: usize = 6;
pub(super) const LNB: usize = 7;

pub(super) struct Ellipse3 {
    centre: Point3<f64>,
    major: Vector3<f64>,
    minor: Vector3<f64>,
    half_major: f64,
    half_minor: f64,
}

impl MinorProblem {
    fn ellipse(&self, x: &Params) -> Ellipse3 {
        let major = (self.axis + self.e1 * x[3] + self.e2 * x[4]).normalize();
        // Keep the ψ reference continuous while the major direction moves.
        let e1 = (self.e1 - major * major.dot(&self.e1)).normalize();
        let e2 = major.cross(&e1);
        Ellipse3 {
            centre: self.centre + Vector3::new(x[0], x[1], x[2]),
            major,
            minor: e1 * x[PSI].cos() + e2 * x[PSI].sin(),
            half_major: self.half_major * x[5].exp(),
            half_minor: x[LNB].exp(),
        }
    }

    /// Signed distances of boundary samples to the model's conics; `None` when degenerate.
    fn residuals_for(
        &self,
        x: &Params,
        samples: &[[Point2<f64>; SAMPLES]; 2],
    ) -> Option<[f64; 2 * SAMPLES]> {
        let e = self.ellipse(x);
        let mut out = [0.0; 2 * SAMPLES];
        for (v, (p, samples)) in self.projections.iter().zip(samples).enumerate() {
            let q = image_conic(
                p,
                &e.centre,
                &(e.major * e.half_major),
                &(e.minor * e.half_minor),
            )?;
            for (k, x) in samples.iter().enumerate() {
                out[v * SAMPLES + k] = conic_distance(&q, x);
            }
        }
        out.iter().all(|r| r.is_finite()).then_some(out)
    }

    /// Standard deviation of ψ (rad) when every observed endpoint coordinate (8 per view)
    /// carries i.i.d. noise `sigma_px`: first-order propagation through the least-squares
    /// fit, dx = −(JᵀJ)⁻¹ Jᵀ (∂r/∂obs) dobs. Noise is put on the endpoints, not on the
    /// boundary samples, because the samples are not independent measurements.
    fn psi_std(&self, x: &Params, obs: &[[[Point2<f64>; 2]; 2]; 2], sigma_px: f64) -> f64 {
        const H: f64 = 1e-6;
        const R: usize = 2 * SAMPLES;
        let mut jac = nalgebra::SMatrix::<f64, R, 8>::zeros();
        for k in 0..8 {
            let (mut xp, mut xm) = (*x, *x);
            xp[k] += H;
            xm[k] -= H;
            let (Some(rp), Some(rm)) = (
                self.residuals_for(&xp, &self.samples),
                self.residuals_for(&xm, &self.samples),
            ) else {
                return f64::INFINITY;
            };
            for i in 0..R {
                jac[(i, k)] = (rp[i] - rm[i]) / (2.0 * H);
            }
        }
        let Some(normal_inv) = (jac.transpose() * jac).try_inverse() else {
            return f64::INFINITY;
        };
        let gain = normal_inv * jac.transpose();
        let mut var = 0.0;
        // obs[view] = [major, minor], each two endpoints with (x, y).
        for v in 0..2 {
            for axis in 0..2 {
                for end in 0..2 {
                    for coord in 0..2 {
                        let perturbed = |d: f64| {
                            let mut o = *obs;
                            o[v][axis][end][coord] += d;
                            [boundary(&o[0][0], &o[0][1]), boundary(&o[1][0], &o[1][1])]
                        };
                        let (Some(rp), Some(rm)) = (
                            self.residuals_for(x, &perturbed(H)),
                            self.residuals_for(x, &perturbed(-H)),
                        ) else {
                            return f64::INFINITY;
                        };
                        let dr = nalgebra::SVector::<f64, R>::from_fn(|i, _| {
                            (rp[i] - rm[i]) / (2.0 * H)
                        });
                        let dpsi = (gain.row(PSI) * dr)[0];
                        var += dpsi * dpsi;
                    }
                }
            }
        }
        sigma_px * var.sqrt()
    }

    fn cost(&self, x: &Params) -> f64 {
        let e = self.ellipse(x);
        let major = e.major * e.half_major;
        let minor = e.minor * e.half_minor;
        let mut sum = 0.0;
        for (p, samples) in self.projections.iter().zip(&self.samples) {
            let Some(q) = image_conic(p, &e.centre, &major, &minor) else {
                return f64::INFINITY;
            };
            for x in samples {
                sum += conic_distance(&q, x).powi(2);
            }
        }
        let c = (sum / (2 * SAMPLES) as f64).sqrt();
        if c.is_finite() { c } else { f64::INFINITY }
    }

    /// Compass (pattern) search: robust, derivative-free, and cheap enough for 8
    /// parameters at tracker rates.
    fn refine(&self, start: Params, mut cost: f64) -> (Params, f64) {
        let mut x = start;
        let mut step = [2e-3, 2e-3, 2e-3, 0.02, 0.02, 0.02, 0.035, 0.1];
        for _ in 0..400 {
            let mut improved = false;
            for k in 0..8 {
                for sign in [1.0, -1.0] {
                    let mut y = x;
                    y[k] += sign * step[k];
                    let c = self.cost(&y);
                    if c < cost {
                        (x, cost) = (y, c);
                        improved = true;
                        break;
                    }
                }
            }
            if !improved {
                for s in &mut step {
                    *s /= 2.0;
                }
                if step[PSI] < 1e-6 {
                    break;
                }
            }
        }
        (x, cost)
    }
}

pub(super) fn psi_distance(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(std::f64::consts::PI);
    d.min(std::f64::consts::PI - d)
}

pub(super) fn fit_minor(
    views: &StereoViews,
    majors: [[Point2<f64>; 2]; 2],
    minors: [[Point2<f64>; 2]; 2],
    rec: &AxisReconstruction,
    cfg: &MinorConfig,
) -> MinorAxisOutcome {
    use MinorAxisOutcome::Rejected;
    for (major, minor) in majors.iter().zip(&minors) {
        let minor_px = (minor[0] - minor[1]).norm();
        let major_px = (major[0] - major[1]).norm();
        if minor_px < cfg.min_minor_px {
            return Rejected(MinorRejection::TooThin { minor_px });
        }
        let ratio = minor_px / major_px;
        if ratio.is_nan() || ratio > cfg.max_axis_ratio {
            return Rejected(MinorRejection::NearlyCircular { ratio });
        }
    }
    // The planes through the 3D axis and each camera centre.
    let plane = |o: Point3<f64>| Unit::try_new(rec.axis.cross(&(o - rec.midpoint)), 1e-12);
    let angle = match (plane(views.left.centre()), plane(views.right.centre())) {
        (Some(a), Some(b)) => a.dot(&b).abs().min(1.0).acos(),
        _ => 0.0,
    };
    // The image-plane angle also catches an axis inside an epipolar plane, where the
    // endpoint pairing (and hence the 3D axis itself) is unreliable.
    let angle = angle.min(rec.stereo_plane_angle);
    if angle < cfg.min_plane_angle {
        return Rejected(MinorRejection::StereoPlanesParallel { angle });
    }
    let axis = rec.axis.into_inner();
    let helper = if axis.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let e1 = axis.cross(&helper).normalize();
    let e2 = axis.cross(&e1);
    let problem = MinorProblem {
        projections: [views.left.projection(), views.right.projection()],
        samples: [
            boundary(&majors[0], &minors[0]),
            boundary(&majors[1], &minors[1]),
        ],
        centre: rec.midpoint,
        axis,
        e1,
        e2,
        half_major: rec.length / 2.0,
    };
    // Coarse grid over (ψ, b) with the triangulated axis held fixed.
    const N_PSI: usize = 90;
    const N_B: usize = 40;
    let (r_lo, r_hi) = (0.02f64, 1.0f64);
    let lnb_of = |j: usize| {
        (problem.half_major * r_lo).ln() + (r_hi / r_lo).ln() * j as f64 / (N_B - 1) as f64
    };
    let psi_of = |i: usize| std::f64::consts::PI * i as f64 / N_PSI as f64;
    let at = |psi: f64, lnb: f64| -> Params { [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, psi, lnb] };
    let mut grid = [[f64::INFINITY; N_B]; N_PSI];
    let mut best = (f64::INFINITY, at(0.0, lnb_of(0)));
    for (i, row) in grid.iter_mut().enumerate() {
        for (j, cell) in row.iter_mut().enumerate() {
            let x = at(psi_of(i), lnb_of(j));
            *cell = problem.cost(&x);
            if *cell < best.0 {
                best = (*cell, x);
            }
        }
    }
    let (x, cost) = problem.refine(best.1, best.0);
    if cost.is_nan() || cost > cfg.max_residual_px {
        return Rejected(MinorRejection::PoorFit { residual_px: cost });
    }
    // The best rival at least 20° away in ψ, refined the same way; if refining slides it
    // back into the winner's basin there is no second minimum, and the unrefined grid value
    // bounds how well that region can fit.
    let mut rival = (f64::INFINITY, at(0.0, 0.0));
    for (i, row) in grid.iter().enumerate() {
        if psi_distance(psi_of(i), x[PSI]) >= 20f64.to_radians() {
            for (j, &c) in row.iter().enumerate() {
                if c < rival.0 {
                    rival = (c, at(psi_of(i), lnb_of(j)));
                }
            }
        }
    }
    let (rx, rcost) = problem.refine(rival.1, rival.0);
    let margin = if psi_distance(rx[PSI], x[PSI]) < 10f64.to_radians() {
        rival.0 - cost
    } else {
        rcost - cost
    };
    if margin.is_nan() || margin < cfg.min_margin_px {
        return Rejected(MinorRejection::Ambiguous { margin_px: margin });
    }
    let obs = [[majors[0], minors[0]], [majors[1], minors[1]]];
    let tilt_std = problem.psi_std(&x, &obs, cfg.pixel_noise_px);
    if tilt_std.is_nan() || tilt_std > cfg.max_tilt_std {
        return Rejected(MinorRejection::Uncertain { tilt_std });
    }
    let e = problem.ellipse(&x);
    let mut m = e.minor;
    let toward_cameras = nalgebra::center(&views.left.centre(), &views.right.centre()) - e.centre;
    if e.major.cross(&m).dot(&toward_cameras) < 0.0 {
        m = -m;
    }
    let n = e.major.cross(&m);
    MinorAxisOutcome::Estimated(MinorAxis {
        centre: e.centre,
        major: Unit::new_normalize(e.major),
        half_major: e.half_major,
        direction: Unit::new_normalize(m),
        normal: Unit::new_normalize(n),
        half_length: e.half_minor,
        orientation: Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[e.major, m, n])),
        residual_px: cost,
        ambiguity_margin_px: margin,
        tilt_std,
    })
}
