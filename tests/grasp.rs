//! The main job: `grasp run config/grasp.toml`, the closed loop in simulation with a
//! 3 cm / 5° arm-base calibration error, against the same run with the loop left open.
#![allow(clippy::unwrap_used)]

use std::time::Duration;
use stereograsp_tests::*;

/// `grasp run NAME` to its end; its exit says whether the grasp succeeded on the truth
/// (`expect_success`: the open loop is expected to miss).
fn run_with_summary(d: &Domain, name: &str, expect_success: bool) -> serde_json::Value {
    let summary = d.dir.join(format!("{name}.json"));
    let cfg = d.repo_run_config(name, |t| t);
    let mut run = Run::grasp([
        "run",
        cfg.to_str().unwrap(),
        "--summary",
        summary.to_str().unwrap(),
    ]);
    let status = run
        .finish(Duration::from_secs(150))
        .unwrap_or_else(|e| panic!("{name}: grasp {e}; output:\n{}", run.output()));
    let log = run.output();
    assert_eq!(status.success(), expect_success, "{name}:\n{log}");
    let text = std::fs::read_to_string(&summary).unwrap_or_else(|_| panic!("no summary:\n{log}"));
    serde_json::from_str(&text).unwrap()
}

#[test]
fn the_closed_loop_converges_where_the_open_loop_misses() {
    let d = Domain::new("grasp");
    // One after the other: each run is eleven processes on this machine's cores.
    let open = run_with_summary(&d, "grasp-open-loop.toml", false);
    let closed = run_with_summary(&d, "grasp.toml", true);
    let f = |v: &serde_json::Value, p: &str| {
        v.pointer(p)
            .and_then(|x| x.as_f64())
            .unwrap_or_else(|| panic!("{p} missing in {v}"))
    };
    eprintln!(
        "open loop: {:.1} mm / {:.2} deg; closed loop: {:.1} mm / {:.2} deg in {:.1} s",
        f(&open, "/final_position_error_m") * 1e3,
        f(&open, "/final_angle_error_deg"),
        f(&closed, "/final_position_error_m") * 1e3,
        f(&closed, "/final_angle_error_deg"),
        f(&closed, "/elapsed_s")
    );
    assert_eq!(open["servo_outcome"], "reached-open-loop", "{open}");
    assert!(
        f(&open, "/final_position_error_m") > 0.02,
        "the calibration error should make the open loop miss: {open}"
    );

    assert_eq!(closed["servo_outcome"], "converged", "{closed}");
    assert!(f(&closed, "/final_position_error_m") <= 0.01, "{closed}");
    assert!(f(&closed, "/final_angle_error_deg") <= 3.0, "{closed}");
    // The last single-frame estimate: 3–5 mm run to run at 1.3 m (5.08 mm seen once);
    // a broken reconstruction is centimetres off.
    assert!(f(&closed, "/target/position_error_m") <= 0.008, "{closed}");
    assert!(f(&closed, "/target/axis_error_deg") <= 2.0, "{closed}");
    for k in ["left/object", "right/object", "left/hand", "right/hand"] {
        // A frame or two may be lost while the hand passes close to the target.
        let t = &closed["frames"]["tracks"][k];
        let (lost, received) = (t["lost"].as_f64().unwrap(), t["received"].as_f64().unwrap());
        assert!(received > 50.0 && lost <= received * 0.05, "{k}: {closed}");
    }
    assert!(
        f(&closed, "/latency/capture_to_arm_command/count") > 10.0,
        "{closed}"
    );
    let (status, _, _) = d.grasp(&["topics"]);
    assert!(
        status.success() && d.shm_files().is_empty(),
        "left behind: {:?}",
        d.shm_files()
    );
}

/// The default grasp run, once the servo is in grasp preparation (hand and target seen).
fn grasp_in_preparation(tag: &str) -> (Domain, Run) {
    let d = Domain::new(tag);
    let cfg = d.repo_run_config("grasp.toml", |t| t);
    let run = Run::start(&cfg);
    run.wait_line(
        "servo phase phase=GraspPreparation",
        0,
        Duration::from_secs(60),
    );
    (d, run)
}

