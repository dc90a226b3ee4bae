//! What an operator hears of the servo's watchdog: when a hold begins, when it has
//! lasted long enough to be a stall, and when it ends — not every zero command between.
//!
//! The servo commands zero velocity on every step whose poses are lost or stale (a
//! paused or dead tracker or reconstructor, the target out of view). At 20–30 steps a
//! second that is too many lines to log, and none at all hides from the
//! bench why the arm stopped. A hold is one episode: from the first zero command after
//! the arm was last driven to the next command that drives it again.

use servo::{ServoCommand, ZeroReason};

/// A hold in progress.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Hold {
    /// Why its first zero command was sent.
    pub reason: ZeroReason,
    /// The arm had been driven before it began.
    pub after_motion: bool,
    pub since_ns: u64,
    /// Zero commands sent in it so far.
    pub steps: u64,
    /// Reported as [`HoldEvent::Prolonged`] already.
    pub prolonged: bool,
}

/// A change worth a log line.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HoldEvent {
    /// The arm is held. `after_motion`: it had been driven before, so this is a fault
    /// of the pipeline or a target lost from view, not the start of a run waiting for
    /// its first poses.
    Began {
        reason: ZeroReason,
        after_motion: bool,
    },
    /// A hold after motion has lasted `warn_after` (once per hold): more than a frame
    /// or two of a target lost from view, a stage has stalled.
    Prolonged { reason: ZeroReason, held_ns: u64 },
    /// The hold is over; `after_motion` as it began; `driven`: by a command that moves
    /// the arm again (else the servo finished or closes the gripper).
    Ended {
        reason: ZeroReason,
        after_motion: bool,
        driven: bool,
        held_ns: u64,
        steps: u64,
    },
}

#[derive(Debug, Clone)]
pub struct Holds {
    warn_after_ns: u64,
    current: Option<Hold>,
    moved: bool,
    /// Holds that began after the arm had moved.
    faults: u64,
    held_ns: u64,
}

impl Holds {
    /// `warn_after_ns`: how long a hold after motion lasts before it is
    /// [`HoldEvent::Prolonged`].
    pub fn new(warn_after_ns: u64) -> Self {
        Holds {
            warn_after_ns,
            current: None,
            moved: false,
            faults: 0,
            held_ns: 0,
        }
    }

    /// The command of the step at `now_ns`; returns what changed, if anything.
    pub fn observe(&mut self, command: &ServoCommand, now_ns: u64) -> Option<HoldEvent> {
        match (command, &mut self.current) {
            (ServoCommand::Zero { .. }, Some(h)) => {
                h.steps += 1;
                let held_ns = now_ns.saturating_sub(h.since_ns);
                if h.after_motion && !h.prolonged && held_ns >= self.warn_after_ns {
                    h.prolonged = true;
                    return Some(HoldEvent::Prolonged {
                        reason: h.reason,
                        held_ns,
                    });
                }
                None
            }
            (ServoCommand::Zero { reason }, None) => {
                self.current = Some(Hold {
                    reason: *reason,
                    after_motion: self.moved,
                    since_ns: now_ns,
                    steps: 1,
                    prolonged: false,
                });
                if self.moved {
                    self.faults += 1;
                }
                Some(HoldEvent::Began {
                    reason: *reason,
                    after_motion: self.moved,
                })
            }
            (_, current) => {
                let driven = matches!(
                    command,
                    ServoCommand::Velocity(_) | ServoCommand::PoseTarget(_)
                );
                self.moved |= driven;
                let h = current.take()?;
                let held_ns = now_ns.saturating_sub(h.since_ns);
                if h.after_motion {
                    self.held_ns += held_ns;
                }
                Some(HoldEvent::Ended {
                    reason: h.reason,
                    after_motion: h.after_motion,
                    driven,
                    held_ns,
                    steps: h.steps,
                })
            }
        }
    }

    pub fn current(&self) -> Option<Hold> {
        self.current
    }

    /// Holds that began after the arm had been driven: the run's faults.
    pub fn faults(&self) -> u64 {
        self.faults
    }

    /// Time spent in those of the faults that have ended.
    pub fn held_ns(&self) -> u64 {
        self.held_ns
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use servo::Twist;

    const MS: u64 = 1_000_000;

    fn zero(reason: ZeroReason) -> ServoCommand {
        ServoCommand::Zero { reason }
    }

    fn drive() -> ServoCommand {
        ServoCommand::Velocity(Twist::zero())
    }

    #[test]
    fn a_hold_is_one_episode_from_its_first_zero_to_the_next_drive() {
        let mut h = Holds::new(200 * MS);
        // Waiting for the first poses: a hold, but not a fault, however long.
        assert_eq!(
            h.observe(&zero(ZeroReason::NoTarget), 0),
            Some(HoldEvent::Began {
                reason: ZeroReason::NoTarget,
                after_motion: false
            })
        );
        assert_eq!(h.observe(&zero(ZeroReason::TargetLost), 50 * MS), None);
        assert_eq!(h.observe(&zero(ZeroReason::TargetLost), 99 * MS), None);
        assert_eq!(
            h.observe(&drive(), 100 * MS),
            Some(HoldEvent::Ended {
                reason: ZeroReason::NoTarget,
                after_motion: false,
                driven: true,
                held_ns: 100 * MS,
                steps: 3
            })
        );
        assert_eq!(h.faults(), 0);
        assert_eq!(h.observe(&drive(), 133 * MS), None);

        // A reconstructor paused mid-grasp: the poses go stale.
        let stale = ZeroReason::HandStale { age_ns: 210 * MS };
        assert_eq!(
            h.observe(&zero(stale), 400 * MS),
            Some(HoldEvent::Began {
                reason: stale,
                after_motion: true
            })
        );
        for k in 1..20 {
            let e = h.observe(&zero(stale), (400 + 50 * k) * MS);
            if k == 4 {
                // 200 ms into the hold: said once.
                assert_eq!(
                    e,
                    Some(HoldEvent::Prolonged {
                        reason: stale,
                        held_ns: 200 * MS
                    })
                );
            } else {
                assert_eq!(e, None, "step {k}");
            }
        }
        assert_eq!(h.current().map(|c| c.steps), Some(20));
        assert_eq!(
            h.observe(&ServoCommand::CloseGripper, 1500 * MS),
            Some(HoldEvent::Ended {
                reason: stale,
                after_motion: true,
                driven: false,
                held_ns: 1100 * MS,
                steps: 20
            })
        );
        assert_eq!((h.faults(), h.held_ns()), (1, 1100 * MS));
        assert_eq!(h.current(), None);
    }
}
