//! When the servo steps: once per frame, when the object's and the hand's poses of that
//! frame are both in.
//!
//! The reconstructor publishes the two poses of a frame separately, each as soon as its
//! two tracks are paired. Stepping on each arrival would compute eq. 1–2 once from the
//! new pose of one target and the previous frame's pose of the other (a frame of hand
//! motion, 33 ms at 30 Hz, inside the error) and send two commands per frame. A pose
//! whose partner does not come is not held forever: it is stepped on when the next
//! frame's pose of the same target supersedes it, at once when the other target has
//! never reported, and by the servo's watchdog tick in any case.

use crate::reconstruct::pairing::RESTART_GAP;

/// The target a pose is of: 0 = object, 1 = hand.
pub type Target = usize;

#[derive(Debug, Default, Clone)]
pub struct PoseSync {
    newest: [Option<u64>; 2],
    /// A pose waiting for its partner: (target, frame).
    waiting: Option<(Target, u64)>,
    unpaired_steps: u64,
}

impl PoseSync {
    pub fn new() -> Self {
        Self::default()
    }

    /// A pose of `target` for frame `seq` arrived; true = step now.
    pub fn arrived(&mut self, target: Target, seq: u64) -> bool {
        let other = self.newest[1 - target];
        self.newest[target] = Some(seq);
        let Some(o) = other else {
            // The other target has never reported: nothing to wait for.
            return true;
        };
        if o == seq {
            self.waiting = None;
            return true;
        }
        if o > seq && o - seq < RESTART_GAP {
            // A late pose of a frame the other target has passed: its partner is not
            // coming after it, and the other side waits for its own partner.
            return false;
        }
        // This target is ahead (or the source numbered again from zero): wait for the
        // other one's pose of this frame, unless a pose already waited a whole frame
        // in vain.
        let superseded = matches!(self.waiting, Some((t, s)) if t == target && s != seq);
        self.waiting = Some((target, seq));
        if superseded {
            self.unpaired_steps += 1;
        }
        superseded
    }

    /// The caller stepped for another reason (the watchdog tick): nothing waits now.
    pub fn stepped(&mut self) {
        if self.waiting.take().is_some() {
            self.unpaired_steps += 1;
        }
    }

    /// Steps taken on a pose whose partner had not come.
    pub fn unpaired_steps(&self) -> u64 {
        self.unpaired_steps
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    const OBJ: Target = 0;
    const HAND: Target = 1;

    #[test]
    fn steps_once_per_frame_whichever_pose_comes_first() {
        let mut s = PoseSync::new();
        assert!(s.arrived(OBJ, 1), "no hand yet: nothing to wait for");
        assert!(s.arrived(HAND, 1));
        for f in 2..50 {
            let (first, second) = if f % 3 == 0 { (HAND, OBJ) } else { (OBJ, HAND) };
            assert!(!s.arrived(first, f), "frame {f}: waits for its partner");
            assert!(s.arrived(second, f), "frame {f}: both in");
        }
        assert_eq!(s.unpaired_steps(), 0);
    }

    #[test]
    fn a_missing_partner_costs_one_frame_not_the_servo() {
        let mut s = PoseSync::new();
        assert!(s.arrived(OBJ, 1));
        assert!(s.arrived(HAND, 1));
        // The hand's pose of frame 2 never comes.
        assert!(!s.arrived(OBJ, 2));
        assert!(
            s.arrived(OBJ, 3),
            "frame 2 superseded: step on what is there"
        );
        assert_eq!(s.unpaired_steps(), 1);
        assert!(s.arrived(HAND, 3), "frame 3 pairs again");
        // Hand poses stop altogether: the object's still drive a step per frame.
        for f in 4..10 {
            let stepped = s.arrived(OBJ, f);
            assert_eq!(stepped, f > 4, "frame {f}");
        }
    }

    #[test]
    fn a_late_pose_of_an_older_frame_does_not_step() {
        let mut s = PoseSync::new();
        assert!(s.arrived(OBJ, 1));
        assert!(s.arrived(HAND, 1));
        assert!(!s.arrived(OBJ, 3));
        assert!(
            !s.arrived(HAND, 2),
            "late: frame 3's hand pose is still awaited"
        );
        assert!(s.arrived(HAND, 3));
    }

    #[test]
    fn the_watchdog_step_clears_the_wait() {
        let mut s = PoseSync::new();
        assert!(s.arrived(OBJ, 1));
        assert!(s.arrived(HAND, 1));
        assert!(!s.arrived(HAND, 2));
        s.stepped();
        assert_eq!(s.unpaired_steps(), 1);
        assert!(!s.arrived(HAND, 3), "a fresh wait, not a superseded one");
        assert!(s.arrived(OBJ, 3));
    }

    #[test]
    fn a_restarted_source_pairs_again() {
        let mut s = PoseSync::new();
        assert!(s.arrived(OBJ, 5000));
        assert!(s.arrived(HAND, 5000));
        // The camera restarted: numbers begin again from 0.
        assert!(!s.arrived(OBJ, 0));
        assert!(s.arrived(HAND, 0));
        assert!(!s.arrived(HAND, 1));
        assert!(s.arrived(OBJ, 1));
    }
}
