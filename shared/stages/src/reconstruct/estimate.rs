//! The reconstructor's estimator, pure: from one frame's left and right tracks of a
//! target to its 3D position and axis.
//!
//! Position: the triangulated blob centroids (eq. 3–5), the image of the centre of mass.
//! Axis: the intersection of the planes back-projected from the two image axis lines
//! (see `geometry::line_axis`). When those planes are nearly parallel (axis close to
//! the epipolar plane) the intersection is ill-conditioned; then the axis comes from the
//! triangulated centroid-based endpoints, which are biased for bodies whose ends look
//! different from the two cameras, and the pose says so through `plane_angle`.

use geometry::axis_fusion::PlaneObservation;
use geometry::extent::{
    Blob, Extent, Line3, combine, plane_at_height, point_on_both, visible_interval,
};
use geometry::line_axis::{LineObservation, plane_normal, reconstruct_line_axis};
use geometry::silhouette::{Cylinder, corrected_centre, length_for_major_std};
use geometry::{AxisConfig, EllipseObservation, GeometryError, StereoViews, reconstruct_axis};
use messages::EllipseTrack;
use nalgebra::{Point2, Point3, Unit, Vector2, Vector3};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    pub position: Point3<f64>,
    pub axis: Unit<Vector3<f64>>,
    /// Angle between the back-projected axis planes (rad): the axis's conditioning.
    pub plane_angle: f64,
    /// The axis came from the plane intersection (true) or the endpoints (false).
    pub from_planes: bool,
    pub residual_px: f64,
    pub pairing_margin_px: f64,
    /// Each view's back-projected axis plane with its uncertainty (for the fusion).
    pub planes: [Option<PlaneObservation>; 2],
}

/// The angular uncertainty (rad) of a blob's axis line: `base` for a thin blob, growing
/// as the blob rounds (its axis is undefined for a disc): `base / (1 − minor/major)`.
pub fn line_std(t: &EllipseTrack, base: f64) -> f64 {
    let (a, b) = (
        t.size[0].abs().max(t.size[1].abs()),
        t.size[0].abs().min(t.size[1].abs()),
    );
    if !(a > 0.0) {
        return f64::INFINITY;
    }
    base / (1.0 - b / a).max(0.02)
}

/// Below this plane angle the endpoint estimate is used for the axis.
pub const MIN_PLANE_ANGLE: f64 = 0.0873; // 5 degrees

pub fn estimate(
    views: &StereoViews,
    l: &EllipseTrack,
    r: &EllipseTrack,
    sign_reference: &Vector3<f64>,
    line_std_base: f64,
) -> Result<Estimate, GeometryError> {
    let line = |t: &EllipseTrack| LineObservation {
        centroid: Point2::new(t.centroid[0], t.centroid[1]),
        direction: Vector2::new(t.axis_p1[0] - t.axis_p2[0], t.axis_p1[1] - t.axis_p2[1]),
    };
    let ends = |t: &EllipseTrack| EllipseObservation {
        major: [
            Point2::new(t.axis_p1[0], t.axis_p1[1]),
            Point2::new(t.axis_p2[0], t.axis_p2[1]),
        ],
        minor: None,
    };
    let la = reconstruct_line_axis(views, &line(l), &line(r), sign_reference)?;
    let ep = reconstruct_axis(
        views,
        &ends(l),
        &ends(r),
        &AxisConfig {
            sign_reference: *sign_reference,
            ..AxisConfig::default()
        },
    );
    let from_planes = la.plane_angle >= MIN_PLANE_ANGLE;
    // The endpoint estimate is needed only as the fallback: its failure must not throw
    // away a well-conditioned plane estimate.
    let axis = if from_planes {
        la.axis
    } else {
        ep.as_ref().map_err(|e| e.clone())?.axis
    };
    let plane = |v: &geometry::CameraView, t: &EllipseTrack| {
        plane_normal(v, &line(t)).map(|n| PlaneObservation {
            normal: Unit::new_normalize(n),
            std: line_std(t, line_std_base),
        })
    };
    Ok(Estimate {
        planes: [plane(&views.left, l), plane(&views.right, r)],
        position: la.position,
        axis,
        plane_angle: la.plane_angle,
        from_planes,
        residual_px: la.residual_px,
        pairing_margin_px: ep.map_or(f64::NAN, |e| e.pairing_margin_px),
    })
}

