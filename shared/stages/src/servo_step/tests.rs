use super::*;
use messages::PoseStatus;
use nalgebra::Vector3;
use servo::TrackedPose;

const MS: u64 = 1_000_000;

fn config() -> Config {
    crate::servo_config::parse(
        include_str!("../../../../config/servo.toml"),
        std::path::Path::new("config/servo.toml"),
    )
    .unwrap()
}

fn pose(seq: u64, capture_ns: u64, position: [f64; 3]) -> Pose3d {
    Pose3d {
        stamp: Stamp { seq, capture_ns },
        status: PoseStatus::Valid.code(),
        position,
        axis: [1.0, 0.0, 0.0],
        ..Pose3d::default()
    }
}

/// The arm at rest, its tool centre point at `p` and no rotation.
fn arm_at(p: [f64; 3], motion: ArmMotion) -> ArmState {
    ArmState {
        tcp_position: p,
        tcp_orientation: [0.0, 0.0, 0.0, 1.0],
        motion: motion.code(),
        pose_target_seq: u64::MAX,
        checked_seq: u64::MAX,
        ..ArmState::default()
    }
}

/// The arm's answer to the check `asked`.
fn answering(asked: &ArmPoseTarget, u: Unreachability) -> ArmState {
    ArmState {
        checked_seq: asked.seq,
        check: u.code(),
        ..arm_at([0.3, 0.0, 0.4], ArmMotion::Idle)
    }
}

fn spec_config() -> Config {
    let text = format!(
        "{}\n[target]\nfrom = \"grasp-spec\"\ngrasp_depth_m = 0.02\n",
        include_str!("../../../../config/servo.toml")
    );
    crate::servo_config::parse(&text, std::path::Path::new("servo.toml")).unwrap()
}

fn top_face(seq: u64) -> messages::GraspSpec {
    messages::GraspSpec {
        seq,
        corners: 4,
        edge: 1,
        normal_source: messages::NormalSource::Fitted.code(),
        midpoint: [0.1, 1.3, -0.29],
        normal: [0.0, 0.0, 1.0],
        closing: [0.0, 1.0, 0.0],
        ..messages::GraspSpec::default()
    }
}

fn open_loop() -> ServoStage {
    let o = Options {
        open_loop_only: true,
        ..Options::default()
    };
    ServoStage::new(config(), o).unwrap()
}

#[test]
fn a_frame_steps_once_both_of_its_poses_are_in() {
    let mut s = ServoStage::new(config(), Options::default()).unwrap();
    assert!(s.on_poses(
        Some(pose(1, MS, [0.5, 0.0, 0.0])),
        Some(pose(1, MS, [0.3, 0.0, 0.3]))
    ));
    // Frame 2's object pose alone: its hand pose is on its way.
    assert!(!s.on_poses(Some(pose(2, 2 * MS, [0.5, 0.0, 0.0])), None));
    assert!(s.on_poses(None, Some(pose(2, 2 * MS, [0.3, 0.0, 0.3]))));
    // Open loop never waits for the hand.
    let mut o = open_loop();
    assert!(o.on_poses(Some(pose(1, MS, [0.5, 0.0, 0.0])), None));
}

