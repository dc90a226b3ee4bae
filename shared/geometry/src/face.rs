//! A grasp specified on a face (interactive-grasp paper §3.3–3.4): a person outlines a
//! planar face of the object in both images (its corners, in the same order in each),
//! picks one of its edges, and the face's corners are triangulated through the head
//! at its current joints (eq. 3–5, A = P·T_cg·T_gp·T_pw), a plane is fitted to them
//! (midpoint, normal, fit residual), and the grasp follows: approach along the normal
//! onto the midpoint, from a standoff on the normal, the gripper closing across the
//! chosen edge (perpendicular to it, in the face's plane).
//!
//! Pure: no IO, no clock. Everything a person can get wrong is an error that says what
//! (which corner, which image, by how much), so the UI can show it before the arm moves.
//! The arm's reach is not checked here: the servo asks the arm, as for every grasp.

pub mod circle;

use crate::GeometryError;
use crate::head::{CameraId, HeadModel};
use crate::triangulate::{Observation, triangulate_linear};
use nalgebra::{Matrix3, Point2, Point3, Unit, Vector3};

/// A corner whose two pixels triangulate this far (RMS reprojection) from a common 3D
/// point is not the same corner in both images: a drag gone wrong or the outlines'
/// corner orders differ.
pub const MAX_CORNER_RESIDUAL_PX: f64 = 8.0;
/// A face thinner than this (its smaller in-plane extent, RMS about the midpoint) is
/// degenerate: corners on a line or on one spot.
pub const MIN_FACE_EXTENT_M: f64 = 0.005;
/// A face seen more obliquely than this (its normal from the line of sight) is refused:
/// its normal is not measured. A box's top face on the table of the default scene is
/// seen 80-83 deg from its normal (the head is 35 cm above the table, 1.0-1.6 m away).
pub const MAX_VIEW_ANGLE_DEG: f64 = 86.0;

/// Why a specification was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FaceError {
    #[error("a face needs 3 to 16 corners, got {got}")]
    CornerCount { got: usize },
    #[error("{left} corners in the left image but {right} in the right")]
    CountMismatch { left: usize, right: usize },
    #[error("corner {index} in the {camera:?} image is not a finite pixel")]
    NonFinite { camera: CameraId, index: usize },
    #[error(
        "corner {index} at ({x:.1}, {y:.1}) lies outside the {camera:?} image ({width} x {height})"
    )]
    OutsideImage {
        camera: CameraId,
        index: usize,
        x: f64,
        y: f64,
        width: u32,
        height: u32,
    },
    #[error("corner {index} cannot be triangulated: {source}")]
    Triangulation { index: usize, source: GeometryError },
    #[error("corner {index} triangulates behind a camera")]
    BehindCamera { index: usize },
    #[error(
        "corner {index} is {residual_px:.1} px from where one 3D point would show in both images \
         (at most {MAX_CORNER_RESIDUAL_PX} px): not the same corner in the two outlines"
    )]
    Mismatched { index: usize, residual_px: f64 },
    #[error(
        "the corners span {extent_mm:.1} mm across (at least {} mm): they lie on a line or a spot",
        MIN_FACE_EXTENT_M * 1e3
    )]
    Degenerate { extent_mm: f64 },
    #[error(
        "the face is seen {angle_deg:.0} deg from its normal (at most {MAX_VIEW_ANGLE_DEG}): edge-on"
    )]
    EdgeOn { angle_deg: f64 },
    #[error("edge {edge} does not exist: the face has {corners} edges (0..{corners})")]
    NoSuchEdge { edge: usize, corners: usize },
    #[error("the standoff must be a positive distance (m), got {standoff_m}")]
    BadStandoff { standoff_m: f64 },
    #[error(
        "only {paired} of {samples} points of the left ellipse meet the right one along their \
         epipolar lines: the two ellipses are not the same rim"
    )]
    RimNotPaired { paired: usize, samples: usize },
    #[error("{what}")]
    Head { what: String },
}

/// One triangulated corner.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Corner {
    pub point: Point3<f64>,
    /// RMS over the two images of the reprojection distance (px): how well the two
    /// drags agree.
    pub residual_px: f64,
}

