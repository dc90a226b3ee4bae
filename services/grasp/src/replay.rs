//! `grasp replay IN.mcap`: publishes a recording back onto the bus — the bench setup in
//! which the trackers and everything downstream run with no camera or simulator.
//!
//! The whole selection is decoded into memory first, so what is measured downstream
//! does not include decompression. Frames are re-stamped as a camera would stamp them
//! (capture = publish = now); everything else is sent as recorded. Pacing: the recorded
//! timing, a fixed pair rate (`--rate`), or as fast as the consumers allow
//! (`--as-fast-as-consumers`: each pair waits until every `--wait-for` topic has
//! answered the previous one), which also makes a replay deterministic: no consumer
//! ever has two frames queued, so none skips one.

use anyhow::{Context, Result, bail};
use bus::Bus;
use messages::topics::{self, Kind, Topic};
use messages::{EllipseTrack, FrameHeader, GroundTruth, HeadState, Pose3d};
use recording::layout as mcapfmt;
use recording::reader::{Payload, load};
use recording::schedule::stage_lead;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

#[derive(clap::Args, Debug)]
pub struct ReplayArgs {
    /// Recording made by `grasp record`.
    pub input: PathBuf,
    /// Topics to publish, comma separated; default: what a camera publishes (both
    /// cameras' frames and the head state).
    #[arg(long, value_delimiter = ',')]
    pub topics: Vec<String>,
    /// Publish stereo pairs at this rate (Hz) instead of the recorded timing (0: the
    /// recorded timing).
    #[arg(long)]
    pub rate: Option<f64>,
    /// Publish each pair as soon as every `--wait-for` topic has answered the previous
    /// one (with `--rate`, whichever comes later).
    #[arg(long)]
    pub as_fast_as_consumers: bool,
    /// Topics whose messages (by frame sequence) answer a pair.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "track/left/object,track/right/object,track/left/hand,track/right/hand"
    )]
    pub wait_for: Vec<String>,
    /// Also write every answer received (the `--wait-for` topics) to this MCAP file:
    /// what the pipeline computed from the replay, for comparing runs.
    #[arg(long)]
    pub answers: Option<PathBuf>,
    /// Seconds a consumer may take to answer before the pair counts as unanswered.
    #[arg(long, default_value_t = 2.0)]
    pub consumer_timeout: f64,
    /// Play the recording this many times; sequence numbers keep rising.
    #[arg(long, default_value_t = 1)]
    pub repeat: u32,
    /// Stop after this many stereo pairs (with --repeat, across the repeats).
    #[arg(long)]
    pub max_pairs: Option<u64>,
    /// Wait (up to 20 s) until each frame topic has this many subscribers.
    #[arg(long, default_value_t = 1)]
    pub subscribers: usize,
    /// Milliseconds to stay on the bus after the last message (consumers finish).
    #[arg(long, default_value_t = 500)]
    pub linger_ms: u64,
    #[arg(long, default_value = "info")]
    pub log: String,
    #[command(flatten)]
    pub bus: bus::cli::BusArgs,
}

/// Publishes recorded bytes of one typed topic.
trait RawPub {
    /// `seq_offset` is added to sequence numbers that count frames (repeats).
    fn send(&self, raw: &[u8], now: u64, seq_offset: u64) -> Result<()>;
}

struct TypedPub<T: mcapfmt::Recordable + bus::Payload> {
    p: bus::Publisher<T>,
    topic: &'static str,
}

impl<T: mcapfmt::Recordable + bus::Payload + Restamp> RawPub for TypedPub<T> {
    fn send(&self, raw: &[u8], now: u64, seq_offset: u64) -> Result<()> {
        let mut v: T = mcapfmt::read(raw, self.topic)?;
        v.restamp(now, seq_offset);
        self.p.send(v)?;
        Ok(())
    }
}

/// What replay changes in a recorded message before publishing it again.
trait Restamp {
    /// `now`: the replay's clock; `seq_offset`: added to sequence numbers that count
    /// frames (repeats). Most messages go out as recorded.
    fn restamp(&mut self, _now: u64, _seq_offset: u64) {}
}

