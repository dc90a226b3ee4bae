//! Stereo reconstruction of an ellipse's major axis (stereo-ellipses paper, Sec. 3.2) and,
//! when geometry allows, of a full orientation from the minor axis (the paper's "future
//! work").
//!
//! **Major axis.** Each tracker reports the major-axis endpoints {p1, p2} of its best-fit
//! ellipse, in no particular order, so the left/right correspondence is decided here: both
//! pairings are triangulated (eq. 3–5) and the one with the lower RMS reprojection error
//! wins; the other pairing's excess error is the `pairing_margin_px`. A pairing that puts
//! an endpoint behind a camera is invalid. The margin collapses when the image axes lie
//! along the epipolar lines (3D axis inside an epipolar plane, e.g. a horizontal object
//! parallel to the baseline): then both pairings fit, and also `stereo_plane_angle` (the
//! angle between the two planes that back-project the image axes) goes to 0.
//!
//! **Axis sign rule.** An ellipse axis is a line; the reported `axis` is the unit vector
//! from `endpoints[1]` to `endpoints[0]`, oriented so that `axis · sign_reference ≥ 0`
//! (default reference world +z: "up"); exact ties fall back to +x, then +y. Pass the
//! previous frame's axis as the reference for temporal continuity. Consumers that only
//! need the line (the PBVS law) must not rely on the sign.
//!
//! **Minor axis — what is valid.** The image minor axis of an elongated *body* is its
//! apparent width perpendicular to the plane through the 3D major axis and that camera's
//! centre; it is not the image of a 3D minor axis, and for a body of revolution (cylinder,
//! bottle) there is no 3D minor axis at all. Triangulating minor-axis endpoints is
//! therefore wrong in general. What *is* valid for a flat elliptical object (a disc, a
//! box face approximated by its inscribed ellipse): its plane contains the 3D major axis,
//! so only one angle ψ (rotation of the plane about the major axis) and the semi-minor
//! length b are unknown. For each (ψ, b) the 3D ellipse projects to an exact image conic
//! in each view; (ψ, b) are fitted to the observed ellipses (grid search + pattern
//! refinement, geometric distance of observed boundary samples to the predicted conic).
//! Information about ψ comes only from the *difference* between the two views' apparent
//! widths, i.e. from the angle between the planes (major axis, left centre) and (major
//! axis, right centre): about 12° for the paper's 0.32 m baseline at 1.5 m, zero when the
//! axis is parallel to the baseline. Limits, all reported as [`MinorRejection`]: too thin
//! in an image (edge-on disc or a rod), nearly circular (the major axis itself is
//! undefined), parallel stereo planes, a poor fit (not a flat ellipse), or an ambiguous fit
//! (a second solution ≥ 20° away fits almost as well — the classic two-fold tilt ambiguity
//! of a disc, which a short baseline only weakly breaks; also the broad valley of a disc
//! seen face-on).

use crate::GeometryError;
use crate::camera::CameraView;
use crate::head::{CameraId, HeadModel};
use crate::triangulate::{Observation, Triangulation, triangulate_linear};
use nalgebra::{Matrix3, Matrix3x4, Point2, Point3, Rotation3, Unit, Vector3};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StereoViews {
    pub left: CameraView,
    pub right: CameraView,
}

impl StereoViews {
    pub fn from_head(head: &HeadModel, joints: &[f64]) -> Result<Self, GeometryError> {
        Ok(Self {
            left: head.view(CameraId::Left, joints)?,
            right: head.view(CameraId::Right, joints)?,
        })
    }

    pub fn get(&self, cam: CameraId) -> &CameraView {
        match cam {
            CameraId::Left => &self.left,
            CameraId::Right => &self.right,
        }
    }
}

/// One tracker's ellipse in one image (pixels).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EllipseObservation {
    /// Major-axis endpoints, in either order.
    pub major: [Point2<f64>; 2],
    /// Minor-axis endpoints, in either order, when the tracker provides them.
    pub minor: Option<[Point2<f64>; 2]>,
}

