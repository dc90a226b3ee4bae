use super::*;
use nalgebra::Vector2;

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
        tool_from_markers: vec![Vector3::new(0.0, 0.0, 0.05)],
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
                pixels: &[Some(Point2::new(300.0, 200.0))],
            },
            RigInput::Marker {
                camera: 1,
                capture_ns: now,
                joints,
                pixels: &[Some(Point2::new(280.0, 200.0))],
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
    let want = p.believed_base.inverse() * (p.stations[1].1[1] + p.tool_from_markers[0]);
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
        pixels: &[Some(Point2::new(1.0, 1.0))],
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
            pixels: &[None],
        },
    );
    rig.step(
        302 * MS,
        RigInput::Marker {
            camera: 1,
            capture_ns: 100 * MS,
            joints: j,
            pixels: &[None],
        },
    );
    assert!(rig.sightings.is_empty() && rig.counts.points == 0);
    rig.step(
        303 * MS,
        RigInput::Marker {
            camera: 0,
            capture_ns: 302 * MS,
            joints: j,
            pixels: &[Some(Point2::new(5.0, 6.0))],
        },
    );
    let next = rig.step(
        304 * MS,
        RigInput::Marker {
            camera: 1,
            capture_ns: 303 * MS,
            joints: j,
            pixels: &[None],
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

#[test]
fn a_tour_visits_every_point_once_and_is_shorter_than_the_draw() {
    let mut rng = XorShift64::new(5);
    let pts: Vec<Point3<f64>> = (0..30)
        .map(|_| {
            Point3::new(
                rng.range(-0.3, 0.3),
                rng.range(1.0, 1.4),
                rng.range(-0.2, 0.2),
            )
        })
        .collect();
    let from = Point3::new(0.0, 1.2, 0.0);
    let t = tour(&pts, &from);
    assert_eq!(t.len(), pts.len());
    assert!(pts.iter().all(|p| t.contains(p)));
    let length = |v: &[Point3<f64>]| {
        (v[0] - from).norm() + v.windows(2).map(|w| (w[1] - w[0]).norm()).sum::<f64>()
    };
    assert!(
        length(&t) < 0.5 * length(&pts),
        "{} {}",
        length(&t),
        length(&pts)
    );
}

/// A 3 x 3 plate's predicted pixels, 20 px apart.
fn plate_pixels() -> Vec<Point2<f64>> {
    (0..9)
        .map(|i| Point2::new(100.0 + 20.0 * (i % 3) as f64, 200.0 + 20.0 * (i / 3) as f64))
        .collect()
}

#[test]
fn dots_are_matched_to_markers_through_a_large_common_offset() {
    let pred = plate_pixels();
    // Seen 45 px right and 30 px down of the prediction (more than the spacing),
    // turned a little, in a shuffled order, with a stray dot far off.
    let (c, s) = (3f64.to_radians().cos(), 3f64.to_radians().sin());
    let centre = Point2::new(120.0, 220.0);
    let seen: Vec<Point2<f64>> = pred
        .iter()
        .map(|p| {
            let d = p - centre;
            centre + Vector2::new(c * d.x - s * d.y, s * d.x + c * d.y) + Vector2::new(45.0, 30.0)
        })
        .collect();
    let mut found: Vec<Point2<f64>> = [4, 0, 8, 2, 6, 1, 3, 7, 5]
        .iter()
        .map(|&i| seen[i])
        .collect();
    found.push(Point2::new(400.0, 50.0));
    let m = match_dots(&pred, &found, 20.0 / 3.0);
    for (k, got) in m.iter().enumerate() {
        assert_eq!(*got, Some(seen[k]), "marker {k}");
    }
    // One dot hidden: the others still matched, the hidden one not.
    found.retain(|p| *p != seen[4]);
    let m = match_dots(&pred, &found, 20.0 / 3.0);
    assert_eq!(m[4], None);
    assert_eq!(m.iter().flatten().count(), 8);
}

#[test]
fn a_plate_that_fits_as_well_shifted_by_its_pitch_is_not_matched() {
    let pred = plate_pixels();
    // A whole column hidden: the two seen columns fit the left two as well as the
    // right two.
    let found: Vec<Point2<f64>> = pred
        .iter()
        .enumerate()
        .filter(|(i, _)| i % 3 != 2)
        .map(|(_, p)| p + Vector2::new(7.0, -4.0))
        .collect();
    let m = match_dots(&pred, &found, 20.0 / 3.0);
    assert!(m.iter().all(Option::is_none), "{m:?}");
    // A single marker and a single dot: matched; two dots: which one is unknown.
    let one = [Point2::new(10.0, 10.0)];
    assert_eq!(
        match_dots(&one, &[Point2::new(40.0, 5.0)], 5.0),
        vec![Some(Point2::new(40.0, 5.0))]
    );
    assert_eq!(
        match_dots(&one, &[Point2::new(40.0, 5.0), Point2::new(0.0, 50.0)], 5.0),
        vec![None]
    );
}
