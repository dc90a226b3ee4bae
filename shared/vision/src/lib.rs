//! CAMSHIFT colour tracking, bit-for-bit with OpenCV's `cv::CamShift` pipeline.
//!
//! What it is: pure image code over borrowed frames ([`RgbView`] never copies the
//! shared-memory frame): OpenCV's 8-bit RGB->HSV fixed-point conversion ([`hsv`]), the
//! hue histogram model with calcHist / normalize / calcBackProject rules ([`HueModel`]),
//! `meanShift` / `CamShift` with OpenCV's termination and window rules ([`camshift`]),
//! a fast path that evaluates the back-projection only inside the windows CamShift reads
//! ([`fast`]), a tracking state machine with loss detection and full-frame re-acquisition
//! ([`Tracker`]) and [`opencv_step`], a plain replica of one frame of OpenCV's camshift
//! sample used for conformance against `cv2`.
//!
//! What it is NOT: no IO, no image decoding, no clock, no threads, no bus. Timing lives in
//! the callers (the `grasp track --bench` subcommand and this crate's bench).
//!
//! Conventions: pixels as in OpenCV (integer indices, centres at integer coordinates,
//! x right, y down); angles in degrees only where OpenCV reports degrees
//! ([`RotatedRect::angle_deg`]).

// Tests may unwrap (house rule: no unwrap outside tests).
#![cfg_attr(test, allow(clippy::unwrap_used))]

pub mod camshift;
pub mod corner;
mod error;
pub mod fast;
pub mod hsv;
mod image;
pub mod marker;
mod model;
mod opencv;
pub mod outline;
mod simd;
mod tracker;

pub use camshift::{
    CamShift, GraySource, MeanShift, MomentSource, Point2, Point2f, RawMoments, Rect, RotatedRect,
    Size2f, TermCriteria, cam_shift, mean_shift,
};
pub use error::VisionError;
pub use fast::{FastBackProjection, FusedKernel, Simd};
pub use hsv::HsvImage;
pub use image::{GrayImage, GrayView, MAX_DIMENSION, RgbView};
pub use model::{HueModel, MaskParams};
pub use opencv::{opencv_initial_model, opencv_step};
pub use tracker::{LostReason, Track, TrackOutcome, Tracker, TrackerConfig};
