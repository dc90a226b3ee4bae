//! Camera/head config: TOML parsed into raw structs, validated into [`CameraConfig`].
//! Errors name the file and the key.

use anyhow::{Context, Result, bail};
use geometry::head::PtuHeadSpec;
use geometry::{HeadModel, Intrinsics};
use serde::Deserialize;
use std::path::{Path, PathBuf};

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Raw {
    source: String,
    rate_hz: f64,
    scene: Option<String>,
    #[serde(default)]
    seed: u64,
    head: RawHead,
    files: Option<RawFiles>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawHead {
    baseline_m: f64,
    optical_offset_m: [f64; 3],
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    width: u32,
    height: u32,
    pan_limits_deg: [f64; 2],
    tilt_limits_deg: [f64; 2],
    max_speed_deg_s: f64,
    /// "fixate-target" or explicit [left_pan, left_tilt, right_pan, right_tilt] degrees.
    initial: toml::Value,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFiles {
    dir: String,
    #[serde(default = "yes")]
    repeat: bool,
}

fn yes() -> bool {
    true
}

pub enum Source {
    Sim { scene: Box<scene::Scene> },
    Files { dir: PathBuf, repeat: bool },
}

pub enum Initial {
    FixateTarget,
    Joints([f64; 4]),
}

pub struct CameraConfig {
    pub source: Source,
    pub rate_hz: f64,
    pub seed: u64,
    pub head: HeadModel,
    pub intrinsics: Intrinsics,
    pub max_speed: f64,
    pub initial: Initial,
}

pub fn load(path: &Path) -> Result<CameraConfig> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read camera config {}", path.display()))?;
    parse(&text, path)
}

pub fn parse(text: &str, path: &Path) -> Result<CameraConfig> {
    let f = path.display();
    let raw: Raw = toml::from_str(text).map_err(|e| anyhow::anyhow!("{f}: {e}"))?;
    let base = path.parent().unwrap_or_else(|| Path::new("."));
    if !(raw.rate_hz.is_finite() && raw.rate_hz > 0.0 && raw.rate_hz <= 1000.0) {
        bail!("{f}: rate_hz = {}: must be in (0, 1000]", raw.rate_hz);
    }
    let h = &raw.head;
    let intr = Intrinsics {
        fx: h.fx,
        fy: h.fy,
        cx: h.cx,
        cy: h.cy,
        width: h.width,
        height: h.height,
    };
    if !(h.fx > 0.0 && h.fy > 0.0 && h.fx.is_finite() && h.fy.is_finite()) {
        bail!("{f}: head.fx/fy = {}/{}: must be positive", h.fx, h.fy);
    }
    if h.width == 0 || h.height == 0 || h.width > 4096 || h.height > 4096 {
        bail!(
            "{f}: head.width x height = {}x{}: must be 1..=4096",
            h.width,
            h.height
        );
    }
    if !(h.baseline_m > 0.0 && h.baseline_m < 5.0) {
        bail!(
            "{f}: head.baseline_m = {}: must be in (0, 5) m",
            h.baseline_m
        );
    }
    for (k, l) in [
        ("pan_limits_deg", h.pan_limits_deg),
        ("tilt_limits_deg", h.tilt_limits_deg),
    ] {
        if !(l[0] < l[1] && l[0] >= -180.0 && l[1] <= 180.0) {
            bail!("{f}: head.{k} = {l:?}: need min < max within [-180, 180]");
        }
    }
    if !(h.max_speed_deg_s > 0.0 && h.max_speed_deg_s.is_finite()) {
        bail!(
            "{f}: head.max_speed_deg_s = {}: must be positive",
            h.max_speed_deg_s
        );
    }
    let spec = PtuHeadSpec {
        baseline: h.baseline_m,
        optical_offset: h.optical_offset_m,
        intrinsics: intr,
        pan_limits: (
            h.pan_limits_deg[0].to_radians(),
            h.pan_limits_deg[1].to_radians(),
        ),
        tilt_limits: (
            h.tilt_limits_deg[0].to_radians(),
            h.tilt_limits_deg[1].to_radians(),
        ),
    };
    let head = HeadModel::ptu(&spec);
    let initial = match &h.initial {
        toml::Value::String(s) if s == "fixate-target" => Initial::FixateTarget,
        toml::Value::Array(a) if a.len() == 4 => {
            let mut j = [0.0; 4];
            for (i, v) in a.iter().enumerate() {
                j[i] = v
                    .as_float()
                    .or_else(|| v.as_integer().map(|x| x as f64))
                    .with_context(|| format!("{f}: head.initial[{i}] = {v}: not a number"))?
                    .to_radians();
            }
            if !head.within_limits(&j) {
                bail!("{f}: head.initial = {a:?}: outside the joint limits");
            }
            Initial::Joints(j)
        }
        v => bail!("{f}: head.initial = {v}: expected \"fixate-target\" or 4 angles in degrees"),
    };
    let source = match raw.source.as_str() {
        "sim" => {
            let rel = raw
                .scene
                .as_deref()
                .with_context(|| format!("{f}: scene: required with source = \"sim\""))?;
            let sp = base.join(rel);
            let st = std::fs::read_to_string(&sp)
                .with_context(|| format!("{f}: scene = {rel:?}: cannot read {}", sp.display()))?;
            let sc = scene::Scene::from_toml_str(&st, &sp.display().to_string())?;
            Source::Sim {
                scene: Box::new(sc),
            }
        }
        "files" => {
            let files = raw
                .files
                .as_ref()
                .with_context(|| format!("{f}: [files]: required with source = \"files\""))?;
            let dir = base.join(&files.dir);
            if !dir.is_dir() {
                bail!("{f}: files.dir = {:?}: no such directory", files.dir);
            }
            Source::Files {
                dir,
                repeat: files.repeat,
            }
        }
        s => bail!("{f}: source = {s:?}: expected \"sim\" or \"files\""),
    };
    if matches!(initial, Initial::FixateTarget) && !matches!(source, Source::Sim { .. }) {
        bail!(
            "{f}: head.initial = \"fixate-target\" needs source = \"sim\" (it uses the scene's target)"
        );
    }
    Ok(CameraConfig {
        source,
        rate_hz: raw.rate_hz,
        seed: raw.seed,
        head,
        intrinsics: intr,
        max_speed: h.max_speed_deg_s.to_radians(),
        initial,
    })
}
