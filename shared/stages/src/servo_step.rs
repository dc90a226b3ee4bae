//! The servo stage: poses and arm states in, one step per frame (or per watchdog
//! period when poses stop), and what that step sends out — a velocity command or an
//! open-loop pose target, the gripper command, and the status. `sg-servo` and the
//! one-process baseline of `grasp bench pipeline` both run this; the caller reads the
//! bus and the clock, publishes, and stamps the servo's publish time as it sends.

use crate::servo_config::{Config, TargetSource};
use crate::servo_hold::{HoldEvent, Holds};
use crate::servo_io::{arm_pose, phase_code, tracked};
use crate::servo_sync::PoseSync;
use messages::{ArmMotion, Unreachability};
use messages::{
    ArmPoseTarget, ArmState, ArmVelocityCommand, GripperCommand, Pose3d, ServoOutcome, ServoStatus,
    Stage, StageTimes, Stamp,
};
use nalgebra::{Isometry3, Translation3, Unit, Vector3};
use servo::grasp::Grasp;
use servo::{Outcome, Phase, Servo, ServoCommand, ServoError, StepOutput};
use std::time::Duration;

mod base_yaw;
mod face;
mod inputs;
mod reach_check;
pub use base_yaw::BaseYaw;
pub use face::{FaceGoal, SpecRefused};
use reach_check::{ReachCheck, Verdict};

/// The watchdog's step rate when no pose arrives (the service's `--watchdog-hz`).
pub const DEFAULT_WATCHDOG_HZ: f64 = 20.0;

/// The period of the watchdog at `hz` (clamped to 1..=1000 Hz).
pub fn watchdog_period(hz: f64) -> Duration {
    Duration::from_secs_f64(1.0 / hz.clamp(1.0, 1000.0))
}

/// Speed limits of the open-loop reach (m/s, rad/s).
const REACH_LINEAR_SPEED: f64 = 0.25;
const REACH_ANGULAR_SPEED: f64 = 1.0;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Options {
    /// Move the hand to the goal through the arm's kinematics and believed base, never
    /// look at the hand, stop when the arm arrives (for comparison).
    pub open_loop_only: bool,
    pub watchdog_hz: f64,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            open_loop_only: false,
            watchdog_hz: DEFAULT_WATCHDOG_HZ,
        }
    }
}

/// What one step sends; the caller publishes each part that is there.
#[derive(Debug, Clone)]
pub struct Step {
    /// The servo machine's output (phase, command, law), for the caller's logs.
    pub out: StepOutput,
    /// The phase, when it changed with this step.
    pub phase_changed: Option<Phase>,
    /// A hold began, went on too long or ended with this step.
    pub hold: Option<HoldEvent>,
    /// The velocity command (zero in a hold, at the end and while closing), its
    /// `Stage::Servo` input time set; the caller sets the publish time as it sends.
    pub velocity: Option<ArmVelocityCommand>,
    /// A new open-loop reach target for the tool centre point; acknowledge a send
    /// that went out with [`ServoStage::pose_target_sent`], or it is offered again.
    pub pose_target: Option<ArmPoseTarget>,
    /// The gripper command, offered on every step until [`ServoStage::gripper_sent`].
    pub gripper: Option<GripperCommand>,
    /// The machine asked to close the gripper on this step (converged).
    pub closing: bool,
    pub status: ServoStatus,
}