#[test]
fn the_reach_target_is_the_tool_centre_and_goes_out_once_acknowledged() {
    let cfg = config();
    let hand_in_tool = cfg.hand_in_tool;
    let mut s = ServoStage::new(cfg, Options::default()).unwrap();
    s.on_arm(Some(arm_at([0.3, 0.0, 0.4], ArmMotion::Idle)));
    // First the arm is asked whether it can make the grasp, and the arm held.
    s.on_poses(Some(pose(1, MS / 2, [0.5, 0.0, 0.0])), None);
    let q = s.step(MS, Some(MS));
    let check = q.pose_target.expect("a check");
    assert_eq!(check.check_only, 1);
    assert_eq!(q.phase_changed, Some(Phase::ReachPreparation));
    assert!(matches!(q.out.command, ServoCommand::Zero { .. }));
    assert!(q.hold.is_none(), "a check is not a hold on lost poses");
    s.pose_target_sent();
    s.on_arm(Some(answering(&check, Unreachability::None)));
    s.on_poses(Some(pose(1, MS, [0.5, 0.0, 0.0])), None);
    let a = s.step(2 * MS, Some(2 * MS));
    let t = a
        .pose_target
        .expect("reach preparation sends a pose target");
    assert_eq!(t.check_only, 0);
    assert!(a.velocity.is_none());
    // The target is the hand's centre moved by -hand_in_tool in the target's frame.
    let ServoCommand::PoseTarget(p) = a.out.command else {
        panic!("{:?}", a.out.command)
    };
    let tcp = p * Translation3::from(-hand_in_tool);
    assert_eq!(t.position, <[f64; 3]>::from(tcp.translation.vector));
    // Not acknowledged (the send failed): offered again with the next step.
    s.on_poses(Some(pose(2, 3 * MS, [0.5, 0.0, 0.0])), None);
    let b = s.step(4 * MS, Some(4 * MS));
    assert!(b.pose_target.is_some());
    assert_eq!(b.phase_changed, None);
    s.pose_target_sent();
    s.on_poses(Some(pose(3, 5 * MS, [0.5, 0.0, 0.0])), None);
    let c = s.step(6 * MS, Some(6 * MS));
    assert!(c.pose_target.is_none(), "the same target is not sent twice");
    assert_eq!([a.status.seq, b.status.seq, c.status.seq], [1, 2, 3]);
    // The reach target names where the hand goes on to, for the arm to check too.
    assert!(
        (Vector3::from(t.approach).norm() - s.servo.config().safe_offset.distance).abs() < 1e-9
    );
}

#[test]
fn stale_poses_hold_the_arm_with_a_zero_command_stamped_by_the_servo() {
    let mut s = ServoStage::new(config(), Options::default()).unwrap();
    s.on_poses(Some(pose(1, MS, [0.5, 0.0, 0.0])), None);
    s.step(2 * MS, Some(2 * MS));
    // Nothing new for a second: the watchdog steps, with no input time.
    let period = s.watchdog_period().as_nanos() as u64;
    assert!(!s.watchdog_due(2 * MS + period - 1));
    assert!(s.watchdog_due(2 * MS + period));
    let now = 1000 * MS;
    assert!(s.watchdog_due(now));
    let st = s.step(now, None);
    let v = st.velocity.expect("a hold is a zero velocity command");
    assert_eq!((v.linear, v.angular), ([0.0; 3], [0.0; 3]));
    assert!(matches!(st.out.command, ServoCommand::Zero { .. }));
    assert_eq!(v.stages.received(Stage::Servo), None);
    assert_eq!(v.valid_for_ns, 150 * MS);
    assert!(st.hold.is_some());
}

#[test]
fn the_gripper_command_is_offered_until_it_went_out() {
    let mut s = ServoStage::new(config(), Options::default()).unwrap();
    s.gripper_pending = true;
    let a = s.step(MS, None);
    assert_eq!(a.gripper.map(|g| (g.seq, g.close)), Some((0, 1)));
    let b = s.step(2 * MS, None);
    assert_eq!(
        b.gripper.map(|g| g.seq),
        Some(1),
        "again, with the new step"
    );
    s.gripper_sent();
    assert!(s.step(3 * MS, None).gripper.is_none());
}

#[test]
fn open_loop_reaches_only_after_the_arm_moved_toward_the_target_sent() {
    let mut s = open_loop();
    let reached = arm_at([0.3, 0.0, 0.4], ArmMotion::Reached);
    s.on_arm(Some(reached));
    s.on_poses(Some(pose(1, MS, [0.5, 0.0, 0.0])), None);
    let a = s.step(2 * MS, Some(2 * MS));
    assert!(a.pose_target.is_some());
    s.pose_target_sent();
    // "Reached" left over from before the target went out does not count.
    s.on_poses(Some(pose(2, 3 * MS, [0.5, 0.0, 0.0])), None);
    assert_eq!(
        s.step(4 * MS, Some(4 * MS)).status.outcome,
        ServoOutcome::Running.code()
    );
    s.on_arm(Some(arm_at([0.3, 0.0, 0.4], ArmMotion::MovingToTarget)));
    s.on_arm(Some(reached));
    s.on_poses(Some(pose(3, 5 * MS, [0.5, 0.0, 0.0])), None);
    assert_eq!(
        s.step(6 * MS, Some(6 * MS)).status.outcome,
        ServoOutcome::Reached.code()
    );
}

