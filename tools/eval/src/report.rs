//! The evaluation's figures: overall and per class, on the truth, with what the servo
//! believed beside it (runs it called converged that the truth calls failed).

use crate::SceneResult;
use crate::sample::{Class, Space};

pub fn percentile(v: &[f64], q: f64) -> f64 {
    let mut s: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if s.is_empty() {
        return f64::NAN;
    }
    s.sort_by(|a, b| a.total_cmp(b));
    s[((s.len() - 1) as f64 * q).round() as usize]
}

/// The figures of one group of runs.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Row {
    pub name: String,
    pub runs: usize,
    pub succeeded: usize,
    /// The servo said converged, the truth says failed.
    pub false_converged: usize,
    pub position_error_mm_p90: f64,
    pub angle_error_deg_p90: f64,
    /// Over the lying grasps (the fingers across the target's axis).
    pub fingers_error_deg_p90: f64,
    pub target_axis_error_deg_p90: f64,
    pub target_position_error_mm_p90: f64,
    pub elapsed_s_p50: f64,
}

impl Row {
    fn of(name: &str, rs: &[&SceneResult]) -> Row {
        let col = |g: fn(&SceneResult) -> f64| rs.iter().map(|r| g(r)).collect::<Vec<_>>();
        Row {
            name: name.to_string(),
            runs: rs.len(),
            succeeded: rs.iter().filter(|r| r.success).count(),
            false_converged: rs
                .iter()
                .filter(|r| r.servo_outcome == "converged" && !r.success)
                .count(),
            position_error_mm_p90: percentile(&col(|r| r.final_position_error_m * 1e3), 0.9),
            angle_error_deg_p90: percentile(&col(|r| r.final_angle_error_deg), 0.9),
            fingers_error_deg_p90: percentile(&col(|r| r.fingers_error_deg), 0.9),
            target_axis_error_deg_p90: percentile(&col(|r| r.target_axis_error_deg), 0.9),
            target_position_error_mm_p90: percentile(
                &col(|r| r.target_position_error_m * 1e3),
                0.9,
            ),
            elapsed_s_p50: percentile(&col(|r| r.elapsed_s), 0.5),
        }
    }

    pub fn rate(&self) -> f64 {
        if self.runs == 0 {
            f64::NAN
        } else {
            self.succeeded as f64 / self.runs as f64
        }
    }
}

/// A target counts as in full view when each camera sees at least this fraction of
/// its silhouette (from the head fixated on it; see `crate::visibility`).
pub const FULL_VIEW: f64 = 0.9;

pub struct Report {
    pub all: Row,
    pub classes: Vec<Row>,
    /// The draws whose target a camera saw less than [`FULL_VIEW`] of (hidden in part
    /// by the scene's clutter or the distractor), each replaced in the classes by a
    /// draw in full view and run as well: reported apart, a finding of its own.
    pub hidden: Option<Row>,
}

impl Report {
    pub fn new(results: &[SceneResult], hidden: &[SceneResult]) -> Report {
        let all: Vec<&SceneResult> = results.iter().collect();
        let classes = Class::ALL
            .iter()
            .map(|c| {
                let rs: Vec<&SceneResult> =
                    results.iter().filter(|r| r.params.class == *c).collect();
                Row::of(c.name(), &rs)
            })
            .filter(|r| r.runs > 0)
            .collect();
        let hidden: Vec<&SceneResult> = hidden.iter().collect();
        Report {
            all: Row::of("all", &all),
            classes,
            hidden: (!hidden.is_empty()).then(|| Row::of("partly hidden", &hidden)),
        }
    }

    /// The goal: ≥ 95% overall, ≥ 90% in every class.
    pub fn meets_goal(&self) -> bool {
        self.all.rate() >= 0.95 && self.classes.iter().all(|c| c.rate() >= 0.90)
    }

    /// The table; below `all`, the partly hidden draws (a camera sees less than
    /// [`FULL_VIEW`] of the target), not counted in the classes or `all`.
    pub fn print(&self, seed: u64, space: Space) {
        println!(
            "scenes {}, succeeded {} ({:.1} %) on the truth, seed {seed}, space {space:?}",
            self.all.runs,
            self.all.succeeded,
            100.0 * self.all.rate()
        );
        println!(
            "{:<20} {:>5} {:>8} {:>10} {:>9} {:>9} {:>11} {:>10} {:>10} {:>8}",
            "class",
            "runs",
            "success",
            "false-conv",
            "pos p90",
            "ang p90",
            "fingers p90",
            "t-axis p90",
            "t-pos p90",
            "time p50"
        );
        println!(
            "{:<20} {:>5} {:>8} {:>10} {:>9} {:>9} {:>11} {:>10} {:>10} {:>8}",
            "", "", "%", "", "mm", "deg", "deg", "deg", "mm", "s"
        );
        for r in self
            .classes
            .iter()
            .chain(std::iter::once(&self.all))
            .chain(&self.hidden)
        {
            println!(
                "{:<20} {:>5} {:>8.1} {:>10} {:>9.1} {:>9.2} {:>11.2} {:>10.2} {:>10.1} {:>8.1}",
                r.name,
                r.runs,
                100.0 * r.rate(),
                r.false_converged,
                r.position_error_mm_p90,
                r.angle_error_deg_p90,
                r.fingers_error_deg_p90,
                r.target_axis_error_deg_p90,
                r.target_position_error_mm_p90,
                r.elapsed_s_p50
            );
        }
    }

    pub fn json(&self) -> serde_json::Value {
        serde_json::json!({ "all": self.all, "classes": self.classes, "hidden": self.hidden })
    }
}
