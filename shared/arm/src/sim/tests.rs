use super::*;
use crate::model::DOF;
use crate::test_util::Lcg;
use nalgebra::{Translation3, UnitQuaternion};

fn base() -> Isometry3<f64> {
    // Default scene placement: beside/behind the target, on the table.
    Isometry3::from_parts(
        Translation3::new(0.28, 1.60, -0.35),
        UnitQuaternion::from_euler_angles(0.0, 0.0, 90.0_f64.to_radians()),
    )
}

/// `home_deg` of config/arm.toml.
fn home() -> JointVector {
    JointVector::from_iterator(
        [-16.6, -93.6, 128.1, -124.2, -150.0, 17.0_f64]
            .iter()
            .map(|d| d.to_radians()),
    )
}

fn sim() -> ArmSim {
    let m = ArmModel::ur5_default(base());
    ArmSim::new(m.clone(), m, home(), 0.0).expect("valid")
}

#[test]
fn velocity_command_moves_tcp_as_commanded_to_first_order() {
    let mut rng = Lcg::new(3);
    for _ in 0..20 {
        let mut s = sim();
        s.dls = DlsParams {
            mu: 1e-5,
            adaptive: None,
        };
        let twist = Twist::new(
            Vector3::from_fn(|_, _| rng.range(-0.1, 0.1)),
            Vector3::from_fn(|_, _| rng.range(-0.3, 0.3)),
        );
        let before = s.reported_tcp_pose();
        let dt = 1e-3;
        s.command_velocity(twist, 0.0, 0.1).expect("ok");
        s.step(dt).expect("ok");
        let after = s.reported_tcp_pose();
        let dp = after.translation.vector - before.translation.vector;
        let dr = (after.rotation * before.rotation.inverse()).scaled_axis();
        // Second-order terms are O(dt²·|ω|·|v|) ≈ 1e-7 m here.
        assert!((dp - twist.v * dt).norm() < 1e-6 + 0.01 * (twist.v * dt).norm());
        assert!((dr - twist.w * dt).norm() < 1e-6 + 0.01 * (twist.w * dt).norm());
        // Default damping: still within 2 % at this well-conditioned pose.
        let mut s2 = sim();
        s2.command_velocity(twist, 0.0, 0.1).expect("ok");
        s2.step(dt).expect("ok");
        let dp2 = s2.reported_tcp_pose().translation.vector - before.translation.vector;
        assert!((dp2 - twist.v * dt).norm() < 0.02 * twist.to_vector6().norm() * dt);
    }
}

#[test]
fn velocity_command_expires_after_its_horizon() {
    let mut s = sim();
    let twist = Twist::new(Vector3::new(0.05, 0.0, 0.0), Vector3::zeros());
    s.command_velocity(twist, 0.0, 0.1).expect("ok");
    let p0 = s.reported_tcp_pose().translation.vector;
    for _ in 0..10 {
        s.step(0.01).expect("ok");
    }
    let p1 = s.reported_tcp_pose().translation.vector;
    assert!(((p1 - p0).x - 0.005).abs() < 2e-4, "{}", (p1 - p0).x);
    for _ in 0..10 {
        s.step(0.01).expect("ok");
    }
    let p2 = s.reported_tcp_pose().translation.vector;
    assert!((p2 - p1).norm() < 1e-12, "moved after expiry");
    // A fresh command resumes motion.
    s.command_velocity(twist, s.time(), 0.1).expect("ok");
    s.step(0.01).expect("ok");
    assert!((s.reported_tcp_pose().translation.vector - p2).x > 4e-4);
}

#[test]
fn an_expired_command_with_a_free_axis_leaves_every_joint_still() {
    let mut s = sim();
    // A wrist away from the middle of its range: the free axis's joint centering would
    // turn it.
    let twist = Twist::new(Vector3::new(0.0, 0.0, 0.03), Vector3::zeros());
    let axis = nalgebra::Unit::new_normalize(Vector3::new(0.0, 0.0, 1.0));
    s.command_velocity_free_axis(twist, axis, 0.0, 0.05)
        .expect("ok");
    for _ in 0..5 {
        s.step(0.01).expect("ok");
    }
    let q_end = *s.q();
    for _ in 0..10 {
        s.step(0.01).expect("ok");
    }
    assert!(
        (s.q() - q_end).norm() < 1e-12,
        "joints moved after the horizon: {}",
        (s.q() - q_end).norm()
    );
}

