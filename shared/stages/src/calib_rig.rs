//! The calibration rig's procedure (interactive-grasp paper §3.1), pure: at each head
//! pose of a plan, move the arm's marker through a set of points, and at each point,
//! once the arm has arrived and settled, take the marker's pixel in the next frame of
//! each camera with the head's joints and the marker where the arm says it is. The
//! service feeds it the bus's messages and sends what it asks for; the sightings go to
//! `grasp calibrate`'s solve.

use geometry::rng::XorShift64;
use messages::{ArmMotion, ArmState, HeadState};
use nalgebra::{Isometry3, Point2, Point3, Translation3, UnitQuaternion, Vector3};

/// One marker sighting (the solve's input): head joints `[lp, lt, rp, rt]` (rad), the
/// marker in the arm's base frame (m), its pixel in each camera where found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigSighting {
    pub joints: [f64; 4],
    pub marker_in_base: Point3<f64>,
    pub pixels: [Option<Point2<f64>>; 2],
}

/// What the rig does.
#[derive(Debug, Clone, PartialEq)]
pub struct RigPlan {
    /// Per head pose: its joints (rad) and the marker points (world, as the arm
    /// believes it) visited there.
    pub stations: Vec<([f64; 4], Vec<Point3<f64>>)>,
    /// The tool's orientation at every point (the marker facing the head).
    pub tool_orientation: UnitQuaternion<f64>,
    /// The marker's centre in the tool frame (m).
    pub tool_from_marker: Vector3<f64>,
    /// The base pose the arm reports its tool through (its believed `world_from_base`).
    pub believed_base: Isometry3<f64>,
    /// After the arm reports arrival, wait this long before taking frames.
    pub settle_ns: u64,
    /// A move (head or arm) not done in this long is given up (the point skipped).
    pub move_timeout_ns: u64,
}

/// The rig asks for these.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RigCommand {
    Head([f64; 4]),
    /// A pose target for the tool (world, believed), with its sequence number.
    Arm {
        seq: u64,
        position: Point3<f64>,
        orientation: UnitQuaternion<f64>,
    },
}

/// What the rig hears.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RigInput<'a> {
    Tick,
    Head(&'a HeadState),
    Arm(&'a ArmState),
    /// A frame of camera `camera` (0 left, 1 right) captured at `capture_ns` with the
    /// head at `joints`, and the marker's pixel in it if found.
    Marker {
        camera: usize,
        capture_ns: u64,
        joints: [f64; 4],
        pixel: Option<Point2<f64>>,
    },
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    Start,
    Head { since: u64 },
    Arm { seq: u64, since: u64 },
    Settle { until: u64 },
    Sight { after: u64 },
    Done,
}

/// How the rig went.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RigCounts {
    pub points: usize,
    pub unreachable: usize,
    pub timed_out: usize,
    /// Points where a camera did not find the marker.
    pub not_seen: [usize; 2],
}

/// One camera's frame at a point: the head's joints and the marker's pixel if found.
type Frame = ([f64; 4], Option<Point2<f64>>);

pub struct Rig {
    plan: RigPlan,
    station: usize,
    point: usize,
    phase: Phase,
    seq: u64,
    arm: Option<ArmState>,
    frames: [Option<Frame>; 2],
    pub sightings: Vec<RigSighting>,
    pub counts: RigCounts,
}

/// Joints within this of the commanded ones (rad) count as there.
const AT_POSE: f64 = 0.2 * std::f64::consts::PI / 180.0;

impl Rig {
    pub fn new(plan: RigPlan, first_seq: u64) -> Rig {
        Rig {
            plan,
            station: 0,
            point: 0,
            phase: Phase::Start,
            seq: first_seq,
            arm: None,
            frames: [None, None],
            sightings: Vec::new(),
            counts: RigCounts::default(),
        }
    }

    pub fn done(&self) -> bool {
        self.phase == Phase::Done
    }

    /// Progress: points visited and the plan's total.
    pub fn progress(&self) -> (usize, usize) {
        let total = self.plan.stations.iter().map(|s| s.1.len()).sum();
        (
            self.counts.points + self.counts.unreachable + self.counts.timed_out,
            total,
        )
    }

