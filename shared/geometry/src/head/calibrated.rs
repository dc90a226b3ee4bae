//! The head calibration file's content (`grasp calibrate` writes it; the reconstructor
//! and gaze control build their believed head from it; the arm side its believed
//! base): one definition for writer and readers. Parsing the text is the services'
//! (this is serde structs and their validation).

use super::*;
use nalgebra::Point2;

/// The `format` key every calibration file carries.
pub const CALIBRATION_FORMAT: &str = "stereograsp-head-calibration";
/// The layout's version; a reader refuses any other.
pub const CALIBRATION_VERSION: u32 = 1;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationFile {
    pub format: String,
    pub version: u32,
    /// When it was solved, UTC, ISO 8601.
    pub created: String,
    /// What it was solved from.
    pub source: String,
    pub left: CalibratedCamera,
    pub right: CalibratedCamera,
    pub arm: CalibratedArm,
    /// The errors on sightings held out of the solve (absent: none were).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub held_out: Option<CalibrationHeldOut>,
}

/// A calibration's errors on sightings it was not solved from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationHeldOut {
    /// Which were held out, e.g. "every 5th sighting".
    pub which: String,
    /// Reprojection over each camera's pixels (px).
    pub pixels: usize,
    pub rms_px: f64,
    pub max_px: f64,
    /// Triangulated from both cameras against where the arm put the marker through
    /// T_wm (m).
    pub points: usize,
    pub rms_3d_m: f64,
    pub max_3d_m: f64,
}

/// One camera: `world_from_camera = T_wp · Rz(pan + pan_offset) · Rx(tilt +
/// tilt_offset) · T_gc`, the lens `x_d = x (1 + k1 r² + k2 r⁴)` on normalised
/// coordinates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibratedCamera {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub k1: f64,
    pub k2: f64,
    /// T_wp.
    pub ptu_translation_m: [f64; 3],
    pub ptu_rotation_vector: [f64; 3],
    pub pan_offset_deg: f64,
    pub tilt_offset_deg: f64,
    /// T_gc.
    pub camera_translation_m: [f64; 3],
    pub camera_rotation_vector: [f64; 3],
    pub residuals: CalibrationResiduals,
    pub std: CalibrationStd,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationResiduals {
    pub rms_px: f64,
    pub max_px: f64,
    pub sightings: usize,
    /// Sightings dropped as far off the fit.
    pub rejected: usize,
    pub head_poses: usize,
    pub iterations: usize,
    pub converged: bool,
}

/// One standard deviation of each solved value (px, m, degrees).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationStd {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub k1: f64,
    pub k2: f64,
    pub ptu_translation_m: [f64; 3],
    pub ptu_tilt_deg: [f64; 2],
    pub pan_offset_deg: f64,
    pub tilt_offset_deg: f64,
    pub camera_translation_m: [f64; 3],
    pub camera_tilt_deg: [f64; 2],
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibratedArm {
    /// T_wm: the arm's base frame in the world.
    pub world_from_arm_translation_m: [f64; 3],
    pub world_from_arm_rotation_vector: [f64; 3],
}

/// Radial lens distortion of normalised coordinates, `x_d = x (1 + k1 r² + k2 r⁴)`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Radial {
    pub k1: f64,
    pub k2: f64,
}

impl Radial {
    pub fn is_none(&self) -> bool {
        self.k1 == 0.0 && self.k2 == 0.0
    }

    /// The factor a normalised point at squared radius `r2` is scaled by.
    pub fn factor(&self, r2: f64) -> f64 {
        1.0 + self.k1 * r2 + self.k2 * r2 * r2
    }

