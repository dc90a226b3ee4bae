//! Where along its axis line each camera sees an elongated object, and the object's
//! extent from both views: a blob cut short by something in front of the object.
//!
//! A blob's centroid is the centre of what the camera sees. When something nearer
//! hides one end of the object in one view, that view's centroid slides toward the end
//! still seen and, triangulated with the other view's, the position is wrong along the
//! axis and, because the slide changes the disparity, in depth too. The image axis
//! *lines* are not moved by a cut across the object, so the 3D axis line still holds:
//! from the two back-projected planes where they meet at a good angle, or, for an
//! object lying on a known support, from each view's plane and the height of the axis
//! above the support (each view alone, however the axis is turned to the baseline).
//! Each view's blob is then an interval along that line (its centroid's ray nearest
//! the line, its length the one whose cylinder silhouette has the blob's spread). Two
//! views of one unhidden object give the same interval; a cut view gives a shorter one
//! at the cut end, and the object covers at least the union. An object standing on the
//! support also reaches down to it, whatever hides its foot.

use crate::camera::CameraView;
use crate::silhouette::{Cylinder, length_for_major_std};
use nalgebra::{Matrix2, Point2, Point3, Unit, Vector2, Vector3};

/// A 3D line: `point + t · dir`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Line3 {
    pub point: Point3<f64>,
    pub dir: Unit<Vector3<f64>>,
}

impl Line3 {
    pub fn at(&self, t: f64) -> Point3<f64> {
        self.point + self.dir.into_inner() * t
    }

    /// The parameter of the point of the line nearest `p`.
    pub fn param(&self, p: &Point3<f64>) -> f64 {
        (p - self.point).dot(&self.dir)
    }
}

/// The parameter along `line` of its point nearest the ray from `view` through `pixel`;
/// `None` when the ray is within `min_angle` (rad) of the line (seen end-on, the point
/// along it is not determined).
pub fn ray_param(
    view: &CameraView,
    pixel: &Point2<f64>,
    line: &Line3,
    min_angle: f64,
) -> Option<f64> {
    let c = view.centre();
    let d = view.world_from_camera.rotation * view.intrinsics.ray(pixel).into_inner();
    let a = line.dir.into_inner();
    let ad = a.dot(&d);
    let denom = 1.0 - ad * ad;
    if !(denom >= min_angle.sin().powi(2)) {
        return None;
    }
    // Minimise |w + t·a − s·d| over s and t.
    let w = line.point - c;
    Some((ad * w.dot(&d) - w.dot(&a)) / denom)
}

/// The line where the plane through `centre` with unit normal `n` meets the plane
/// `height` above the support (`support_point`, unit `up`), direction `n × up`;
/// `None` when the two planes are within 5° of parallel.
pub fn plane_at_height(
    centre: &Point3<f64>,
    n: &Unit<Vector3<f64>>,
    support_point: &Point3<f64>,
    up: &Unit<Vector3<f64>>,
    height: f64,
) -> Option<Line3> {
    let dir = n.cross(up);
    if !(dir.norm() >= 5f64.to_radians().sin()) {
        return None;
    }
    let (d1, d2) = (
        n.dot(&centre.coords),
        up.dot(&support_point.coords) + height,
    );
    let nm = n.dot(up);
    let point =
        (n.into_inner() * (d1 - d2 * nm) + up.into_inner() * (d2 - d1 * nm)) / (1.0 - nm * nm);
    Some(Line3 {
        point: Point3::from(point),
        dir: Unit::new_normalize(dir),
    })
}

/// The point nearest `near` on both planes (each through a camera centre with a unit
/// normal): on the line where they meet. `None` when they are nearly parallel.
pub fn point_on_both(
    planes: [(Point3<f64>, Unit<Vector3<f64>>); 2],
    near: &Point3<f64>,
) -> Option<Point3<f64>> {
    let [(c1, n1), (c2, n2)] = planes;
    if !(n1.cross(&n2).norm() >= 1f64.to_radians().sin()) {
        return None;
    }
    let m = Matrix2::new(1.0, n1.dot(&n2), n1.dot(&n2), 1.0);
    let rhs = Vector2::new(n1.dot(&(c1 - near)), n2.dot(&(c2 - near)));
    let x = m.try_inverse()? * rhs;
    let p = near + n1.into_inner() * x[0] + n2.into_inner() * x[1];
    p.coords.iter().all(|v| v.is_finite()).then_some(p)
}

/// What one view's blob says about the object: its centroid and the standard
/// deviation along its major axis (px).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Blob {
    pub centroid: Point2<f64>,
    pub major_std: f64,
}