/// The servo converged and, on the simulator's truth, the grasp succeeded.
fn assert_converged(out: &str) {
    let line = |k: &str| {
        out.lines()
            .find(|l| l.starts_with(k))
            .unwrap_or_else(|| panic!("no `{k}` line in:\n{out}"))
    };
    assert!(line("servo outcome").contains("converged"), "{out}");
    assert!(
        line("success").starts_with("success            yes"),
        "{out}"
    );
}

/// Fault fixture: a tracker killed with SIGKILL in the middle of grasp preparation.
/// The supervisor restarts it, the reconstructor reports the missing side meanwhile,
/// the servo's watchdog holds the arm, and the grasp still converges.
#[test]
fn a_tracker_killed_mid_grasp_is_restarted_and_the_grasp_still_converges() {
    let (_d, mut run) = grasp_in_preparation("kt");
    let victim = run.started_pid("tracker-left-hand", 0);
    kill9(victim);
    run.wait_line(
        "tracker-left-hand exited (killed by signal 9)",
        0,
        Duration::from_secs(30),
    );
    assert_ne!(run.started_pid("tracker-left-hand", 1), victim);
    let status = run.wait(Duration::from_secs(150));
    let out = run.output();
    assert!(status.success(), "{out}");
    assert_converged(&out);
    let err = out
        .lines()
        .find(|l| l.starts_with("final error"))
        .unwrap_or_else(|| panic!("{out}"));
    let mm: f64 = err
        .split_whitespace()
        .nth(2)
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("{err}"));
    assert!(mm <= 10.0, "{err}");
}

/// Fault fixture: a tracker that hangs for good in the middle of grasp preparation
/// (SIGSTOP, never continued: alive to the kernel, its loop no longer turns). Its
/// heartbeat stops; after `liveness_timeout_ms` (3 s by default) the supervisor kills
/// and restarts it, and the grasp still converges. Before heartbeats the servo held the
/// arm for ever.
#[test]
fn a_tracker_hung_mid_grasp_is_killed_and_restarted_and_the_grasp_still_converges() {
    let (_d, mut run) = grasp_in_preparation("ht");
    let victim = run.started_pid("tracker-left-object", 0);
    // SAFETY: kill(2) on a child of this test's supervisor.
    unsafe { libc::kill(victim, libc::SIGSTOP) };
    let hung = run.wait_line(
        &format!("tracker-left-object (pid {victim}) is hung"),
        0,
        Duration::from_secs(30),
    );
    assert!(hung.contains("liveness_timeout_ms = 3000"), "{hung}");
    run.wait_line(
        "tracker-left-object exited (killed by signal 9, killed as hung)",
        0,
        Duration::from_secs(30),
    );
    assert_ne!(run.started_pid("tracker-left-object", 1), victim);
    let status = run.wait(Duration::from_secs(150));
    let out = run.output();
    assert!(status.success(), "{out}");
    assert_converged(&out);
    // Only the stopped one was taken for hung, and the usage table counts it.
    assert_eq!(out.matches(") is hung").count(), 1, "{out}");
    let row: Vec<&str> = out
        .lines()
        .find(|l| l.starts_with("tracker-left-object "))
        .unwrap_or_else(|| panic!("{out}"))
        .split_whitespace()
        .collect();
    // process, pinned, starts, hung, …
    assert_eq!((row[2], row[3]), ("2", "1"), "{row:?}\n{out}");
}