    /// One input at `now`; the command to send, if any.
    pub fn step(&mut self, now: u64, input: RigInput<'_>) -> Option<RigCommand> {
        if let RigInput::Arm(a) = input {
            self.arm = Some(*a);
        }
        match self.phase {
            Phase::Done => None,
            Phase::Start => self.start_station(now),
            Phase::Head { since } => {
                let target = self.plan.stations.get(self.station)?.0;
                let there = matches!(input, RigInput::Head(h) if h.moving == 0
                    && (0..4).all(|i| (h.joints[i] - target[i]).abs() < AT_POSE));
                if there {
                    self.start_point(now)
                } else if now.saturating_sub(since) > self.plan.move_timeout_ns {
                    // The head never got there: the station is skipped.
                    let n = self.plan.stations[self.station].1.len();
                    self.counts.timed_out += n;
                    self.next_station(now)
                } else {
                    None
                }
            }
            Phase::Arm { seq, since } => {
                let motion = self
                    .arm
                    .filter(|a| a.pose_target_seq == seq)
                    .map(|a| ArmMotion::from_code(a.motion).ok());
                match motion {
                    Some(Some(ArmMotion::Reached)) => {
                        self.phase = Phase::Settle {
                            until: now + self.plan.settle_ns,
                        };
                        None
                    }
                    Some(Some(ArmMotion::Unreachable)) => {
                        self.counts.unreachable += 1;
                        self.next_point(now)
                    }
                    _ if now.saturating_sub(since) > self.plan.move_timeout_ns => {
                        self.counts.timed_out += 1;
                        self.next_point(now)
                    }
                    _ => None,
                }
            }
            Phase::Settle { until } => {
                if now >= until {
                    self.phase = Phase::Sight { after: now };
                    self.frames = [None, None];
                }
                None
            }
            Phase::Sight { after } => {
                if let RigInput::Marker {
                    camera,
                    capture_ns,
                    joints,
                    pixel,
                } = input
                    && camera < 2
                    && capture_ns >= after
                    && self.frames[camera].is_none()
                {
                    self.frames[camera] = Some((joints, pixel));
                }
                let [Some(l), Some(r)] = self.frames else {
                    return None;
                };
                self.record(l, r);
                self.next_point(now)
            }
        }
    }

    fn record(&mut self, l: Frame, r: Frame) {
        let Some(a) = self.arm else { return };
        let world_from_tool = Isometry3::from_parts(
            Translation3::from(Vector3::from(a.tcp_position)),
            UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                a.tcp_orientation[3],
                a.tcp_orientation[0],
                a.tcp_orientation[1],
                a.tcp_orientation[2],
            )),
        );
        let marker = self.plan.believed_base.inverse()
            * world_from_tool
            * Point3::from(self.plan.tool_from_marker);
        for (c, seen) in [l.1, r.1].iter().enumerate() {
            if seen.is_none() {
                self.counts.not_seen[c] += 1;
            }
        }
        self.counts.points += 1;
        if l.1.is_some() || r.1.is_some() {
            self.sightings.push(RigSighting {
                joints: l.0,
                marker_in_base: marker,
                pixels: [l.1, r.1],
            });
        }
    }

    fn start_station(&mut self, now: u64) -> Option<RigCommand> {
        let Some((joints, _)) = self.plan.stations.get(self.station) else {
            self.phase = Phase::Done;
            return None;
        };
        self.phase = Phase::Head { since: now };
        Some(RigCommand::Head(*joints))
    }

    fn next_station(&mut self, now: u64) -> Option<RigCommand> {
        self.station += 1;
        self.point = 0;
        self.start_station(now)
    }

    fn start_point(&mut self, now: u64) -> Option<RigCommand> {
        let Some(p) = self.plan.stations[self.station].1.get(self.point).copied() else {
            return self.next_station(now);
        };
        self.seq += 1;
        self.phase = Phase::Arm {
            seq: self.seq,
            since: now,
        };
        Some(RigCommand::Arm {
            seq: self.seq,
            position: p,
            orientation: self.plan.tool_orientation,
        })
    }

    fn next_point(&mut self, now: u64) -> Option<RigCommand> {
        self.point += 1;
        self.start_point(now)
    }
}

