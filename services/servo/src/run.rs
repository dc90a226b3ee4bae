use crate::config::Config;
use anyhow::Result;
use bus::{Bus, EventLoop, Flow, Wake};
use messages::{
    ArmPoseTarget, ArmState, ArmVelocityCommand, GripperCommand, Pose3d, ServoOutcome, ServoStatus,
    Stage, StageTimes, Stamp, topics,
};
use nalgebra::{Isometry3, Vector3};
use servo::{Outcome, Phase, Servo, ServoCommand, ServoInput};
use stages::servo_hold::{HoldEvent, Holds};
use stages::servo_io::{arm_pose, phase_code, tracked};
use std::path::PathBuf;
use std::time::Duration;

#[derive(clap::Parser, Debug)]
#[command(about = "Two-phase reach and PBVS grasp preparation")]
pub struct Args {
    #[arg(long, default_value = "config/servo.toml")]
    pub config: PathBuf,
    /// Open loop only (for comparison): move the hand to the goal through the arm's
    /// kinematics and believed base, never look at the hand, stop when the arm arrives.
    #[arg(long)]
    pub open_loop_only: bool,
    /// Watchdog step rate when no pose arrives.
    #[arg(long, default_value_t = 20.0)]
    pub watchdog_hz: f64,
    #[arg(long, default_value = "info")]
    pub log: String,
    #[command(flatten)]
    pub bus: bus::cli::BusArgs,
}

