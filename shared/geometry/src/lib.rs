//! Pure geometry for the stereo head: pinhole cameras, the pan/tilt frame chain,
//! triangulation. No IO, no clock, no bus.
pub mod camera;
