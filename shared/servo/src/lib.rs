//! Position-based visual servoing for stereograsp: the stereo-ellipses paper's PBVS law
//! (eq. 1–2) on reconstructed axis poses, and its two-phase reach/grasp sequence as a pure
//! state machine (time is an argument).
//!
//! It is NOT: an arm driver, a tracker, an IO or timing layer. It reads no clock and keeps
//! no threads; the servo service feeds it poses and forwards its commands.
//!
//! # Sign convention (checked, see `law` tests)
//! All vectors are in the world frame. The arm accepts a twist `(v, ω)` where `v` is the
//! linear velocity of the end-effector **point** and `ω` the angular velocity.
//! With the hand position `t_h`, target `t_t`, `e = t_h − t_t` and the rotation vector
//! `θu` (u unit), this crate computes
//! * the spatial twist (velocity of the body point at the world origin):
//!   `v_s = −λ(e + [t_h]× θu)`, `ω = −λ θu`;
//! * the point twist at the hand: `v_h = v_s + ω × t_h = −λ e`, `ω = −λ θu`.
//!
//! So the hand moves straight to the target, `ė = −λe`, while rotating about the common
//! normal of the two axes, `θ̇ = −λθ`: a decoupled exponential decrease.
//!
//! The paper prints `v = −λ((t_t − t_h) + [t_h]× θu)`. That is ViSP's eye-in-hand PBVS
//! (`vpFeatureTranslation(cMo)` with s = t_h, s* = t_t, `vpFeatureThetaU(cdRc)`), in which
//! `s` is the object's position in the *moving camera* frame and `v` the camera's own
//! velocity, so `ṡ = −v + [s]×ω`: the minus sign is physical there. Read as the world
//! velocity of a hand at world position `t_h`, as the paper uses it, the printed sign
//! drives the hand away from the target (test `paper_printed_sign_diverges`). It is a
//! convention carried over from the camera-frame law, not a different definition that
//! works here; this crate uses `e = t_h − t_t`.
//!
//! # Axis sign
//! An ellipse axis is a line. Before eq. 2 the hand axis is flipped if needed so that
//! `o_t · o_h ≥ 0`; then `u = o_t × o_h`, `θ = asin‖u‖ ∈ [0, π/2]` (computed as
//! `atan2(‖u‖, o_t·o_h)`, identical in that range and accurate near π/2). `ω = −λθû`
//! turns `o_h` toward `o_t` (rotation about `−û` = `o_h × o_t`).

pub mod grasp;
pub mod hand_axis;
pub mod law;
pub mod machine;

pub use grasp::{Grasp, GraspClass, GraspRule, SupportPlane};
pub use hand_axis::{FusedHandAxis, KinematicAxisPrior};
pub use law::{AxisPose, Convergence, PbvsGains, PbvsOutput, Twist, pbvs_law, saturate};
pub use machine::{
    ApproachRule, Outcome, Phase, SafeOffset, Servo, ServoCommand, ServoConfig, ServoInput,
    StepOutput, TrackedPose, ZeroReason, align_axis,
};

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ServoError {
    #[error("invalid servo parameter: {what}")]
    InvalidParameter { what: &'static str },
    #[error("non-finite pose input: {what}")]
    NonFinite { what: &'static str },
}
