//! The closing lines of a `grasp run` whose config has a monitor: what the run summary
//! says, in a few human lines (the JSON has everything).

use anyhow::{Context, Result};
use std::path::Path;

/// Adds the supervisor's per-process CPU figures to the summary the monitor wrote, as
/// `processes`. A missing or unreadable summary is left alone: `report` says so.
pub fn add_processes(path: &Path, usage: &[supervisor::ProcessUsage]) {
    let Ok(text) = std::fs::read_to_string(path) else {
        return;
    };
    let Ok(mut v) = serde_json::from_str::<serde_json::Value>(&text) else {
        return;
    };
    if let Some(obj) = v.as_object_mut() {
        obj.insert("processes".into(), serde_json::json!(usage));
        if let Ok(out) = serde_json::to_string_pretty(&v)
            && let Err(e) = std::fs::write(path, out)
        {
            supervisor::log(format!("cannot add CPU figures to {}: {e}", path.display()));
        }
    }
}

/// Prints the summary; returns whether the servo converged (or, open loop, arrived). `temporary` removes the
/// file afterwards (no `--summary` was given).
pub fn report(path: &Path, temporary: bool) -> Result<bool> {
    let Ok(text) = std::fs::read_to_string(path) else {
        supervisor::log(format!("no run summary was written ({})", path.display()));
        return Ok(false);
    };
    let v: serde_json::Value = serde_json::from_str(&text)
        .with_context(|| format!("run summary {} is not JSON", path.display()))?;
    let f = |p: &str| v.pointer(p).and_then(|x| x.as_f64()).unwrap_or(f64::NAN);
    let outcome = v["outcome"].as_str().unwrap_or("?");
    println!("== run summary");
    println!(
        "outcome            {outcome} after {:.1} s",
        f("/elapsed_s")
    );
    println!(
        "final error        {:.1} mm, {:.2} deg (true hand vs true goal)",
        f("/final_position_error_m") * 1e3,
        f("/final_angle_error_deg")
    );
    println!(
        "target estimate    {:.1} mm, {:.2} deg from the truth",
        f("/target/position_error_m") * 1e3,
        f("/target/axis_error_deg")
    );
    println!(
        "initial theta      {:.2} deg (eq. 2 at the first grasp-preparation step)",
        f("/initial_theta_deg")
    );
    println!(
        "watchdog holds     {} (zero velocity on lost or stale poses after the arm moved)",
        v["watchdog_holds"]
    );
    println!(
        "capture -> command p50 {:.2} ms, p99 {:.2} ms",
        f("/latency/capture_to_arm_command/p50_ms"),
        f("/latency/capture_to_arm_command/p99_ms")
    );
    if temporary {
        let _ = std::fs::remove_file(path);
    } else {
        println!("summary            {}", path.display());
    }
    Ok(matches!(outcome, "converged" | "reached-open-loop"))
}
