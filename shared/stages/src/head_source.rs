//! The head a stage believes: a config's `[head]` design values, or — with a top-level
//! `head_calibration = "FILE"` (relative to the config) — the calibration file
//! `grasp calibrate` wrote, built on them (the image size and joint limits stay the
//! design's). The file is read by the caller's `read` (no file reads here).

use crate::ConfigError;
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