macro_rules! as_recorded {
    ($($t:ty),*) => { $(impl Restamp for $t {})* };
}
as_recorded!(
    messages::EllipseTrack,
    messages::Pose3d,
    messages::ArmVelocityCommand,
    messages::ArmPoseTarget,
    messages::GripperCommand,
    messages::ArmState,
    messages::HeadCommand,
    messages::SimToolPose,
    messages::ServoStatus,
    messages::Stamp
);

// Numbered like the frames, stamped when the camera publishes.
impl Restamp for HeadState {
    fn restamp(&mut self, now: u64, off: u64) {
        self.seq += off;
        self.time_ns = now;
    }
}

impl Restamp for GroundTruth {
    fn restamp(&mut self, now: u64, off: u64) {
        self.seq += off;
        self.time_ns = now;
    }
}

fn typed_pub(bus: &Bus, t: &'static Topic) -> Result<Box<dyn RawPub>> {
    Ok(messages::with_kind_type!(t.kind,
        frame => bail!("frames have their own publisher"),
        T => Box::new(TypedPub::<T> {
            p: bus.publisher::<T>(t.name)?,
            topic: t.name,
        })
    ))
}

/// One `--wait-for` topic: a subscriber whose messages name the frame they answer.
trait AnswerTap {
    fn listener(&self) -> &bus::Listener;
    /// Reads what arrived (recording it in `sink`); returns the newest frame sequence.
    fn drain(&self, sink: Option<&mut recording::writer::Sink>) -> Result<Option<u64>>;
}

struct Tap<T: mcapfmt::Recordable + bus::Payload> {
    sub: bus::Subscriber<T>,
    topic: &'static str,
    frame_seq: fn(&T) -> u64,
}

impl<T: mcapfmt::Recordable + bus::Payload> AnswerTap for Tap<T> {
    fn listener(&self) -> &bus::Listener {
        self.sub.listener()
    }
    fn drain(&self, mut sink: Option<&mut recording::writer::Sink>) -> Result<Option<u64>> {
        let mut newest = None;
        while let Some(m) = self.sub.receive()? {
            let s = (self.frame_seq)(&m);
            newest = Some(newest.map_or(s, |v: u64| v.max(s)));
            if let Some(sink) = sink.as_deref_mut() {
                sink.write_message(self.topic, &m, bus::monotonic_ns())?;
            }
        }
        Ok(newest)
    }
}

/// Answers to the pairs sent, per `--wait-for` topic: the taps, and the newest frame
/// sequence each has seen (apart, so a [`bus::Waiter`] can hold the taps' listeners
/// for the whole run while the answers seen change).
struct Answers {
    taps: Vec<Box<dyn AnswerTap>>,
    seen: Seen,
}

struct Seen {
    newest: Vec<Option<u64>>,
    sink: Option<recording::writer::Sink>,
}

impl Answers {
    fn open(bus: &Bus, names: &[String], record: Option<&Path>) -> Result<Answers> {
        let mut taps: Vec<Box<dyn AnswerTap>> = Vec::new();
        let mut all = Vec::new();
        for n in names {
            let t = topics::find(n).with_context(|| format!("--wait-for: unknown topic {n:?}"))?;
            all.push(t);
            let name = t.name;
            taps.push(match t.kind {
                Kind::EllipseTrack => Box::new(Tap::<EllipseTrack> {
                    sub: bus.subscriber(name)?,
                    topic: name,
                    frame_seq: |m| m.stamp.seq,
                }),
                Kind::Pose3d => Box::new(Tap::<Pose3d> {
                    sub: bus.subscriber(name)?,
                    topic: name,
                    frame_seq: |m| m.stamp.seq,
                }),
                Kind::ArmVelocityCommand => Box::new(Tap::<messages::ArmVelocityCommand> {
                    sub: bus.subscriber(name)?,
                    topic: name,
                    frame_seq: |m| m.stamp.seq,
                }),
                // The servo reports every step, whatever it commanded.
                Kind::ServoStatus => Box::new(Tap::<messages::ServoStatus> {
                    sub: bus.subscriber(name)?,
                    topic: name,
                    frame_seq: |m| m.stamp.seq,
                }),
                k => bail!(
                    "--wait-for {}: a {k:?} topic carries no frame sequence; use tracks, poses, arm/velocity or servo/status",
                    t.name
                ),
            });
        }
        let sink = match record {
            Some(p) => Some(recording::writer::Sink::create(p, &all, "none", None)?),
            None => None,
        };
        Ok(Answers {
            seen: Seen {
                newest: vec![None; taps.len()],
                sink,
            },
            taps,
        })
    }
}

