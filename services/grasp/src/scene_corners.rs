//! `grasp scene-corners` (hidden, for tests and debugging): where a face of the scene's
//! target shows in both images of the TRUE head (a camera config's `[head]`) at given
//! joints — what a careful person would outline. JSON on stdout.

use anyhow::{Context, Result, bail};
use geometry::CameraId;
use geometry::head::PtuHeadConfig;
use nalgebra::Point3;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct SceneCornersArgs {
    #[arg(long)]
    pub scene: PathBuf,
    /// The camera config whose `[head]` renders the scene.
    #[arg(long, default_value = "config/camera.toml")]
    pub camera_config: PathBuf,
    /// Head joints "left pan, left tilt, right pan, right tilt" (rad).
    #[arg(long, allow_hyphen_values = true)]
    pub joints: String,
    /// The box face: top, bottom, front (-y of the box), back, left (-x), right.
    #[arg(long, value_enum, default_value = "top")]
    pub face: Face,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug)]
pub enum Face {
    Top,
    Bottom,
    Front,
    Back,
    Left,
    Right,
}

#[derive(serde::Deserialize)]
struct CameraToml {
    head: PtuHeadConfig,
    #[serde(default)]
    lens: Option<toml::Value>,
}

pub fn run(a: &SceneCornersArgs) -> Result<()> {
    let text = std::fs::read_to_string(&a.camera_config)
        .with_context(|| format!("cannot read {}", a.camera_config.display()))?;
    let cam: CameraToml = toml::from_str(&text)
        .or_else(|_| {
            // The rest of a camera config is not this tool's: only [head] and [lens].
            let v: toml::Value = toml::from_str(&text)?;
            let head = v.get("head").cloned().context("no [head]")?;
            Ok::<_, anyhow::Error>(CameraToml {
                head: head.try_into()?,
                lens: v.get("lens").cloned(),
            })
        })
        .with_context(|| format!("{}: [head]", a.camera_config.display()))?;
    if cam.lens.is_some() {
        bail!(
            "{}: a [lens] is not modelled by this tool",
            a.camera_config.display()
        );
    }
    let head = cam
        .head
        .build()
        .map_err(|e| anyhow::anyhow!("{}: head.{e}", a.camera_config.display()))?;
    let joints: Vec<f64> = a
        .joints
        .split(',')
        .map(|v| {
            v.trim()
                .parse::<f64>()
                .with_context(|| format!("--joints: {v:?}"))
        })
        .collect::<Result<_>>()?;
    if joints.len() != head.joint_count() {
        bail!(
            "--joints: {} values, the head has {}",
            joints.len(),
            head.joint_count()
        );
    }
    let text = std::fs::read_to_string(&a.scene)
        .with_context(|| format!("cannot read {}", a.scene.display()))?;
    let s = scene::Scene::from_toml_str(&text, &a.scene.display().to_string())?;
    let t = s.target().context("the scene has no target")?;
    let h = t.primitive.size / 2.0;
    // (axis, sign) of the face's outward normal; corners counter-clockwise seen from
    // outside.
    let (i, sign) = match a.face {
        Face::Top => (2, 1.0),
        Face::Bottom => (2, -1.0),
        Face::Front => (1, -1.0),
        Face::Back => (1, 1.0),
        Face::Left => (0, -1.0),
        Face::Right => (0, 1.0),
    };
    let (u, v) = ((i + 1) % 3, (i + 2) % 3);
    let corners: Vec<Point3<f64>> = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
        .iter()
        .map(|&(su, sv)| {
            let mut p = nalgebra::Vector3::zeros();
            p[i] = sign * h[i];
            p[u] = su * h[u];
            p[v] = sv * sign * h[v];
            t.world_from_object * Point3::from(p)
        })
        .collect();
    let mut out = serde_json::Map::new();
    for (name, cam) in [("left", CameraId::Left), ("right", CameraId::Right)] {
        let view = head.view(cam, &joints)?;
        let px: Vec<[f64; 2]> = corners
            .iter()
            .map(|p| {
                view.project(p)
                    .map(|q| [q.x, q.y])
                    .context("a corner is behind the camera")
            })
            .collect::<Result<_>>()?;
        out.insert(name.into(), serde_json::to_value(px)?);
    }
    out.insert(
        "world".into(),
        serde_json::to_value(corners.iter().map(|p| [p.x, p.y, p.z]).collect::<Vec<_>>())?,
    );
    println!("{}", serde_json::Value::Object(out));
    Ok(())
}
