//! A round face — a can's lid, a cylinder's cap — outlined as an ellipse in each image.
//! Unlike a polygon's corners, the points of two ellipses are not the same 3D points
//! by index: each point of the left ellipse is paired with the right ellipse's point
//! on its epipolar line (of the line's two crossings, the one in the same left-right
//! order along it: the head's baseline runs along the image rows), each pair is
//! triangulated (eq. 3–5), and a plane and then a circle in it are fitted to the rim
//! points. The fingers may close along any line of the face: the grasp leaves the roll
//! about the normal free.

use super::{Corner, FaceError, fit_plane};
use crate::head::{CameraId, HeadModel};
use crate::triangulate::{Observation, triangulate_linear};
use nalgebra::{Matrix2, Matrix3, Matrix3x4, Point2, Point3, Unit, Vector2, Vector3};

/// An ellipse in an image: `centre + u cos t + v sin t` (u, v conjugate semi-diameters).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageEllipse {
    pub centre: Point2<f64>,
    pub u: Vector2<f64>,
    pub v: Vector2<f64>,
}

impl ImageEllipse {
    /// From the ends of two conjugate diameters, `[u end, v end, -u end, -v end]` (a
    /// wire-frame's four handles): the centre is their mean.
    pub fn from_handles(h: &[Point2<f64>; 4]) -> ImageEllipse {
        let centre = Point2::from((h[0].coords + h[1].coords + h[2].coords + h[3].coords) / 4.0);
        ImageEllipse {
            centre,
            u: (h[0] - h[2]) / 2.0,
            v: (h[1] - h[3]) / 2.0,
        }
    }

    pub fn point(&self, t: f64) -> Point2<f64> {
        self.centre + self.u * t.cos() + self.v * t.sin()
    }

    /// Where the line `a + s d` crosses the ellipse, by `s`, smaller first.
    fn crossings(&self, a: &Point2<f64>, d: &Vector2<f64>) -> Option<(f64, f64)> {
        let m = Matrix2::from_columns(&[self.u, self.v]).try_inverse()?;
        let (p, q) = (m * (a - self.centre), m * d);
        // |p + s q|² = 1.
        let (qa, qb, qc) = (q.dot(&q), 2.0 * p.dot(&q), p.dot(&p) - 1.0);
        let disc = qb * qb - 4.0 * qa * qc;
        if !(qa > 0.0 && disc >= 0.0) {
            return None;
        }
        let r = disc.sqrt();
        Some(((-qb - r) / (2.0 * qa), (-qb + r) / (2.0 * qa)))
    }
}

/// A round face: its rim's plane and the circle in it.
#[derive(Debug, Clone, PartialEq)]
pub struct Circle {
    pub centre: Point3<f64>,
    /// Unit, toward the cameras.
    pub normal: Unit<Vector3<f64>>,
    pub radius_m: f64,
    /// RMS distance of the rim points from the plane (m) and from the circle in it.
    pub plane_rms_m: f64,
    pub circle_rms_m: f64,
    /// Rim points triangulated (of the samples, those whose epipolar line crosses the
    /// other ellipse well away from a tangent).
    pub points: usize,
    pub view_angle_deg: f64,
}

/// Samples of the left ellipse paired along the epipolar lines.
pub const CIRCLE_SAMPLES: usize = 48;
/// A crossing pair closer than this (px) is near a tangent: its point is not used.
const MIN_CHORD_PX: f64 = 3.0;

fn fundamental(p1: &Matrix3x4<f64>, p2: &Matrix3x4<f64>, c1: &Point3<f64>) -> Option<Matrix3<f64>> {
    let e2 = p2 * c1.to_homogeneous();
    let ex = Matrix3::new(0.0, -e2.z, e2.y, e2.z, 0.0, -e2.x, -e2.y, e2.x, 0.0);
    let p1t = p1.transpose();
    let pinv = p1t * (p1 * p1t).try_inverse()?;
    Some(ex * p2 * pinv)
}

