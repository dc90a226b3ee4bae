//! The servo stage's adapters: bus messages to the servo's inputs and back.

use messages::{ArmState, Pose3d, PoseStatus, ServoPhase};
use nalgebra::{Isometry3, Point3, Quaternion, Translation3, Unit, UnitQuaternion, Vector3};
use servo::{AxisPose, Phase, TrackedPose};

/// A pose message as the servo uses it (the grasp rule turns a target's into the goal).
pub fn tracked(p: &Pose3d) -> Option<TrackedPose> {
    let axis = Vector3::from(p.axis);
    let valid = p.status == PoseStatus::Valid.code()
        && axis.norm() > 0.5
        && p.position.iter().all(|v| v.is_finite());
    if !valid && p.stamp.capture_ns == 0 {
        return None;
    }
    Some(TrackedPose {
        pose: AxisPose {
            position: Point3::from(Vector3::from(p.position)),
            axis: if valid {
                Unit::new_normalize(axis)
            } else {
                Vector3::z_axis()
            },
        },
        stamp_ns: p.stamp.capture_ns,
        lost: !valid,
        // A pose that does not say (NaN, negative) has an unmeasured axis.
        axis_std: if p.axis_std_deg >= 0.0 {
            p.axis_std_deg.to_radians()
        } else {
            f64::INFINITY
        },
    })
}

pub fn arm_pose(s: &ArmState) -> Isometry3<f64> {
    let q = s.tcp_orientation;
    Isometry3::from_parts(
        Translation3::new(s.tcp_position[0], s.tcp_position[1], s.tcp_position[2]),
        UnitQuaternion::from_quaternion(Quaternion::new(q[3], q[0], q[1], q[2])),
    )
}

/// An arm at rest with its tool centre point at `tcp` (the inverse of [`arm_pose`]),
/// for a caller with no arm process (the one-process baseline).
pub fn arm_at_rest(tcp: &Isometry3<f64>) -> ArmState {
    let q = tcp.rotation;
    ArmState {
        tcp_position: tcp.translation.vector.into(),
        tcp_orientation: [q.i, q.j, q.k, q.w],
        motion: messages::ArmMotion::Idle.code(),
        pose_target_seq: u64::MAX,
        checked_seq: u64::MAX,
        ..ArmState::default()
    }
}

pub fn phase_code(p: Phase) -> ServoPhase {
    match p {
        Phase::Acquire => ServoPhase::Acquire,
        Phase::ReachPreparation => ServoPhase::ReachPreparation,
        Phase::GraspPreparation => ServoPhase::GraspPreparation,
        Phase::Grasp => ServoPhase::Grasp,
        Phase::Converged => ServoPhase::Converged,
        Phase::Failed => ServoPhase::Failed,
    }
}
