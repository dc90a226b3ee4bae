//! When the servo steps: once per frame, when the object's and the hand's poses of that
//! frame are both in.
//!
//! The two poses of a frame are two messages on two topics, and they need not come
//! together: the reconstructor announces what it could solve on each wake-up, and a
//! target whose tracks came later follows on the next. Stepping on each arrival would
//! compute eq. 1–2 once from the new pose of one target and the previous frame's pose
//! of the other (a frame of hand motion, 33 ms at 30 Hz, inside the error) and send two
//! commands per frame. Poses read together go in oldest frame first. A pose
//! whose partner does not come is not held for long: when one target is two or more
//! frames ahead of the other, the other has missed a frame, and the servo steps on
//! what it has. The servo's watchdog steps when no pose arrives at all.

use crate::reconstruct::pairing::RESTART_GAP;

/// The target a pose is of: 0 = object, 1 = hand.
pub type Target = usize;

#[derive(Debug, Default, Clone)]
pub struct PoseSync {
    newest: [Option<u64>; 2],
    unpaired_steps: u64,
}

impl PoseSync {
    pub fn new() -> Self {
        Self::default()
    }

    /// A pose of `target` for frame `seq` arrived; true = step now.
    pub fn arrived(&mut self, target: Target, seq: u64) -> bool {
        // This target's own numbering went far back: its source started again, so
        // what the other target last reported belongs to the old numbering.
        if self.newest[target].is_some_and(|p| seq + RESTART_GAP < p) {
            self.newest = [None, None];
        }
        self.newest[target] = Some(seq);
        let Some(o) = self.newest[1 - target] else {
            // The other target has not reported (yet, or since a restart).
            return true;
        };
        if o == seq {
            return true;
        }
        if o > seq {
            // A late pose of a frame the other target has passed (or the other's
            // source restarted first: its own next pose resets the numbering).
            return false;
        }
        if seq - o == 1 {
            // The usual case: the other pose of this frame is on its way.
            return false;
        }
        // The other target missed at least one whole frame: step on what is there.
        self.unpaired_steps += 1;
        true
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
        assert!(s.arrived(OBJ, 3), "the hand is a whole frame behind: step");
        assert_eq!(s.unpaired_steps(), 1);
        assert!(s.arrived(HAND, 3), "frame 3 pairs again");
        // Hand poses stop altogether: the object's still drive a step per frame.
        for f in 4..10 {
            assert_eq!(s.arrived(OBJ, f), f > 4, "frame {f}");
        }
    }

    #[test]
    fn a_late_pose_of_an_older_frame_does_not_step() {
        let mut s = PoseSync::new();
        assert!(s.arrived(OBJ, 1));
        assert!(s.arrived(HAND, 1));
        assert!(!s.arrived(OBJ, 2));
        assert!(!s.arrived(HAND, 1), "a repeat of frame 1");
        assert!(s.arrived(HAND, 2));
        assert!(!s.arrived(HAND, 3));
        assert!(
            !s.arrived(OBJ, 2),
            "late: frame 3's object pose is still awaited"
        );
        assert!(s.arrived(OBJ, 3));
    }

    #[test]
    fn a_restarted_source_pairs_again() {
        let mut s = PoseSync::new();
        assert!(s.arrived(OBJ, 5000));
        assert!(s.arrived(HAND, 5000));
        // The camera restarted: numbers begin again from 0.
        assert!(s.arrived(OBJ, 0), "the hand's old numbering is forgotten");
        assert!(s.arrived(HAND, 0));
        assert!(!s.arrived(HAND, 1));
        assert!(s.arrived(OBJ, 1));
    }

    #[test]
    fn a_restart_with_the_hand_gone_keeps_stepping() {
        let mut s = PoseSync::new();
        assert!(s.arrived(OBJ, 4999));
        assert!(s.arrived(HAND, 4999));
        assert!(s.arrived(OBJ, 5001), "hand a frame behind and more");
        assert!(s.arrived(OBJ, 0));
        for f in 1..5 {
            assert!(s.arrived(OBJ, f), "frame {f}: no hand since the restart");
        }
    }
}
