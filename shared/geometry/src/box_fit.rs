//! A box lying on a face on the support, fitted to both views' blob moments.
//!
//! A lying cylinder's silhouette is symmetric about the image of its axis, so its blob's
//! major axis is that image. A box's is not: its image is the convex hull of its eight
//! projected corners (a perspective map keeps the hull of a convex body in front of the
//! camera), a hexagon of the top face, one or two sides and an end face, whose principal
//! axis turns off the long edge by the end face and the width, the more the shorter the
//! box (measured: an 8.5 cm box 42° from the line of sight read 17° off as a cylinder).
//! So the box itself is fitted: its centre on the support (a lying box's centre is half
//! its height above it), its turn about the normal and its three sizes, six unknowns,
//! against each view's blob centroid and second moments (ten numbers), by
//! Levenberg–Marquardt on the hull's closed-form area moments. The long edge is the
//! axis.
//!
//! Hand-written: the model (a hull's moments) is this crate's, and the problem is six
//! parameters, too small and too specific to bring in an optimisation crate for.

use crate::camera::CameraView;
use crate::silhouette::{convex_hull, polygon_covariance};
use crate::triangulate::project;
use nalgebra::{Matrix2, Point2, Point3, SMatrix, SVector, Unit, Vector3};

/// One view's blob: centroid and central second moments (px, px²).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlobMoments {
    pub centroid: Point2<f64>,
    pub covariance: Matrix2<f64>,
}

impl BlobMoments {
    /// From a blob's major-axis direction (any length) and its full axis lengths, each
    /// four standard deviations (OpenCV's CAMSHIFT box).
    pub fn from_axes(centroid: Point2<f64>, major_dir: [f64; 2], major: f64, minor: f64) -> Self {
        let d = nalgebra::Vector2::new(major_dir[0], major_dir[1]);
        let d = d.try_normalize(1e-12).unwrap_or(nalgebra::Vector2::x());
        let n = nalgebra::Vector2::new(-d.y, d.x);
        let (a, b) = ((major / 4.0).powi(2), (minor / 4.0).powi(2));
        BlobMoments {
            centroid,
            covariance: d * d.transpose() * a + n * n.transpose() * b,
        }
    }
}

/// A box resting on a face: its centre, its long axis (level when it lies, the
/// support's normal when it stands) and its sizes (m): along the axis and the two
/// across it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LyingBox {
    pub centre: Point3<f64>,
    pub axis: Unit<Vector3<f64>>,
    /// Its longest side is upright.
    pub standing: bool,
    pub length: f64,
    pub width: f64,
    pub height: f64,
    /// RMS of the fit's residuals (px).
    pub residual_px: f64,
}

/// The support the box lies on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Support {
    pub point: Point3<f64>,
    pub normal: Unit<Vector3<f64>>,
}

/// A fit whose RMS residual is above this (px) is not of a box lying here.
pub const MAX_RESIDUAL_PX: f64 = 2.0;

const N: usize = 6;
const R: usize = 10;
type Params = SVector<f64, N>;

struct Problem<'a> {
    views: [&'a CameraView; 2],
    blobs: [BlobMoments; 2],
    support: Support,
    /// Two level directions spanning the support plane.
    e: [Vector3<f64>; 2],
    origin: Point3<f64>,
}

