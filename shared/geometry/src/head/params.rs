//! The head's parameters: the PTU spec and the joint-and-link chain it builds.

use super::*;

pub(super) fn finite3(v: &[f64; 3]) -> bool {
    v.iter().all(|x| x.is_finite())
}

/// Parameters for the default-shaped PTU head (two independent pan/tilt units).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PtuHeadSpec {
    pub baseline: f64,
    /// Optical centre relative to the pan/tilt rotation point, in gaze axes
    /// (x right, y forward, z up), metres.
    pub optical_offset: [f64; 3],
    pub intrinsics: Intrinsics,
    pub pan_limits: (f64, f64),
    pub tilt_limits: (f64, f64),
}

impl Default for PtuHeadSpec {
    /// Baseline 0.32 m (the interactive-grasp paper), optical centre 4 cm forward and 3 cm
    /// above the rotation point, 640x480 f = 600 px, pan ±100°, tilt −60°…+30°.
    fn default() -> Self {
        Self {
            baseline: 0.32,
            optical_offset: [0.0, 0.04, 0.03],
            intrinsics: Intrinsics::DEFAULT_VGA,
            pan_limits: (-100f64.to_radians(), 100f64.to_radians()),
            tilt_limits: (-60f64.to_radians(), 30f64.to_radians()),
        }
    }
}

/// Gaze axes (x right, y forward, z up) to camera axes (x right, y down, z forward).
pub(super) const GAZE_TO_CAMERA_ROTVEC: [f64; 3] = [-std::f64::consts::FRAC_PI_2, 0.0, 0.0];

impl HeadParams {
    /// Two independent pan/tilt units; joints `[left_pan, left_tilt, right_pan, right_tilt]`.
    pub fn ptu(spec: &PtuHeadSpec) -> Self {
        let chain = |sign: f64, pan: usize, tilt: usize| CameraChainParams {
            intrinsics: spec.intrinsics,
            links: vec![
                LinkParams::Fixed {
                    translation: [sign * spec.baseline / 2.0, 0.0, 0.0],
                    rotation_vector: [0.0; 3],
                },
                LinkParams::Revolute {
                    axis: [0.0, 0.0, 1.0],
                    joint: pan,
                    offset: 0.0,
                },
                LinkParams::Revolute {
                    axis: [1.0, 0.0, 0.0],
                    joint: tilt,
                    offset: 0.0,
                },
                LinkParams::Fixed {
                    translation: spec.optical_offset,
                    rotation_vector: GAZE_TO_CAMERA_ROTVEC,
                },
            ],
            gaze_joints: [pan, tilt],
        };
        let joint = |name: &str, (min, max): (f64, f64)| JointParams {
            name: name.to_owned(),
            min,
            max,
        };
        HeadParams {
            joints: vec![
                joint("left_pan", spec.pan_limits),
                joint("left_tilt", spec.tilt_limits),
                joint("right_pan", spec.pan_limits),
                joint("right_tilt", spec.tilt_limits),
            ],
            left: chain(-1.0, 0, 1),
            right: chain(1.0, 2, 3),
        }
    }

    /// Shared neck (pan then tilt at the world origin) carrying two eyes that each pan;
    /// joints `[neck_pan, neck_tilt, left_eye_pan, right_eye_pan]`. Eyes sit ±baseline/2
    /// along x, 6 cm forward and 10 cm above the neck tilt axis; the optical centre is
    /// 1 cm in front of each eye's pan axis. The gaze solver uses the eye pan and the
    /// (shared) neck tilt.
    pub fn neck(baseline: f64, intrinsics: Intrinsics) -> Self {
        let chain = |sign: f64, eye: usize| CameraChainParams {
            intrinsics,
            links: vec![
                LinkParams::Revolute {
                    axis: [0.0, 0.0, 1.0],
                    joint: 0,
                    offset: 0.0,
                },
                LinkParams::Revolute {
                    axis: [1.0, 0.0, 0.0],
                    joint: 1,
                    offset: 0.0,
                },
                LinkParams::Fixed {
                    translation: [sign * baseline / 2.0, 0.06, 0.10],
                    rotation_vector: [0.0; 3],
                },
                LinkParams::Revolute {
                    axis: [0.0, 0.0, 1.0],
                    joint: eye,
                    offset: 0.0,
                },
                LinkParams::Fixed {
                    translation: [0.0, 0.01, 0.0],
                    rotation_vector: GAZE_TO_CAMERA_ROTVEC,
                },
            ],
            gaze_joints: [eye, 1],
        };
        let joint = |name: &str, deg: (f64, f64)| JointParams {
            name: name.to_owned(),
            min: deg.0.to_radians(),
            max: deg.1.to_radians(),
        };
        HeadParams {
            joints: vec![
                joint("neck_pan", (-90.0, 90.0)),
                joint("neck_tilt", (-60.0, 30.0)),
                joint("left_eye_pan", (-40.0, 40.0)),
                joint("right_eye_pan", (-40.0, 40.0)),
            ],
            left: chain(-1.0, 2),
            right: chain(1.0, 3),
        }
    }
}

