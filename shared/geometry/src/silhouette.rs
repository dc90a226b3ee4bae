//! Where a cylinder's silhouette has its centroid, and the centre triangulated from
//! centroids corrected by it.
//!
//! A blob's centroid is the centre of its image *area*, not the image of the body's
//! centre: under perspective the nearer end shows larger, and an end cap shows on one
//! side only. The two cameras see this differently, so the disparity of the centroids
//! is biased — about a pixel for a cylinder turned across the sight line well off the
//! optical axis, i.e. a centimetre of depth at 1.5 m. The image of a solid cylinder is
//! exactly the convex hull of the images of its two end discs (a perspective map keeps
//! convex hulls of bodies in front of the camera), so its area centroid is computed
//! from the hull of the projected end circles, and the offset from the projected centre
//! is taken off each measured centroid before triangulating again.

use crate::camera::CameraView;
use crate::triangulate::{Observation, project, triangulate_linear};
use nalgebra::{Point2, Point3, Unit, Vector3};

/// Points per end circle.
const CIRCLE_POINTS: usize = 32;

/// A solid cylinder: centre, unit axis, full length and diameter (m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cylinder {
    pub centre: Point3<f64>,
    pub axis: Unit<Vector3<f64>>,
    pub length: f64,
    pub diameter: f64,
}

/// The area centroid of the cylinder's image (px); `None` when part of it is behind the
/// camera or the image is degenerate.
pub fn image_centroid(view: &CameraView, c: &Cylinder) -> Option<Point2<f64>> {
    image_moments(view, c).map(|m| m.centroid)
}

/// A filled region's area centroid and the standard deviation along its major axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageMoments {
    pub centroid: Point2<f64>,
    pub major_std: f64,
}

/// The area moments of the cylinder's image; `None` when part of it is behind the
/// camera or the image is degenerate.
pub fn image_moments(view: &CameraView, c: &Cylinder) -> Option<ImageMoments> {
    polygon_moments(&convex_hull(outline(view, c)?))
}

/// The length whose image in `view` has the major-axis std `major_std` (px), the rest
/// of `c` kept, between 1 mm and 1 m (the std grows with the length): regula falsi
/// with the Illinois step, to 0.01 px or 0.1 mm (a handful of evaluations, where
/// bisection takes twenty). `None` when no length in that range matches (the view sees
/// the cylinder end-on, or the blob is not of this cylinder).
pub fn length_for_major_std(view: &CameraView, c: &Cylinder, major_std: f64) -> Option<f64> {
    let f = |l: f64| {
        image_moments(view, &Cylinder { length: l, ..*c }).map(|m| m.major_std - major_std)
    };
    let (mut lo, mut hi) = (0.001, 1.0);
    let (mut flo, mut fhi) = (f(lo)?, f(hi)?);
    // Too little growth over the range: end-on, the length is not seen.
    if !(flo < 0.0 && fhi > 0.0) || fhi - flo < (flo + major_std) {
        return None;
    }
    let mut last_side = 0i8;
    for _ in 0..30 {
        let l = hi - fhi * (hi - lo) / (fhi - flo);
        let fl = f(l)?;
        if fl.abs() < 0.01 || hi - lo < 1e-4 {
            return Some(l);
        }
        if fl < 0.0 {
            (lo, flo) = (l, fl);
            if last_side == -1 {
                fhi *= 0.5;
            }
            last_side = -1;
        } else {
            (hi, fhi) = (l, fl);
            if last_side == 1 {
                flo *= 0.5;
            }
            last_side = 1;
        }
    }
    Some(0.5 * (lo + hi))
}

/// The images of the two end circles.
fn outline(view: &CameraView, c: &Cylinder) -> Option<Vec<Point2<f64>>> {
    let a = c.axis.into_inner();
    let e1 = a
        .cross(&Vector3::x())
        .try_normalize(1e-6)
        .or_else(|| a.cross(&Vector3::y()).try_normalize(1e-6))?;
    let e2 = a.cross(&e1);
    let r = 0.5 * c.diameter;
    let proj = view.projection();
    let mut pts = Vec::with_capacity(2 * CIRCLE_POINTS);
    for end in [-0.5, 0.5] {
        let o = c.centre + a * (end * c.length);
        for k in 0..CIRCLE_POINTS {
            let t = std::f64::consts::TAU * k as f64 / CIRCLE_POINTS as f64;
            pts.push(project(&proj, &(o + (e1 * t.cos() + e2 * t.sin()) * r))?);
        }
    }
    Some(pts)
}

