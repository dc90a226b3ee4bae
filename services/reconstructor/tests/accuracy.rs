//! Reconstruction accuracy on rendered images of the default scene, against the
//! scene's ground truth: the renderer draws, the tracker tracks, the reconstructor's
//! estimator recovers the object and the hand — the perception chain without
//! processes. Also the stereo-ellipses paper's table: θ between object and hand when
//! parallel, at about 45° and orthogonal.
#![allow(clippy::unwrap_used)]

use geometry::head::PtuHeadConfig;
use geometry::{HeadModel, StereoViews};
use messages::EllipseTrack;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use stages::reconstruct::estimate::{Estimate, estimate, refine_position};
use std::path::PathBuf;
use vision::{HueModel, MaskParams, RgbView, TrackOutcome, Tracker, TrackerConfig};

fn repo(p: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(p)
}

fn true_head() -> HeadModel {
    let v: toml::Value =
        toml::from_str(&std::fs::read_to_string(repo("config/camera.toml")).unwrap()).unwrap();
    let cfg: PtuHeadConfig = v["head"].clone().try_into().unwrap();
    cfg.build().unwrap()
}

fn scene_text() -> String {
    std::fs::read_to_string(repo("config/scenes/default.toml")).unwrap()
}

fn scene_of(text: &str) -> scene::Scene {
    scene::Scene::from_toml_str(text, "default.toml").unwrap()
}

/// The tracker models of config/trackers.toml.
fn model(name: &str) -> HueModel {
    let v: toml::Value =
        toml::from_str(&std::fs::read_to_string(repo("config/trackers.toml")).unwrap()).unwrap();
    let t = &v["targets"][name];
    let int = |k: &str| t[k].as_integer().unwrap();
    let hue = t["hue"].as_array().unwrap();
    let mask = MaskParams::new(int("smin") as u8, int("vmin") as u8, int("vmax") as u8).unwrap();
    HueModel::from_hue_range(
        hue[0].as_integer().unwrap() as u8,
        hue[1].as_integer().unwrap() as u8,
        int("bins") as usize,
        mask,
    )
    .unwrap()
}

fn to_message(t: &vision::Track) -> EllipseTrack {
    EllipseTrack {
        centroid: [t.centroid.x, t.centroid.y],
        axis_p1: [t.major_at_centroid.0.x, t.major_at_centroid.0.y],
        axis_p2: [t.major_at_centroid.1.x, t.major_at_centroid.1.y],
        size: [f64::from(t.rect.size.width), f64::from(t.rect.size.height)],
        ..EllipseTrack::default()
    }
}

/// The estimate and the position corrected for the silhouette's centroid (the
/// reconstructor's `shape = "cylinder"`).
fn perceive_refined(
    scene: &scene::Scene,
    head: &HeadModel,
    joints: &[f64],
    model: &HueModel,
) -> (Estimate, Point3<f64>) {
    let (e, l, r) = perceive_tracks(scene, None, head, joints, model);
    let views = StereoViews::from_head(head, joints).unwrap();
    let refined = refine_position(&views, &l, &r, &e.position, &e.axis);
    (e, refined)
}

/// Renders `frames` stereo pairs, tracks `model` in both and estimates from the last.
fn perceive(
    scene: &scene::Scene,
    tool: Option<&Isometry3<f64>>,
    head: &HeadModel,
    joints: &[f64],
    model: &HueModel,
) -> Estimate {
    perceive_tracks(scene, tool, head, joints, model).0
}

fn perceive_tracks(
    scene: &scene::Scene,
    tool: Option<&Isometry3<f64>>,
    head: &HeadModel,
    joints: &[f64],
    model: &HueModel,
) -> (Estimate, EllipseTrack, EllipseTrack) {
    let views = StereoViews::from_head(head, joints).unwrap();
    let k = views.left.intrinsics;
    let stride = k.width as usize * 3;
    let mut buf = vec![0u8; stride * k.height as usize];
    let mut r = scene::Renderer::new();
    let mut trackers = [
        Tracker::new(model.clone(), TrackerConfig::default()).unwrap(),
        Tracker::new(model.clone(), TrackerConfig::default()).unwrap(),
    ];
    let mut last = [None, None];
    for f in 0..8u64 {
        for (i, v) in [&views.left, &views.right].into_iter().enumerate() {
            r.render(
                scene,
                tool,
                &v.world_from_camera,
                &k,
                scene::frame_seed(1, 2 * f + i as u64),
                &mut buf,
                stride,
            )
            .unwrap();
            let view = RgbView::new(&buf, k.width as usize, k.height as usize, stride).unwrap();
            match trackers[i].step(view) {
                TrackOutcome::Tracked(t) => last[i] = Some(t),
                TrackOutcome::Lost(l) => panic!("lost in view {i} at frame {f}: {l:?}"),
            }
        }
    }
    let (l, r) = (to_message(&last[0].unwrap()), to_message(&last[1].unwrap()));
    let e = estimate(&views, &l, &r, &Vector3::z(), 0.4f64.to_radians()).unwrap();
    (e, l, r)
}