/// A uniform rectangle's width over its blob's minor axis (OpenCV's box is 4σ, and a
/// width w has σ = w / √12).
const EXTENT_PER_BOX: f64 = 0.866;

/// The object's length and diameter (m) read from its blobs at `position`, as a
/// cylinder: the diameter from the minor axes, the length that gives the model's
/// silhouette the measured major-axis spread (in the views that see it side-on enough
/// to tell; the diameter when neither does).
pub fn cylinder_size(
    views: &StereoViews,
    l: &EllipseTrack,
    r: &EllipseTrack,
    position: &Point3<f64>,
    axis: &Unit<Vector3<f64>>,
) -> Option<(f64, f64)> {
    let axes = |t: &EllipseTrack| {
        (
            t.size[0].abs().max(t.size[1].abs()),
            t.size[0].abs().min(t.size[1].abs()),
        )
    };
    let mut dia = 0.0;
    for (v, t) in [(&views.left, l), (&views.right, r)] {
        let z = (position - v.centre()).norm();
        dia += 0.5 * EXTENT_PER_BOX * axes(t).1 * z / v.intrinsics.fx;
    }
    if !(dia.is_finite() && dia > 0.0) {
        return None;
    }
    let model = Cylinder {
        centre: *position,
        axis: *axis,
        length: dia,
        diameter: dia,
    };
    let lengths: Vec<f64> = [(&views.left, l), (&views.right, r)]
        .into_iter()
        .filter_map(|(v, t)| length_for_major_std(v, &model, axes(t).0 / 4.0))
        .collect();
    let len = if lengths.is_empty() {
        dia
    } else {
        lengths.iter().sum::<f64>() / lengths.len() as f64
    };
    Some((len, dia))
}

/// The position from the blob centroids corrected for where a cylinder's silhouette
/// has its centroid (see `geometry::silhouette`), or `position` unchanged when the
/// model cannot be made.
pub fn refine_position(
    views: &StereoViews,
    l: &EllipseTrack,
    r: &EllipseTrack,
    position: &Point3<f64>,
    axis: &Unit<Vector3<f64>>,
) -> Point3<f64> {
    let Some((length, diameter)) = cylinder_size(views, l, r, position, axis) else {
        return *position;
    };
    let c = Cylinder {
        centre: *position,
        axis: *axis,
        length,
        diameter,
    };
    let px = |t: &EllipseTrack| Point2::new(t.centroid[0], t.centroid[1]);
    corrected_centre([&views.left, &views.right], [px(l), px(r)], &c)
        // A correction is a small change: a large one means the model does not fit.
        .filter(|p| (p - position).norm() <= 0.03)
        .unwrap_or(*position)
}

/// A box resting on a face of the support (lying or standing), fitted to both views'
/// blobs from the cylinder estimate (`position`, `axis`, its sizes;
/// `geometry::box_fit`); `None` when the blobs are not of such a box, or the fit moves
/// the centre more than [`MAX_SHIFT`].
pub fn fit_box(
    views: &StereoViews,
    (l, r): (&EllipseTrack, &EllipseTrack),
    position: &Point3<f64>,
    axis: &Unit<Vector3<f64>>,
    support: &geometry::axis_fusion::SupportPrior,
) -> Option<geometry::box_fit::LyingBox> {
    use geometry::box_fit::{BlobMoments, Support, fit_lying_box};
    let (len, dia) = cylinder_size(views, l, r, position, axis)?;
    let blob = |t: &EllipseTrack| {
        let (a, b) = (
            t.size[0].abs().max(t.size[1].abs()),
            t.size[0].abs().min(t.size[1].abs()),
        );
        BlobMoments::from_axes(
            Point2::new(t.centroid[0], t.centroid[1]),
            [t.axis_p1[0] - t.axis_p2[0], t.axis_p1[1] - t.axis_p2[1]],
            a,
            b,
        )
    };
    let support = Support {
        point: support.point,
        normal: support.normal,
    };
    fit_lying_box(
        [&views.left, &views.right],
        [blob(l), blob(r)],
        &support,
        position,
        axis,
        [len, dia],
    )
    .filter(|b| (b.centre - position).norm() <= MAX_SHIFT)
}

