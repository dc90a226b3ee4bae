use super::*;
use std::mem::{align_of, size_of};

// Pinned so a change to a contract is a deliberate, visible edit: processes built
// from different revisions would otherwise disagree silently about the layout.
#[test]
fn sizes_and_alignment_are_pinned() {
    assert_eq!(size_of::<Stamp>(), 16);
    assert_eq!(size_of::<StageTimes>(), 64);
    assert_eq!(size_of::<FrameHeader>(), 96);
    assert_eq!(size_of::<EllipseTrack>(), 328);
    assert_eq!(size_of::<Pose3d>(), 224);
    assert_eq!(size_of::<ArmVelocityCommand>(), 168);
    assert_eq!(size_of::<ArmPoseTarget>(), 160);
    assert_eq!(size_of::<GripperCommand>(), 24);
    assert_eq!(size_of::<ArmState>(), 288);
    assert_eq!(size_of::<HeadCommand>(), 72);
    assert_eq!(size_of::<HeadState>(), 120);
    assert_eq!(size_of::<GroundTruth>(), 176);
    assert_eq!(size_of::<SimToolPose>(), 72);
    assert_eq!(size_of::<ServoStatus>(), 192);
    assert_eq!(size_of::<GraspSpec>(), 808);
    for a in [
        align_of::<FrameHeader>(),
        align_of::<EllipseTrack>(),
        align_of::<Pose3d>(),
        align_of::<ArmState>(),
    ] {
        assert_eq!(a, 8);
    }
}

// Recordings and replays copy messages as bytes (services/grasp/src/mcapfmt.rs):
// implicit padding would be uninitialised memory in every file.
#[test]
fn an_rgb8_header_carries_its_joints_and_cuts_extra_ones() {
    let h = FrameHeader::rgb8(CameraId::Right, 7, 10, 12, 640, 480, 1920, &[0.1, -0.2]);
    assert_eq!(
        (h.seq, h.capture_ns, h.publish_ns, h.stride),
        (7, 10, 12, 1920)
    );
    assert_eq!(h.camera_id(), Ok(CameraId::Right));
    assert_eq!(h.format(), Ok(PixelFormat::Rgb8));
    assert_eq!(h.joints(), &[0.1, -0.2]);
    let many = [1.0; MAX_HEAD_JOINTS + 2];
    let h = FrameHeader::rgb8(CameraId::Left, 0, 0, 0, 1, 1, 3, &many);
    assert_eq!(h.head_joint_count as usize, MAX_HEAD_JOINTS);
}

// No implicit padding: the `Pod` derive on every message refuses it at compile time (a
// padding byte would be uninitialised in a recording's bytes).

#[test]
fn codes_round_trip_and_unknown_is_reported() {
    assert_eq!(CameraId::from_code(1), Ok(CameraId::Right));
    assert_eq!(
        TargetId::from_code(TargetId::Hand.code()),
        Ok(TargetId::Hand)
    );
    let err = PoseStatus::from_code(99).unwrap_err();
    assert_eq!(err.to_string(), "unknown pose_status code 99");
}

#[test]
fn stage_times_merge_takes_latest() {
    let mut a = StageTimes::default();
    let mut b = StageTimes::default();
    a.set(Stage::Camera, 10);
    b.set(Stage::Camera, 12);
    b.set(Stage::Tracker, 20);
    let m = a.merge_latest(&b);
    assert_eq!(m.get(Stage::Camera), Some(12));
    assert_eq!(m.get(Stage::Tracker), Some(20));
    assert_eq!(m.get(Stage::Servo), None);
}

#[test]
fn input_times_have_their_own_slots_and_merge_like_publish_times() {
    let mut a = StageTimes::default();
    for s in Stage::ALL {
        a.set(s, 100 + s as u64);
    }
    a.set_received(Stage::Tracker, 7);
    a.set_received(Stage::Servo, 9);
    // The camera and the arm have no input slot: nothing is overwritten.
    a.set_received(Stage::Camera, 1);
    a.set_received(Stage::Arm, 1);
    for s in Stage::ALL {
        assert_eq!(a.get(s), Some(100 + s as u64), "{s:?}'s publish time");
    }
    assert_eq!(a.received(Stage::Tracker), Some(7));
    assert_eq!(a.received(Stage::Reconstructor), None);
    assert_eq!(a.received(Stage::Servo), Some(9));
    assert_eq!(a.received(Stage::Camera), None);
    // The input time follows the later publish time of its stage: one message's
    // work, not the later input of one and the later publish of the other.
    let mut b = StageTimes::default();
    b.set(Stage::Tracker, 99);
    b.set_received(Stage::Tracker, 8);
    b.set(Stage::Reconstructor, 5);
    b.set_received(Stage::Reconstructor, 3);
    let m = a.merge_latest(&b);
    assert_eq!(m.get(Stage::Tracker), Some(101));
    assert_eq!(m.received(Stage::Tracker), Some(7), "a's publish is later");
    assert_eq!(m.get(Stage::Reconstructor), Some(102));
    assert_eq!(
        m.received(Stage::Reconstructor),
        None,
        "a has none of its own"
    );
    assert_eq!(
        b.merge_latest(&a),
        m,
        "the order of the inputs does not matter"
    );
    let mut c = b;
    c.set(Stage::Tracker, 200);
    let m = a.merge_latest(&c);
    assert_eq!(
        (m.get(Stage::Tracker), m.received(Stage::Tracker)),
        (Some(200), Some(8))
    );
}

#[test]
fn frame_header_joints_are_bounded() {
    let h = FrameHeader {
        head_joint_count: 99,
        ..Default::default()
    };
    assert_eq!(h.joints().len(), MAX_HEAD_JOINTS);
}
