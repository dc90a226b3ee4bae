use super::*;
use crate::law::tests::{integrate, pose, unit};

const MS: u64 = 1_000_000;

fn tracked(p: AxisPose, stamp_ns: u64) -> Option<TrackedPose> {
    Some(TrackedPose {
        pose: p,
        stamp_ns,
        lost: false,
        axis_std: 0.0,
    })
}

fn servo() -> Servo {
    let Ok(s) = Servo::new(ServoConfig::default()) else {
        panic!()
    };
    s
}

fn input(now: u64, target: Option<TrackedPose>, hand: Option<TrackedPose>) -> ServoInput {
    ServoInput {
        now_ns: now,
        target,
        hand,
        arm_ee: None,
        approach: None,
        roll_goal: None,
    }
}

#[test]
fn acquire_waits_for_a_target() {
    let mut s = servo();
    let o = s.step(&input(0, None, None));
    assert_eq!(o.phase, Phase::Acquire);
    assert_eq!(
        o.command,
        ServoCommand::Zero {
            reason: ZeroReason::NoTarget
        }
    );
    let target = pose([0.0, 1.5, -0.2], unit(0.0, 0.0, 1.0));
    let lost = Some(TrackedPose {
        pose: target,
        stamp_ns: 0,
        lost: true,
        axis_std: 0.0,
    });
    let o = s.step(&input(10 * MS, lost, None));
    assert_eq!(
        o.command,
        ServoCommand::Zero {
            reason: ZeroReason::TargetLost
        }
    );
    assert_eq!(o.phase, Phase::Acquire);
    let o = s.step(&input(400 * MS, tracked(target, 100 * MS), None));
    assert_eq!(
        o.command,
        ServoCommand::Zero {
            reason: ZeroReason::TargetStale { age_ns: 300 * MS }
        }
    );
}

#[test]
fn reach_preparation_pose_backs_off_and_aligns() {
    let mut s = servo();
    let target = pose([0.05, 1.5, -0.25], unit(0.2, 0.0, 1.0));
    let ee = Isometry3::from_parts(
        Translation3::new(0.3, 1.8, 0.0),
        UnitQuaternion::from_euler_angles(0.3, -0.2, 0.5),
    );
    let mut inp = input(0, tracked(target, 0), None);
    inp.arm_ee = Some(ee);
    let o = s.step(&inp);
    assert_eq!(o.phase, Phase::ReachPreparation);
    let ServoCommand::PoseTarget(p) = o.command else {
        panic!("{:?}", o.command)
    };
    let offset = Point3::from(p.translation.vector) - target.position;
    assert!((offset.norm() - 0.10).abs() < 1e-12, "safe distance");
    assert!(
        offset.dot(&target.axis).abs() < 1e-12,
        "approach perpendicular to the axis"
    );
    let from_ee = Point3::from(ee.translation.vector) - target.position;
    assert!(
        offset.dot(&from_ee) > 0.0,
        "backed off toward the arm's side"
    );
    let hand_axis = p.rotation * Vector3::z_axis();
    assert!(
        hand_axis.dot(&target.axis).abs() > 1.0 - 1e-12,
        "hand axis aligned"
    );
    // Minimal rotation: the roll about the axis follows the current EE orientation.
    let delta = p.rotation * ee.rotation.inverse();
    let cur_axis = ee.rotation * Vector3::z_axis();
    assert!((delta.angle() - cur_axis.dot(&target.axis).abs().acos()).abs() < 1e-9);
    assert!(delta.angle() <= std::f64::consts::FRAC_PI_2 + 1e-12);
    // Small target jitter does not move the pose target; a real move does.
    let jitter = pose([0.06, 1.5, -0.25], unit(0.21, 0.0, 1.0));
    let mut inp2 = input(10 * MS, tracked(jitter, 10 * MS), None);
    inp2.arm_ee = Some(ee);
    assert_eq!(s.step(&inp2).command, ServoCommand::PoseTarget(p));
    let moved = pose([0.15, 1.5, -0.25], unit(0.2, 0.0, 1.0));
    let mut inp3 = input(20 * MS, tracked(moved, 20 * MS), None);
    inp3.arm_ee = Some(ee);
    assert_ne!(s.step(&inp3).command, ServoCommand::PoseTarget(p));
    // Fixed approach rule and unknown arm pose.
    let cfg = ServoConfig {
        safe_offset: SafeOffset {
            distance: 0.2,
            rule: ApproachRule::Fixed(-Vector3::z_axis()),
            fallback: Vector3::x_axis(),
        },
        ..ServoConfig::default()
    };
    let Ok(s2) = Servo::new(cfg) else { panic!() };
    let p = s2.reach_pose(&target, None, None);
    assert!(
        (p.translation.vector - (target.position.coords + Vector3::new(0.0, 0.0, 0.2))).norm()
            < 1e-12
    );
}