/// Fault fixture: the reconstructor paused (SIGSTOP) past the pose deadline in the middle of grasp
/// preparation, as a hung process or a debugger would hold it. The servo's watchdog
/// holds the arm and says so; continued, the reconstructor goes on where it was (no
/// restart) and the grasp still converges.
#[test]
fn a_reconstructor_paused_mid_grasp_holds_the_arm_and_the_grasp_still_converges() {
    let (_d, mut run) = grasp_in_preparation("pr");
    let victim = run.started_pid("reconstructor", 0);
    // A hold of its own before the pause (a pose lost for a frame) must not count.
    let earlier = |needle: &str| run.output().lines().filter(|l| l.contains(needle)).count();
    let (held, freed) = (earlier("holding the arm"), earlier("poses fresh again"));
    let warned = earlier("arm held");
    // SAFETY: kill(2) on a child of this test's supervisor.
    unsafe { libc::kill(victim, libc::SIGSTOP) };
    if held == freed {
        // (Otherwise a hold was under way already and the pause extends it.)
        run.wait_line("holding the arm", held, Duration::from_secs(10));
    }
    // A hold as long as the pose deadline (200 ms) is a warning.
    run.wait_line("arm held", warned, Duration::from_secs(10));
    // SAFETY: as above.
    unsafe { libc::kill(victim, libc::SIGCONT) };
    run.wait_line("poses fresh again", freed, Duration::from_secs(10));
    let status = run.wait(Duration::from_secs(150));
    let out = run.output();
    assert!(status.success(), "{out}");
    assert!(
        !out.contains("reconstructor exited"),
        "the reconstructor ended instead of going on:\n{out}"
    );
    assert_converged(&out);
    // The run's summary counts the hold.
    let holds: u64 = out
        .lines()
        .find(|l| l.starts_with("watchdog holds"))
        .and_then(|l| l.split_whitespace().nth(2)?.parse().ok())
        .unwrap_or_else(|| panic!("{out}"));
    // One more than before the pause, unless the pause only extended a hold under way.
    assert!(holds as usize >= held + usize::from(held == freed), "{out}");
}

/// `grasp eval` runs each scene as a whole closed loop (its `grasp run` started through
/// the supervisor library) and judges it on the simulator's ground truth, from the run
/// summary the monitor wrote.
#[test]
fn eval_runs_a_scene_and_judges_it_on_the_truth() {
    let d = Domain::new("eval");
    let json = d.dir.join("eval.json");
    let base = repo_root().join("config/grasp.toml");
    let (base, json_arg) = (base.display().to_string(), json.display().to_string());
    let args = ["eval", "--scenes", "1", "--seed", "3", "--base", &base];
    let mut run =
        Run::grasp(
            args.into_iter()
                .chain(["--json", &json_arg, "--bus-prefix", &d.prefix]),
        );
    let status = run.wait(Duration::from_secs(150));
    let out = run.output();
    assert!(status.success(), "{out}");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let r = &v["runs"][0];
    assert_eq!(r["servo_outcome"], "converged", "{v}\n{out}");
    assert_eq!(r["success"], true, "{v}");
    // Judged on the truth: the final errors are the simulator's, within the eval's bar.
    assert!(r["final_position_error_m"].as_f64().unwrap() <= 0.01, "{r}");
    assert!(r["final_angle_error_deg"].as_f64().unwrap() <= 3.0, "{r}");
    assert!(
        r["target_position_error_m"].as_f64().unwrap().is_finite(),
        "{r}"
    );
}

/// One scene of `grasp eval` in `class` (whole space: head at home, distractor near,
/// believed base off), judged on the truth; returns the scene's result.
fn eval_one(tag: &str, class: &str, seed: &str) -> serde_json::Value {
    let d = Domain::new(tag);
    let json = d.dir.join("eval.json");
    let base = repo_root().join("config/grasp.toml").display().to_string();
    let json_arg = json.display().to_string();
    let args = [
        "eval",
        "--scenes",
        "1",
        "--seed",
        seed,
        "--class",
        class,
        "--base",
        &base,
        "--json",
        &json_arg,
        "--bus-prefix",
        &d.prefix,
    ];
    let mut run = Run::grasp(args);
    let status = run.wait(Duration::from_secs(150));
    let out = run.output();
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let r = v["runs"][0].clone();
    assert_eq!(r["params"]["class"], class, "{r}");
    assert_eq!(r["success"], true, "{r}\n{out}");
    assert!(status.success(), "{out}");
    assert!(r["final_position_error_m"].as_f64().unwrap() <= 0.01, "{r}");
    assert!(r["final_angle_error_deg"].as_f64().unwrap() <= 3.0, "{r}");
    r
}