    /// The pinhole pixel of a distorted one (fixed-point iteration on the normalised
    /// coordinates, as OpenCV's undistortPoints does; a few steps for the distortion
    /// of a camera lens).
    pub fn undistort(&self, k: &Intrinsics, px: Point2<f64>) -> Point2<f64> {
        if self.is_none() {
            return px;
        }
        let (xd, yd) = ((px.x - k.cx) / k.fx, (px.y - k.cy) / k.fy);
        let (mut x, mut y) = (xd, yd);
        for _ in 0..20 {
            let f = self.factor(x * x + y * y);
            if !(f.is_finite() && f > 0.0) {
                break;
            }
            let (nx, ny) = (xd / f, yd / f);
            let done = (nx - x).abs() < 1e-12 && (ny - y).abs() < 1e-12;
            (x, y) = (nx, ny);
            if done {
                break;
            }
        }
        Point2::new(x * k.fx + k.cx, y * k.fy + k.cy)
    }
}

/// The head a calibration file describes: the model, each camera's distortion and
/// T_wm.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibratedHead {
    pub model: HeadModel,
    pub distortion: [Radial; 2],
    pub world_from_arm: Isometry3<f64>,
}

impl CalibrationFile {
    /// The calibrated head, the image size and joint limits taken from `design` (they
    /// are not calibrated). A file of another format or version, one whose solve did
    /// not converge or was made for another image size, or a non-finite value is
    /// refused naming its key.
    pub fn build(&self, design: &PtuHeadConfig) -> Result<CalibratedHead, HeadConfigError> {
        let bad = |key, value: String, reason| Err(HeadConfigError { key, value, reason });
        let world_from_arm = self.world_from_arm()?;
        design.build()?;
        let mut chains = Vec::new();
        let mut distortion = [Radial::default(); 2];
        // Keys per camera (the error type names keys with static strings).
        const KEYS: [[&str; 4]; 2] = [
            [
                "left.residuals.converged",
                "left",
                "left.fx/fy",
                "left.cx/cy",
            ],
            [
                "right.residuals.converged",
                "right",
                "right.fx/fy",
                "right.cx/cy",
            ],
        ];
        for (c, cam) in [&self.left, &self.right].into_iter().enumerate() {
            let [k_conv, k_cam, k_f, k_c] = KEYS[c];
            if !cam.residuals.converged {
                return bad(k_conv, "false".into(), "the solve did not converge");
            }
            let scalars = [
                cam.fx,
                cam.fy,
                cam.cx,
                cam.cy,
                cam.k1,
                cam.k2,
                cam.pan_offset_deg,
                cam.tilt_offset_deg,
            ];
            let vectors = [
                cam.ptu_translation_m,
                cam.ptu_rotation_vector,
                cam.camera_translation_m,
                cam.camera_rotation_vector,
            ];
            if !scalars.iter().all(|v| v.is_finite()) || !vectors.iter().all(finite3) {
                return bad(k_cam, format!("{cam:?}"), "every value must be finite");
            }
            if !(cam.fx > 0.0 && cam.fy > 0.0) {
                return bad(k_f, format!("{}/{}", cam.fx, cam.fy), "must be positive");
            }
            let w = f64::from(design.width);
            let h = f64::from(design.height);
            if !((0.0..w).contains(&cam.cx) && (0.0..h).contains(&cam.cy)) {
                return bad(
                    k_c,
                    format!("{}/{}", cam.cx, cam.cy),
                    "the principal point must lie in the design's image (width/height of [head])",
                );
            }
            distortion[c] = Radial {
                k1: cam.k1,
                k2: cam.k2,
            };
            let (pan, tilt) = (2 * c, 2 * c + 1);
            chains.push(CameraChainParams {
                intrinsics: Intrinsics {
                    fx: cam.fx,
                    fy: cam.fy,
                    cx: cam.cx,
                    cy: cam.cy,
                    width: design.width,
                    height: design.height,
                },
                links: vec![
                    LinkParams::Fixed {
                        translation: cam.ptu_translation_m,
                        rotation_vector: cam.ptu_rotation_vector,
                    },
                    LinkParams::Revolute {
                        axis: [0.0, 0.0, 1.0],
                        joint: pan,
                        offset: cam.pan_offset_deg.to_radians(),
                    },
                    LinkParams::Revolute {
                        axis: [1.0, 0.0, 0.0],
                        joint: tilt,
                        offset: cam.tilt_offset_deg.to_radians(),
                    },
                    LinkParams::Fixed {
                        translation: cam.camera_translation_m,
                        rotation_vector: cam.camera_rotation_vector,
                    },
                ],
                gaze_joints: [pan, tilt],
            });
        }
        let mut params = HeadParams::ptu(&PtuHeadSpec::default());
        params.joints = design_joints(design);
        let right = chains.pop();
        let left = chains.pop();
        let (Some(left), Some(right)) = (left, right) else {
            return bad("left/right", String::new(), "both cameras are needed");
        };
        params.left = left;
        params.right = right;
        let model = HeadModel::from_params(params).map_err(|e| HeadConfigError {
            key: "left/right",
            value: e.to_string(),
            reason: "not a head chain",
        })?;
        Ok(CalibratedHead {
            model,
            distortion,
            world_from_arm,
        })
    }

