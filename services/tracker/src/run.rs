use crate::config::Loaded;
use anyhow::{Result, bail};
use bus::{Bus, EventLoop, Flow, Wake};
use messages::{CameraId, EllipseTrack, Stage, TargetId, topics};
use std::path::PathBuf;
use std::time::Duration;
use vision::{RgbView, TrackOutcome, Tracker};

#[derive(clap::Parser, Debug)]
#[command(about = "CAMSHIFT tracker for one camera and one target")]
pub struct Args {
    #[arg(long, default_value = "config/trackers.toml")]
    pub config: PathBuf,
    #[arg(long, value_enum)]
    pub camera: Camera,
    /// Which target to track (its key of [targets] in the config).
    #[arg(long, value_enum)]
    pub target: Target,
    /// Warn when no frame arrives for this long (ms).
    #[arg(long, default_value_t = 1000)]
    pub frame_deadline_ms: u64,
    #[arg(long, default_value = "info")]
    pub log: String,
    #[command(flatten)]
    pub bus: bus::cli::BusArgs,
}

#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum Camera {
    Left,
    Right,
}

#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    Object,
    Hand,
}

impl Target {
    /// Its key of `[targets]` in the trackers' config.
    pub fn key(self) -> &'static str {
        match self {
            Target::Object => "object",
            Target::Hand => "hand",
        }
    }
}

pub fn run(a: &Args, cfg: Loaded) -> Result<()> {
    let camera = match a.camera {
        Camera::Left => CameraId::Left,
        Camera::Right => CameraId::Right,
    };
    let target = match a.target {
        Target::Object => TargetId::Object,
        Target::Hand => TargetId::Hand,
    };
    if a.frame_deadline_ms == 0 {
        bail!("--frame-deadline-ms must be at least 1");
    }
    let side = match a.camera {
        Camera::Left => "left",
        Camera::Right => "right",
    };
    let name = format!("tracker-{side}-{}", a.target.key());
    let bus = Bus::open(&a.bus.options(), &name)?;
    let frames = bus.frame_subscriber(topics::camera(camera))?;
    let out = bus.publisher::<EllipseTrack>(topics::track(camera, target))?;
    let control = bus.control()?;
    let mut tracker = Tracker::new(cfg.model, cfg.tracker)?;
    let (mut tracked, mut lost, mut skipped, mut was_lost) = (0u64, 0u64, 0u64, true);
    tracing::info!(camera = side, target = a.target.key(), "tracker ready");
    let exit = EventLoop::new()
        .control(&control)
        .input(
            frames.listener(),
            Some(Duration::from_millis(a.frame_deadline_ms)),
        )
        .run(|w| -> Result<Flow> {
            match w {
                Wake::Input(_) => {
                    // Only the newest frame matters; older ones are released unread.
                    let Some((sample, n_skipped)) = frames.latest()? else {
                        return Ok(Flow::Continue);
                    };
                    skipped += n_skipped;
                    // The frame is in hand: what follows is this stage's own work.
                    let received_ns = bus::monotonic_ns();
                    let h = *sample.user_header();
                    let _span = tracing::trace_span!("track", seq = h.seq).entered();
                    let view = match RgbView::new(
                        sample.payload(),
                        h.width as usize,
                        h.height as usize,
                        h.stride as usize,
                    ) {
                        Ok(v) => v,
                        Err(e) => {
                            tracing::warn!(seq = h.seq, error = %e, "frame refused");
                            return Ok(Flow::Continue);
                        }
                    };
                    let outcome = tracker.step(view);
                    drop(sample);
                    let mut m = stages::track::message(&outcome, &h, camera, target);
                    match &outcome {
                        TrackOutcome::Tracked(t) => {
                            tracked += 1;
                            if was_lost {
                                tracing::info!(seq = h.seq, window = ?t.window, "target acquired");
                            }
                            was_lost = false;
                        }
                        TrackOutcome::Lost(r) => {
                            lost += 1;
                            if !was_lost {
                                tracing::info!(seq = h.seq, reason = ?r, "target lost");
                            }
                            was_lost = true;
                        }
                    }
                    m.stages.set_received(Stage::Tracker, received_ns);
                    m.stages.set(Stage::Tracker, bus::monotonic_ns());
                    out.send(m)?;
                }
                Wake::Missed(_) => {
                    tracing::warn!(camera = side, "no frame for {} ms", a.frame_deadline_ms)
                }
                Wake::Tick => {}
            }
            Ok(Flow::Continue)
        })?;
    tracing::info!(?exit, tracked, lost, skipped, "tracker stopped");
    Ok(())
}
