//! The one table of topic names. A service name carries both the pub-sub service and the
//! Event service that wakes its subscribers (same name, different messaging pattern).

/// What a topic carries, so tools (`grasp echo`, `grasp hz`) can open it with the right
/// payload type without the caller naming a Rust type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// `[u8]` payload with a [`crate::FrameHeader`] user header.
    Frame,
    EllipseTrack,
    Pose3d,
    ArmVelocityCommand,
    ArmPoseTarget,
    GripperCommand,
    ArmState,
    HeadCommand,
    HeadState,
    GroundTruth,
    SimToolPose,
    ServoStatus,
    CalibPoint,
    BridgeStatus,
    GraspSpec,
    /// A bare [`crate::Stamp`] (benchmark acknowledgements).
    Stamp,
}

impl Kind {
    /// The type name its payload declares (`#[type_name]`: what iceoryx2 matches
    /// across processes and a recording's schema carries) and its size; for frames,
    /// the header's.
    pub fn raw_type(self) -> (&'static str, usize) {
        fn of<T: iceoryx2::prelude::ZeroCopySend>() -> (&'static str, usize) {
            // SAFETY: only reads the name the type declares; its layout promise is
            // this crate's derives'.
            (
                unsafe { <T as iceoryx2::prelude::ZeroCopySend>::type_name() },
                std::mem::size_of::<T>(),
            )
        }
        crate::with_kind_type!(self, frame => of::<crate::FrameHeader>(), T => of::<T>())
    }
}

