//! Camera/head config: TOML parsed into raw structs, validated into [`CameraConfig`].
//! Errors name the file and the key.

use anyhow::{Context, Result, bail};
use geometry::head::{PtuHeadConfig, Radial};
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
    head: PtuHeadConfig,
    motion: RawMotion,
    files: Option<RawFiles>,
    lens: Option<RawLens>,
}

/// The simulated cameras' radial distortion (none when absent).
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawLens {
    left: Radial,
    right: Radial,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawMotion {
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
    /// Simulator convenience: both cameras on the scene's true target.
    FixateTarget,
    Joints([f64; 4]),
    /// A home pose given as the workspace point both cameras look at.
    Fixate(nalgebra::Point3<f64>),
}

pub struct CameraConfig {
    pub source: Source,
    pub rate_hz: f64,
    pub seed: u64,
    pub head: HeadModel,
    pub intrinsics: Intrinsics,
    pub max_speed: f64,
    pub initial: Initial,
    /// Each camera's lens distortion (left, right), rendered by a simulated source.
    pub lens: [Radial; 2],
}

/// `--scene`: another scene for a simulated source.
pub fn replace_scene(cfg: &mut CameraConfig, path: &Path) -> Result<()> {
    let p = path.display();
    let Source::Sim { scene } = &mut cfg.source else {
        bail!("--scene {p}: the config's source is not \"sim\"");
    };
    let text =
        std::fs::read_to_string(path).with_context(|| format!("--scene {p}: cannot read it"))?;
    **scene = scene::Scene::from_toml_str(&text, &p.to_string())?;
    Ok(())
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
    let head = raw
        .head
        .build()
        .map_err(|e| anyhow::anyhow!("{f}: head.{e}"))?;
    let intr = raw.head.intrinsics();
    let lens = match &raw.lens {
        None => [Radial::default(); 2],
        Some(l) => {
            for (side, r) in [("left", &l.left), ("right", &l.right)] {
                check_lens(r, &intr).map_err(|e| anyhow::anyhow!("{f}: lens.{side}: {e}"))?;
            }
            [l.left, l.right]
        }
    };
    let h = &raw.motion;
    if !(h.max_speed_deg_s > 0.0 && h.max_speed_deg_s.is_finite()) {
        bail!(
            "{f}: motion.max_speed_deg_s = {}: must be positive",
            h.max_speed_deg_s
        );
    }
    let initial = match &h.initial {
        toml::Value::String(s) if s == "fixate-target" => Initial::FixateTarget,
        toml::Value::Array(a) if a.len() == 4 => {
            let mut j = [0.0; 4];
            for (i, v) in a.iter().enumerate() {
                j[i] = v
                    .as_float()
                    .or_else(|| v.as_integer().map(|x| x as f64))
                    .with_context(|| format!("{f}: motion.initial[{i}] = {v}: not a number"))?
                    .to_radians();
            }
            if !head.within_limits(&j) {
                bail!("{f}: motion.initial = {a:?}: outside the joint limits");
            }
            Initial::Joints(j)
        }
        toml::Value::Table(t) if t.len() == 1 && t.contains_key("fixate_m") => {
            let p: Vec<f64> = t["fixate_m"]
                .as_array()
                .map(|a| {
                    a.iter()
                        .filter_map(|x| x.as_float().or_else(|| x.as_integer().map(|i| i as f64)))
                        .collect()
                })
                .unwrap_or_default();
            if p.len() != 3 || !p.iter().all(|x| x.is_finite()) {
                bail!(
                    "{f}: motion.initial.fixate_m = {}: expected [x, y, z] in metres",
                    t["fixate_m"]
                );
            }
            let p = nalgebra::Point3::new(p[0], p[1], p[2]);
            if head.fixate(&p, &[0.0; 4]).map_or(true, |s| s.clamped) {
                bail!(
                    "{f}: motion.initial.fixate_m = {p:?}: the head cannot look there within its joint limits"
                );
            }
            Initial::Fixate(p)
        }
        v => bail!(
            "{f}: motion.initial = {v}: expected \"fixate-target\", {{ fixate_m = [x, y, z] }} or 4 angles in degrees"
        ),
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
            "{f}: motion.initial = \"fixate-target\" needs source = \"sim\" (it uses the scene's target)"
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
        lens,
    })
}

/// A lens the renderer models: finite coefficients, and the distortion growing with
/// the radius out to the image's corners (it never folds the image over).
fn check_lens(r: &Radial, k: &Intrinsics) -> Result<()> {
    if !(r.k1.is_finite() && r.k2.is_finite()) {
        bail!("k1 = {}, k2 = {}: must be finite", r.k1, r.k2);
    }
    let corner = |u: f64, v: f64| ((u - k.cx) / k.fx).hypot((v - k.cy) / k.fy);
    let (w, h) = (f64::from(k.width), f64::from(k.height));
    let far = [(0.0, 0.0), (w, 0.0), (0.0, h), (w, h)]
        .iter()
        .map(|&(u, v)| corner(u, v))
        .fold(0.0, f64::max);
    // The distorted radius r·(1 + k1 r² + k2 r⁴) must rise over twice the corners'
    // radius (the pinhole rays the corners see lie within it for a usable lens).
    let steps = 200;
    let mut last = 0.0;
    for i in 1..=steps {
        let x = 2.0 * far * f64::from(i) / f64::from(steps);
        let d = x * r.factor(x * x);
        if d <= last {
            bail!(
                "k1 = {}, k2 = {}: the distortion folds the image over at radius {x:.2} (normalised); not a lens the simulator renders",
                r.k1,
                r.k2
            );
        }
        last = d;
        if d > far {
            break;
        }
    }
    Ok(())
}
