//! The bridge's logic between hosts, pure: the peer's clock offset from ping exchanges
//! (as NTP does), and the restamping of an imported message onto the local clock.
//!
//! CLOCK_MONOTONIC differs between hosts by an arbitrary offset, so a stamp from host B
//! means nothing on host A until the offset is known. Each ping carries the sender's
//! send time t1; the peer answers with its receive time t2 and its send time t3; the
//! answer arrives at t4. Then offset = ((t2 - t1) + (t3 - t4)) / 2 (peer minus local)
//! and the round-trip delay = (t4 - t1) - (t3 - t2); the true offset lies within
//! delay / 2 of the estimate, whatever the asymmetry. The estimate kept is the sample
//! with the least delay among the last [`WINDOW`].

use messages::{
    ArmPoseTarget, ArmState, ArmVelocityCommand, BridgeStatus, CalibPoint, EllipseTrack,
    FrameHeader, GraspSpec, GripperCommand, GroundTruth, HeadCommand, HeadState, Pose3d,
    ServoStatus, SimToolPose, StageTimes, Stamp,
};
use std::collections::VecDeque;

/// Ping exchanges the estimate is chosen from.
pub const WINDOW: usize = 16;

/// One ping exchange: t1, t4 on the local clock, t2, t3 on the peer's (ns).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Exchange {
    pub t1: u64,
    pub t2: u64,
    pub t3: u64,
    pub t4: u64,
}

/// The peer's clock against ours.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Offset {
    /// Peer clock minus local clock, ns.
    pub offset_ns: i64,
    /// The true offset is within this of `offset_ns` (half the round trip), ns.
    pub uncertainty_ns: u64,
    /// Exchanges seen so far.
    pub exchanges: u64,
}

/// The offset estimator: the least-delay exchange of the last [`WINDOW`].
#[derive(Debug, Clone, Default)]
pub struct ClockEstimator {
    recent: VecDeque<(i64, u64)>,
    exchanges: u64,
}

