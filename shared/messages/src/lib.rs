//! Every type that crosses a process boundary in stereograsp, and the topic names.
//!
//! What it is: plain `#[repr(C)]` data (`Copy`, no pointers, no heap) that iceoryx2 can
//! place in shared memory, each with an explicit `#[type_name]` so two binaries agree on
//! it, plus the single table of topic names. Camera frames are a `[u8]` payload with a
//! [`FrameHeader`] user header.
//!
//! What it is not: no logic beyond decoding small enums, no IO, no iceoryx2 ports (that
//! is the `bus` crate). Enumerations travel as `u32` codes because a Rust enum read from
//! shared memory with an unknown discriminant would be undefined behaviour; the typed
//! accessors decode them and report unknown codes.
//!
//! Every derived message carries the [`Stamp`] of the frame it comes from (sequence
//! number and capture time) and a [`StageTimes`] record of when each stage published,
//! so latency can be traced from capture to arm command.

pub mod bridge;
pub use bridge::BridgeStatus;
pub mod summary;
pub mod topics;

// Pod: every bit pattern valid and no padding, checked by the derive at compile time,
// so a message may be viewed as its bytes (recordings) and read back from them.
use bytemuck::{Pod, Zeroable};
use iceoryx2::prelude::ZeroCopySend;

/// Most head joints any supported head has (two pan/tilt units use 4; a neck plus eyes
/// up to 6).
pub const MAX_HEAD_JOINTS: usize = 6;
/// Joints of the simulated arm.
pub const ARM_JOINTS: usize = 6;

/// Identifies the frame a message derives from: the camera's sequence number and its
/// capture time on CLOCK_MONOTONIC, in nanoseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend, Pod, Zeroable)]
#[type_name("stereograsp::Stamp")]
#[repr(C)]
pub struct Stamp {
    pub seq: u64,
    pub capture_ns: u64,
}

/// The pipeline stages, in order; index into [`StageTimes`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(usize)]
pub enum Stage {
    Camera = 0,
    Tracker = 1,
    Reconstructor = 2,
    Servo = 3,
    Arm = 4,
}

impl Stage {
    pub const ALL: [Stage; 5] = [
        Stage::Camera,
        Stage::Tracker,
        Stage::Reconstructor,
        Stage::Servo,
        Stage::Arm,
    ];
    pub fn name(self) -> &'static str {
        match self {
            Stage::Camera => "camera",
            Stage::Tracker => "tracker",
            Stage::Reconstructor => "reconstructor",
            Stage::Servo => "servo",
            Stage::Arm => "arm",
        }
    }
}

/// CLOCK_MONOTONIC times (ns) of each stage that touched a message; 0 = not passed. A
/// stage copies its inputs' record and fills its own slots.
///
/// Slots 0..5 hold each [`Stage`]'s publish time. Slots 5..8 hold when the tracker, the
/// reconstructor and the servo began their own work on it (its input in hand, read off
/// the bus): with both, a span between two stages splits into the hand-over (publish,
/// wake-up, receive, and any wait behind the stage's other work) and the stage's work
/// on this message, which is what tells transport from compute when a latency profile
/// is read.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend, Pod, Zeroable)]
#[type_name("stereograsp::StageTimes")]
#[repr(C)]
pub struct StageTimes {
    pub publish_ns: [u64; 8],
}