    /// T_wm alone (what the arm side believes its base to be), the file's format,
    /// version and solve checked as for the head.
    pub fn world_from_arm(&self) -> Result<Isometry3<f64>, HeadConfigError> {
        let bad = |key, value: String, reason| Err(HeadConfigError { key, value, reason });
        if self.format != CALIBRATION_FORMAT {
            return bad(
                "format",
                self.format.clone(),
                "not a stereograsp head calibration",
            );
        }
        if self.version != CALIBRATION_VERSION {
            return bad(
                "version",
                self.version.to_string(),
                "this build reads version 1",
            );
        }
        for (key, cam) in [
            ("left.residuals.converged", &self.left),
            ("right.residuals.converged", &self.right),
        ] {
            if !cam.residuals.converged {
                return bad(key, "false".into(), "the solve did not converge");
            }
        }
        let a = &self.arm;
        if !(finite3(&a.world_from_arm_translation_m) && finite3(&a.world_from_arm_rotation_vector))
        {
            return bad("arm", format!("{a:?}"), "every value must be finite");
        }
        Ok(Isometry3::from_parts(
            Translation3::from(Vector3::from(a.world_from_arm_translation_m)),
            UnitQuaternion::from_scaled_axis(Vector3::from(a.world_from_arm_rotation_vector)),
        ))
    }
}

/// The design's joints (names and limits), as [`PtuHeadConfig::build`] makes them.
fn design_joints(design: &PtuHeadConfig) -> Vec<JointParams> {
    let r = |d: [f64; 2]| (d[0].to_radians(), d[1].to_radians());
    HeadParams::ptu(&PtuHeadSpec {
        baseline: design.baseline_m,
        optical_offset: design.optical_offset_m,
        intrinsics: design.intrinsics(),
        pan_limits: r(design.pan_limits_deg),
        tilt_limits: r(design.tilt_limits_deg),
    })
    .joints
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn undistorting_a_distorted_pixel_gives_back_the_pinhole_one() {
        let k = Intrinsics::DEFAULT_VGA;
        let r = Radial {
            k1: -0.12,
            k2: 0.05,
        };
        for (x, y) in [(0.0, 0.0), (-0.45, 0.3), (0.5, -0.38), (0.1, 0.2)] {
            let f = r.factor(x * x + y * y);
            let distorted = Point2::new(k.fx * x * f + k.cx, k.fy * y * f + k.cy);
            let p = r.undistort(&k, distorted);
            let want = Point2::new(k.fx * x + k.cx, k.fy * y + k.cy);
            assert!((p - want).norm() < 1e-6, "{p} {want}");
        }
        let none = Radial::default();
        assert_eq!(
            none.undistort(&k, Point2::new(3.0, 4.0)),
            Point2::new(3.0, 4.0)
        );
    }
}