/// Full run: reach while the hand is unseen, servo once both are tracked, with a
/// tracker dropout in the middle, then close and finish.
#[test]
fn two_phase_run_with_watchdog() {
    let mut s = servo();
    let target = pose([0.05, 1.45, -0.20], unit(0.1, 0.2, 1.0));
    let mut hand = pose([0.15, 1.30, -0.10], unit(1.0, 0.3, 0.8));
    let dt = 10 * MS;
    let mut now = 0;
    for _ in 0..20 {
        let o = s.step(&input(now, tracked(target, now), None));
        assert!(matches!(o.command, ServoCommand::PoseTarget(_)));
        now += dt;
    }
    let mut zeros = 0;
    let mut closed_at = None;
    for k in 0..3000 {
        // Hand tracker drops out for 30 steps; it reports 'lost' for the first 10 and
        // then its last pose just goes stale.
        let h = if (300..310).contains(&k) {
            Some(TrackedPose {
                pose: hand,
                stamp_ns: now,
                lost: true,
                axis_std: 0.0,
            })
        } else if (310..330).contains(&k) {
            tracked(hand, now - (k - 300) as u64 * dt)
        } else {
            tracked(hand, now)
        };
        let o = s.step(&input(now, tracked(target, now), h));
        match o.command {
            ServoCommand::Velocity(t) => {
                assert_eq!(o.phase, Phase::GraspPreparation);
                hand = integrate(&hand, &t, 0.01);
            }
            ServoCommand::Zero { reason } => {
                zeros += 1;
                assert!(matches!(
                    reason,
                    ZeroReason::HandLost | ZeroReason::HandStale { .. }
                ));
                assert!(
                    (300..330).contains(&k),
                    "zero only during the dropout, at {k}"
                );
            }
            ServoCommand::CloseGripper => {
                assert_eq!(o.phase, Phase::Grasp);
                assert!(o.dwell >= 10);
                closed_at = Some(k);
                break;
            }
            other => panic!("unexpected {other:?} at {k}"),
        }
        now += dt;
    }
    // Lost for 10 steps, then stale for the 9 steps whose age exceeds the 200 ms
    // deadline (ages 210..290 ms; 100..200 ms is still fresh enough to servo on).
    assert_eq!(zeros, 10 + 9);
    assert!(closed_at.is_some());
    let o = s.step(&input(now + dt, tracked(target, now), tracked(hand, now)));
    assert_eq!(
        (o.phase, o.command),
        (Phase::Converged, ServoCommand::Done(Outcome::Converged))
    );
    let o = s.step(&input(now + 2 * dt, None, None));
    assert_eq!(o.command, ServoCommand::Done(Outcome::Converged));
    assert!((hand.position - target.position).norm() < 0.005);
}

