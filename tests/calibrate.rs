//! The calibration rig under `grasp run` (camera, arm, sg-calibrator), then the solve:
//! a small plan (three head poses, eight points each) end to end.
#![allow(clippy::unwrap_used)]

use std::time::Duration;
use stereograsp_tests::*;

/// The shipped rig config cut to three head poses of eight points.
fn small_rig(d: &Domain) -> std::path::PathBuf {
    let text = std::fs::read_to_string(repo_root().join("config/calibrator.toml")).unwrap();
    let start = text.find("fixations_m = [").unwrap();
    let end = start + text[start..].find("\n]\n").unwrap() + 2;
    let small = format!(
        "{}fixations_m = [[0.00, 1.25, -0.15], [0.25, 1.30, -0.10], [0.15, 1.20, -0.25]]{}",
        &text[..start],
        &text[end..]
    )
    .replace("points_per_pose = 12", "points_per_pose = 8");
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
    let sightings = d.dir.join("sightings.json");
    let out_var = format!("out={}", sightings.display());
    let log = grasp_run_ok(
        &[cfg.to_str().unwrap(), "--var", &out_var],
        "calibration rig",
        Duration::from_secs(240),
    );
    assert!(log.contains("calibration rig done"), "{log}");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&sightings).unwrap()).unwrap();
    let n = v["sightings"].as_array().unwrap().len();
    assert!(n >= 20, "{n} sightings of 24 points");
    let head = d.dir.join("head.toml");
    let o = std::process::Command::new(bin("grasp"))
        .args(["calibrate", "--sightings"])
        .arg(&sightings)
        .arg("--nominal")
        .arg(repo_root().join("config/camera.toml"))
        .arg("--out")
        .arg(&head)
        .output()
        .unwrap();
    let (st, out, err) = (
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr),
    );
    assert!(st.success(), "{out}{err}");
    let cal: toml::Value = toml::from_str(&std::fs::read_to_string(&head).unwrap()).unwrap();
    for side in ["left", "right"] {
        let r = &cal[side]["residuals"];
        assert!(r["converged"].as_bool().unwrap(), "{side}");
        // The marker is found to hundredths of a pixel and the model is the
        // simulator's: the fit is at the detection noise.
        assert!(r["rms_px"].as_float().unwrap() < 0.3, "{side}: {r}");
    }
    // T_wm against the arm's TRUE base (config/arm.toml [base]: (0.28, 1.60, -0.35),
    // turned 90 deg). So few points leave it loose; the bound checks the chain (frames,
    // signs, the arm's report), not the accuracy (docs: the full rig).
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
    assert!(off < 0.03, "T_wm {t:?} is {off} m from the true base");
    let r = cal["arm"]["world_from_arm_rotation_vector"]
        .as_array()
        .unwrap();
    let yaw = r[2].as_float().unwrap().to_degrees();
    assert!((yaw - 90.0).abs() < 3.0, "T_wm turned {yaw} deg");
}
