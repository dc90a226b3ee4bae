//! The run summary: what `sg-monitor` writes at the end of a run (JSON, judged on the
//! simulator's ground truth, with what the system believed beside it), what `grasp run`
//! adds its per-process figures to and prints, and what `grasp eval` reads per scene.
//! One type both ways, so a field renamed on one side fails to compile on the other
//! instead of reading as NaN. Figures that can be undefined (no ground truth, nothing
//! measured) are `Option`: JSON has no NaN.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// How the run ended, as the servo (or the monitor, for a run stopped from outside)
/// reported it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RunOutcome {
    Converged,
    /// Open loop only: the arm arrived where it was sent.
    ReachedOpenLoop,
    Timeout,
    /// The arm refused the grasp's reach pose (see `failure`).
    Unreachable,
    Failed,
}

impl RunOutcome {
    /// The servo believes it did what it was asked (closed loop converged, or open loop
    /// arrived). Not the truth: see [`RunSummary::success`].
    pub fn succeeded(self) -> bool {
        matches!(self, RunOutcome::Converged | RunOutcome::ReachedOpenLoop)
    }

    pub fn name(self) -> &'static str {
        match self {
            RunOutcome::Converged => "converged",
            RunOutcome::ReachedOpenLoop => "reached-open-loop",
            RunOutcome::Timeout => "timeout",
            RunOutcome::Unreachable => "unreachable",
            RunOutcome::Failed => "failed",
        }
    }
}

/// A simulated grasp succeeds when the true hand is within these of the true grasp (the
/// grasp rule applied to the true target pose) and the gripper closed.
pub const SUCCESS_POSITION_M: f64 = 0.01;
pub const SUCCESS_ANGLE_DEG: f64 = 3.0;
/// A lying target is taken from above; the grasp succeeds only with the fingers'
/// closing line within this of across the target's TRUE axis (deg). Inside the
/// friction cone of a conservative μ = 0.2 (11.3°), so the jaws close on the sides of a
/// cylinder or the faces of a box without it turning out of them.
pub const FINGERS_ACROSS_DEG: f64 = 10.0;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    /// How the servo said the run ended: what it believed.
    pub servo_outcome: RunOutcome,
    /// Judged on the simulator's truth: the servo converged, the gripper closed (the
    /// arm's report, [`RunSummary::gripper_closed`]) and the true hand
    /// within [`SUCCESS_POSITION_M`] and [`SUCCESS_ANGLE_DEG`] of the true grasp: the
    /// hand's centre and axis; for a lying target also the fingers' roll about the
    /// hand's axis, within [`FINGERS_ACROSS_DEG`] of across the target's axis (beside
    /// a standing or leaning one the roll is not judged). `None` without ground truth.
    pub success: Option<bool>,
    /// Why the run did not succeed, in words (none when it did).
    pub failure: Option<String>,
    pub elapsed_s: f64,
    /// True hand centre vs the true grasp's hand centre, metres.
    pub final_position_error_m: Option<f64>,
    /// True hand axis vs the true grasp's hand axis, degrees.
    pub final_angle_error_deg: Option<f64>,
    /// A lying target: the TRUE fingers' closing line vs across its TRUE axis, degrees
    /// (its angle from the plane perpendicular to the axis).
    #[serde(default)]
    pub fingers_error_deg: Option<f64>,
    /// The grasp class the servo chose (`upright`, `leaning`, `lying`) and the ones the
    /// true pose allows.
    pub grasp_class: Option<String>,
    pub true_grasp_classes: Vec<String>,
    /// The servo's last goal relative to its target estimate (m).
    pub goal_offset_m: Option<[f64; 3]>,
    pub target: TargetSummary,
    /// θ of eq. 2 at the first grasp-preparation step.
    pub initial_theta_deg: Option<f64>,
    pub initial_u: Option<[f64; 3]>,
    /// Zero-velocity holds on lost or stale poses after the arm moved.
    pub watchdog_holds: Option<u32>,
    /// The servo's own last error (what it believed).
    pub final_servo_estimate: Option<ServoEstimate>,
    pub frames: FramesSummary,
    pub latency: LatencySummary,
    /// This host's bridges to other hosts (none on one host): the peer's clock offset
    /// and its uncertainty, and what crossed, as each last reported it.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub bridges: Vec<BridgeSummary>,
    /// The gripper as the arm reported it once the servo converged (and had closed it):
    /// closed within 2 s, or not. `None`: no arm state seen then.
    #[serde(default)]
    pub gripper_closed: Option<bool>,
    #[serde(default)]
    pub gripper_width_mm: Option<f64>,
    /// A grasp on a specified face: judged on that face, not the grasp rule.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub face: Option<FaceSummary>,
    /// CPU per configured process, added by `grasp run` after the monitor wrote the
    /// rest.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub processes: Option<Vec<ProcessUsage>>,
}

