//! The pipeline's stages as pure steps on bus messages: a frame to an
//! [`messages::EllipseTrack`] (the tracker), left/right tracks to a [`messages::Pose3d`]
//! (the reconstructor), poses to the servo's input and the rule for when it steps (the
//! servo), and the validated configs of those stages.
//!
//! Why a crate of its own: the services (`sg-tracker`, `sg-reconstructor`, `sg-servo`)
//! and `grasp bench pipeline`'s one-process baseline must run the same code per stage,
//! so the measured cost of running them as separate processes is only the process
//! boundary. What it is not: no bus, no clock, no file reads (a tracker model's
//! reference image is read by the caller's loader), no logging.

pub mod bridge;
pub mod calib_rig;
pub mod gaze_search;
pub mod grasp_spec;
pub mod head_source;
pub mod reconstruct;
pub mod servo_config;
pub mod servo_hold;
pub mod servo_io;
pub mod servo_step;
pub mod servo_sync;
pub mod track;
pub mod tracker_config;

/// A config that does not validate; the text names the file and the key.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct ConfigError(pub String);