#[test]
fn an_upright_cylinder_is_grasped_from_the_side() {
    let r = eval_one("upr", "upright", "3");
    assert_eq!(r["grasp_class"], "upright", "{r}");
}

#[test]
fn a_box_is_grasped() {
    eval_one("box", "box", "3");
}

#[test]
fn a_cylinder_lying_along_the_baseline_is_grasped_from_above() {
    let r = eval_one("lyb", "lying-near-baseline", "4");
    assert_eq!(r["grasp_class"], "lying", "{r}");
}

/// The default run with its camera (and, given, its scene) changed: the camera's home
/// pose and the target's position.
fn variant_run(d: &Domain, initial: &str, target_at: Option<&str>) -> std::path::PathBuf {
    let root = repo_root();
    let mut scene_path = root.join("config/scenes/default.toml");
    if let Some(at) = target_at {
        let text = std::fs::read_to_string(&scene_path).unwrap();
        let from = "position = [-0.05, 1.30, -0.3325]";
        assert!(text.contains(from), "the default scene's target moved");
        scene_path = d.dir.join("scene.toml");
        std::fs::write(&scene_path, text.replace(from, &format!("position = {at}"))).unwrap();
    }
    let cam = std::fs::read_to_string(root.join("config/camera.toml")).unwrap();
    let home = "initial = { fixate_m = [0.05, 1.35, -0.35] }";
    assert!(cam.contains(home), "the camera's home moved");
    let cam = cam.replace(home, initial).replace(
        "scene = \"scenes/default.toml\"",
        &format!("scene = {:?}", scene_path.display().to_string()),
    );
    let cam_path = d.dir.join("camera.toml");
    std::fs::write(&cam_path, cam).unwrap();
    let cam_arg = format!("\"{}\"", cam_path.display());
    d.repo_run_config("grasp.toml", |t| {
        t.replace(
            &format!("\"{}/config/camera.toml\"", root.display()),
            &cam_arg,
        )
    })
}

/// The head starts looking far to the left of the table: the target is in neither
/// image. Gaze scans the table, both trackers acquire, and the grasp succeeds.
#[test]
fn a_target_out_of_view_at_start_is_found_by_the_head_and_grasped() {
    let d = Domain::new("oov");
    let cfg = variant_run(&d, "initial = { fixate_m = [-1.2, 0.9, -0.35] }", None);
    let out = grasp_run_ok(
        &[cfg.to_str().unwrap()],
        "out-of-view grasp",
        Duration::from_secs(120),
    );
    assert!(out.contains("target not in view: searching"), "{out}");
    assert!(out.contains("target found"), "{out}");
    assert_converged(&out);
}

/// A target in view but a metre from the arm's base: the arm refuses the reach pose
/// and the run ends at once with that reason, never `success`.
#[test]
fn an_unreachable_target_ends_the_run_with_a_named_reason() {
    let d = Domain::new("unr");
    let cfg = variant_run(
        &d,
        "initial = { fixate_m = [-0.6, 1.2, -0.35] }",
        Some("[-0.75, 1.15, -0.3325]"),
    );
    let summary = d.dir.join("run.json");
    let mut run = Run::grasp([
        "run",
        cfg.to_str().unwrap(),
        "--summary",
        summary.to_str().unwrap(),
    ]);
    let status = run.wait(Duration::from_secs(90));
    let out = run.output();
    assert!(
        !status.success(),
        "an unreachable grasp is not a success:\n{out}"
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    assert_eq!(v["servo_outcome"], "unreachable", "{v}\n{out}");
    assert_eq!(v["success"], false, "{v}");
    assert!(
        v["failure"].as_str().unwrap().starts_with("unreachable: "),
        "{v}"
    );
}
