//! The closing lines of a `grasp run` whose config has a monitor: what the run summary
//! says, in a few human lines (the JSON has everything).

use anyhow::{Context, Result};
use messages::summary::RunSummary;
use std::path::Path;

/// The summary the monitor wrote at `path`.
pub fn read(path: &Path) -> Result<RunSummary> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read the run summary {}", path.display()))?;
    serde_json::from_str(&text)
        .with_context(|| format!("run summary {} does not read", path.display()))
}

/// Adds the supervisor's per-process CPU figures to the summary the monitor wrote, as
/// `processes`. A missing summary is left alone: `report` says so.
pub fn add_processes(path: &Path, usage: &[supervisor::ProcessUsage]) {
    if std::fs::metadata(path).map_or(true, |m| m.len() == 0) {
        return;
    }
    let added = read(path).and_then(|mut s| {
        s.processes = Some(usage.to_vec());
        let out = serde_json::to_string_pretty(&s)?;
        std::fs::write(path, out).with_context(|| format!("cannot write {}", path.display()))
    });
    if let Err(e) = added {
        supervisor::log(format!("cannot add CPU figures to the run summary: {e:#}"));
    }
}

/// A grasp on a specified face: where the true tool ended, and the spec beside the
/// true face.
fn face_lines(f: &messages::summary::FaceSummary) {
    let or_nan = |x: Option<f64>| x.unwrap_or(f64::NAN);
    println!(
        "face grasp         grasp point {:.1} mm, approach {:.2} deg, fingers {:.2} deg (true tool vs the true face); arm base yaw seen {:.2} deg",
        or_nan(f.grasp_point_error_mm),
        or_nan(f.approach_error_deg),
        or_nan(f.closing_error_deg),
        or_nan(f.base_yaw_estimate_deg)
    );
    println!(
        "face spec          midpoint {:.1} mm, normal {:.2} deg from the true face (normal from {}; fitted {:.2} deg off), fit {:.2} mm, worst corner {:.2} px",
        or_nan(f.midpoint_error_mm),
        or_nan(f.normal_error_deg),
        f.normal_source,
        or_nan(f.fitted_normal_error_deg),
        f.fit_rms_mm,
        f.max_residual_px
    );
}

/// Prints the summary; returns whether the run succeeded: on the truth when there is
/// one, else as the servo believes (converged, or open loop arrived).
/// `temporary` removes the file afterwards (no `--summary` was given).
pub fn report(path: &Path, temporary: bool) -> Result<bool> {
    // A temporary file exists, empty, before the monitor writes it.
    if std::fs::metadata(path).map_or(true, |m| m.len() == 0) {
        supervisor::log(format!("no run summary was written ({})", path.display()));
        return Ok(false);
    }
    let s = read(path)?;
    let or_nan = |x: Option<f64>| x.unwrap_or(f64::NAN);
    let capture = s
        .latency
        .spans
        .get("capture_to_arm_command")
        .cloned()
        .flatten();
    println!("== run summary");
    println!(
        "servo outcome      {} after {:.1} s (what the servo believed)",
        s.servo_outcome.name(),
        s.elapsed_s
    );
    println!(
        "success            {}{}",
        match s.success {
            Some(true) => "yes (on the simulator's truth)",
            Some(false) => "NO (on the simulator's truth)",
            None => "unknown (no ground truth)",
        },
        s.failure
            .as_deref()
            .map_or(String::new(), |f| format!(": {f}"))
    );
    if let Some(f) = &s.face {
        face_lines(f);
    } else {
        println!(
            "grasp              {} (the true pose allows: {})",
            s.grasp_class.as_deref().unwrap_or("none"),
            if s.true_grasp_classes.is_empty() {
                "unknown".to_string()
            } else {
                s.true_grasp_classes.join(", ")
            }
        );
        println!(
            "final error        {:.1} mm, {:.2} deg (true hand vs the true grasp)",
            or_nan(s.final_position_error_m) * 1e3,
            or_nan(s.final_angle_error_deg)
        );
        if let Some(f) = s.fingers_error_deg {
            println!("fingers            {f:.2} deg from across the target's true axis");
        }
        println!(
            "target estimate    {:.1} mm, {:.2} deg from the truth (believed axis std {:.2} deg, constraint {})",
            or_nan(s.target.position_error_m) * 1e3,
            or_nan(s.target.axis_error_deg),
            or_nan(s.target.axis_std_deg),
            s.target.axis_constraint.as_deref().unwrap_or("none")
        );
    }
    println!(
        "gripper            {}",
        match (s.gripper_closed, s.gripper_width_mm) {
            (Some(true), _) => "closed".to_string(),
            (Some(false), Some(w)) => format!("NOT closed: {w:.1} mm wide"),
            _ => "not seen after the end".to_string(),
        }
    );
    println!(
        "initial theta      {:.2} deg (eq. 2 at the first grasp-preparation step)",
        or_nan(s.initial_theta_deg)
    );
    println!(
        "watchdog holds     {} (zero velocity on lost or stale poses after the arm moved)",
        s.watchdog_holds
            .map_or_else(|| "null".to_string(), |h| h.to_string())
    );
    println!(
        "capture -> command p50 {:.2} ms, p99 {:.2} ms",
        capture.as_ref().map_or(f64::NAN, |c| c.p50_ms),
        capture.as_ref().map_or(f64::NAN, |c| c.p99_ms)
    );
    for b in &s.bridges {
        println!(
            "bridge {:<11} peer clock {}, {} imported, {} exported, {} stale dropped, {} before the clock, {} refused",
            b.host,
            match (b.peer_clock_offset_us, b.offset_uncertainty_us) {
                (Some(o), Some(u)) => format!("{o:+.1} us +- {u:.1} us"),
                _ => "unknown".to_string(),
            },
            b.imported,
            b.exported,
            b.stale_dropped,
            b.dropped_before_clock,
            b.refused
        );
    }
    if temporary {
        let _ = std::fs::remove_file(path);
    } else {
        println!("summary            {}", path.display());
    }
    Ok(s.success.unwrap_or(s.servo_outcome.succeeded()))
}