/// The one place a [`Kind`] becomes a Rust type: evaluates `$body` with the type alias
/// `$T` naming the message type of a fixed-size kind, or `$frame` for [`Kind::Frame`]
/// (a `[u8]` payload under a [`crate::FrameHeader`]). The tools that print, record and
/// replay any topic dispatch through it, so a new kind is added here once.
///
/// ```
/// use messages::{topics::Kind, with_kind_type};
/// let size = |k: Kind| with_kind_type!(k, frame => 0, T => std::mem::size_of::<T>());
/// assert_eq!(size(Kind::Pose3d), std::mem::size_of::<messages::Pose3d>());
/// ```
#[macro_export]
macro_rules! with_kind_type {
    ($kind:expr, frame => $frame:expr, $T:ident => $body:expr) => {{
        use $crate::topics::Kind as __K;
        match $kind {
            __K::Frame => $frame,
            __K::EllipseTrack => {
                type $T = $crate::EllipseTrack;
                $body
            }
            __K::Pose3d => {
                type $T = $crate::Pose3d;
                $body
            }
            __K::ArmVelocityCommand => {
                type $T = $crate::ArmVelocityCommand;
                $body
            }
            __K::ArmPoseTarget => {
                type $T = $crate::ArmPoseTarget;
                $body
            }
            __K::GripperCommand => {
                type $T = $crate::GripperCommand;
                $body
            }
            __K::ArmState => {
                type $T = $crate::ArmState;
                $body
            }
            __K::HeadCommand => {
                type $T = $crate::HeadCommand;
                $body
            }
            __K::HeadState => {
                type $T = $crate::HeadState;
                $body
            }
            __K::GroundTruth => {
                type $T = $crate::GroundTruth;
                $body
            }
            __K::SimToolPose => {
                type $T = $crate::SimToolPose;
                $body
            }
            __K::ServoStatus => {
                type $T = $crate::ServoStatus;
                $body
            }
            __K::CalibPoint => {
                type $T = $crate::CalibPoint;
                $body
            }
            __K::BridgeStatus => {
                type $T = $crate::BridgeStatus;
                $body
            }
            __K::GraspSpec => {
                type $T = $crate::GraspSpec;
                $body
            }
            __K::Stamp => {
                type $T = $crate::Stamp;
                $body
            }
        }
    }};
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Topic {
    pub name: &'static str,
    pub kind: Kind,
    pub about: &'static str,
}

pub const CAMERA_LEFT: &str = "stereograsp/camera/left";
pub const CAMERA_RIGHT: &str = "stereograsp/camera/right";
pub const TRACK_LEFT_OBJECT: &str = "stereograsp/track/left/object";
pub const TRACK_RIGHT_OBJECT: &str = "stereograsp/track/right/object";
pub const TRACK_LEFT_HAND: &str = "stereograsp/track/left/hand";
pub const TRACK_RIGHT_HAND: &str = "stereograsp/track/right/hand";
pub const POSE_OBJECT: &str = "stereograsp/pose/object";
pub const POSE_HAND: &str = "stereograsp/pose/hand";
pub const ARM_VELOCITY: &str = "stereograsp/arm/velocity";
pub const ARM_POSE_TARGET: &str = "stereograsp/arm/pose_target";
pub const ARM_GRIPPER: &str = "stereograsp/arm/gripper";
pub const ARM_STATE: &str = "stereograsp/arm/state";
pub const SERVO_STATUS: &str = "stereograsp/servo/status";
pub const HEAD_COMMAND: &str = "stereograsp/head/command";
pub const HEAD_STATE: &str = "stereograsp/head/state";
pub const GROUND_TRUTH: &str = "stereograsp/sim/ground_truth";
/// The simulated arm's true tool pose (simulator only: the renderer draws the hand there).
pub const SIM_TOOL_POSE: &str = "stereograsp/sim/tool_pose";
/// The calibration rig's points: marker sightings.
pub const CALIB_POINT: &str = "stereograsp/calib/point";
/// Each host's bridge: the peer's clock offset and what crossed (local, never bridged).
pub const BRIDGE_STATUS: &str = "stereograsp/bridge/status";
/// A grasp a person specified (a face and an edge): `grasp spec` and the UI publish it.
pub const GRASP_SPEC: &str = "stereograsp/grasp/spec";
/// The spec the servo acts on, sent again every second (a late subscriber, the
/// monitor, learns it even when its publisher has long gone).
pub const SERVO_SPEC: &str = "stereograsp/servo/spec";
/// Demo / smoke-test frames of the foundation's publisher.
pub const DEMO_FRAMES: &str = "stereograsp/demo/frames";
/// Event-only service on which the supervisor asks every service to stop.
pub const CONTROL: &str = "stereograsp/control";
/// Event-only service on which every supervised service sends its heartbeat (event id =
/// the slot `grasp run` gave it), so the supervisor can tell a hung process from a
/// quiet one.
pub const HEALTH: &str = "stereograsp/health";
/// `grasp bench transport`: frames out, acknowledgements back.
pub const BENCH_FRAMES: &str = "stereograsp/bench/frames";
pub const BENCH_ACK: &str = "stereograsp/bench/ack";

pub const ALL: &[Topic] = &[
    Topic {
        name: CAMERA_LEFT,
        kind: Kind::Frame,
        about: "left camera frames",
    },
    Topic {
        name: CAMERA_RIGHT,
        kind: Kind::Frame,
        about: "right camera frames",
    },
    Topic {
        name: TRACK_LEFT_OBJECT,
        kind: Kind::EllipseTrack,
        about: "object ellipse, left image",
    },
    Topic {
        name: TRACK_RIGHT_OBJECT,
        kind: Kind::EllipseTrack,
        about: "object ellipse, right image",
    },
    Topic {
        name: TRACK_LEFT_HAND,
        kind: Kind::EllipseTrack,
        about: "hand ellipse, left image",
    },
    Topic {
        name: TRACK_RIGHT_HAND,
        kind: Kind::EllipseTrack,
        about: "hand ellipse, right image",
    },
    Topic {
        name: POSE_OBJECT,
        kind: Kind::Pose3d,
        about: "reconstructed object axis",
    },
    Topic {
        name: POSE_HAND,
        kind: Kind::Pose3d,
        about: "reconstructed hand axis",
    },
    Topic {
        name: ARM_VELOCITY,
        kind: Kind::ArmVelocityCommand,
        about: "servo velocity command",
    },
    Topic {
        name: ARM_POSE_TARGET,
        kind: Kind::ArmPoseTarget,
        about: "open-loop pose target",
    },
    Topic {
        name: ARM_GRIPPER,
        kind: Kind::GripperCommand,
        about: "gripper open/close",
    },
    Topic {
        name: ARM_STATE,
        kind: Kind::ArmState,
        about: "arm joint and TCP state",
    },
    Topic {
        name: HEAD_COMMAND,
        kind: Kind::HeadCommand,
        about: "head joint command",
    },
    Topic {
        name: HEAD_STATE,
        kind: Kind::HeadState,
        about: "head joint state",
    },
    Topic {
        name: GROUND_TRUTH,
        kind: Kind::GroundTruth,
        about: "simulator truth (evaluation only)",
    },
    Topic {
        name: SIM_TOOL_POSE,
        kind: Kind::SimToolPose,
        about: "simulated arm's true tool pose (simulator only)",
    },
    Topic {
        name: SERVO_STATUS,
        kind: Kind::ServoStatus,
        about: "servo phase and errors",
    },
    Topic {
        name: CALIB_POINT,
        kind: Kind::CalibPoint,
        about: "calibration rig's points: marker sightings",
    },
    Topic {
        name: BRIDGE_STATUS,
        kind: Kind::BridgeStatus,
        about: "this host's bridge: peer clock offset, counters",
    },
    Topic {
        name: GRASP_SPEC,
        kind: Kind::GraspSpec,
        about: "a grasp specified on a face: midpoint, normal, closing",
    },
    Topic {
        name: SERVO_SPEC,
        kind: Kind::GraspSpec,
        about: "the grasp spec the servo acts on (again every second)",
    },
    Topic {
        name: DEMO_FRAMES,
        kind: Kind::Frame,
        about: "demo frames (foundation smoke test)",
    },
    Topic {
        name: BENCH_FRAMES,
        kind: Kind::Frame,
        about: "transport benchmark frames",
    },
    Topic {
        name: BENCH_ACK,
        kind: Kind::Stamp,
        about: "transport benchmark acknowledgements",
    },
];

/// Looks a topic up by its full name or by the part after `stereograsp/`.
pub fn find(name: &str) -> Option<&'static Topic> {
    let full = name.trim_start_matches('/');
    ALL.iter()
        .find(|t| t.name == full || t.name.strip_prefix("stereograsp/") == Some(full))
}