/// The interval of `line` a view sees of a cylinder of `diameter` lying along it:
/// `[lo, hi]` in the line's parameter. `None` when the view sees it end-on (within
/// `min_angle`) or no length gives the blob's spread.
pub fn visible_interval(
    view: &CameraView,
    line: &Line3,
    blob: &Blob,
    diameter: f64,
    min_angle: f64,
) -> Option<(f64, f64)> {
    let t = ray_param(view, &blob.centroid, line, min_angle)?;
    let model = Cylinder {
        centre: line.at(t),
        axis: line.dir,
        length: diameter,
        diameter,
    };
    let len = length_for_major_std(view, &model, blob.major_std)?;
    Some((t - 0.5 * len, t + 0.5 * len))
}

/// The object's extent where a view's blob is cut short, from the two views'
/// intervals on one line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Extent {
    /// `[lo, hi]` in the line's parameter: the union of the views' and, for an object
    /// standing on the support, down to it.
    pub lo: f64,
    pub hi: f64,
    /// The largest cut found (m): how much shorter a view's interval is at its cut
    /// end, or how far above the support the lowest seen end of a standing object is.
    pub cut: f64,
}

impl Extent {
    pub fn mid(&self) -> f64 {
        0.5 * (self.lo + self.hi)
    }
}

