use crate::judge::{Judged, angle_deg, judge};
use anyhow::{Context, Result};
use bus::{Bus, EventLoop, Exit, Flow, Wake};
use messages::summary::{
    FramesSummary, PoseFlows, RunOutcome, RunSummary, ServoEstimate, TargetSummary, TrackFlow,
    finite, finite3,
};
use messages::{
    ArmVelocityCommand, AxisConstraint, EllipseTrack, GraspSpec, GroundTruth, HeadState, Pose3d,
    PoseStatus, ServoOutcome, ServoPhase, ServoStatus, SimToolPose, TrackStatus, Unreachability,
    topics,
};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use servo::{GraspClass, GraspRule};
use std::path::PathBuf;
use std::time::Duration;

#[derive(clap::Parser, Debug)]
#[command(about = "Evaluate a simulated run against ground truth and write its summary")]
pub struct Args {
    /// Write the summary (JSON) here.
    #[arg(long)]
    pub summary: PathBuf,
    /// The servo's config: the true grasp is its grasp rule applied to the true pose.
    #[arg(long, default_value = "config/servo.toml")]
    pub servo_config: PathBuf,
    #[arg(long, default_value = "info")]
    pub log: String,
    #[command(flatten)]
    pub bus: bus::cli::BusArgs,
}

/// Messages seen on one topic and the sequence numbers that never arrived.
#[derive(Default)]
struct Flowmeter {
    received: u64,
    dropped: u64,
    last: Option<u64>,
}

impl Flowmeter {
    fn see(&mut self, seq: u64) {
        self.received += 1;
        if let Some(l) = self.last
            && seq > l + 1
        {
            self.dropped += seq - l - 1;
        }
        self.last = Some(seq);
    }
    fn flow(&self) -> messages::summary::Flow {
        messages::summary::Flow {
            received: self.received,
            dropped: self.dropped,
        }
    }
}

/// What the monitor saw of the run.
#[derive(Default)]
struct Seen {
    truth: Option<GroundTruth>,
    status: Option<ServoStatus>,
    /// The servo's phase on its last step before it ended.
    last_running_phase: Option<ServoPhase>,
    last_valid: [Option<Pose3d>; 2],
    pose_flow: [Flowmeter; 2],
    track_flow: [Flowmeter; 4],
    lost: [u64; 4],
    camera_flow: Flowmeter,
    commands: u64,
    latency: profile::LatencyProfile,
    /// How the servo said the run ended (none while it runs).
    outcome: Option<ServoOutcome>,
    last_law: Option<ServoStatus>,
    /// Each host bridge's latest status, by host name.
    bridges: std::collections::BTreeMap<String, messages::BridgeStatus>,
    /// The grasp specs published, by seq (the servo's status says which it acts on).
    specs: std::collections::BTreeMap<u64, GraspSpec>,
    /// The arm's true tool pose, latest.
    tool: Option<SimToolPose>,
    /// When the servo reported its outcome (the run ends once the gripper has closed).
    ended_at: Option<std::time::Instant>,
    /// The gripper's width the arm last reported after that (m).
    gripper_width: Option<f64>,
    /// The line the fingers close along in the tool frame (the servo's config).
    /// (Zero until set from the config.)
    closing_in_ee: Vector3<f64>,
}

/// A gripper reported this narrow has closed (m; the simulated one has no contact and
/// closes to 0 in 0.8 s).
const GRIPPER_CLOSED_M: f64 = 0.005;
/// How long after the servo converged the gripper has to close.
const GRIPPER_WAIT: Duration = Duration::from_secs(2);

impl Seen {
    fn gripper_closed(&self) -> Option<bool> {
        self.gripper_width.map(|w| w <= GRIPPER_CLOSED_M)
    }

    /// The run is over: the servo ended, and after a convergence the gripper closed
    /// (or had its time).
    fn over(&self) -> bool {
        self.ended_at.is_some_and(|t| {
            self.outcome != Some(ServoOutcome::Converged)
                || self.gripper_closed() == Some(true)
                || t.elapsed() >= GRIPPER_WAIT
        })
    }
}

