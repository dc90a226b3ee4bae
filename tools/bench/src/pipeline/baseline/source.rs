//! Where the baseline's frames come from: a recording's pairs, or the scene rendered as the camera does.

//! The baseline: the same stages as threads of this process, crossbeam channels between them.

use anyhow::{Context, Result, bail};
use messages::{CameraId, FrameHeader};
use std::path::Path;
use std::sync::Arc;

pub(crate) struct Frame {
    pub(crate) header: FrameHeader,
    pub(crate) pixels: Arc<Vec<u8>>,
}

/// Where the baseline's frames come from.
pub(crate) enum BaseSource {
    Pairs(Vec<[(FrameHeader, Vec<u8>); 2]>),
    Sim(Box<SimSource>),
}

pub(crate) struct SimSource {
    scene: scene::Scene,
    head: geometry::HeadModel,
    intr: geometry::Intrinsics,
    joints: [f64; 4],
    tool: nalgebra::Isometry3<f64>,
    seed: u64,
    renderer: scene::Renderer,
    /// Reused image buffers per camera (the camera renders into reused shared memory).
    pool: [Vec<Arc<Vec<u8>>>; 2],
}

impl SimSource {
    pub(crate) fn open(dir: &Path) -> Result<SimSource> {
        let cam_path = dir.join("camera.toml");
        let text = std::fs::read_to_string(&cam_path)
            .with_context(|| format!("cannot read {}", cam_path.display()))?;
        let v: toml::Value =
            toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", cam_path.display()))?;
        let head_cfg: geometry::head::PtuHeadConfig = v
            .get("head")
            .cloned()
            .context("camera.toml: [head] missing")?
            .try_into()
            .map_err(|e| anyhow::anyhow!("{}: head: {e}", cam_path.display()))?;
        let head = head_cfg
            .build()
            .map_err(|e| anyhow::anyhow!("{}: head.{e}", cam_path.display()))?;
        let scene_rel = v
            .get("scene")
            .and_then(|s| s.as_str())
            .context("camera.toml: scene missing")?;
        let scene_path = dir.join(scene_rel);
        let st = std::fs::read_to_string(&scene_path)
            .with_context(|| format!("cannot read {}", scene_path.display()))?;
        let scene = scene::Scene::from_toml_str(&st, &scene_path.display().to_string())?;
        let seed = v.get("seed").and_then(|s| s.as_integer()).unwrap_or(0) as u64;
        let t = scene.target_truth().context("the scene has no target")?;
        let sol = head.fixate(&t.centre, &[0.0; 4])?;
        let mut joints = [0.0; 4];
        joints.copy_from_slice(&sol.joints.as_slice()[..4]);
        let arm_path = dir.join("arm.toml");
        let at = std::fs::read_to_string(&arm_path)
            .with_context(|| format!("cannot read {}", arm_path.display()))?;
        let arm_cfg: arm::ArmConfig =
            toml::from_str(&at).map_err(|e| anyhow::anyhow!("{}: {e}", arm_path.display()))?;
        let (true_model, _, home) = arm_cfg
            .build()
            .map_err(|e| anyhow::anyhow!("{}: {e}", arm_path.display()))?;
        Ok(SimSource {
            intr: head_cfg.intrinsics(),
            scene,
            head,
            joints,
            tool: true_model.fk(&home),
            seed,
            renderer: scene::Renderer::new(),
            pool: [Vec::new(), Vec::new()],
        })
    }

    /// Renders pair `seq` as the camera does: capture stamp, each image, and both
    /// handed to `send` once both are rendered (sg-camera announces a pair once both
    /// of its images are out).
    pub(crate) fn pair(&mut self, seq: u64, mut send: impl FnMut(usize, Frame)) -> Result<()> {
        let mut rendered = Vec::with_capacity(2);
        let capture_ns = bus::monotonic_ns();
        let (w, h) = (self.intr.width, self.intr.height);
        let stride = w * 3;
        for (k, (gcam, mcam)) in [
            (geometry::CameraId::Left, CameraId::Left),
            (geometry::CameraId::Right, CameraId::Right),
        ]
        .into_iter()
        .enumerate()
        {
            let pose = self.head.camera_pose(gcam, &self.joints)?;
            let len = stride as usize * h as usize;
            let ring = &mut self.pool[k];
            let slot = seq as usize % 8;
            while ring.len() <= slot {
                ring.push(Arc::new(vec![0u8; len]));
            }
            if Arc::get_mut(&mut ring[slot]).is_none() {
                ring[slot] = Arc::new(vec![0u8; len]);
            }
            let Some(buf) = Arc::get_mut(&mut ring[slot]) else {
                bail!("image buffer still in use");
            };
            self.renderer.render(
                &self.scene,
                Some(&self.tool),
                &pose,
                &self.intr,
                scene::frame_seed(self.seed, 2 * seq + k as u64),
                buf,
                stride as usize,
            )?;
            rendered.push((
                k,
                Frame {
                    header: FrameHeader::rgb8(
                        mcam,
                        seq,
                        capture_ns,
                        bus::monotonic_ns(),
                        w,
                        h,
                        stride,
                        &self.joints,
                    ),
                    pixels: ring[slot].clone(),
                },
            ));
        }
        for (k, f) in rendered {
            send(k, f);
        }
        Ok(())
    }
}