/// One bridge's last status ([`crate::BridgeStatus`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BridgeSummary {
    pub host: String,
    /// Peer clock minus this host's (µs) and the bound on its error; none before the
    /// first ping exchange.
    pub peer_clock_offset_us: Option<f64>,
    pub offset_uncertainty_us: Option<f64>,
    pub clock_exchanges: u64,
    pub exported: u64,
    pub imported: u64,
    /// Imports older than the bridge's `max_age_ms`: dropped, never delivered late.
    pub stale_dropped: u64,
    pub dropped_before_clock: u64,
    pub refused: u64,
}

impl From<&crate::BridgeStatus> for BridgeSummary {
    fn from(s: &crate::BridgeStatus) -> Self {
        let known = s.clock_known != 0;
        BridgeSummary {
            host: s.host(),
            peer_clock_offset_us: known.then(|| s.peer_clock_offset_ns as f64 / 1e3),
            offset_uncertainty_us: known.then(|| s.offset_uncertainty_ns as f64 / 1e3),
            clock_exchanges: s.clock_exchanges,
            exported: s.exported,
            imported: s.imported,
            stale_dropped: s.stale_dropped,
            dropped_before_clock: s.dropped_before_clock,
            refused: s.refused,
        }
    }
}

/// The last valid target estimate beside the truth.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TargetSummary {
    pub estimated_position_m: Option<[f64; 3]>,
    pub estimated_axis: Option<[f64; 3]>,
    pub true_position_m: Option<[f64; 3]>,
    pub true_axis: Option<[f64; 3]>,
    pub position_error_m: Option<f64>,
    pub axis_error_deg: Option<f64>,
    /// The estimator's own axis uncertainty (deg) and the constraint it used
    /// (`none`, `lying`, `upright`): what it believed beside the error.
    pub axis_std_deg: Option<f64>,
    pub axis_constraint: Option<String>,
}

/// A grasp on a specified face succeeds when the true tool centre point is within
/// this of the true face's midpoint (moved `grasp_depth_m` past the face), the true
/// approach within [`FACE_APPROACH_DEG`] of the true face's normal and the fingers
/// within [`FACE_CLOSING_DEG`] of across the true edge (issue #18).
pub const FACE_POSITION_M: f64 = 0.005;
pub const FACE_APPROACH_DEG: f64 = 3.0;
pub const FACE_CLOSING_DEG: f64 = 5.0;

/// A grasp specified on a face (`grasp spec`, the UI): what the spec said beside the
/// true face it outlined, and where the true tool ended against the true grasp.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct FaceSummary {
    pub spec_seq: u64,
    /// `fitted`, `support` or `upright` (`messages::NormalSource`).
    pub normal_source: String,
    pub believed_midpoint_m: [f64; 3],
    pub believed_normal: [f64; 3],
    pub fit_rms_mm: f64,
    /// The largest corner's reprojection residual (px).
    pub max_residual_px: f64,
    /// The target's face nearest the spec's normal (none: no planar face near it).
    pub true_midpoint_m: Option<[f64; 3]>,
    pub true_normal: Option<[f64; 3]>,
    /// Spec vs that face.
    pub midpoint_error_mm: Option<f64>,
    pub normal_error_deg: Option<f64>,
    pub fitted_normal_error_deg: Option<f64>,
    /// The true tool against the true grasp, at the end.
    pub grasp_point_error_mm: Option<f64>,
    pub approach_error_deg: Option<f64>,
    /// Fingers from across the true edge (a line: 0..90 deg; none for a round face).
    pub closing_error_deg: Option<f64>,
    /// The true face's side the fingers were judged against (the one nearest the
    /// spec's closing line): a test checks it is across the edge it picked.
    #[serde(default)]
    pub true_closing: Option<[f64; 3]>,
    /// The arm's believed base's turn about the support's normal as the servo saw it
    /// from the hand's motion (deg), which it took off the fingers' roll goal.
    #[serde(default)]
    pub base_yaw_estimate_deg: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ServoEstimate {
    pub position_error_m: Option<f64>,
    pub theta_deg: Option<f64>,
}

