use super::*;
use crate::rng::XorShift64;
use nalgebra::{Rotation3, Vector2};

/// An 8 x 6 cm face centred at `centre`, its long side `x` and short side `y`; the head
/// fixated on it.
fn face_at(
    centre: Point3<f64>,
    x: Vector3<f64>,
    y: Vector3<f64>,
) -> (HeadModel, Vec<f64>, Vec<Point3<f64>>) {
    let head = HeadModel::ptu_default();
    let corners = [(-0.04, -0.03), (0.04, -0.03), (0.04, 0.03), (-0.04, 0.03)]
        .iter()
        .map(|&(a, b)| centre + x * a + y * b)
        .collect();
    let zeros = vec![0.0; head.joint_count()];
    let joints = head
        .fixate(&centre, &zeros)
        .unwrap()
        .joints
        .as_slice()
        .to_vec();
    (head, joints, corners)
}

/// A box's top face, turned 20 deg about the vertical, 1.45 m in front of the head and
/// 25 cm below it (the table is 35 cm below).
fn scene() -> (HeadModel, Vec<f64>, Vec<Point3<f64>>) {
    let r = Rotation3::from_axis_angle(&Vector3::z_axis(), 20f64.to_radians());
    face_at(
        Point3::new(0.10, 1.45, -0.25),
        r * Vector3::x(),
        r * Vector3::y(),
    )
}

/// A box's front face at the same place, square to the line of sight.
fn front() -> (HeadModel, Vec<f64>, Vec<Point3<f64>>, Vector3<f64>) {
    let c = Point3::new(0.10, 1.45, -0.25);
    let sight = Unit::new_normalize(c - Point3::origin());
    let across = Unit::new_normalize(sight.cross(&Vector3::z()));
    let (head, joints, corners) = face_at(c, across.into_inner(), across.cross(&sight));
    (head, joints, corners, -sight.into_inner())
}

fn pixels(
    head: &HeadModel,
    joints: &[f64],
    cam: CameraId,
    pts: &[Point3<f64>],
) -> Vec<Point2<f64>> {
    let v = head.view(cam, joints).unwrap();
    pts.iter().map(|p| v.project(p).unwrap()).collect()
}

#[test]
fn exact_corners_give_the_face_and_a_grasp_across_the_chosen_edge() {
    let (head, joints, truth) = scene();
    let l = pixels(&head, &joints, CameraId::Left, &truth);
    let r = pixels(&head, &joints, CameraId::Right, &truth);
    let face = triangulate_face(&head, &joints, &l, &r).unwrap();
    let centre = Point3::new(0.10, 1.45, -0.25);
    assert!((face.centre - centre).norm() < 1e-9);
    assert!(
        (face.normal.into_inner() - Vector3::z()).norm() < 1e-9,
        "{:?}",
        face.normal
    );
    assert!(face.fit_rms_m < 1e-9 && face.corners.iter().all(|c| c.residual_px < 1e-6));
    // Edge 0 runs along the face's long side (x turned by 20 deg): the fingers close
    // across it, along the short side.
    let g = grasp_face(&face, 0, 0.08).unwrap();
    let r = Rotation3::from_axis_angle(&Vector3::z_axis(), 20f64.to_radians());
    assert!(g.edge.dot(&(r * Vector3::x())).abs() > 1.0 - 1e-9);
    assert!(g.closing.dot(&(r * Vector3::y())).abs() > 1.0 - 1e-9);
    assert!(g.closing.dot(&face.normal).abs() < 1e-12);
    assert!((g.approach.into_inner() + Vector3::z()).norm() < 1e-9);
    assert!((g.standoff - (centre + Vector3::z() * 0.08)).norm() < 1e-9);
    // The last edge closes the outline (corner 3 back to corner 0): along y.
    let g3 = grasp_face(&face, 3, 0.08).unwrap();
    assert!(g3.edge.dot(&(r * Vector3::y())).abs() > 1.0 - 1e-9);
}

