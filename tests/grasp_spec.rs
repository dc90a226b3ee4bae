//! A grasp specified on a face, without a browser (issue #18): `grasp run
//! config/grasp-spec.toml` waits for a spec; the test, playing a careless person,
//! outlines the box's top face in both images up to ±3 px off its true corners
//! (computed from the scene and the true head at the head's home joints), names an
//! edge, and `grasp spec` publishes it; the run must end in a grasp that succeeds on
//! the truth: the true tool centre within 5 mm of the true grasp point, the approach
//! within 3 deg of the true face's normal, the fingers within 5 deg of across the edge.
#![allow(clippy::unwrap_used)]

use geometry::{CameraId, HeadModel};
use nalgebra::{Point3, Vector3};
use std::time::{Duration, Instant};
use stereograsp_tests::*;

/// The top face of the target box of config/scenes/box.toml, corners in order around
/// it (edge 0 along the box's 12 cm side).
fn top_face() -> Vec<Point3<f64>> {
    let path = repo_root().join("config/scenes/box.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let s = scene::Scene::from_toml_str(&text, "config/scenes/box.toml").unwrap();
    let t = s.target().unwrap();
    let h = t.primitive.size / 2.0;
    [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
        .iter()
        .map(|&(a, b)| t.world_from_object * Point3::new(a * h.x, b * h.y, h.z))
        .collect()
}

/// The head's home joints (config/camera.toml: both cameras on [0.05, 1.35, -0.35]);
/// the true head is config/camera.toml's, which is the built-in pan/tilt head.
fn home() -> (HeadModel, Vec<f64>) {
    let head = HeadModel::ptu_default();
    let zeros = vec![0.0; head.joint_count()];
    let j = head
        .fixate(&Point3::new(0.05, 1.35, -0.35), &zeros)
        .unwrap()
        .joints
        .as_slice()
        .to_vec();
    (head, j)
}

/// "x,y x,y ..." of the true corners in `cam`, each moved by up to ±3 px.
fn careless(head: &HeadModel, joints: &[f64], cam: CameraId, seed: u64) -> String {
    let v = head.view(cam, joints).unwrap();
    let mut x = seed;
    let mut off = || {
        // xorshift: the same careless person every run.
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        (x % 601) as f64 / 100.0 - 3.0
    };
    top_face()
        .iter()
        .map(|p| {
            let q = v.project(p).unwrap();
            format!("{:.2},{:.2}", q.x + off(), q.y + off())
        })
        .collect::<Vec<_>>()
        .join(" ")
}

/// `grasp run CONFIG` waiting for a spec (its servo ready), and its summary at the end.
struct SpecRun {
    run: Run,
    summary: std::path::PathBuf,
}

impl SpecRun {
    fn start(d: &Domain, cfg: &std::path::Path) -> SpecRun {
        let summary = d.dir.join("summary.json");
        let run = Run::grasp([
            "run",
            cfg.to_str().unwrap(),
            "--summary",
            summary.to_str().unwrap(),
        ]);
        run.wait_line("servo ready", 0, Duration::from_secs(60));
        SpecRun { run, summary }
    }

    /// Waits for the run's end: whether it succeeded, its summary and its log.
    fn end(mut self) -> (bool, serde_json::Value, String) {
        let status = self
            .run
            .finish(Duration::from_secs(120))
            .unwrap_or_else(|e| panic!("grasp {e}; output:\n{}", self.run.output()));
        let log = self.run.output();
        let text =
            std::fs::read_to_string(&self.summary).unwrap_or_else(|_| panic!("no summary:\n{log}"));
        (status.success(), serde_json::from_str(&text).unwrap(), log)
    }
}

/// A number of the summary, or the test fails naming it.
fn num(s: &serde_json::Value, p: &str) -> f64 {
    s.pointer(p)
        .and_then(|x| x.as_f64())
        .unwrap_or_else(|| panic!("{p} missing in {s}"))
}

#[test]
fn a_careless_outline_of_the_top_face_becomes_a_grasp_across_the_chosen_edge() {
    let d = Domain::new("spec");
    let cfg = d.repo_run_config("grasp-spec.toml", |t| t);
    let started = Instant::now();
    let run = SpecRun::start(&d, &cfg);
    let (head, joints) = home();
    let left = careless(&head, &joints, CameraId::Left, 0x9e37_79b9_7f4a_7c15);
    let right = careless(&head, &joints, CameraId::Right, 0xd1b5_4a32_d192_ed03);
    let head_config = repo_root().join("config/reconstructor.toml");
    let (st, out, err) = d.grasp(&[
        "spec",
        "--left",
        &left,
        "--right",
        &right,
        "--edge",
        "0",
        "--head-config",
        head_config.to_str().unwrap(),
        "--timeout-s",
        "30",
    ]);
    eprintln!("grasp spec --left {left:?} --right {right:?}:\n{out}{err}");
    assert!(
        st.success(),
        "grasp spec failed:\n{out}{err}\nrun:\n{}",
        run.run.output()
    );
    // The frames' joints are the ones the corners were computed at.
    let line = out.lines().find(|l| l.starts_with("head joints")).unwrap();
    let printed: Vec<f64> = line
        .split(['[', ']'])
        .nth(1)
        .unwrap()
        .split(',')
        .map(|v| v.trim().parse().unwrap())
        .collect();
    for (p, j) in printed.iter().zip(&joints) {
        assert!(
            (p - j).abs() < 1e-5,
            "frames at {printed:?}, expected {joints:?}"
        );
    }
    assert!(out.contains("taken by the servo"), "{out}");
    let (ok, s, log) = run.end();
    let f = |p: &str| num(&s, p);
    eprintln!(
        "face grasp in {:.1} s (run {:.1} s): grasp point {:.1} mm, approach {:.2} deg, fingers {:.2} deg; \
         spec midpoint {:.1} mm and normal {:.2} deg ({}; fitted {:.2} deg) off the true face",
        started.elapsed().as_secs_f64(),
        f("/elapsed_s"),
        f("/face/grasp_point_error_mm"),
        f("/face/approach_error_deg"),
        f("/face/closing_error_deg"),
        f("/face/midpoint_error_mm"),
        f("/face/normal_error_deg"),
        s["face"]["normal_source"],
        f("/face/fitted_normal_error_deg"),
    );
    assert!(ok, "the run did not succeed on the truth:\n{s:#}\n{log}");
    assert_eq!(s["servo_outcome"], "converged", "{s:#}");
    assert_eq!(s["success"], true, "{s:#}");
    assert_eq!(s["gripper_closed"], true, "{s:#}");
    assert!(f("/face/grasp_point_error_mm") <= 5.0, "{s:#}");
    assert!(f("/face/approach_error_deg") <= 3.0, "{s:#}");
    assert!(f("/face/closing_error_deg") <= 5.0, "{s:#}");
    let n = Vector3::from_iterator(
        s["face"]["true_normal"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap()),
    );
    assert!(n.z > 0.99, "the spec's face is the top one: {s:#}");
    // Edge 0 runs along the box's 12 cm side (its local x): the fingers must have been
    // judged against, and so close along, its local y.
    let across = Vector3::from_iterator(
        s["face"]["true_closing"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap()),
    );
    let yaw = 25f64.to_radians();
    let local_y = Vector3::new(-yaw.sin(), yaw.cos(), 0.0);
    assert!(
        across.dot(&local_y).abs() > 0.999,
        "fingers judged across {across}: {s:#}"
    );
}

/// The box scene with its target an upright can (8 cm across, 10 cm tall) instead.
fn can_scene(dir: &std::path::Path) -> std::path::PathBuf {
    let text = std::fs::read_to_string(repo_root().join("config/scenes/box.toml")).unwrap();
    let start = text.find("[[objects]]\nname = \"target\"").unwrap();
    let end = text[start..].find("\n\n[[objects]]").unwrap() + start;
    let can = "[[objects]]\nname = \"target\"\nrole = \"target\"\nshape = \"cylinder\"\n\
               size = [0.08, 0.08, 0.10]\nposition = [0.0, 1.05, -0.30]\ncolor = [255, 110, 10]";
    let p = dir.join("can.toml");
    std::fs::write(&p, format!("{}{can}{}", &text[..start], &text[end..])).unwrap();
    p
}

#[test]
fn a_careless_ellipse_on_a_cans_lid_becomes_a_grasp_from_above() {
    let d = Domain::new("lid");
    let scene = can_scene(&d.dir);
    let cfg = d.repo_run_config("grasp-spec.toml", |t| {
        t.replace(
            &format!("{}/config/scenes/box.toml", repo_root().display()),
            &scene.display().to_string(),
        )
    });
    let run = SpecRun::start(&d, &cfg);
    let (head, joints) = home();
    // The lid's rim at 0, 90, 180 and 270 deg, each handle up to 2 px off.
    let lid = Point3::new(0.0, 1.05, -0.25);
    let mut x = 0x2545_f491_4f6c_dd1du64;
    let mut off = || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        (x % 401) as f64 / 100.0 - 2.0
    };
    let mut handles = |cam: CameraId| {
        let v = head.view(cam, &joints).unwrap();
        [0.0f64, 90.0, 180.0, 270.0]
            .iter()
            .map(|a| {
                let a = a.to_radians();
                let q = v
                    .project(&(lid + Vector3::new(a.cos(), a.sin(), 0.0) * 0.04))
                    .unwrap();
                format!("{:.2},{:.2}", q.x + off(), q.y + off())
            })
            .collect::<Vec<_>>()
            .join(" ")
    };
    let (left, right) = (handles(CameraId::Left), handles(CameraId::Right));
    let head_config = repo_root().join("config/reconstructor.toml");
    let (st, out, err) = d.grasp(&[
        "spec",
        "--round",
        "--left",
        &left,
        "--right",
        &right,
        "--head-config",
        head_config.to_str().unwrap(),
        "--timeout-s",
        "30",
    ]);
    eprintln!("grasp spec --round --left {left:?} --right {right:?}:\n{out}{err}");
    assert!(
        st.success(),
        "grasp spec failed:\n{out}{err}\nrun:\n{}",
        run.run.output()
    );
    let (ok, s, log) = run.end();
    let f = |p: &str| num(&s, p);
    eprintln!(
        "lid grasp: grasp point {:.1} mm, approach {:.2} deg; spec centre {:.1} mm off the true lid ({}; fitted normal {:.2} deg off)",
        f("/face/grasp_point_error_mm"),
        f("/face/approach_error_deg"),
        f("/face/midpoint_error_mm"),
        s["face"]["normal_source"],
        f("/face/fitted_normal_error_deg"),
    );
    assert!(ok, "the run did not succeed on the truth:\n{s:#}\n{log}");
    assert_eq!(s["success"], true, "{s:#}");
    assert!(
        s["face"]["closing_error_deg"].is_null(),
        "a round face has no edge: {s:#}"
    );
    assert!(f("/face/grasp_point_error_mm") <= 5.0, "{s:#}");
    assert!(f("/face/approach_error_deg") <= 3.0, "{s:#}");
}