fn angle_deg(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    // Axes are lines: the sign does not matter.
    a.normalize()
        .dot(&b.normalize())
        .abs()
        .min(1.0)
        .acos()
        .to_degrees()
}

#[test]
fn default_target_position_within_5_mm_and_axis_within_2_degrees() {
    let sc = scene_of(&scene_text());
    let head = true_head();
    let truth = sc.target_truth().unwrap();
    let joints = head.fixate(&truth.centre, &[0.0; 4]).unwrap().joints;
    let e = perceive(&sc, None, &head, joints.as_slice(), &model("object"));
    let pos_err = (e.position - truth.centre).norm();
    let ax_err = angle_deg(&e.axis, &truth.axis);
    eprintln!(
        "target at {:.2} m: position error {:.1} mm, axis error {ax_err:.2} deg, plane angle {:.1} deg",
        truth.centre.coords.norm(),
        pos_err * 1e3,
        e.plane_angle.to_degrees()
    );
    assert!(e.from_planes);
    assert!(pos_err <= 0.005, "position error {:.1} mm", pos_err * 1e3);
    assert!(ax_err <= 2.0, "axis error {ax_err:.2} deg");
}

/// An axis close to the epipolar plane is poorly conditioned: the estimator must say
/// so (small plane angle, endpoint fallback) rather than present a confident axis.
#[test]
fn an_axis_near_the_epipolar_plane_is_flagged() {
    let text = scene_text().replacen(
        "rpy_deg = [0.0, 90.0, 70.0]",
        "rpy_deg = [0.0, 90.0, 25.0]",
        1,
    );
    let sc = scene_of(&text);
    let head = true_head();
    let truth = sc.target_truth().unwrap();
    let joints = head.fixate(&truth.centre, &[0.0; 4]).unwrap().joints;
    let e = perceive(&sc, None, &head, joints.as_slice(), &model("object"));
    eprintln!(
        "axis 25 deg from the baseline: plane angle {:.1} deg, axis error {:.1} deg, position error {:.1} mm",
        e.plane_angle.to_degrees(),
        angle_deg(&e.axis, &truth.axis),
        (e.position - truth.centre).norm() * 1e3
    );
    assert!(!e.from_planes && e.plane_angle.to_degrees() < 5.0);
    assert!(
        (e.position - truth.centre).norm() <= 0.005,
        "the position stays good"
    );
}

/// The hand posed near the target with its axis at `deg` to the target's, turned in the
/// vertical plane through the target's axis (so every case stays well conditioned).
fn tool_for_angle(sc: &scene::Scene, deg: f64) -> Isometry3<f64> {
    let truth = sc.target_truth().unwrap();
    let hand = sc.hand.as_ref().unwrap();
    let a = truth.axis.into_inner();
    let side = Vector3::z().cross(&a).normalize();
    let dir =
        UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(side), deg.to_radians()) * a;
    let rot = UnitQuaternion::rotation_between(&Vector3::z(), &dir).unwrap_or_else(|| {
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
    });
    // 15 cm above the target and 10 cm toward the head: clear of it in both views.
    let centre = truth.centre + Vector3::new(0.0, -0.10, 0.15);
    let world_from_hand = Isometry3::from_parts(Translation3::from(centre.coords), rot);
    world_from_hand * hand.tool_from_hand.inverse()
}

