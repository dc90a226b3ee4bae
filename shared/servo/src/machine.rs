//! The stereo-ellipses paper's two reaching phases as a pure state machine.
//!
//! * `Acquire`: wait for a fresh, tracked target.
//! * `ReachPreparation` (hand not visible): open-loop pose target at a safe offset back
//!   along the approach direction from the target, hand axis aligned with the target axis.
//! * `GraspPreparation` (target and hand both tracked): PBVS velocity (see `law`).
//! * `Grasp`: converged for `dwell_steps` consecutive fresh steps: close the gripper.
//! * `Converged` / `Failed`: terminal; `Done(outcome)` is repeated.
//!
//! Watchdog: whenever a pose the current phase uses is lost or older than the deadline,
//! the command is `Zero { reason }` and the phase is kept; it resumes on fresh data. The
//! convergence dwell restarts after such a gap.

use crate::ServoError;
use crate::law::{AxisPose, Convergence, PbvsGains, PbvsOutput, Twist, pbvs_law, saturate};
use nalgebra::{Isometry3, Point3, Rotation3, Translation3, Unit, UnitQuaternion, Vector3};

/// A pose as a tracker/reconstructor delivered it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackedPose {
    pub pose: AxisPose,
    /// Capture time of the images it came from (ns, same clock as `now_ns`).
    pub stamp_ns: u64,
    /// The tracker reports it lost (pose may be stale or garbage).
    pub lost: bool,
    /// Standard deviation of the axis direction (rad) as the estimator reports it;
    /// infinite when the axis is not measured, 0 when it is known (a support normal).
    pub axis_std: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServoInput {
    pub now_ns: u64,
    pub target: Option<TrackedPose>,
    pub hand: Option<TrackedPose>,
    /// `world_from_ee` as the arm reports it (kinematics, not vision).
    pub arm_ee: Option<Isometry3<f64>>,
    /// The direction of the final approach to `target` (the grasp rule's), which the
    /// reach preparation backs off against; `None`: `SafeOffset::rule` decides.
    pub approach: Option<Unit<Vector3<f64>>>,
    /// The world line the fingers close along (`ServoConfig::closing_in_ee`) at the
    /// goal; `None`: the roll about the hand's axis is left free (eq. 1-2 align a line).
    /// The roll is measured through the arm's reported pose (`arm_ee`): a symmetric
    /// hand shows none in the images.
    pub roll_goal: Option<Unit<Vector3<f64>>>,
}