impl Seen {
    fn drain(&mut self, taps: &[Box<dyn AnswerTap>]) -> Result<()> {
        for (i, t) in taps.iter().enumerate() {
            if let Some(s) = t.drain(self.sink.as_mut())? {
                self.newest[i] = Some(self.newest[i].map_or(s, |v| v.max(s)));
            }
        }
        Ok(())
    }
    fn answered(&self, seq: u64) -> bool {
        self.newest.iter().all(|n| n.is_some_and(|v| v >= seq))
    }
}

/// Blocks (in a WaitSet, not spinning) until `deadline` has passed and, with
/// `answer`, every answer topic has reached that sequence or `give_up` passed.
/// Returns false when the run is being stopped.
fn wait(
    waiter: &bus::Waiter,
    taps: &[Box<dyn AnswerTap>],
    seen: &mut Seen,
    deadline: Instant,
    answer: Option<(u64, Instant)>,
    unanswered: &mut u64,
) -> Result<bool> {
    loop {
        seen.drain(taps)?;
        let now = Instant::now();
        let answered = answer.is_none_or(|(s, _)| seen.answered(s));
        let gave_up = answer.is_some_and(|(_, g)| now >= g);
        if now >= deadline && (answered || gave_up) {
            if !answered {
                *unanswered += 1;
            }
            return Ok(true);
        }
        let mut until = deadline;
        if !answered && let Some((_, g)) = answer {
            until = if now >= deadline { g } else { deadline.min(g) };
        }
        let nap = until
            .saturating_duration_since(now)
            .max(Duration::from_micros(50));
        if let bus::Waited::Stop(_) = waiter.wait(nap)? {
            return Ok(false);
        }
    }
}

