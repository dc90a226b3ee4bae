//! The bus side that acts for the controlling page: jogs the pan/tilt units, checks and
//! proposes outlines, publishes grasp specs and cancels. One thread with its own node,
//! blocked on the channel from the web side (nothing to poll); it ends when the web
//! side does. Only messages already parsed and checked (`protocol`) come here.

use crate::feed::Latest;
use crate::protocol::{Camera, FromPage};
use anyhow::Result;
use bus::Bus;
use crossbeam_channel::Receiver;
use messages::{GraspSpec, HeadCommand, topics};
use serde::Serialize;
use stages::grasp_spec::{
    Optics, Outlines, SpecOptions, Specified, propose, specify, specify_round,
};
use std::sync::{Arc, Mutex};
use vision::outline::OutlineConfig;

/// Requests a page may have waiting; one more is answered "busy" (a flood of checks
/// grows no queue).
pub const MAX_WAITING_JOBS: usize = 8;

/// A page's message, parsed and checked ([`crate::protocol::parse`]): what the thread
/// acts on. The UI itself sends `Cancel` when the controlling page goes.
pub type Command = FromPage;

/// The answer a page gets (JSON).
#[derive(Debug, Clone, Serialize, PartialEq)]
#[serde(tag = "type", rename_all = "kebab-case")]
pub enum Reply {
    Jogged {
        joints_deg: [f64; 4],
        clamped: bool,
    },
    /// The face as it would be grasped; `published`: sent to the servo (a grasp).
    Face {
        /// The page's request number (`Outline::id`): a page ignores answers to
        /// requests it has since replaced.
        id: u64,
        published: bool,
        seq: u64,
        left: Vec<[f64; 2]>,
        right: Vec<[f64; 2]>,
        residual_px: Vec<f64>,
        midpoint_m: [f64; 3],
        normal: [f64; 3],
        normal_source: String,
        fitted_normal_deg_off: f64,
        fit_rms_mm: f64,
        /// A round face's radius.
        radius_mm: Option<f64>,
    },
    Proposed {
        camera: &'static str,
        corners: Vec<[f64; 2]>,
    },
    Cancelled,
    Error {
        message: String,
    },
}

pub struct Job {
    pub command: Command,
    pub reply: tokio::sync::oneshot::Sender<Reply>,
}

pub struct Actor<'a> {
    pub head_cfg: &'a stages::reconstruct::Config,
    pub latest: Arc<Mutex<Latest>>,
    pub jog_step: f64,
}

