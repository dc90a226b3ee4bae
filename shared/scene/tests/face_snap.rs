//! A face outlined carelessly on the rendered scene, snapped and triangulated: the
//! pipeline of issue #18's grasp specification without the browser. A box stands on
//! the default scene's table 1.45 m from the head; a person's corners land up to ±3 px
//! off each true corner in each image; the outline is left as dragged, or each corner
//! snapped in its own window (`vision::corner`), or each side fitted along the image's
//! edge (`vision::outline`), and the face is triangulated through the head
//! (`geometry::face`).
#![allow(clippy::unwrap_used)]

use geometry::face::{Face, FaceError, Segment, epipolar_segment, triangulate_face};
use geometry::{CameraId, HeadModel};
use nalgebra::{Isometry3, Point2, Point3, Translation3, UnitQuaternion, Vector3};
use scene::{Renderer, Scene, Shape};
use vision::GrayView;
use vision::corner::{SnapConfig, snap_corner};
use vision::outline::{OutlineConfig, match_along, refine_outline};

const BOX: [f64; 3] = [0.08, 0.06, 0.12];

/// The default scene with its target made a box standing at (0.10, 1.45) on the table,
/// turned 20 deg.
fn scene() -> (Scene, Isometry3<f64>) {
    let text = include_str!("../../../config/scenes/default.toml");
    let mut s = Scene::from_toml_str(text, "config/scenes/default.toml").unwrap();
    let pose = Isometry3::from_parts(
        Translation3::new(0.10, 1.45, -0.35 + BOX[2] / 2.0),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 20f64.to_radians()),
    );
    let t = s
        .objects
        .iter_mut()
        .find(|o| o.role == scene::Role::Target)
        .unwrap();
    t.primitive.shape = Shape::Box;
    t.primitive.size = Vector3::from(BOX);
    t.world_from_object = pose;
    (s, pose)
}