fn v3(a: [f64; 3]) -> Vector3<f64> {
    Vector3::new(a[0], a[1], a[2])
}

fn run_outcome(o: ServoOutcome) -> RunOutcome {
    match o {
        ServoOutcome::Converged => RunOutcome::Converged,
        ServoOutcome::Reached => RunOutcome::ReachedOpenLoop,
        ServoOutcome::Timeout => RunOutcome::Timeout,
        ServoOutcome::Unreachable => RunOutcome::Unreachable,
        _ => RunOutcome::Failed,
    }
}

impl Seen {
    /// Whether the run succeeded on the truth, and why not in words.
    fn verdict(&self, outcome: RunOutcome, j: Option<&Judged>) -> (Option<bool>, Option<String>) {
        let reason = match (outcome, self.status.map(|s| s.unreachable)) {
            (RunOutcome::Unreachable, Some(u)) => Some(format!(
                "unreachable: the arm refused the reach pose ({})",
                match Unreachability::from_code(u) {
                    Ok(Unreachability::OutOfReach) => "beyond its reach",
                    _ => "the move stalled: joint limits or a singularity",
                }
            )),
            (RunOutcome::Timeout, _) => Some(format!(
                "timeout in {}",
                self.last_running_phase
                    .map_or("an unknown phase".to_string(), |p| format!("{p:?}"))
            )),
            (RunOutcome::Converged | RunOutcome::ReachedOpenLoop, _) => None,
            (o, _) => Some(format!("the servo ended {}", o.name())),
        };
        let Some(j) = j else {
            return (None, reason);
        };
        if let Some(r) = reason {
            return (Some(false), Some(r));
        }
        if !j.class_admissible {
            return (
                Some(false),
                Some("the servo grasped the target as the wrong class".to_string()),
            );
        }
        crate::judge::verdict(j)
    }

    /// The spec the servo acts on, judged on the target's true face.
    fn face(&self, grasp_depth: f64) -> Option<crate::face::Judged> {
        let taken = self.status?.spec_seq.checked_sub(1)?;
        let spec = self.specs.get(&taken)?;
        Some(crate::face::judge(
            spec,
            self.truth.as_ref(),
            self.tool.as_ref(),
            grasp_depth,
        ))
    }

    /// The gripper's part of the verdict: a grasp succeeds only with it closed.
    fn with_gripper(&self, mut s: RunSummary) -> RunSummary {
        s.gripper_closed = self.gripper_closed();
        s.gripper_width_mm = self.gripper_width.map(|w| w * 1e3);
        if s.success == Some(true) && s.gripper_closed != Some(true) {
            s.success = Some(false);
            s.failure = Some(match s.gripper_width_mm {
                Some(w) => format!(
                    "the gripper did not close: {w:.1} mm wide {} s after the servo converged",
                    GRIPPER_WAIT.as_secs()
                ),
                None => "the gripper was never seen closed (no arm state after the end)".into(),
            });
        }
        s
    }

    /// The true tool's closing line (world), as the simulated arm last reported it.
    fn fingers(&self) -> Option<Vector3<f64>> {
        let q = self.tool?.orientation;
        let q = UnitQuaternion::from_quaternion(Quaternion::new(q[3], q[0], q[1], q[2]));
        Some(q * self.closing_in_ee).filter(|f| f.norm() > 0.5)
    }

