//! `grasp calibrate --rig`: the calibration rig under the supervisor (camera, arm,
//! sg-calibrator), then the solve — a small plan (four head poses, ten points each)
//! end to end.
#![allow(clippy::unwrap_used)]

use std::time::Duration;

use stereograsp_tests::*;

/// The shipped rig config cut to four head poses of ten points.
fn small_rig(d: &Domain) -> std::path::PathBuf {
    let text = std::fs::read_to_string(repo_root().join("config/calibrator.toml")).unwrap();
    let start = text.find("fixations_m = [").unwrap();
    let end = start + text[start..].find("\n]\n").unwrap() + 2;
    let small = format!(
        "{}fixations_m = [[0.00, 1.25, -0.15], [0.25, 1.30, -0.10], [-0.10, 1.35, -0.05], [0.15, 1.20, -0.25]]{}",
        &text[..start],
        &text[end..]
    )
    .replace("points_per_pose = 12", "points_per_pose = 10");
    let p = d.dir.join("calibrator.toml");
    std::fs::write(&p, small).unwrap();
    p
}

#[test]
fn the_rig_collects_sightings_that_the_solve_turns_into_a_head_and_t_wm() {
    let d = Domain::new("cal");
    let rig = small_rig(&d);
    let cfg = d.repo_run_config("calibrate.toml", |t| {
        t.replace(
            &format!("\"{}/config/calibrator.toml\"", repo_root().display()),
            &format!("{:?}", rig.display().to_string()),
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
    assert!(out.contains("calibration rig done"), "{out}");
    let sightings = d.dir.join("head.toml.sightings.json");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&sightings).unwrap()).unwrap();
    let n = v["sightings"].as_array().unwrap().len();
    assert!(n >= 34, "{n} sightings of 40 points");
    eprintln!("{out}");
    assert!(st.success(), "{out}");
    let cal: toml::Value = toml::from_str(&std::fs::read_to_string(&head).unwrap()).unwrap();
    for side in ["left", "right"] {
        let r = &cal[side]["residuals"];
        assert!(r["converged"].as_bool().unwrap(), "{side}");
        // The marker is found to hundredths of a pixel and the model is the
        // simulator's: the fit is at the detection noise.
        assert!(r["rms_px"].as_float().unwrap() < 0.3, "{side}: {r}");
    }
    // T_wm against the arm's TRUE base (config/arm.toml [base]: (0.28, 1.60, -0.35),
    // turned 90 deg): measured 3.7 mm / 0.2 deg from these 40 points. The bound checks
    // the chain (frames, signs, the arm's report), not #17's accuracy goal.
    let t = cal["arm"]["world_from_arm_translation_m"]
        .as_array()
        .unwrap();
    let t: Vec<f64> = t.iter().map(|x| x.as_float().unwrap()).collect();
    let off = ((t[0] - 0.28).powi(2) + (t[1] - 1.60).powi(2) + (t[2] + 0.35).powi(2)).sqrt();
    let yaw_now = cal["arm"]["world_from_arm_rotation_vector"][2]
        .as_float()
        .unwrap()
        .to_degrees();
    eprintln!(
        "{n} sightings; T_wm {:.1} mm from the true base, turned {yaw_now:.2} deg",
        off * 1e3
    );
    assert!(off < 0.01, "T_wm {t:?} is {off} m from the true base");
    let r = cal["arm"]["world_from_arm_rotation_vector"]
        .as_array()
        .unwrap();
    let yaw = r[2].as_float().unwrap().to_degrees();
    assert!((yaw - 90.0).abs() < 1.0, "T_wm turned {yaw} deg");
}
