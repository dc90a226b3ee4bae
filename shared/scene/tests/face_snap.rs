//! A face outlined carelessly on the rendered scene, snapped and triangulated: the
//! pipeline of issue #18's grasp specification without the browser. A box stands on
//! the default scene's table 1.45 m from the head; a person's corners land up to ±3 px
//! off each true corner in each image; each is snapped onto the image's own corner
//! (`vision::corner`) and the face is triangulated through the head (`geometry::face`).
#![allow(clippy::unwrap_used)]

use geometry::face::{Face, FaceError, triangulate_face};
use geometry::{CameraId, HeadModel};
use nalgebra::{Isometry3, Point2, Point3, Translation3, UnitQuaternion, Vector3};
use scene::{Renderer, Scene, Shape};
use vision::GrayView;
use vision::corner::{SnapConfig, snap_corner};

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

/// Careless corners (true pixel + `offsets`), snapped, triangulated.
fn outline(
    head: &HeadModel,
    joints: &[f64],
    images: &[Vec<u8>; 2],
    corners: &[Point3<f64>],
    offsets: &[[f64; 2]],
    snap: bool,
) -> Result<Face, FaceError> {
    let mut px: [Vec<Point2<f64>>; 2] = [Vec::new(), Vec::new()];
    for (k, cam) in CameraId::BOTH.into_iter().enumerate() {
        let v = head.view(cam, joints).unwrap();
        let img = GrayView::new(&images[k], 640, 480, 640).unwrap();
        for (c, off) in corners.iter().zip(&offsets[4 * k..]) {
            let t = v.project(c).unwrap();
            let guess = (t.x + off[0], t.y + off[1]);
            let (x, y) = if snap {
                snap_corner(&img, guess, &SnapConfig::default()).point_or(guess)
            } else {
                guess
            };
            px[k].push(Point2::new(x, y));
        }
    }
    triangulate_face(head, joints, &px[0], &px[1])
}

#[test]
fn careless_corners_snapped_on_the_rendered_box_give_its_faces_better_than_unsnapped() {
    let (scene, pose) = scene();
    let head = HeadModel::ptu_default();
    let top = face_corners(&pose, Vector3::z());
    let top_centre = pose * Point3::new(0.0, 0.0, BOX[2] / 2.0);
    let zeros = vec![0.0; head.joint_count()];
    let joints = head
        .fixate(&top_centre, &zeros)
        .unwrap()
        .joints
        .as_slice()
        .to_vec();
    let mut renderer = Renderer::new();
    let images = [CameraId::Left, CameraId::Right].map(|cam| {
        let v = head.view(cam, &joints).unwrap();
        let mut rgb = vec![0u8; 640 * 480 * 3];
        renderer
            .render(
                &scene,
                None,
                &v.world_from_camera,
                &v.intrinsics,
                7 + cam.index() as u64,
                &mut rgb,
                640 * 3,
            )
            .unwrap();
        gray(&rgb)
    });
    // The face toward the head: local -y turned 20 deg faces the head best.
    let front = face_corners(&pose, -Vector3::y());
    let front_normal = pose.rotation * -Vector3::y();
    let mut rng = geometry::rng::XorShift64::new(5);
    let mut worst = [[0.0f64; 2]; 2];
    let (mut raw_worst, mut raw_refused, mut refused) = ([0.0f64; 2], [0; 2], [0; 2]);
    for _ in 0..40 {
        let offsets: Vec<[f64; 2]> = (0..8)
            .map(|_| [rng.range(-3.0, 3.0), rng.range(-3.0, 3.0)])
            .collect();
        for (f, (corners, normal)) in [(&top, Vector3::z()), (&front, front_normal)]
            .into_iter()
            .enumerate()
        {
            let centre = Point3::from(corners.iter().map(|p| p.coords).sum::<Vector3<f64>>() / 4.0);
            match outline(&head, &joints, &images, corners, &offsets, true) {
                Ok(snapped) => {
                    let pos = (snapped.centre - centre).norm();
                    let ang = snapped.normal.angle(&normal).to_degrees();
                    worst[f] = [worst[f][0].max(pos), worst[f][1].max(ang)];
                }
                Err(_) => refused[f] += 1,
            }
            match outline(&head, &joints, &images, corners, &offsets, false) {
                Ok(raw) => raw_worst[f] = raw_worst[f].max((raw.centre - centre).norm()),
                Err(_) => raw_refused[f] += 1,
            }
        }
    }
    eprintln!(
        "40 careless outlines (+-3 px per corner), snapped: top face midpoint <= {:.1} mm, normal <= {:.2} deg, {} refused; front face <= {:.1} mm, <= {:.2} deg (unsnapped: midpoint <= {:.1} / {:.1} mm, {} / {} of 40 refused)",
        worst[0][0] * 1e3,
        worst[0][1],
        refused[0],
        worst[1][0] * 1e3,
        worst[1][1],
        raw_worst[0] * 1e3,
        raw_worst[1] * 1e3,
        raw_refused[0],
        raw_refused[1]
    );
    // Measured 2026-12-22: snapped, top face <= 23.5 mm / 9.4 deg (8 of 40 refused as
    // edge-on), front face <= 14.3 mm / 19 deg; unsnapped <= 35.5 / 33.8 mm. Far from
    // issue #18's 5 mm: the top face is a sliver 5-7 px tall from a head 23 cm above it
    // at 1.45 m, so a 6 px window mixes its corners; the renderer samples each pixel
    // once, so an edge is a staircase whose position a local window reads to +-0.5 px;
    // and a guess whose window misses the corner is left 3 px off. The next step is a
    // line fitted along each whole edge, corners as the lines' intersections. Bounded
    // here so that a regression shows.
    assert!(
        worst[1][0] < raw_worst[1],
        "snapping did not help: {worst:?} {raw_worst:?}"
    );
    assert!(worst[1][0] <= 0.020 && worst[0][0] <= 0.030, "{worst:?}");
}
