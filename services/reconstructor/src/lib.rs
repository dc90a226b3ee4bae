//! The reconstructor's pure parts: pairing left and right tracks by frame, and the
//! stereo estimator of a target's position and axis. What it is not: no bus, no clock —
//! the `sg-reconstructor` binary (src/main.rs, src/run.rs) is the thin shell.

pub mod estimate;
pub mod pairing;
