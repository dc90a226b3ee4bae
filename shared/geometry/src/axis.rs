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

mod minor;
use minor::*;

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

#[cfg(test)]
mod tests;