/// An upright target straight ahead, on the table: its grasp is beside it.
fn upright(seq: u64) -> Pose3d {
    Pose3d {
        axis: [0.0, 0.0, 1.0],
        ..pose(seq, seq * MS, [0.1, 1.3, -0.28])
    }
}

#[test]
fn a_refused_side_is_swapped_for_the_other_and_two_refusals_end_the_run_unreachable() {
    let mut s = ServoStage::new(config(), Options::default()).unwrap();
    s.on_arm(Some(arm_at([0.3, 1.2, 0.0], ArmMotion::Idle)));
    s.on_poses(Some(upright(1)), Some(pose(1, MS, [0.3, 1.2, -0.1])));
    let first = s.step(MS, Some(MS)).pose_target.expect("a check");
    s.pose_target_sent();
    s.on_arm(Some(answering(&first, Unreachability::Stalled)));
    // Refused: the next steps ask about the other side, holding the arm meanwhile.
    s.on_poses(Some(upright(2)), Some(pose(2, 2 * MS, [0.3, 1.2, -0.1])));
    let swap = s.step(2 * MS, Some(2 * MS));
    assert!(swap.pose_target.is_none());
    assert_eq!(swap.status.outcome, ServoOutcome::Running.code());
    s.on_poses(Some(upright(3)), Some(pose(3, 3 * MS, [0.3, 1.2, -0.1])));
    let second = s
        .step(3 * MS, Some(3 * MS))
        .pose_target
        .expect("a second check");
    s.pose_target_sent();
    let side = |t: &ArmPoseTarget| Vector3::from(t.approach).normalize();
    assert!(side(&first).dot(&side(&second)) < -0.99, "the other side");
    s.on_arm(Some(answering(&second, Unreachability::OutOfReach)));
    s.on_poses(Some(upright(4)), Some(pose(4, 4 * MS, [0.3, 1.2, -0.1])));
    let end = s.step(4 * MS, Some(4 * MS));
    assert_eq!(end.status.outcome, ServoOutcome::Unreachable.code());
    assert_eq!(end.status.unreachable, Unreachability::OutOfReach.code());
    let v = end.velocity.expect("zero");
    assert_eq!((v.linear, v.angular), ([0.0; 3], [0.0; 3]));
}

#[test]
fn a_velocity_command_is_valid_only_until_its_oldest_pose_goes_stale() {
    let mut s = ServoStage::new(config(), Options::default()).unwrap();
    // config/servo.toml: pose_deadline_ms = 200, command_valid_ms = 150.
    s.on_poses(
        Some(pose(1, 10 * MS, [0.5, 0.0, 0.0])),
        Some(pose(1, 40 * MS, [0.3, 0.0, 0.3])),
    );
    // Fresh poses: the configured validity.
    assert_eq!(s.valid_for(20 * MS, Phase::GraspPreparation), 150 * MS);
    // The target (captured at 10 ms) goes stale at 210 ms.
    assert_eq!(s.valid_for(130 * MS, Phase::GraspPreparation), 80 * MS);
    // Before grasp preparation the hand does not count; the target still does.
    assert_eq!(s.valid_for(130 * MS, Phase::ReachPreparation), 80 * MS);
    assert_eq!(s.valid_for(250 * MS, Phase::GraspPreparation), 0);
}

#[test]
fn a_grasp_spec_is_refused_by_a_servo_that_follows_its_trackers() {
    let mut s = ServoStage::new(config(), Options::default()).unwrap();
    assert_eq!(s.on_spec(&top_face(0)), Err(SpecRefused::NotInSpecMode));
}