impl Problem<'_> {
    /// Params: offsets along e (m), yaw from e[0] (rad), ln length, ln width, ln height.
    fn shape(&self, x: &Params) -> (Point3<f64>, Vector3<f64>, [f64; 3]) {
        let up = self.support.normal.into_inner();
        let axis = self.e[0] * x[2].cos() + self.e[1] * x[2].sin();
        let sizes = [x[3].exp(), x[4].exp(), x[5].exp()];
        let centre = self.origin + self.e[0] * x[0] + self.e[1] * x[1] + up * (0.5 * sizes[2]);
        (centre, axis, sizes)
    }

    fn residuals(&self, x: &Params) -> Option<SVector<f64, R>> {
        let (c, a, [l, w, h]) = self.shape(x);
        let up = self.support.normal.into_inner();
        let across = up.cross(&a);
        let mut r = SVector::<f64, R>::zeros();
        for (v, (view, blob)) in self.views.iter().zip(&self.blobs).enumerate() {
            let proj = view.projection();
            let mut corners = Vec::with_capacity(8);
            for i in 0..8 {
                let s = |bit: usize| if i & bit == 0 { -0.5 } else { 0.5 };
                let p = c + a * (s(1) * l) + across * (s(2) * w) + up * (s(4) * h);
                corners.push(project(&proj, &p)?);
            }
            let (centroid, cov) = polygon_covariance(&convex_hull(corners))?;
            // Second moments on the scale of a standard deviation: a change of one
            // pixel in the blob's spread is about a pixel of residual.
            let scale = 2.0 * (0.5 * blob.covariance.trace()).max(1e-6).sqrt();
            let d = (cov - blob.covariance) / scale;
            let dc = centroid - blob.centroid;
            let o = 5 * v;
            r[o] = dc.x;
            r[o + 1] = dc.y;
            r[o + 2] = d[(0, 0)];
            r[o + 3] = d[(1, 1)];
            r[o + 4] = std::f64::consts::SQRT_2 * d[(0, 1)];
        }
        r.iter().all(|v| v.is_finite()).then_some(r)
    }

    fn cost(&self, x: &Params) -> f64 {
        self.residuals(x)
            .map_or(f64::INFINITY, |r| r.norm_squared())
    }

    /// Levenberg–Marquardt from `x` (numeric Jacobian): (params, cost).
    fn solve(&self, mut x: Params) -> (Params, f64) {
        const STEP: [f64; N] = [1e-4, 1e-4, 1e-4, 1e-4, 1e-4, 1e-4];
        let mut cost = self.cost(&x);
        let mut mu = 1e-3;
        for _ in 0..40 {
            let Some(r0) = self.residuals(&x) else { break };
            let mut j = SMatrix::<f64, R, N>::zeros();
            for k in 0..N {
                let (mut xp, mut xm) = (x, x);
                xp[k] += STEP[k];
                xm[k] -= STEP[k];
                let (Some(rp), Some(rm)) = (self.residuals(&xp), self.residuals(&xm)) else {
                    return (x, cost);
                };
                j.set_column(k, &((rp - rm) / (2.0 * STEP[k])));
            }
            let jtj = j.transpose() * j;
            let g = j.transpose() * r0;
            let mut improved = false;
            for _ in 0..8 {
                let damped = jtj + SMatrix::<f64, N, N>::from_diagonal(&jtj.diagonal()) * mu;
                let Some(dx) = damped.lu().solve(&(-g)) else {
                    mu *= 10.0;
                    continue;
                };
                let y = x + dx;
                let c = self.cost(&y);
                if c < cost {
                    let small = dx.norm() < 1e-7;
                    (x, cost, mu) = (y, c, (mu * 0.3).max(1e-9));
                    improved = true;
                    if small {
                        return (x, cost);
                    }
                    break;
                }
                mu *= 10.0;
            }
            if !improved {
                break;
            }
        }
        (x, cost)
    }
}