/// The face: its corners and the plane through them.
#[derive(Debug, Clone, PartialEq)]
pub struct Face {
    pub corners: Vec<Corner>,
    /// The corners' mean: the plane's midpoint.
    pub centre: Point3<f64>,
    /// Unit normal, toward the cameras.
    pub normal: Unit<Vector3<f64>>,
    /// RMS distance of the corners from the plane (m).
    pub fit_rms_m: f64,
    /// The smaller in-plane extent (RMS about the midpoint, m).
    pub extent_m: f64,
    /// The normal's angle from the line of sight to the midpoint (deg).
    pub view_angle_deg: f64,
}

/// The grasp of a face.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaceGrasp {
    /// Where the gripper's centre goes: the face's midpoint.
    pub position: Point3<f64>,
    /// Direction of the final approach (into the face: minus its normal).
    pub approach: Unit<Vector3<f64>>,
    /// Where the approach starts: the midpoint plus the standoff along the normal.
    pub standoff: Point3<f64>,
    /// The fingers close along this (in the face's plane, perpendicular to the edge).
    pub closing: Unit<Vector3<f64>>,
    /// The chosen edge's direction.
    pub edge: Unit<Vector3<f64>>,
}

/// Triangulates the corners outlined in both images (`left[i]` and `right[i]` the same
/// corner) at head joints `joints`, and fits the face's plane.
pub fn triangulate_face(
    head: &HeadModel,
    joints: &[f64],
    left: &[Point2<f64>],
    right: &[Point2<f64>],
) -> Result<Face, FaceError> {
    if left.len() != right.len() {
        return Err(FaceError::CountMismatch {
            left: left.len(),
            right: right.len(),
        });
    }
    if !(3..=16).contains(&left.len()) {
        return Err(FaceError::CornerCount { got: left.len() });
    }
    let head_err = |e: GeometryError| FaceError::Head {
        what: format!("head joints: {e}"),
    };
    let views = [
        head.view(CameraId::Left, joints).map_err(head_err)?,
        head.view(CameraId::Right, joints).map_err(head_err)?,
    ];
    for (cam, pixels) in [(CameraId::Left, left), (CameraId::Right, right)] {
        let k = head.intrinsics(cam);
        for (index, p) in pixels.iter().enumerate() {
            if !(p.x.is_finite() && p.y.is_finite()) {
                return Err(FaceError::NonFinite { camera: cam, index });
            }
            if !k.contains(p) {
                return Err(FaceError::OutsideImage {
                    camera: cam,
                    index,
                    x: p.x,
                    y: p.y,
                    width: k.width,
                    height: k.height,
                });
            }
        }
    }
    let projections = [views[0].projection(), views[1].projection()];
    let mut corners = Vec::with_capacity(left.len());
    for (index, (l, r)) in left.iter().zip(right).enumerate() {
        let obs = [
            Observation {
                projection: projections[0],
                pixel: *l,
            },
            Observation {
                projection: projections[1],
                pixel: *r,
            },
        ];
        let t = triangulate_linear(&obs)
            .map_err(|source| FaceError::Triangulation { index, source })?;
        if t.min_depth <= 0.0 {
            return Err(FaceError::BehindCamera { index });
        }
        if t.residual_px > MAX_CORNER_RESIDUAL_PX {
            return Err(FaceError::Mismatched {
                index,
                residual_px: t.residual_px,
            });
        }
        corners.push(Corner {
            point: t.point,
            residual_px: t.residual_px,
        });
    }
    let eye = nalgebra::center(&views[0].centre(), &views[1].centre());
    fit_plane(corners, &eye)
}