pub struct ServoStage {
    cfg: Config,
    open_loop_only: bool,
    watchdog_ns: u64,
    servo: Servo,
    sync: PoseSync,
    holds: Holds,
    target: Option<Pose3d>,
    hand: Option<Pose3d>,
    arm: Option<ArmState>,
    seq: u64,
    last_step_ns: u64,
    /// The reach target that went out last (tool centre point), until a velocity or a
    /// zero command ends the open-loop move.
    last_pose_target: Option<Isometry3<f64>>,
    /// The reach target offered by the last step, until acknowledged.
    offered_target: Option<(Isometry3<f64>, u64)>,
    /// Open loop: the arm has reported moving toward the target sent last, so a later
    /// "reached" is about that target and not the previous state.
    seen_moving: bool,
    initial: Option<(f64, [f64; 3])>,
    announced: Option<Phase>,
    /// A gripper command is asked for once by the machine: one lost to a transient bus
    /// failure is offered again on every step until it goes out.
    gripper_pending: bool,
    /// The grasp being made (its class is kept, see `servo::grasp::CLASS_MARGIN`).
    grasp: Option<Grasp>,
    /// `seq` of the last pose target that went out (`u64::MAX`: none).
    sent_target_seq: u64,
    /// The arm refused the reach target as unreachable: the run is over.
    unreachable: Option<Unreachability>,
    /// Whether the arm can make the grasp, asked before the servo drives toward it.
    reach: ReachCheck,
    /// Plane-and-edge mode: the specified face (none yet: the servo waits), and the
    /// spec it came from.
    face: Option<FaceGoal>,
    spec: Option<messages::GraspSpec>,
    /// The arm's believed base's turn, from the hand's motion: the fingers' roll goal
    /// (a specified edge, across a lying target) is turned into the believed frame.
    base_yaw: BaseYaw,
}

impl ServoStage {
    pub fn new(cfg: Config, o: Options) -> Result<ServoStage, ServoError> {
        let mut servo_cfg = cfg.servo;
        if o.open_loop_only {
            // Straight to the goal: no safe offset to stop at first.
            servo_cfg.safe_offset.distance = 0.0;
        }
        Ok(ServoStage {
            servo: Servo::new(servo_cfg)?,
            // A hold as long as the pose deadline is a stall, not a frame or two of a
            // target lost from view: only that is a warning.
            holds: Holds::new(cfg.servo.pose_deadline_ns),
            base_yaw: BaseYaw::new(cfg.grasp.support.normal),
            cfg,
            open_loop_only: o.open_loop_only,
            watchdog_ns: watchdog_period(o.watchdog_hz).as_nanos() as u64,
            sync: PoseSync::new(),
            target: None,
            hand: None,
            arm: None,
            seq: 0,
            last_step_ns: 0,
            last_pose_target: None,
            offered_target: None,
            seen_moving: false,
            initial: None,
            announced: None,
            gripper_pending: false,
            grasp: None,
            sent_target_seq: u64::MAX,
            unreachable: None,
            reach: ReachCheck::default(),
            face: None,
            spec: None,
        })
    }

    /// A grasp spec arrived. Taken in plane-and-edge mode when it is consistent and
    /// the servo has not yet started toward another one (a new spec while the arm
    /// moves would turn the move into a different one unseen); `Ok(false)`: the spec
    /// already being made, again.
    pub fn on_spec(&mut self, s: &messages::GraspSpec) -> Result<bool, SpecRefused> {
        let TargetSource::GraspSpec { grasp_depth } = self.cfg.target else {
            return Err(SpecRefused::NotInSpecMode);
        };
        if s.cancel != 0 && matches!(self.servo.phase(), Phase::Converged | Phase::Failed) {
            // The run is over: nothing to stop, and its outcome stands.
            return Ok(false);
        }
        if s.cancel != 0 {
            // The grasp under way ends here: the arm holds, the next spec starts anew.
            let had = self.face.take().is_some();
            self.spec = None;
            self.servo = Servo::new(*self.servo.config()).map_err(|e| SpecRefused::Invalid {
                seq: s.seq,
                why: e.to_string(),
            })?;
            self.announced = None;
            self.last_pose_target = None;
            self.offered_target = None;
            self.gripper_pending = false;
            return Ok(had);
        }
        if self.face.is_some_and(|f| f.seq == s.seq) {
            return Ok(false);
        }
        let goal = FaceGoal::from_spec(s, &self.cfg.hand_in_tool, grasp_depth)?;
        if let Some(f) = self.face
            && matches!(self.servo.phase(), Phase::Converged | Phase::Failed)
        {
            return Err(SpecRefused::Finished {
                seq: s.seq,
                current: f.seq,
            });
        }
        if let Some(f) = self.face
            && self.announced.is_some_and(|p| p != Phase::Acquire)
        {
            return Err(SpecRefused::Busy {
                seq: s.seq,
                current: f.seq,
            });
        }
        self.face = Some(goal);
        self.spec = Some(*s);
        Ok(true)
    }

