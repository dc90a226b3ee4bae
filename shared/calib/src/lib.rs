//! Calibration of the active head and of the arm's base (interactive-grasp paper
//! §3.1–3.2), pure: solvers over correspondences handed in, no IO, no clock.
//!
//! - [`lm`]: a dense Levenberg–Marquardt least-squares solver with parameter standard
//!   deviations from the Jacobian at the solution;
//! - [`dlt`]: a camera's 3×4 projection matrix from 2D–3D correspondences (Hartley-
//!   normalised DLT) and its split into intrinsics and pose;
//! - [`absolute`]: the rigid transform between two sets of matching 3D points
//!   (absolute orientation, Kabsch), for T_wm;
//! - [`check`]: a calibration's errors on held-out sightings (reprojection, and 3D
//!   against the arm through T_wm).
//!
//! Hand-written rather than a crate: the Rust optimisers (`levenberg-marquardt`,
//! `tiny-solver`, `argmin`) target nalgebra 0.34 while the workspace uses 0.35, and a
//! dense LM over a few dozen parameters is small; it is tested against closed-form
//! problems here and against OpenCV in the test venv.

pub mod absolute;
pub mod check;
pub mod dlt;
pub mod lm;
pub mod ptu;
pub mod sightings;

/// Why a calibration step could not be made. Numbers that are merely poor (a large
/// residual) are reported in the results, not as errors.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibError {
    #[error("{what}: need at least {need}, got {got}")]
    TooFew {
        what: &'static str,
        need: usize,
        got: usize,
    },
    #[error("non-finite input: {what}")]
    NonFinite { what: &'static str },
    #[error("degenerate input: {what}")]
    Degenerate { what: &'static str },
    #[error("the residuals are not finite at the starting point")]
    BadStart,
}
