//! The tracker stage: one CAMSHIFT step's outcome as the message a tracker publishes.

use messages::{CameraId, EllipseTrack, FrameHeader, Stage, StageTimes, TargetId, TrackStatus};
use vision::{LostReason, TrackOutcome};

/// The code an [`EllipseTrack`] carries for why the target was lost.
pub fn lost_code(r: &LostReason) -> u32 {
    match r {
        LostReason::NoMass => 1,
        LostReason::TooLittleMass { .. } => 2,
        LostReason::TooSparse { .. } => 3,
        LostReason::Collapsed { .. } => 4,
        LostReason::Runaway { .. } => 5,
    }
}

/// The track of frame `h`: its stamp, head joints and the camera's publish time are
/// carried over; the caller sets [`Stage::Tracker`] when it publishes.
pub fn message(
    outcome: &TrackOutcome,
    h: &FrameHeader,
    camera: CameraId,
    target: TargetId,
) -> EllipseTrack {
    let mut stages = StageTimes::default();
    stages.set(Stage::Camera, h.publish_ns);
    let mut m = EllipseTrack {
        stamp: h.stamp(),
        stages,
        camera: camera.code(),
        target: target.code(),
        head_joint_count: h.head_joint_count,
        head_joints: h.head_joints,
        ..EllipseTrack::default()
    };
    match outcome {
        TrackOutcome::Tracked(t) => {
            m.status = TrackStatus::Tracked.code();
            m.window = [t.window.x, t.window.y, t.window.width, t.window.height];
            m.center = [f64::from(t.rect.center.x), f64::from(t.rect.center.y)];
            m.size = [f64::from(t.rect.size.width), f64::from(t.rect.size.height)];
            m.angle_deg = f64::from(t.rect.angle_deg);
            m.p1 = [t.major.0.x, t.major.0.y];
            m.p2 = [t.major.1.x, t.major.1.y];
            m.q1 = [t.minor.0.x, t.minor.0.y];
            m.q2 = [t.minor.1.x, t.minor.1.y];
            m.mass = t.mass;
            m.centroid = [t.centroid.x, t.centroid.y];
            m.axis_p1 = [t.major_at_centroid.0.x, t.major_at_centroid.0.y];
            m.axis_p2 = [t.major_at_centroid.1.x, t.major_at_centroid.1.y];
        }
        TrackOutcome::Lost(r) => {
            m.status = TrackStatus::Lost.code();
            m.lost_reason = lost_code(r);
        }
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_lost_target_carries_the_frame_stamp_and_the_reason() {
        let h = FrameHeader {
            seq: 9,
            capture_ns: 100,
            publish_ns: 150,
            head_joint_count: 4,
            head_joints: [0.1, 0.2, 0.3, 0.4, 0.0, 0.0],
            ..Default::default()
        };
        let m = message(
            &TrackOutcome::Lost(LostReason::NoMass),
            &h,
            CameraId::Right,
            TargetId::Hand,
        );
        assert_eq!(m.stamp.seq, 9);
        assert_eq!(m.stamp.capture_ns, 100);
        assert_eq!(m.stages.get(Stage::Camera), Some(150));
        assert_eq!(m.stages.get(Stage::Tracker), None);
        assert_eq!(m.status, TrackStatus::Lost.code());
        assert_eq!(m.lost_reason, 1);
        assert_eq!(m.camera, CameraId::Right.code());
        assert_eq!(m.head_joints[3], 0.4);
    }
}
