//! A face outlined in both images to a [`GraspSpec`]: the step `grasp spec` and the
//! UI share. Each outline is first brought onto its image's edges (`vision::outline`:
//! a careless ±3 px per corner moves the midpoint by up to 37 mm at 1.45 m, the
//! refined outline by under 5 mm, docs/benchmarks.md "Grasp specification"), then
//! undistorted, triangulated through the believed head at the joints it was outlined
//! at (`geometry::face`), and the grasp across the chosen edge follows. A face within
//! `support_snap` of horizontal or vertical takes its normal from the support plane
//! (the object rests on it): a foreshortened face's fitted normal is its weakest
//! figure, and the support's is known.

use geometry::face::{Face, FaceError, grasp_face, triangulate_face};
use geometry::head::Radial;
use geometry::{HeadModel, Intrinsics};
use messages::{GraspSpec, MAX_SPEC_CORNERS, NormalSource};
use nalgebra::{Point2, Unit, Vector3};
use vision::GrayView;
use vision::outline::{OutlineConfig, OutlineError, refine_outline};

/// Why an outline did not become a spec.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SpecError {
    #[error("the {camera} outline: {cause}")]
    Outline {
        camera: &'static str,
        cause: OutlineError,
    },
    #[error("the {camera} ellipse: {cause}")]
    Ellipse {
        camera: &'static str,
        cause: vision::outline::EllipseError,
    },
    #[error(transparent)]
    Face(#[from] FaceError),
    #[error("an outline has at most {MAX_SPEC_CORNERS} corners, got {got}")]
    TooManyCorners { got: usize },
    #[error(
        "corner {index} was not found in the {camera} image along its epipolar line \
         ({near_m}-{far_m} m away): place it by hand"
    )]
    NotFoundAlong {
        index: usize,
        camera: &'static str,
        near_m: f64,
        far_m: f64,
    },
}

/// Where [`propose`] looks for a corner along its epipolar line (m from the camera).
pub const PROPOSE_NEAR_M: f64 = 0.5;
pub const PROPOSE_FAR_M: f64 = 2.5;