/// The track topic of one camera and target.
pub fn track(camera: crate::CameraId, target: crate::TargetId) -> &'static str {
    use crate::{CameraId::*, TargetId::*};
    match (camera, target) {
        (Left, Object) => TRACK_LEFT_OBJECT,
        (Right, Object) => TRACK_RIGHT_OBJECT,
        (Left, Hand) => TRACK_LEFT_HAND,
        (Right, Hand) => TRACK_RIGHT_HAND,
    }
}

pub fn camera(camera: crate::CameraId) -> &'static str {
    match camera {
        crate::CameraId::Left => CAMERA_LEFT,
        crate::CameraId::Right => CAMERA_RIGHT,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_topic_constant_is_in_the_table() {
        for name in [
            CAMERA_LEFT,
            CAMERA_RIGHT,
            TRACK_LEFT_OBJECT,
            TRACK_RIGHT_OBJECT,
            TRACK_LEFT_HAND,
            TRACK_RIGHT_HAND,
            POSE_OBJECT,
            POSE_HAND,
            ARM_VELOCITY,
            ARM_POSE_TARGET,
            ARM_GRIPPER,
            ARM_STATE,
            SERVO_STATUS,
            HEAD_COMMAND,
            HEAD_STATE,
            GROUND_TRUTH,
            SIM_TOOL_POSE,
            CALIB_POINT,
            DEMO_FRAMES,
            BENCH_FRAMES,
            BENCH_ACK,
        ] {
            assert!(find(name).is_some(), "{name} is missing from ALL");
        }
    }

    #[test]
    fn names_are_unique_and_findable() {
        for (i, a) in ALL.iter().enumerate() {
            for b in &ALL[i + 1..] {
                assert_ne!(a.name, b.name);
            }
            assert_eq!(find(a.name), Some(a));
        }
        assert_eq!(find("camera/left").map(|t| t.name), Some(CAMERA_LEFT));
        assert!(find("camera/middle").is_none());
    }
}