pub fn run(a: &ReplayArgs) -> Result<()> {
    let want: Vec<&'static Topic> = if a.topics.is_empty() {
        vec![
            topics::find(topics::CAMERA_LEFT).context("camera topic")?,
            topics::find(topics::CAMERA_RIGHT).context("camera topic")?,
            topics::find(topics::HEAD_STATE).context("head topic")?,
        ]
    } else {
        crate::record::resolve_topics(&a.topics)?
    };
    if let Some(r) = a.rate
        && !(r.is_finite() && r >= 0.0)
    {
        bail!("--rate = {r}: must be a number of pairs per second (0: recorded timing)");
    }
    let rate = a.rate.filter(|r| *r > 0.0);
    if !(a.consumer_timeout.is_finite() && a.consumer_timeout > 0.0) {
        bail!(
            "--consumer-timeout = {}: must be positive seconds",
            a.consumer_timeout
        );
    }
    if let Some(p) = &a.answers
        && p.exists()
    {
        bail!("--answers {}: exists; not overwriting it", p.display());
    }
    if a.repeat == 0 {
        bail!("--repeat = 0: nothing would be replayed");
    }
    // The bus first: its signal handlers and the heartbeat cover the reading too.
    let bus = Bus::open(&a.bus.options(), &format!("replay-{}", std::process::id()))?;
    let control = bus.control()?;
    let mut looked = Instant::now();
    let loaded = load(&a.input, &want, &mut || {
        control.beat();
        // The stop event costs a system call to look at: ten times a second is enough.
        if looked.elapsed() >= Duration::from_millis(100) {
            looked = Instant::now();
            if control.stop_requested() {
                return false;
            }
        }
        !bus::termination_requested()
    })?;
    if loaded.items.is_empty() {
        bail!(
            "{}: none of the selected topics ({}) is in the recording",
            a.input.display(),
            want.iter().map(|t| t.name).collect::<Vec<_>>().join(", ")
        );
    }
    let mut frame_pubs: HashMap<&'static str, bus::FramePublisher> = HashMap::new();
    let mut typed: HashMap<&'static str, Box<dyn RawPub>> = HashMap::new();
    let mut max_seq = 0u64;
    for t in &want {
        if t.kind == Kind::Frame {
            let max_len = loaded
                .items
                .iter()
                .filter(|i| i.topic.name == t.name)
                .filter_map(|i| match &i.payload {
                    Payload::Frame { header, .. } => Some(header.payload_len()),
                    _ => None,
                })
                .max();
            if let Some(len) = max_len {
                frame_pubs.insert(t.name, bus.frame_publisher(t.name, len)?);
            }
        } else {
            typed.insert(t.name, typed_pub(&bus, t)?);
        }
    }
    for i in &loaded.items {
        if let Payload::Frame { header, .. } = &i.payload {
            max_seq = max_seq.max(header.seq);
        }
    }
    if a.answers.is_some() && !a.as_fast_as_consumers {
        bail!("--answers needs --as-fast-as-consumers (it records the --wait-for topics)");
    }
    let wait_for: &[String] = if a.as_fast_as_consumers {
        &a.wait_for
    } else {
        &[]
    };
    let mut answers = Answers::open(&bus, wait_for, a.answers.as_deref())?;
    // One WaitSet for every wait of the run (see `bus::Waits`).
    let waits = bus::Waits::new()?;
    let answer_listeners: Vec<_> = answers.taps.iter().map(|t| t.listener()).collect();
    let waiter = waits.attach(Some(&control), &answer_listeners)?;
    // Consumers start at their own pace under the supervisor: wait for them, so the
    // first pairs are not published to nobody.
    let t_sub = Instant::now();
    while frame_pubs
        .values()
        .any(|p| p.subscriber_count() < a.subscribers)
    {
        if t_sub.elapsed() > Duration::from_secs(20) {
            bail!(
                "no {} subscriber(s) on the frame topics after 20 s",
                a.subscribers
            );
        }
        if !wait(
            &waiter,
            &answers.taps,
            &mut answers.seen,
            Instant::now() + Duration::from_millis(20),
            None,
            &mut 0,
        )? {
            return Ok(());
        }
    }
    tracing::info!(
        file = %a.input.display(), frames = loaded.frames, messages = loaded.items.len(),
        unpaired_images = loaded.unpaired_images, half_pairs = loaded.half_pairs, orphans = loaded.orphans, rate = ?rate, consumers = a.as_fast_as_consumers,
        "replaying"
    );
    let t0 = loaded.items[0].log_ns;
    let span = loaded.items.last().map_or(0, |i| i.log_ns - t0);
    let pair_gap = if loaded.frames > 2 {
        span / (loaded.frames as u64 / 2).max(1)
    } else {
        33_000_000
    };
    let start = Instant::now();
    let (mut pairs, mut unanswered, mut sent) = (0u64, 0u64, 0u64);
    let mut stopped = false;
    let mut current: Option<u64> = None;
    let mut last_copy = Duration::ZERO;
    'outer: for rep in 0..a.repeat as u64 {
        let seq_off = rep * (max_seq + 1);
        let time_off = rep * (span + pair_gap);
        let items = &loaded.items;
        let mut idx = 0;
        while idx < items.len() {
            // Behind its schedule the replay publishes without waiting, and its waits
            // are where it beats: beat here too (cheap when not due).
            waiter.beat();
            let it = &items[idx];
            let Payload::Frame { header, .. } = &it.payload else {
                // Head state, ground truth, …: at their recorded time, or right after
                // the pair they came with.
                let deadline = match rate {
                    None if !a.as_fast_as_consumers => {
                        start + Duration::from_nanos(it.log_ns - t0 + time_off)
                    }
                    _ => Instant::now(),
                };
                if deadline > Instant::now()
                    && !wait(
                        &waiter,
                        &answers.taps,
                        &mut answers.seen,
                        deadline,
                        None,
                        &mut unanswered,
                    )?
                {
                    stopped = true;
                    break 'outer;
                }
                let now = bus::monotonic_ns();
                if let Payload::Raw(raw) = &it.payload {
                    typed[it.topic.name].send(raw, now, seq_off)?;
                }
                sent += 1;
                idx += 1;
                continue;
            };
            // The pair: this frame and the next ones of the same sequence (sorted by
            // capture time, they are adjacent).
            let seq = header.seq + seq_off;
            let mut end = idx + 1;
            while end < items.len()
                && matches!(&items[end].payload, Payload::Frame { header: h, .. } if h.seq == header.seq)
            {
                end += 1;
            }
            // A source that numbered again from zero (camera restart inside the
            // recording) starts new pairs too.
            let new_pair = current
                .is_none_or(|c| seq > c || seq + stages::reconstruct::pairing::RESTART_GAP < c);
            if new_pair && a.max_pairs.is_some_and(|m| pairs >= m) {
                break 'outer;
            }
            let deadline = match rate {
                Some(r) if new_pair => start + Duration::from_secs_f64(pairs as f64 / r),
                Some(_) => Instant::now(),
                // As fast as the consumers allow: no clock, only their answers.
                None if a.as_fast_as_consumers => Instant::now(),
                None => start + Duration::from_nanos(it.log_ns - t0 + time_off),
            };
            // Like a camera driver, the images are in the buffers before the frame is
            // announced: copy shortly before the pair's time, stamp and send at it. Not
            // right after the previous pair: the copy holds a core for a few hundred
            // µs, which the consumers of that pair may still need. (Paced by the
            // consumers, the next pair is copied while they finish the last one, as a
            // camera exposes its next frame: that keeps the pipeline full.)
            if let Some(stage_at) = deadline.checked_sub(stage_lead(last_copy))
                && stage_at > Instant::now()
                && !wait(
                    &waiter,
                    &answers.taps,
                    &mut answers.seen,
                    stage_at,
                    None,
                    &mut unanswered,
                )?
            {
                stopped = true;
                break 'outer;
            }
            let copy_start = Instant::now();
            let mut loans = Vec::with_capacity(end - idx);
            for item in &items[idx..end] {
                if let Payload::Frame { header: h, pixels } = &item.payload {
                    let mut loan = frame_pubs[item.topic.name].loan(h.payload_len())?;
                    loan.payload_mut()
                        .copy_from_slice(&pixels[..h.payload_len()]);
                    loans.push((loan, *h));
                }
            }
            last_copy = copy_start.elapsed();
            let answer = match (new_pair && a.as_fast_as_consumers, current) {
                (true, Some(prev)) => Some((
                    prev,
                    Instant::now() + Duration::from_secs_f64(a.consumer_timeout),
                )),
                _ => None,
            };
            if (deadline > Instant::now() || answer.is_some())
                && !wait(
                    &waiter,
                    &answers.taps,
                    &mut answers.seen,
                    deadline,
                    answer,
                    &mut unanswered,
                )?
            {
                stopped = true;
                break 'outer;
            }
            if new_pair {
                current = Some(seq);
                pairs += 1;
            }
            let _span = tracing::trace_span!("replay_publish", seq).entered();
            let capture_ns = bus::monotonic_ns();
            let mut wakes = Vec::with_capacity(loans.len());
            for (mut loan, h) in loans {
                *loan.header_mut() = FrameHeader {
                    seq: h.seq + seq_off,
                    capture_ns,
                    publish_ns: bus::monotonic_ns(),
                    ..h
                };
                wakes.push(loan.send_deferred()?.1);
                sent += 1;
            }
            // The pair is announced once both images are out.
            for w in wakes {
                w.wake()?;
            }
            idx = end;
        }
    }
    // The last pair's answers, then a moment for whatever runs after the answers.
    // After a stop (Ctrl-C, the supervisor) the consumers are going too: no waiting.
    if a.as_fast_as_consumers
        && !stopped
        && let Some(last) = current
    {
        let give_up = Instant::now() + Duration::from_secs_f64(a.consumer_timeout);
        wait(
            &waiter,
            &answers.taps,
            &mut answers.seen,
            Instant::now(),
            Some((last, give_up)),
            &mut unanswered,
        )?;
    }
    let elapsed = start.elapsed().as_secs_f64();
    if !stopped {
        wait(
            &waiter,
            &answers.taps,
            &mut answers.seen,
            Instant::now() + Duration::from_millis(a.linger_ms),
            None,
            &mut 0,
        )?;
    }
    tracing::info!(
        pairs,
        messages = sent,
        unanswered,
        seconds = format!("{elapsed:.2}"),
        pair_rate_hz = format!("{:.1}", pairs as f64 / elapsed.max(1e-9)),
        "replay finished"
    );
    if unanswered > 0 {
        tracing::warn!(unanswered, "pairs not answered within --consumer-timeout");
    }
    if let (Some(sink), Some(p)) = (answers.seen.sink.take(), &a.answers) {
        sink.finish()
            .with_context(|| format!("cannot finish {}", p.display()))?;
    }
    Ok(())
}