impl ClockEstimator {
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds an exchange; one whose times do not add up (an answer before its ping, a
    /// peer that held it longer than the round trip) is ignored and false returned.
    pub fn add(&mut self, e: Exchange) -> bool {
        let (t1, t2, t3, t4) = (
            i128::from(e.t1),
            i128::from(e.t2),
            i128::from(e.t3),
            i128::from(e.t4),
        );
        let delay = (t4 - t1) - (t3 - t2);
        if t4 < t1 || t3 < t2 || delay < 0 {
            return false;
        }
        let offset = ((t2 - t1) + (t3 - t4)) / 2;
        let (Ok(offset), Ok(delay)) = (i64::try_from(offset), u64::try_from(delay)) else {
            return false;
        };
        if self.recent.len() == WINDOW {
            self.recent.pop_front();
        }
        self.recent.push_back((offset, delay));
        self.exchanges += 1;
        true
    }

    /// None before the first exchange.
    pub fn estimate(&self) -> Option<Offset> {
        let &(offset_ns, delay) = self.recent.iter().min_by_key(|(_, d)| *d)?;
        Some(Offset {
            offset_ns,
            uncertainty_ns: delay.div_ceil(2),
            exchanges: self.exchanges,
        })
    }
}

/// A peer time (ns on its clock) on the local clock; 0 (no time) stays 0.
pub fn to_local(t: u64, offset_ns: i64) -> u64 {
    if t == 0 {
        return 0;
    }
    (i128::from(t) - i128::from(offset_ns)).clamp(1, i128::from(u64::MAX)) as u64
}

/// Moves every time a message carries from the peer's clock onto the local one.
pub trait Restamp {
    fn restamp(&mut self, offset_ns: i64);
}

fn stamp(s: &mut Stamp, o: i64) {
    s.capture_ns = to_local(s.capture_ns, o);
}

fn times(t: &mut StageTimes, o: i64) {
    for ns in &mut t.publish_ns {
        *ns = to_local(*ns, o);
    }
}

impl Restamp for FrameHeader {
    fn restamp(&mut self, o: i64) {
        self.capture_ns = to_local(self.capture_ns, o);
        self.publish_ns = to_local(self.publish_ns, o);
    }
}

impl Restamp for Stamp {
    fn restamp(&mut self, o: i64) {
        stamp(self, o);
    }
}

macro_rules! stamped {
    ($($t:ty),*) => {$(
        impl Restamp for $t {
            fn restamp(&mut self, o: i64) {
                stamp(&mut self.stamp, o);
                times(&mut self.stages, o);
            }
        }
    )*};
}
stamped!(EllipseTrack, Pose3d, ArmVelocityCommand);

impl Restamp for ArmPoseTarget {
    fn restamp(&mut self, o: i64) {
        stamp(&mut self.stamp, o);
    }
}

macro_rules! timed {
    ($($t:ty),*) => {$(
        impl Restamp for $t {
            fn restamp(&mut self, o: i64) {
                self.time_ns = to_local(self.time_ns, o);
            }
        }
    )*};
}
timed!(
    GripperCommand,
    ArmState,
    HeadCommand,
    HeadState,
    GroundTruth,
    SimToolPose,
    CalibPoint,
    BridgeStatus,
    GraspSpec
);

impl Restamp for ServoStatus {
    fn restamp(&mut self, o: i64) {
        self.time_ns = to_local(self.time_ns, o);
        stamp(&mut self.stamp, o);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A peer whose clock runs `offset` ahead, one-way delays `up` and `down`.
    fn exchange(t1: u64, offset: i64, up: u64, hold: u64, down: u64) -> Exchange {
        let t2 = (t1 as i64 + up as i64 + offset) as u64;
        let t3 = t2 + hold;
        Exchange {
            t1,
            t2,
            t3,
            t4: t1 + up + hold + down,
        }
    }

    #[test]
    fn the_offset_is_found_within_half_the_round_trip_and_the_quickest_exchange_wins() {
        let mut c = ClockEstimator::new();
        assert_eq!(c.estimate(), None);
        let offset = -3_600_000_000_000i64; // the peer booted an hour later
        // Asymmetric and slow exchanges, then a quick one.
        assert!(c.add(exchange(
            10_000_000_000_000,
            offset,
            900_000,
            20_000,
            100_000
        )));
        assert!(c.add(exchange(10_001_000_000_000, offset, 50_000, 10_000, 60_000)));
        assert!(c.add(exchange(
            10_002_000_000_000,
            offset,
            400_000,
            10_000,
            30_000
        )));
        let e = c.estimate().unwrap();
        assert_eq!(e.uncertainty_ns, 55_000);
        assert!((e.offset_ns - offset).unsigned_abs() <= e.uncertainty_ns);
        assert_eq!(e.offset_ns, offset - 5_000);
        assert_eq!(e.exchanges, 3);
        // Times that do not add up are ignored.
        assert!(!c.add(Exchange {
            t1: 10,
            t2: 5,
            t3: 4,
            t4: 20
        }));
        assert!(!c.add(Exchange {
            t1: 10,
            t2: 100,
            t3: 200,
            t4: 20
        }));
        assert_eq!(c.estimate().unwrap().exchanges, 3);
    }

    #[test]
    fn old_exchanges_leave_the_window() {
        let mut c = ClockEstimator::new();
        c.add(exchange(1_000_000, 7, 10, 0, 10));
        for i in 0..WINDOW as u64 {
            c.add(exchange(2_000_000 + i * 1000, 500, 100, 0, 100));
        }
        assert_eq!(c.estimate().unwrap().offset_ns, 500);
    }

    #[test]
    fn restamping_moves_every_time_and_keeps_unset_ones_unset() {
        let mut t = EllipseTrack::default();
        t.stamp.capture_ns = 5_000;
        t.stages.publish_ns[1] = 6_000;
        t.restamp(1_000);
        assert_eq!(t.stamp.capture_ns, 4_000);
        assert_eq!(t.stages.publish_ns[1], 5_000);
        assert_eq!(t.stages.publish_ns[0], 0);
        let mut f = FrameHeader {
            capture_ns: 100,
            publish_ns: 200,
            ..Default::default()
        };
        f.restamp(-50);
        assert_eq!((f.capture_ns, f.publish_ns), (150, 250));
        assert_eq!(
            to_local(10, 1_000),
            1,
            "a time before the local epoch clamps to 1"
        );
    }
}