    /// The summary of a grasp on a specified face: judged on that face.
    fn with_face(&self, mut s: RunSummary, grasp_depth: Option<f64>) -> RunSummary {
        let Some(depth) = grasp_depth else {
            return s;
        };
        let Some(j) = self.face(depth) else {
            // A servo in plane-and-edge mode has no other grasp to be judged on.
            s.grasp_class = None;
            s.true_grasp_classes.clear();
            s.final_position_error_m = None;
            s.final_angle_error_deg = None;
            if s.success.is_some() {
                s.success = Some(false);
                s.failure = Some(
                    s.failure
                        .unwrap_or_else(|| "no grasp spec was acted on: nothing to judge".into()),
                );
            }
            return s;
        };
        s.grasp_class = None;
        s.true_grasp_classes.clear();
        s.final_position_error_m = j.summary.grasp_point_error_mm.map(|e| e * 1e-3);
        s.final_angle_error_deg = j.summary.approach_error_deg;
        let (success, failure) = match (s.servo_outcome, j.miss) {
            (RunOutcome::Converged, None) => (Some(true), None),
            (RunOutcome::Converged, Some(m)) => (Some(false), Some(m)),
            (o, _) => (
                Some(false),
                s.failure
                    .or_else(|| Some(format!("the servo ended {}", o.name()))),
            ),
        };
        s.success = success;
        s.failure = failure;
        s.face = Some(messages::summary::FaceSummary {
            base_yaw_estimate_deg: self.status.and_then(|st| finite(st.base_yaw_deg)),
            ..j.summary
        });
        s
    }

    /// The run summary: the outcome judged on the simulator's ground truth, what the
    /// system believed beside it.
    fn summary(&self, elapsed_s: f64, track_names: &[&str; 4], rule: &GraspRule) -> RunSummary {
        let servo_class = self
            .status
            .and_then(|s| GraspClass::from_code(s.grasp_class));
        let judged = self
            .truth
            .as_ref()
            .and_then(|t| judge(rule, t, servo_class, self.fingers()));
        let servo_outcome = run_outcome(self.outcome.unwrap_or(ServoOutcome::Running));
        let (success, failure) = self.verdict(servo_outcome, judged.as_ref());
        let est = self.last_valid[0];
        RunSummary {
            servo_outcome,
            success,
            failure,
            elapsed_s,
            final_position_error_m: judged.as_ref().and_then(|j| finite(j.position_error)),
            final_angle_error_deg: judged.as_ref().and_then(|j| finite(j.angle_error)),
            fingers_error_deg: judged
                .as_ref()
                .and_then(|j| j.fingers_error)
                .and_then(finite),
            grasp_class: servo_class.map(|c| c.name().to_string()),
            true_grasp_classes: judged
                .as_ref()
                .map(|j| {
                    j.true_classes
                        .iter()
                        .map(|c| c.name().to_string())
                        .collect()
                })
                .unwrap_or_default(),
            goal_offset_m: self.status.and_then(|s| finite3(s.goal_offset)),
            target: TargetSummary {
                estimated_position_m: est.map(|p| p.position),
                estimated_axis: est.map(|p| p.axis),
                true_position_m: self.truth.map(|t| t.target_position),
                true_axis: self.truth.map(|t| t.target_axis),
                position_error_m: match (&est, &self.truth) {
                    (Some(p), Some(t)) => finite((v3(p.position) - v3(t.target_position)).norm()),
                    _ => None,
                },
                axis_error_deg: match (&est, &self.truth) {
                    (Some(p), Some(t)) => finite(angle_deg(&v3(p.axis), &v3(t.target_axis))),
                    _ => None,
                },
                axis_std_deg: est.and_then(|p| finite(p.axis_std_deg)),
                axis_constraint: est.map(|p| {
                    match AxisConstraint::from_code(p.axis_constraint) {
                        Ok(AxisConstraint::Lying) => "lying",
                        Ok(AxisConstraint::Upright) => "upright",
                        _ => "none",
                    }
                    .to_string()
                }),
            },
            initial_theta_deg: self.status.and_then(|s| finite(s.initial_theta_deg)),
            initial_u: self.status.and_then(|s| finite3(s.initial_u)),
            watchdog_holds: self.status.map(|s| s.holds),
            final_servo_estimate: self.last_law.map(|s| ServoEstimate {
                position_error_m: finite(s.position_error_m),
                theta_deg: finite(s.theta_deg),
            }),
            frames: FramesSummary {
                camera_pairs: self.camera_flow.flow(),
                arm_velocity_commands: self.commands,
                tracks: track_names
                    .iter()
                    .zip(self.track_flow.iter())
                    .zip(self.lost.iter())
                    .map(|((n, f), l)| {
                        let t = TrackFlow {
                            received: f.received,
                            dropped: f.dropped,
                            lost: *l,
                        };
                        (n.to_string(), t)
                    })
                    .collect(),
                poses: PoseFlows {
                    object: self.pose_flow[0].flow(),
                    hand: self.pose_flow[1].flow(),
                },
            },
            latency: self.latency.report().summary(),
            bridges: self.bridges.values().map(Into::into).collect(),
            face: None,
            gripper_closed: None,
            gripper_width_mm: None,
            processes: None,
        }
    }
}

