//! What one servo step runs on: this step's target (the tracked object, or a specified
//! face), the grasp the rule makes of it, the hand with its axis fused with the arm's,
//! and the fingers' roll goal.

use super::ServoStage;
use crate::servo_io::{arm_pose, tracked};
use nalgebra::{Unit, Vector3};
use servo::grasp::{CLASS_MARGIN, Grasp, GraspClass, plan_keeping, plan_on_side};
use servo::{ServoInput, TrackedPose};

impl ServoStage {
    /// The servo machine's input at `now_ns`, and the grasp planned for the target (none
    /// for a lost target or a specified face).
    pub(super) fn input(&mut self, now_ns: u64) -> (ServoInput, Option<Grasp>) {
        let face = self.face;
        let target = if self.spec_mode() {
            face.map(|f| f.tracked(now_ns))
        } else {
            self.target.as_ref().and_then(tracked)
        };
        let grasp = target
            .filter(|t| !t.lost && face.is_none())
            .map(|t| self.grasp_for(&t));
        // The fingers' line at the goal: across a specified edge, or across a lying
        // target's axis.
        let roll_goal = match face {
            Some(f) => match f.closing {
                Some(c) => Some(self.base_yaw.to_believed(&c)),
                // A round face: the fingers stay as they are about the normal (the
                // reach still points the hand into the face, not away from it).
                None => self.arm.as_ref().and_then(|a| {
                    let x = arm_pose(a).rotation * self.servo.config().closing_in_ee.into_inner();
                    let n = f.normal.into_inner();
                    Unit::try_new(x - n * n.dot(&x), 1e-6)
                }),
            },
            None => self.lying_roll(grasp.as_ref(), target.as_ref()),
        };
        let input = ServoInput {
            now_ns,
            // The machine drives the hand to the grasp rule's goal of this step's
            // target (a lost target: the machine holds).
            // The class (even "lying", whose goal axis is the support normal) was
            // chosen from the target's axis, so the goal is as uncertain as that axis.
            target: target.map(|t| match grasp {
                Some(g) => TrackedPose { pose: g.goal, ..t },
                None => t,
            }),
            approach: grasp.map(|g| g.approach).or(face.map(|f| f.approach())),
            // Open loop: the hand is never "seen", so the servo stays in reach
            // preparation (configured with no safe distance: straight to the goal).
            hand: if self.open_loop_only {
                None
            } else {
                self.hand
                    .as_ref()
                    .and_then(tracked)
                    .map(|h| self.with_arm_axis(h))
            },
            arm_ee: self.arm.as_ref().map(arm_pose),
            roll_goal,
        };
        (input, grasp)
    }

    /// The hand's pose with its axis fused with the arm's (`[hand.arm_axis]`), when
    /// the arm reported within the pose deadline of the hand's capture.
    pub(super) fn with_arm_axis(&self, h: TrackedPose) -> TrackedPose {
        let deadline = self.servo.config().pose_deadline_ns;
        let (Some(prior), Some(arm)) = (self.cfg.arm_axis, self.arm.as_ref()) else {
            return h;
        };
        if h.lost || arm.time_ns.abs_diff(h.stamp_ns) > deadline {
            return h;
        }
        let kinematic = arm_pose(arm).rotation * self.servo.config().hand_axis_in_ee;
        let f = prior.fuse(&h.pose.axis, h.axis_std, &kinematic);
        TrackedPose {
            pose: servo::AxisPose {
                axis: f.axis,
                ..h.pose
            },
            axis_std: f.std,
            ..h
        }
    }

    /// A lying target is taken from above with the fingers closing across its axis
    /// (level, perpendicular to it; of the line's two senses the one nearer the
    /// fingers now), in the arm's believed frame. `None` for any other grasp: beside a
    /// standing or leaning object the roll about the hand's axis is left free.
    pub(super) fn lying_roll(
        &self,
        grasp: Option<&Grasp>,
        target: Option<&TrackedPose>,
    ) -> Option<Unit<Vector3<f64>>> {
        let (g, t) = (grasp?, target?);
        if g.class != GraspClass::Lying {
            return None;
        }
        let up = self.cfg.grasp.support.normal;
        let across = Unit::try_new(up.cross(&t.pose.axis), 1e-6)?;
        let fingers = self
            .arm
            .as_ref()
            .map(|a| arm_pose(a).rotation * self.servo.config().closing_in_ee);
        let across = match fingers {
            Some(f) if f.dot(&across) < 0.0 => -across,
            _ => across,
        };
        Some(self.base_yaw.to_believed(&across))
    }

    /// The grasp for this step's target: the class chosen before is kept while the
    /// estimate stays admissible for it, and so is the side.
    pub(super) fn grasp_for(&mut self, t: &TrackedPose) -> Grasp {
        let rule = &self.cfg.grasp;
        let class = match self.grasp {
            Some(g)
                if rule
                    .admissible(&t.pose.axis, CLASS_MARGIN)
                    .contains(&g.class) =>
            {
                g.class
            }
            _ => rule.classify(&t.pose.axis),
        };
        // Near a tie between the object's two sides, the side chosen before is kept.
        let keep = self
            .grasp
            .filter(|g| g.class == class && class != GraspClass::Lying)
            .map(|g| -g.approach);
        let g = match self.reach.forced_side() {
            // The arm refused the rule's side: the other one.
            Some(side) if class != GraspClass::Lying => plan_on_side(&t.pose, rule, class, side),
            _ => plan_keeping(&t.pose, rule, class, keep),
        };
        self.grasp = Some(g);
        g
    }
}
