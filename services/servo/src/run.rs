use crate::config::Config;
use anyhow::Result;
use bus::{Bus, EventLoop, Flow, Wake};
use messages::{
    ArmPoseTarget, ArmState, ArmVelocityCommand, GraspSpec, GripperCommand, Pose3d, ServoStatus,
    Stage, topics,
};
use stages::servo_hold::HoldEvent;
use stages::servo_step::{Options, ServoStage, Step};
use std::path::PathBuf;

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
    #[arg(long, default_value_t = stages::servo_step::DEFAULT_WATCHDOG_HZ)]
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
    let spec_sub = bus.subscriber::<GraspSpec>(topics::GRASP_SPEC)?;
    let acting_pub = bus.publisher::<GraspSpec>(topics::SERVO_SPEC)?;
    let mut acting_sent: Option<(u64, std::time::Instant)> = None;
    let vel_pub = bus.publisher::<ArmVelocityCommand>(topics::ARM_VELOCITY)?;
    let pose_pub = bus.publisher::<ArmPoseTarget>(topics::ARM_POSE_TARGET)?;
    let grip_pub = bus.publisher::<GripperCommand>(topics::ARM_GRIPPER)?;
    let status_pub = bus.publisher::<ServoStatus>(topics::SERVO_STATUS)?;
    let control = bus.control()?;
    tracing::info!(
        lambda = cfg.servo.gains.lambda,
        top_standoff_m = cfg.grasp.top_standoff,
        side_standoff_m = cfg.grasp.side_standoff,
        target = ?cfg.target,
        "servo ready"
    );
    let mut stage = ServoStage::new(
        cfg,
        Options {
            open_loop_only: a.open_loop_only,
            watchdog_hz: a.watchdog_hz,
        },
    )?;
    let exit = EventLoop::new()
        .control(&control)
        .input(obj_sub.listener(), None)
        .input(hand_sub.listener(), None)
        .input(arm_sub.listener(), None)
        .input(spec_sub.listener(), None)
        .tick(stage.watchdog_period())
        .run(|w| -> Result<Flow> {
            // When this step's poses were in hand (none for a watchdog step).
            let mut received_ns = None;
            match w {
                // One step per frame, on both of its poses (see `servo_sync`). Either
                // pose's wake-up reads both topics: the reconstructor sends a frame's
                // two poses before announcing them, so one wake-up finds both.
                Wake::Input(0 | 1) => {
                    let (o, h) = (obj_sub.latest()?, hand_sub.latest()?);
                    received_ns = Some(bus::monotonic_ns());
                    if !stage.on_poses(o, h) {
                        return Ok(Flow::Continue);
                    }
                }
                Wake::Input(2) => {
                    stage.on_arm(arm_sub.latest()?);
                    return Ok(Flow::Continue);
                }
                Wake::Input(_) => {
                    if let Some(s) = spec_sub.latest()? {
                        match stage.on_spec(&s) {
                            Ok(true) if s.cancel != 0 => tracing::info!(
                                seq = s.seq,
                                "grasp cancelled: holding the arm until another spec"
                            ),
                            Ok(true) => tracing::info!(
                                seq = s.seq,
                                midpoint = ?s.midpoint,
                                normal = ?s.normal,
                                closing = ?s.closing,
                                "grasp spec taken: to the standoff along its normal"
                            ),
                            Ok(false) => {}
                            Err(e) => tracing::warn!("grasp spec refused: {e}"),
                        }
                    }
                    return Ok(Flow::Continue);
                }
                Wake::Missed(_) | Wake::Tick => {
                    if !stage.watchdog_due(bus::monotonic_ns()) {
                        return Ok(Flow::Continue);
                    }
                }
            }
            let _span = tracing::trace_span!("servo_step").entered();
            let step = stage.step(bus::monotonic_ns(), received_ns);
            log_step(&step);
            if let Some(t) = step.pose_target {
                pose_pub.send(t)?;
                stage.pose_target_sent();
                if t.check_only != 0 {
                    tracing::info!(target = ?t.position, approach = ?t.approach, "asking the arm whether it can make the grasp");
                } else {
                    tracing::info!(target = ?t.position, "open-loop reach to the safe offset");
                }
            }
            if let Some(mut c) = step.velocity {
                // Every command carries the servo's publish time, so capture → command
                // is measured whatever the phase (the profile counts each frame once).
                c.stages.set(Stage::Servo, bus::monotonic_ns());
                vel_pub.send(c)?;
            }
            if let Some(g) = step.gripper {
                match grip_pub.send(g) {
                    Ok(_) => stage.gripper_sent(),
                    Err(e) => tracing::warn!(error = %e, "gripper command not sent; again at the next step"),
                }
            }
            status_pub.send(step.status)?;
            if let Some(s) = stage.spec()
                && acting_sent.is_none_or(|(seq, t)| {
                    seq != s.seq || t.elapsed() >= std::time::Duration::from_secs(1)
                })
            {
                acting_pub.send(*s)?;
                acting_sent = Some((s.seq, std::time::Instant::now()));
            }
            Ok(Flow::Continue)
        })?;
    let holds = stage.holds();
    tracing::info!(
        ?exit,
        steps = stage.steps(),
        unpaired_steps = stage.unpaired_steps(),
        holds = holds.faults(),
        held_ms = holds.held_ns() / 1_000_000,
        "servo stopped"
    );
    Ok(())
}

/// The step's story for the log: holds, phase changes, the gripper.
fn log_step(step: &Step) {
    match step.hold {
        Some(HoldEvent::Began {
            reason,
            after_motion: true,
        }) => {
            tracing::info!(
                ?reason,
                "holding the arm: zero velocity until the poses are fresh"
            );
        }
        Some(HoldEvent::Prolonged { reason, held_ns }) => {
            tracing::warn!(
                ?reason,
                held_ms = held_ns / 1_000_000,
                "arm held: no fresh poses (a stage stalled or the target is out of view)"
            );
        }
        Some(HoldEvent::Began {
            reason,
            after_motion: false,
        }) => {
            tracing::debug!(?reason, "waiting for poses before moving");
        }
        Some(HoldEvent::Ended {
            reason,
            after_motion: true,
            driven,
            held_ns,
            steps,
        }) => {
            let held_ms = held_ns / 1_000_000;
            if driven {
                tracing::info!(
                    ?reason,
                    held_ms,
                    steps,
                    "poses fresh again: driving the arm"
                );
            } else {
                tracing::info!(?reason, held_ms, steps, command = ?step.out.command, "hold ended");
            }
        }
        _ => {}
    }
    if let Some(phase) = step.phase_changed {
        tracing::info!(?phase, "servo phase");
    }
    if let servo::ServoCommand::Zero { reason } = step.out.command {
        tracing::debug!(?reason, "zero velocity");
    }
    if step.closing {
        tracing::info!("converged: closing the gripper");
    }
}