/// Corners dragged carelessly: every pixel off by up to ±3 px in x and y, on its own,
/// 500 outlines; the midpoint's error and the normal's (p50, p90, max).
fn careless(
    head: &HeadModel,
    joints: &[f64],
    truth: &[Point3<f64>],
    normal: Vector3<f64>,
) -> ([f64; 3], [f64; 3], usize) {
    let l0 = pixels(head, joints, CameraId::Left, truth);
    let r0 = pixels(head, joints, CameraId::Right, truth);
    let centre = Point3::from(truth.iter().map(|p| p.coords).sum::<Vector3<f64>>() / 4.0);
    let mut rng = XorShift64::new(11);
    let mut jitter = |p: &Point2<f64>| p + Vector2::new(rng.range(-3.0, 3.0), rng.range(-3.0, 3.0));
    let (mut pos, mut ang, mut refused) = (Vec::new(), Vec::new(), 0);
    for _ in 0..500 {
        let l: Vec<_> = l0.iter().map(&mut jitter).collect();
        let r: Vec<_> = r0.iter().map(&mut jitter).collect();
        match triangulate_face(head, joints, &l, &r) {
            Ok(f) => {
                pos.push((f.centre - centre).norm() * 1e3);
                ang.push(f.normal.angle(&normal).to_degrees());
            }
            Err(_) => refused += 1,
        }
    }
    let pct = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        let at = |q: f64| v[((v.len() - 1) as f64 * q) as usize];
        [at(0.5), at(0.9), at(1.0)]
    };
    (pct(&mut pos), pct(&mut ang), refused)
}

/// What stereo geometry allows: 0.32 m baseline, f = 600 px, 1.45 m away is 11 mm of
/// depth per pixel of disparity, and each corner's disparity is off by up to 6 px; the
/// mean of four corners leaves the midpoint's depth at about ±14 mm (1 sigma), and an
/// 8 cm face seen square on tilts by tens of degrees. So ±3 px on every corner cannot
/// give the midpoint to 5 mm nor the normal to 3 deg: the outline must be snapped to
/// the image's corners first (sub-pixel), which is the UI's job before this library.
/// Measured here (midpoint 10 / 22 / 37 mm p50 / p90 / max, front face's normal
/// 30 / 46 deg p50 / p90), printed, and bounded so a regression shows.
#[test]
fn corners_off_by_up_to_three_pixels_move_the_face_by_centimetres_at_most() {
    let (head, joints, truth) = scene();
    let (top_pos, top_ang, top_refused) = careless(&head, &joints, &truth, Vector3::z());
    let (head, joints, corners, normal) = front();
    let (front_pos, front_ang, front_refused) = careless(&head, &joints, &corners, normal);
    eprintln!(
        "+-3 px per corner, 8 x 6 cm face at 1.45 m (p50 / p90 / max):\n  top face (seen 81 deg from its normal): midpoint {:.1} / {:.1} / {:.1} mm, normal {:.1} / {:.1} / {:.1} deg, {top_refused} of 500 refused\n  front face (seen square on): midpoint {:.1} / {:.1} / {:.1} mm, normal {:.1} / {:.1} / {:.1} deg, {front_refused} of 500 refused",
        top_pos[0],
        top_pos[1],
        top_pos[2],
        top_ang[0],
        top_ang[1],
        top_ang[2],
        front_pos[0],
        front_pos[1],
        front_pos[2],
        front_ang[0],
        front_ang[1],
        front_ang[2]
    );
    assert!(
        front_pos[1] < 30.0 && top_pos[1] < 30.0,
        "{front_pos:?} {top_pos:?}"
    );
    // An outline the library refuses (edge-on normal, corners that do not match) is
    // one a person would redo: rare on a face seen square on.
    assert!(
        front_refused <= 5 && top_refused <= 50,
        "{front_refused} {top_refused}"
    );
}