/// The other image's outline of a face outlined in image `from` (0 left, 1 right): the
/// outline refined onto its image, each corner's neighbourhood found along its
/// epipolar line in the other image (normalised cross-correlation), that outline
/// refined in turn. What the UI offers once a wire-frame sits in one image.
pub fn propose(
    optics: &Optics<'_>,
    joints: &[f64; 4],
    images: [GrayView<'_>; 2],
    from: usize,
    corners: &[(f64, f64)],
    outline: &OutlineConfig,
) -> Result<Vec<(f64, f64)>, SpecError> {
    let names = ["left", "right"];
    let (to, from_cam) = if from == 0 {
        (1, geometry::CameraId::Left)
    } else {
        (0, geometry::CameraId::Right)
    };
    let src = refined(&images[from], corners, outline, names[from])?;
    let k = intrinsics(optics.head, from);
    let found = src
        .iter()
        .enumerate()
        .map(|(index, &(x, y))| {
            let p = optics.distortion[from].undistort(&k, Point2::new(x, y));
            let seg = geometry::face::epipolar_segment(
                optics.head,
                joints,
                from_cam,
                &p,
                PROPOSE_NEAR_M,
                PROPOSE_FAR_M,
            )?;
            let not_found = SpecError::NotFoundAlong {
                index,
                camera: names[to],
                near_m: PROPOSE_NEAR_M,
                far_m: PROPOSE_FAR_M,
            };
            let seg = seg.ok_or(not_found.clone())?;
            vision::outline::match_along(
                &images[from],
                (x, y),
                &images[to],
                (seg.a.x, seg.a.y),
                (seg.b.x, seg.b.y),
                6,
                0.7,
            )
            .map(|m| (m.x, m.y))
            .ok_or(not_found)
        })
        .collect::<Result<Vec<_>, SpecError>>()?;
    refined(&images[to], &found, outline, names[to])
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpecOptions {
    /// Bring each outline onto its image's edges first (needs the images).
    pub refine: bool,
    pub outline: OutlineConfig,
    /// A face within this of horizontal or vertical (rad) takes its normal from the
    /// support; 0: always the fitted one.
    pub support_snap: f64,
    /// The support's unit normal (up).
    pub support_normal: Unit<Vector3<f64>>,
    /// Where the approach along the normal starts (m, for the spec's check only: the
    /// servo's safe distance is its own).
    pub standoff_m: f64,
}

/// The outlines as a person placed them, in order around the face, the same corner at
/// the same index in both.
#[derive(Debug, Clone, PartialEq)]
pub struct Outlines {
    pub left: Vec<(f64, f64)>,
    pub right: Vec<(f64, f64)>,
    /// The fingers close across the edge from corner `edge` to the next.
    pub edge: usize,
}

/// A spec and what it was made of.
#[derive(Debug, Clone, PartialEq)]
pub struct Specified {
    pub spec: GraspSpec,
    /// The outlines after refinement (as given when not refined), distorted pixels.
    pub left: Vec<(f64, f64)>,
    pub right: Vec<(f64, f64)>,
    pub normal_source: NormalSource,
    /// A round face's radius (m).
    pub radius_m: Option<f64>,
}

/// The camera model of `specify`: the believed head and each camera's lens.
pub struct Optics<'a> {
    pub head: &'a HeadModel,
    pub distortion: &'a [Radial; 2],
}

/// The spec of outlines `o`, placed on `images` (left, right; needed to refine) at head
/// `joints`.
pub fn specify(
    optics: &Optics<'_>,
    joints: &[f64; 4],
    images: Option<[GrayView<'_>; 2]>,
    o: &Outlines,
    opt: &SpecOptions,
) -> Result<Specified, SpecError> {
    let k = o.left.len().max(o.right.len());
    if k > MAX_SPEC_CORNERS {
        return Err(SpecError::TooManyCorners { got: k });
    }
    let (left, right) = match (opt.refine, images) {
        (true, Some([l, r])) => (
            refined(&l, &o.left, &opt.outline, "left")?,
            refined(&r, &o.right, &opt.outline, "right")?,
        ),
        _ => (o.left.clone(), o.right.clone()),
    };
    let undistort = |px: &[(f64, f64)], i: usize| -> Vec<Point2<f64>> {
        let (k, d) = (intrinsics(optics.head, i), &optics.distortion[i]);
        px.iter()
            .map(|&(x, y)| d.undistort(&k, Point2::new(x, y)))
            .collect()
    };
    let mut face = triangulate_face(
        optics.head,
        joints,
        &undistort(&left, 0),
        &undistort(&right, 1),
    )?;
    let fitted = face.normal;
    let normal_source = snap_normal(&mut face, opt);
    let grasp = grasp_face(&face, o.edge, opt.standoff_m)?;
    let mut spec = GraspSpec {
        head_joints: *joints,
        corners: face.corners.len() as u32,
        edge: o.edge as u32,
        normal_source: normal_source.code(),
        midpoint: face.centre.coords.into(),
        normal: face.normal.into_inner().into(),
        closing: grasp.closing.into_inner().into(),
        fit_rms_m: face.fit_rms_m,
        fitted_normal: fitted.into_inner().into(),
        ..GraspSpec::default()
    };
    for (i, c) in face.corners.iter().enumerate() {
        spec.left_px[i] = [left[i].0, left[i].1];
        spec.right_px[i] = [right[i].0, right[i].1];
        spec.residual_px[i] = c.residual_px;
    }
    Ok(Specified {
        spec,
        left,
        right,
        normal_source,
        radius_m: None,
    })
}

/// The spec of a round face (a can's lid) outlined by an ellipse in each image, each
/// given by the ends of two conjugate diameters (`[u end, v end, -u end, -v end]`, the
/// wire-frame's handles), at head `joints`: its rim triangulated along the epipolar
/// lines (`geometry::face::circle`), its centre and normal; the fingers may close along
/// any line of it (the spec's closing is zero). With `opt.refine` and the images, each
/// ellipse is first brought onto its image's rim (`vision::outline::refine_ellipse`):
/// as placed, ±1 px per handle moves a lid turned 40° toward the head by up to 9 mm /
/// 18°.
pub fn specify_round(
    optics: &Optics<'_>,
    joints: &[f64; 4],
    images: Option<[GrayView<'_>; 2]>,
    left: &[(f64, f64); 4],
    right: &[(f64, f64); 4],
    opt: &SpecOptions,
) -> Result<Specified, SpecError> {
    use geometry::face::circle::{ImageEllipse, triangulate_circle};
    let (left, right) = match (opt.refine, images) {
        (true, Some([l, r])) => (
            refined_ellipse(&l, left, &opt.outline, "left")?,
            refined_ellipse(&r, right, &opt.outline, "right")?,
        ),
        _ => (*left, *right),
    };
    let (left, right) = (&left, &right);
    let ellipse = |h: &[(f64, f64); 4], i: usize| {
        let (k, d) = (intrinsics(optics.head, i), &optics.distortion[i]);
        ImageEllipse::from_handles(&h.map(|(x, y)| d.undistort(&k, Point2::new(x, y))))
    };
    let c = triangulate_circle(optics.head, joints, &ellipse(left, 0), &ellipse(right, 1))?;
    // The support's normal for a lid near horizontal, as for a polygon's face.
    let mut face = Face {
        corners: Vec::new(),
        centre: c.centre,
        normal: c.normal,
        fit_rms_m: c.plane_rms_m,
        extent_m: c.radius_m,
        view_angle_deg: c.view_angle_deg,
    };
    let normal_source = snap_normal(&mut face, opt);
    let mut spec = GraspSpec {
        head_joints: *joints,
        corners: 4,
        edge: 0,
        normal_source: normal_source.code(),
        midpoint: c.centre.coords.into(),
        normal: face.normal.into_inner().into(),
        closing: [0.0; 3],
        fit_rms_m: c.plane_rms_m,
        fitted_normal: c.normal.into_inner().into(),
        ..GraspSpec::default()
    };
    for i in 0..4 {
        spec.left_px[i] = [left[i].0, left[i].1];
        spec.right_px[i] = [right[i].0, right[i].1];
    }
    Ok(Specified {
        spec,
        left: left.to_vec(),
        right: right.to_vec(),
        normal_source,
        radius_m: Some(c.radius_m),
    })
}

/// Handles `[u end, v end, -u end, -v end]` refined onto the rim: the refined
/// ellipse's principal axes' ends.
fn refined_ellipse(
    img: &GrayView<'_>,
    h: &[(f64, f64); 4],
    cfg: &OutlineConfig,
    camera: &'static str,
) -> Result<[(f64, f64); 4], SpecError> {
    let c = (
        (h[0].0 + h[1].0 + h[2].0 + h[3].0) / 4.0,
        (h[0].1 + h[1].1 + h[2].1 + h[3].1) / 4.0,
    );
    let guess = vision::outline::Ellipse {
        centre: c,
        u: ((h[0].0 - h[2].0) / 2.0, (h[0].1 - h[2].1) / 2.0),
        v: ((h[1].0 - h[3].0) / 2.0, (h[1].1 - h[3].1) / 2.0),
    };
    let e = vision::outline::refine_ellipse(img, &guess, cfg)
        .map_err(|cause| SpecError::Ellipse { camera, cause })?;
    let (c, u, v) = (e.centre, e.u, e.v);
    Ok([
        (c.0 + u.0, c.1 + u.1),
        (c.0 + v.0, c.1 + v.1),
        (c.0 - u.0, c.1 - u.1),
        (c.0 - v.0, c.1 - v.1),
    ])
}

fn intrinsics(head: &HeadModel, i: usize) -> Intrinsics {
    *head.intrinsics(if i == 0 {
        geometry::CameraId::Left
    } else {
        geometry::CameraId::Right
    })
}

fn refined(
    img: &GrayView<'_>,
    corners: &[(f64, f64)],
    cfg: &OutlineConfig,
    camera: &'static str,
) -> Result<Vec<(f64, f64)>, SpecError> {
    refine_outline(img, corners, cfg)
        .map(|r| r.corners)
        .map_err(|cause| SpecError::Outline { camera, cause })
}

/// The support's normal for a face within `support_snap` of horizontal; the fitted
/// normal made horizontal for one within it of vertical; else the fitted one.
fn snap_normal(face: &mut Face, opt: &SpecOptions) -> NormalSource {
    if !(opt.support_snap > 0.0) {
        return NormalSource::Fitted;
    }
    let up = opt.support_normal;
    let n = face.normal;
    let from_up = n.dot(&up).clamp(-1.0, 1.0).acos();
    if from_up <= opt.support_snap {
        face.normal = up;
        return NormalSource::Support;
    }
    if (from_up - std::f64::consts::FRAC_PI_2).abs() <= opt.support_snap
        && let Some(h) = Unit::try_new(n.into_inner() - up.into_inner() * n.dot(&up), 1e-6)
    {
        face.normal = h;
        return NormalSource::Upright;
    }
    NormalSource::Fitted
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use geometry::CameraId;
    use nalgebra::{Point3, Rotation3};

    /// A box's top face 8 x 6 cm, turned 20 deg, 1.2 m out and 30 cm below the head
    /// (tilted 4 deg: a little off the support's horizontal), the head fixated on it.
    fn top_face(tilt_deg: f64) -> (HeadModel, [f64; 4], Vec<Point3<f64>>) {
        let head = HeadModel::ptu_default();
        let c = Point3::new(0.05, 1.2, -0.3);
        let r = Rotation3::from_axis_angle(&Vector3::z_axis(), 20f64.to_radians())
            * Rotation3::from_axis_angle(&Vector3::x_axis(), tilt_deg.to_radians());
        let corners = [(-0.04, -0.03), (0.04, -0.03), (0.04, 0.03), (-0.04, 0.03)]
            .iter()
            .map(|&(a, b)| c + r * Vector3::new(a, b, 0.0))
            .collect();
        let sol = head.fixate(&c, &[0.0; 4]).unwrap();
        let j = sol.joints.as_slice();
        (head, [j[0], j[1], j[2], j[3]], corners)
    }

    fn px(head: &HeadModel, j: &[f64; 4], cam: CameraId, pts: &[Point3<f64>]) -> Vec<(f64, f64)> {
        let v = head.view(cam, j).unwrap();
        pts.iter()
            .map(|p| {
                let q = v.project(p).unwrap();
                (q.x, q.y)
            })
            .collect()
    }

    fn options(snap_deg: f64) -> SpecOptions {
        SpecOptions {
            refine: false,
            outline: OutlineConfig::default(),
            support_snap: snap_deg.to_radians(),
            support_normal: Vector3::z_axis(),
            standoff_m: 0.1,
        }
    }

    fn specified(tilt_deg: f64, snap_deg: f64) -> (Specified, Vec<Point3<f64>>) {
        let (head, j, truth) = top_face(tilt_deg);
        let o = Outlines {
            left: px(&head, &j, CameraId::Left, &truth),
            right: px(&head, &j, CameraId::Right, &truth),
            edge: 1,
        };
        let optics = Optics {
            head: &head,
            distortion: &[Radial::default(); 2],
        };
        (
            specify(&optics, &j, None, &o, &options(snap_deg)).unwrap(),
            truth,
        )
    }

    #[test]
    fn exact_outlines_give_the_face_its_residuals_and_the_closing_across_the_edge() {
        let (s, truth) = specified(0.0, 0.0);
        let mid = truth.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / 4.0;
        assert!((Vector3::from(s.spec.midpoint) - mid).norm() < 1e-6);
        assert!((Vector3::from(s.spec.normal) - Vector3::z()).norm() < 1e-6);
        // Edge 1 runs along the face's short side (local y): the fingers close along x.
        let x = Rotation3::from_axis_angle(&Vector3::z_axis(), 20f64.to_radians()) * Vector3::x();
        assert!(Vector3::from(s.spec.closing).dot(&x).abs() > 1.0 - 1e-9);
        assert_eq!((s.spec.corners, s.spec.edge), (4, 1));
        assert!(s.spec.residual_px[..4].iter().all(|r| *r < 1e-6));
        assert_eq!(s.normal_source, NormalSource::Fitted);
        s.spec.check().unwrap();
    }

    #[test]
    fn a_face_near_horizontal_takes_the_support_normal_and_keeps_the_fitted_one_beside() {
        let (s, _) = specified(4.0, 8.0);
        assert_eq!(s.normal_source, NormalSource::Support);
        assert_eq!(s.spec.normal, [0.0, 0.0, 1.0]);
        let fitted = Vector3::from(s.spec.fitted_normal);
        assert!((fitted.dot(&Vector3::z()).acos().to_degrees() - 4.0).abs() < 1e-6);
        s.spec.check().unwrap();
        // Beyond the snap angle the fitted normal stays.
        let (s, _) = specified(12.0, 8.0);
        assert_eq!(s.normal_source, NormalSource::Fitted);
    }

    #[test]
    fn an_outline_that_finds_no_edge_names_its_image() {
        let (head, j, truth) = top_face(0.0);
        let o = Outlines {
            left: px(&head, &j, CameraId::Left, &truth),
            right: px(&head, &j, CameraId::Right, &truth),
            edge: 0,
        };
        let flat = vec![128u8; 640 * 480];
        let img = GrayView::new(&flat, 640, 480, 640).unwrap();
        let optics = Optics {
            head: &head,
            distortion: &[Radial::default(); 2],
        };
        let opt = SpecOptions {
            refine: true,
            ..options(0.0)
        };
        let e = specify(&optics, &j, Some([img, img]), &o, &opt).unwrap_err();
        assert!(
            matches!(e, SpecError::Outline { camera: "left", .. }),
            "{e}"
        );
        assert!(
            e.to_string().starts_with("the left outline: no edge found"),
            "{e}"
        );
        // More corners than a message holds.
        let many = Outlines {
            left: vec![(1.0, 1.0); 17],
            right: vec![(1.0, 1.0); 17],
            edge: 0,
        };
        let e = specify(&optics, &j, None, &many, &options(0.0)).unwrap_err();
        assert_eq!(e, SpecError::TooManyCorners { got: 17 });
    }

    #[test]
    fn a_lid_outlined_by_two_ellipses_is_a_round_face_with_any_closing_line() {
        let head = HeadModel::ptu_default();
        // A 4 cm lid turned 40 deg toward the head, 1.2 m out.
        let c = Point3::new(0.05, 1.2, -0.22);
        let r = Rotation3::from_axis_angle(&Vector3::x_axis(), 40f64.to_radians());
        let sol = head.fixate(&c, &[0.0; 4]).unwrap();
        let j = sol.joints.as_slice();
        let j = [j[0], j[1], j[2], j[3]];
        // Handles: the images of rim points at 0, 90, 180, 270 deg are the ends of
        // two conjugate diameters only under an affine camera; at 1.2 m close enough
        // for a 4 cm lid (the centre comes out within a millimetre).
        let handles = |cam: CameraId| -> [(f64, f64); 4] {
            let v = head.view(cam, &j).unwrap();
            [0.0f64, 90.0, 180.0, 270.0].map(|a| {
                let a = a.to_radians();
                let p = v
                    .project(&(c + r * Vector3::new(a.cos(), a.sin(), 0.0) * 0.04))
                    .unwrap();
                (p.x, p.y)
            })
        };
        let optics = Optics {
            head: &head,
            distortion: &[Radial::default(); 2],
        };
        let s = specify_round(
            &optics,
            &j,
            None,
            &handles(CameraId::Left),
            &handles(CameraId::Right),
            &options(0.0),
        )
        .unwrap();
        s.spec.check().unwrap();
        assert_eq!(s.spec.closing, [0.0; 3]);
        assert!(
            (Vector3::from(s.spec.midpoint) - c.coords).norm() < 1e-3,
            "{:?}",
            s.spec.midpoint
        );
        let n = r * Vector3::z();
        assert!(Vector3::from(s.spec.normal).dot(&n) > 2f64.to_radians().cos());
        assert!((s.radius_m.unwrap() - 0.04).abs() < 1e-3);
    }
}