/// Which right endpoint was matched to the left `major[0]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pairing {
    /// left major[0] ↔ right major[0].
    Direct,
    /// left major[0] ↔ right major[1].
    Crossed,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MinorConfig {
    /// Each image's minor axis (full length, px) must be at least this.
    pub min_minor_px: f64,
    /// Each image's minor/major length ratio must be at most this.
    pub max_axis_ratio: f64,
    /// Minimum angle (rad) between the planes (major axis, camera centre) of the two views.
    pub min_plane_angle: f64,
    /// Maximum RMS distance (px) of the observed ellipses to the fitted model.
    pub max_residual_px: f64,
    /// Minimum excess RMS (px) of the best solution ≥ 20° away in ψ.
    pub min_margin_px: f64,
    /// Assumed noise (px, per endpoint coordinate) for the predicted tilt uncertainty.
    pub pixel_noise_px: f64,
    /// Maximum predicted standard deviation (rad) of the plane's rotation about the axis.
    pub max_tilt_std: f64,
}

impl Default for MinorConfig {
    fn default() -> Self {
        Self {
            min_minor_px: 4.0,
            max_axis_ratio: 0.85,
            min_plane_angle: 3f64.to_radians(),
            max_residual_px: 1.5,
            min_margin_px: 0.3,
            pixel_noise_px: 0.5,
            max_tilt_std: 10f64.to_radians(),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisConfig {
    /// The axis is oriented so that `axis · sign_reference ≥ 0`.
    pub sign_reference: Vector3<f64>,
    pub minor: MinorConfig,
}

impl Default for AxisConfig {
    fn default() -> Self {
        Self {
            sign_reference: Vector3::z(),
            minor: MinorConfig::default(),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MinorRejection {
    TooThin {
        minor_px: f64,
    },
    NearlyCircular {
        ratio: f64,
    },
    StereoPlanesParallel {
        angle: f64,
    },
    PoorFit {
        residual_px: f64,
    },
    Ambiguous {
        margin_px: f64,
    },
    /// The fit is unique but too flat: e.g. a disc seen nearly face-on.
    Uncertain {
        tilt_std: f64,
    },
}

/// Pose of a flat elliptical object: the 3D ellipse that best explains both image
/// ellipses. Its centre and major axis refine the endpoint triangulation (which is biased
/// for a tilted disc: the image major axis is not the image of the 3D major axis).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MinorAxis {
    pub centre: Point3<f64>,
    /// Refined major direction, same sign as `AxisReconstruction::axis`.
    pub major: Unit<Vector3<f64>>,
    pub half_major: f64,
    pub direction: Unit<Vector3<f64>>,
    /// Plane normal, oriented toward the cameras (toward the midpoint of their centres).
    pub normal: Unit<Vector3<f64>>,
    /// Fitted semi-minor length (m).
    pub half_length: f64,
    /// Columns: `major`, `direction`, `normal` (`world_from_object` rotation).
    pub orientation: Rotation3<f64>,
    pub residual_px: f64,
    pub ambiguity_margin_px: f64,
    /// Predicted standard deviation (rad) of the plane's rotation about the major axis for
    /// `MinorConfig::pixel_noise_px` of noise on each observed endpoint coordinate.
    pub tilt_std: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MinorAxisOutcome {
    NotObserved,
    Rejected(MinorRejection),
    Estimated(MinorAxis),
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisReconstruction {
    pub midpoint: Point3<f64>,
    /// Unit, from `endpoints[1]` to `endpoints[0]`, sign by the module's rule.
    pub axis: Unit<Vector3<f64>>,
    pub endpoints: [Point3<f64>; 2],
    pub length: f64,
    /// RMS reprojection error over the four endpoint observations (px).
    pub residual_px: f64,
    pub pairing: Pairing,
    /// Excess RMS error of the rejected pairing (px; infinite if it was invalid).
    pub pairing_margin_px: f64,
    /// Angle (rad) between the two planes back-projecting the image major axes.
    pub stereo_plane_angle: f64,
    pub minor: MinorAxisOutcome,
}

impl AxisReconstruction {
    pub fn minor_axis(&self) -> Option<&MinorAxis> {
        match &self.minor {
            MinorAxisOutcome::Estimated(m) => Some(m),
            _ => None,
        }
    }
}

fn pair_cost(
    pl: &Matrix3x4<f64>,
    pr: &Matrix3x4<f64>,
    l: &[Point2<f64>; 2],
    r: [Point2<f64>; 2],
) -> Option<([Triangulation; 2], f64)> {
    let tri = |a: Point2<f64>, b: Point2<f64>| {
        triangulate_linear(&[
            Observation {
                projection: *pl,
                pixel: a,
            },
            Observation {
                projection: *pr,
                pixel: b,
            },
        ])
        .ok()
        .filter(|t| t.min_depth > 0.0 && t.residual_px.is_finite())
    };
    let t0 = tri(l[0], r[0])?;
    let t1 = tri(l[1], r[1])?;
    let cost = ((t0.residual_px.powi(2) + t1.residual_px.powi(2)) / 2.0).sqrt();
    Some(([t0, t1], cost))
}

fn plane_normal(view: &CameraView, a: &Point2<f64>, b: &Point2<f64>) -> Option<Unit<Vector3<f64>>> {
    Unit::try_new(view.world_ray(a).cross(&view.world_ray(b)), 1e-15)
}

fn finite_px(p: &Point2<f64>) -> bool {
    p.x.is_finite() && p.y.is_finite()
}

/// Reconstructs the 3D major axis (and optionally the orientation) of one tracked object.
pub fn reconstruct_axis(
    views: &StereoViews,
    left: &EllipseObservation,
    right: &EllipseObservation,
    config: &AxisConfig,
) -> Result<AxisReconstruction, GeometryError> {
    let all_finite = [left, right]
        .iter()
        .all(|o| o.major.iter().all(finite_px) && o.minor.is_none_or(|m| m.iter().all(finite_px)));
    if !all_finite {
        return Err(GeometryError::NonFinite {
            what: "ellipse observation",
        });
    }
    let (pl, pr) = (views.left.projection(), views.right.projection());
    let direct = pair_cost(&pl, &pr, &left.major, right.major);
    let crossed = pair_cost(&pl, &pr, &left.major, [right.major[1], right.major[0]]);
    let (pairing, tri, cost, other) = match (direct, crossed) {
        (Some((t, c)), Some((_, o))) if c <= o => (Pairing::Direct, t, c, o),
        (Some(_), Some((t, c))) => (
            Pairing::Crossed,
            t,
            c,
            direct.map_or(f64::INFINITY, |d| d.1),
        ),
        (Some((t, c)), None) => (Pairing::Direct, t, c, f64::INFINITY),
        (None, Some((t, c))) => (Pairing::Crossed, t, c, f64::INFINITY),
        (None, None) => return Err(GeometryError::NoValidPairing),
    };
    let (mut e0, mut e1) = (tri[0].point, tri[1].point);
    let d = e0 - e1;
    let length = d.norm();
    let mut axis = Unit::try_new(d, 1e-12).ok_or(GeometryError::DegenerateAxis)?;
    let reference = [config.sign_reference, Vector3::x(), Vector3::y()];
    for r in reference {
        let s = axis.dot(&r);
        if s.abs() > 1e-12 {
            if s < 0.0 {
                axis = -axis;
                std::mem::swap(&mut e0, &mut e1);
            }
            break;
        }
    }
    let midpoint = nalgebra::center(&e0, &e1);
    let stereo_plane_angle = match (
        plane_normal(&views.left, &left.major[0], &left.major[1]),
        plane_normal(&views.right, &right.major[0], &right.major[1]),
    ) {
        (Some(a), Some(b)) => a.dot(&b).abs().min(1.0).acos(),
        _ => 0.0,
    };
    let mut rec = AxisReconstruction {
        midpoint,
        axis,
        endpoints: [e0, e1],
        length,
        residual_px: cost,
        pairing,
        pairing_margin_px: other - cost,
        stereo_plane_angle,
        minor: MinorAxisOutcome::NotObserved,
    };
    if let (Some(ml), Some(mr)) = (left.minor, right.minor) {
        rec.minor = fit_minor(
            views,
            [left.major, right.major],
            [ml, mr],
            &rec,
            &config.minor,
        );
    }
    Ok(rec)
}

const SAMPLES: usize = 16;

/// Boundary samples of an observed ellipse: centre at the major-axis midpoint, minor axis
/// perpendicular to the major one in the image with the observed minor length.
fn boundary(major: &[Point2<f64>; 2], minor: &[Point2<f64>; 2]) -> [Point2<f64>; SAMPLES] {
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
fn image_conic(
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
fn conic_distance(q: &Matrix3<f64>, x: &Point2<f64>) -> f64 {
    let xh = Vector3::new(x.x, x.y, 1.0);
    let qx = q * xh;
    let g = 2.0 * qx.xy().norm();
    if g > 0.0 {
        xh.dot(&qx) / g
    } else {
        f64::INFINITY
    }
}

struct MinorProblem {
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
type Params = [f64; 8];
const PSI: usize = 6;
const LNB: usize = 7;

struct Ellipse3 {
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

fn psi_distance(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(std::f64::consts::PI);
    d.min(std::f64::consts::PI - d)
}

fn fit_minor(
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::XorShift64;
    use crate::triangulate::project;

    fn rig(joints: &[f64]) -> StereoViews {
        let Ok(v) = StereoViews::from_head(&HeadModel::ptu_default(), joints) else {
            panic!("valid joints")
        };
        v
    }

    fn px(view: &CameraView, x: &Point3<f64>) -> Point2<f64> {
        let Some(p) = view.project(x) else {
            panic!("in front")
        };
        p
    }

    fn segment_obs(
        views: &StereoViews,
        a: &Point3<f64>,
        b: &Point3<f64>,
    ) -> [EllipseObservation; 2] {
        [&views.left, &views.right].map(|v| EllipseObservation {
            major: [px(v, a), px(v, b)],
            minor: None,
        })
    }

    #[test]
    fn noise_free_segment_and_pairing() {
        let views = rig(&[0.05, -0.25, -0.05, -0.25]);
        let a = Point3::new(0.05, 1.4, -0.30);
        let b = Point3::new(0.10, 1.5, -0.10);
        let [l, r] = segment_obs(&views, &a, &b);
        let cfg = AxisConfig::default();
        for (right, expect) in [
            (r, Pairing::Direct),
            (
                EllipseObservation {
                    major: [r.major[1], r.major[0]],
                    minor: None,
                },
                Pairing::Crossed,
            ),
        ] {
            let Ok(rec) = reconstruct_axis(&views, &l, &right, &cfg) else {
                panic!()
            };
            assert_eq!(rec.pairing, expect);
            assert!(rec.residual_px < 1e-6);
            assert!(rec.pairing_margin_px > 5.0, "{}", rec.pairing_margin_px);
            // b is higher, so with the "up" rule the axis points from a to b.
            assert!((rec.endpoints[0] - b).norm() < 1e-9 && (rec.endpoints[1] - a).norm() < 1e-9);
            let truth = (b - a).normalize();
            assert!((rec.axis.into_inner() - truth).norm() < 1e-9);
            assert!((rec.midpoint - nalgebra::center(&a, &b)).norm() < 1e-9);
            assert!((rec.length - (b - a).norm()).abs() < 1e-9);
            assert!(rec.stereo_plane_angle > 5f64.to_radians());
            assert_eq!(rec.minor, MinorAxisOutcome::NotObserved);
        }
        // Sign rule follows the reference: pointing down is requested, so a is endpoint 0.
        let down = AxisConfig {
            sign_reference: -Vector3::z(),
            ..cfg
        };
        let Ok(rec) = reconstruct_axis(&views, &l, &r, &down) else {
            panic!()
        };
        assert!(rec.axis.z < 0.0 && (rec.endpoints[0] - a).norm() < 1e-9);
        // Exactly horizontal: the +x tie-break applies.
        let h0 = Point3::new(0.1, 1.5, -0.2);
        let h1 = Point3::new(-0.05, 1.45, -0.2);
        let [l, r] = segment_obs(&views, &h0, &h1);
        let Ok(rec) = reconstruct_axis(&views, &l, &r, &cfg) else {
            panic!()
        };
        assert!(rec.axis.x > 0.0 && (rec.endpoints[0] - h0).norm() < 1e-6);
    }

    #[test]
    fn axis_along_epipolar_lines_has_small_margin() {
        let views = rig(&[0.0; 4]);
        // Parallel to the baseline and at camera height: inside an epipolar plane.
        let a = Point3::new(-0.1, 1.5, 0.03);
        let b = Point3::new(0.1, 1.5, 0.03);
        let [l, r] = segment_obs(&views, &a, &b);
        let Ok(rec) = reconstruct_axis(&views, &l, &r, &AxisConfig::default()) else {
            panic!()
        };
        assert!(rec.stereo_plane_angle < 1e-6, "{}", rec.stereo_plane_angle);
        assert!(rec.pairing_margin_px < 1e-6 || rec.pairing_margin_px.is_infinite());
    }

    #[test]
    fn noisy_axis_orientation_error() {
        let views = rig(&[0.0, -0.25, 0.0, -0.25]);
        let mut rng = XorShift64::new(5);
        let mut errs = vec![];
        let mut wrong_pairing = 0;
        for _ in 0..500 {
            let c = Point3::new(
                rng.range(-0.1, 0.1),
                rng.range(1.3, 1.7),
                rng.range(-0.5, -0.3),
            );
            let dir = Vector3::new(
                rng.range(-1.0, 1.0),
                rng.range(-0.3, 0.3),
                rng.range(0.5, 1.0),
            )
            .normalize();
            let (a, b) = (c - dir * 0.08, c + dir * 0.08);
            let [mut l, mut r] = segment_obs(&views, &a, &b);
            for o in [&mut l, &mut r] {
                for p in &mut o.major {
                    p.x += 0.5 * rng.normal();
                    p.y += 0.5 * rng.normal();
                }
            }
            let Ok(rec) = reconstruct_axis(&views, &l, &r, &AxisConfig::default()) else {
                panic!()
            };
            let cos = rec.axis.dot(&dir).abs().min(1.0);
            errs.push(cos.acos().to_degrees());
            if rec.axis.dot(&dir) < 0.0 {
                wrong_pairing += 1;
            }
        }
        errs.sort_by(f64::total_cmp);
        let mean = errs.iter().sum::<f64>() / errs.len() as f64;
        let p95 = errs[(errs.len() as f64 * 0.95) as usize];
        println!(
            "16 cm axis at ~1.5 m, 0.5 px: orientation error mean {mean:.2} deg, p95 {p95:.2} deg"
        );
        assert_eq!(wrong_pairing, 0);
        assert!(mean < 8.0 && p95 < 20.0, "mean {mean} p95 {p95}");
    }

    /// Image ellipse of a conic: (centre, major endpoints, minor endpoints).
    fn conic_ellipse(q: &Matrix3<f64>) -> ([Point2<f64>; 2], [Point2<f64>; 2]) {
        let m = q.fixed_view::<2, 2>(0, 0).into_owned();
        let v = Vector3::new(q[(0, 2)], q[(1, 2)], q[(2, 2)]);
        let Some(mi) = m.try_inverse() else {
            panic!("not central")
        };
        let c = -(mi * v.xy());
        let k = -(v.z + v.xy().dot(&c));
        let eig = m.symmetric_eigen();
        let mut axes: Vec<(f64, nalgebra::Vector2<f64>)> = (0..2)
            .map(|i| {
                (
                    (k / eig.eigenvalues[i]).sqrt(),
                    eig.eigenvectors.column(i).into_owned(),
                )
            })
            .collect();
        axes.sort_by(|a, b| b.0.total_cmp(&a.0));
        let c = Point2::from(c);
        let ends = |(len, dir): (f64, nalgebra::Vector2<f64>)| [c + dir * len, c - dir * len];
        (ends(axes[0]), ends(axes[1]))
    }

    fn disc_obs(
        views: &StereoViews,
        c: &Point3<f64>,
        l: &Vector3<f64>,
        m: &Vector3<f64>,
        a: f64,
        b: f64,
    ) -> [EllipseObservation; 2] {
        [&views.left, &views.right].map(|v| {
            let Some(q) = image_conic(&v.projection(), c, &(l * a), &(m * b)) else {
                panic!()
            };
            let (major, minor) = conic_ellipse(&q);
            EllipseObservation {
                major,
                minor: Some(minor),
            }
        })
    }

    fn frame(tilt_deg: f64) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
        // Major axis vertical-ish (perpendicular to the baseline), plane turned about it.
        let l = Vector3::new(0.1, 0.0, 1.0).normalize();
        let t = tilt_deg.to_radians();
        let facing = -Vector3::y();
        let side = l.cross(&facing).normalize();
        let n = (facing - l * l.dot(&facing)).normalize() * t.cos() + side * t.sin();
        let m = n.cross(&l);
        (l, m, n)
    }

    #[test]
    fn minor_axis_orientation_of_a_tilted_disc() {
        let views = rig(&[0.0, -0.2, 0.0, -0.2]);
        let c = Point3::new(0.0, 1.2, -0.25);
        for tilt in [-50.0, -35.0, 35.0, 50.0] {
            let (l, m, n) = frame(tilt);
            let [ol, or] = disc_obs(&views, &c, &l, &m, 0.08, 0.035);
            let Ok(rec) = reconstruct_axis(&views, &ol, &or, &AxisConfig::default()) else {
                panic!()
            };
            let Some(minor) = rec.minor_axis() else {
                panic!("tilt {tilt}: {:?}", rec.minor)
            };
            let normal_err = minor.normal.dot(&n).abs().min(1.0).acos().to_degrees();
            let major_err = rec.axis.dot(&l).abs().min(1.0).acos().to_degrees();
            println!(
                "disc tilt {tilt}: normal error {normal_err:.2} deg, major {major_err:.2} deg, b {:.4} m, \
                 fit {:.3} px, margin {:.2} px, tilt std {:.2} deg",
                minor.half_length,
                minor.residual_px,
                minor.ambiguity_margin_px,
                minor.tilt_std.to_degrees()
            );
            assert!(major_err < 3.0, "major {major_err}");
            assert!(
                normal_err < 0.5,
                "tilt {tilt}: normal off by {normal_err} deg"
            );
            let r = minor.orientation.matrix();
            assert!((r.transpose() * r - Matrix3::identity()).norm() < 1e-9);
            assert!((r.determinant() - 1.0).abs() < 1e-9);
            assert!((r.column(0) - minor.major.into_inner()).norm() < 1e-12);
            assert!(minor.major.dot(&rec.axis) > 0.99);
            let refined_err = minor.major.dot(&l).abs().min(1.0).acos().to_degrees();
            assert!(refined_err < 0.2, "refined major {refined_err}");
            assert!((minor.centre - c).norm() < 2e-3);
            let toward =
                nalgebra::center(&views.left.centre(), &views.right.centre()) - rec.midpoint;
            assert!(minor.normal.dot(&toward) > 0.0, "normal faces the cameras");
            assert!((minor.half_length - 0.035).abs() < 0.005);
        }
    }

    #[test]
    fn minor_axis_rejections() {
        let views = rig(&[0.0, -0.2, 0.0, -0.2]);
        let c = Point3::new(0.0, 1.2, -0.25);
        let cfg = AxisConfig::default();
        // Face-on disc: to first order the widths do not change with the tilt, so the
        // predicted tilt uncertainty is larger than for a tilted disc; a strict bound rejects it.
        let std_of = |tilt: f64, cfg: &AxisConfig| {
            let (l, m, _) = frame(tilt);
            let [ol, or] = disc_obs(&views, &c, &l, &m, 0.08, 0.035);
            let Ok(rec) = reconstruct_axis(&views, &ol, &or, cfg) else {
                panic!()
            };
            rec.minor
        };
        let (MinorAxisOutcome::Estimated(face_on), MinorAxisOutcome::Estimated(tilted)) =
            (std_of(0.0, &cfg), std_of(50.0, &cfg))
        else {
            panic!("both fit with the default bounds")
        };
        assert!(face_on.tilt_std > 1.3 * tilted.tilt_std);
        let strict = AxisConfig {
            minor: MinorConfig {
                max_tilt_std: 5f64.to_radians(),
                ..cfg.minor
            },
            ..cfg
        };
        assert!(matches!(
            std_of(0.0, &strict),
            MinorAxisOutcome::Rejected(MinorRejection::Uncertain { .. })
        ));
        assert!(matches!(
            std_of(50.0, &strict),
            MinorAxisOutcome::Estimated(_)
        ));
        // Major axis parallel to the baseline: both stereo planes coincide.
        let l = Vector3::x();
        let m = Vector3::new(0.0, 0.6, 0.8);
        let c2 = Point3::new(0.0, 1.2, 0.2);
        let [ol, or] = disc_obs(&views, &c2, &l, &m, 0.08, 0.035);
        let Ok(rec) = reconstruct_axis(&views, &ol, &or, &cfg) else {
            panic!()
        };
        assert!(
            matches!(
                rec.minor,
                MinorAxisOutcome::Rejected(MinorRejection::StereoPlanesParallel { .. })
            ),
            "{:?}",
            rec.minor
        );
        // Nearly circular.
        let (l, m, _) = frame(20.0);
        let [ol, or] = disc_obs(&views, &c, &l, &m, 0.05, 0.049);
        let Ok(rec) = reconstruct_axis(&views, &ol, &or, &cfg) else {
            panic!()
        };
        assert!(
            matches!(
                rec.minor,
                MinorAxisOutcome::Rejected(MinorRejection::NearlyCircular { .. })
            ),
            "{:?}",
            rec.minor
        );
        // A rod: too thin.
        let (l, m, _) = frame(30.0);
        let [ol, or] = disc_obs(&views, &c, &l, &m, 0.08, 0.002);
        let Ok(rec) = reconstruct_axis(&views, &ol, &or, &cfg) else {
            panic!()
        };
        assert!(matches!(
            rec.minor,
            MinorAxisOutcome::Rejected(MinorRejection::TooThin { .. })
        ));
        // Views that no single flat ellipse explains (right image rotated by 25° about its
        // centre; any width ratio alone could be explained by a tilt) are not accepted. With
        // eight free parameters the fit can absorb much of it, so the rejection may come
        // from the ambiguity test rather than the residual.
        let (l, m, _) = frame(40.0);
        let [ol, mut or] = disc_obs(&views, &c, &l, &m, 0.08, 0.035);
        let mid = nalgebra::center(&or.major[0], &or.major[1]);
        let rot = nalgebra::Rotation2::new(25f64.to_radians());
        let turn = |p: &mut Point2<f64>| *p = mid + rot * (*p - mid);
        or.major.iter_mut().for_each(turn);
        if let Some(mn) = &mut or.minor {
            mn.iter_mut().for_each(turn);
        }
        let Ok(rec) = reconstruct_axis(&views, &ol, &or, &cfg) else {
            panic!()
        };
        assert!(
            matches!(rec.minor, MinorAxisOutcome::Rejected(_)),
            "{:?}",
            rec.minor
        );
    }

    /// Endpoint noise 0.5 px on a tilted disc: the predicted tilt std matches the scatter,
    /// and how often the mirror solution wins is printed.
    #[test]
    fn minor_axis_under_noise() {
        let views = rig(&[0.0, -0.2, 0.0, -0.2]);
        let c = Point3::new(0.0, 1.2, -0.25);
        let (l, m, n) = frame(45.0);
        let clean = disc_obs(&views, &c, &l, &m, 0.08, 0.035);
        let mut rng = XorShift64::new(99);
        let (mut errs, mut predicted, mut gross, mut rejected) = (vec![], vec![], 0, 0);
        let trials = 30;
        for _ in 0..trials {
            let mut obs = clean;
            for o in &mut obs {
                let mut jitter = |p: &mut Point2<f64>| {
                    p.x += 0.5 * rng.normal();
                    p.y += 0.5 * rng.normal();
                };
                o.major.iter_mut().for_each(&mut jitter);
                if let Some(mn) = &mut o.minor {
                    mn.iter_mut().for_each(&mut jitter);
                }
            }
            let Ok(rec) = reconstruct_axis(&views, &obs[0], &obs[1], &AxisConfig::default()) else {
                panic!()
            };
            match rec.minor {
                MinorAxisOutcome::Estimated(mi) => {
                    let e = mi.normal.dot(&n).abs().min(1.0).acos().to_degrees();
                    if e > 20.0 {
                        gross += 1;
                    } else {
                        errs.push(e);
                        predicted.push(mi.tilt_std.to_degrees());
                    }
                }
                _ => rejected += 1,
            }
        }
        let rms = (errs.iter().map(|e| e * e).sum::<f64>() / errs.len().max(1) as f64).sqrt();
        let pred = predicted.iter().sum::<f64>() / predicted.len().max(1) as f64;
        println!(
            "disc 45 deg, 0.5 px: {} estimated ({gross} mirror/gross > 20 deg), {rejected} rejected; \
             normal error rms {rms:.2} deg (good ones), predicted tilt std {pred:.2} deg",
            errs.len() + gross
        );
        assert!(errs.len() > trials / 3, "most fits are usable");
        assert!(
            rms < 2.0 * pred + 1.0 && rms > 0.3 * pred,
            "rms {rms} vs predicted {pred}"
        );
    }

    #[test]
    fn invalid_inputs() {
        let views = rig(&[0.0; 4]);
        let bad = EllipseObservation {
            major: [Point2::new(f64::NAN, 0.0), Point2::new(1.0, 1.0)],
            minor: None,
        };
        assert!(reconstruct_axis(&views, &bad, &bad, &AxisConfig::default()).is_err());
        let a = Point3::new(0.0, 1.0, 0.0);
        let [l, r] = segment_obs(&views, &a, &a);
        assert!(matches!(
            reconstruct_axis(&views, &l, &r, &AxisConfig::default()),
            Err(GeometryError::DegenerateAxis)
        ));
        let _ = project(&views.left.projection(), &a);
    }
}