/// The box resting on a face of the support that images as `blobs` in `views`,
/// started from a centre, an axis, a length and a thickness (m) — a cylinder's estimate
/// will do: lying along the axis's level direction and turned a quarter from it (a box
/// nearly as wide as long), and standing, turned an eighth too; the best fit is kept,
/// its longest side the axis. `None` when no start converges to a fit within
/// [`MAX_RESIDUAL_PX`].
pub fn fit_lying_box(
    views: [&CameraView; 2],
    blobs: [BlobMoments; 2],
    support: &Support,
    centre: &Point3<f64>,
    axis: &Unit<Vector3<f64>>,
    [length, thickness]: [f64; 2],
) -> Option<LyingBox> {
    let up = support.normal.into_inner();
    let any = if up.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    // A standing estimate has no level direction of its own: any will do.
    let level = Unit::try_new(axis.into_inner() - up * up.dot(axis), 0.05)
        .unwrap_or_else(|| Unit::new_normalize(up.cross(&any)));
    let e0 = level.into_inner();
    let e = [e0, up.cross(&e0)];
    let origin = centre - up * up.dot(&(centre - support.point));
    let p = Problem {
        views,
        blobs,
        support: *support,
        e,
        origin,
    };
    let ln = |v: f64| v.clamp(0.005, 1.0).ln();
    let (l, d) = (length, thickness);
    let q = std::f64::consts::FRAC_PI_4;
    let starts = [
        Params::from([0.0, 0.0, 0.0, ln(l), ln(d), ln(d)]),
        Params::from([0.0, 0.0, 2.0 * q, ln(d), ln(l), ln(d)]),
        Params::from([0.0, 0.0, 0.0, ln(d), ln(d), ln(l)]),
        Params::from([0.0, 0.0, q, ln(d), ln(d), ln(l)]),
    ];
    let (x, cost) = starts
        .iter()
        .map(|s| p.solve(*s))
        .min_by(|a, b| a.1.total_cmp(&b.1))?;
    let residual_px = (cost / R as f64).sqrt();
    if !(residual_px <= MAX_RESIDUAL_PX) {
        return None;
    }
    let (c, a, [along, across, height]) = p.shape(&x);
    let (axis, standing, length, width, height) = if height > along.max(across) {
        (up, true, height, along.max(across), along.min(across))
    } else if across > along {
        (up.cross(&a), false, across, along, height)
    } else {
        (a, false, along, across, height)
    };
    Some(LyingBox {
        centre: c,
        axis: Unit::new_normalize(axis),
        standing,
        length,
        width,
        height,
        residual_px,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::camera::Intrinsics;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};

    /// A camera at (x, 0, 0) looking along +y and 15° down, image y down.
    fn view(x: f64) -> CameraView {
        let level =
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), -std::f64::consts::FRAC_PI_2);
        let down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), -15f64.to_radians());
        CameraView {
            intrinsics: Intrinsics {
                fx: 600.0,
                fy: 600.0,
                cx: 320.0,
                cy: 240.0,
                width: 640,
                height: 480,
            },
            world_from_camera: Isometry3::from_parts(Translation3::new(x, 0.0, 0.0), down * level),
        }
    }

    fn support() -> Support {
        Support {
            point: Point3::new(0.0, 1.4, -0.35),
            normal: Vector3::z_axis(),
        }
    }

    /// The true box's blobs: its hull's moments in each view (`side`: a level side's
    /// direction, for a standing box).
    fn blobs(views: [&CameraView; 2], b: &LyingBox, side: Vector3<f64>) -> [BlobMoments; 2] {
        let (e1, e2) = if b.standing {
            (side, Vector3::z().cross(&side))
        } else {
            (Vector3::z().cross(&b.axis), Vector3::z())
        };
        views.map(|v| {
            let proj = v.projection();
            let corners = (0..8)
                .map(|i| {
                    let s = |bit: usize| if i & bit == 0 { -0.5 } else { 0.5 };
                    let p = b.centre
                        + b.axis.into_inner() * (s(1) * b.length)
                        + e1 * (s(2) * b.width)
                        + e2 * (s(4) * b.height);
                    project(&proj, &p).unwrap()
                })
                .collect();
            let (centroid, covariance) = polygon_covariance(&convex_hull(corners)).unwrap();
            BlobMoments {
                centroid,
                covariance,
            }
        })
    }

    fn yaw(deg: f64) -> Unit<Vector3<f64>> {
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), deg.to_radians()) * Vector3::x_axis()
    }

    #[test]
    fn a_short_box_turned_toward_the_cameras_is_found_from_a_start_17_degrees_off() {
        // Seed 11 scene 69's box: 8.5 x 5.7 x 4.8 cm, its axis 42 deg from the sight line.
        let (l, r) = (view(-0.16), view(0.16));
        let truth = LyingBox {
            centre: Point3::new(0.3, 1.35, -0.35 + 0.024),
            axis: yaw(110.0),
            standing: false,
            length: 0.085,
            width: 0.057,
            height: 0.048,
            residual_px: 0.0,
        };
        let seen = blobs([&l, &r], &truth, Vector3::x());
        let start = Point3::new(0.31, 1.37, -0.32);
        let f =
            fit_lying_box([&l, &r], seen, &support(), &start, &yaw(93.0), [0.09, 0.05]).unwrap();
        let off = f.axis.dot(&truth.axis).abs().min(1.0).acos().to_degrees();
        assert!(off < 0.5, "axis {off} deg off");
        assert!((f.centre - truth.centre).norm() < 0.002);
        assert!((f.length - 0.085).abs() < 0.003 && (f.width - 0.057).abs() < 0.003);
        assert!(f.residual_px < 0.05);
    }

    #[test]
    fn a_squat_standing_box_read_as_leaning_is_found_standing() {
        // Seed 23 scene 59's box: 4.1 x 5.4 x 9.7 cm standing, read 10.6 deg off.
        let (l, r) = (view(-0.16), view(0.16));
        let truth = LyingBox {
            centre: Point3::new(-0.1, 1.3, -0.35 + 0.0485),
            axis: Vector3::z_axis(),
            standing: true,
            length: 0.097,
            width: 0.054,
            height: 0.041,
            residual_px: 0.0,
        };
        let side = yaw(174.0).into_inner();
        let seen = blobs([&l, &r], &truth, side);
        let leaning = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 0.18) * Vector3::z_axis();
        let start = Point3::new(-0.095, 1.31, -0.31);
        let f = fit_lying_box([&l, &r], seen, &support(), &start, &leaning, [0.1, 0.05]).unwrap();
        assert!(f.standing);
        assert_eq!(f.axis, Vector3::z_axis());
        assert!(
            (f.centre - truth.centre).norm() < 0.002,
            "{}",
            (f.centre - truth.centre).norm()
        );
        assert!((f.length - 0.097).abs() < 0.003);
    }

    #[test]
    fn a_blob_that_no_lying_box_makes_is_not_fitted() {
        let (l, r) = (view(-0.16), view(0.16));
        let c = Point3::new(0.0, 1.3, -0.32);
        // One view sees a tall thin blob, the other a wide flat one: no box resting on
        // the table images as both.
        let blob = |v: &CameraView, dir: [f64; 2]| {
            BlobMoments::from_axes(v.project(&c).unwrap(), dir, 120.0, 20.0)
        };
        let seen = [blob(&l, [0.0, 1.0]), blob(&r, [1.0, 0.0])];
        let f = fit_lying_box([&l, &r], seen, &support(), &c, &yaw(0.0), [0.1, 0.04]);
        assert!(f.is_none(), "{f:?}");
    }
}
