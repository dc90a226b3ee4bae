use anyhow::{Context, Result};
use bus::{Bus, EventLoop, Flow, Wake};
use messages::{EllipseTrack, Pose3d, topics};
pub use stages::reconstruct::Config;
use stages::reconstruct::ReconstructStage;
use std::path::PathBuf;

#[derive(clap::Parser, Debug)]
#[command(about = "Stereo reconstruction of the object's and the hand's axes")]
pub struct Args {
    #[arg(long, default_value = "config/reconstructor.toml")]
    pub config: PathBuf,
    /// A head calibration file (`grasp calibrate`) in place of the config's
    /// `head_calibration`.
    #[arg(long)]
    pub head_calibration: Option<PathBuf>,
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
    let control = bus.control()?;
    let mut counts = [0u64; 2];
    let mut lp = EventLoop::new().control(&control);
    for s in &subs {
        lp = lp.input(s.listener(), None);
    }
    tracing::info!(
        timeout_ms = cfg.timeout_ns / 1_000_000,
        "reconstructor ready"
    );
    let mut stage = ReconstructStage::new(cfg);
    let exit = lp
        .tick(stage.tick_period())
        // Once per wake-up, with every track topic that woke it: the four tracks of a
        // frame often arrive together, and solving both targets before announcing
        // either lets the servo find both poses of the frame on its first wake-up.
        .run_passes(|wakes| -> Result<Flow> {
            let now = bus::monotonic_ns();
            let _span = tracing::trace_span!("reconstruct").entered();
            for &w in wakes {
                match w {
                    Wake::Input(i) => {
                        while let Some(t) = subs[i].receive()? {
                            stage.on_track(i, t, now);
                        }
                    }
                    Wake::Tick => stage.on_tick(now),
                    Wake::Missed(_) => {}
                }
            }
            // One wake-up per topic, after both targets' poses are out. A failed send
            // still lets the poses sent before it be announced.
            let mut wakes = [None, None];
            let mut sent = Ok(());
            stage.solve(&mut bus::monotonic_ns, |k, pose| {
                match pubs[k].send_deferred(pose) {
                    Ok((_, w)) => {
                        wakes[k] = Some(w);
                        counts[k] += 1;
                    }
                    Err(e) => sent = Err(e),
                }
            });
            let mut woken = Ok(());
            for w in wakes.into_iter().flatten() {
                if let Err(e) = w.wake() {
                    woken = Err(e);
                }
            }
            sent.context("publish pose")?;
            woken.context("announce pose")?;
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