#[test]
fn bad_outlines_are_refused_with_what_is_wrong() {
    let (head, joints, truth, _) = front();
    let l = pixels(&head, &joints, CameraId::Left, &truth);
    let r = pixels(&head, &joints, CameraId::Right, &truth);
    let err =
        |l: &[Point2<f64>], r: &[Point2<f64>]| triangulate_face(&head, &joints, l, r).unwrap_err();
    assert!(matches!(
        err(&l, &r[..3]),
        FaceError::CountMismatch { left: 4, right: 3 }
    ));
    assert!(matches!(
        err(&l[..2], &r[..2]),
        FaceError::CornerCount { got: 2 }
    ));
    let mut out = l.clone();
    out[2] = Point2::new(700.0, 10.0);
    let e = err(&out, &r);
    assert!(
        matches!(
            e,
            FaceError::OutsideImage {
                camera: CameraId::Left,
                index: 2,
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("640 x 480"), "{e}");
    let mut nan = r.clone();
    nan[1].x = f64::NAN;
    assert!(matches!(
        err(&l, &nan),
        FaceError::NonFinite {
            camera: CameraId::Right,
            index: 1
        }
    ));
    // The right outline's corners in another order: corner 0 is not corner 0.
    let mut turned = r.clone();
    turned.rotate_left(1);
    assert!(
        matches!(err(&l, &turned), FaceError::Mismatched { .. }),
        "{}",
        err(&l, &turned)
    );
    // Three corners on a line, the fourth on the first.
    let line = |cam| {
        let a = truth[0];
        let b = truth[1];
        pixels(&head, &joints, cam, &[a, nalgebra::center(&a, &b), b, a])
    };
    let e = err(&line(CameraId::Left), &line(CameraId::Right));
    assert!(matches!(e, FaceError::Degenerate { .. }), "{e}");
    // A face standing edge-on to the head: its normal is square to the line of sight.
    let c = Point3::new(0.10, 1.45, -0.25);
    let sight = Unit::new_normalize(c - Point3::origin());
    let across = Unit::new_normalize(sight.cross(&Vector3::z()));
    let up = Unit::new_normalize(across.cross(&sight));
    // In the plane spanned by the sight line and `up`: normal = `across`, 90 deg off.
    let edge_on: Vec<_> = [(-0.04, -0.03), (0.04, -0.03), (0.04, 0.03), (-0.04, 0.03)]
        .iter()
        .map(|&(s, u)| c + sight.into_inner() * s + up.into_inner() * u)
        .collect();
    let e = err(
        &pixels(&head, &joints, CameraId::Left, &edge_on),
        &pixels(&head, &joints, CameraId::Right, &edge_on),
    );
    assert!(matches!(e, FaceError::EdgeOn { .. }), "{e}");
    let face = triangulate_face(&head, &joints, &l, &r).unwrap();
    assert!(matches!(
        grasp_face(&face, 4, 0.08),
        Err(FaceError::NoSuchEdge {
            edge: 4,
            corners: 4
        })
    ));
    assert!(matches!(
        grasp_face(&face, 0, f64::NAN),
        Err(FaceError::BadStandoff { .. })
    ));
    assert!(matches!(
        grasp_face(&face, 0, -0.1),
        Err(FaceError::BadStandoff { .. })
    ));
}

#[test]
fn a_corner_in_one_image_lies_on_its_epipolar_segment_in_the_other() {
    let (head, joints, truth) = scene();
    let l = pixels(&head, &joints, CameraId::Left, &truth);
    let r = pixels(&head, &joints, CameraId::Right, &truth);
    for (pl, pr) in l.iter().zip(&r) {
        let Segment { a, b } = epipolar_segment(&head, &joints, CameraId::Left, pl, 1.0, 2.0)
            .unwrap()
            .unwrap();
        // The right pixel is on the segment: its distance from the line through a, b.
        let (ab, ap) = (b - a, pr - a);
        let off = (ab.x * ap.y - ab.y * ap.x).abs() / ab.norm();
        let t = ab.dot(&ap) / ab.norm_squared();
        assert!(off < 1e-6 && (0.0..=1.0).contains(&t), "{off} {t}");
    }
}