/// The convex hull, counter-clockwise (Andrew's monotone chain).
pub(crate) fn convex_hull(mut p: Vec<Point2<f64>>) -> Vec<Point2<f64>> {
    p.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
    p.dedup();
    if p.len() < 3 {
        return p;
    }
    let cross = |o: &Point2<f64>, a: &Point2<f64>, b: &Point2<f64>| {
        (a.x - o.x) * (b.y - o.y) - (a.y - o.y) * (b.x - o.x)
    };
    let mut hull: Vec<Point2<f64>> = Vec::with_capacity(p.len() + 1);
    for pass in 0..2 {
        let start = hull.len();
        let it: Box<dyn Iterator<Item = &Point2<f64>>> = if pass == 0 {
            Box::new(p.iter())
        } else {
            Box::new(p.iter().rev())
        };
        for q in it {
            while hull.len() >= start + 2
                && cross(&hull[hull.len() - 2], &hull[hull.len() - 1], q) <= 0.0
            {
                hull.pop();
            }
            hull.push(*q);
        }
        hull.pop();
    }
    hull
}

/// The area moments of a simple polygon; `None` for zero area.
fn polygon_moments(p: &[Point2<f64>]) -> Option<ImageMoments> {
    let (centroid, m) = polygon_covariance(p)?;
    let (mxx, myy, mxy) = (m[(0, 0)], m[(1, 1)], m[(0, 1)]);
    let major = 0.5 * (mxx + myy) + (0.25 * (mxx - myy).powi(2) + mxy * mxy).sqrt();
    Some(ImageMoments {
        centroid,
        major_std: major.max(0.0).sqrt(),
    })
}