#[test]
fn a_specified_face_is_approached_along_its_normal_with_the_fingers_across_its_edge() {
    let mut s = ServoStage::new(spec_config(), Options::default()).unwrap();
    s.on_arm(Some(arm_at([0.3, 1.5, 0.0], ArmMotion::Idle)));
    // No spec yet: the servo waits, and says it has none.
    let w = s.step(MS, None);
    assert!(matches!(w.out.command, ServoCommand::Zero { .. }));
    assert_eq!(w.status.spec_seq, 0);
    // An object pose from trackers that happen to run is not a target here.
    assert!(!s.on_poses(Some(pose(1, MS, [0.5, 0.0, 0.0])), None));
    let mut bad = top_face(7);
    bad.corners = 40;
    assert!(matches!(
        s.on_spec(&bad),
        Err(SpecRefused::Invalid { seq: 7, .. })
    ));
    assert_eq!(s.on_spec(&top_face(8)), Ok(true));
    assert_eq!(s.on_spec(&top_face(8)), Ok(false), "the same spec again");
    let a = s.step(2 * MS, None);
    assert_eq!(a.status.spec_seq, 9);
    let t = a.pose_target.expect("the open-loop move to the standoff");
    let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        t.orientation[3],
        t.orientation[0],
        t.orientation[1],
        t.orientation[2],
    ));
    // Tool z (the approach) down into the face, tool x (the fingers) along the
    // closing line.
    assert!((q * Vector3::z() - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-9);
    assert!((q * Vector3::x() - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-9);
    // The standoff: the tool centre 2 cm past the face plus the safe distance above.
    let safe = s.servo.config().safe_offset.distance;
    let want = [0.1, 1.3, -0.29 - 0.02 + safe];
    for (g, w) in t.position.iter().zip(want) {
        assert!((g - w).abs() < 1e-9, "{:?} vs {want:?}", t.position);
    }
    assert!((Vector3::from(t.approach) - Vector3::new(0.0, 0.0, -safe)).norm() < 1e-9);
    s.pose_target_sent();
    // Moving toward spec 8: another one is refused, the move goes on.
    assert_eq!(
        s.on_spec(&top_face(9)),
        Err(SpecRefused::Busy { seq: 9, current: 8 })
    );
    // The hand seen: the closed loop turns the fingers about the hand's axis only
    // through the arm's pose, so no free axis is left to the arm.
    let hand = Pose3d {
        axis: [0.0, 0.0, 1.0],
        ..pose(2, 3 * MS, [0.1, 1.3, -0.15])
    };
    assert!(s.on_poses(None, Some(hand)));
    let b = s.step(3 * MS + MS / 2, Some(3 * MS));
    let v = b.velocity.expect("a velocity in grasp preparation");
    assert_eq!(v.free_axis, [0.0; 3]);
    assert!(b.out.roll_error.is_some());
}

#[test]
fn a_cancel_drops_the_spec_holds_the_arm_and_lets_another_one_start() {
    let mut s = ServoStage::new(spec_config(), Options::default()).unwrap();
    s.on_arm(Some(arm_at([0.3, 1.5, 0.0], ArmMotion::Idle)));
    assert_eq!(s.on_spec(&top_face(1)), Ok(true));
    assert!(s.step(MS, None).pose_target.is_some());
    s.pose_target_sent();
    let cancel = messages::GraspSpec {
        seq: 2,
        cancel: 1,
        ..messages::GraspSpec::default()
    };
    assert_eq!(s.on_spec(&cancel), Ok(true));
    let held = s.step(2 * MS, None);
    assert!(matches!(held.out.command, ServoCommand::Zero { .. }));
    assert_eq!(held.velocity.map(|v| v.linear), Some([0.0; 3]));
    assert_eq!(held.status.spec_seq, 0);
    // Not "busy" any more: a new spec is taken and moved toward.
    assert_eq!(s.on_spec(&top_face(3)), Ok(true));
    assert!(s.step(3 * MS, None).pose_target.is_some());
}

#[test]
fn the_hands_axis_rests_on_the_arms_tilt_when_the_arm_reported_with_its_frame() {
    let seen = nalgebra::UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 5f64.to_radians())
        * Vector3::z_axis();
    let hand = TrackedPose {
        pose: servo::AxisPose {
            position: nalgebra::Point3::new(0.3, 1.2, -0.1),
            axis: seen,
        },
        stamp_ns: 100 * MS,
        lost: false,
        axis_std: 2f64.to_radians(),
    };
    let tilt = |h: &TrackedPose| h.pose.axis.angle(&Vector3::z_axis()).to_degrees();
    let mut s = ServoStage::new(config(), Options::default()).unwrap();
    // No arm state yet: the cameras' axis.
    assert!((tilt(&s.with_arm_axis(hand)) - 5.0).abs() < 1e-9);
    // The arm's tool z is the hand's axis, upright.
    s.on_arm(Some(ArmState {
        time_ns: 90 * MS,
        ..arm_at([0.3, 1.2, 0.0], ArmMotion::Idle)
    }));
    let fused = s.with_arm_axis(hand);
    assert!(tilt(&fused) < 0.3, "{}", tilt(&fused));
    assert!(fused.axis_std < 0.5f64.to_radians());
    // An arm report from long before the frame says nothing about it.
    let late = TrackedPose {
        stamp_ns: 900 * MS,
        ..hand
    };
    assert_eq!(s.with_arm_axis(late), late);
    // Without [hand.arm_axis] the servo uses the cameras' axis alone.
    let text = include_str!("../../../../config/servo.toml");
    let cut = text
        .find("[hand.arm_axis]")
        .expect("the shipped config fuses");
    let cfg = crate::servo_config::parse(&text[..cut], std::path::Path::new("s.toml")).unwrap();
    let mut s = ServoStage::new(cfg, Options::default()).unwrap();
    s.on_arm(Some(ArmState {
        time_ns: 90 * MS,
        ..arm_at([0.3, 1.2, 0.0], ArmMotion::Idle)
    }));
    assert!((tilt(&s.with_arm_axis(hand)) - 5.0).abs() < 1e-9);
}

