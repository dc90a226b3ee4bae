//! The simulated arm as a pure state machine stepped by the caller.

use nalgebra::{Isometry3, Vector3, Vector6};

use crate::ArmError;
use crate::dls::{DlsParams, StepOutcome, resolve_step_with_free_axis};
use crate::model::{ArmModel, JointVector};

/// A world-frame twist: linear velocity of the TCP point (m/s) and angular velocity (rad/s).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Twist {
    pub v: Vector3<f64>,
    pub w: Vector3<f64>,
}

impl Twist {
    pub fn new(v: Vector3<f64>, w: Vector3<f64>) -> Self {
        Self { v, w }
    }

    pub fn to_vector6(&self) -> Vector6<f64> {
        Vector6::new(self.v.x, self.v.y, self.v.z, self.w.x, self.w.y, self.w.z)
    }
}

/// Bounds and tolerances of an open-loop pose move.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MoveLimits {
    /// m/s.
    pub max_linear_speed: f64,
    /// rad/s.
    pub max_angular_speed: f64,
    /// Proportional gain on the pose error before the speed clip, 1/s.
    pub gain: f64,
    /// m.
    pub position_tolerance: f64,
    /// rad.
    pub angle_tolerance: f64,
    /// Give up (Unreachable) when the error has not shrunk by 0.1% for this long, s.
    pub stall_time: f64,
}

impl Default for MoveLimits {
    fn default() -> Self {
        Self {
            max_linear_speed: 0.25,
            max_angular_speed: 1.0,
            gain: 3.0,
            // An industrial arm's move ends within a fraction of a millimetre and a
            // tenth of a degree of its target; a looser end would pass for the
            // perception's error in an open-loop reach.
            position_tolerance: 0.001,
            angle_tolerance: 0.2_f64.to_radians(),
            stall_time: 0.5,
        }
    }
}

impl MoveLimits {
    fn validate(&self) -> Result<(), ArmError> {
        let all = [
            self.max_linear_speed,
            self.max_angular_speed,
            self.gain,
            self.position_tolerance,
            self.angle_tolerance,
            self.stall_time,
        ];
        if all.iter().all(|v| v.is_finite() && *v > 0.0) {
            Ok(())
        } else {
            Err(ArmError::BadMoveLimits)
        }
    }
}

/// Why a pose move was abandoned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UnreachableReason {
    /// The target is farther from the shoulder than any arm pose reaches.
    OutOfReach,
    /// The error stopped shrinking (workspace boundary, joint limits, singularity).
    Stalled,
}

/// Progress of the current pose move.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MoveStatus {
    InProgress,
    Reached,
    Unreachable(UnreachableReason),
}

/// Gripper request.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GripperCommand {
    Open,
    Close,
    /// Opening in m, clamped to [0, max width].
    Width(f64),
}

/// Gripper state: the opening moves toward the target at a bounded speed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gripper {
    pub width: f64,
    pub target: f64,
    pub max_width: f64,
    /// m/s.
    pub speed: f64,
}