impl StageTimes {
    pub fn set(&mut self, stage: Stage, ns: u64) {
        self.publish_ns[stage as usize] = ns;
    }
    pub fn get(&self, stage: Stage) -> Option<u64> {
        match self.publish_ns[stage as usize] {
            0 => None,
            t => Some(t),
        }
    }
    /// The slot of a stage's input time: only the stages between two hops have one
    /// (the camera's input is the exposure, the arm's is outside the pipeline).
    fn received_slot(stage: Stage) -> Option<usize> {
        match stage {
            Stage::Tracker => Some(5),
            Stage::Reconstructor => Some(6),
            Stage::Servo => Some(7),
            Stage::Camera | Stage::Arm => None,
        }
    }
    /// Records when `stage` had its input in hand; a no-op for the camera and the arm.
    pub fn set_received(&mut self, stage: Stage, ns: u64) {
        if let Some(i) = Self::received_slot(stage) {
            self.publish_ns[i] = ns;
        }
    }
    pub fn received(&self, stage: Stage) -> Option<u64> {
        match self.publish_ns[Self::received_slot(stage)?] {
            0 => None,
            t => Some(t),
        }
    }
    /// Combines the records of two inputs (e.g. left and right tracks), since the output
    /// waited for both: the later publish time of each stage, and with it the input time
    /// of that same input, so a stage's input and publish times always come from one
    /// message (the later one) and its work is one message's work.
    pub fn merge_latest(&self, other: &StageTimes) -> StageTimes {
        let mut out = *self;
        for stage in Stage::ALL {
            let (a, b) = (
                self.publish_ns[stage as usize],
                other.publish_ns[stage as usize],
            );
            if b > a {
                out.publish_ns[stage as usize] = b;
            }
            if let Some(i) = Self::received_slot(stage) {
                out.publish_ns[i] = match b.cmp(&a) {
                    std::cmp::Ordering::Greater => other.publish_ns[i],
                    std::cmp::Ordering::Less => self.publish_ns[i],
                    std::cmp::Ordering::Equal => self.publish_ns[i].max(other.publish_ns[i]),
                };
            }
        }
        out
    }
}

/// A code read from shared memory that names no known variant.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UnknownCode {
    pub field: &'static str,
    pub code: u32,
}

impl std::fmt::Display for UnknownCode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "unknown {} code {}", self.field, self.code)
    }
}
impl std::error::Error for UnknownCode {}

