//! The head a stage believes: a config's `[head]` design values, or — with a top-level
//! `head_calibration = "FILE"` (relative to the config) — the calibration file
//! `grasp calibrate` wrote, built on them (the image size and joint limits stay the
//! design's). The file is read by the caller's `read` (no file reads here). The arm
//! side's believed base likewise: `believed_base_calibration = "FILE"` in the arm's
//! config takes the calibration's T_wm.

use crate::ConfigError;
use arm::{ArmConfig, PoseConfig};
use geometry::HeadModel;
use geometry::head::{CalibrationFile, PtuHeadConfig, Radial};
use nalgebra::Isometry3;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, PartialEq)]
pub struct BelievedHead {
    pub model: HeadModel,
    /// Each camera's lens distortion (none from the design values).
    pub distortion: [Radial; 2],
    /// T_wm, when a calibration gave it.
    pub world_from_arm: Option<Isometry3<f64>>,
    /// The calibration file it came from.
    pub calibration: Option<PathBuf>,
}

/// `design` is the config's `[head]`; `calibration` its `head_calibration` value.
pub fn believed_head(
    design: &PtuHeadConfig,
    calibration: Option<&str>,
    config: &Path,
    read: &dyn Fn(&Path) -> std::io::Result<String>,
) -> Result<BelievedHead, ConfigError> {
    let f = config.display();
    let Some(rel) = calibration else {
        let model = design
            .build()
            .map_err(|e| ConfigError(format!("{f}: head.{e}")))?;
        return Ok(BelievedHead {
            model,
            distortion: [Radial::default(); 2],
            world_from_arm: None,
            calibration: None,
        });
    };
    let path = config.parent().unwrap_or(Path::new(".")).join(rel);
    let p = path.display();
    let text = read(&path).map_err(|e| {
        ConfigError(format!(
            "{f}: head_calibration = {rel:?}: cannot read {p}: {e}"
        ))
    })?;
    let file: CalibrationFile = toml::from_str(&text)
        .map_err(|e| ConfigError(format!("{p} (head_calibration of {f}): {e}")))?;
    let head = file
        .build(design)
        .map_err(|e| ConfigError(format!("{p} (head_calibration of {f}): {e}")))?;
    Ok(BelievedHead {
        model: head.model,
        distortion: head.distortion,
        world_from_arm: Some(head.world_from_arm),
        calibration: Some(path),
    })
}

/// Fills `cfg.believed_base` from its calibration file, if it names one (read by
/// `read`); refuses both at once, and a file that is missing, another version, or from
/// a solve that did not converge, naming file and key.
pub fn believed_arm_base(
    cfg: &mut ArmConfig,
    config: &Path,
    read: &dyn Fn(&Path) -> std::io::Result<String>,
) -> Result<(), ConfigError> {
    let Some(rel) = cfg.believed_base_calibration.clone() else {
        return Ok(());
    };
    let f = config.display();
    if cfg.believed_base.is_some() {
        return Err(ConfigError(format!(
            "{f}: believed_base_calibration = {rel:?} and [believed_base]: give one of them"
        )));
    }
    let path = config.parent().unwrap_or(Path::new(".")).join(&rel);
    let p = path.display();
    let text = read(&path).map_err(|e| {
        ConfigError(format!(
            "{f}: believed_base_calibration = {rel:?}: cannot read {p}: {e}"
        ))
    })?;
    let file: CalibrationFile = toml::from_str(&text)
        .map_err(|e| ConfigError(format!("{p} (believed_base_calibration of {f}): {e}")))?;
    let base = file
        .world_from_arm()
        .map_err(|e| ConfigError(format!("{p} (believed_base_calibration of {f}): {e}")))?;
    let (r, pi, y) = base.rotation.euler_angles();
    cfg.believed_base = Some(PoseConfig {
        position_m: base.translation.vector.into(),
        rpy_deg: [r.to_degrees(), pi.to_degrees(), y.to_degrees()],
    });
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn arm_config(extra: &str) -> ArmConfig {
        let text = format!(
            "believed_base_calibration = \"cal/head.toml\"\n{}{extra}",
            include_str!("../../../config/arm.toml")
        );
        toml::from_str(&text).unwrap()
    }

    /// A calibration file's text with T_wm at (0.3, 1.58, -0.34), turned 95° (the
    /// arm's shipped believed-base error), its other values a plain head.
    fn file(version: u32) -> String {
        let cam = |s: f64| {
            format!(
                "fx = 600.0\nfy = 600.0\ncx = 319.5\ncy = 239.5\nk1 = 0.0\nk2 = 0.0\nptu_translation_m = [{}, 0.0, 0.0]\nptu_rotation_vector = [0.0, 0.0, 0.0]\npan_offset_deg = 0.0\ntilt_offset_deg = 0.0\ncamera_translation_m = [0.0, 0.04, 0.03]\ncamera_rotation_vector = [-1.5707963267948966, 0.0, 0.0]\n",
                s * 0.16
            )
        };
        let res = "rms_px = 0.1\nmax_px = 0.3\nsightings = 400\nrejected = 0\nhead_poses = 8\niterations = 5\nconverged = true\n";
        let std = "fx = 0.1\nfy = 0.1\ncx = 0.1\ncy = 0.1\nk1 = 0.0\nk2 = 0.0\nptu_translation_m = [0.0, 0.0, 0.0]\nptu_tilt_deg = [0.0, 0.0]\npan_offset_deg = 0.0\ntilt_offset_deg = 0.0\ncamera_translation_m = [0.0, 0.0, 0.0]\ncamera_tilt_deg = [0.0, 0.0]\n";
        format!(
            "format = \"stereograsp-head-calibration\"\nversion = {version}\ncreated = \"2026-12-18T14:00:00Z\"\nsource = \"s.json\"\n[left]\n{}[left.residuals]\n{res}[left.std]\n{std}[right]\n{}[right.residuals]\n{res}[right.std]\n{std}[arm]\nworld_from_arm_translation_m = [0.3, 1.58, -0.34]\nworld_from_arm_rotation_vector = [0.0, 0.0, {}]\n",
            cam(-1.0),
            cam(1.0),
            95f64.to_radians()
        )
    }

    #[test]
    fn the_believed_base_is_the_calibrations_t_wm() {
        let mut cfg = arm_config("");
        believed_arm_base(&mut cfg, Path::new("/bench/arm.toml"), &|p| {
            assert_eq!(p, Path::new("/bench/cal/head.toml"));
            Ok(file(1))
        })
        .unwrap();
        let b = cfg.believed_base.unwrap();
        assert!((b.position_m[0] - 0.3).abs() < 1e-12 && (b.position_m[1] - 1.58).abs() < 1e-12);
        assert!((b.rpy_deg[2] - 95.0).abs() < 1e-9, "{:?}", b.rpy_deg);
        cfg.build().unwrap();
    }

    #[test]
    fn a_stale_or_doubled_believed_base_is_refused_naming_it() {
        let mut cfg = arm_config("");
        let e = believed_arm_base(&mut cfg, Path::new("/bench/arm.toml"), &|_| Ok(file(2)))
            .unwrap_err()
            .0;
        assert!(
            e.contains("/bench/cal/head.toml") && e.contains("version = 2"),
            "{e}"
        );
        let mut cfg = arm_config("\n[believed_base]\nposition_m = [0.3, 1.6, -0.35]\n");
        let e = believed_arm_base(&mut cfg, Path::new("/bench/arm.toml"), &|_| Ok(file(1)))
            .unwrap_err()
            .0;
        assert!(e.contains("give one of them"), "{e}");
    }
}