#[test]
fn a_bad_arm_axis_spread_is_refused_naming_the_key() {
    let text = include_str!("../../../../config/servo.toml")
        .replace("tilt_std_deg = 0.5", "tilt_std_deg = -1.0");
    let e = crate::servo_config::parse(&text, std::path::Path::new("s.toml"))
        .err()
        .expect("refused");
    assert!(
        e.0.contains("s.toml: hand.arm_axis.tilt_std_deg = -1"),
        "{}",
        e.0
    );
}

#[test]
fn a_lying_target_is_reached_with_the_fingers_across_its_axis() {
    let mut s = ServoStage::new(config(), Options::default()).unwrap();
    s.on_arm(Some(arm_at([0.3, 1.2, 0.0], ArmMotion::Idle)));
    // Lying on the table, turned 30 deg from the baseline.
    let axis = nalgebra::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 30f64.to_radians())
        * Vector3::x();
    let lying = |seq: u64| Pose3d {
        axis: axis.into(),
        ..pose(seq, seq * MS, [0.1, 1.3, -0.33])
    };
    let fingers = |t: &ArmPoseTarget| {
        let q = t.orientation;
        let r = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            q[3], q[0], q[1], q[2],
        ));
        (r * Vector3::x(), r * Vector3::z())
    };
    s.on_poses(Some(lying(1)), None);
    let check = s.step(MS, Some(MS)).pose_target.expect("a check");
    s.pose_target_sent();
    // The check asks about the rolled pose, the roll not left free.
    assert_eq!(check.free_axis, [0.0; 3]);
    s.on_arm(Some(answering(&check, Unreachability::None)));
    s.on_poses(Some(lying(2)), None);
    let reach = s.step(2 * MS, Some(2 * MS)).pose_target.expect("the reach");
    for t in [&check, &reach] {
        let (closing, tool_z) = fingers(t);
        assert!(closing.dot(&axis).abs() < 1e-9, "across the axis");
        assert!(closing.z.abs() < 1e-9, "level");
        assert!(tool_z.z < -0.999, "the hand points down into the target");
    }
}

#[test]
fn nothing_is_driven_before_the_arm_has_reported_and_been_asked() {
    let mut s = ServoStage::new(config(), Options::default()).unwrap();
    // The first poses come before any arm state: the arm is held, nothing sent.
    s.on_poses(Some(upright(1)), None);
    let first = s.step(MS, Some(MS));
    assert!(first.pose_target.is_none(), "{:?}", first.pose_target);
    assert!(matches!(first.out.command, ServoCommand::Zero { .. }));
    // Once it reports, it is asked first.
    s.on_arm(Some(arm_at([0.3, 1.2, 0.0], ArmMotion::Idle)));
    s.on_poses(Some(upright(2)), None);
    let ask = s.step(2 * MS, Some(2 * MS)).pose_target.expect("a check");
    assert_eq!(ask.check_only, 1);
}