/// A simple polygon's area centroid and central second moments per unit area (Green's
/// theorem over its edges, taken about its first vertex for precision); `None` for zero
/// area.
pub(crate) fn polygon_covariance(
    p: &[Point2<f64>],
) -> Option<(Point2<f64>, nalgebra::Matrix2<f64>)> {
    let o = *p.first()?;
    let (mut a2, mut sx, mut sy, mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for (i, u) in p.iter().enumerate() {
        let (u, v) = (u - o, p[(i + 1) % p.len()] - o);
        let w = u.x * v.y - v.x * u.y;
        a2 += w;
        sx += (u.x + v.x) * w;
        sy += (u.y + v.y) * w;
        sxx += (u.x * u.x + u.x * v.x + v.x * v.x) * w;
        syy += (u.y * u.y + u.y * v.y + v.y * v.y) * w;
        sxy += (u.x * v.y + 2.0 * u.x * u.y + 2.0 * v.x * v.y + v.x * u.y) * w;
    }
    if a2.abs() <= 1e-12 {
        return None;
    }
    let (cx, cy) = (sx / (3.0 * a2), sy / (3.0 * a2));
    // Central second moments per unit area.
    let mxx = sxx / (6.0 * a2) - cx * cx;
    let myy = syy / (6.0 * a2) - cy * cy;
    let mxy = sxy / (12.0 * a2) - cx * cy;
    Some((
        Point2::new(o.x + cx, o.y + cy),
        nalgebra::Matrix2::new(mxx, mxy, mxy, myy),
    ))
}

/// The cylinder's centre from the two measured blob centroids, each corrected by the
/// model's offset of its image centroid from its projected centre (`c` is the first
/// estimate; its centre is replaced). Twice, as the offsets depend on the centre a
/// little. `None` when the model cannot be imaged.
pub fn corrected_centre(
    views: [&CameraView; 2],
    centroids: [Point2<f64>; 2],
    c: &Cylinder,
) -> Option<Point3<f64>> {
    let mut centre = c.centre;
    for _ in 0..2 {
        let model = Cylinder { centre, ..*c };
        let mut obs = Vec::with_capacity(2);
        for (v, m) in views.iter().zip(centroids) {
            let offset = image_centroid(v, &model)? - v.project(&centre)?;
            obs.push(Observation {
                projection: v.projection(),
                pixel: m - offset,
            });
        }
        centre = triangulate_linear(&obs).ok()?.point;
    }
    Some(centre)
}

#[cfg(test)]
mod tests_support {
    use super::*;
    use crate::camera::Intrinsics;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};

    pub(super) fn view(x: f64) -> CameraView {
        // Looking along +y from (x, 0, 0), image x to the right, y down.
        let rot = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), -std::f64::consts::FRAC_PI_2);
        CameraView {
            intrinsics: Intrinsics {
                fx: 525.0,
                fy: 525.0,
                cx: 320.0,
                cy: 240.0,
                width: 640,
                height: 480,
            },
            world_from_camera: Isometry3::from_parts(Translation3::new(x, 0.0, 0.0), rot),
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::tests_support::view;
    use super::*;

    #[test]
    fn a_square_hull_and_its_centroid() {
        let p = [
            (0.0, 0.0),
            (2.0, 0.0),
            (2.0, 2.0),
            (0.0, 2.0),
            (1.0, 1.0),
            (0.5, 1.5),
        ]
        .map(|(x, y)| Point2::new(x, y));
        let h = convex_hull(p.to_vec());
        assert_eq!(h.len(), 4);
        let m = polygon_moments(&h).unwrap();
        assert!((m.centroid - Point2::new(1.0, 1.0)).norm() < 1e-12);
        // A 2 × 2 square: variance 4/12 along any axis.
        assert!(
            (m.major_std - (4.0f64 / 12.0).sqrt()).abs() < 1e-12,
            "{m:?}"
        );
        // A 4 × 1 rectangle, off the origin.
        let r = [(5.0, 5.0), (9.0, 5.0), (9.0, 6.0), (5.0, 6.0)].map(|(x, y)| Point2::new(x, y));
        let m = polygon_moments(&r).unwrap();
        assert!((m.centroid - Point2::new(7.0, 5.5)).norm() < 1e-12);
        assert!(
            (m.major_std - (16.0f64 / 12.0).sqrt()).abs() < 1e-12,
            "{m:?}"
        );
    }

    #[test]
    fn a_cylinder_facing_the_camera_squarely_has_its_centroid_at_its_centre() {
        let v = view(0.0);
        // Centred on the optical axis, axis across the sight line: symmetric image.
        let c = Cylinder {
            centre: Point3::new(0.0, 1.5, 0.0),
            axis: Vector3::x_axis(),
            length: 0.15,
            diameter: 0.04,
        };
        let m = image_centroid(&v, &c).unwrap();
        assert!((m - v.project(&c.centre).unwrap()).norm() < 1e-9);
    }

    #[test]
    fn off_axis_the_nearer_end_pulls_the_centroid_and_the_correction_undoes_it() {
        let (l, r) = (view(-0.16), view(0.16));
        // Well to the right and turned toward the head: the near end shows larger.
        let c = Cylinder {
            centre: Point3::new(0.6, 1.4, -0.3),
            axis: Unit::new_normalize(Vector3::new(0.4, 0.9, 0.0)),
            length: 0.17,
            diameter: 0.047,
        };
        let ml = image_centroid(&l, &c).unwrap();
        let mr = image_centroid(&r, &c).unwrap();
        let bias = |m: Point2<f64>, v: &CameraView| (m - v.project(&c.centre).unwrap()).norm();
        assert!(
            bias(ml, &l) > 0.3 && bias(mr, &r) > 0.3,
            "{} {}",
            bias(ml, &l),
            bias(mr, &r)
        );
        // Triangulating the raw centroids misses the centre; corrected, it is found
        // from a first estimate 2 cm off.
        let raw = triangulate_linear(&[
            Observation {
                projection: l.projection(),
                pixel: ml,
            },
            Observation {
                projection: r.projection(),
                pixel: mr,
            },
        ])
        .unwrap()
        .point;
        let first = Cylinder {
            centre: raw + Vector3::new(0.01, 0.015, 0.0),
            ..c
        };
        let fixed = corrected_centre([&l, &r], [ml, mr], &first).unwrap();
        assert!(
            (raw - c.centre).norm() > 0.003,
            "{}",
            (raw - c.centre).norm()
        );
        assert!(
            (fixed - c.centre).norm() < 0.0005,
            "{}",
            (fixed - c.centre).norm()
        );
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod length_tests {
    use super::tests_support::view;
    use super::*;

    #[test]
    fn the_length_is_found_from_the_major_std_and_not_when_seen_end_on() {
        let v = view(0.0);
        let c = Cylinder {
            centre: Point3::new(0.1, 1.4, -0.3),
            axis: Unit::new_normalize(Vector3::new(1.0, 0.3, 0.0)),
            length: 0.15,
            diameter: 0.04,
        };
        let s = image_moments(&v, &c).unwrap().major_std;
        let l = length_for_major_std(&v, &c, s).unwrap();
        assert!((l - 0.15).abs() < 1e-4, "{l}");
        let end_on = Cylinder {
            axis: Unit::new_normalize(c.centre.coords),
            ..c
        };
        let s = image_moments(&v, &end_on).unwrap().major_std;
        assert_eq!(length_for_major_std(&v, &end_on, s), None);
    }
}