    /// The spec the servo acts on (plane-and-edge mode).
    pub fn spec(&self) -> Option<&messages::GraspSpec> {
        self.spec.as_ref()
    }

    fn spec_mode(&self) -> bool {
        matches!(self.cfg.target, TargetSource::GraspSpec { .. })
    }

    /// The newest object and hand poses read on one wake-up; true when the frame they
    /// complete warrants a step (one step per frame, on both of its poses; open loop
    /// never looks at the hand, so it steps on the object alone).
    pub fn on_poses(&mut self, object: Option<Pose3d>, hand: Option<Pose3d>) -> bool {
        // A specified face is the target: the object's trackers, if any run, are not.
        let object = object.filter(|_| !self.spec_mode());
        if let Some(h) = hand.as_ref().and_then(tracked).filter(|h| !h.lost) {
            self.base_yaw.on_seen(h.stamp_ns, h.pose.position);
        }
        let mut read = [(0, object), (1, hand)];
        // Oldest frame first: an object pose of frame N+1 read together with the
        // hand's of N must not count N's hand as late.
        read.sort_by_key(|(_, p)| p.map(|p| p.stamp.seq));
        let mut step = false;
        for (k, p) in read {
            let Some(p) = p else { continue };
            let seq = p.stamp.seq;
            *(if k == 0 {
                &mut self.target
            } else {
                &mut self.hand
            }) = Some(p);
            step |= if self.open_loop_only {
                k == 0
            } else {
                self.sync.arrived(k, seq)
            };
        }
        step
    }

    /// The newest arm state read (None: nothing new). An arm state alone does not
    /// warrant a step: it comes at 200 Hz.
    pub fn on_arm(&mut self, s: Option<ArmState>) {
        self.arm = s.or(self.arm);
        if let Some(a) = &s {
            self.reach.on_arm(a);
            let hand = arm_pose(a) * nalgebra::Point3::from(self.cfg.hand_in_tool);
            self.base_yaw.on_arm(a.time_ns, hand);
        }
        if let Some(a) = self.arm
            && a.motion == ArmMotion::Unreachable.code()
            && a.pose_target_seq == self.sent_target_seq
            && !self.open_loop_only
        {
            self.unreachable.get_or_insert(
                Unreachability::from_code(a.unreachable).unwrap_or(Unreachability::Stalled),
            );
        }
        if self
            .arm
            .is_some_and(|s| s.motion == ArmMotion::MovingToTarget.code())
        {
            self.seen_moving = true;
        }
    }

    /// Whether a watchdog tick at `now_ns` steps: only when poses have stopped driving
    /// the steps (stale poses then give a zero command). A watchdog, not a second clock.
    /// Due a full period after the last step, so it never steps between two frames'
    /// poses (a step on poses already stepped on would count toward convergence twice).
    /// A tick a hair early does not count, so the zero command can come up to two
    /// periods after the poses went stale; the arm does not wait for it: each command
    /// is valid only until its poses go stale ([`ServoStage::valid_for`]).
    pub fn watchdog_due(&self, now_ns: u64) -> bool {
        now_ns.saturating_sub(self.last_step_ns) >= self.watchdog_ns
    }