/// How the reach-preparation pose backs off from the target.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ApproachRule {
    /// Approach from where the end effector is now, perpendicular to the target axis
    /// (e.g. a bottle from the side): direction = (t_t − t_ee) with its component along
    /// the target axis removed. Falls back to `SafeOffset::fallback` when degenerate or
    /// when the arm pose is unknown.
    FromEndEffector,
    /// A fixed world direction of approach (the hand moves along it toward the target).
    Fixed(Unit<Vector3<f64>>),
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafeOffset {
    /// m, back from the target against the approach direction.
    pub distance: f64,
    pub rule: ApproachRule,
    pub fallback: Unit<Vector3<f64>>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServoConfig {
    pub gains: PbvsGains,
    pub safe_offset: SafeOffset,
    /// Poses older than this (now − stamp) are not used.
    pub pose_deadline_ns: u64,
    pub convergence: Convergence,
    /// Overall limit from the first step.
    pub timeout_ns: u64,
    /// The hand's visual axis expressed in the EE frame (for the open-loop orientation).
    pub hand_axis_in_ee: Unit<Vector3<f64>>,
    /// The line the fingers close along, in the EE frame (perpendicular to the hand's
    /// axis).
    pub closing_in_ee: Unit<Vector3<f64>>,
    /// Reach target is re-issued only when the target moved more than this (m) …
    pub retarget_distance: f64,
    /// … or turned more than this (rad): keeps tracker noise from jittering the arm.
    pub retarget_angle: f64,
    /// Convergence is not declared while the goal's or the hand's axis is less certain
    /// than this (rad): an axis the cameras cannot measure is not "aligned".
    pub max_axis_std: f64,
    /// Refer the velocity command to the arm's reported EE point (`v_ee = v_h + ω ×
    /// (t_ee − t_h)`) instead of the visual hand point, when the arm pose is available.
    pub velocity_at_arm_ee: bool,
}

impl Default for ServoConfig {
    fn default() -> Self {
        Self {
            gains: PbvsGains::default(),
            safe_offset: SafeOffset {
                distance: 0.10,
                rule: ApproachRule::FromEndEffector,
                // The arm stands in front of the head, beyond the objects: by default come
                // from the far side, toward the head (−y).
                fallback: -Vector3::y_axis(),
            },
            pose_deadline_ns: 200_000_000,
            convergence: Convergence::default(),
            timeout_ns: 60_000_000_000,
            hand_axis_in_ee: Vector3::z_axis(),
            closing_in_ee: Vector3::x_axis(),
            retarget_distance: 0.02,
            retarget_angle: 5f64.to_radians(),
            max_axis_std: 1.5f64.to_radians(),
            velocity_at_arm_ee: true,
        }
    }
}

impl ServoConfig {
    pub fn validate(&self) -> Result<(), ServoError> {
        self.gains.validate()?;
        let bad = |what| Err(ServoError::InvalidParameter { what });
        if !(self.safe_offset.distance.is_finite() && self.safe_offset.distance >= 0.0) {
            return bad("safe offset distance");
        }
        let c = &self.convergence;
        if !(c.position > 0.0 && c.angle > 0.0 && c.dwell_steps >= 1) {
            return bad("convergence thresholds");
        }
        if self.pose_deadline_ns == 0 || self.timeout_ns == 0 {
            return bad("deadline/timeout");
        }
        if !(self.retarget_distance >= 0.0 && self.retarget_angle >= 0.0) {
            return bad("retarget thresholds");
        }
        if !(self.max_axis_std > 0.0) {
            return bad("max axis std");
        }
        if self.hand_axis_in_ee.dot(&self.closing_in_ee).abs() > 1e-6 {
            return bad("closing axis not perpendicular to the hand axis");
        }
        Ok(())
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    Acquire,
    ReachPreparation,
    GraspPreparation,
    Grasp,
    Converged,
    Failed,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ZeroReason {
    NoTarget,
    TargetLost,
    TargetStale { age_ns: u64 },
    HandLost,
    HandStale { age_ns: u64 },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    Converged,
    Timeout { phase: Phase },
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ServoCommand {
    /// Open-loop `world_from_ee` target.
    PoseTarget(Isometry3<f64>),
    /// World-frame twist: linear = velocity of the EE point (see
    /// `ServoConfig::velocity_at_arm_ee`), angular = angular velocity.
    Velocity(Twist),
    Zero {
        reason: ZeroReason,
    },
    /// Stop moving and close the gripper.
    CloseGripper,
    Done(Outcome),
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutput {
    /// Phase after this step.
    pub phase: Phase,
    pub command: ServoCommand,
    /// The law's evaluation when it ran this step (for logging).
    pub law: Option<PbvsOutput>,
    /// Consecutive converged steps so far.
    pub dwell: u32,
    /// With a roll goal: the fingers' angle from it about the hand's axis (rad,
    /// -π/2..π/2, as the arm reports its pose), when the law ran.
    pub roll_error: Option<f64>,
}

#[derive(Debug, Clone)]
pub struct Servo {
    config: ServoConfig,
    phase: Phase,
    start_ns: Option<u64>,
    dwell: u32,
    outcome: Option<Outcome>,
    /// Last issued reach target and the target pose it was computed from.
    reach: Option<(Isometry3<f64>, AxisPose)>,
}

enum Fresh {
    Yes(AxisPose),
    No(ZeroReason),
}

fn freshness(p: &Option<TrackedPose>, now: u64, deadline: u64, target: bool) -> Fresh {
    let Some(p) = p else {
        return Fresh::No(if target {
            ZeroReason::NoTarget
        } else {
            ZeroReason::HandLost
        });
    };
    let age_ns = now.saturating_sub(p.stamp_ns);
    let finite = p
        .pose
        .position
        .iter()
        .chain(p.pose.axis.iter())
        .all(|x| x.is_finite());
    match (p.lost || !finite, age_ns > deadline, target) {
        (true, _, true) => Fresh::No(ZeroReason::TargetLost),
        (true, _, false) => Fresh::No(ZeroReason::HandLost),
        (false, true, true) => Fresh::No(ZeroReason::TargetStale { age_ns }),
        (false, true, false) => Fresh::No(ZeroReason::HandStale { age_ns }),
        (false, false, _) => Fresh::Yes(p.pose),
    }
}

/// Smallest rotation taking line `from` onto line `to` (either sign of `to`).
fn align_lines(from: &Unit<Vector3<f64>>, to: &Unit<Vector3<f64>>) -> UnitQuaternion<f64> {
    let to = if from.dot(to) < 0.0 { -*to } else { *to };
    // Not antiparallel after the sign choice, so rotation_between exists.
    UnitQuaternion::rotation_between_axis(from, &to).unwrap_or_else(UnitQuaternion::identity)
}

impl Servo {
    pub fn new(config: ServoConfig) -> Result<Self, ServoError> {
        config.validate()?;
        Ok(Self {
            config,
            phase: Phase::Acquire,
            start_ns: None,
            dwell: 0,
            outcome: None,
            reach: None,
        })
    }

    pub fn phase(&self) -> Phase {
        self.phase
    }

    pub fn config(&self) -> &ServoConfig {
        &self.config
    }

    /// The open-loop reach-preparation pose for a target (`world_from_ee`).
    pub fn reach_pose(
        &self,
        target: &AxisPose,
        arm_ee: Option<&Isometry3<f64>>,
        given: Option<Unit<Vector3<f64>>>,
    ) -> Isometry3<f64> {
        self.reach_pose_rolled(target, arm_ee, given, None)
    }

    /// As [`Servo::reach_pose`]; with `roll`, the hand's axis points along the approach
    /// (into the target) and the fingers close along `roll`: the whole orientation is
    /// set, not only the axis's line.
    pub fn reach_pose_rolled(
        &self,
        target: &AxisPose,
        arm_ee: Option<&Isometry3<f64>>,
        given: Option<Unit<Vector3<f64>>>,
        roll: Option<Unit<Vector3<f64>>>,
    ) -> Isometry3<f64> {
        let so = &self.config.safe_offset;
        let a = target.axis;
        let approach = match (given, so.rule, arm_ee) {
            (Some(d), _, _) => d,
            (None, ApproachRule::Fixed(d), _) => d,
            (None, ApproachRule::FromEndEffector, Some(ee)) => {
                let d = target.position - Point3::from(ee.translation.vector);
                Unit::try_new(d - a.into_inner() * a.dot(&d), 1e-6).unwrap_or(so.fallback)
            }
            (None, ApproachRule::FromEndEffector, None) => so.fallback,
        };
        let position = target.position - approach.into_inner() * so.distance;
        if let Some(rotation) = roll.and_then(|c| self.frame_for(&approach, &c)) {
            return Isometry3::from_parts(Translation3::from(position.coords), rotation);
        }
        let current = arm_ee.map_or(UnitQuaternion::identity(), |ee| ee.rotation);
        let hand_axis = current * self.config.hand_axis_in_ee;
        let rotation = align_lines(&hand_axis, &a) * current;
        Isometry3::from_parts(Translation3::from(position.coords), rotation)
    }

    /// The EE orientation with the hand's axis along `axis` and the closing axis along
    /// `closing` (made perpendicular to `axis`); `None` when they are parallel.
    fn frame_for(
        &self,
        axis: &Unit<Vector3<f64>>,
        closing: &Unit<Vector3<f64>>,
    ) -> Option<UnitQuaternion<f64>> {
        let c = Unit::try_new(
            closing.into_inner() - axis.into_inner() * axis.dot(closing),
            1e-6,
        )?;
        let world =
            Rotation3::from_basis_unchecked(&[c.into_inner(), axis.cross(&c), axis.into_inner()]);
        let (h, k) = (self.config.hand_axis_in_ee, self.config.closing_in_ee);
        let ee = Rotation3::from_basis_unchecked(&[k.into_inner(), h.cross(&k), h.into_inner()]);
        Some(UnitQuaternion::from_rotation_matrix(
            &(world * ee.inverse()),
        ))
    }

    /// The fingers' angle from `goal` about the hand's axis `axis`, as the arm's pose
    /// `ee` has them (rad, wrapped to -π/2..π/2: closing is a line).
    fn roll_error(
        &self,
        ee: &Isometry3<f64>,
        axis: &Unit<Vector3<f64>>,
        goal: &Unit<Vector3<f64>>,
    ) -> Option<f64> {
        let flat = |v: Vector3<f64>| Unit::try_new(v - axis.into_inner() * axis.dot(&v), 1e-6);
        let now = flat(ee.rotation * self.config.closing_in_ee.into_inner())?;
        let want = flat(goal.into_inner())?;
        let mut phi = now.cross(&want).dot(axis).atan2(now.dot(&want));
        let half = std::f64::consts::FRAC_PI_2;
        if phi > half {
            phi -= std::f64::consts::PI;
        } else if phi < -half {
            phi += std::f64::consts::PI;
        }
        Some(phi)
    }

    fn finish(&mut self, outcome: Outcome) -> StepOutput {
        self.phase = match outcome {
            Outcome::Converged => Phase::Converged,
            Outcome::Timeout { .. } => Phase::Failed,
        };
        self.outcome = Some(outcome);
        self.out(ServoCommand::Done(outcome), None)
    }

    fn out(&self, command: ServoCommand, law: Option<PbvsOutput>) -> StepOutput {
        StepOutput {
            phase: self.phase,
            command,
            law,
            dwell: self.dwell,
            roll_error: None,
        }
    }

    pub fn step(&mut self, input: &ServoInput) -> StepOutput {
        let now = input.now_ns;
        let start = *self.start_ns.get_or_insert(now);
        if let Some(outcome) = self.outcome {
            return self.out(ServoCommand::Done(outcome), None);
        }
        if self.phase == Phase::Grasp {
            return self.finish(Outcome::Converged);
        }
        if now.saturating_sub(start) > self.config.timeout_ns {
            return self.finish(Outcome::Timeout { phase: self.phase });
        }
        let deadline = self.config.pose_deadline_ns;
        let target = freshness(&input.target, now, deadline, true);
        let hand = freshness(&input.hand, now, deadline, false);
        let measured = |p: &Option<TrackedPose>| p.map_or(f64::INFINITY, |p| p.axis_std);
        let axes_measured =
            measured(&input.target).max(measured(&input.hand)) <= self.config.max_axis_std;
        let target = match target {
            Fresh::Yes(t) => t,
            Fresh::No(reason) => {
                self.dwell = 0;
                return self.out(ServoCommand::Zero { reason }, None);
            }
        };
        let hand = match hand {
            Fresh::Yes(h) => Some(h),
            Fresh::No(reason) => {
                if self.phase == Phase::GraspPreparation {
                    self.dwell = 0;
                    return self.out(ServoCommand::Zero { reason }, None);
                }
                None
            }
        };
        match hand {
            Some(hand) => {
                self.phase = Phase::GraspPreparation;
                self.grasp_preparation(&target, &hand, input, axes_measured)
            }
            None => {
                self.phase = Phase::ReachPreparation;
                let pose = self.reach_target(
                    &target,
                    input.arm_ee.as_ref(),
                    input.approach,
                    input.roll_goal,
                );
                self.out(ServoCommand::PoseTarget(pose), None)
            }
        }
    }

    fn reach_target(
        &mut self,
        target: &AxisPose,
        arm_ee: Option<&Isometry3<f64>>,
        approach: Option<Unit<Vector3<f64>>>,
        roll: Option<Unit<Vector3<f64>>>,
    ) -> Isometry3<f64> {
        if let Some((pose, used)) = &self.reach {
            let moved = (target.position - used.position).norm();
            let turned = used.axis.dot(&target.axis).abs().min(1.0).acos();
            if moved <= self.config.retarget_distance && turned <= self.config.retarget_angle {
                return *pose;
            }
        }
        let pose = self.reach_pose_rolled(target, arm_ee, approach, roll);
        self.reach = Some((pose, *target));
        pose
    }

    fn grasp_preparation(
        &mut self,
        target: &AxisPose,
        hand: &AxisPose,
        input: &ServoInput,
        axes_measured: bool,
    ) -> StepOutput {
        let arm_ee = input.arm_ee.as_ref();
        let law = match pbvs_law(target, hand, &self.config.gains) {
            Ok(l) => l,
            // Inputs were checked finite and gains validated; treat a failure as lost data.
            Err(_) => {
                self.dwell = 0;
                return self.out(
                    ServoCommand::Zero {
                        reason: ZeroReason::HandLost,
                    },
                    None,
                );
            }
        };
        // With a roll goal the fingers turn onto it about the hand's axis at the law's
        // rate (measured through the arm: a round hand shows no roll); the goal cannot
        // be met without the arm's pose.
        let roll_error = match (input.roll_goal, arm_ee) {
            (Some(g), Some(ee)) => self.roll_error(ee, &law.hand_axis, &g),
            (Some(_), None) => Some(f64::INFINITY),
            (None, _) => None,
        };
        let roll_ok = roll_error.is_none_or(|r| r.abs() <= self.config.convergence.angle);
        if law.within(&self.config.convergence) && axes_measured && roll_ok {
            self.dwell += 1;
            if self.dwell >= self.config.convergence.dwell_steps {
                self.phase = Phase::Grasp;
                return StepOutput {
                    roll_error,
                    ..self.out(ServoCommand::CloseGripper, Some(law))
                };
            }
        } else {
            self.dwell = 0;
        }
        let mut twist = law.twist_point;
        if let Some(r) = roll_error.filter(|r| r.is_finite()) {
            let a = law.hand_axis.into_inner();
            // The law's own turn about the hand's axis is replaced by the roll's.
            let w = twist.angular - a * a.dot(&twist.angular);
            twist.angular = w + a * (self.config.gains.lambda * r);
            twist = saturate(
                &twist,
                self.config.gains.max_linear,
                self.config.gains.max_angular,
            )
            .0;
        }
        if self.config.velocity_at_arm_ee
            && let Some(ee) = arm_ee
        {
            let shifted = twist.shifted(&hand.position, &Point3::from(ee.translation.vector));
            twist = saturate(
                &shifted,
                self.config.gains.max_linear,
                self.config.gains.max_angular,
            )
            .0;
        }
        StepOutput {
            roll_error,
            ..self.out(ServoCommand::Velocity(twist), Some(law))
        }
    }
}

/// Rotation taking `hand_axis_in_ee` (EE frame) onto a world line: exposed for services
/// that plan their own open-loop moves.
pub fn align_axis(
    hand_axis_world: &Unit<Vector3<f64>>,
    target_axis: &Unit<Vector3<f64>>,
) -> Rotation3<f64> {
    align_lines(hand_axis_world, target_axis).to_rotation_matrix()
}

#[cfg(test)]
mod tests;