#[test]
fn dwell_restarts_after_a_gap_and_timeout_fails() {
    let cfg = ServoConfig {
        convergence: Convergence {
            dwell_steps: 5,
            ..Convergence::default()
        },
        timeout_ns: 1_000 * MS,
        ..ServoConfig::default()
    };
    let Ok(mut s) = Servo::new(cfg) else { panic!() };
    let target = pose([0.0, 1.5, 0.0], unit(0.0, 0.0, 1.0));
    let hand = pose([0.001, 1.5, 0.0], unit(0.0, 0.01, 1.0));
    for k in 0..4 {
        let o = s.step(&input(
            k * MS,
            tracked(target, k * MS),
            tracked(hand, k * MS),
        ));
        assert_eq!(o.dwell, k as u32 + 1);
    }
    let o = s.step(&input(4 * MS, tracked(target, 4 * MS), None));
    assert_eq!(o.dwell, 0);
    assert!(matches!(o.command, ServoCommand::Zero { .. }));
    for k in 5..9 {
        let o = s.step(&input(
            k * MS,
            tracked(target, k * MS),
            tracked(hand, k * MS),
        ));
        assert!(matches!(o.command, ServoCommand::Velocity(_)));
    }
    let o = s.step(&input(
        9 * MS,
        tracked(target, 9 * MS),
        tracked(hand, 9 * MS),
    ));
    assert_eq!(o.command, ServoCommand::CloseGripper);

    let Ok(mut s) = Servo::new(cfg) else { panic!() };
    let far = pose([0.3, 1.2, 0.2], unit(1.0, 0.0, 0.0));
    s.step(&input(0, tracked(target, 0), tracked(far, 0)));
    let o = s.step(&input(
        1_001 * MS,
        tracked(target, 1_001 * MS),
        tracked(far, 1_001 * MS),
    ));
    assert_eq!(
        o.command,
        ServoCommand::Done(Outcome::Timeout {
            phase: Phase::GraspPreparation
        })
    );
    assert_eq!(s.phase(), Phase::Failed);
}

#[test]
fn velocity_refers_to_the_arm_ee_point() {
    let mut s = servo();
    let target = pose([0.0, 1.5, 0.0], unit(0.0, 0.0, 1.0));
    let hand = pose([0.02, 1.5, 0.0], unit(0.1, 0.0, 1.0));
    let ee = Isometry3::translation(0.02, 1.5, 0.05);
    let mut inp = input(0, tracked(target, 0), tracked(hand, 0));
    inp.arm_ee = Some(ee);
    let o = s.step(&inp);
    let (ServoCommand::Velocity(t), Some(law)) = (o.command, o.law) else {
        panic!()
    };
    // The marker (hand point) then moves exactly as the law asks.
    let at_hand = t.shifted(&Point3::from(ee.translation.vector), &hand.position);
    assert!((at_hand.linear - law.twist_point.linear).norm() < 1e-12);
    assert!((t.linear - law.twist_point.linear).norm() > 1e-4);
}

#[test]
fn invalid_config_is_rejected() {
    let mut c = ServoConfig::default();
    c.gains.lambda = -1.0;
    assert!(Servo::new(c).is_err());
    let mut c = ServoConfig::default();
    c.convergence.dwell_steps = 0;
    assert!(Servo::new(c).is_err());
}

/// A hand exactly on the goal does not count as converged while either axis is
/// measured worse than `max_axis_std`: only once both are measured does the dwell run.
#[test]
fn no_convergence_on_an_axis_the_cameras_cannot_measure() {
    let mut s = servo();
    let target = pose([0.0, 1.3, -0.2], unit(1.0, 0.0, 0.0));
    let vague = |p: AxisPose, t: u64| {
        tracked(p, t).map(|mut x| {
            x.axis_std = 10f64.to_radians();
            x
        })
    };
    let dwell = ServoConfig::default().convergence.dwell_steps as u64;
    for k in 0..3 * dwell {
        let o = s.step(&input(
            k * MS,
            tracked(target, k * MS),
            vague(target, k * MS),
        ));
        assert_eq!(o.dwell, 0, "step {k}");
        assert!(matches!(o.command, ServoCommand::Velocity(_)), "step {k}");
    }
    for k in 0..3 * dwell {
        let t = (3 * dwell + k) * MS;
        let o = s.step(&input(t, vague(target, t), tracked(target, t)));
        assert_eq!(o.dwell, 0, "step {k}");
    }
    let mut closed = false;
    for k in 0..=dwell {
        let t = (6 * dwell + k) * MS;
        closed |= s
            .step(&input(t, tracked(target, t), tracked(target, t)))
            .command
            == ServoCommand::CloseGripper;
    }
    assert!(closed, "both axes measured: it converges");
}