impl Actor<'_> {
    /// Serves jobs until the web side drops its senders; a cancel first, whatever
    /// waits (a cancel must not queue behind a page's checks while the arm moves).
    pub fn run(&self, bus: &Bus, jobs: Receiver<Job>, cancels: Receiver<Job>) -> Result<()> {
        let head_pub = bus.publisher::<HeadCommand>(topics::HEAD_COMMAND)?;
        let spec_pub = bus.publisher::<GraspSpec>(topics::GRASP_SPEC)?;
        let mut seq = 0u64;
        loop {
            let job = match cancels.try_recv() {
                Ok(j) => j,
                Err(_) => crossbeam_channel::select! {
                    recv(cancels) -> j => match j { Ok(j) => j, Err(_) => break },
                    recv(jobs) -> j => match j { Ok(j) => j, Err(_) => break },
                },
            };
            seq += 1;
            if matches!(job.command, FromPage::Cancel {}) {
                // What waited behind the cancel was asked for before it: a grasp or a
                // jog run after it would move the arm the user just stopped.
                for stale in jobs.try_iter() {
                    let _ = stale.reply.send(Reply::Error {
                        message: "cancelled: the arm holds".into(),
                    });
                }
            }
            let reply = match self.act(job.command, seq, &head_pub, &spec_pub) {
                Ok(r) => r,
                Err(e) => Reply::Error {
                    message: format!("{e:#}"),
                },
            };
            // A page that went away no longer waits for its answer.
            let _ = job.reply.send(reply);
        }
        Ok(())
    }

    fn act(
        &self,
        c: Command,
        seq: u64,
        head_pub: &bus::Publisher<HeadCommand>,
        spec_pub: &bus::Publisher<GraspSpec>,
    ) -> Result<Reply> {
        match c {
            FromPage::Jog {
                camera,
                pan_steps,
                tilt_steps,
            } => self.jog(camera, pan_steps, tilt_steps, seq, head_pub),
            FromPage::Check(o) => Ok(face_reply(&self.specify(&o)?, false, o.id)),
            FromPage::Grasp(o) => {
                let mut s = self.specify(&o)?;
                // Microseconds: a page's numbers stay exact (2^53) for centuries.
                s.spec.seq = bus::monotonic_ns() / 1000;
                s.spec.time_ns = s.spec.seq;
                spec_pub.send(s.spec)?;
                tracing::info!(seq = s.spec.seq, midpoint = ?s.spec.midpoint, normal = ?s.spec.normal, "grasp spec published");
                Ok(face_reply(&s, true, o.id))
            }
            FromPage::Propose { from, corners } => {
                let (images, joints) = self.pair()?;
                let pts: Vec<(f64, f64)> = corners.iter().map(|p| (p[0], p[1])).collect();
                let found = propose(
                    &self.optics(),
                    &joints,
                    [images[0].view(), images[1].view()],
                    from.index(),
                    &pts,
                    &OutlineConfig::default(),
                )?;
                Ok(Reply::Proposed {
                    camera: if from == Camera::Left {
                        "right"
                    } else {
                        "left"
                    },
                    corners: found.iter().map(|c| [c.0, c.1]).collect(),
                })
            }
            FromPage::Cancel {} => {
                let t = bus::monotonic_ns();
                spec_pub.send(GraspSpec {
                    seq: t,
                    time_ns: t,
                    cancel: 1,
                    ..GraspSpec::default()
                })?;
                tracing::info!("grasp cancelled: the servo holds the arm");
                Ok(Reply::Cancelled)
            }
        }
    }

    fn locked(&self) -> Result<std::sync::MutexGuard<'_, Latest>> {
        self.latest
            .lock()
            .map_err(|_| anyhow::anyhow!("a UI thread panicked"))
    }

    fn optics(&self) -> Optics<'_> {
        Optics {
            head: &self.head_cfg.head,
            distortion: &self.head_cfg.distortion,
        }
    }

    fn jog(
        &self,
        camera: Camera,
        pan_steps: i32,
        tilt_steps: i32,
        seq: u64,
        head_pub: &bus::Publisher<HeadCommand>,
    ) -> Result<Reply> {
        let now = self
            .locked()?
            .head
            .ok_or_else(|| anyhow::anyhow!("no head state yet: is the camera running?"))?;
        let mut j = [now.joints[0], now.joints[1], now.joints[2], now.joints[3]];
        let k = 2 * camera.index();
        j[k] += f64::from(pan_steps) * self.jog_step;
        j[k + 1] += f64::from(tilt_steps) * self.jog_step;
        let mut clamped = false;
        for (q, (lo, hi)) in j.iter_mut().zip(self.head_cfg.head.joint_limits()) {
            let c = q.clamp(lo, hi);
            clamped |= c != *q;
            *q = c;
        }
        let mut cmd = HeadCommand {
            seq,
            time_ns: bus::monotonic_ns(),
            joint_count: 4,
            ..HeadCommand::default()
        };
        cmd.joints[..4].copy_from_slice(&j);
        head_pub.send(cmd)?;
        Ok(Reply::Jogged {
            joints_deg: j.map(f64::to_degrees),
            clamped,
        })
    }

    /// The newest complete pair, copied out (grey): the feed keeps its lock only that
    /// long, not through a spec's refinement.
    fn pair(&self) -> Result<([vision::GrayImage; 2], [f64; 4])> {
        pair(&*self.locked()?)
    }

    fn specify(&self, o: &crate::protocol::Outline) -> Result<Specified> {
        let (images, joints) = self.pair()?;
        let pts = |v: &[[f64; 2]]| v.iter().map(|p| (p[0], p[1])).collect();
        let four = |v: &[[f64; 2]]| -> [(f64, f64); 4] {
            // Checked: a circle has exactly 4 handles (`protocol::parse`).
            [0, 1, 2, 3].map(|i| v.get(i).map_or((0.0, 0.0), |p| (p[0], p[1])))
        };
        let opt = SpecOptions {
            refine: true,
            outline: OutlineConfig::default(),
            support_snap: 10f64.to_radians(),
            support_normal: self.head_cfg.support.normal,
            standoff_m: 0.1,
        };
        if o.shape == crate::protocol::Shape::Circle {
            return Ok(specify_round(
                &self.optics(),
                &joints,
                Some([images[0].view(), images[1].view()]),
                &four(&o.left),
                &four(&o.right),
                &opt,
            )?);
        }
        Ok(specify(
            &self.optics(),
            &joints,
            Some([images[0].view(), images[1].view()]),
            &Outlines {
                left: pts(&o.left),
                right: pts(&o.right),
                edge: o.edge,
            },
            &opt,
        )?)
    }
}

/// The newest pair with the same frame number, and the joints it was taken at.
fn pair(l: &Latest) -> Result<([vision::GrayImage; 2], [f64; 4])> {
    let [left, right] = &l.frames;
    let newest = left
        .iter()
        .rev()
        .find_map(|a| right.iter().find(|b| b.seq == a.seq).map(|b| (a, b)));
    match newest {
        Some((a, b)) => Ok(([a.gray()?, b.gray()?], a.joints)),
        None if left.is_empty() || right.is_empty() => {
            anyhow::bail!("no frames from the cameras yet")
        }
        None => anyhow::bail!("no complete stereo pair yet: try again in a moment"),
    }
}

fn face_reply(s: &Specified, published: bool, id: u64) -> Reply {
    let k = s.spec.corners as usize;
    let fitted = nalgebra::Vector3::from(s.spec.fitted_normal);
    let used = nalgebra::Vector3::from(s.spec.normal);
    Reply::Face {
        id,
        published,
        seq: s.spec.seq,
        left: s.left.iter().map(|c| [c.0, c.1]).collect(),
        right: s.right.iter().map(|c| [c.0, c.1]).collect(),
        residual_px: s.spec.residual_px[..k].to_vec(),
        midpoint_m: s.spec.midpoint,
        normal: s.spec.normal,
        normal_source: format!("{:?}", s.normal_source).to_lowercase(),
        fitted_normal_deg_off: fitted.angle(&used).to_degrees(),
        fit_rms_mm: s.spec.fit_rms_m * 1e3,
        radius_mm: s.radius_m.map(|r| r * 1e3),
    }
}
