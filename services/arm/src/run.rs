use anyhow::{Result, bail};
use arm::{ArmConfig, ArmSim, GripperCommand, MoveLimits, MoveStatus, Twist, UnreachableReason};
use bus::{Bus, EventLoop, Flow, Wake};
use messages::{ArmMotion, ArmState, SimToolPose, StageTimes, Stamp, Unreachability, topics};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use std::path::PathBuf;
use std::time::Duration;

#[derive(clap::Parser, Debug)]
#[command(about = "Simulated 6-DOF arm")]
pub struct Args {
    /// Arm config (TOML): DH joints, limits, tool, true and believed base, home pose.
    #[arg(long, default_value = "config/arm.toml")]
    pub config: PathBuf,
    /// A head calibration file (`grasp calibrate`) whose T_wm is the believed base, in
    /// place of the config's `[believed_base]` or `believed_base_calibration`.
    #[arg(long)]
    pub base_calibration: Option<PathBuf>,
    /// Integration and state-publishing rate.
    #[arg(long, default_value_t = 200.0)]
    pub rate_hz: f64,
    #[arg(long, default_value = "info")]
    pub log: String,
    #[command(flatten)]
    pub bus: bus::cli::BusArgs,
}

pub fn build(cfg: &ArmConfig, a: &Args) -> Result<ArmSim> {
    if !(a.rate_hz.is_finite() && a.rate_hz >= 10.0 && a.rate_hz <= 5000.0) {
        bail!("--rate-hz = {}: must be in [10, 5000]", a.rate_hz);
    }
    let (model_true, model_believed, home) = cfg.build()?;
    Ok(ArmSim::new(model_true, model_believed, home, 0.0)?)
}

fn quat(q: &UnitQuaternion<f64>) -> [f64; 4] {
    [q.i, q.j, q.k, q.w]
}

fn iso_from(position: [f64; 3], q: [f64; 4]) -> Option<Isometry3<f64>> {
    let quat = Quaternion::new(q[3], q[0], q[1], q[2]);
    if !position.iter().chain(q.iter()).all(|v| v.is_finite()) || quat.norm() < 1e-9 {
        return None;
    }
    Some(Isometry3::from_parts(
        Translation3::new(position[0], position[1], position[2]),
        UnitQuaternion::from_quaternion(quat),
    ))
}

/// A velocity command applied on the arm's own clock: the horizon then counts the
/// motion actually integrated, even if the process fell behind. A free axis (finite,
/// not zero) leaves the roll about it to the arm.
fn command_velocity(
    sim: &mut ArmSim,
    c: &messages::ArmVelocityCommand,
) -> Result<(), arm::ArmError> {
    let twist = Twist::new(Vector3::from(c.linear), Vector3::from(c.angular));
    let now = sim.time();
    let horizon = c.valid_for_ns as f64 * 1e-9;
    let free = Vector3::from(c.free_axis);
    if free.norm() > 1e-9 && free.iter().all(|v| v.is_finite()) {
        sim.command_velocity_free_axis(twist, nalgebra::Unit::new_normalize(free), now, horizon)
    } else {
        sim.command_velocity(twist, now, horizon)
    }
}

/// A pose target's speed limits; the defaults where it gives none.
fn limits_of(p: &messages::ArmPoseTarget) -> MoveLimits {
    let or = |v: f64, d: f64| if v > 0.0 { v } else { d };
    MoveLimits {
        max_linear_speed: or(p.max_linear_speed, 0.25),
        max_angular_speed: or(p.max_angular_speed, 1.0),
        gain: or(p.gain, MoveLimits::default().gain),
        ..MoveLimits::default()
    }
}

/// The arm as it reports itself (through its believed base) at `now_ns`.
/// The pose targets the arm has taken and answered.
#[derive(Debug, Clone, Copy)]
struct Targets {
    /// `seq` of the last pose target accepted (`u64::MAX`: none).
    moved_to: u64,
    /// `seq` of the last check answered (`u64::MAX`: none) and its answer.
    checked: u64,
    check: Unreachability,
}