#[test]
fn long_random_command_sequence_respects_limits() {
    let mut s = sim();
    let mut rng = Lcg::new(11);
    let dt = 0.005;
    let mut saw_limit = false;
    for k in 0..10_000 {
        if k % 40 == 0 {
            let twist = Twist::new(
                Vector3::from_fn(|_, _| rng.range(-1.0, 1.0)),
                Vector3::from_fn(|_, _| rng.range(-3.0, 3.0)),
            );
            s.command_velocity(twist, s.time(), rng.range(0.05, 0.3))
                .expect("ok");
        }
        let q0 = *s.q();
        s.step(dt).expect("ok");
        for i in 0..DOF {
            let j = s.model_true.joints()[i];
            assert!(s.q()[i] >= j.q_min && s.q()[i] <= j.q_max);
            assert!((s.q()[i] - q0[i]).abs() <= j.qd_max * dt * (1.0 + 1e-9));
        }
        saw_limit |= s.last_step().is_some_and(|o| o.at_limit.iter().any(|&b| b));
    }
    assert!(saw_limit, "sequence never reached a joint limit");
}

fn run_move(s: &mut ArmSim, target: Isometry3<f64>) -> MoveStatus {
    s.command_pose(target, Vector3::zeros(), None, MoveLimits::default())
        .expect("ok");
    for _ in 0..5_000 {
        s.step(0.005).expect("ok");
        match s.move_status() {
            Some(MoveStatus::InProgress) => {}
            Some(st) => return st,
            None => panic!("left move mode"),
        }
    }
    MoveStatus::InProgress
}

#[test]
fn pose_target_in_workspace_is_reached() {
    let mut rng = Lcg::new(5);
    for _ in 0..10 {
        let mut s = sim();
        let start = s.reported_tcp_pose();
        let offset = Vector3::from_fn(|_, _| rng.range(-0.12, 0.12));
        let rot = UnitQuaternion::from_scaled_axis(Vector3::from_fn(|_, _| rng.range(-0.3, 0.3)));
        let target = Isometry3::from_parts(
            Translation3::from(start.translation.vector + offset),
            rot * start.rotation,
        );
        let t0 = s.time();
        assert_eq!(run_move(&mut s, target), MoveStatus::Reached);
        let now = s.reported_tcp_pose();
        assert!((now.translation.vector - target.translation.vector).norm() <= 0.002);
        assert!((now.rotation.inverse() * target.rotation).angle() <= 1.0_f64.to_radians());
        // Bounded speed: the move cannot be faster than distance / max speed.
        assert!(s.time() - t0 >= offset.norm() / 0.25 - 0.01);
        // Holds still after arrival.
        let p = now.translation.vector;
        s.step(0.005).expect("ok");
        assert!((s.reported_tcp_pose().translation.vector - p).norm() < 1e-12);
    }
}

#[test]
fn far_target_is_reported_unreachable() {
    let mut s = sim();
    let far = Isometry3::translation(0.3, 3.5, -0.3);
    s.command_pose(far, Vector3::zeros(), None, MoveLimits::default())
        .expect("ok");
    assert_eq!(
        s.move_status(),
        Some(MoveStatus::Unreachable(UnreachableReason::OutOfReach))
    );
    // Within the crude bound but beyond the real ~0.85 m + wrist reach: stalls.
    let shoulder = s.model_believed.shoulder();
    let near_bound = Isometry3::from_parts(
        Translation3::from(shoulder + Vector3::new(0.0, 1.05, 0.3)),
        s.reported_tcp_pose().rotation,
    );
    assert!((near_bound.translation.vector - shoulder).norm() < s.model_believed.reach_bound());
    assert_eq!(
        run_move(&mut s, near_bound),
        MoveStatus::Unreachable(UnreachableReason::Stalled)
    );
}