/// The plane through the corners (least squares: the normal is the direction of least
/// spread), its normal turned toward `eye`.
fn fit_plane(corners: Vec<Corner>, eye: &Point3<f64>) -> Result<Face, FaceError> {
    let n = corners.len() as f64;
    let centre = Point3::from(corners.iter().map(|c| c.point.coords).sum::<Vector3<f64>>() / n);
    let mut scatter = Matrix3::zeros();
    for c in &corners {
        let d = c.point - centre;
        scatter += d * d.transpose();
    }
    let eig = scatter.symmetric_eigen();
    // Ascending eigenvalues: the smallest's vector is the normal, the middle one's
    // value the face's smaller in-plane spread.
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let extent_m = (eig.eigenvalues[order[1]].max(0.0) / n).sqrt();
    if !(extent_m >= MIN_FACE_EXTENT_M) {
        return Err(FaceError::Degenerate {
            extent_mm: extent_m * 1e3,
        });
    }
    let fit_rms_m = (eig.eigenvalues[order[0]].max(0.0) / n).sqrt();
    let mut normal = Unit::new_normalize(eig.eigenvectors.column(order[0]).into_owned());
    let to_eye = Unit::new_normalize(eye - centre);
    if normal.dot(&to_eye) < 0.0 {
        normal = -normal;
    }
    let view_angle_deg = normal.dot(&to_eye).clamp(-1.0, 1.0).acos().to_degrees();
    if view_angle_deg > MAX_VIEW_ANGLE_DEG {
        return Err(FaceError::EdgeOn {
            angle_deg: view_angle_deg,
        });
    }
    Ok(Face {
        corners,
        centre,
        normal,
        fit_rms_m,
        extent_m,
        view_angle_deg,
    })
}

/// The grasp of `face` across its edge `edge` (from corner `edge` to corner `edge + 1`,
/// the last one back to corner 0), approaching from `standoff_m` along the normal.
pub fn grasp_face(face: &Face, edge: usize, standoff_m: f64) -> Result<FaceGrasp, FaceError> {
    let k = face.corners.len();
    if edge >= k {
        return Err(FaceError::NoSuchEdge { edge, corners: k });
    }
    if !(standoff_m.is_finite() && standoff_m > 0.0) {
        return Err(FaceError::BadStandoff { standoff_m });
    }
    let n = face.normal.into_inner();
    let along = face.corners[(edge + 1) % k].point - face.corners[edge].point;
    // The edge as it lies in the plane (corners are a little off it).
    let in_plane = along - n * along.dot(&n);
    let edge_dir = Unit::try_new(in_plane, 1e-6).ok_or(FaceError::Degenerate {
        extent_mm: in_plane.norm() * 1e3,
    })?;
    let closing = Unit::new_normalize(n.cross(&edge_dir));
    Ok(FaceGrasp {
        position: face.centre,
        approach: -face.normal,
        standoff: face.centre + n * standoff_m,
        closing,
        edge: edge_dir,
    })
}

/// A piece of an epipolar line in an image: from the near end's pixel to the far end's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Segment {
    pub a: Point2<f64>,
    pub b: Point2<f64>,
}

/// Where the corner at pixel `px` of camera `from` can show in the other camera: the
/// image of its viewing ray between `near_m` and `far_m` along the ray (a piece of the
/// epipolar line), at head joints `joints`. The UI proposes a corner placed in one image
/// along this segment in the other; `None` when either end falls behind the other
/// camera.
pub fn epipolar_segment(
    head: &HeadModel,
    joints: &[f64],
    from: CameraId,
    px: &Point2<f64>,
    near_m: f64,
    far_m: f64,
) -> Result<Option<Segment>, FaceError> {
    let head_err = |e: GeometryError| FaceError::Head {
        what: format!("head joints: {e}"),
    };
    let to = match from {
        CameraId::Left => CameraId::Right,
        CameraId::Right => CameraId::Left,
    };
    let (a, b) = (
        head.view(from, joints).map_err(head_err)?,
        head.view(to, joints).map_err(head_err)?,
    );
    if !(px.x.is_finite() && px.y.is_finite()) {
        return Err(FaceError::NonFinite {
            camera: from,
            index: 0,
        });
    }
    let (o, d) = (a.centre(), a.world_ray(px));
    let at = |t: f64| b.project(&(o + d.into_inner() * t));
    Ok(at(near_m).zip(at(far_m)).map(|(a, b)| Segment { a, b }))
}

#[cfg(test)]
mod tests;