fn unreachability(s: Option<MoveStatus>) -> Unreachability {
    match s {
        Some(MoveStatus::Unreachable(UnreachableReason::OutOfReach)) => Unreachability::OutOfReach,
        Some(MoveStatus::Unreachable(_)) => Unreachability::Stalled,
        _ => Unreachability::None,
    }
}

fn state_of(sim: &ArmSim, moving: bool, seq: u64, now_ns: u64, targets: Targets) -> ArmState {
    let reported = sim.reported_tcp_pose();
    let unreachable = unreachability(sim.move_status());
    let motion = match sim.move_status() {
        Some(MoveStatus::InProgress) if moving => ArmMotion::MovingToTarget,
        Some(MoveStatus::Reached) => ArmMotion::Reached,
        Some(MoveStatus::Unreachable(_)) => ArmMotion::Unreachable,
        _ if sim.last_step().is_some_and(|s| s.qd.norm() > 1e-9) => ArmMotion::Velocity,
        _ => ArmMotion::Idle,
    };
    let q = sim.q();
    let qd = sim.last_step().map(|s| s.qd).unwrap_or_default();
    let mut st = ArmState {
        seq,
        time_ns: now_ns,
        tcp_position: reported.translation.vector.into(),
        tcp_orientation: quat(&reported.rotation),
        gripper_width: sim.gripper().width,
        motion: motion.code(),
        unreachable: unreachable.code(),
        pose_target_seq: targets.moved_to,
        checked_seq: targets.checked,
        check: targets.check.code(),
        ..ArmState::default()
    };
    st.joints.copy_from_slice(q.as_slice());
    st.joint_velocities.copy_from_slice(qd.as_slice());
    st
}