pub fn run(a: &Args, cfg: Config) -> Result<()> {
    let bus = Bus::open(&a.bus.options(), "servo")?;
    let obj_sub = bus.subscriber::<Pose3d>(topics::POSE_OBJECT)?;
    let hand_sub = bus.subscriber::<Pose3d>(topics::POSE_HAND)?;
    let arm_sub = bus.subscriber::<ArmState>(topics::ARM_STATE)?;
    let vel_pub = bus.publisher::<ArmVelocityCommand>(topics::ARM_VELOCITY)?;
    let pose_pub = bus.publisher::<ArmPoseTarget>(topics::ARM_POSE_TARGET)?;
    let grip_pub = bus.publisher::<GripperCommand>(topics::ARM_GRIPPER)?;
    let status_pub = bus.publisher::<ServoStatus>(topics::SERVO_STATUS)?;
    let control = bus.control()?;
    let mut servo_cfg = cfg.servo;
    if a.open_loop_only {
        servo_cfg.safe_offset.distance = 0.0;
    }
    let mut servo = Servo::new(servo_cfg)?;
    let (mut target, mut hand, mut arm): (Option<Pose3d>, Option<Pose3d>, Option<ArmState>) =
        (None, None, None);
    let mut seq = 0u64;
    let mut sync = stages::servo_sync::PoseSync::new();
    let mut last_pose_target: Option<Isometry3<f64>> = None;
    let mut initial: Option<(f64, [f64; 3])> = None;
    let mut announced = None;
    // Open loop: the arm has reported moving toward the target sent last, so a later
    // "reached" is about that target and not the previous state.
    let mut seen_moving = false;
    tracing::info!(lambda = cfg.servo.gains.lambda, goal_offset = ?cfg.goal_offset.as_slice(), "servo ready");
    let watchdog = Duration::from_secs_f64(1.0 / a.watchdog_hz.clamp(1.0, 1000.0));
    let watchdog_ns = watchdog.as_nanos() as u64;
    let mut last_step_ns = 0u64;
    // A gripper command is sent once by the servo machine: one lost to a transient bus
    // failure is sent again on every step until it goes out.
    let mut gripper_pending = false;
    // A hold as long as the pose deadline is a stall, not a frame or two of a target
    // lost from view: only that is a warning.
    let mut holds = Holds::new(cfg.servo.pose_deadline_ns);
    let exit = EventLoop::new()
        .control(&control)
        .input(obj_sub.listener(), None)
        .input(hand_sub.listener(), None)
        .input(arm_sub.listener(), None)
        .tick(watchdog)
        .run(|w| -> Result<Flow> {
            // When this step's poses were in hand (none for a watchdog step).
            let mut received_ns = None;
            match w {
                // One step per frame, on both of its poses (see `servo_sync`). Either
                // pose's wake-up reads both topics: the reconstructor sends a frame's
                // two poses before announcing them, so one wake-up finds both.
                Wake::Input(0 | 1) => {
                    let mut read = [(0, obj_sub.latest()?), (1, hand_sub.latest()?)];
                    received_ns = Some(bus::monotonic_ns());
                    // Oldest frame first: an object pose of frame N+1 read together
                    // with the hand's of N must not count N's hand as late.
                    read.sort_by_key(|(_, p)| p.map(|p| p.stamp.seq));
                    let mut step = false;
                    for (k, p) in read {
                        let Some(p) = p else { continue };
                        let seq = p.stamp.seq;
                        *(if k == 0 { &mut target } else { &mut hand }) = Some(p);
                        // Open loop never looks at the hand, so it does not wait for it.
                        step |= if a.open_loop_only { k == 0 } else { sync.arrived(k, seq) };
                    }
                    if !step {
                        return Ok(Flow::Continue);
                    }
                }
                Wake::Input(_) => {
                    arm = arm_sub.latest()?.or(arm);
                    if arm.is_some_and(|s| s.motion == messages::ArmMotion::MovingToTarget.code()) {
                        seen_moving = true;
                    }
                    // Arm state alone does not warrant a step: it comes at 200 Hz.
                    return Ok(Flow::Continue);
                }
                // A watchdog, not a second clock: it steps only when poses have stopped
                // driving the steps (stale poses then give a zero command).
                Wake::Missed(_) | Wake::Tick => {
                    if bus::monotonic_ns().saturating_sub(last_step_ns) < watchdog_ns {
                        return Ok(Flow::Continue);
                    }
                }
            }
            let now = bus::monotonic_ns();
            last_step_ns = now;
            let _span = tracing::trace_span!("servo_step").entered();
            let input = ServoInput {
                now_ns: now,
                target: target.as_ref().and_then(|p| tracked(p, &cfg.goal_offset)),
                // Open loop: the hand is never "seen", so the servo stays in reach
                // preparation (configured with no safe distance: straight to the goal).
                hand: if a.open_loop_only { None } else { hand.as_ref().and_then(|p| tracked(p, &Vector3::zeros())) },
                arm_ee: arm.as_ref().map(arm_pose),
            };
            let out = servo.step(&input);
            match holds.observe(&out.command, now) {
                Some(HoldEvent::Began { reason, after_motion: true }) => {
                    tracing::info!(?reason, "holding the arm: zero velocity until the poses are fresh");
                }
                Some(HoldEvent::Prolonged { reason, held_ns }) => {
                    tracing::warn!(?reason, held_ms = held_ns / 1_000_000, "arm held: no fresh poses (a stage stalled or the target is out of view)");
                }
                Some(HoldEvent::Began { reason, after_motion: false }) => {
                    tracing::debug!(?reason, "waiting for poses before moving");
                }
                Some(HoldEvent::Ended { reason, after_motion: true, driven, held_ns, steps }) => {
                    let held_ms = held_ns / 1_000_000;
                    if driven {
                        tracing::info!(?reason, held_ms, steps, "poses fresh again: driving the arm");
                    } else {
                        tracing::info!(?reason, held_ms, steps, command = ?out.command, "hold ended");
                    }
                }
                _ => {}
            }
            if announced != Some(out.phase) {
                tracing::info!(phase = ?out.phase, "servo phase");
                announced = Some(out.phase);
            }
            let (stamp, stages) = match &hand {
                Some(h) if out.phase == Phase::GraspPreparation => (h.stamp, h.stages),
                _ => target.as_ref().map(|t| (t.stamp, t.stages)).unwrap_or((Stamp::default(), StageTimes::default())),
            };
            // Every command carries the servo's publish time, so capture → command is
            // measured whatever the phase (the profile counts each frame once).
            let stamped = || {
                let mut st = stages;
                if let Some(t) = received_ns {
                    st.set_received(Stage::Servo, t);
                }
                st.set(Stage::Servo, bus::monotonic_ns());
                st
            };
            let mut outcome = ServoOutcome::Running;
            if a.open_loop_only
                && last_pose_target.is_some()
                && seen_moving
                && arm.is_some_and(|s| s.motion == messages::ArmMotion::Reached.code() || s.motion == messages::ArmMotion::Unreachable.code())
            {
                outcome = ServoOutcome::Reached;
            }
            match out.command {
                ServoCommand::PoseTarget(p) => {
                    // The servo plans where the hand's centre goes; the arm moves its
                    // tool centre point, which sits `hand_in_tool` away from it.
                    let p = p * nalgebra::Translation3::from(-cfg.hand_in_tool);
                    if last_pose_target != Some(p) {
                        let q = p.rotation;
                        pose_pub.send(ArmPoseTarget {
                            stamp,
                            seq,
                            position: p.translation.vector.into(),
                            orientation: [q.i, q.j, q.k, q.w],
                            max_linear_speed: 0.25,
                            max_angular_speed: 1.0,
                        })?;
                        tracing::info!(target = ?p.translation.vector.as_slice(), "open-loop reach to the safe offset");
                        seen_moving = false;
                        last_pose_target = Some(p);
                    }
                }
                ServoCommand::Velocity(t) => {
                    vel_pub.send(ArmVelocityCommand {
                        stamp,
                        stages: stamped(),
                        seq,
                        linear: t.linear.into(),
                        angular: t.angular.into(),
                        valid_for_ns: cfg.command_valid_ns,
                        // Roll about the hand's own axis does not matter to eq. 1-2.
                        free_axis: out.law.map(|l| l.hand_axis.into_inner().into()).unwrap_or([0.0; 3]),
                    })?;
                    last_pose_target = None;
                }
                ServoCommand::Zero { reason } => {
                    tracing::debug!(?reason, "zero velocity");
                    // The zero command also ends an open-loop move in progress: send the
                    // reach target again once the poses are fresh.
                    last_pose_target = None;
                    vel_pub.send(ArmVelocityCommand { stamp, stages: stamped(), seq, valid_for_ns: cfg.command_valid_ns, ..Default::default() })?;
                }
                ServoCommand::CloseGripper => {
                    gripper_pending = true;
                    tracing::info!("converged: closing the gripper");
                    vel_pub.send(ArmVelocityCommand { stamp, stages: stamped(), seq, valid_for_ns: cfg.command_valid_ns, ..Default::default() })?;
                }
                ServoCommand::Done(o) => {
                    outcome = match o {
                        Outcome::Converged => ServoOutcome::Converged,
                        Outcome::Timeout { .. } => ServoOutcome::Timeout,
                    };
                    vel_pub.send(ArmVelocityCommand { stamp, stages: stamped(), seq, valid_for_ns: cfg.command_valid_ns, ..Default::default() })?;
                }
            }
            if gripper_pending {
                match grip_pub.send(GripperCommand { seq, time_ns: now, close: 1, _pad: 0 }) {
                    Ok(_) => gripper_pending = false,
                    Err(e) => tracing::warn!(error = %e, "gripper command not sent; again at the next step"),
                }
            }
            if let Some(l) = &out.law
                && initial.is_none()
            {
                initial = Some((l.theta.to_degrees(), l.u.into()));
            }
            let (theta, u, err) = out
                .law
                .map(|l| (l.theta.to_degrees(), l.u.into(), l.position_error.norm()))
                .unwrap_or((f64::NAN, [f64::NAN; 3], f64::NAN));
            status_pub.send(ServoStatus {
                seq,
                time_ns: now,
                stamp,
                phase: phase_code(out.phase).code(),
                outcome: outcome.code(),
                position_error_m: err,
                theta_deg: theta,
                u,
                initial_theta_deg: initial.map_or(f64::NAN, |i| i.0),
                initial_u: initial.map_or([f64::NAN; 3], |i| i.1),
                goal_offset: cfg.goal_offset.into(),
                dwell: out.dwell,
                holds: u32::try_from(holds.faults()).unwrap_or(u32::MAX),
            })?;
            seq += 1;
            Ok(Flow::Continue)
        })?;
    tracing::info!(
        ?exit,
        steps = seq,
        unpaired_steps = sync.unpaired_steps(),
        holds = holds.faults(),
        held_ms = holds.held_ns() / 1_000_000,
        "servo stopped"
    );
    Ok(())
}
