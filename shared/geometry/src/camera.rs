//! Pinhole intrinsics shared by the renderer (true values) and the reconstructor
//! (calibrated values).

/// Pinhole intrinsics in pixels; image x right, y down, camera z along the optical axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: u32,
    pub height: u32,
}

impl Intrinsics {
    /// Projects a point given in the camera frame. `None` behind the camera.
    pub fn project(&self, p: &nalgebra::Point3<f64>) -> Option<nalgebra::Point2<f64>> {
        if p.z <= 0.0 {
            return None;
        }
        Some(nalgebra::Point2::new(
            self.fx * p.x / p.z + self.cx,
            self.fy * p.y / p.z + self.cy,
        ))
    }
}
