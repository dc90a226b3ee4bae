//! The observer process: counts what the pipeline processes publish, from quiet subscribers.

use anyhow::{Context, Result};
use bus::{Bus, EventLoop, Flow};
use messages::{ArmVelocityCommand, EllipseTrack, HeadState, Pose3d, topics};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use super::*;

#[derive(clap::Args, Debug)]
pub struct ObserveArgs {
    /// Pairs the source will publish.
    #[arg(long)]
    pub pairs: u64,
    #[arg(long, default_value_t = 10)]
    pub warmup: u64,
    /// Write the figures (JSON) here.
    #[arg(long)]
    pub out: PathBuf,
    /// End after this long without any message once pairs have flowed.
    #[arg(long, default_value_t = 2000)]
    pub idle_ms: u64,
    #[arg(long, default_value = "warn")]
    pub log: String,
    #[command(flatten)]
    pub bus: bus::cli::BusArgs,
}

/// The bench's eyes inside the multi-process run: every stage's output, by pair.
pub fn observe(a: &ObserveArgs) -> Result<()> {
    let bus = Bus::open(&a.bus.options(), "bench-observer")?;
    // Only the servo's status wakes the observer: it is the last message of every
    // servo step, so the observer runs after the pair's command is out, never between
    // the stages it measures (a wake-up there takes a pipeline core, and waking it
    // across cores costs the waker tens of µs on this VM: counted as the pipeline's
    // cost). Everything else is
    // read quietly then, and on a 20 ms tick while the servo is not stepping (the
    // queues hold 8 messages: 20 ms of pairs up to 400 Hz).
    let tracks = [
        bus.quiet_subscriber::<EllipseTrack>(topics::TRACK_LEFT_OBJECT)?,
        bus.quiet_subscriber::<EllipseTrack>(topics::TRACK_RIGHT_OBJECT)?,
        bus.quiet_subscriber::<EllipseTrack>(topics::TRACK_LEFT_HAND)?,
        bus.quiet_subscriber::<EllipseTrack>(topics::TRACK_RIGHT_HAND)?,
    ];
    let poses = [
        bus.quiet_subscriber::<Pose3d>(topics::POSE_OBJECT)?,
        bus.quiet_subscriber::<Pose3d>(topics::POSE_HAND)?,
    ];
    let cmds = bus.quiet_subscriber::<ArmVelocityCommand>(topics::ARM_VELOCITY)?;
    let status = bus.subscriber::<messages::ServoStatus>(topics::SERVO_STATUS)?;
    // The pairs' topic last: a pair is counted from its head state, so everything that
    // answers it must be subscribed before the first pair is seen (at `max` pacing a
    // few pairs go by while the other subscribers connect, and their answers would be
    // counted as the pipeline's drops).
    let head = bus.quiet_subscriber::<HeadState>(topics::HEAD_STATE)?;
    let control = bus.control()?;
    let mut tally = Tally::default();
    // Pairs seen (head states), the newest, and when the source last sent one.
    let mut src = (0u64, 0u64, Instant::now());
    let idle = Duration::from_millis(a.idle_ms);
    let start = Instant::now();
    let lp = EventLoop::new()
        .control(&control)
        .input(status.listener(), None)
        .tick(Duration::from_millis(20));
    let drain = |tally: &mut Tally, src: &mut (u64, u64, Instant)| -> Result<()> {
        // The pair first (its capture time), then what answered it, oldest stage first.
        while let Some(h) = head.receive()? {
            // The pair's own time, not when it was read (up to a tick later).
            tally.pair(h.seq, h.time_ns, a.warmup);
            // Only the source counts as activity: the servo's watchdog keeps
            // publishing commands after the last pair.
            *src = (src.0 + 1, h.seq, Instant::now());
        }
        for (i, t) in tracks.iter().enumerate() {
            while let Some(m) = t.receive()? {
                tally.track(i, &m, a.warmup);
            }
        }
        for (k, p) in poses.iter().enumerate() {
            while let Some(m) = p.receive()? {
                tally.pose(k, &m, a.warmup);
            }
        }
        while let Some(c) = cmds.receive()? {
            tally.command(&c, a.warmup);
        }
        while let Some(m) = status.receive()? {
            tally.servo_step(m.stamp.seq, a.warmup);
        }
        Ok(())
    };
    lp.run(|_| -> Result<Flow> {
        drain(&mut tally, &mut src)?;
        let (seen, last_seq, last_activity) = src;
        let all_in = seen >= a.pairs
            && (tally.stepped.contains(&last_seq)
                || last_activity.elapsed() > Duration::from_millis(500));
        let stalled = seen > 0 && last_activity.elapsed() > idle;
        let never = seen == 0 && start.elapsed() > Duration::from_secs(60);
        Ok(if all_in || stalled || never {
            Flow::Stop
        } else {
            Flow::Continue
        })
    })?;
    drain(&mut tally, &mut src)?;
    let m = tally.measured();
    std::fs::write(&a.out, serde_json::to_string(&m)?)
        .with_context(|| format!("cannot write {}", a.out.display()))?;
    Ok(())
}