impl Default for Gripper {
    fn default() -> Self {
        Self {
            width: 0.08,
            target: 0.08,
            max_width: 0.08,
            speed: 0.1,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Mode {
    Idle,
    Velocity {
        twist: Twist,
        free_axis: Option<nalgebra::Unit<Vector3<f64>>>,
        valid_until: f64,
    },
    Move {
        /// Believed `world_from_tool` target.
        target: Isometry3<f64>,
        /// Rotation about this world axis is left free (and not part of the error).
        free_axis: Option<nalgebra::Unit<Vector3<f64>>>,
        limits: MoveLimits,
        status: MoveStatus,
        best_error: f64,
        best_time: f64,
    },
}

/// Lever arm that makes rotation errors comparable with translation errors in the stall test.
const STALL_RADIUS_M: f64 = 0.1;

/// The pre-move check's horizon and step (s).
const DRY_RUN_S: f64 = 20.0;
const DRY_RUN_STEP_S: f64 = 0.02;

/// The simulated arm. Joint positions `q` are physical; the TRUE model turns them into the
/// hand's real pose (what the renderer draws), the BELIEVED model is the controller's view:
/// it interprets every Cartesian command and produces every reported pose.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmSim {
    pub model_true: ArmModel,
    pub model_believed: ArmModel,
    q: JointVector,
    time: f64,
    mode: Mode,
    gripper: Gripper,
    pub dls: DlsParams,
    last: Option<StepOutcome>,
}

impl ArmSim {
    /// Starts at joint positions `q` (must be within limits) at sim time `time` (s).
    pub fn new(
        model_true: ArmModel,
        model_believed: ArmModel,
        q: JointVector,
        time: f64,
    ) -> Result<Self, ArmError> {
        if model_true.joints() != model_believed.joints() {
            // Joint encoders and limits are the arm's own; only the placement is uncertain.
            return Err(ArmError::ModelMismatch);
        }
        if !model_true.within_limits(&q) {
            return Err(ArmError::HomeOutsideLimits);
        }
        if !time.is_finite() {
            return Err(ArmError::BadTime);
        }
        Ok(Self {
            model_true,
            model_believed,
            q,
            time,
            mode: Mode::Idle,
            gripper: Gripper::default(),
            dls: DlsParams::default(),
            last: None,
        })
    }

    pub fn with_gripper(mut self, gripper: Gripper) -> Self {
        self.gripper = gripper;
        self
    }

    /// Sim time in s: the start time plus every `dt` stepped.
    pub fn time(&self) -> f64 {
        self.time
    }

    /// Joint positions (encoders are exact).
    pub fn q(&self) -> &JointVector {
        &self.q
    }

    /// TCP pose as the controller believes it (believed base).
    pub fn reported_tcp_pose(&self) -> Isometry3<f64> {
        self.model_believed.fk(&self.q)
    }

    /// TCP pose in the simulated world: ground truth for the renderer and for evaluation.
    pub fn true_tcp_pose(&self) -> Isometry3<f64> {
        self.model_true.fk(&self.q)
    }

    pub fn gripper(&self) -> &Gripper {
        &self.gripper
    }

    /// Outcome of the last `step` (`None` before the first or while idle).
    pub fn last_step(&self) -> Option<&StepOutcome> {
        self.last.as_ref()
    }

    /// Status of the current or most recent pose move; `None` in velocity mode or idle.
    pub fn move_status(&self) -> Option<MoveStatus> {
        match self.mode {
            Mode::Move { status, .. } => Some(status),
            _ => None,
        }
    }

    /// Cartesian velocity in the (believed) world frame, issued at `issued_at` (sim time) and
    /// valid for `horizon` s; after that the arm commands zero until a fresh command arrives.
    /// Cancels a pose move.
    pub fn command_velocity(
        &mut self,
        twist: Twist,
        issued_at: f64,
        horizon: f64,
    ) -> Result<(), ArmError> {
        let finite = twist.to_vector6().iter().all(|v| v.is_finite());
        if !finite || !issued_at.is_finite() || !horizon.is_finite() || horizon < 0.0 {
            return Err(ArmError::BadCommand);
        }
        self.mode = Mode::Velocity {
            twist,
            free_axis: None,
            valid_until: issued_at + horizon,
        };
        Ok(())
    }

    /// As [`ArmSim::command_velocity`], with rotation about `free_axis` (world frame)
    /// left open: for tasks that align a line, where roll about it does not matter.
    pub fn command_velocity_free_axis(
        &mut self,
        twist: Twist,
        free_axis: nalgebra::Unit<Vector3<f64>>,
        issued_at: f64,
        horizon: f64,
    ) -> Result<(), ArmError> {
        self.command_velocity(twist, issued_at, horizon)?;
        if let Mode::Velocity { free_axis: f, .. } = &mut self.mode {
            *f = Some(free_axis);
        }
        Ok(())
    }

    /// Open-loop move of the TCP to `target` (`world_from_tool` in the believed world).
    /// `then`: where the tool must be able to go on from there, in the world (the
    /// final approach of a grasp; zero for none). Both legs are checked before the arm
    /// moves, and the move is refused as unreachable when either would not arrive.
    /// `free_axis`: a world axis the tool's rotation about is left free, as a line
    /// alignment leaves it (the closed-loop servo's commands do).
    pub fn command_pose(
        &mut self,
        target: Isometry3<f64>,
        then: Vector3<f64>,
        free_axis: Option<nalgebra::Unit<Vector3<f64>>>,
        limits: MoveLimits,
    ) -> Result<(), ArmError> {
        limits.validate()?;
        let finite = target.translation.vector.iter().all(|v| v.is_finite())
            && then.iter().all(|v| v.is_finite())
            && target.rotation.coords.iter().all(|v| v.is_finite());
        if !finite {
            return Err(ArmError::BadCommand);
        }
        let shoulder = self.model_believed.shoulder();
        let reach = (target.translation.vector - shoulder)
            .norm()
            .max((target.translation.vector + then - shoulder).norm());
        let status = if reach > self.model_believed.reach_bound() {
            MoveStatus::Unreachable(UnreachableReason::OutOfReach)
        } else {
            MoveStatus::InProgress
        };
        self.mode = Mode::Move {
            target,
            free_axis,
            limits,
            status,
            best_error: f64::INFINITY,
            best_time: self.time,
        };
        // Checked before moving: the same move run on a copy (the believed model, the
        // same solver), so a target the arm would stall short of (joint limits, the edge
        // of the workspace) is refused at once rather than after the stall time.
        if status == MoveStatus::InProgress
            && let Some(MoveStatus::Unreachable(r)) = self.dry_run(then)
            && let Mode::Move { status, .. } = &mut self.mode
        {
            *status = MoveStatus::Unreachable(r);
        }
        Ok(())
    }

    /// How [`ArmSim::command_pose`] with these arguments would start, from where the
    /// arm is now, without moving it: `InProgress` (it would go and arrive) or
    /// `Unreachable`.
    pub fn check_pose(
        &self,
        target: Isometry3<f64>,
        then: Vector3<f64>,
        free_axis: Option<nalgebra::Unit<Vector3<f64>>>,
        limits: MoveLimits,
    ) -> Result<MoveStatus, ArmError> {
        let mut dry = self.clone();
        dry.command_pose(target, then, free_axis, limits)?;
        Ok(dry.move_status().unwrap_or(MoveStatus::InProgress))
    }

    /// How the current move, then a move on by `then`, would end (at most `DRY_RUN_S`
    /// of simulated time each).
    fn dry_run(&self, then: Vector3<f64>) -> Option<MoveStatus> {
        let mut dry = self.clone();
        let first = dry.run_out()?;
        if first != MoveStatus::Reached || then == Vector3::zeros() {
            return Some(first);
        }
        if let Mode::Move {
            target,
            status,
            best_error,
            best_time,
            ..
        } = &mut dry.mode
        {
            target.translation.vector += then;
            *status = MoveStatus::InProgress;
            *best_error = f64::INFINITY;
            *best_time = dry.time;
        }
        dry.run_out()
    }

    /// Steps this (copy's) move to its end.
    fn run_out(&mut self) -> Option<MoveStatus> {
        let dt = DRY_RUN_STEP_S;
        for _ in 0..(DRY_RUN_S / dt) as usize {
            self.step(dt).ok()?;
            match self.move_status() {
                Some(MoveStatus::InProgress) => {}
                s => return s,
            }
        }
        None
    }

    /// Stop immediately (zero velocity from the next step on).
    pub fn stop(&mut self) {
        self.mode = Mode::Idle;
    }

    pub fn command_gripper(&mut self, cmd: GripperCommand) {
        let g = &mut self.gripper;
        g.target = match cmd {
            GripperCommand::Open => g.max_width,
            GripperCommand::Close => 0.0,
            GripperCommand::Width(w) if w.is_finite() => w.clamp(0.0, g.max_width),
            GripperCommand::Width(_) => g.target,
        };
    }

    /// Advances the simulation by `dt` seconds.
    pub fn step(&mut self, dt: f64) -> Result<(), ArmError> {
        if !(dt.is_finite() && dt > 0.0) {
            return Err(ArmError::BadTime);
        }
        let xdot = self.desired_twist(dt);
        let free_axis = match self.mode {
            // A zero twist (a command expired or zero, a move done) holds the arm: no
            // joint-centering motion about the free axis either (it kept a wrist
            // turning at 0.06 rad/s after a command's horizon ran out).
            _ if xdot.iter().all(|v| *v == 0.0) => None,
            Mode::Velocity { free_axis, .. } | Mode::Move { free_axis, .. } => free_axis,
            Mode::Idle => None,
        };
        // The believed base rotates world directions into the arm's own frame; the
        // Jacobian already works in (believed) world coordinates.
        self.last = Some(resolve_step_with_free_axis(
            &self.model_believed,
            &mut self.q,
            &xdot,
            free_axis,
            dt,
            &self.dls,
        ));
        self.time += dt;
        self.update_move_status();
        let g = &mut self.gripper;
        let delta = (g.target - g.width).clamp(-g.speed * dt, g.speed * dt);
        g.width += delta;
        Ok(())
    }

    fn pose_error(
        &self,
        target: &Isometry3<f64>,
        free_axis: Option<nalgebra::Unit<Vector3<f64>>>,
    ) -> (Vector3<f64>, Vector3<f64>) {
        let now = self.reported_tcp_pose();
        let ep = target.translation.vector - now.translation.vector;
        // World-frame rotation that takes the current orientation onto the target.
        let er = (target.rotation * now.rotation.inverse()).scaled_axis();
        let er = match free_axis {
            Some(f) => er - f.into_inner() * er.dot(&f),
            None => er,
        };
        (ep, er)
    }

    fn desired_twist(&self, dt: f64) -> Vector6<f64> {
        match self.mode {
            Mode::Idle => Vector6::zeros(),
            Mode::Velocity {
                twist, valid_until, ..
            } => {
                // A step belongs to the command if its midpoint is inside the horizon: robust
                // to the rounding of accumulated time, and off by at most half a step.
                if self.time + 0.5 * dt < valid_until {
                    twist.to_vector6()
                } else {
                    Vector6::zeros()
                }
            }
            Mode::Move {
                target,
                free_axis,
                limits,
                status,
                ..
            } => {
                if status != MoveStatus::InProgress {
                    return Vector6::zeros();
                }
                let (ep, er) = self.pose_error(&target, free_axis);
                // The gain is capped at 1/dt so one step never overshoots the target.
                let k = limits.gain.min(1.0 / dt);
                let v = clip(ep * k, limits.max_linear_speed);
                let w = clip(er * k, limits.max_angular_speed);
                Vector6::new(v.x, v.y, v.z, w.x, w.y, w.z)
            }
        }
    }

    fn update_move_status(&mut self) {
        let Mode::Move {
            target,
            free_axis,
            limits,
            ..
        } = self.mode
        else {
            return;
        };
        let (ep, er) = self.pose_error(&target, free_axis);
        let time = self.time;
        let Mode::Move {
            status,
            best_error,
            best_time,
            ..
        } = &mut self.mode
        else {
            return;
        };
        if *status != MoveStatus::InProgress {
            return;
        }
        if ep.norm() <= limits.position_tolerance && er.norm() <= limits.angle_tolerance {
            *status = MoveStatus::Reached;
            return;
        }
        let e = ep.norm() + STALL_RADIUS_M * er.norm();
        if e < *best_error * (1.0 - 1e-3) {
            *best_error = e;
            *best_time = time;
        } else if time - *best_time > limits.stall_time {
            *status = MoveStatus::Unreachable(UnreachableReason::Stalled);
        }
    }
}

fn clip(x: Vector3<f64>, max: f64) -> Vector3<f64> {
    let n = x.norm();
    if n > max { x * (max / n) } else { x }
}

#[cfg(test)]
mod tests;