/// The TOML-facing description of a two-pan/tilt-unit head (degrees, metres, pixels),
/// shared by the simulated camera (true parameters) and the reconstructor (calibrated
/// ones) so both read the same format.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PtuHeadConfig {
    pub baseline_m: f64,
    pub optical_offset_m: [f64; 3],
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: u32,
    pub height: u32,
    pub pan_limits_deg: [f64; 2],
    pub tilt_limits_deg: [f64; 2],
}

/// A bad value in a [`PtuHeadConfig`], naming its key.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{key} = {value}: {reason}")]
pub struct HeadConfigError {
    pub key: &'static str,
    pub value: String,
    pub reason: &'static str,
}

impl PtuHeadConfig {
    pub fn intrinsics(&self) -> Intrinsics {
        Intrinsics {
            fx: self.fx,
            fy: self.fy,
            cx: self.cx,
            cy: self.cy,
            width: self.width,
            height: self.height,
        }
    }

    pub fn build(&self) -> Result<HeadModel, HeadConfigError> {
        let bad = |key, value: String, reason| Err(HeadConfigError { key, value, reason });
        if !(self.fx.is_finite() && self.fy.is_finite() && self.fx > 0.0 && self.fy > 0.0) {
            return bad(
                "fx/fy",
                format!("{}/{}", self.fx, self.fy),
                "must be positive",
            );
        }
        if !(self.cx.is_finite() && self.cy.is_finite()) {
            return bad(
                "cx/cy",
                format!("{}/{}", self.cx, self.cy),
                "must be finite",
            );
        }
        if self.width == 0 || self.height == 0 || self.width > 4096 || self.height > 4096 {
            return bad(
                "width/height",
                format!("{}x{}", self.width, self.height),
                "must be 1..=4096",
            );
        }
        if !(self.baseline_m > 0.0 && self.baseline_m < 5.0) {
            return bad(
                "baseline_m",
                self.baseline_m.to_string(),
                "must be in (0, 5) m",
            );
        }
        if !self
            .optical_offset_m
            .iter()
            .all(|v| v.is_finite() && v.abs() < 1.0)
        {
            return bad(
                "optical_offset_m",
                format!("{:?}", self.optical_offset_m),
                "must be finite, below 1 m",
            );
        }
        for (key, l) in [
            ("pan_limits_deg", self.pan_limits_deg),
            ("tilt_limits_deg", self.tilt_limits_deg),
        ] {
            if !(l[0] < l[1] && l[0] >= -180.0 && l[1] <= 180.0) {
                return bad(key, format!("{l:?}"), "need min < max within [-180, 180]");
            }
        }
        Ok(HeadModel::ptu(&PtuHeadSpec {
            baseline: self.baseline_m,
            optical_offset: self.optical_offset_m,
            intrinsics: self.intrinsics(),
            pan_limits: (
                self.pan_limits_deg[0].to_radians(),
                self.pan_limits_deg[1].to_radians(),
            ),
            tilt_limits: (
                self.tilt_limits_deg[0].to_radians(),
                self.tilt_limits_deg[1].to_radians(),
            ),
        }))
    }
}
