//! Tracker config: target models (a hue range, or an ROI on a reference image), the
//! CamShift criteria and the loss thresholds. Errors name the file and the key.

use crate::ConfigError;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::Path;
use vision::{HueModel, MaskParams, Rect, RgbView, TermCriteria, TrackerConfig};

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Raw {
    #[serde(default)]
    criteria: RawCriteria,
    #[serde(default)]
    loss: RawLoss,
    targets: BTreeMap<String, RawTarget>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCriteria {
    iterations: u32,
    epsilon: f64,
}

impl Default for RawCriteria {
    fn default() -> Self {
        RawCriteria {
            iterations: 10,
            epsilon: 1.0,
        }
    }
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawLoss {
    min_mass: Option<f64>,
    min_fill: Option<f64>,
    min_axis_px: Option<f32>,
    max_window_fraction: Option<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTarget {
    bins: usize,
    smin: u8,
    vmin: u8,
    vmax: u8,
    /// [lo, hi] in OpenCV hue units (0..179 = degrees / 2), wrapping when lo > hi.
    hue: Option<[u8; 2]>,
    /// A reference PNG (relative to the config file) and the ROI [x, y, w, h] on it.
    reference: Option<String>,
    roi: Option<[i32; 4]>,
}

pub struct Loaded {
    pub model: HueModel,
    pub tracker: TrackerConfig,
}

/// A packed RGB8 image: (pixels, width, height).
pub type RgbImage = (Vec<u8>, usize, usize);

macro_rules! bail {
    ($($t:tt)*) => { return Err(ConfigError(format!($($t)*))) };
}

/// Validates the config text of `path` for `target`. `read_image` reads a model's
/// reference image (a path relative to the config file already resolved) or says why
/// it cannot.
pub fn parse(
    text: &str,
    path: &Path,
    target: &str,
    read_image: &dyn Fn(&Path) -> Result<RgbImage, String>,
) -> Result<Loaded, ConfigError> {
    let f = path.display();
    let raw: Raw = toml::from_str(text).map_err(|e| ConfigError(format!("{f}: {e}")))?;
    let Some(t) = raw.targets.get(target) else {
        bail!(
            "{f}: targets.{target}: not defined (defined: {})",
            raw.targets.keys().cloned().collect::<Vec<_>>().join(", ")
        );
    };
    let key = |k: &str| format!("{f}: targets.{target}.{k}");
    if !(1..=180).contains(&t.bins) {
        bail!("{} = {}: must be 1..=180", key("bins"), t.bins);
    }
    let mask = MaskParams::new(t.smin, t.vmin, t.vmax)
        .map_err(|e| ConfigError(format!("{}: {e}", key("smin/vmin/vmax"))))?;
    let model = match (&t.hue, &t.reference, &t.roi) {
        (Some([lo, hi]), None, None) => HueModel::from_hue_range(*lo, *hi, t.bins, mask)
            .map_err(|e| ConfigError(format!("{} = [{lo}, {hi}]: {e}", key("hue"))))?,
        (None, Some(reference), Some(roi)) => {
            let p = path
                .parent()
                .unwrap_or_else(|| Path::new("."))
                .join(reference);
            let (pixels, w, h) = read_image(&p).map_err(|e| {
                ConfigError(format!(
                    "{}: cannot read {}: {e}",
                    key("reference"),
                    p.display()
                ))
            })?;
            let view = RgbView::packed(&pixels, w, h)
                .map_err(|e| ConfigError(format!("{}: {e}", key("reference"))))?;
            let r = Rect {
                x: roi[0],
                y: roi[1],
                width: roi[2],
                height: roi[3],
            };
            HueModel::from_rgb_roi(view, r, t.bins, mask)
                .map_err(|e| ConfigError(format!("{} = {roi:?}: {e}", key("roi"))))?
        }
        _ => bail!(
            "{}: give either `hue = [lo, hi]` or both `reference` and `roi`",
            key("hue")
        ),
    };
    if model.is_empty() {
        bail!(
            "{}: the model is empty (no pixel/hue passes the mask)",
            key("hue")
        );
    }
    let c = &raw.criteria;
    if c.iterations == 0 || !(c.epsilon.is_finite() && c.epsilon >= 0.0) {
        bail!(
            "{f}: criteria: iterations must be >= 1 and epsilon >= 0 (got {}, {})",
            c.iterations,
            c.epsilon
        );
    }
    let d = TrackerConfig::default();
    let tracker = TrackerConfig {
        criteria: TermCriteria::new(c.iterations, c.epsilon),
        min_mass: raw.loss.min_mass.unwrap_or(d.min_mass),
        min_fill: raw.loss.min_fill.unwrap_or(d.min_fill),
        min_axis: raw.loss.min_axis_px.unwrap_or(d.min_axis),
        max_window_fraction: raw
            .loss
            .max_window_fraction
            .unwrap_or(d.max_window_fraction),
        ..d
    };
    Ok(Loaded { model, tracker })
}