pub fn run(a: &Args, mut sim: ArmSim) -> Result<()> {
    let bus = Bus::open(&a.bus.options(), "arm")?;
    let vel = bus.subscriber::<messages::ArmVelocityCommand>(topics::ARM_VELOCITY)?;
    let pose = bus.subscriber::<messages::ArmPoseTarget>(topics::ARM_POSE_TARGET)?;
    let grip = bus.subscriber::<messages::GripperCommand>(topics::ARM_GRIPPER)?;
    let state_pub = bus.publisher::<ArmState>(topics::ARM_STATE)?;
    let truth_pub = bus.publisher::<SimToolPose>(topics::SIM_TOOL_POSE)?;
    let control = bus.control()?;
    let dt = 1.0 / a.rate_hz;
    // The simulation runs on its own clock (seconds since start), advanced in fixed
    // steps of dt that are kept in step with CLOCK_MONOTONIC.
    let t0_ns = bus::monotonic_ns();
    let sim_now = |ns: u64| ns.saturating_sub(t0_ns) as f64 * 1e-9;
    // Wall-clock time the simulation skipped after stalls (never replayed).
    let mut skipped_s = 0.0f64;
    let mut seq = 0u64;
    let mut last_cmd_stamp = Stamp::default();
    let mut last_cmd_stages = StageTimes::default();
    let mut moving = false;
    let mut targets = Targets {
        moved_to: u64::MAX,
        checked: u64::MAX,
        check: Unreachability::None,
    };
    tracing::info!(rate_hz = a.rate_hz, tcp = ?sim.reported_tcp_pose().translation.vector, "arm ready");
    let exit = EventLoop::new()
        .control(&control)
        .input(vel.listener(), None)
        .input(pose.listener(), None)
        .input(grip.listener(), None)
        .tick(Duration::from_secs_f64(dt))
        .run(|w| -> Result<Flow> {
            let _span = tracing::trace_span!("arm", wake = ?w).entered();
            match w {
                Wake::Input(0) => {
                    if let Some(c) = vel.latest()? {
                        match command_velocity(&mut sim, &c) {
                            Ok(()) => {
                                moving = false;
                                last_cmd_stamp = c.stamp;
                                last_cmd_stages = c.stages;
                                last_cmd_stages.set(messages::Stage::Arm, bus::monotonic_ns());
                            }
                            Err(e) => {
                                tracing::warn!(error = %e, seq = c.seq, "velocity command refused")
                            }
                        }
                    }
                }
                Wake::Input(1) => {
                    if let Some(p) = pose.latest()? {
                        let then = nalgebra::Vector3::from(p.approach);
                        let free = nalgebra::Unit::try_new(nalgebra::Vector3::from(p.free_axis), 1e-9);
                        let pose = iso_from(p.position, p.orientation);
                        if p.check_only != 0 {
                            // A check that cannot be run is answered too (as a move
                            // the arm cannot make), so the servo never waits on it.
                            targets.checked = p.seq;
                            targets.check = match pose
                                .map(|t| sim.check_pose(t, then, free, limits_of(&p)))
                            {
                                Some(Ok(verdict)) => unreachability(Some(verdict)),
                                Some(Err(e)) => {
                                    tracing::warn!(error = %e, seq = p.seq, "pose check refused");
                                    Unreachability::Stalled
                                }
                                None => {
                                    tracing::warn!(
                                        seq = p.seq,
                                        "pose check with a non-finite or zero quaternion refused"
                                    );
                                    Unreachability::Stalled
                                }
                            };
                            tracing::info!(target = ?p.position, approach = ?p.approach, verdict = ?targets.check, "pose target checked");
                            return Ok(Flow::Continue);
                        }
                        match pose.map(|t| sim.command_pose(t, then, free, limits_of(&p))) {
                            Some(Ok(())) => {
                                moving = true;
                                targets.moved_to = p.seq;
                                tracing::info!(target = ?p.position, "moving to pose target");
                            }
                            Some(Err(e)) => tracing::warn!(error = %e, "pose target refused"),
                            None => tracing::warn!(
                                seq = p.seq,
                                "pose target with a non-finite or zero quaternion refused"
                            ),
                        }
                    }
                }
                Wake::Input(_) => {
                    if let Some(g) = grip.latest()? {
                        sim.command_gripper(if g.close != 0 {
                            GripperCommand::Close
                        } else {
                            GripperCommand::Open
                        });
                    }
                }
                Wake::Missed(_) => {}
                Wake::Tick => {
                    // Fixed-step integration kept in step with the wall clock: a late
                    // tick (loaded machine) is made up with extra steps, so command
                    // horizons and speeds hold in real time. A long stall (> 10 steps)
                    // is not replayed: the arm just resumes.
                    let target_t = sim_now(bus::monotonic_ns()) - skipped_s;
                    let mut steps = 0;
                    while sim.time() + 0.5 * dt < target_t && steps < 10 {
                        sim.step(dt)?;
                        steps += 1;
                    }
                    if sim.time() + 0.5 * dt < target_t {
                        skipped_s += target_t - sim.time();
                        tracing::warn!(
                            skipped_ms = format!("{:.0}", (target_t - sim.time()) * 1e3),
                            "arm integration fell more than 10 steps behind; resuming"
                        );
                    }
                    let now_ns = bus::monotonic_ns();
                    let mut st = state_of(&sim, moving, seq, now_ns, targets);
                    st.last_command_stamp = last_cmd_stamp;
                    st.last_command_stages = last_cmd_stages;
                    state_pub.send(st)?;
                    let truth = sim.true_tcp_pose();
                    truth_pub.send(SimToolPose {
                        seq,
                        time_ns: now_ns,
                        position: truth.translation.vector.into(),
                        orientation: quat(&truth.rotation),
                    })?;
                    seq += 1;
                }
            }
            Ok(Flow::Continue)
        })?;
    tracing::info!(?exit, steps = seq, "arm stopped");
    Ok(())
}