    /// How long a velocity command stepped at `now_ns` may drive the arm: the config's
    /// `command_valid_ms`, cut to when the oldest pose it was computed from goes stale
    /// (its capture + `pose_deadline_ms`). So the arm stops by itself within the pose
    /// deadline when the poses stop, whether or not the watchdog's zero command gets
    /// there (a stalled link, a killed bridge: measured 202-230 ms after the last fresh
    /// pose with the full 150 ms validity, against the 200 ms deadline).
    fn valid_for(&self, now_ns: u64, phase: Phase) -> u64 {
        let deadline = self.servo.config().pose_deadline_ns;
        let captures = [
            self.target.as_ref().map(|t| t.stamp.capture_ns),
            self.hand
                .as_ref()
                .filter(|_| phase == Phase::GraspPreparation)
                .map(|h| h.stamp.capture_ns),
        ];
        let stale_at = captures
            .into_iter()
            .flatten()
            .map(|c| c.saturating_add(deadline))
            .min();
        stale_at.map_or(self.cfg.command_valid_ns, |t| {
            t.saturating_sub(now_ns).min(self.cfg.command_valid_ns)
        })
    }

    /// The watchdog's period.
    pub fn watchdog_period(&self) -> Duration {
        Duration::from_nanos(self.watchdog_ns)
    }

    /// One step at `now_ns`; `received_ns`: when this step's poses were in hand (none
    /// for a watchdog step).
    pub fn step(&mut self, now_ns: u64, received_ns: Option<u64>) -> Step {
        self.last_step_ns = now_ns;
        // Only this step's target may be acknowledged.
        self.offered_target = None;
        let face = self.face;
        let (input, grasp) = self.input(now_ns);
        let roll_goal = input.roll_goal;
        // Waiting for a spec is not a run yet: the servo's timeout starts with it.
        let mut out = if self.spec_mode() && face.is_none() {
            servo::StepOutput {
                phase: Phase::Acquire,
                command: ServoCommand::Zero {
                    reason: servo::ZeroReason::NoTarget,
                },
                law: None,
                dwell: 0,
                roll_error: None,
            }
        } else {
            self.servo.step(&input)
        };
        let (checking, check_target) = self.check_reach(grasp, roll_goal, &out, now_ns);
        if checking {
            out.command = ServoCommand::Zero {
                reason: servo::ZeroReason::NoTarget,
            };
        }
        if self.unreachable.is_some() {
            out.command = ServoCommand::Zero {
                reason: servo::ZeroReason::NoTarget,
            };
        }
        // After the arm refused the grasp, the zero commands are the end of the run,
        // not a hold on lost poses.
        let hold = if self.unreachable.is_some() || checking {
            None
        } else {
            self.holds.observe(&out.command, now_ns)
        };
        let phase_changed = (self.announced != Some(out.phase)).then_some(out.phase);
        self.announced = Some(out.phase);
        let (stamp, mut stages) = match &self.hand {
            Some(h) if out.phase == Phase::GraspPreparation => (h.stamp, h.stages),
            _ => self
                .target
                .as_ref()
                .map(|t| (t.stamp, t.stages))
                .unwrap_or((Stamp::default(), StageTimes::default())),
        };
        // Every command carries the servo's times, so capture → command is measured
        // whatever the phase (the profile counts each frame once).
        if let Some(t) = received_ns {
            stages.set_received(Stage::Servo, t);
        }
        let seq = self.seq;
        let zero = ArmVelocityCommand {
            stamp,
            stages,
            seq,
            valid_for_ns: self.cfg.command_valid_ns,
            ..Default::default()
        };
        let mut outcome = ServoOutcome::Running;
        if self.unreachable.is_some() {
            outcome = ServoOutcome::Unreachable;
        }
        if self.open_loop_only
            && self.last_pose_target.is_some()
            && self.seen_moving
            && self.arm.is_some_and(|s| {
                s.motion == ArmMotion::Reached.code() || s.motion == ArmMotion::Unreachable.code()
            })
        {
            outcome = ServoOutcome::Reached;
        }
        let (mut velocity, mut pose_target, mut closing) = (None, check_target, false);
        match out.command {
            ServoCommand::PoseTarget(p) => {
                // The servo plans where the hand's centre goes; the arm moves its tool
                // centre point, which sits `hand_in_tool` away from it.
                let p = p * Translation3::from(-self.cfg.hand_in_tool);
                if self.last_pose_target != Some(p) {
                    self.offered_target = Some((p, seq));
                    let q = p.rotation;
                    pose_target = Some(ArmPoseTarget {
                        stamp,
                        seq,
                        position: p.translation.vector.into(),
                        orientation: [q.i, q.j, q.k, q.w],
                        max_linear_speed: REACH_LINEAR_SPEED,
                        max_angular_speed: REACH_ANGULAR_SPEED,
                        // The arm checks the final approach from the safe offset too.
                        approach: grasp
                            .map(|g| g.approach)
                            .or(face.map(|f| f.approach()))
                            .map_or([0.0; 3], |a| {
                                (a.into_inner() * self.servo.config().safe_offset.distance).into()
                            }),
                        ..ArmPoseTarget::default()
                    });
                }
            }
            ServoCommand::Velocity(t) => {
                velocity = Some(ArmVelocityCommand {
                    linear: t.linear.into(),
                    angular: t.angular.into(),
                    valid_for_ns: self.valid_for(now_ns, out.phase),
                    // Roll about the hand's own axis does not matter to eq. 1-2; a
                    // specified edge or a lying target's axis sets it.
                    free_axis: out
                        .law
                        .filter(|_| roll_goal.is_none())
                        .map(|l| l.hand_axis.into_inner().into())
                        .unwrap_or([0.0; 3]),
                    ..zero
                });
                self.last_pose_target = None;
            }
            ServoCommand::Zero { .. } => {
                // The zero command also ends an open-loop move in progress: the reach
                // target is sent again once the poses are fresh.
                self.last_pose_target = None;
                velocity = Some(zero);
            }
            ServoCommand::CloseGripper => {
                self.gripper_pending = true;
                closing = true;
                velocity = Some(zero);
            }
            ServoCommand::Done(o) => {
                outcome = match o {
                    Outcome::Converged => ServoOutcome::Converged,
                    Outcome::Timeout { .. } => ServoOutcome::Timeout,
                };
                velocity = Some(zero);
            }
        }
        let gripper = self.gripper_pending.then_some(GripperCommand {
            seq,
            time_ns: now_ns,
            close: 1,
            _pad: 0,
        });
        let status = self.status(&out, now_ns, stamp, outcome);
        self.seq += 1;
        Step {
            out,
            phase_changed,
            hold,
            velocity,
            pose_target,
            gripper,
            closing,
            status,
        }
    }