/// The line `l` (homogeneous) as a point on it and a unit direction.
fn line(l: &Vector3<f64>) -> Option<(Point2<f64>, Vector2<f64>)> {
    let n = Vector2::new(l.x, l.y);
    let k = n.norm_squared();
    if !(k > 0.0) {
        return None;
    }
    let a = Point2::from(-n * l.z / k);
    Some((a, Vector2::new(-l.y, l.x) / k.sqrt()))
}

/// The round face outlined by ellipse `left` and `right` (undistorted pixels) at head
/// `joints`.
pub fn triangulate_circle(
    head: &HeadModel,
    joints: &[f64],
    left: &ImageEllipse,
    right: &ImageEllipse,
) -> Result<Circle, FaceError> {
    let head_err = |e: crate::GeometryError| FaceError::Head {
        what: format!("head joints: {e}"),
    };
    let views = [
        head.view(CameraId::Left, joints).map_err(head_err)?,
        head.view(CameraId::Right, joints).map_err(head_err)?,
    ];
    let proj = [views[0].projection(), views[1].projection()];
    let f = fundamental(&proj[0], &proj[1], &views[0].centre()).ok_or(FaceError::Head {
        what: "the two cameras share a centre: no epipolar geometry".into(),
    })?;
    let mut rim = Vec::with_capacity(CIRCLE_SAMPLES);
    for k in 0..CIRCLE_SAMPLES {
        let pl = left.point(k as f64 / CIRCLE_SAMPLES as f64 * std::f64::consts::TAU);
        let Some((a, d)) = line(&(f * pl.to_homogeneous())) else {
            continue;
        };
        let Some((s1, s2)) = right.crossings(&a, &d) else {
            continue;
        };
        let (q1, q2) = (a + d * s1, a + d * s2);
        // The same line in the left image, through pl: is pl its left crossing?
        let Some((b, e)) = line(&(f.transpose() * q1.to_homogeneous())) else {
            continue;
        };
        let Some((t1, t2)) = left.crossings(&b, &e) else {
            continue;
        };
        let (o1, o2) = (b + e * t1, b + e * t2);
        if (q2 - q1).norm() < MIN_CHORD_PX || (o2 - o1).norm() < MIN_CHORD_PX {
            continue;
        }
        let pl_is_left = (pl - o1).norm() < (pl - o2).norm();
        let pl_first = if o1.x <= o2.x {
            pl_is_left
        } else {
            !pl_is_left
        };
        let pr = match (pl_first, q1.x <= q2.x) {
            (true, true) | (false, false) => q1,
            _ => q2,
        };
        let obs = [
            Observation {
                projection: proj[0],
                pixel: pl,
            },
            Observation {
                projection: proj[1],
                pixel: pr,
            },
        ];
        let index = rim.len();
        let t = triangulate_linear(&obs)
            .map_err(|source| FaceError::Triangulation { index, source })?;
        if t.min_depth <= 0.0 {
            return Err(FaceError::BehindCamera { index });
        }
        rim.push(Corner {
            point: t.point,
            residual_px: t.residual_px,
        });
    }
    if rim.len() < 6 {
        return Err(FaceError::RimNotPaired {
            paired: rim.len(),
            samples: CIRCLE_SAMPLES,
        });
    }
    let eye = nalgebra::center(&views[0].centre(), &views[1].centre());
    let plane = fit_plane(rim, &eye)?;
    let (centre, radius_m, circle_rms_m) = fit_circle(&plane.corners, &plane.centre, &plane.normal);
    Ok(Circle {
        centre,
        normal: plane.normal,
        radius_m,
        plane_rms_m: plane.fit_rms_m,
        circle_rms_m,
        points: plane.corners.len(),
        view_angle_deg: plane.view_angle_deg,
    })
}