macro_rules! code_enum {
    ($(#[$m:meta])* $name:ident, $field:literal { $($var:ident = $val:literal),+ $(,)? }) => {
        $(#[$m])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        #[repr(u32)]
        pub enum $name { $($var = $val),+ }
        impl $name {
            pub fn code(self) -> u32 { self as u32 }
            pub fn from_code(code: u32) -> Result<Self, UnknownCode> {
                match code {
                    $($val => Ok($name::$var),)+
                    _ => Err(UnknownCode { field: $field, code }),
                }
            }
        }
    };
}

pub mod spec;
pub use spec::{GraspSpec, MAX_SPEC_CORNERS, NormalSource};

code_enum!(
    /// Which camera of the stereo head.
    CameraId, "camera" { Left = 0, Right = 1 }
);
code_enum!(
    /// Pixel layout of a frame payload.
    PixelFormat, "pixel_format" { Rgb8 = 1, Gray8 = 2, Raw = 3 }
);
code_enum!(
    /// What a tracker or reconstructor follows.
    TargetId, "target" { Object = 0, Hand = 1 }
);
code_enum!(
    /// Tracker outcome carried by [`EllipseTrack`].
    TrackStatus, "track_status" { Tracked = 1, Lost = 2 }
);
code_enum!(
    /// Reconstructor outcome carried by [`Pose3d`].
    PoseStatus, "pose_status" { Valid = 1, MissingLeft = 2, MissingRight = 3, Lost = 4, IllConditioned = 5 }
);
code_enum!(
    /// What the arm is doing.
    ArmMotion, "arm_motion" { Idle = 0, Velocity = 1, MovingToTarget = 2, Reached = 3, Unreachable = 4 }
);
code_enum!(
    /// Why a pose target (or a grasp) cannot be reached: `OutOfReach` beyond the arm's
    /// reach sphere, `Stalled` the move stopped short (joint limits, a singularity).
    Unreachability, "unreachability" { None = 0, OutOfReach = 1, Stalled = 2 }
);
code_enum!(
    /// Which constraint fixed a reconstructed axis: none (the two views alone), the
    /// support plane (an object lying on it), the support normal (standing on it).
    AxisConstraint, "axis_constraint" { None = 0, Lying = 1, Upright = 2 }
);

/// User header of every camera frame; the payload is `height * stride` bytes.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[type_name("stereograsp::FrameHeader")]
#[repr(C)]
pub struct FrameHeader {
    pub seq: u64,
    /// CLOCK_MONOTONIC ns at which the image was exposed (rendered, for the simulator).
    pub capture_ns: u64,
    /// CLOCK_MONOTONIC ns at which the camera process sent it.
    pub publish_ns: u64,
    pub width: u32,
    pub height: u32,
    /// Bytes per row.
    pub stride: u32,
    /// [`PixelFormat`] code.
    pub pixel_format: u32,
    /// [`CameraId`] code.
    pub camera: u32,
    /// How many entries of `head_joints` are meaningful.
    pub head_joint_count: u32,
    /// Head joint angles (rad) at capture, in the head model's joint order.
    pub head_joints: [f64; MAX_HEAD_JOINTS],
}

impl FrameHeader {
    /// The header of an RGB8 image from `camera`, sent at `publish_ns`, with the head
    /// joints at capture (at most [`MAX_HEAD_JOINTS`]; more are cut). The camera and
    /// the bench's one-process baseline build their headers here, so they agree.
    #[allow(clippy::too_many_arguments)]
    pub fn rgb8(
        camera: CameraId,
        seq: u64,
        capture_ns: u64,
        publish_ns: u64,
        width: u32,
        height: u32,
        stride: u32,
        joints: &[f64],
    ) -> FrameHeader {
        let n = joints.len().min(MAX_HEAD_JOINTS);
        let mut head_joints = [0.0; MAX_HEAD_JOINTS];
        head_joints[..n].copy_from_slice(&joints[..n]);
        FrameHeader {
            seq,
            capture_ns,
            publish_ns,
            width,
            height,
            stride,
            pixel_format: PixelFormat::Rgb8.code(),
            camera: camera.code(),
            head_joint_count: n as u32,
            head_joints,
        }
    }

    pub fn stamp(&self) -> Stamp {
        Stamp {
            seq: self.seq,
            capture_ns: self.capture_ns,
        }
    }
    pub fn camera_id(&self) -> Result<CameraId, UnknownCode> {
        CameraId::from_code(self.camera)
    }
    pub fn format(&self) -> Result<PixelFormat, UnknownCode> {
        PixelFormat::from_code(self.pixel_format)
    }
    /// Bytes a payload of this geometry must hold.
    pub fn payload_len(&self) -> usize {
        self.stride as usize * self.height as usize
    }
    pub fn joints(&self) -> &[f64] {
        let n = (self.head_joint_count as usize).min(MAX_HEAD_JOINTS);
        &self.head_joints[..n]
    }
}

/// One tracker's ellipse for one frame (OpenCV RotatedRect conventions: `size[1]` is the
/// major axis, `angle_deg` in [0, 180)).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[type_name("stereograsp::EllipseTrack")]
#[repr(C)]
pub struct EllipseTrack {
    pub stamp: Stamp,
    pub stages: StageTimes,
    pub camera: u32,
    pub target: u32,
    /// [`TrackStatus`] code; on `Lost` the geometry fields are zero and meaningless.
    pub status: u32,
    /// Tracker-specific reason code when lost (0 when tracked).
    pub lost_reason: u32,
    /// Search window after this frame, [x, y, w, h] pixels.
    pub window: [i32; 4],
    pub center: [f64; 2],
    pub size: [f64; 2],
    pub angle_deg: f64,
    /// Major-axis endpoints.
    pub p1: [f64; 2],
    pub p2: [f64; 2],
    /// Minor-axis endpoints.
    pub q1: [f64; 2],
    pub q2: [f64; 2],
    /// Back-projection mass (m00 / 255) inside the final window.
    pub mass: f64,
    /// Sub-pixel centroid (first moments). `center` is OpenCV's box centre, the centre
    /// of an integer window; stereo wants this one.
    pub centroid: [f64; 2],
    /// Major-axis endpoints about `centroid`, direction from the central moments.
    pub axis_p1: [f64; 2],
    pub axis_p2: [f64; 2],
    pub head_joint_count: u32,
    /// Explicit, so the struct has no implicit padding: recordings copy its bytes.
    pub _pad: u32,
    /// Copied from the frame so the reconstructor needs nothing else.
    pub head_joints: [f64; MAX_HEAD_JOINTS],
}

/// A reconstructed 3D axis pose of the object or the hand, in the world frame.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[type_name("stereograsp::Pose3d")]
#[repr(C)]
pub struct Pose3d {
    pub stamp: Stamp,
    pub stages: StageTimes,
    pub target: u32,
    /// [`PoseStatus`] code.
    pub status: u32,
    /// Midpoint of the reconstructed major axis (m).
    pub position: [f64; 3],
    /// Unit major axis.
    pub axis: [f64; 3],
    /// Full orientation as a quaternion [x, y, z, w] when `has_orientation != 0`.
    pub orientation: [f64; 4],
    pub has_orientation: u32,
    /// The hand's blob overlapped the object's in the left (bit 0) or right (bit 1)
    /// image, where a partly hidden blob would pull the axis and centre: the object's
    /// estimate is then held from the last frame it was in full view (up to
    /// `stages::reconstruct::MAX_HOLD_NS`), or measured anyway when there is none.
    /// Zero: in full view, measured this frame.
    pub hidden: u32,
    /// RMS reprojection residual of the triangulated endpoints (px).
    pub residual_px: f64,
    /// How much worse the other endpoint pairing was (px); small = ambiguous.
    pub pairing_margin_px: f64,
    /// Angle between the planes back-projected from the two image axes (deg): how well
    /// the axis direction is conditioned (small = axis near the epipolar plane).
    pub plane_angle_deg: f64,
    /// Standard deviation of the axis direction (deg, its worst direction) after the
    /// fusion over frames; infinite when the axis is not measured.
    pub axis_std_deg: f64,
    /// Standard deviation of the position (m, its worst direction).
    pub position_std_m: f64,
    /// [`AxisConstraint`] code.
    pub axis_constraint: u32,
    /// Frames fused into this estimate.
    pub fused_frames: u32,
}

/// Cartesian velocity for the arm: `linear` is the velocity of the tool centre point and
/// `angular` the angular velocity, both in world coordinates. The arm falls back to zero
/// velocity when no newer command arrives within `valid_for_ns`.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[type_name("stereograsp::ArmVelocityCommand")]
#[repr(C)]
pub struct ArmVelocityCommand {
    pub stamp: Stamp,
    pub stages: StageTimes,
    pub seq: u64,
    pub linear: [f64; 3],
    pub angular: [f64; 3],
    pub valid_for_ns: u64,
    /// World axis about which rotation is left free (zero vector: none). Aligning a
    /// line needs two rotations; leaving the roll about it to the arm keeps its wrist
    /// away from its limits.
    pub free_axis: [f64; 3],
}

/// Open-loop move of the tool centre point to a world pose.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[type_name("stereograsp::ArmPoseTarget")]
#[repr(C)]
pub struct ArmPoseTarget {
    pub stamp: Stamp,
    pub seq: u64,
    pub position: [f64; 3],
    /// Quaternion [x, y, z, w].
    pub orientation: [f64; 4],
    pub max_linear_speed: f64,
    pub max_angular_speed: f64,
    /// Proportional gain on the pose error before the speed clip (1/s): how briskly
    /// the move ends (a rig that only needs the arm still, wherever it stops, moves
    /// briskly). Zero: the arm's default.
    pub gain: f64,
    /// Where the tool must be able to go on from the target, in the world (m): a
    /// grasp's final approach. Zero: nowhere. The arm checks both legs before it moves
    /// and refuses the target as unreachable when either would not arrive.
    pub approach: [f64; 3],
    /// A world axis the tool's rotation about is left free on the way (a line
    /// alignment, as the closed-loop servo's commands leave it); zero: none.
    pub free_axis: [f64; 3],
    /// 1: only check the move (both legs, from where the arm is now) and answer in
    /// [`ArmState::checked_seq`] / [`ArmState::check`], without moving.
    pub check_only: u32,
    pub _pad: u32,
}

/// Open or close the gripper.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[type_name("stereograsp::GripperCommand")]
#[repr(C)]
pub struct GripperCommand {
    pub seq: u64,
    pub time_ns: u64,
    /// 1 = close, 0 = open.
    pub close: u32,
    pub _pad: u32,
}

/// What the arm reports about itself (through its *believed* base pose).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[type_name("stereograsp::ArmState")]
#[repr(C)]
pub struct ArmState {
    pub seq: u64,
    pub time_ns: u64,
    pub joints: [f64; ARM_JOINTS],
    pub joint_velocities: [f64; ARM_JOINTS],
    pub tcp_position: [f64; 3],
    /// Quaternion [x, y, z, w].
    pub tcp_orientation: [f64; 4],
    pub gripper_width: f64,
    /// [`ArmMotion`] code.
    pub motion: u32,
    /// [`Unreachability`] code of the pose target `pose_target_seq` (0 unless
    /// `motion` is `Unreachable`).
    pub unreachable: u32,
    /// Stamp and stage record of the last velocity command applied, so the latency
    /// from capture to arm command is visible at the arm.
    pub last_command_stamp: Stamp,
    pub last_command_stages: StageTimes,
    /// `seq` of the last pose target accepted (`u64::MAX`: none yet).
    pub pose_target_seq: u64,
    /// `seq` of the last check-only pose target answered (`u64::MAX`: none yet).
    pub checked_seq: u64,
    /// Its answer: an [`Unreachability`] code (0: the arm can make that move).
    pub check: u32,
    pub _pad: u32,
}

/// Position command for the head joints (rad).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[type_name("stereograsp::HeadCommand")]
#[repr(C)]
pub struct HeadCommand {
    pub seq: u64,
    pub time_ns: u64,
    pub joint_count: u32,
    pub _pad: u32,
    pub joints: [f64; MAX_HEAD_JOINTS],
}

/// Head joint state (rad, rad/s).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[type_name("stereograsp::HeadState")]
#[repr(C)]
pub struct HeadState {
    pub seq: u64,
    pub time_ns: u64,
    pub joint_count: u32,
    pub moving: u32,
    pub joints: [f64; MAX_HEAD_JOINTS],
    pub velocities: [f64; MAX_HEAD_JOINTS],
}

/// True poses from the simulator, for evaluation only: no control stage subscribes.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[type_name("stereograsp::GroundTruth")]
#[repr(C)]
pub struct GroundTruth {
    pub seq: u64,
    pub time_ns: u64,
    pub target_position: [f64; 3],
    pub target_axis: [f64; 3],
    pub hand_position: [f64; 3],
    pub hand_axis: [f64; 3],
    /// The target's full pose and shape, for judging a grasp on one of its faces:
    /// quaternion [x, y, z, w] of its own frame, its extents in that frame (m), its
    /// [`TargetShape`] code.
    pub target_orientation: [f64; 4],
    pub target_size: [f64; 3],
    pub target_shape: u32,
    pub _pad: u32,
}

code_enum!(
    /// The simulated target's primitive.
    TargetShape, "target_shape" { Box = 1, Cylinder = 2, Ellipsoid = 3 }
);

/// The arm's TRUE tool pose, published by the simulated arm for the simulated cameras
/// (which must draw the hand where it really is). Simulator-only, like [`GroundTruth`].
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[type_name("stereograsp::SimToolPose")]
#[repr(C)]
pub struct SimToolPose {
    pub seq: u64,
    pub time_ns: u64,
    pub position: [f64; 3],
    /// Quaternion [x, y, z, w].
    pub orientation: [f64; 4],
}

code_enum!(
    /// The servo's phase (the stereo-ellipses paper's two phases plus bookkeeping).
    ServoPhase, "servo_phase" { Acquire = 0, ReachPreparation = 1, GraspPreparation = 2, Grasp = 3, Converged = 4, Failed = 5 }
);
code_enum!(
    /// How a servo run ended; `Running` until it has. `Reached`: an open-loop-only run's
    /// move finished (nothing was servoed).
    ServoOutcome, "servo_outcome" { Running = 0, Converged = 1, Timeout = 2, Failed = 3, Reached = 4, Unreachable = 5 }
);

/// What the servo is doing, published every step (for the monitor and the tools).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[type_name("stereograsp::ServoStatus")]
#[repr(C)]
pub struct ServoStatus {
    pub seq: u64,
    pub time_ns: u64,
    /// Stamp of the newest hand pose the step used (zero before the hand is seen).
    pub stamp: Stamp,
    /// [`ServoPhase`] code.
    pub phase: u32,
    /// [`ServoOutcome`] code.
    pub outcome: u32,
    /// |t_h − t_goal| and the angle between the axes, as the servo estimates them.
    pub position_error_m: f64,
    pub theta_deg: f64,
    /// Eq. 2's u = o_t × o_h.
    pub u: [f64; 3],
    /// θ and u at the first grasp-preparation step (the paper's table).
    pub initial_theta_deg: f64,
    pub initial_u: [f64; 3],
    /// The hand's goal relative to the target's centre (world frame, m).
    pub goal_offset: [f64; 3],
    /// The hand's goal axis (the grasp rule's, world frame).
    pub goal_axis: [f64; 3],
    /// `servo::GraspClass` code of the grasp being made (0: none yet).
    pub grasp_class: u32,
    /// [`Unreachability`] code when the outcome is `Unreachable`.
    pub unreachable: u32,
    pub dwell: u32,
    /// Watchdog holds since this servo process started that began after the arm had
    /// been driven: zero velocity on lost or stale poses (a paused or restarting stage,
    /// the target out of view). A restarted servo counts from 0 again.
    pub holds: u32,
    /// `seq` + 1 of the [`GraspSpec`] the servo acts on (0: none; it follows its
    /// trackers or waits for one): how a publisher knows its spec arrived.
    pub spec_seq: u64,
    /// Plane-and-edge mode: how far the arm's believed base is turned about the
    /// support's normal, as the hand's motion shows it (deg; NaN until measured).
    pub base_yaw_deg: f64,
}

/// Most markers a rig point carries (a 5 × 5 plate).
pub const MAX_RIG_MARKERS: usize = 25;

/// One point of the calibration rig (sg-calibrator publishes each as the rig takes it):
/// the head's joints and, per marker seen there, where the arm put it and its pixels.
/// What `grasp calibrate --recording` solves from, so a rig run recorded once is
/// solved anywhere. One message a point, not a sighting: a plate's sixteen at once
/// would overrun a recorder's buffer.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[type_name("stereograsp::CalibPoint")]
#[repr(C)]
pub struct CalibPoint {
    /// The message's number (from 0: a gap is a point lost on the way).
    pub seq: u64,
    pub time_ns: u64,
    /// The head's joints at the frames, [left pan, left tilt, right pan, right tilt]
    /// (rad).
    pub joints: [f64; 4],
    /// How many of the entries below are used.
    pub markers: u32,
    pub _pad: u32,
    /// Per marker: where the arm says it is (its base frame, m), its pixels (OpenCV
    /// convention), which marker of the rig's it is, and where it was seen (bit 0 left,
    /// bit 1 right; a pixel not seen is zero).
    pub marker_m: [[f64; 3]; MAX_RIG_MARKERS],
    pub left_px: [[f64; 2]; MAX_RIG_MARKERS],
    pub right_px: [[f64; 2]; MAX_RIG_MARKERS],
    pub marker_index: [u32; MAX_RIG_MARKERS],
    pub seen: [u32; MAX_RIG_MARKERS],
}

/// Cooperative stop request broadcast by the supervisor on [`topics::CONTROL`].
pub const CONTROL_EVENT_STOP: usize = 1;

#[cfg(test)]
mod tests;
