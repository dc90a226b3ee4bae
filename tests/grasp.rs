//! The main job: `grasp run config/grasp.toml`, the closed loop in simulation with a
//! 3 cm / 5° arm-base calibration error, against the same run with the loop left open.
#![allow(clippy::unwrap_used)]

use std::time::Duration;
use stereograsp_tests::*;

fn run_with_summary(d: &Domain, name: &str) -> serde_json::Value {
    let summary = d.dir.join(format!("{name}.json"));
    let cfg = d.repo_run_config(name, |t| t);
    let log = grasp_run_ok(
        &[
            cfg.to_str().unwrap(),
            "--summary",
            summary.to_str().unwrap(),
        ],
        name,
        Duration::from_secs(150),
    );
    let text = std::fs::read_to_string(&summary).unwrap_or_else(|_| panic!("no summary:\n{log}"));
    serde_json::from_str(&text).unwrap()
}

#[test]
fn the_closed_loop_converges_where_the_open_loop_misses() {
    let d = Domain::new("grasp");
    // One after the other: each run is eleven processes on this machine's cores.
    let open = run_with_summary(&d, "grasp-open-loop.toml");
    let closed = run_with_summary(&d, "grasp.toml");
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