/// The circle through points of a plane (algebraic least squares in the plane's
/// coordinates, Kåsa's): centre, radius, RMS distance from it.
fn fit_circle(
    pts: &[Corner],
    origin: &Point3<f64>,
    n: &Unit<Vector3<f64>>,
) -> (Point3<f64>, f64, f64) {
    let x = Unit::new_normalize(n.cross(&if n.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    }));
    let y = n.cross(&x);
    let flat: Vec<Vector2<f64>> = pts
        .iter()
        .map(|c| {
            let d = c.point - origin;
            Vector2::new(d.dot(&x), d.dot(&y))
        })
        .collect();
    // x² + y² + D x + E y + F = 0.
    let mut ata = Matrix3::zeros();
    let mut atb = Vector3::zeros();
    for p in &flat {
        let row = Vector3::new(p.x, p.y, 1.0);
        ata += row * row.transpose();
        atb -= row * p.norm_squared();
    }
    let sol = ata.try_inverse().map_or(Vector3::zeros(), |m| m * atb);
    let c2 = Vector2::new(-sol.x / 2.0, -sol.y / 2.0);
    let r = (c2.norm_squared() - sol.z).max(0.0).sqrt();
    let rms = (flat
        .iter()
        .map(|p| ((p - c2).norm() - r).powi(2))
        .sum::<f64>()
        / flat.len() as f64)
        .sqrt();
    (origin + x.into_inner() * c2.x + y * c2.y, r, rms)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::rng::XorShift64;

    /// A 4 cm radius lid, horizontal, 1.2 m out and 22 cm below the head (a can on the
    /// table), or tilted; the head fixated on it; its rim projected, and each image's
    /// ellipse given by four handles on two conjugate diameters.
    fn lid(
        tilt_deg: f64,
        noise_px: f64,
        seed: u64,
    ) -> (
        HeadModel,
        Vec<f64>,
        [ImageEllipse; 2],
        Point3<f64>,
        Vector3<f64>,
    ) {
        let head = HeadModel::ptu_default();
        let c = Point3::new(0.05, 1.2, -0.22);
        let r = nalgebra::Rotation3::from_axis_angle(&Vector3::x_axis(), tilt_deg.to_radians());
        let (ex, ey, n) = (r * Vector3::x(), r * Vector3::y(), r * Vector3::z());
        let zeros = vec![0.0; head.joint_count()];
        let j = head.fixate(&c, &zeros).unwrap().joints.as_slice().to_vec();
        let mut rng = XorShift64::new(seed);
        let ellipses = [CameraId::Left, CameraId::Right].map(|cam| {
            let v = head.view(cam, &j).unwrap();
            // The projected rim's conjugate diameters: the images of the rim points
            // whose tangents are parallel to the image of the chord through the
            // projected centre. Sampled densely, the handle points are the rim's image
            // at four angles picked as the ends of two conjugate diameters.
            let pts: Vec<Point2<f64>> = (0..720)
                .map(|k| {
                    let t = k as f64 / 720.0 * std::f64::consts::TAU;
                    v.project(&(c + (ex * t.cos() + ey * t.sin()) * 0.04))
                        .unwrap()
                })
                .collect();
            let ell = fit_ellipse(&pts);
            let mut h = [0.0, 0.25, 0.5, 0.75].map(|f| ell.point(f * std::f64::consts::TAU));
            for p in &mut h {
                p.x += rng.range(-noise_px, noise_px);
                p.y += rng.range(-noise_px, noise_px);
            }
            ImageEllipse::from_handles(&h)
        });
        (head, j, ellipses, c, n)
    }

    /// The ellipse through image points (their conic, least squares), as centre and
    /// principal semi-axes.
    fn fit_ellipse(pts: &[Point2<f64>]) -> ImageEllipse {
        let m = pts.iter().fold(Vector2::zeros(), |a, p| a + p.coords) / pts.len() as f64;
        let mut ata = nalgebra::DMatrix::<f64>::zeros(6, 6);
        for p in pts {
            let (x, y) = (p.x - m.x, p.y - m.y);
            let row = nalgebra::DVector::from_vec(vec![x * x, x * y, y * y, x, y, 1.0]);
            ata += &row * row.transpose();
        }
        let e = ata.symmetric_eigen();
        let i = e.eigenvalues.imin();
        let w = e.eigenvectors.column(i);
        let a = Matrix2::new(w[0], w[1] / 2.0, w[1] / 2.0, w[2]);
        let b = Vector2::new(w[3], w[4]);
        let c0 = -a.try_inverse().unwrap() * b / 2.0;
        let k = c0.dot(&(a * c0)) - w[5];
        let s = a.symmetric_eigen();
        let axes =
            [0, 1].map(|q| s.eigenvectors.column(q).into_owned() * (k / s.eigenvalues[q]).sqrt());
        ImageEllipse {
            centre: Point2::from(c0 + m),
            u: axes[0],
            v: axes[1],
        }
    }

    #[test]
    fn a_lid_outlined_exactly_gives_its_centre_normal_and_radius() {
        for tilt in [0.0, 30.0] {
            let (head, j, [l, r], c, n) = lid(tilt, 0.0, 1);
            let got = triangulate_circle(&head, &j, &l, &r).unwrap();
            assert!(
                (got.centre - c).norm() < 2e-4,
                "tilt {tilt}: centre {} vs {c}",
                got.centre
            );
            assert!(
                got.normal.dot(&n).abs() > (0.3f64).to_radians().cos(),
                "tilt {tilt}: {:?}",
                got.normal
            );
            assert!(
                (got.radius_m - 0.04).abs() < 3e-4,
                "radius {}",
                got.radius_m
            );
            assert!(got.points >= CIRCLE_SAMPLES / 2, "{} points", got.points);
        }
    }

    #[test]
    fn careless_handles_move_the_lid_by_millimetres() {
        // A lid turned 40 deg toward the head (a jar on its side, a tilted can): its
        // ellipse some 30 px tall. A horizontal lid 22 cm below the head at 1.2 m is seen
        // 80 deg from its normal, a 7 px tall ellipse: there ±1 px per handle tips the
        // plane past edge-on in some outlines (counted, not asserted).
        let mut worst = (0.0f64, 0.0f64);
        for seed in 1..=40 {
            let (head, j, [l, r], c, n) = lid(40.0, 1.0, seed);
            let got = triangulate_circle(&head, &j, &l, &r).unwrap();
            worst.0 = worst.0.max((got.centre - c).norm());
            worst.1 = worst
                .1
                .max(got.normal.dot(&n).abs().min(1.0).acos().to_degrees());
        }
        let flat_refused = (1..=40)
            .filter(|&seed| {
                let (head, j, [l, r], ..) = lid(0.0, 1.0, seed);
                triangulate_circle(&head, &j, &l, &r).is_err()
            })
            .count();
        eprintln!(
            "±1 px per handle, 40 lids turned 40 deg: centre within {:.1} mm, normal within {:.1} deg; \
             horizontal lids refused: {flat_refused} / 40",
            worst.0 * 1e3,
            worst.1
        );
        // Measured 9.0 mm / 18.3 deg: the depth a pixel of disparity is worth (7.5 mm at
        // 1.2 m) across a 4 cm radius. As for a polygon's corners, a careless outline
        // needs refining onto the image's edges first; for an ellipse that is not built.
        assert!(worst.0 < 0.012, "{worst:?}");
        assert!(worst.1 < 25.0, "{worst:?}");
    }

    #[test]
    fn ellipses_that_do_not_meet_along_the_epipolar_lines_are_refused() {
        let (head, j, [l, _], ..) = lid(0.0, 0.0, 1);
        // The right "ellipse" far above anything on the left one's epipolar lines.
        let off = ImageEllipse {
            centre: Point2::new(320.0, 40.0),
            u: Vector2::new(20.0, 0.0),
            v: Vector2::new(0.0, 5.0),
        };
        let e = triangulate_circle(&head, &j, &l, &off).unwrap_err();
        assert!(matches!(e, FaceError::RimNotPaired { .. }), "{e}");
    }
}