    /// The step's report: phase, outcome, the law's error and θu (and the first ones,
    /// at the start of grasp preparation), dwell, holds.
    fn status(
        &mut self,
        out: &StepOutput,
        now_ns: u64,
        stamp: Stamp,
        outcome: ServoOutcome,
    ) -> ServoStatus {
        let seq = self.seq;
        if let Some(l) = &out.law
            && self.initial.is_none()
        {
            self.initial = Some((l.theta.to_degrees(), l.u.into()));
        }
        let (theta, u, err) = out
            .law
            .map(|l| (l.theta.to_degrees(), l.u.into(), l.position_error.norm()))
            .unwrap_or((f64::NAN, [f64::NAN; 3], f64::NAN));
        ServoStatus {
            seq,
            time_ns: now_ns,
            stamp,
            phase: phase_code(out.phase).code(),
            outcome: outcome.code(),
            position_error_m: err,
            theta_deg: theta,
            u,
            initial_theta_deg: self.initial.map_or(f64::NAN, |i| i.0),
            initial_u: self.initial.map_or([f64::NAN; 3], |i| i.1),
            goal_offset: match (self.grasp, self.face) {
                (_, Some(f)) => (f.hand_goal - f.midpoint).into(),
                (Some(g), None) => (g.goal.position - g.target).into(),
                (None, None) => [f64::NAN; 3],
            },
            goal_axis: match (self.grasp, self.face) {
                (_, Some(f)) => f.normal.into_inner().into(),
                (Some(g), None) => g.goal.axis.into_inner().into(),
                (None, None) => [f64::NAN; 3],
            },
            grasp_class: self.grasp.map_or(0, |g| g.class.code()),
            unreachable: self.unreachable.map_or(0, |u| u.code()),
            dwell: out.dwell,
            holds: u32::try_from(self.holds.faults()).unwrap_or(u32::MAX),
            spec_seq: self.face.map_or(0, |f| f.seq + 1),
            base_yaw_deg: self.base_yaw.estimate().map_or(f64::NAN, f64::to_degrees),
        }
    }