/// The object's extent when the views' intervals `a` and `b` show a cut, `None` when
/// they do not. A cut shortens one end: the views agree (within `tol`, m) at the other
/// end and differ by more than `tol` at the cut one; intervals that differ at both
/// ends are not a cut but a model that does not fit (a box taken for a cylinder, a
/// view near end-on), and tell nothing. `floor`, for an object standing on the
/// support, is the line's parameter where it meets the support (the line pointing
/// up): both views agreeing on the top and the higher of the lowest seen ends more
/// than `tol` above the floor is a foot hidden, and the object reaches down to it.
pub fn combine(a: (f64, f64), b: (f64, f64), floor: Option<f64>, tol: f64) -> Option<Extent> {
    let (dlo, dhi) = ((a.0 - b.0).abs(), (a.1 - b.1).abs());
    let hi = a.1.max(b.1);
    if let Some(f) = floor {
        let gap = a.0.max(b.0) - f;
        return (dhi <= tol && gap > tol).then_some(Extent {
            lo: f,
            hi,
            cut: gap,
        });
    }
    let one_end = (dlo <= tol) != (dhi <= tol);
    one_end.then_some(Extent {
        lo: a.0.min(b.0),
        hi,
        cut: dlo.max(dhi),
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::camera::Intrinsics;
    use crate::silhouette::image_moments;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};

    /// A camera 35 cm above the table at `x`, looking along +y and 15° down.
    fn view(x: f64) -> CameraView {
        let rot = UnitQuaternion::from_axis_angle(
            &Vector3::x_axis(),
            -std::f64::consts::FRAC_PI_2 - 15f64.to_radians(),
        );
        CameraView {
            intrinsics: Intrinsics::DEFAULT_VGA,
            world_from_camera: Isometry3::from_parts(Translation3::new(x, 0.0, 0.0), rot),
        }
    }

    fn blob(v: &CameraView, c: &Cylinder) -> Blob {
        let m = image_moments(v, c).unwrap();
        Blob {
            centroid: m.centroid,
            major_std: m.major_std,
        }
    }

    /// The part of `c` between `from` and `to` along its axis (from its centre).
    fn part(c: &Cylinder, from: f64, to: f64) -> Cylinder {
        Cylinder {
            centre: c.centre + c.axis.into_inner() * (0.5 * (from + to)),
            length: to - from,
            ..*c
        }
    }

    #[test]
    fn a_ray_meets_a_line_where_it_passes_and_not_along_it() {
        let v = view(0.0);
        let line = Line3 {
            point: Point3::new(-0.2, 1.3, -0.3),
            dir: Vector3::x_axis(),
        };
        let p = line.at(0.25);
        let t = ray_param(&v, &v.project(&p).unwrap(), &line, 0.1).unwrap();
        assert!((t - 0.25).abs() < 1e-9, "{t}");
        let along = Line3 {
            point: v.centre() + Vector3::new(0.0, 1.0, -0.2),
            dir: Unit::new_normalize(Vector3::new(0.0, 1.0, -0.2)),
        };
        let px = v.project(&along.at(0.3)).unwrap();
        assert_eq!(ray_param(&v, &px, &along, 0.1), None);
    }

    #[test]
    fn a_view_plane_and_a_height_give_the_lying_axis_line() {
        let v = view(0.16);
        let axis = Unit::new_normalize(Vector3::new(1.0, 0.1, 0.0));
        let on = Point3::new(0.05, 1.4, -0.33);
        // The plane through the camera and the axis line.
        let n = Unit::new_normalize((on - v.centre()).cross(&axis));
        let up = Vector3::z_axis();
        let table = Point3::new(0.0, 1.4, -0.35);
        let l = plane_at_height(&v.centre(), &n, &table, &up, 0.02).unwrap();
        assert!(l.dir.dot(&axis).abs() > 1.0 - 1e-12);
        let off = (l.point - on) - l.dir.into_inner() * (l.point - on).dot(&l.dir);
        assert!(off.norm() < 1e-9, "{off:?}");
        // A plane parallel to the table meets no height.
        assert_eq!(plane_at_height(&v.centre(), &up, &table, &up, 0.02), None);
    }

    #[test]
    fn both_planes_give_a_point_of_their_line() {
        let (l, r) = (view(-0.16), view(0.16));
        let axis = Vector3::z_axis();
        let on = Point3::new(0.1, 1.3, -0.28);
        let plane = |v: &CameraView| {
            (
                v.centre(),
                Unit::new_normalize((on - v.centre()).cross(&axis)),
            )
        };
        let p = point_on_both([plane(&l), plane(&r)], &Point3::new(0.13, 1.25, -0.2)).unwrap();
        let off = (p - on) - axis.into_inner() * (p - on).dot(&axis);
        assert!(off.norm() < 1e-9, "{off:?}");
        assert_eq!(point_on_both([plane(&l), plane(&l)], &on), None);
    }

    #[test]
    fn unhidden_views_agree_and_a_cut_one_is_found_and_undone() {
        let (l, r) = (view(-0.16), view(0.16));
        let c = Cylinder {
            centre: Point3::new(0.08, 1.35, -0.33),
            axis: Unit::new_normalize(Vector3::new(1.0, 0.3, 0.0)),
            length: 0.15,
            diameter: 0.04,
        };
        let line = Line3 {
            point: c.centre + c.axis.into_inner() * 0.02,
            dir: c.axis,
        };
        let iv = |v: &CameraView, body: &Cylinder| {
            visible_interval(v, &line, &blob(v, body), c.diameter, 0.2).unwrap()
        };
        let (a, b) = (iv(&l, &c), iv(&r, &c));
        assert!(
            (a.0 - b.0).abs() < 0.003 && (a.1 - b.1).abs() < 0.003,
            "{a:?} {b:?}"
        );
        assert!(
            (0.5 * (a.0 + a.1) - line.param(&c.centre)).abs() < 0.003,
            "{a:?}"
        );
        assert_eq!(combine(a, b, None, 0.012), None);
        // The right view sees only the first 9 cm of the 15.
        let cut = combine(a, iv(&r, &part(&c, -0.075, 0.015)), None, 0.012).unwrap();
        assert!(cut.cut > 0.05, "{cut:?}");
        assert!((cut.mid() - line.param(&c.centre)).abs() < 0.004, "{cut:?}");
        // Intervals apart at both ends are no cut: a model that does not fit.
        assert_eq!(combine(a, (a.0 + 0.03, a.1 - 0.03), None, 0.012), None);
        assert_eq!(combine(a, (a.0 + 0.03, a.1 + 0.03), None, 0.012), None);
    }

    #[test]
    fn a_standing_object_reaches_down_to_the_support_whatever_hides_its_foot() {
        let (l, r) = (view(-0.16), view(0.16));
        let c = Cylinder {
            centre: Point3::new(-0.05, 1.3, -0.28),
            axis: Vector3::z_axis(),
            length: 0.14,
            diameter: 0.045,
        };
        let line = Line3 {
            point: c.centre,
            dir: c.axis,
        };
        let floor = Some(-0.07);
        let iv = |v: &CameraView, body: &Cylinder| {
            visible_interval(v, &line, &blob(v, body), c.diameter, 0.2).unwrap()
        };
        assert_eq!(combine(iv(&l, &c), iv(&r, &c), floor, 0.012), None);
        // Both views lose the lowest 5 cm behind a ball.
        let hidden = part(&c, -0.02, 0.07);
        let cut = combine(iv(&l, &hidden), iv(&r, &hidden), floor, 0.012).unwrap();
        assert!(cut.cut > 0.04, "{cut:?}");
        assert!(cut.mid().abs() < 0.004, "{cut:?}");
        // The views disagreeing on the top: no standing object's extent.
        let top_cut = part(&c, -0.02, 0.04);
        assert_eq!(
            combine(iv(&l, &hidden), iv(&r, &top_cut), floor, 0.012),
            None
        );
    }
}
