//! `grasp calibrate --rig`: the calibration rig under the supervisor (camera, arm,
//! sg-calibrator), then the solve — the shipped grid-plate rig end to end, with lens
//! distortion and sensor noise on, judged against the simulator's true head and arm.
#![allow(clippy::unwrap_used)]

use std::time::Duration;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use stereograsp_tests::*;

/// The lenses the simulated cameras get here (config/camera.toml has none).
const LENS: [(f64, f64); 2] = [(-0.12, 0.03), (-0.08, 0.01)];

/// config/camera.toml with lens distortion on, written into the test's directory.
fn distorted_camera(d: &Domain) -> std::path::PathBuf {
    let root = repo_root();
    let text = std::fs::read_to_string(root.join("config/camera.toml")).unwrap();
    let text = text.replace(
        "scene = \"scenes/default.toml\"",
        &format!(
            "scene = {:?}",
            root.join("config/scenes/default.toml")
                .display()
                .to_string()
        ),
    );
    let text = format!(
        "{text}\n[lens]\nleft = {{ k1 = {}, k2 = {} }}\nright = {{ k1 = {}, k2 = {} }}\n",
        LENS[0].0, LENS[0].1, LENS[1].0, LENS[1].1
    );
    let p = d.dir.join("camera.toml");
    std::fs::write(&p, text).unwrap();
    p
}

fn floats(v: &toml::Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_float().unwrap())
        .collect()
}

fn pose(t: &toml::Value, r: &toml::Value) -> Isometry3<f64> {
    let (t, r) = (floats(t), floats(r));
    Isometry3::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        UnitQuaternion::from_scaled_axis(Vector3::new(r[0], r[1], r[2])),
    )
}

/// Translation (mm) and angle (deg) between two poses.
fn apart(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    (
        (a.translation.vector - b.translation.vector).norm() * 1e3,
        a.rotation.angle_to(&b.rotation).to_degrees(),
    )
}