pub fn run(a: &Args) -> Result<()> {
    let text = std::fs::read_to_string(&a.servo_config)
        .with_context(|| format!("cannot read the servo config {}", a.servo_config.display()))?;
    let servo_cfg = stages::servo_config::parse(&text, &a.servo_config)?;
    let rule = servo_cfg.grasp;
    let grasp_depth = match servo_cfg.target {
        stages::servo_config::TargetSource::GraspSpec { grasp_depth } => Some(grasp_depth),
        stages::servo_config::TargetSource::Trackers => None,
    };
    let bus = Bus::open(&a.bus.options(), "monitor")?;
    let truth_sub = bus.subscriber::<GroundTruth>(topics::GROUND_TRUTH)?;
    let status_sub = bus.subscriber::<ServoStatus>(topics::SERVO_STATUS)?;
    let pose_subs = [
        bus.subscriber::<Pose3d>(topics::POSE_OBJECT)?,
        bus.subscriber::<Pose3d>(topics::POSE_HAND)?,
    ];
    let cmd_sub = bus.subscriber::<ArmVelocityCommand>(topics::ARM_VELOCITY)?;
    let track_names = ["left/object", "right/object", "left/hand", "right/hand"];
    let track_subs = [
        bus.subscriber::<EllipseTrack>(topics::TRACK_LEFT_OBJECT)?,
        bus.subscriber::<EllipseTrack>(topics::TRACK_RIGHT_OBJECT)?,
        bus.subscriber::<EllipseTrack>(topics::TRACK_LEFT_HAND)?,
        bus.subscriber::<EllipseTrack>(topics::TRACK_RIGHT_HAND)?,
    ];
    // The camera publishes one head state per stereo pair, numbered like the frames.
    let head_sub = bus.subscriber::<HeadState>(topics::HEAD_STATE)?;
    let bridge_sub = bus.subscriber::<messages::BridgeStatus>(topics::BRIDGE_STATUS)?;
    // The servo's copy: the publisher's (`grasp spec`, the UI) may come and go before
    // this subscriber exists.
    let spec_sub = bus.subscriber::<GraspSpec>(topics::SERVO_SPEC)?;
    let tool_sub = bus.subscriber::<SimToolPose>(topics::SIM_TOOL_POSE)?;
    let arm_sub = bus.subscriber::<messages::ArmState>(topics::ARM_STATE)?;
    let control = bus.control()?;
    let start = bus::monotonic_ns();

    let mut seen = Seen {
        closing_in_ee: servo_cfg.servo.closing_in_ee.into_inner(),
        ..Seen::default()
    };

    let mut lp = EventLoop::new()
        .control(&control)
        .input(truth_sub.listener(), None)
        .input(status_sub.listener(), None);
    lp = lp
        .input(pose_subs[0].listener(), None)
        .input(pose_subs[1].listener(), None)
        .input(cmd_sub.listener(), None);
    for t in &track_subs {
        lp = lp.input(t.listener(), None);
    }
    lp = lp
        .input(head_sub.listener(), None)
        .input(bridge_sub.listener(), None)
        .input(spec_sub.listener(), None)
        .input(tool_sub.listener(), None);
    tracing::info!(summary = %a.summary.display(), "monitor ready");
    let exit = lp.tick(Duration::from_secs(1)).run(|w| -> Result<Flow> {
        let _span = tracing::trace_span!("monitor", wake = ?w).entered();
        match w {
            Wake::Input(0) => seen.truth = truth_sub.latest()?.or(seen.truth),
            Wake::Input(1) => {
                while let Some(s) = status_sub.receive()? {
                    seen.status = Some(s);
                    if s.outcome == ServoOutcome::Running.code() {
                        seen.last_running_phase = ServoPhase::from_code(s.phase).ok();
                    }
                    if s.theta_deg.is_finite() {
                        seen.last_law = Some(s);
                    }
                    if s.outcome != ServoOutcome::Running.code() && seen.ended_at.is_none() {
                        seen.outcome = Some(
                            ServoOutcome::from_code(s.outcome).unwrap_or(ServoOutcome::Failed),
                        );
                        seen.ended_at = Some(std::time::Instant::now());
                    }
                }
            }
            Wake::Input(i @ 2..=3) => {
                let k = i - 2;
                while let Some(p) = pose_subs[k].receive()? {
                    seen.pose_flow[k].see(p.stamp.seq);
                    if p.status == PoseStatus::Valid.code() {
                        seen.last_valid[k] = Some(p);
                    }
                }
            }
            Wake::Input(4) => {
                while let Some(c) = cmd_sub.receive()? {
                    seen.commands += 1;
                    // Counts each frame's first command only (see LatencyProfile).
                    seen.latency.record_command(c.stamp, &c.stages);
                }
            }
            Wake::Input(9) => {
                while let Some(h) = head_sub.receive()? {
                    seen.camera_flow.see(h.seq);
                }
            }
            Wake::Input(10) => {
                while let Some(b) = bridge_sub.receive()? {
                    seen.bridges.insert(b.host(), b);
                }
            }
            Wake::Input(11) => {
                while let Some(s) = spec_sub.receive()? {
                    // Bounded: a publisher resending one spec does not grow it.
                    if seen.specs.len() < 256 || seen.specs.contains_key(&s.seq) {
                        seen.specs.insert(s.seq, s);
                    }
                }
            }
            Wake::Input(12) => seen.tool = tool_sub.latest()?.or(seen.tool),
            Wake::Input(i) => {
                let k = i - 5;
                while let Some(t) = track_subs[k].receive()? {
                    seen.track_flow[k].see(t.stamp.seq);
                    if t.status == TrackStatus::Lost.code() {
                        seen.lost[k] += 1;
                    }
                }
            }
            Wake::Missed(_) | Wake::Tick => {}
        }
        if seen.ended_at.is_some() {
            // Read only once the servo is done: the arm reports at 200 Hz.
            seen.gripper_width = arm_sub
                .latest()?
                .map(|s| s.gripper_width)
                .or(seen.gripper_width);
        }
        Ok(if seen.over() {
            Flow::Stop
        } else {
            Flow::Continue
        })
    })?;
    if exit != Exit::Finished {
        // Stopped from outside (Ctrl-C, run_for_s) before the servo finished.
        seen.outcome = Some(ServoOutcome::Timeout);
    }

    let elapsed_s = (bus::monotonic_ns() - start) as f64 * 1e-9;
    let summary = seen
        .with_gripper(seen.with_face(seen.summary(elapsed_s, &track_names, &rule), grasp_depth));
    let (pos_err, ang_err) = (
        summary.final_position_error_m.unwrap_or(f64::NAN),
        summary.final_angle_error_deg.unwrap_or(f64::NAN),
    );
    let outcome = seen.outcome.unwrap_or(ServoOutcome::Running);
    let text = serde_json::to_string_pretty(&summary)?;
    std::fs::write(&a.summary, &text)
        .with_context(|| format!("cannot write the summary to {}", a.summary.display()))?;
    tracing::info!(outcome = ?outcome, success = ?summary.success, failure = summary.failure.as_deref().unwrap_or(""), position_error_mm = format!("{:.1}", pos_err * 1e3), angle_error_deg = format!("{ang_err:.2}"), "summary written to {}", a.summary.display());
    Ok(())
}
