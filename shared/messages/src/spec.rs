//! A grasp specified by a person (interactive-grasp paper §3.3–3.4): a face outlined in
//! both images, triangulated through the head model at the joints it was outlined at,
//! and the edge the fingers close across. `grasp spec` and the browser UI publish it;
//! the servo in its plane-and-edge mode (`[target] from = "grasp-spec"`) drives the
//! hand there; the monitor judges the result against the true face.

use crate::UnknownCode;
use bytemuck::{Pod, Zeroable};
use iceoryx2::prelude::ZeroCopySend;

/// Most corners an outline has (`geometry::face` takes 3..=16).
pub const MAX_SPEC_CORNERS: usize = 16;

code_enum!(
    /// Where a specified face's normal came from: the plane fitted to its triangulated
    /// corners; the support plane's (a face within the configured angle of horizontal:
    /// the top of an object resting on the support); or the fitted one made
    /// perpendicular to the support's (a face within that angle of vertical: a side of
    /// an object standing on it).
    NormalSource, "normal_source" { Fitted = 1, Support = 2, Upright = 3 }
);

/// The grasp a person specified. Positions and directions in the world frame as the
/// publisher's head model has it (the same model the reconstructor measures the hand
/// through, so a head-model error moves both alike).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[type_name("stereograsp::GraspSpec")]
#[repr(C)]
pub struct GraspSpec {
    /// Numbered by the publisher; a newer spec replaces an older one only before the
    /// servo has started moving toward it.
    pub seq: u64,
    pub time_ns: u64,
    /// The head's joints the corners were outlined at (rad; the frames' order).
    pub head_joints: [f64; 4],
    /// How many corners of the arrays below are used.
    pub corners: u32,
    /// The edge the fingers close across: from corner `edge` to corner `edge + 1`.
    pub edge: u32,
    /// [`NormalSource`] code.
    pub normal_source: u32,
    /// Non-zero: not a grasp but a stop — the servo drops the spec it acts on and holds
    /// the arm until another comes (the UI sends one when its controlling page goes).
    pub cancel: u32,
    /// The outline in each image after refinement (px, OpenCV convention); for a round
    /// face, the ends of its ellipse's two conjugate diameters.
    pub left_px: [[f64; 2]; MAX_SPEC_CORNERS],
    pub right_px: [[f64; 2]; MAX_SPEC_CORNERS],
    /// Each corner's reprojection residual after triangulation (px).
    pub residual_px: [f64; MAX_SPEC_CORNERS],
    /// The face's midpoint, its unit normal (toward the head) and the unit closing
    /// direction of the fingers (in the face, across the edge); zero for a round face,
    /// where the fingers may close along any line of it.
    pub midpoint: [f64; 3],
    pub normal: [f64; 3],
    pub closing: [f64; 3],
    /// RMS distance of the triangulated corners from the fitted plane (m).
    pub fit_rms_m: f64,
    /// The fitted plane's normal before any support prior replaced it (unit).
    pub fitted_normal: [f64; 3],
}

impl GraspSpec {
    /// The message's own consistency: counts in range, finite, unit directions, the
    /// closing direction in the face. What a receiver checks before it acts on one.
    pub fn check(&self) -> Result<(), String> {
        if self.cancel != 0 {
            return Ok(());
        }
        let k = self.corners as usize;
        if !(3..=MAX_SPEC_CORNERS).contains(&k) {
            return Err(format!("corners = {k}: must be 3..={MAX_SPEC_CORNERS}"));
        }
        if self.edge as usize >= k {
            return Err(format!("edge = {}: the outline has {k} edges", self.edge));
        }
        if NormalSource::from_code(self.normal_source).is_err() {
            return Err(format!("normal_source = {}: unknown", self.normal_source));
        }
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        if !finite(&self.midpoint) || !finite(&self.head_joints) || !self.fit_rms_m.is_finite() {
            return Err("midpoint, head joints and fit must be finite".into());
        }
        let norm = |v: &[f64; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        let round = self.closing == [0.0; 3];
        for (name, v) in [("normal", &self.normal), ("closing", &self.closing)] {
            let n = norm(v);
            if name == "closing" && round {
                continue;
            }
            if !(n.is_finite() && (n - 1.0).abs() < 1e-6) {
                return Err(format!("{name} = {v:?}: not a unit vector"));
            }
        }
        let dot: f64 = (0..3).map(|i| self.normal[i] * self.closing[i]).sum();
        if dot.abs() > 1e-6 {
            return Err(format!(
                "closing is {:.3} deg out of the face",
                dot.asin().to_degrees()
            ));
        }
        Ok(())
    }
}
