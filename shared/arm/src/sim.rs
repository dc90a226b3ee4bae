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
            position_tolerance: 0.002,
            angle_tolerance: 1.0_f64.to_radians(),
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
        limits: MoveLimits,
        status: MoveStatus,
        best_error: f64,
        best_time: f64,
    },
}

/// Lever arm that makes rotation errors comparable with translation errors in the stall test.
const STALL_RADIUS_M: f64 = 0.1;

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
    pub fn command_pose(
        &mut self,
        target: Isometry3<f64>,
        limits: MoveLimits,
    ) -> Result<(), ArmError> {
        limits.validate()?;
        let finite = target.translation.vector.iter().all(|v| v.is_finite())
            && target.rotation.coords.iter().all(|v| v.is_finite());
        if !finite {
            return Err(ArmError::BadCommand);
        }
        let reach = (target.translation.vector - self.model_believed.shoulder()).norm();
        let status = if reach > self.model_believed.reach_bound() {
            MoveStatus::Unreachable(UnreachableReason::OutOfReach)
        } else {
            MoveStatus::InProgress
        };
        self.mode = Mode::Move {
            target,
            limits,
            status,
            best_error: f64::INFINITY,
            best_time: self.time,
        };
        Ok(())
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
            Mode::Velocity { free_axis, .. } => free_axis,
            _ => None,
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

    fn pose_error(&self, target: &Isometry3<f64>) -> (Vector3<f64>, Vector3<f64>) {
        let now = self.reported_tcp_pose();
        let ep = target.translation.vector - now.translation.vector;
        // World-frame rotation that takes the current orientation onto the target.
        let er = (target.rotation * now.rotation.inverse()).scaled_axis();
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
                limits,
                status,
                ..
            } => {
                if status != MoveStatus::InProgress {
                    return Vector6::zeros();
                }
                let (ep, er) = self.pose_error(&target);
                // The gain is capped at 1/dt so one step never overshoots the target.
                let k = limits.gain.min(1.0 / dt);
                let v = clip(ep * k, limits.max_linear_speed);
                let w = clip(er * k, limits.max_angular_speed);
                Vector6::new(v.x, v.y, v.z, w.x, w.y, w.z)
            }
        }
    }

    fn update_move_status(&mut self) {
        let Mode::Move { target, limits, .. } = self.mode else {
            return;
        };
        let (ep, er) = self.pose_error(&target);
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
mod tests {
    use super::*;
    use crate::model::DOF;
    use crate::test_util::Lcg;
    use nalgebra::{Translation3, UnitQuaternion};

    fn base() -> Isometry3<f64> {
        // Default scene placement: beside/behind the target, on the table.
        Isometry3::from_parts(
            Translation3::new(0.28, 1.60, -0.35),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 90.0_f64.to_radians()),
        )
    }

    /// `home_deg` of config/arm.toml.
    fn home() -> JointVector {
        JointVector::from_iterator(
            [-16.6, -93.6, 128.1, -124.2, -150.0, 17.0_f64]
                .iter()
                .map(|d| d.to_radians()),
        )
    }

    fn sim() -> ArmSim {
        let m = ArmModel::ur5_default(base());
        ArmSim::new(m.clone(), m, home(), 0.0).expect("valid")
    }

    #[test]
    fn velocity_command_moves_tcp_as_commanded_to_first_order() {
        let mut rng = Lcg::new(3);
        for _ in 0..20 {
            let mut s = sim();
            s.dls = DlsParams {
                mu: 1e-5,
                adaptive: None,
            };
            let twist = Twist::new(
                Vector3::from_fn(|_, _| rng.range(-0.1, 0.1)),
                Vector3::from_fn(|_, _| rng.range(-0.3, 0.3)),
            );
            let before = s.reported_tcp_pose();
            let dt = 1e-3;
            s.command_velocity(twist, 0.0, 0.1).expect("ok");
            s.step(dt).expect("ok");
            let after = s.reported_tcp_pose();
            let dp = after.translation.vector - before.translation.vector;
            let dr = (after.rotation * before.rotation.inverse()).scaled_axis();
            // Second-order terms are O(dt²·|ω|·|v|) ≈ 1e-7 m here.
            assert!((dp - twist.v * dt).norm() < 1e-6 + 0.01 * (twist.v * dt).norm());
            assert!((dr - twist.w * dt).norm() < 1e-6 + 0.01 * (twist.w * dt).norm());
            // Default damping: still within 2 % at this well-conditioned pose.
            let mut s2 = sim();
            s2.command_velocity(twist, 0.0, 0.1).expect("ok");
            s2.step(dt).expect("ok");
            let dp2 = s2.reported_tcp_pose().translation.vector - before.translation.vector;
            assert!((dp2 - twist.v * dt).norm() < 0.02 * twist.to_vector6().norm() * dt);
        }
    }

    #[test]
    fn velocity_command_expires_after_its_horizon() {
        let mut s = sim();
        let twist = Twist::new(Vector3::new(0.05, 0.0, 0.0), Vector3::zeros());
        s.command_velocity(twist, 0.0, 0.1).expect("ok");
        let p0 = s.reported_tcp_pose().translation.vector;
        for _ in 0..10 {
            s.step(0.01).expect("ok");
        }
        let p1 = s.reported_tcp_pose().translation.vector;
        assert!(((p1 - p0).x - 0.005).abs() < 2e-4, "{}", (p1 - p0).x);
        for _ in 0..10 {
            s.step(0.01).expect("ok");
        }
        let p2 = s.reported_tcp_pose().translation.vector;
        assert!((p2 - p1).norm() < 1e-12, "moved after expiry");
        // A fresh command resumes motion.
        s.command_velocity(twist, s.time(), 0.1).expect("ok");
        s.step(0.01).expect("ok");
        assert!((s.reported_tcp_pose().translation.vector - p2).x > 4e-4);
    }

    #[test]
    fn long_random_command_sequence_respects_limits() {
        let mut s = sim();
        let mut rng = Lcg::new(11);
        let dt = 0.005;
        let mut saw_limit = false;
        for k in 0..10_000 {
            if k % 40 == 0 {
                let twist = Twist::new(
                    Vector3::from_fn(|_, _| rng.range(-1.0, 1.0)),
                    Vector3::from_fn(|_, _| rng.range(-3.0, 3.0)),
                );
                s.command_velocity(twist, s.time(), rng.range(0.05, 0.3))
                    .expect("ok");
            }
            let q0 = *s.q();
            s.step(dt).expect("ok");
            for i in 0..DOF {
                let j = s.model_true.joints()[i];
                assert!(s.q()[i] >= j.q_min && s.q()[i] <= j.q_max);
                assert!((s.q()[i] - q0[i]).abs() <= j.qd_max * dt * (1.0 + 1e-9));
            }
            saw_limit |= s.last_step().is_some_and(|o| o.at_limit.iter().any(|&b| b));
        }
        assert!(saw_limit, "sequence never reached a joint limit");
    }

    fn run_move(s: &mut ArmSim, target: Isometry3<f64>) -> MoveStatus {
        s.command_pose(target, MoveLimits::default()).expect("ok");
        for _ in 0..5_000 {
            s.step(0.005).expect("ok");
            match s.move_status() {
                Some(MoveStatus::InProgress) => {}
                Some(st) => return st,
                None => panic!("left move mode"),
            }
        }
        MoveStatus::InProgress
    }

    #[test]
    fn pose_target_in_workspace_is_reached() {
        let mut rng = Lcg::new(5);
        for _ in 0..10 {
            let mut s = sim();
            let start = s.reported_tcp_pose();
            let offset = Vector3::from_fn(|_, _| rng.range(-0.12, 0.12));
            let rot =
                UnitQuaternion::from_scaled_axis(Vector3::from_fn(|_, _| rng.range(-0.3, 0.3)));
            let target = Isometry3::from_parts(
                Translation3::from(start.translation.vector + offset),
                rot * start.rotation,
            );
            let t0 = s.time();
            assert_eq!(run_move(&mut s, target), MoveStatus::Reached);
            let now = s.reported_tcp_pose();
            assert!((now.translation.vector - target.translation.vector).norm() <= 0.002);
            assert!((now.rotation.inverse() * target.rotation).angle() <= 1.0_f64.to_radians());
            // Bounded speed: the move cannot be faster than distance / max speed.
            assert!(s.time() - t0 >= offset.norm() / 0.25 - 0.01);
            // Holds still after arrival.
            let p = now.translation.vector;
            s.step(0.005).expect("ok");
            assert!((s.reported_tcp_pose().translation.vector - p).norm() < 1e-12);
        }
    }

    #[test]
    fn far_target_is_reported_unreachable() {
        let mut s = sim();
        let far = Isometry3::translation(0.3, 3.5, -0.3);
        s.command_pose(far, MoveLimits::default()).expect("ok");
        assert_eq!(
            s.move_status(),
            Some(MoveStatus::Unreachable(UnreachableReason::OutOfReach))
        );
        // Within the crude bound but beyond the real ~0.85 m + wrist reach: stalls.
        let shoulder = s.model_believed.shoulder();
        let near_bound = Isometry3::from_parts(
            Translation3::from(shoulder + Vector3::new(0.0, 1.05, 0.3)),
            s.reported_tcp_pose().rotation,
        );
        assert!((near_bound.translation.vector - shoulder).norm() < s.model_believed.reach_bound());
        assert_eq!(
            run_move(&mut s, near_bound),
            MoveStatus::Unreachable(UnreachableReason::Stalled)
        );
    }

    #[test]
    fn calibration_error_offsets_the_real_hand() {
        let truth = ArmModel::ur5_default(base());
        // Believed base: 3 cm off and turned 5° about z (a typical hand–eye error).
        let err = Isometry3::from_parts(
            Translation3::new(0.02, -0.015, 0.0159),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 5.0_f64.to_radians()),
        );
        let believed = truth.with_base(err * base());
        let mut s = ArmSim::new(truth.clone(), believed.clone(), home(), 0.0).expect("ok");
        let start = s.reported_tcp_pose();
        let target = Isometry3::from_parts(
            Translation3::from(start.translation.vector + Vector3::new(0.05, -0.08, 0.03)),
            start.rotation,
        );
        assert_eq!(run_move(&mut s, target), MoveStatus::Reached);
        let reported = s.reported_tcp_pose();
        let real = s.true_tcp_pose();
        assert!((reported.translation.vector - target.translation.vector).norm() <= 0.002);
        // Same joints, different base: real = true_base · believed_base⁻¹ · reported.
        let expected = base() * (err * base()).inverse() * reported;
        assert!((real.translation.vector - expected.translation.vector).norm() < 1e-9);
        assert!((real.rotation.inverse() * expected.rotation).angle() < 1e-9);
        let miss = (real.translation.vector - target.translation.vector).norm();
        // 3 cm of translation plus 5° at ~0.5 m lever arm from the base: a few cm.
        assert!(miss > 0.01 && miss < 0.1, "{miss}");
        let ang = (real.rotation.inverse() * target.rotation)
            .angle()
            .to_degrees();
        assert!((ang - 5.0).abs() < 1.2, "{ang}");
    }

    #[test]
    fn gripper_moves_at_bounded_speed() {
        let mut s = sim();
        s.command_gripper(GripperCommand::Close);
        s.step(0.1).expect("ok");
        assert!((s.gripper().width - 0.07).abs() < 1e-12);
        for _ in 0..20 {
            s.step(0.1).expect("ok");
        }
        assert_eq!(s.gripper().width, 0.0);
        s.command_gripper(GripperCommand::Width(0.5));
        assert_eq!(s.gripper().target, 0.08);
        s.command_gripper(GripperCommand::Width(0.03));
        s.step(0.2).expect("ok");
        assert!((s.gripper().width - 0.02).abs() < 1e-12);
    }

    #[test]
    fn rejects_bad_inputs() {
        let mut s = sim();
        assert!(matches!(s.step(0.0), Err(ArmError::BadTime)));
        assert!(matches!(s.step(f64::NAN), Err(ArmError::BadTime)));
        let nan = Twist::new(Vector3::new(f64::NAN, 0.0, 0.0), Vector3::zeros());
        assert!(s.command_velocity(nan, 0.0, 0.1).is_err());
        let bad = MoveLimits {
            gain: -1.0,
            ..MoveLimits::default()
        };
        assert!(s.command_pose(Isometry3::identity(), bad).is_err());
        let m = ArmModel::ur5_default(base());
        let mut outside = home();
        outside[1] = 0.5;
        assert!(ArmSim::new(m.clone(), m, outside, 0.0).is_err());
    }
}
