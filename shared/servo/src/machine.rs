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
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServoInput {
    pub now_ns: u64,
    pub target: Option<TrackedPose>,
    pub hand: Option<TrackedPose>,
    /// `world_from_ee` as the arm reports it (kinematics, not vision).
    pub arm_ee: Option<Isometry3<f64>>,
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
    /// Reach target is re-issued only when the target moved more than this (m) …
    pub retarget_distance: f64,
    /// … or turned more than this (rad): keeps tracker noise from jittering the arm.
    pub retarget_angle: f64,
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
            retarget_distance: 0.02,
            retarget_angle: 5f64.to_radians(),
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
    pub fn reach_pose(&self, target: &AxisPose, arm_ee: Option<&Isometry3<f64>>) -> Isometry3<f64> {
        let so = &self.config.safe_offset;
        let a = target.axis;
        let approach = match (so.rule, arm_ee) {
            (ApproachRule::Fixed(d), _) => d,
            (ApproachRule::FromEndEffector, Some(ee)) => {
                let d = target.position - Point3::from(ee.translation.vector);
                Unit::try_new(d - a.into_inner() * a.dot(&d), 1e-6).unwrap_or(so.fallback)
            }
            (ApproachRule::FromEndEffector, None) => so.fallback,
        };
        let position = target.position - approach.into_inner() * so.distance;
        let current = arm_ee.map_or(UnitQuaternion::identity(), |ee| ee.rotation);
        let hand_axis = current * self.config.hand_axis_in_ee;
        let rotation = align_lines(&hand_axis, &a) * current;
        Isometry3::from_parts(Translation3::from(position.coords), rotation)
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
                self.grasp_preparation(&target, &hand, input.arm_ee.as_ref())
            }
            None => {
                self.phase = Phase::ReachPreparation;
                let pose = self.reach_target(&target, input.arm_ee.as_ref());
                self.out(ServoCommand::PoseTarget(pose), None)
            }
        }
    }

    fn reach_target(
        &mut self,
        target: &AxisPose,
        arm_ee: Option<&Isometry3<f64>>,
    ) -> Isometry3<f64> {
        if let Some((pose, used)) = &self.reach {
            let moved = (target.position - used.position).norm();
            let turned = used.axis.dot(&target.axis).abs().min(1.0).acos();
            if moved <= self.config.retarget_distance && turned <= self.config.retarget_angle {
                return *pose;
            }
        }
        let pose = self.reach_pose(target, arm_ee);
        self.reach = Some((pose, *target));
        pose
    }

    fn grasp_preparation(
        &mut self,
        target: &AxisPose,
        hand: &AxisPose,
        arm_ee: Option<&Isometry3<f64>>,
    ) -> StepOutput {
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
        if law.within(&self.config.convergence) {
            self.dwell += 1;
            if self.dwell >= self.config.convergence.dwell_steps {
                self.phase = Phase::Grasp;
                return self.out(ServoCommand::CloseGripper, Some(law));
            }
        } else {
            self.dwell = 0;
        }
        let mut twist = law.twist_point;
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
        self.out(ServoCommand::Velocity(twist), Some(law))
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
mod tests {
    use super::*;
    use crate::law::tests::{integrate, pose, unit};

    const MS: u64 = 1_000_000;

    fn tracked(p: AxisPose, stamp_ns: u64) -> Option<TrackedPose> {
        Some(TrackedPose {
            pose: p,
            stamp_ns,
            lost: false,
        })
    }

    fn servo() -> Servo {
        let Ok(s) = Servo::new(ServoConfig::default()) else {
            panic!()
        };
        s
    }

    fn input(now: u64, target: Option<TrackedPose>, hand: Option<TrackedPose>) -> ServoInput {
        ServoInput {
            now_ns: now,
            target,
            hand,
            arm_ee: None,
        }
    }

    #[test]
    fn acquire_waits_for_a_target() {
        let mut s = servo();
        let o = s.step(&input(0, None, None));
        assert_eq!(o.phase, Phase::Acquire);
        assert_eq!(
            o.command,
            ServoCommand::Zero {
                reason: ZeroReason::NoTarget
            }
        );
        let target = pose([0.0, 1.5, -0.2], unit(0.0, 0.0, 1.0));
        let lost = Some(TrackedPose {
            pose: target,
            stamp_ns: 0,
            lost: true,
        });
        let o = s.step(&input(10 * MS, lost, None));
        assert_eq!(
            o.command,
            ServoCommand::Zero {
                reason: ZeroReason::TargetLost
            }
        );
        assert_eq!(o.phase, Phase::Acquire);
        let o = s.step(&input(400 * MS, tracked(target, 100 * MS), None));
        assert_eq!(
            o.command,
            ServoCommand::Zero {
                reason: ZeroReason::TargetStale { age_ns: 300 * MS }
            }
        );
    }

    #[test]
    fn reach_preparation_pose_backs_off_and_aligns() {
        let mut s = servo();
        let target = pose([0.05, 1.5, -0.25], unit(0.2, 0.0, 1.0));
        let ee = Isometry3::from_parts(
            Translation3::new(0.3, 1.8, 0.0),
            UnitQuaternion::from_euler_angles(0.3, -0.2, 0.5),
        );
        let mut inp = input(0, tracked(target, 0), None);
        inp.arm_ee = Some(ee);
        let o = s.step(&inp);
        assert_eq!(o.phase, Phase::ReachPreparation);
        let ServoCommand::PoseTarget(p) = o.command else {
            panic!("{:?}", o.command)
        };
        let offset = Point3::from(p.translation.vector) - target.position;
        assert!((offset.norm() - 0.10).abs() < 1e-12, "safe distance");
        assert!(
            offset.dot(&target.axis).abs() < 1e-12,
            "approach perpendicular to the axis"
        );
        let from_ee = Point3::from(ee.translation.vector) - target.position;
        assert!(
            offset.dot(&from_ee) > 0.0,
            "backed off toward the arm's side"
        );
        let hand_axis = p.rotation * Vector3::z_axis();
        assert!(
            hand_axis.dot(&target.axis).abs() > 1.0 - 1e-12,
            "hand axis aligned"
        );
        // Minimal rotation: the roll about the axis follows the current EE orientation.
        let delta = p.rotation * ee.rotation.inverse();
        let cur_axis = ee.rotation * Vector3::z_axis();
        assert!((delta.angle() - cur_axis.dot(&target.axis).abs().acos()).abs() < 1e-9);
        assert!(delta.angle() <= std::f64::consts::FRAC_PI_2 + 1e-12);
        // Small target jitter does not move the pose target; a real move does.
        let jitter = pose([0.06, 1.5, -0.25], unit(0.21, 0.0, 1.0));
        let mut inp2 = input(10 * MS, tracked(jitter, 10 * MS), None);
        inp2.arm_ee = Some(ee);
        assert_eq!(s.step(&inp2).command, ServoCommand::PoseTarget(p));
        let moved = pose([0.15, 1.5, -0.25], unit(0.2, 0.0, 1.0));
        let mut inp3 = input(20 * MS, tracked(moved, 20 * MS), None);
        inp3.arm_ee = Some(ee);
        assert_ne!(s.step(&inp3).command, ServoCommand::PoseTarget(p));
        // Fixed approach rule and unknown arm pose.
        let cfg = ServoConfig {
            safe_offset: SafeOffset {
                distance: 0.2,
                rule: ApproachRule::Fixed(-Vector3::z_axis()),
                fallback: Vector3::x_axis(),
            },
            ..ServoConfig::default()
        };
        let Ok(s2) = Servo::new(cfg) else { panic!() };
        let p = s2.reach_pose(&target, None);
        assert!(
            (p.translation.vector - (target.position.coords + Vector3::new(0.0, 0.0, 0.2))).norm()
                < 1e-12
        );
    }

    /// Full run: reach while the hand is unseen, servo once both are tracked, with a
    /// tracker dropout in the middle, then close and finish.
    #[test]
    fn two_phase_run_with_watchdog() {
        let mut s = servo();
        let target = pose([0.05, 1.45, -0.20], unit(0.1, 0.2, 1.0));
        let mut hand = pose([0.15, 1.30, -0.10], unit(1.0, 0.3, 0.8));
        let dt = 10 * MS;
        let mut now = 0;
        for _ in 0..20 {
            let o = s.step(&input(now, tracked(target, now), None));
            assert!(matches!(o.command, ServoCommand::PoseTarget(_)));
            now += dt;
        }
        let mut zeros = 0;
        let mut closed_at = None;
        for k in 0..3000 {
            // Hand tracker drops out for 30 steps; it reports 'lost' for the first 10 and
            // then its last pose just goes stale.
            let h = if (300..310).contains(&k) {
                Some(TrackedPose {
                    pose: hand,
                    stamp_ns: now,
                    lost: true,
                })
            } else if (310..330).contains(&k) {
                tracked(hand, now - (k - 300) as u64 * dt)
            } else {
                tracked(hand, now)
            };
            let o = s.step(&input(now, tracked(target, now), h));
            match o.command {
                ServoCommand::Velocity(t) => {
                    assert_eq!(o.phase, Phase::GraspPreparation);
                    hand = integrate(&hand, &t, 0.01);
                }
                ServoCommand::Zero { reason } => {
                    zeros += 1;
                    assert!(matches!(
                        reason,
                        ZeroReason::HandLost | ZeroReason::HandStale { .. }
                    ));
                    assert!(
                        (300..330).contains(&k),
                        "zero only during the dropout, at {k}"
                    );
                }
                ServoCommand::CloseGripper => {
                    assert_eq!(o.phase, Phase::Grasp);
                    assert!(o.dwell >= 10);
                    closed_at = Some(k);
                    break;
                }
                other => panic!("unexpected {other:?} at {k}"),
            }
            now += dt;
        }
        // Lost for 10 steps, then stale for the 9 steps whose age exceeds the 200 ms
        // deadline (ages 210..290 ms; 100..200 ms is still fresh enough to servo on).
        assert_eq!(zeros, 10 + 9);
        assert!(closed_at.is_some());
        let o = s.step(&input(now + dt, tracked(target, now), tracked(hand, now)));
        assert_eq!(
            (o.phase, o.command),
            (Phase::Converged, ServoCommand::Done(Outcome::Converged))
        );
        let o = s.step(&input(now + 2 * dt, None, None));
        assert_eq!(o.command, ServoCommand::Done(Outcome::Converged));
        assert!((hand.position - target.position).norm() < 0.005);
    }

    #[test]
    fn dwell_restarts_after_a_gap_and_timeout_fails() {
        let cfg = ServoConfig {
            convergence: Convergence {
                dwell_steps: 5,
                ..Convergence::default()
            },
            timeout_ns: 1_000 * MS,
            ..ServoConfig::default()
        };
        let Ok(mut s) = Servo::new(cfg) else { panic!() };
        let target = pose([0.0, 1.5, 0.0], unit(0.0, 0.0, 1.0));
        let hand = pose([0.001, 1.5, 0.0], unit(0.0, 0.01, 1.0));
        for k in 0..4 {
            let o = s.step(&input(
                k * MS,
                tracked(target, k * MS),
                tracked(hand, k * MS),
            ));
            assert_eq!(o.dwell, k as u32 + 1);
        }
        let o = s.step(&input(4 * MS, tracked(target, 4 * MS), None));
        assert_eq!(o.dwell, 0);
        assert!(matches!(o.command, ServoCommand::Zero { .. }));
        for k in 5..9 {
            let o = s.step(&input(
                k * MS,
                tracked(target, k * MS),
                tracked(hand, k * MS),
            ));
            assert!(matches!(o.command, ServoCommand::Velocity(_)));
        }
        let o = s.step(&input(
            9 * MS,
            tracked(target, 9 * MS),
            tracked(hand, 9 * MS),
        ));
        assert_eq!(o.command, ServoCommand::CloseGripper);

        let Ok(mut s) = Servo::new(cfg) else { panic!() };
        let far = pose([0.3, 1.2, 0.2], unit(1.0, 0.0, 0.0));
        s.step(&input(0, tracked(target, 0), tracked(far, 0)));
        let o = s.step(&input(
            1_001 * MS,
            tracked(target, 1_001 * MS),
            tracked(far, 1_001 * MS),
        ));
        assert_eq!(
            o.command,
            ServoCommand::Done(Outcome::Timeout {
                phase: Phase::GraspPreparation
            })
        );
        assert_eq!(s.phase(), Phase::Failed);
    }

    #[test]
    fn velocity_refers_to_the_arm_ee_point() {
        let mut s = servo();
        let target = pose([0.0, 1.5, 0.0], unit(0.0, 0.0, 1.0));
        let hand = pose([0.02, 1.5, 0.0], unit(0.1, 0.0, 1.0));
        let ee = Isometry3::translation(0.02, 1.5, 0.05);
        let mut inp = input(0, tracked(target, 0), tracked(hand, 0));
        inp.arm_ee = Some(ee);
        let o = s.step(&inp);
        let (ServoCommand::Velocity(t), Some(law)) = (o.command, o.law) else {
            panic!()
        };
        // The marker (hand point) then moves exactly as the law asks.
        let at_hand = t.shifted(&Point3::from(ee.translation.vector), &hand.position);
        assert!((at_hand.linear - law.twist_point.linear).norm() < 1e-12);
        assert!((t.linear - law.twist_point.linear).norm() > 1e-4);
    }

    #[test]
    fn invalid_config_is_rejected() {
        let mut c = ServoConfig::default();
        c.gains.lambda = -1.0;
        assert!(Servo::new(c).is_err());
        let mut c = ServoConfig::default();
        c.convergence.dwell_steps = 0;
        assert!(Servo::new(c).is_err());
    }
}
