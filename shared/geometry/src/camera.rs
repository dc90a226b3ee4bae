//! Pinhole intrinsics shared by the renderer (true values) and the reconstructor
//! (calibrated values), and a posed camera (`CameraView`).

use nalgebra::{Isometry3, Matrix3, Matrix3x4, Point2, Point3, Unit, Vector3};
use serde::{Deserialize, Serialize};

/// Pinhole intrinsics in pixels; image x right, y down, camera z along the optical axis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: u32,
    pub height: u32,
}

impl Intrinsics {
    /// The project default: 640x480, f = 600 px, principal point at the image centre in the
    /// OpenCV pixel-centre convention ((640 - 1) / 2, (480 - 1) / 2).
    pub const DEFAULT_VGA: Intrinsics = Intrinsics {
        fx: 600.0,
        fy: 600.0,
        cx: 319.5,
        cy: 239.5,
        width: 640,
        height: 480,
    };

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

    /// The calibration matrix K (the paper's cP without the [I|0] part).
    pub fn matrix(&self) -> Matrix3<f64> {
        Matrix3::new(
            self.fx, 0.0, self.cx, //
            0.0, self.fy, self.cy, //
            0.0, 0.0, 1.0,
        )
    }

    /// Unit ray direction (camera frame) through a pixel.
    pub fn ray(&self, pixel: &Point2<f64>) -> Unit<Vector3<f64>> {
        Unit::new_normalize(Vector3::new(
            (pixel.x - self.cx) / self.fx,
            (pixel.y - self.cy) / self.fy,
            1.0,
        ))
    }

    /// True when the pixel lies on the sensor (pixel centres at integers, so the valid
    /// continuous range is [-0.5, width - 0.5)).
    pub fn contains(&self, pixel: &Point2<f64>) -> bool {
        pixel.x >= -0.5
            && pixel.y >= -0.5
            && pixel.x < f64::from(self.width) - 0.5
            && pixel.y < f64::from(self.height) - 0.5
    }
}

impl Default for Intrinsics {
    fn default() -> Self {
        Self::DEFAULT_VGA
    }
}

/// A camera at one instant: intrinsics plus `world_from_camera`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraView {
    pub intrinsics: Intrinsics,
    pub world_from_camera: Isometry3<f64>,
}

impl CameraView {
    /// A = K [I | 0] camera_from_world: the interactive-grasp paper's eq. 4 matrix.
    pub fn projection(&self) -> Matrix3x4<f64> {
        let cw = self.world_from_camera.inverse().to_homogeneous();
        let k = self.intrinsics.matrix();
        k * cw.fixed_view::<3, 4>(0, 0)
    }

    /// Optical centre in world coordinates.
    pub fn centre(&self) -> Point3<f64> {
        Point3::from(self.world_from_camera.translation.vector)
    }

    /// Projects a world point; `None` behind the camera.
    pub fn project(&self, world: &Point3<f64>) -> Option<Point2<f64>> {
        self.intrinsics
            .project(&self.world_from_camera.inverse_transform_point(world))
    }

    /// Unit ray direction in world coordinates through a pixel.
    pub fn world_ray(&self, pixel: &Point2<f64>) -> Unit<Vector3<f64>> {
        self.world_from_camera.rotation * self.intrinsics.ray(pixel)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn projection_matrix_matches_project() {
        let view = CameraView {
            intrinsics: Intrinsics::DEFAULT_VGA,
            world_from_camera: Isometry3::from_parts(
                Translation3::new(0.1, -0.2, 0.3),
                UnitQuaternion::from_euler_angles(-1.4, 0.1, 0.2),
            ),
        };
        let a = view.projection();
        let x = Point3::new(0.05, 1.2, -0.1);
        let h = a * x.to_homogeneous();
        let via_a = Point2::new(h.x / h.z, h.y / h.z);
        let Some(direct) = view.project(&x) else {
            panic!("point should be in front")
        };
        assert!((via_a - direct).norm() < 1e-9, "{via_a} vs {direct}");
        let ray = view.world_ray(&direct);
        let along = (x - view.centre()).normalize();
        assert!((ray.into_inner() - along).norm() < 1e-12);
    }

    #[test]
    fn contains_uses_pixel_centre_convention() {
        let k = Intrinsics::DEFAULT_VGA;
        assert!(k.contains(&Point2::new(-0.5, -0.5)));
        assert!(k.contains(&Point2::new(639.49, 479.49)));
        assert!(!k.contains(&Point2::new(639.5, 10.0)));
        assert!(!k.contains(&Point2::new(10.0, -0.51)));
    }
}