#[test]
fn calibration_error_offsets_the_real_hand() {
    let truth = ArmModel::ur5_default(base());
    // Believed base: 3 cm off and turned 5° about z (a typical hand–eye error).
    let err = Isometry3::from_parts(
        Translation3::new(0.02, -0.015, 0.0159),
        UnitQuaternion::from_euler_angles(0.0, 0.0, 5.0_f64.to_radians()),
    );
    let believed = truth.with_base(err * base());
    let mut s = ArmSim::new(truth.clone(), believed.clone(), home(), 0.0).expect("ok");
    let start = s.reported_tcp_pose();
    let target = Isometry3::from_parts(
        Translation3::from(start.translation.vector + Vector3::new(0.05, -0.08, 0.03)),
        start.rotation,
    );
    assert_eq!(run_move(&mut s, target), MoveStatus::Reached);
    let reported = s.reported_tcp_pose();
    let real = s.true_tcp_pose();
    assert!((reported.translation.vector - target.translation.vector).norm() <= 0.002);
    // Same joints, different base: real = true_base · believed_base⁻¹ · reported.
    let expected = base() * (err * base()).inverse() * reported;
    assert!((real.translation.vector - expected.translation.vector).norm() < 1e-9);
    assert!((real.rotation.inverse() * expected.rotation).angle() < 1e-9);
    let miss = (real.translation.vector - target.translation.vector).norm();
    // 3 cm of translation plus 5° at ~0.5 m lever arm from the base: a few cm.
    assert!(miss > 0.01 && miss < 0.1, "{miss}");
    let ang = (real.rotation.inverse() * target.rotation)
        .angle()
        .to_degrees();
    assert!((ang - 5.0).abs() < 1.2, "{ang}");
}

#[test]
fn gripper_moves_at_bounded_speed() {
    let mut s = sim();
    s.command_gripper(GripperCommand::Close);
    s.step(0.1).expect("ok");
    assert!((s.gripper().width - 0.07).abs() < 1e-12);
    for _ in 0..20 {
        s.step(0.1).expect("ok");
    }
    assert_eq!(s.gripper().width, 0.0);
    s.command_gripper(GripperCommand::Width(0.5));
    assert_eq!(s.gripper().target, 0.08);
    s.command_gripper(GripperCommand::Width(0.03));
    s.step(0.2).expect("ok");
    assert!((s.gripper().width - 0.02).abs() < 1e-12);
}

#[test]
fn rejects_bad_inputs() {
    let mut s = sim();
    assert!(matches!(s.step(0.0), Err(ArmError::BadTime)));
    assert!(matches!(s.step(f64::NAN), Err(ArmError::BadTime)));
    let nan = Twist::new(Vector3::new(f64::NAN, 0.0, 0.0), Vector3::zeros());
    assert!(s.command_velocity(nan, 0.0, 0.1).is_err());
    let bad = MoveLimits {
        gain: -1.0,
        ..MoveLimits::default()
    };
    assert!(
        s.command_pose(Isometry3::identity(), Vector3::zeros(), None, bad)
            .is_err()
    );
    let m = ArmModel::ur5_default(base());
    let mut outside = home();
    outside[1] = 0.5;
    assert!(ArmSim::new(m.clone(), m, outside, 0.0).is_err());
}

#[test]
fn a_target_whose_final_approach_folds_the_arm_past_its_limits_is_refused_unmoved() {
    let mut s = sim();
    // A leaning object's grasp close to the base, as an eval run met it: the reach
    // pose is within the arm's limits, the grasp 10 cm on from it is not (the elbow
    // is at its limit at the reach pose already).
    let rot =
        UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(0.008, 0.231, 0.948, -0.218));
    let goal = Vector3::new(0.273, 1.287, -0.317);
    let then = Vector3::new(0.09, -0.047, -0.051);
    let target = Isometry3::from_parts(Translation3::from(goal - then), rot);
    let check = s.check_pose(target, then, None, MoveLimits::default());
    assert_eq!(
        check.expect("ok"),
        MoveStatus::Unreachable(UnreachableReason::Stalled)
    );
    assert_eq!(s.move_status(), None, "a check leaves the arm as it was");
    s.command_pose(target, then, None, MoveLimits::default())
        .expect("ok");
    assert_eq!(
        s.move_status(),
        Some(MoveStatus::Unreachable(UnreachableReason::Stalled))
    );
    let q0 = *s.q();
    s.step(0.005).expect("ok");
    assert_eq!(*s.q(), q0, "a refused move does not start");
    // Without the final approach the same target is accepted.
    s.command_pose(target, Vector3::zeros(), None, MoveLimits::default())
        .expect("ok");
    assert_eq!(s.move_status(), Some(MoveStatus::InProgress));
}
