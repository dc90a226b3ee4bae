//! Before the servo drives the arm toward a grasp, the arm checks that it can make
//! the move: from where it is to the reach pose, then on along the final approach to
//! the grasp (a check-only pose target; the arm answers in its state). A refused side
//! of a standing or leaning object is replaced by the other side once; a refused
//! grasp with no other side ends the run as unreachable.

use messages::{ArmState, Unreachability};
use nalgebra::{Unit, Vector3};
use servo::grasp::{Grasp, GraspClass};

/// A grasp whose goal has moved this far from the one checked is checked again (m).
pub(super) const RECHECK_MOVED_M: f64 = 0.05;
/// A check unanswered this long is asked again (a lost send, a restarted arm).
pub(super) const CHECK_RETRY_NS: u64 = 1_000_000_000;

#[derive(Debug, Clone, Copy)]
struct Asked {
    seq: u64,
    at_ns: u64,
    grasp: Grasp,
    answer: Option<Unreachability>,
}

/// What the servo may do about the grasp it is making.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Verdict {
    /// Ask the arm (a new grasp, a moved one, or an unanswered check).
    Ask,
    /// Asked, no answer yet: hold the arm.
    Waiting,
    /// The arm can make it.
    Go,
    /// The arm cannot: try the other side of the object.
    TryOtherSide,
    /// The arm cannot, and there is no other grasp to try.
    Unreachable(Unreachability),
}

#[derive(Debug, Default)]
pub(super) struct ReachCheck {
    asked: Option<Asked>,
    /// The side of a standing or leaning object the arm refused (the other is taken).
    refused_side: Option<Unit<Vector3<f64>>>,
}

fn side_of(g: &Grasp) -> Unit<Vector3<f64>> {
    -g.approach
}

impl ReachCheck {
    /// The side to take instead of the rule's, once the arm has refused one.
    pub(super) fn forced_side(&self) -> Option<Unit<Vector3<f64>>> {
        self.refused_side.map(|s| -s)
    }

    /// What to do about grasp `g` at `now_ns`.
    pub(super) fn verdict(&self, g: &Grasp, now_ns: u64) -> Verdict {
        let Some(a) = self.asked else {
            return Verdict::Ask;
        };
        let same = a.grasp.class == g.class
            && side_of(&a.grasp).dot(&side_of(g)) > 0.5
            && (a.grasp.goal.position - g.goal.position).norm() <= RECHECK_MOVED_M;
        match a.answer {
            _ if !same => Verdict::Ask,
            None if now_ns.saturating_sub(a.at_ns) >= CHECK_RETRY_NS => Verdict::Ask,
            None => Verdict::Waiting,
            Some(Unreachability::None) => Verdict::Go,
            Some(_) if g.class != GraspClass::Lying && self.refused_side.is_none() => {
                Verdict::TryOtherSide
            }
            Some(u) => Verdict::Unreachable(u),
        }
    }

    /// A check of `g` went out as pose target `seq`.
    pub(super) fn asked(&mut self, seq: u64, now_ns: u64, g: Grasp) {
        self.asked = Some(Asked {
            seq,
            at_ns: now_ns,
            grasp: g,
            answer: None,
        });
    }

    /// The arm's answer, when this state carries the one to the check out.
    pub(super) fn on_arm(&mut self, s: &ArmState) {
        if let Some(a) = &mut self.asked
            && a.answer.is_none()
            && s.checked_seq == a.seq
        {
            a.answer = Some(Unreachability::from_code(s.check).unwrap_or(Unreachability::Stalled));
        }
    }

    /// The side checked last was refused: take the other one from now on.
    pub(super) fn refuse_side(&mut self) {
        if let Some(a) = self.asked {
            self.refused_side = Some(side_of(&a.grasp));
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use nalgebra::Point3;
    use servo::law::AxisPose;

    fn grasp(class: GraspClass, x: f64, side_x: f64) -> Grasp {
        Grasp {
            class,
            target: Point3::origin(),
            goal: AxisPose {
                position: Point3::new(x, 0.0, 0.0),
                axis: Vector3::z_axis(),
            },
            approach: Unit::new_normalize(Vector3::new(-side_x, 0.0, 0.0)),
        }
    }

    fn answer(seq: u64, u: Unreachability) -> ArmState {
        ArmState {
            checked_seq: seq,
            check: u.code(),
            ..ArmState::default()
        }
    }

    #[test]
    fn a_grasp_is_driven_only_once_the_arm_has_said_it_can_make_it() {
        let mut c = ReachCheck::default();
        let g = grasp(GraspClass::Upright, 0.0, 1.0);
        assert_eq!(c.verdict(&g, 0), Verdict::Ask);
        c.asked(7, 0, g);
        assert_eq!(c.verdict(&g, 1), Verdict::Waiting);
        // Another check's answer is not this one's.
        c.on_arm(&answer(6, Unreachability::None));
        assert_eq!(c.verdict(&g, 2), Verdict::Waiting);
        c.on_arm(&answer(7, Unreachability::None));
        assert_eq!(c.verdict(&g, 3), Verdict::Go);
        // A goal moved by a few cm is still the grasp checked; one moved further is not.
        assert_eq!(
            c.verdict(&grasp(GraspClass::Upright, 0.04, 1.0), 4),
            Verdict::Go
        );
        assert_eq!(
            c.verdict(&grasp(GraspClass::Upright, 0.06, 1.0), 4),
            Verdict::Ask
        );
        assert_eq!(
            c.verdict(&grasp(GraspClass::Leaning, 0.0, 1.0), 4),
            Verdict::Ask
        );
    }

    #[test]
    fn an_unanswered_check_is_asked_again() {
        let mut c = ReachCheck::default();
        let g = grasp(GraspClass::Upright, 0.0, 1.0);
        c.asked(1, 0, g);
        assert_eq!(c.verdict(&g, CHECK_RETRY_NS - 1), Verdict::Waiting);
        assert_eq!(c.verdict(&g, CHECK_RETRY_NS), Verdict::Ask);
    }

    #[test]
    fn a_refused_side_is_swapped_once_then_the_grasp_is_unreachable() {
        let mut c = ReachCheck::default();
        let g = grasp(GraspClass::Leaning, 0.0, 1.0);
        c.asked(1, 0, g);
        c.on_arm(&answer(1, Unreachability::Stalled));
        assert_eq!(c.verdict(&g, 1), Verdict::TryOtherSide);
        c.refuse_side();
        assert_eq!(c.forced_side().unwrap().x, -1.0);
        let other = grasp(GraspClass::Leaning, -0.14, -1.0);
        assert_eq!(c.verdict(&other, 2), Verdict::Ask);
        c.asked(2, 2, other);
        c.on_arm(&answer(2, Unreachability::OutOfReach));
        assert_eq!(
            c.verdict(&other, 3),
            Verdict::Unreachable(Unreachability::OutOfReach)
        );
        // A lying object has one grasp: refused, it is unreachable at once.
        let mut c = ReachCheck::default();
        let l = grasp(GraspClass::Lying, 0.0, 1.0);
        c.asked(1, 0, l);
        c.on_arm(&answer(1, Unreachability::Stalled));
        assert_eq!(
            c.verdict(&l, 1),
            Verdict::Unreachable(Unreachability::Stalled)
        );
    }
}
