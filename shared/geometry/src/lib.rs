//! Pure geometry for the stereo head: pinhole cameras, the configurable head kinematic
//! chain (world <- ptu base <- gaze <- camera, interactive-grasp paper eq. 2 and 4, or a
//! shared-neck chain), a gaze (centring) solver, linear least-squares triangulation
//! (interactive-grasp eq. 3–5) and stereo reconstruction of ellipse axes
//! (stereo-ellipses paper, Sec. 3.2, plus an optional minor-axis orientation).
//!
//! It is NOT: an IO layer, a config-file parser (parameter structs derive serde; the
//! services parse), a calibration tool, or anything that reads a clock or the bus.
//!
//! Conventions (project-wide): world x right, y forward, z up, origin midway between the
//! pan/tilt units; camera x right / y down / z optical axis; OpenCV pixels (centres at
//! integers); poses named `a_from_b`; metres and radians.

pub mod axis;
pub mod axis_fusion;
pub mod box_fit;
pub mod camera;
pub mod extent;
pub mod face;
pub mod grid;
pub mod head;
pub mod line_axis;
pub mod rng;
pub mod silhouette;
pub mod triangulate;

pub use axis::{
    AxisConfig, AxisReconstruction, EllipseObservation, MinorAxis, MinorAxisOutcome, MinorConfig,
    MinorRejection, Pairing, StereoViews, reconstruct_axis,
};
pub use camera::{CameraView, Intrinsics};
pub use head::{
    CameraChainParams, CameraId, GazeSolution, HeadJoints, HeadModel, HeadParams, JointParams,
    LinkParams, MAX_HEAD_JOINTS,
};
pub use triangulate::{Observation, Triangulation, triangulate_dlt, triangulate_linear};

/// Errors from invalid inputs or models. Algorithm outcomes (e.g. an ill-conditioned minor
/// axis, a clamped gaze) are reported in result types instead.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GeometryError {
    #[error("expected {expected} head joints, got {got}")]
    JointCountMismatch { expected: usize, got: usize },
    #[error("a head may have at most {max} joints, got {got}")]
    TooManyJoints { max: usize, got: usize },
    #[error("{camera:?} chain link {link} refers to joint {joint}, but the head has {count}")]
    JointIndexOutOfRange {
        camera: CameraId,
        link: usize,
        joint: usize,
        count: usize,
    },
    #[error("joint {joint} has limits min {min} > max {max}")]
    InvalidJointLimits { joint: usize, min: f64, max: f64 },
    #[error("{what} must be finite and non-degenerate")]
    InvalidParameter { what: &'static str },
    #[error("non-finite input: {what}")]
    NonFinite { what: &'static str },
    #[error("triangulation needs at least 2 views, got {got}")]
    TooFewViews { got: usize },
    #[error("triangulation is ill-conditioned (normal-matrix condition number {condition:.3e})")]
    IllConditioned { condition: f64 },
    #[error("no pairing of the axis endpoints lies in front of both cameras")]
    NoValidPairing,
    #[error("the reconstructed axis has zero length")]
    DegenerateAxis,
}