#[test]
fn paper_table_theta_parallel_45_and_orthogonal_within_1_degree() {
    let sc = scene_of(&scene_text());
    let head = true_head();
    let truth = sc.target_truth().unwrap();
    let mut errs = Vec::new();
    for deg in [0.0, 45.0, 90.0] {
        let tool = tool_for_angle(&sc, deg);
        let hand_truth = sc.hand_truth(&tool).unwrap();
        let mid = Point3::from((truth.centre.coords + hand_truth.centre.coords) * 0.5);
        let joints = head.fixate(&mid, &[0.0; 4]).unwrap().joints;
        let o = perceive(&sc, Some(&tool), &head, joints.as_slice(), &model("object"));
        let h = perceive(&sc, Some(&tool), &head, joints.as_slice(), &model("hand"));
        let true_theta = angle_deg(&truth.axis, &hand_truth.axis);
        eprintln!(
            "   object: axis {:.2} deg, position {:.1} mm; hand: axis {:.2} deg, position {:.1} mm",
            angle_deg(&o.axis, &truth.axis),
            (o.position - truth.centre).norm() * 1e3,
            angle_deg(&h.axis, &hand_truth.axis),
            (h.position - hand_truth.centre).norm() * 1e3
        );
        // Eq. 2 on the estimates, hand axis signed so o_t . o_h >= 0: theta in [0, 90].
        let oh = if o.axis.dot(&h.axis) < 0.0 {
            -h.axis.into_inner()
        } else {
            h.axis.into_inner()
        };
        let u = o.axis.cross(&oh);
        let theta = u.norm().min(1.0).asin().to_degrees();
        eprintln!(
            "hand at {deg:>2.0} deg: theta true {true_theta:.2}, estimated {theta:.2}, u = [{:.3}, {:.3}, {:.3}], planes {:.0}/{:.0} deg",
            u.x,
            u.y,
            u.z,
            o.plane_angle.to_degrees(),
            h.plane_angle.to_degrees()
        );
        errs.push((deg, theta, true_theta));
    }
    for (deg, theta, true_theta) in errs {
        assert!(
            (theta - true_theta).abs() <= 1.0,
            "{deg}: estimated {theta:.2} vs true {true_theta:.2}"
        );
    }
}

/// The default scene with its target moved, turned and resized.
fn scene_with_target(pos: [f64; 3], rpy: [f64; 3], size: [f64; 3]) -> scene::Scene {
    let mut v: toml::Value = toml::from_str(&scene_text()).unwrap();
    let objs = v.get_mut("objects").unwrap().as_array_mut().unwrap();
    let t = objs
        .iter_mut()
        .find(|o| o["role"].as_str() == Some("target"))
        .unwrap()
        .as_table_mut()
        .unwrap();
    let arr = |x: [f64; 3]| toml::Value::Array(x.iter().map(|f| toml::Value::Float(*f)).collect());
    t.insert("position".into(), arr(pos));
    t.insert("rpy_deg".into(), arr(rpy));
    t.insert("size".into(), arr(size));
    scene_of(&toml::to_string(&v).unwrap())
}

/// Leaning cylinders (14 × 4 cm, resting on the table) tilted 25° and 55° toward
/// eight directions, the head fixated on each: the axis from the back-projected planes
/// holds in every direction, and the centre corrected for where the silhouette has its
/// centroid (measured 2026-12-18: axis at most 0.6°, centre at most 1.5 mm; from the
/// raw centroids up to 7.8 mm, when the object leans toward the head and its top shows).
#[test]
fn a_leaning_cylinder_axis_within_2_degrees_and_centre_within_3_mm_whichever_way_it_leans() {
    let head = true_head();
    let (len, d) = (0.14, 0.04);
    let mut worst = (0.0f64, 0.0f64);
    for tilt in [25.0f64, 55.0] {
        for az in (0..360).step_by(45) {
            let t = tilt.to_radians();
            let z = -0.35 + 0.5 * len * t.cos() + 0.5 * d * t.sin();
            let sc = scene_with_target([-0.05, 1.30, z], [0.0, tilt, az as f64], [d, d, len]);
            let truth = sc.target_truth().unwrap();
            let joints = head.fixate(&truth.centre, &[0.0; 4]).unwrap().joints;
            let (e, refined) = perceive_refined(&sc, &head, joints.as_slice(), &model("object"));
            let ax = angle_deg(&e.axis, &truth.axis);
            let pos = (refined - truth.centre).norm();
            eprintln!(
                "tilt {tilt:>2} toward {az:>3} deg: axis {ax:.2} deg (planes {:.1} deg apart), position {:.1} mm ({:.1} mm from the raw centroids)",
                e.plane_angle.to_degrees(),
                pos * 1e3,
                (e.position - truth.centre).norm() * 1e3
            );
            assert!(e.from_planes, "tilt {tilt} az {az}: planes too close");
            worst = (worst.0.max(ax), worst.1.max(pos));
        }
    }
    assert!(worst.0 <= 2.0, "axis error up to {:.2} deg", worst.0);
    assert!(
        worst.1 <= 0.003,
        "position error up to {:.1} mm",
        worst.1 * 1e3
    );
}
