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
    /// The markers' centres in the tool frame (m): one dot, or a grid plate's dots in
    /// a fixed order ([`grid`]).
    pub tool_from_markers: Vec<Vector3<f64>>,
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
    /// head at `joints`, and each marker's pixel in it (in the plan's order) if found.
    Marker {
        camera: usize,
        capture_ns: u64,
        joints: [f64; 4],
        pixels: &'a [Option<Point2<f64>>],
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
    /// Markers a camera did not find (one per marker and point).
    pub not_seen: [usize; 2],
}

/// One camera's frame at a point: the head's joints and each marker's pixel if found.
type Frame = ([f64; 4], Vec<Option<Point2<f64>>>);

pub struct Rig {
    plan: RigPlan,
    station: usize,
    point: usize,
    phase: Phase,
    seq: u64,
    arm: Option<ArmState>,
    frames: [Option<Frame>; 2],
    pub sightings: Vec<Sighting>,
    /// Per sighting: the point it was taken at (of those sighted, from 0) and its
    /// marker's index.
    pub taken: Vec<(u32, u32)>,
    pub counts: RigCounts,
}

/// `points` reordered into a short tour (nearest next, from the one nearest `from`):
/// the arm's time goes into moving, so the plan visits neighbours in turn.
pub fn tour(points: &[Point3<f64>], from: &Point3<f64>) -> Vec<Point3<f64>> {
    let mut left: Vec<Point3<f64>> = points.to_vec();
    let mut out = Vec::with_capacity(left.len());
    let mut at = *from;
    while !left.is_empty() {
        let (i, _) = left
            .iter()
            .enumerate()
            .map(|(i, p)| (i, (p - at).norm_squared()))
            .fold((0, f64::INFINITY), |b, c| if c.1 < b.1 { c } else { b });
        at = left.swap_remove(i);
        out.push(at);
    }
    out
}

/// Which found dot is which marker: `predicted` are the markers' pixels where the
/// design head and the arm's report put them (off by the head's and the base's errors,
/// tens of pixels, but nearly the same for every dot of a plate), `found` the dots seen
/// in the window. The offset is the one that lines up the most dots within `radius`
/// (a third of the dots' spacing: the plate's turn and scale errors are far smaller);
/// each marker then takes the dot nearest it after the offset, if that dot is nearest
/// to it in turn. A tie between offsets (a whole row hidden, a plate shifted by its own
/// pitch fits as well) gives nothing: a wrong pairing would poison the solve.
pub fn match_dots(
    predicted: &[Point2<f64>],
    found: &[Point2<f64>],
    radius: f64,
) -> Vec<Option<Point2<f64>>> {
    // Plain coordinates: this runs on every sighting frame, and nalgebra's generic
    // code is slow in the debug builds the system tests run.
    let p: Vec<(f64, f64)> = predicted.iter().map(|q| (q.x, q.y)).collect();
    let f: Vec<(f64, f64)> = found.iter().map(|q| (q.x, q.y)).collect();
    let d2 = |a: (f64, f64), b: (f64, f64)| (a.0 - b.0).powi(2) + (a.1 - b.1).powi(2);
    let nearest = |set: &[(f64, f64)], q: (f64, f64)| {
        (0..set.len()).min_by(|&a, &b| d2(set[a], q).total_cmp(&d2(set[b], q)))
    };
    let r2 = radius * radius;
    // Each marker's dot under offset t: the nearest within the radius whose own
    // nearest marker it is.
    let pairs = |t: (f64, f64)| -> Vec<Option<usize>> {
        let moved: Vec<(f64, f64)> = p.iter().map(|q| (q.0 + t.0, q.1 + t.1)).collect();
        (0..moved.len())
            .map(|k| {
                let i = nearest(&f, moved[k])?;
                (d2(f[i], moved[k]) <= r2 && nearest(&moved, f[i]) == Some(k)).then_some(i)
            })
            .collect()
    };
    let mut best: Option<(usize, (f64, f64))> = None;
    let mut tied = false;
    for fj in &f {
        for pk in &p {
            let t = (fj.0 - pk.0, fj.1 - pk.1);
            let n = pairs(t).iter().flatten().count();
            match best {
                Some((b, bt)) if n == b && d2(t, bt) > r2 => tied = true,
                Some((b, _)) if n <= b => {}
                _ => {
                    best = Some((n, t));
                    tied = false;
                }
            }
        }
    }
    let Some((_, t)) = best.filter(|_| !tied) else {
        return vec![None; predicted.len()];
    };
    // The offset refined to the mean over the pairs, then the pairs taken again.
    let matched: Vec<(usize, usize)> = pairs(t)
        .iter()
        .enumerate()
        .filter_map(|(k, i)| i.map(|i| (k, i)))
        .collect();
    let n = matched.len().max(1) as f64;
    let t = matched.iter().fold((0.0, 0.0), |a, &(k, i)| {
        (a.0 + (f[i].0 - p[k].0) / n, a.1 + (f[i].1 - p[k].1) / n)
    });
    pairs(t).into_iter().map(|i| i.map(|i| found[i])).collect()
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
            taken: Vec::new(),
            counts: RigCounts::default(),
        }
    }

    pub fn done(&self) -> bool {
        self.phase == Phase::Done
    }

    /// The rig takes the marker's pixels from the next frames (the service need not
    /// search frames otherwise).
    pub fn wants_frames(&self) -> bool {
        matches!(self.phase, Phase::Sight { .. })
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
                    pixels,
                } = input
                    && camera < 2
                    && capture_ns >= after
                    && self.frames[camera].is_none()
                {
                    self.frames[camera] = Some((joints, pixels.to_vec()));
                }
                if self.frames.iter().all(Option::is_some)
                    && let [Some(l), Some(r)] = std::mem::take(&mut self.frames)
                {
                    self.record(l, r);
                    self.next_point(now)
                } else {
                    None
                }
            }
        }
    }

    fn record(&mut self, l: Frame, r: Frame) {
        let Some(a) = self.arm else { return };
        let point = self.counts.points as u32;
        self.counts.points += 1;
        let base_from_world = self.plan.believed_base.inverse();
        for (k, m) in self.plan.tool_from_markers.iter().enumerate() {
            let px = [l.1.get(k).copied().flatten(), r.1.get(k).copied().flatten()];
            for (c, seen) in px.iter().enumerate() {
                if seen.is_none() {
                    self.counts.not_seen[c] += 1;
                }
            }
            if px.iter().any(Option::is_some) {
                self.sightings.push(Sighting {
                    joints: l.0,
                    marker: base_from_world * reported_marker(&a, m),
                    pixels: px,
                });
                self.taken.push((point, k as u32));
            }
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
mod tests;
