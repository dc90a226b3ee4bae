use anyhow::{Context, Result};
use bus::{Bus, EventLoop, Flow, Wake};
use messages::{EllipseTrack, Pose3d, Stage, TargetId, topics};
pub use stages::reconstruct::Config;
use stages::reconstruct::{Target, pairing::Paired};
use std::path::PathBuf;
use std::time::Duration;

#[derive(clap::Parser, Debug)]
#[command(about = "Stereo reconstruction of the object's and the hand's axes")]
pub struct Args {
    #[arg(long, default_value = "config/reconstructor.toml")]
    pub config: PathBuf,
    #[arg(long, default_value = "info")]
    pub log: String,
    #[command(flatten)]
    pub bus: bus::cli::BusArgs,
}

pub fn run(a: &Args, cfg: Config) -> Result<()> {
    let bus = Bus::open(&a.bus.options(), "reconstructor")?;
    let subs = [
        bus.subscriber::<EllipseTrack>(topics::TRACK_LEFT_OBJECT)?,
        bus.subscriber::<EllipseTrack>(topics::TRACK_RIGHT_OBJECT)?,
        bus.subscriber::<EllipseTrack>(topics::TRACK_LEFT_HAND)?,
        bus.subscriber::<EllipseTrack>(topics::TRACK_RIGHT_HAND)?,
    ];
    let pubs = [
        bus.publisher::<Pose3d>(topics::POSE_OBJECT)?,
        bus.publisher::<Pose3d>(topics::POSE_HAND)?,
    ];
    let control = bus.control_listener()?;
    let mut targets = [Target::new(TargetId::Object), Target::new(TargetId::Hand)];
    let mut out = Vec::new();
    let mut counts = [0u64; 2];
    let mut lp = EventLoop::new().control(&control);
    for s in &subs {
        lp = lp.input(s.listener(), None);
    }
    tracing::info!(
        timeout_ms = cfg.timeout_ns / 1_000_000,
        "reconstructor ready"
    );
    let exit = lp
        .tick(Duration::from_nanos(cfg.timeout_ns / 2))
        .run(|w| -> Result<Flow> {
            let now = bus::monotonic_ns();
            let _span = tracing::trace_span!("reconstruct").entered();
            let handle = |k: usize,
                          out: &mut Vec<Paired>,
                          targets: &mut [Target; 2],
                          counts: &mut [u64; 2]|
             -> Result<()> {
                for p in out.drain(..) {
                    let mut pose = targets[k].solve(&cfg, p);
                    pose.stages.set(Stage::Reconstructor, bus::monotonic_ns());
                    pubs[k].send(pose).context("publish pose")?;
                    counts[k] += 1;
                }
                Ok(())
            };
            match w {
                Wake::Input(i) => {
                    let k = i / 2;
                    while let Some(t) = subs[i].receive()? {
                        targets[k].pairer.push(t, i % 2 == 0, now, &mut out);
                    }
                    handle(k, &mut out, &mut targets, &mut counts)?;
                }
                Wake::Tick => {
                    for k in 0..2 {
                        targets[k].pairer.expire(now, cfg.timeout_ns, &mut out);
                        handle(k, &mut out, &mut targets, &mut counts)?;
                    }
                }
                Wake::Missed(_) => {}
            }
            Ok(Flow::Continue)
        })?;
    tracing::info!(
        ?exit,
        object_poses = counts[0],
        hand_poses = counts[1],
        "reconstructor stopped"
    );
    Ok(())
}