/// `per_station` points drawn uniformly in the box `centre ± half` around each
/// station's fixation point (same seed, same points).
pub fn sample_points(
    centres: &[Point3<f64>],
    half: Vector3<f64>,
    per_station: usize,
    seed: u64,
) -> Vec<Vec<Point3<f64>>> {
    let mut rng = XorShift64::new(seed);
    centres
        .iter()
        .map(|c| {
            (0..per_station)
                .map(|_| {
                    c + Vector3::new(
                        rng.range(-half.x, half.x),
                        rng.range(-half.y, half.y),
                        rng.range(-half.z, half.z),
                    )
                })
                .collect()
        })
        .collect()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn plan() -> RigPlan {
        let centres = [Point3::new(0.0, 1.2, -0.1), Point3::new(0.2, 1.3, -0.2)];
        let points = sample_points(&centres, Vector3::new(0.1, 0.1, 0.05), 3, 1);
        RigPlan {
            stations: vec![
                ([0.1, -0.3, 0.0, -0.3], points[0].clone()),
                ([0.2, -0.4, 0.1, -0.4], points[1].clone()),
            ],
            tool_orientation: UnitQuaternion::identity(),
            tool_from_marker: Vector3::new(0.0, 0.0, 0.05),
            believed_base: Isometry3::translation(0.28, 1.6, -0.35),
            settle_ns: 200 * MS,
            move_timeout_ns: 5_000 * MS,
        }
    }

    /// Drives the rig against an arm that reaches every target but those in
    /// `refuses` (by sequence) and cameras that see the marker, stepping 10 ms a tick.
    fn drive(rig: &mut Rig, refuses: &[u64]) -> u64 {
        let mut now = 0u64;
        let mut head = HeadState {
            joint_count: 4,
            ..HeadState::default()
        };
        let mut arm = ArmState {
            pose_target_seq: u64::MAX,
            ..ArmState::default()
        };
        let mut cmd = rig.step(now, RigInput::Tick);
        for _ in 0..10_000 {
            now += 10 * MS;
            match cmd.take() {
                Some(RigCommand::Head(j)) => head.joints[..4].copy_from_slice(&j),
                Some(RigCommand::Arm { seq, position, .. }) => {
                    arm.pose_target_seq = seq;
                    let reached = !refuses.contains(&seq);
                    arm.motion = if reached {
                        ArmMotion::Reached
                    } else {
                        ArmMotion::Unreachable
                    }
                    .code();
                    arm.tcp_position = position.coords.into();
                    arm.tcp_orientation = [0.0, 0.0, 0.0, 1.0];
                }
                None => {}
            }
            if rig.done() {
                break;
            }
            let mut joints = [0.0; 4];
            joints.copy_from_slice(&head.joints[..4]);
            for input in [
                RigInput::Head(&head),
                RigInput::Arm(&arm),
                RigInput::Marker {
                    camera: 0,
                    capture_ns: now,
                    joints,
                    pixel: Some(Point2::new(300.0, 200.0)),
                },
                RigInput::Marker {
                    camera: 1,
                    capture_ns: now,
                    joints,
                    pixel: Some(Point2::new(280.0, 200.0)),
                },
                RigInput::Tick,
            ] {
                if let Some(c) = rig.step(now, input) {
                    cmd = Some(c);
                }
            }
        }
        now
    }

    #[test]
    fn every_point_of_every_station_is_sighted_after_the_arm_settles() {
        let p = plan();
        let mut rig = Rig::new(p.clone(), 100);
        let took = drive(&mut rig, &[]);
        assert!(rig.done());
        assert_eq!(rig.sightings.len(), 6);
        assert_eq!(rig.progress(), (6, 6));
        // Each sighting: the station's joints, the marker where the arm said its tool
        // was (in the base frame), both pixels.
        let s = rig.sightings[4];
        assert_eq!(s.joints, p.stations[1].0);
        let want = p.believed_base.inverse() * (p.stations[1].1[1] + p.tool_from_marker);
        assert!(
            (s.marker_in_base - want).norm() < 1e-12,
            "{} {}",
            s.marker_in_base,
            want
        );
        assert!(s.pixels.iter().all(Option::is_some));
        // At least the settling time per point.
        assert!(took >= 6 * p.settle_ns, "{took}");
    }

    #[test]
    fn refused_points_are_skipped_and_counted() {
        let mut rig = Rig::new(plan(), 100);
        drive(&mut rig, &[102, 105]);
        assert!(rig.done());
        assert_eq!(rig.sightings.len(), 4);
        assert_eq!(rig.counts.unreachable, 2);
    }

    #[test]
    fn a_frame_from_before_the_settle_is_not_taken() {
        let mut rig = Rig::new(plan(), 0);
        let mut head = HeadState {
            joint_count: 4,
            ..HeadState::default()
        };
        let Some(RigCommand::Head(j)) = rig.step(0, RigInput::Tick) else {
            panic!()
        };
        head.joints[..4].copy_from_slice(&j);
        let Some(RigCommand::Arm { seq, .. }) = rig.step(1, RigInput::Head(&head)) else {
            panic!()
        };
        let arm = ArmState {
            pose_target_seq: seq,
            motion: ArmMotion::Reached.code(),
            ..ArmState::default()
        };
        assert_eq!(rig.step(2, RigInput::Arm(&arm)), None);
        let early = RigInput::Marker {
            camera: 0,
            capture_ns: 3,
            joints: j,
            pixel: Some(Point2::new(1.0, 1.0)),
        };
        rig.step(3, early);
        rig.step(300 * MS, RigInput::Tick);
        // Frames of before the settle's end do not count; later ones do.
        rig.step(
            301 * MS,
            RigInput::Marker {
                camera: 0,
                capture_ns: 100 * MS,
                joints: j,
                pixel: None,
            },
        );
        rig.step(
            302 * MS,
            RigInput::Marker {
                camera: 1,
                capture_ns: 100 * MS,
                joints: j,
                pixel: None,
            },
        );
        assert!(rig.sightings.is_empty() && rig.counts.points == 0);
        rig.step(
            303 * MS,
            RigInput::Marker {
                camera: 0,
                capture_ns: 302 * MS,
                joints: j,
                pixel: Some(Point2::new(5.0, 6.0)),
            },
        );
        let next = rig.step(
            304 * MS,
            RigInput::Marker {
                camera: 1,
                capture_ns: 303 * MS,
                joints: j,
                pixel: None,
            },
        );
        assert_eq!(rig.sightings.len(), 1);
        assert_eq!(rig.sightings[0].pixels[0], Some(Point2::new(5.0, 6.0)));
        assert_eq!(rig.counts.not_seen, [0, 1]);
        assert!(
            matches!(next, Some(RigCommand::Arm { .. })),
            "on to the next point"
        );
    }
}