/// The box's face with outward local normal `n` (one of ±x, ±y, ±z): its four corners
/// in order around it.
fn face_corners(pose: &Isometry3<f64>, n: Vector3<f64>) -> Vec<Point3<f64>> {
    let h = Vector3::from(BOX) * 0.5;
    let i = n.iamax();
    let (a, b) = ((i + 1) % 3, (i + 2) % 3);
    [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
        .iter()
        .map(|&(sa, sb)| {
            let mut p = n.component_mul(&h);
            p[a] = sa * h[a];
            p[b] = sb * h[b];
            pose * Point3::from(p)
        })
        .collect()
}

/// Luma of a rendered RGB8 image.
fn gray(rgb: &[u8]) -> Vec<u8> {
    rgb.chunks_exact(3)
        .map(|p| {
            (0.299 * f64::from(p[0]) + 0.587 * f64::from(p[1]) + 0.114 * f64::from(p[2])).round()
                as u8
        })
        .collect()
}

/// What is done to a careless outline before it is triangulated.
#[derive(Clone, Copy, PartialEq)]
enum Help {
    None,
    /// Each corner snapped in its own window.
    CornerSnap,
    /// Each side fitted along the image's edge, corners where the sides cross.
    SideLines,
}

/// Careless corners (true pixel + `offsets`), helped, triangulated.
fn outline(
    head: &HeadModel,
    joints: &[f64],
    images: &[Vec<u8>; 2],
    corners: &[Point3<f64>],
    offsets: &[[f64; 2]],
    help: Help,
) -> Result<Face, FaceError> {
    let mut px: [Vec<Point2<f64>>; 2] = [Vec::new(), Vec::new()];
    for (k, cam) in CameraId::BOTH.into_iter().enumerate() {
        let v = head.view(cam, joints).unwrap();
        let img = GrayView::new(&images[k], 640, 480, 640).unwrap();
        let guesses: Vec<(f64, f64)> = corners
            .iter()
            .zip(&offsets[4 * k..])
            .map(|(c, off)| {
                let t = v.project(c).unwrap();
                (t.x + off[0], t.y + off[1])
            })
            .collect();
        let helped = match help {
            Help::None => guesses,
            Help::CornerSnap => guesses
                .iter()
                .map(|g| snap_corner(&img, *g, &SnapConfig::default()).point_or(*g))
                .collect(),
            // An outline whose sides find no edge is left as dragged.
            Help::SideLines => refine_outline(&img, &guesses, &OutlineConfig::default())
                .map_or(guesses, |r| r.corners),
        };
        px[k].extend(helped.iter().map(|&(x, y)| Point2::new(x, y)));
    }
    triangulate_face(head, joints, &px[0], &px[1])
}

/// The head's joints with both cameras on `p`.
fn fixated(head: &HeadModel, p: &Point3<f64>) -> Vec<f64> {
    let zeros = vec![0.0; head.joint_count()];
    head.fixate(p, &zeros).unwrap().joints.as_slice().to_vec()
}

/// The scene in both cameras at `joints`, as gray images.
fn render(scene: &Scene, head: &HeadModel, joints: &[f64]) -> [Vec<u8>; 2] {
    let mut renderer = Renderer::new();
    [CameraId::Left, CameraId::Right].map(|cam| {
        let v = head.view(cam, joints).unwrap();
        let mut rgb = vec![0u8; 640 * 480 * 3];
        renderer
            .render(
                scene,
                None,
                &v.world_from_camera,
                &v.intrinsics,
                7 + cam.index() as u64,
                &mut rgb,
                640 * 3,
            )
            .unwrap();
        gray(&rgb)
    })
}

#[test]
fn careless_outlines_fitted_to_the_rendered_box_give_its_front_face_to_five_millimetres() {
    let (scene, pose) = scene();
    let head = HeadModel::ptu_default();
    let top = face_corners(&pose, Vector3::z());
    let top_centre = pose * Point3::new(0.0, 0.0, BOX[2] / 2.0);
    let joints = fixated(&head, &top_centre);
    let images = render(&scene, &head, &joints);
    // The face toward the head: local -y turned 20 deg faces the head best.
    let front = face_corners(&pose, -Vector3::y());
    let front_normal = pose.rotation * -Vector3::y();
    let mut rng = geometry::rng::XorShift64::new(5);
    let helps = [Help::None, Help::CornerSnap, Help::SideLines];
    // [help][face] -> (worst midpoint error m, worst normal error deg, refused)
    let mut worst = [[(0.0f64, 0.0f64, 0u32); 2]; 3];
    for _ in 0..40 {
        let offsets: Vec<[f64; 2]> = (0..8)
            .map(|_| [rng.range(-3.0, 3.0), rng.range(-3.0, 3.0)])
            .collect();
        for (f, (corners, normal)) in [(&top, Vector3::z()), (&front, front_normal)]
            .into_iter()
            .enumerate()
        {
            let centre = Point3::from(corners.iter().map(|p| p.coords).sum::<Vector3<f64>>() / 4.0);
            for (h, help) in helps.iter().enumerate() {
                let w = &mut worst[h][f];
                match outline(&head, &joints, &images, corners, &offsets, *help) {
                    Ok(face) => {
                        w.0 = w.0.max((face.centre - centre).norm());
                        w.1 = w.1.max(face.normal.angle(&normal).to_degrees());
                    }
                    Err(_) => w.2 += 1,
                }
            }
        }
    }
    for (h, name) in ["as dragged", "corners snapped", "sides fitted"]
        .iter()
        .enumerate()
    {
        let [t, f] = worst[h];
        eprintln!(
            "40 outlines +-3 px per corner, {name}: top face midpoint <= {:.1} mm, normal <= {:.1} deg, {} refused; front face <= {:.1} mm, <= {:.1} deg, {} refused",
            t.0 * 1e3,
            t.1,
            t.2,
            f.0 * 1e3,
            f.1,
            f.2
        );
    }
    // Measured 2026-12-22 (see docs/benchmarks.md "Grasp specification"): the front
    // face's midpoint <= 34 mm as dragged, <= 14 mm with each corner snapped in its own
    // window (a staircase edge is read to +-0.5 px there, and a window that misses the
    // corner leaves it 3 px off), <= 2.5 mm with each side fitted along the image's edge
    // (the normal still <= 7.6 deg: depth differences across an 8 cm face). The top
    // face is a sliver 5-7 px tall from a head 23 cm above it at 1.45 m: its sides lie
    // closer than the outline's own error, the fit fails and the outline stays as
    // dragged (35 mm).
    let [_, snap_front] = worst[1];
    let [_, lines_front] = worst[2];
    assert!(
        snap_front.0 < worst[0][1].0,
        "snapping did not help: {worst:?}"
    );
    assert_eq!(lines_front.2, 0, "{worst:?}");
    assert!(
        lines_front.0 <= 0.005,
        "front face midpoint {:.1} mm off",
        lines_front.0 * 1e3
    );
}

/// The outline placed (carelessly) in the left image only: each refined corner is
/// looked for in the right image along its epipolar segment (1 to 2 m along the ray),
/// the proposals refined onto the right image's edges, and the face triangulated.
#[test]
fn an_outline_in_one_image_is_proposed_in_the_other_along_the_epipolar_lines() {
    let (scene, pose) = scene();
    let head = HeadModel::ptu_default();
    let front = face_corners(&pose, -Vector3::y());
    let centre = Point3::from(front.iter().map(|p| p.coords).sum::<Vector3<f64>>() / 4.0);
    let joints = fixated(&head, &centre);
    let images = render(&scene, &head, &joints);
    let (l_img, r_img) = (
        GrayView::new(&images[0], 640, 480, 640).unwrap(),
        GrayView::new(&images[1], 640, 480, 640).unwrap(),
    );
    let left = head.view(CameraId::Left, &joints).unwrap();
    let mut rng = geometry::rng::XorShift64::new(9);
    let (mut worst, mut failed) = (0.0f64, 0);
    for _ in 0..40 {
        let guess: Vec<(f64, f64)> = front
            .iter()
            .map(|c| {
                let t = left.project(c).unwrap();
                (t.x + rng.range(-3.0, 3.0), t.y + rng.range(-3.0, 3.0))
            })
            .collect();
        let Ok(l) = refine_outline(&l_img, &guess, &OutlineConfig::default()) else {
            failed += 1;
            continue;
        };
        let proposed: Option<Vec<(f64, f64)>> = l
            .corners
            .iter()
            .map(|&(x, y)| {
                let Segment { a, b } =
                    epipolar_segment(&head, &joints, CameraId::Left, &Point2::new(x, y), 1.0, 2.0)
                        .unwrap()?;
                match_along(&l_img, (x, y), &r_img, (a.x, a.y), (b.x, b.y), 6, 0.7)
                    .map(|m| (m.x, m.y))
            })
            .collect();
        let Some(proposed) = proposed else {
            failed += 1;
            continue;
        };
        let Ok(r) = refine_outline(&r_img, &proposed, &OutlineConfig::default()) else {
            failed += 1;
            continue;
        };
        let px = |c: &[(f64, f64)]| {
            c.iter()
                .map(|&(x, y)| Point2::new(x, y))
                .collect::<Vec<_>>()
        };
        match triangulate_face(&head, &joints, &px(&l.corners), &px(&r.corners)) {
            Ok(f) => worst = worst.max((f.centre - centre).norm()),
            Err(_) => failed += 1,
        }
    }
    eprintln!(
        "40 left outlines +-3 px, proposed in the right image along the epipolar lines: front face midpoint <= {:.1} mm, {failed} failed",
        worst * 1e3
    );
    assert_eq!(failed, 0);
    assert!(worst <= 0.005, "{:.1} mm", worst * 1e3);
}