/// Messages seen and missed (by sequence gaps) on one topic.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Flow {
    pub received: u64,
    pub dropped: u64,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct TrackFlow {
    pub received: u64,
    pub dropped: u64,
    /// Tracks that reported the target lost.
    pub lost: u64,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct PoseFlows {
    pub object: Flow,
    pub hand: Flow,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct FramesSummary {
    pub camera_pairs: Flow,
    pub arm_velocity_commands: u64,
    /// Per track topic (short name, e.g. `track/left/object`).
    pub tracks: BTreeMap<String, TrackFlow>,
    pub poses: PoseFlows,
}

/// Percentiles of one latency span, in milliseconds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SpanStats {
    pub count: u64,
    pub p50_ms: f64,
    pub p90_ms: f64,
    pub p99_ms: f64,
    pub max_ms: f64,
    pub mean_ms: f64,
}

/// Latency per span (none where nothing was measured) and the frames counted.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct LatencySummary {
    pub frames: u64,
    #[serde(flatten)]
    pub spans: BTreeMap<String, Option<SpanStats>>,
}

/// CPU time of one configured process over the run (all its restarts), and the cores
/// it was seen running on (sampled from /proc every second).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProcessUsage {
    pub name: String,
    pub pinned_core: Option<usize>,
    pub starts: u64,
    pub cpu_s: f64,
    pub wall_s: f64,
    pub cpu_percent: f64,
    pub cores_seen: BTreeMap<String, u64>,
    /// Exits with a failure status during the run (crashes, errors; hung kills too).
    pub failed_exits: u32,
    /// Instances killed because their heartbeat stopped (`liveness_timeout_ms`).
    pub hung_kills: u32,
}

/// `Some(x)` when `x` is a number (NaN and infinities are "undefined").
pub fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

/// `Some(v)` when every component is a number.
pub fn finite3(v: [f64; 3]) -> Option<[f64; 3]> {
    v.iter().all(|x| x.is_finite()).then_some(v)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn summary() -> RunSummary {
        RunSummary {
            servo_outcome: RunOutcome::ReachedOpenLoop,
            success: Some(false),
            failure: Some("open loop".into()),
            elapsed_s: 6.5,
            final_position_error_m: Some(0.003),
            final_angle_error_deg: None,
            fingers_error_deg: None,
            grasp_class: Some("lying".into()),
            true_grasp_classes: vec!["lying".into()],
            goal_offset_m: Some([0.0, 0.0, 0.06]),
            target: TargetSummary::default(),
            initial_theta_deg: finite(f64::NAN),
            initial_u: finite3([1.0, f64::NAN, 0.0]),
            watchdog_holds: Some(2),
            final_servo_estimate: None,
            frames: FramesSummary::default(),
            gripper_closed: Some(true),
            gripper_width_mm: Some(0.0),
            face: None,
            bridges: vec![BridgeSummary {
                host: "a".into(),
                peer_clock_offset_us: Some(-12.5),
                offset_uncertainty_us: Some(180.0),
                clock_exchanges: 40,
                exported: 300,
                imported: 1200,
                stale_dropped: 3,
                dropped_before_clock: 0,
                refused: 0,
            }],
            latency: LatencySummary {
                frames: 10,
                spans: [(
                    "capture_to_arm_command".to_string(),
                    Some(SpanStats {
                        count: 10,
                        p50_ms: 0.4,
                        p90_ms: 0.6,
                        p99_ms: 1.1,
                        max_ms: 1.2,
                        mean_ms: 0.45,
                    }),
                )]
                .into(),
            },
            processes: None,
        }
    }

    /// The layout tests and scripts read (`/latency/<span>/p50_ms`, `outcome`), and
    /// back to the same value.
    #[test]
    fn a_summary_round_trips_through_json_with_its_layout() {
        let s = summary();
        let v = serde_json::to_value(&s).unwrap();
        assert_eq!(v["servo_outcome"], "reached-open-loop");
        assert_eq!(v["success"], false);
        assert_eq!(v["latency"]["frames"], 10);
        assert_eq!(v["latency"]["capture_to_arm_command"]["p50_ms"], 0.4);
        assert!(v["initial_theta_deg"].is_null() && v["initial_u"].is_null());
        assert!(v.get("processes").is_none());
        let back: RunSummary = serde_json::from_value(v).unwrap();
        assert_eq!(back, s);
    }

    /// A field missing is an error naming it, not a NaN.
    #[test]
    fn a_summary_missing_a_field_is_refused_naming_it() {
        let mut v = serde_json::to_value(summary()).unwrap();
        v.as_object_mut().unwrap().remove("elapsed_s");
        let e = serde_json::from_value::<RunSummary>(v).unwrap_err();
        assert!(e.to_string().contains("elapsed_s"), "{e}");
    }
}
