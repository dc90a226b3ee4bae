//! Axis of an elongated object from its image centroids and image axis directions.
//!
//! Why not only the endpoints: the ends of a blob's 2-sigma axis are not images of one
//! 3D point — each camera sees the object from its own side, so the endpoints slide
//! along the axis differently in the two views and their triangulated depth is off by
//! the stereo depth error (about 9 mm per pixel of disparity at 1.3 m with a 0.32 m
//! baseline). Two facts hold in each view instead: the blob's centroid is (to well under
//! a pixel for a compact object) the image of its centre of mass, and its major axis
//! line is the image of the 3D axis line. So: triangulate the centroids (eq. 3–5) for the
//! position; back-project each image axis line to a plane through its camera centre;
//! the 3D axis is the intersection of the two planes, its direction `n_l × n_r`.
//! The intersection degrades as the two planes become parallel (an axis nearly
//! parallel to the baseline, or pointing at the cameras): below `min_plane_angle` the
//! caller falls back to the endpoints.

use crate::GeometryError;
use crate::axis::StereoViews;
use crate::triangulate::{Observation, triangulate_linear};
use nalgebra::{Point2, Point3, Unit, Vector2, Vector3};

/// One view's measurement: centroid and the direction of the major axis (pixels).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LineObservation {
    pub centroid: Point2<f64>,
    pub direction: Vector2<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LineAxis {
    pub position: Point3<f64>,
    /// Unit axis direction, `axis · sign_reference >= 0`.
    pub axis: Unit<Vector3<f64>>,
    /// Acute angle (rad) between the two back-projected planes: the conditioning.
    pub plane_angle: f64,
    /// RMS reprojection residual of the triangulated centroid (px).
    pub residual_px: f64,
}

/// The unit normal of the plane through `view`'s centre that projects to the image
/// line `o` (world frame).
pub fn plane_normal(view: &crate::CameraView, o: &LineObservation) -> Option<Vector3<f64>> {
    let d = o.direction;
    // NaN too: a direction that is not a number fixes no plane.
    if d.norm().is_nan() || d.norm() <= 1e-9 {
        return None;
    }
    let p = Vector3::new(o.centroid.x, o.centroid.y, 1.0);
    let q = Vector3::new(o.centroid.x + d.x, o.centroid.y + d.y, 1.0);
    let line = p.cross(&q);
    let plane = view.projection().transpose() * line;
    let n = Vector3::new(plane[0], plane[1], plane[2]);
    (n.norm() > 1e-12).then(|| n.normalize())
}

pub fn reconstruct_line_axis(
    views: &StereoViews,
    left: &LineObservation,
    right: &LineObservation,
    sign_reference: &Vector3<f64>,
) -> Result<LineAxis, GeometryError> {
    let t = triangulate_linear(&[
        Observation {
            projection: views.left.projection(),
            pixel: left.centroid,
        },
        Observation {
            projection: views.right.projection(),
            pixel: right.centroid,
        },
    ])?;
    let (Some(nl), Some(nr)) = (
        plane_normal(&views.left, left),
        plane_normal(&views.right, right),
    ) else {
        return Err(GeometryError::DegenerateAxis);
    };
    let cross = nl.cross(&nr);
    let s = cross.norm();
    if s.is_nan() || s <= 1e-12 {
        return Err(GeometryError::DegenerateAxis);
    }
    let mut axis = cross / s;
    if axis.dot(sign_reference) < 0.0 {
        axis = -axis;
    }
    Ok(LineAxis {
        position: t.point,
        axis: Unit::new_unchecked(axis),
        plane_angle: s.asin(),
        residual_px: t.residual_px,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::HeadModel;

    #[test]
    fn recovers_a_known_axis_from_exact_projections() {
        let head = HeadModel::ptu_default();
        let joints = [0.02, -0.25, -0.1, -0.25];
        let views = StereoViews::from_head(&head, &joints).unwrap();
        let centre = Point3::new(-0.05, 1.3, -0.33);
        let dir = Vector3::new(0.866, 0.5, 0.05).normalize();
        let obs = |v: &crate::CameraView| {
            let a = v.project(&(centre + dir * 0.07)).unwrap();
            let b = v.project(&(centre - dir * 0.07)).unwrap();
            let c = v.project(&centre).unwrap();
            LineObservation {
                centroid: c,
                direction: a - b,
            }
        };
        let r = reconstruct_line_axis(&views, &obs(&views.left), &obs(&views.right), &Vector3::x())
            .unwrap();
        assert!((r.position - centre).norm() < 1e-9);
        assert!(r.axis.dot(&dir) > 1.0 - 1e-12, "{:?}", r.axis);
        assert!(r.plane_angle > 1f64.to_radians());
    }
}
