use anyhow::{Context, Result};
use bus::{Bus, EventLoop, Exit, Flow, Wake};
use messages::summary::{
    FramesSummary, PoseFlows, RunOutcome, RunSummary, ServoEstimate, TargetSummary, TrackFlow,
    finite, finite3,
};
use messages::{
    ArmVelocityCommand, EllipseTrack, GroundTruth, HeadState, Pose3d, PoseStatus, ServoOutcome,
    ServoStatus, TrackStatus, topics,
};
use nalgebra::Vector3;
use std::path::PathBuf;
use std::time::Duration;

#[derive(clap::Parser, Debug)]
#[command(about = "Evaluate a simulated run against ground truth and write its summary")]
pub struct Args {
    /// Write the summary (JSON) here.
    #[arg(long)]
    pub summary: PathBuf,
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

fn angle_deg(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    if a.norm() < 1e-9 || b.norm() < 1e-9 {
        return f64::NAN;
    }
    a.normalize()
        .dot(&b.normalize())
        .abs()
        .min(1.0)
        .acos()
        .to_degrees()
}

/// What the monitor saw of the run.
#[derive(Default)]
struct Seen {
    truth: Option<GroundTruth>,
    status: Option<ServoStatus>,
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
}

impl Seen {
    /// The run summary: the outcome judged on the simulator's ground truth, what the
    /// system believed beside it.
    fn summary(&self, elapsed_s: f64, track_names: &[&str; 4]) -> RunSummary {
        let v3 = |a: [f64; 3]| Vector3::new(a[0], a[1], a[2]);
        let goal = self
            .status
            .map(|s| v3(s.goal_offset))
            .unwrap_or_else(Vector3::zeros);
        let (pos_err, ang_err) = match &self.truth {
            Some(t) => (
                (v3(t.hand_position) - (v3(t.target_position) + goal)).norm(),
                angle_deg(&v3(t.hand_axis), &v3(t.target_axis)),
            ),
            None => (f64::NAN, f64::NAN),
        };
        let est = self.last_valid[0];
        RunSummary {
            outcome: match self.outcome.unwrap_or(ServoOutcome::Running) {
                ServoOutcome::Converged => RunOutcome::Converged,
                ServoOutcome::Reached => RunOutcome::ReachedOpenLoop,
                ServoOutcome::Timeout => RunOutcome::Timeout,
                _ => RunOutcome::Failed,
            },
            elapsed_s,
            final_position_error_m: finite(pos_err),
            final_angle_error_deg: finite(ang_err),
            goal_offset_m: goal.into(),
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
            processes: None,
        }
    }
}

pub fn run(a: &Args) -> Result<()> {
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
    let control = bus.control()?;
    let start = bus::monotonic_ns();

    let mut seen = Seen::default();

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
    lp = lp.input(head_sub.listener(), None);
    tracing::info!(summary = %a.summary.display(), "monitor ready");
    let exit = lp.tick(Duration::from_secs(1)).run(|w| -> Result<Flow> {
        let _span = tracing::trace_span!("monitor", wake = ?w).entered();
        match w {
            Wake::Input(0) => seen.truth = truth_sub.latest()?.or(seen.truth),
            Wake::Input(1) => {
                while let Some(s) = status_sub.receive()? {
                    seen.status = Some(s);
                    if s.theta_deg.is_finite() {
                        seen.last_law = Some(s);
                    }
                    if s.outcome != ServoOutcome::Running.code() {
                        seen.outcome = Some(
                            ServoOutcome::from_code(s.outcome).unwrap_or(ServoOutcome::Failed),
                        );
                        return Ok(Flow::Stop);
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
        Ok(Flow::Continue)
    })?;
    if exit != Exit::Finished {
        // Stopped from outside (Ctrl-C, run_for_s) before the servo finished.
        seen.outcome = Some(ServoOutcome::Timeout);
    }

    let elapsed_s = (bus::monotonic_ns() - start) as f64 * 1e-9;
    let summary = seen.summary(elapsed_s, &track_names);
    let (pos_err, ang_err) = (
        summary.final_position_error_m.unwrap_or(f64::NAN),
        summary.final_angle_error_deg.unwrap_or(f64::NAN),
    );
    let outcome = seen.outcome.unwrap_or(ServoOutcome::Running);
    let text = serde_json::to_string_pretty(&summary)?;
    std::fs::write(&a.summary, &text)
        .with_context(|| format!("cannot write the summary to {}", a.summary.display()))?;
    tracing::info!(outcome = ?outcome, position_error_mm = format!("{:.1}", pos_err * 1e3), angle_error_deg = format!("{ang_err:.2}"), "summary written to {}", a.summary.display());
    Ok(())
}
