//! Simulated 6-DOF serial arm: standard-DH kinematics, the world-frame geometric Jacobian,
//! damped-least-squares velocity resolution under joint speed and position limits, and a
//! command state machine (`ArmSim`) stepped by the caller with an explicit `dt`.
//!
//! The sim keeps TWO models of the same arm: the TRUE one places the hand in the simulated
//! scene (ground truth, what the renderer draws), the BELIEVED one is the controller's model
//! (interprets Cartesian commands, produces reported poses). A base calibration error
//! therefore shows up exactly as in the real system: a pose target given in world
//! coordinates lands the real hand off by that error.
//!
//! It is NOT a dynamics simulator (no masses, torques, collisions or self-collision), does
//! no IO, reads no clock and parses no files (`ArmConfig` is a serde type; the service reads
//! the TOML).

mod dls;
mod model;
mod sim;

pub use dls::{
    AdaptiveDamping, DlsParams, StepOutcome, dls_solve, resolve_step, resolve_step_with_free_axis,
};
pub use model::{ArmConfig, ArmModel, DOF, Joint, JointConfig, JointVector, PoseConfig};
pub use sim::{ArmSim, Gripper, GripperCommand, MoveLimits, MoveStatus, Twist, UnreachableReason};

/// Invalid models, configs or commands. Algorithm outcomes (reached, unreachable, limits
/// hit) are reported through `MoveStatus` / `StepOutcome`, not here.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ArmError {
    #[error("joint {joint}: non-finite DH parameter or limit")]
    NonFinite { joint: usize },
    #[error("joint {joint}: empty position range [{min}, {max}] rad")]
    EmptyRange { joint: usize, min: f64, max: f64 },
    #[error("joint {joint}: speed limit must be > 0, got {value} rad/s")]
    BadSpeedLimit { joint: usize, value: f64 },
    #[error("tool offset or base pose is not finite")]
    NonFinitePose,
    #[error("expected 6 joints, got {0}")]
    JointCount(usize),
    #[error("home joint positions lie outside the joint limits")]
    HomeOutsideLimits,
    #[error("true and believed models must share joints and limits (only the base may differ)")]
    ModelMismatch,
    #[error("time step and times must be finite and dt > 0")]
    BadTime,
    #[error("non-finite command")]
    BadCommand,
    #[error("move limits must be finite and > 0")]
    BadMoveLimits,
}

#[cfg(test)]
mod test_util {
    /// Small deterministic generator so tests need no extra crate.
    pub struct Lcg(u64);

    impl Lcg {
        pub fn new(seed: u64) -> Self {
            Self(
                seed.wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407),
            )
        }

        pub fn next_f64(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }

        pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
            lo + (hi - lo) * self.next_f64()
        }
    }
}