fn fresh(position: Point3<f64>, axis: Unit<Vector3<f64>>, now: u64) -> TrackedPose {
    TrackedPose {
        pose: AxisPose { position, axis },
        stamp_ns: now,
        lost: false,
        axis_std: 0.0,
    }
}

/// An arm at `position` with its hand's axis (EE z) pointing down and its fingers
/// (EE x) turned `roll` about it from world x.
fn arm_down(position: Point3<f64>, roll: f64) -> Isometry3<f64> {
    let down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
    let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), roll);
    Isometry3::from_parts(Translation3::from(position.coords), turn * down)
}

#[test]
fn a_roll_goal_sets_the_whole_reach_orientation() {
    let mut s = servo();
    let goal = Point3::new(0.1, 1.3, -0.2);
    let closing = Unit::new_normalize(Vector3::new(1.0, 1.0, 0.0));
    let mut i = input(0, Some(fresh(goal, Vector3::z_axis(), 0)), None);
    i.approach = Some(-Vector3::z_axis());
    i.roll_goal = Some(closing);
    i.arm_ee = Some(arm_down(Point3::new(0.3, 1.5, 0.0), 0.3));
    let ServoCommand::PoseTarget(p) = s.step(&i).command else {
        panic!("expected a reach target")
    };
    let cfg = s.config();
    let z = p.rotation * cfg.hand_axis_in_ee.into_inner();
    let x = p.rotation * cfg.closing_in_ee.into_inner();
    assert!((z - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-9, "{z}");
    assert!((x - closing.into_inner()).norm() < 1e-9, "{x}");
    assert!((p.translation.vector - Vector3::new(0.1, 1.3, -0.1)).norm() < 1e-9);
}

#[test]
fn the_fingers_turn_onto_the_roll_goal_and_convergence_waits_for_them() {
    let mut s = servo();
    let goal = Point3::new(0.1, 1.3, -0.2);
    let dwell = s.config().convergence.dwell_steps;
    // Hand on the goal, axis aligned, fingers 20 deg off: no convergence, a turn
    // about the hand's axis toward the goal.
    let step = |s: &mut Servo, roll: f64, now: u64| {
        let mut i = input(
            now,
            Some(fresh(goal, Vector3::z_axis(), now)),
            Some(fresh(goal, Vector3::z_axis(), now)),
        );
        i.roll_goal = Some(Vector3::x_axis());
        i.arm_ee = Some(arm_down(goal, roll));
        s.step(&i)
    };
    for k in 0..2 * dwell as u64 {
        let o = step(&mut s, 20f64.to_radians(), k * 33_000_000);
        let r = o.roll_error.unwrap();
        assert!((r + 20f64.to_radians()).abs() < 1e-9, "roll error {r}");
        let ServoCommand::Velocity(t) = o.command else {
            panic!("expected a velocity, got {:?}", o.command)
        };
        // Fingers at +20 deg about world z: the turn is negative about z (the hand's
        // axis line), whichever sign the law chose for it.
        assert!(t.angular.z < 0.0, "{}", t.angular);
        assert!(t.angular.xy().norm() < 1e-9);
    }
    // A closing line is symmetric: 175 deg off is 5 deg off the other way.
    let o = step(&mut s, 175f64.to_radians(), 10_000_000_000);
    assert!((o.roll_error.unwrap() - 5f64.to_radians()).abs() < 1e-9);
    let mut closed = false;
    for k in 0..=dwell as u64 {
        let o = step(&mut s, 0.5f64.to_radians(), 11_000_000_000 + k * 33_000_000);
        closed |= o.command == ServoCommand::CloseGripper;
    }
    assert!(closed, "converged with the fingers on the goal");
}
