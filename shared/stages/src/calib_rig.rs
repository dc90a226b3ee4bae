//! The calibration rig's procedure (interactive-grasp paper §3.1), pure: at each head
//! pose of a plan, move the arm's marker through a set of points, and at each point,
//! once the arm has arrived and settled, take the marker's pixel in the next frame of
//! each camera with the head's joints and the marker where the arm says it is. The
//! service feeds it the bus's messages and sends what it asks for; the sightings go to
//! `grasp calibrate`'s solve.

use calib::ptu::Sighting;
use geometry::rng::XorShift64;
use messages::{ArmMotion, ArmState, HeadState};
use nalgebra::{Isometry3, Point2, Point3, Translation3, UnitQuaternion, Vector3};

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
    pub sightings: Vec<Sighting>,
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
        let marker =
            self.plan.believed_base.inverse() * reported_marker(&a, &self.plan.tool_from_marker);
        for (c, seen) in [l.1, r.1].iter().enumerate() {
            if seen.is_none() {
                self.counts.not_seen[c] += 1;
            }
        }
        self.counts.points += 1;
        if l.1.is_some() || r.1.is_some() {
            self.sightings.push(Sighting {
                joints: l.0,
                marker,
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

/// Where the arm says the marker is (world, through its believed base): its reported
/// tool pose applied to the marker's place in the tool frame.
pub fn reported_marker(a: &ArmState, tool_from_marker: &Vector3<f64>) -> Point3<f64> {
    let o = a.tcp_orientation;
    let world_from_tool = Isometry3::from_parts(
        Translation3::from(Vector3::from(a.tcp_position)),
        UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(o[3], o[0], o[1], o[2])),
    );
    world_from_tool * Point3::from(*tool_from_marker)
}

/// Where the marker may be taken: above the table with a clearance, and between the
/// arm's inner and outer reach from its base.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Workspace {
    pub table_z: f64,
    pub clearance: f64,
    pub base: Point3<f64>,
    pub reach: (f64, f64),
}

impl Workspace {
    fn allows(&self, p: &Point3<f64>) -> bool {
        let d = (p - self.base).norm();
        p.z >= self.table_z + self.clearance && d >= self.reach.0 && d <= self.reach.1
    }
}

/// Up to `n` marker points for a head pose that image all over the left camera's
/// frame: a pixel uniform within `margin_px` of the edges and a depth (along the
/// optical axis) uniform in `depth`, kept where the right camera sees it too and the
/// workspace allows it (at most 200 tries a point). A calibration needs points across
/// the image (distortion and the principal point live at its edges), which a box
/// around the fixation point does not give.
pub fn image_points(
    head: &geometry::HeadModel,
    joints: &[f64; 4],
    n: usize,
    depth: (f64, f64),
    margin_px: f64,
    ws: &Workspace,
    rng: &mut XorShift64,
) -> Vec<Point3<f64>> {
    let (Ok(l), Ok(r)) = (
        head.view(geometry::CameraId::Left, joints),
        head.view(geometry::CameraId::Right, joints),
    ) else {
        return Vec::new();
    };
    let k = l.intrinsics;
    let (w, h) = (f64::from(k.width), f64::from(k.height));
    let inside = |p: Point2<f64>| {
        p.x >= margin_px
            && p.y >= margin_px
            && p.x <= w - 1.0 - margin_px
            && p.y <= h - 1.0 - margin_px
    };
    let mut out = Vec::with_capacity(n);
    for _ in 0..200 * n {
        if out.len() == n {
            break;
        }
        let px = Point2::new(
            rng.range(margin_px, w - 1.0 - margin_px),
            rng.range(margin_px, h - 1.0 - margin_px),
        );
        let z = rng.range(depth.0, depth.1);
        let ray = k.ray(&px).into_inner();
        let p = l.world_from_camera * Point3::from(ray * (z / ray.z));
        if ws.allows(&p) && r.project(&p).is_some_and(inside) {
            out.push(p);
        }
    }
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    /// `per_station` points drawn uniformly in the box `centre ± half` around each
    /// station's fixation point (same seed, same points).
    fn sample_points(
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
        assert!((s.marker - want).norm() < 1e-12, "{} {}", s.marker, want);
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

    #[test]
    fn image_points_cover_the_frame_in_both_cameras_above_the_table_and_in_reach() {
        let head = geometry::HeadModel::ptu_default();
        let c = Point3::new(0.1, 1.3, -0.15);
        let sol = head.fixate(&c, &[0.0; 4]).unwrap();
        let mut j = [0.0; 4];
        j.copy_from_slice(&sol.joints.as_slice()[..4]);
        let ws = Workspace {
            table_z: -0.35,
            clearance: 0.1,
            base: Point3::new(0.28, 1.6, -0.35),
            reach: (0.25, 0.75),
        };
        let mut rng = XorShift64::new(3);
        let pts = image_points(&head, &j, 40, (0.9, 1.5), 30.0, &ws, &mut rng);
        assert_eq!(pts.len(), 40);
        let l = head.view(geometry::CameraId::Left, &j).unwrap();
        let r = head.view(geometry::CameraId::Right, &j).unwrap();
        let (mut lo, mut hi) = (
            Point2::new(f64::MAX, f64::MAX),
            Point2::new(f64::MIN, f64::MIN),
        );
        for p in &pts {
            assert!(p.z >= -0.25 - 1e-9 && ((p - ws.base).norm() - 0.5).abs() <= 0.25 + 1e-9);
            let q = l.project(p).unwrap();
            assert!(r.project(p).is_some_and(|q| q.x >= 30.0 && q.x <= 609.0));
            (lo, hi) = (
                Point2::new(lo.x.min(q.x), lo.y.min(q.y)),
                Point2::new(hi.x.max(q.x), hi.y.max(q.y)),
            );
        }
        // Spread over most of the frame's width, not a patch around the centre.
        assert!(hi.x - lo.x > 350.0, "{lo} {hi}");
    }
}