    /// The step's pose target went out: it is not offered again until it changes, and
    /// the arm must report moving toward it before a "reached" counts.
    pub fn pose_target_sent(&mut self) {
        if let Some((p, seq)) = self.offered_target.take() {
            self.last_pose_target = Some(p);
            self.seen_moving = false;
            self.sent_target_seq = seq;
        }
    }

    /// Whether this step holds the arm while the arm is asked (or has not yet
    /// answered) whether it can make `grasp`, and the check-only pose target to send.
    /// Open loop is not checked here: its one pose target is the grasp, and the arm
    /// checks that itself. Without an arm state (a replay) there is no one to ask.
    fn check_reach(
        &mut self,
        grasp: Option<Grasp>,
        roll: Option<Unit<Vector3<f64>>>,
        out: &StepOutput,
        now_ns: u64,
    ) -> (bool, Option<ArmPoseTarget>) {
        let driving = matches!(
            out.command,
            ServoCommand::Velocity(_) | ServoCommand::PoseTarget(_)
        );
        let Some(g) = grasp else {
            return (false, None);
        };
        if self.open_loop_only || self.unreachable.is_some() || !driving {
            return (false, None);
        }
        // No arm state yet (the first poses can come before it): nothing can be asked,
        // and nothing may be driven unasked. Measured: seed 23 scene 70 drove unasked
        // to a side the arm stalls on, and ended unreachable with the other side
        // untried.
        let Some(arm) = self.arm else {
            return (true, None);
        };
        match self.reach.verdict(&g, now_ns) {
            Verdict::Go => (false, None),
            Verdict::Waiting => (true, None),
            Verdict::TryOtherSide => {
                // The next step plans the other side, and asks about it.
                self.reach.refuse_side();
                (true, None)
            }
            Verdict::Unreachable(u) => {
                self.unreachable = Some(u);
                (true, None)
            }
            Verdict::Ask => {
                let ee = arm_pose(&arm);
                let reach =
                    self.servo
                        .reach_pose_rolled(&g.goal, Some(&ee), Some(g.approach), roll)
                        * Translation3::from(-self.cfg.hand_in_tool);
                let distance = self.servo.config().safe_offset.distance;
                let q = reach.rotation;
                self.reach.asked(self.seq, now_ns, g);
                (
                    true,
                    Some(ArmPoseTarget {
                        seq: self.seq,
                        position: reach.translation.vector.into(),
                        orientation: [q.i, q.j, q.k, q.w],
                        max_linear_speed: REACH_LINEAR_SPEED,
                        max_angular_speed: REACH_ANGULAR_SPEED,
                        approach: (g.approach.into_inner() * distance).into(),
                        // Without a roll goal the closed loop leaves the roll about
                        // the hand's axis free.
                        free_axis: if roll.is_some() {
                            [0.0; 3]
                        } else {
                            g.goal.axis.into_inner().into()
                        },
                        check_only: 1,
                        ..ArmPoseTarget::default()
                    }),
                )
            }
        }
    }

    /// The gripper command went out.
    pub fn gripper_sent(&mut self) {
        self.gripper_pending = false;
    }

    /// Steps taken so far.
    pub fn steps(&self) -> u64 {
        self.seq
    }

    /// Steps taken on a frame with one of its poses missing.
    pub fn unpaired_steps(&self) -> u64 {
        self.sync.unpaired_steps()
    }

    pub fn holds(&self) -> &Holds {
        &self.holds
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests;