#[test]
fn the_grid_rig_recovers_a_distorted_head_and_t_wm_within_the_bounds() {
    let d = Domain::new("cal");
    let camera = distorted_camera(&d);
    let cfg = d.repo_run_config("calibrate-grid.toml", |t| {
        t.replace(
            &format!("\"{}/config/camera.toml\"", repo_root().display()),
            &format!("{:?}", camera.display().to_string()),
        )
    });
    let head = d.dir.join("head.toml");
    let nominal = repo_root().join("config/camera.toml");
    let mut run = Run::grasp([
        "calibrate",
        "--rig",
        cfg.to_str().unwrap(),
        "--nominal",
        nominal.to_str().unwrap(),
        "--out",
        head.to_str().unwrap(),
    ]);
    let st = run
        .finish(Duration::from_secs(300))
        .unwrap_or_else(|e| panic!("grasp calibrate --rig: {e}; output:\n{}", run.output()));
    let out = run.output();
    eprintln!("{out}");
    assert!(st.success(), "{out}");
    assert!(out.contains("calibration rig done"), "{out}");
    let cal: toml::Value = toml::from_str(&std::fs::read_to_string(&head).unwrap()).unwrap();
    // The truth: config/camera.toml's head (f = 600 px, principal point (319.5, 239.5),
    // units at ±0.16 m level, optical centres at (0, 0.04, 0.03) in the gaze frame, no
    // encoder offsets), the lenses above, and config/arm.toml's base.
    let gaze_to_camera =
        UnitQuaternion::from_scaled_axis(Vector3::new(-90f64.to_radians(), 0.0, 0.0));
    for (c, side) in ["left", "right"].iter().enumerate() {
        let s = &cal[side];
        let f = |k: &str| s[k].as_float().unwrap();
        let r = &s["residuals"];
        assert!(r["converged"].as_bool().unwrap(), "{side}");
        assert!(r["sightings"].as_integer().unwrap() >= 200, "{side}: {r}");
        for k in ["fx", "fy"] {
            assert!((f(k) / 600.0 - 1.0).abs() < 0.005, "{side}.{k} = {}", f(k));
        }
        assert!((f("cx") - 319.5).abs() < 1.0, "{side}.cx = {}", f("cx"));
        assert!((f("cy") - 239.5).abs() < 1.0, "{side}.cy = {}", f("cy"));
        // The lens: out to the image's side edges (r = 0.533, where the marker's
        // points reach), the solved distortion moves a point within 0.3 px of where
        // the true one does; at the corners (r = 0.667, rarely reached: the points keep
        // a margin and must show in both cameras) it is extrapolated, printed only.
        let shift = |k1: f64, k2: f64, r: f64| 600.0 * r * (k1 * r * r + k2 * r.powi(4));
        let off = |r: f64| (shift(f("k1"), f("k2"), r) - shift(LENS[c].0, LENS[c].1, r)).abs();
        let lens_px = (1..=20)
            .map(|i| off(320.0 / 600.0 * f64::from(i) / 20.0))
            .fold(0.0, f64::max);
        let corner_px = off(320f64.hypot(240.0) / 600.0);
        let sign = if c == 0 { -1.0 } else { 1.0 };
        let wp = pose(&s["ptu_translation_m"], &s["ptu_rotation_vector"]);
        let (wp_mm, wp_deg) = apart(&wp, &Isometry3::translation(sign * 0.16, 0.0, 0.0));
        let gc = pose(&s["camera_translation_m"], &s["camera_rotation_vector"]);
        let gc_truth = Isometry3::from_parts(Translation3::new(0.0, 0.04, 0.03), gaze_to_camera);
        let (gc_mm, gc_deg) = apart(&gc, &gc_truth);
        let (pan, tilt) = (f("pan_offset_deg"), f("tilt_offset_deg"));
        eprintln!(
            "{side}: fx {:.2} fy {:.2} cx {:.2} cy {:.2}, lens {lens_px:.3} px off to the sides ({corner_px:.2} px at the corners), T_wp {wp_mm:.2} mm {wp_deg:.3} deg, T_gc {gc_mm:.2} mm {gc_deg:.3} deg, offsets {pan:.3} {tilt:.3} deg",
            f("fx"),
            f("fy"),
            f("cx"),
            f("cy")
        );
        assert!(
            lens_px < 0.3,
            "{side}: lens {lens_px} px off within the sides"
        );
        assert!(
            wp_mm < 1.0 && wp_deg < 0.1,
            "{side}: T_wp {wp_mm} mm {wp_deg} deg"
        );
        assert!(
            gc_mm < 1.0 && gc_deg < 0.1,
            "{side}: T_gc {gc_mm} mm {gc_deg} deg"
        );
        assert!(
            pan.abs() < 0.1 && tilt.abs() < 0.1,
            "{side}: offsets {pan} {tilt} deg"
        );
    }
    let wm = pose(
        &cal["arm"]["world_from_arm_translation_m"],
        &cal["arm"]["world_from_arm_rotation_vector"],
    );
    let truth = Isometry3::from_parts(
        Translation3::new(0.28, 1.60, -0.35),
        UnitQuaternion::from_euler_angles(0.0, 0.0, 90f64.to_radians()),
    );
    let (wm_mm, wm_deg) = apart(&wm, &truth);
    let h = &cal["held_out"];
    let held_rms = h["rms_px"].as_float().unwrap();
    eprintln!(
        "T_wm {wm_mm:.2} mm {wm_deg:.3} deg; held out: {held_rms:.3} px rms, {:.2} mm rms 3D",
        h["rms_3d_m"].as_float().unwrap() * 1e3
    );
    assert!(wm_mm < 2.0 && wm_deg < 0.2, "T_wm {wm_mm} mm {wm_deg} deg");
    assert!(h["pixels"].as_integer().unwrap() >= 50, "{h}");
    assert!(held_rms <= 0.3, "held-out reprojection rms {held_rms} px");

    // The rig run was recorded beside its sightings: solved offline from the
    // recording, it gives the same calibration.
    let rec = d.dir.join("head.toml.sightings.json.mcap");
    let again = d.dir.join("again.toml");
    let mut run = Run::grasp([
        "calibrate",
        "--recording",
        rec.to_str().unwrap(),
        "--nominal",
        nominal.to_str().unwrap(),
        "--out",
        again.to_str().unwrap(),
    ]);
    let st = run.finish(Duration::from_secs(60)).unwrap();
    assert!(st.success(), "{}", run.output());
    let cal2: toml::Value = toml::from_str(&std::fs::read_to_string(&again).unwrap()).unwrap();
    let wm2 = pose(
        &cal2["arm"]["world_from_arm_translation_m"],
        &cal2["arm"]["world_from_arm_rotation_vector"],
    );
    let (d_mm, d_deg) = apart(&wm, &wm2);
    assert!(d_mm < 1e-6 && d_deg < 1e-6, "{d_mm} mm {d_deg} deg apart");
}

#[test]
fn a_rig_that_never_sees_the_marker_ends_saying_so_and_writes_no_calibration() {
    let d = Domain::new("calnomark");
    // Three head poses of one point each, on the default scene: a hand with no marker.
    let text = std::fs::read_to_string(repo_root().join("config/calibrator.toml")).unwrap();
    let start = text.find("fixations_m = [").unwrap();
    let end = start + text[start..].find("\n]\n").unwrap() + 2;
    let small = format!(
        "{}fixations_m = [[0.00, 1.25, -0.15], [0.25, 1.30, -0.10], [-0.10, 1.35, -0.05]]{}",
        &text[..start],
        &text[end..]
    )
    .replace("points_per_pose = 7", "points_per_pose = 1");
    let rig = d.dir.join("calibrator.toml");
    std::fs::write(&rig, small).unwrap();
    let cfg = d.repo_run_config("calibrate.toml", |t| {
        t.replace(
            &format!("\"{}/config/calibrator.toml\"", repo_root().display()),
            &format!("{:?}", rig.display().to_string()),
        )
        .replace(
            "config/scenes/calibration.toml",
            "config/scenes/default.toml",
        )
    });
    let head = d.dir.join("head.toml");
    let mut run = Run::grasp([
        "calibrate",
        "--rig",
        cfg.to_str().unwrap(),
        "--out",
        head.to_str().unwrap(),
    ]);
    let st = run.finish(Duration::from_secs(120)).unwrap();
    let out = run.output();
    assert!(!st.success(), "{out}");
    assert!(out.contains("the marker was never seen"), "{out}");
    assert!(out.contains("the rig run failed"), "{out}");
    assert!(!head.exists(), "a calibration was written");
    assert!(!d.dir.join("head.toml.sightings.json").exists());
}