/// Views whose blobs' ends disagree along the axis by more than this (m) at one end
/// and agree at the other, or a standing object's lowest seen end this far above its
/// support: a blob is cut short by something in front (see `geometry::extent`).
pub const CUT_TOLERANCE: f64 = 0.012;
/// A view seeing the axis closer than this to end-on (rad) cannot tell where along it
/// its blob lies.
const MIN_SIGHT_ANGLE: f64 = 0.61; // 35 degrees
/// The largest move of the centre the extent may make (m): more means the model does
/// not fit (a blob merged with another).
const MAX_SHIFT: f64 = 0.05;

/// The centre of the object's extent where one view's blob, or both, is cut short by
/// something in front of it (`None` when the views agree, or the geometry cannot
/// tell): the two views' intervals along the axis line united, a standing object's
/// extended down to its support. The axis line is the two planes' (conditioned), or
/// for a lying object each view's plane at the axis's height above the support.
pub fn unhidden_centre(
    views: &StereoViews,
    tracks: (&EllipseTrack, &EllipseTrack),
    e: &Estimate,
    position: &Point3<f64>,
    axis: &Unit<Vector3<f64>>,
    constraint: messages::AxisConstraint,
    support: &geometry::axis_fusion::SupportPrior,
) -> Option<(Point3<f64>, Extent)> {
    let (common, extent) = seen_extent(views, tracks, e, position, axis, constraint, support)?;
    let centre = common.at(extent.mid());
    ((centre - position).norm() <= MAX_SHIFT).then_some((centre, extent))
}

/// The axis line both views' intervals are compared on, and the extent when they show
/// a cut.
fn seen_extent(
    views: &StereoViews,
    (l, r): (&EllipseTrack, &EllipseTrack),
    e: &Estimate,
    position: &Point3<f64>,
    axis: &Unit<Vector3<f64>>,
    constraint: messages::AxisConstraint,
    support: &geometry::axis_fusion::SupportPrior,
) -> Option<(Line3, Extent)> {
    use messages::AxisConstraint as C;
    let (_, dia) = cylinder_size(views, l, r, position, axis)?;
    let [Some(pl), Some(pr)] = e.planes else {
        return None;
    };
    let up = support.normal;
    // A standing object's line points up, so that its floor is below it.
    let dir = if constraint == C::Upright && axis.dot(&up) < 0.0 {
        -*axis
    } else {
        *axis
    };
    let oriented = |line: Line3| Line3 {
        dir: if line.dir.dot(&dir) < 0.0 {
            -line.dir
        } else {
            line.dir
        },
        ..line
    };
    let (vl, vr) = (&views.left, &views.right);
    let lines = if constraint == C::Lying {
        let at = |v: &geometry::CameraView, p: &PlaneObservation| {
            plane_at_height(&v.centre(), &p.normal, &support.point, &up, 0.5 * dia).map(oriented)
        };
        [at(vl, &pl)?, at(vr, &pr)?]
    } else {
        if e.plane_angle < MIN_PLANE_ANGLE {
            return None;
        }
        let p = point_on_both(
            [(vl.centre(), pl.normal), (vr.centre(), pr.normal)],
            position,
        )?;
        let line = Line3 { point: p, dir };
        [line, line]
    };
    let near = |line: &Line3| line.at(line.param(position));
    let common = Line3 {
        point: nalgebra::center(&near(&lines[0]), &near(&lines[1])),
        dir,
    };
    let blob = |t: &EllipseTrack| Blob {
        centroid: Point2::new(t.centroid[0], t.centroid[1]),
        major_std: t.size[0].abs().max(t.size[1].abs()) / 4.0,
    };
    let seen = |v: &geometry::CameraView, t: &EllipseTrack, line: &Line3| {
        let (lo, hi) = visible_interval(v, line, &blob(t), dia, MIN_SIGHT_ANGLE)?;
        Some((common.param(&line.at(lo)), common.param(&line.at(hi))))
    };
    let (a, b) = (seen(vl, l, &lines[0])?, seen(vr, r, &lines[1])?);
    let floor = (constraint == C::Upright).then(|| {
        // Where the (upward) line meets the support.
        -up.dot(&(common.point - support.point)) / up.dot(&dir)
    });
    Some((common, combine(a, b, floor, CUT_TOLERANCE)?))
}
