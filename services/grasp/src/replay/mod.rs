//! `grasp replay IN.mcap`: publishes a recording back onto the bus — the bench setup in
//! which the trackers and everything downstream run with no camera or simulator.
//!
//! The recording is read twice, a chunk at a time: once for its index (headers and
//! small messages, in capture order), then for the pixels, by a thread that stays a few
//! images ahead of the sends, so memory does not grow with the recording's length.
//! Frames are re-stamped as a camera would stamp them (capture = publish = now);
//! everything else is sent as recorded. Pacing ([`recording::schedule`]): the recorded
//! timing, a fixed pair rate (`--rate`), or as fast as the consumers allow
//! (`--as-fast-as-consumers`: each pair waits until every `--wait-for` topic has
//! answered the previous one), which also makes a replay deterministic: no consumer
//! ever has two frames queued, so none skips one.

mod ports;

use anyhow::{Context, Result, bail};
use bus::Bus;
use messages::FrameHeader;
use messages::topics::{self, Kind, Topic};
use ports::{AnswerTap, Answers, RawPub, Seen, typed_pub, wait};
use recording::reader::{ImageMode, Images, Item, Loaded, Payload, load};
use recording::schedule::{Due, Key, Pacing, Schedule, Step, stage_lead};
use std::collections::HashMap;
use std::ops::Range;
use std::path::PathBuf;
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
    /// Decode every image into memory before the first pair, as a benchmark wants (no
    /// decompression while it measures); memory then grows with the recording.
    /// Without it the images are read a few ahead of the sends, by a thread of their
    /// own: memory stays flat however long the recording.
    #[arg(long)]
    pub preload: bool,
    /// Milliseconds to stay on the bus after the last message (consumers finish).
    #[arg(long, default_value_t = 500)]
    pub linger_ms: u64,
    #[arg(long, default_value = "info")]
    pub log: String,
    #[command(flatten)]
    pub bus: bus::cli::BusArgs,
}

/// The topics to publish: `--topics`, or what a camera publishes.
fn selection(a: &ReplayArgs) -> Result<Vec<&'static Topic>> {
    if a.topics.is_empty() {
        return Ok(vec![
            topics::find(topics::CAMERA_LEFT).context("camera topic")?,
            topics::find(topics::CAMERA_RIGHT).context("camera topic")?,
            topics::find(topics::HEAD_STATE).context("head topic")?,
        ]);
    }
    crate::record::resolve_topics(&a.topics)
}

/// Checks the arguments before anything is opened; the pacing they ask for.
fn check(a: &ReplayArgs) -> Result<Pacing> {
    if let Some(r) = a.rate
        && !(r.is_finite() && r >= 0.0)
    {
        bail!("--rate = {r}: must be a number of pairs per second (0: recorded timing)");
    }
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
    if a.answers.is_some() && !a.as_fast_as_consumers {
        bail!("--answers needs --as-fast-as-consumers (it records the --wait-for topics)");
    }
    Ok(Pacing {
        rate: a.rate.filter(|r| *r > 0.0),
        consumers: a.as_fast_as_consumers,
    })
}

/// For long work before the loop (reading a recording): beats, and says whether to go
/// on — false once a signal came or the supervisor asked for a stop. Called once per
/// message; the stop event costs a system call to look at, so ten times a second.
fn going_on(control: &bus::Control) -> impl FnMut() -> bool + '_ {
    let mut looked = Instant::now();
    move || {
        control.beat();
        if looked.elapsed() >= Duration::from_millis(100) {
            looked = Instant::now();
            if control.stop_requested() {
                return false;
            }
        }
        !bus::termination_requested()
    }
}

/// The recording's index, read while beating and watching for a stop: a recording of
/// gigabytes takes a while, and under the supervisor the replay must not be taken for
/// stuck starting.
fn read_index(a: &ReplayArgs, want: &[&'static Topic], control: &bus::Control) -> Result<Loaded> {
    let loaded = load(&a.input, want, &mut going_on(control))?;
    if loaded.items.is_empty() {
        bail!(
            "{}: none of the selected topics ({}) is in the recording",
            a.input.display(),
            want.iter().map(|t| t.name).collect::<Vec<_>>().join(", ")
        );
    }
    Ok(loaded)
}

/// A publisher per selected topic that the recording holds; frame publishers sized for
/// the largest image of their topic.
type Publishers = (
    HashMap<&'static str, bus::FramePublisher>,
    HashMap<&'static str, Box<dyn RawPub>>,
);

fn publishers(bus: &Bus, want: &[&'static Topic], items: &[Item]) -> Result<Publishers> {
    let mut frame_pubs = HashMap::new();
    let mut typed = HashMap::new();
    for t in want {
        if t.kind == Kind::Frame {
            let max_len = items
                .iter()
                .filter(|i| i.topic.name == t.name)
                .filter_map(|i| match &i.payload {
                    Payload::Frame { header, .. } => Some(header.payload_len()),
                    Payload::Raw(_) => None,
                })
                .max();
            if let Some(len) = max_len {
                frame_pubs.insert(t.name, bus.frame_publisher(t.name, len)?);
            }
        } else {
            typed.insert(t.name, typed_pub(bus, t)?);
        }
    }
    Ok((frame_pubs, typed))
}

fn key(i: &Item) -> Key {
    match &i.payload {
        Payload::Frame { header, .. } => Key::Frame {
            seq: header.seq,
            log_ns: i.log_ns,
        },
        Payload::Raw(_) => Key::Other { log_ns: i.log_ns },
    }
}

/// The replay under way: the schedule's steps are waited for and sent here.
struct Replayer<'a, 'w, 'l> {
    a: &'a ReplayArgs,
    items: &'a [Item],
    frame_pubs: HashMap<&'static str, bus::FramePublisher>,
    typed: HashMap<&'static str, Box<dyn RawPub>>,
    images: Images,
    control: &'a bus::Control,
    waiter: &'a bus::Waiter<'w, 'l>,
    taps: &'a [Box<dyn AnswerTap>],
    seen: Seen,
    start: Instant,
    last_copy: Duration,
    /// Pairs sent.
    pairs: u64,
    unanswered: u64,
    sent: u64,
}

impl Replayer<'_, '_, '_> {
    fn at(&self, due: Due) -> Instant {
        match due {
            Due::Now => Instant::now(),
            Due::At(d) => self.start + d,
        }
    }

    /// Waits until `until` (and, with `answer`, the answers or the give-up time); false
    /// when the run is being stopped.
    fn wait(&mut self, until: Instant, answer: Option<(u64, Instant)>) -> Result<bool> {
        wait(
            self.waiter,
            self.taps,
            &mut self.seen,
            until,
            answer,
            &mut self.unanswered,
        )
    }

    /// Head state, ground truth, …: at their recorded time, or right after the pair
    /// they came with. False when the run is being stopped.
    fn message(&mut self, item: usize, seq_offset: u64, due: Due) -> Result<bool> {
        let at = self.at(due);
        if at > Instant::now() && !self.wait(at, None)? {
            return Ok(false);
        }
        let it = &self.items[item];
        if let Payload::Raw(raw) = &it.payload {
            self.typed[it.topic.name].send(raw, bus::monotonic_ns(), seq_offset)?;
        }
        self.sent += 1;
        Ok(true)
    }

    /// One stereo pair. Like a camera driver, the images are in the buffers before the
    /// frame is announced: copied shortly before the pair's time, stamped and sent at
    /// it. Not right after the previous pair: the copy holds a core for a few hundred
    /// µs, which the consumers of that pair may still need. (Paced by the consumers,
    /// the next pair is copied while they finish the last one, as a camera exposes its
    /// next frame: that keeps the pipeline full.) False when the run is being stopped.
    fn pair(
        &mut self,
        items: Range<usize>,
        rep: u32,
        seq_offset: u64,
        new_pair: bool,
        due: Due,
        answer: Option<u64>,
    ) -> Result<bool> {
        let deadline = self.at(due);
        if let Some(stage_at) = deadline.checked_sub(stage_lead(self.last_copy))
            && stage_at > Instant::now()
            && !self.wait(stage_at, None)?
        {
            return Ok(false);
        }
        // The pixels first: a wait for the image reader is not the copy's time.
        let mut pixels = Vec::with_capacity(items.len());
        for item in &self.items[items] {
            if let Payload::Frame { header: h, image } = &item.payload {
                let waiter = self.waiter;
                let control = self.control;
                let px = self.images.take(rep, *image, &mut || {
                    waiter.beat();
                    !control.stop_requested() && !bus::termination_requested()
                })?;
                if px.len() < h.payload_len() {
                    bail!(
                        "{}: image {} of {} has {} bytes, its header needs {}",
                        self.a.input.display(),
                        h.seq,
                        item.topic.name,
                        px.len(),
                        h.payload_len()
                    );
                }
                pixels.push((item.topic.name, *h, px));
            }
        }
        let copy_start = Instant::now();
        let mut loans = Vec::with_capacity(pixels.len());
        for (topic, h, px) in &pixels {
            let mut loan = self.frame_pubs[topic].loan(h.payload_len())?;
            loan.payload_mut().copy_from_slice(&px[..h.payload_len()]);
            loans.push((loan, *h));
        }
        self.last_copy = copy_start.elapsed();
        let answer = answer.map(|prev| {
            (
                prev,
                Instant::now() + Duration::from_secs_f64(self.a.consumer_timeout),
            )
        });
        // Field by field: the loans still borrow the publishers.
        if (deadline > Instant::now() || answer.is_some())
            && !wait(
                self.waiter,
                self.taps,
                &mut self.seen,
                deadline,
                answer,
                &mut self.unanswered,
            )?
        {
            return Ok(false);
        }
        let _span = tracing::trace_span!(
            "replay_publish",
            seq = loans.first().map(|l| l.1.seq + seq_offset)
        )
        .entered();
        let capture_ns = bus::monotonic_ns();
        let mut wakes = Vec::with_capacity(loans.len());
        for (mut loan, h) in loans {
            *loan.header_mut() = FrameHeader {
                seq: h.seq + seq_offset,
                capture_ns,
                publish_ns: bus::monotonic_ns(),
                ..h
            };
            wakes.push(loan.send_deferred()?.1);
            self.sent += 1;
        }
        // The pair is announced once both images are out.
        for w in wakes {
            w.wake()?;
        }
        if new_pair {
            self.pairs += 1;
        }
        Ok(true)
    }

    /// Every step of `schedule`; false when the run was stopped.
    fn play(&mut self, schedule: &mut Schedule) -> Result<bool> {
        for step in schedule {
            // Behind its schedule the replay publishes without waiting, and its waits
            // are where it beats: beat here too (cheap when not due).
            self.waiter.beat();
            let went_on = match step {
                Step::Message {
                    item,
                    seq_offset,
                    due,
                    ..
                } => self.message(item, seq_offset, due)?,
                Step::Pair {
                    items,
                    rep,
                    seq_offset,
                    new_pair,
                    due,
                    answer,
                    ..
                } => self.pair(items, rep, seq_offset, new_pair, due, answer)?,
            };
            if !went_on {
                return Ok(false);
            }
        }
        Ok(true)
    }
}

pub fn run(a: &ReplayArgs) -> Result<()> {
    let want = selection(a)?;
    let pacing = check(a)?;
    // The bus first: its signal handlers and the heartbeat cover the reading too.
    let bus = Bus::open(&a.bus.options(), &format!("replay-{}", std::process::id()))?;
    let control = bus.control()?;
    let loaded = read_index(a, &want, &control)?;
    let (frame_pubs, typed) = publishers(&bus, &want, &loaded.items)?;
    let wait_for: &[String] = if a.as_fast_as_consumers {
        &a.wait_for
    } else {
        &[]
    };
    let Answers { taps, mut seen } = Answers::open(&bus, wait_for, a.answers.as_deref())?;
    // One WaitSet for every wait of the run (see `bus::Waits`).
    let waits = bus::Waits::new()?;
    let answer_listeners: Vec<_> = taps.iter().map(|t| t.listener()).collect();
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
        let nap = Instant::now() + Duration::from_millis(20);
        if !wait(&waiter, &taps, &mut seen, nap, None, &mut 0)? {
            return Ok(());
        }
    }
    tracing::info!(
        file = %a.input.display(), frames = loaded.frames, messages = loaded.items.len(),
        unpaired_images = loaded.unpaired_images, half_pairs = loaded.half_pairs, orphans = loaded.orphans, rate = ?pacing.rate, consumers = a.as_fast_as_consumers,
        "replaying"
    );
    let wanted = loaded.images();
    let mut schedule = Schedule::new(
        loaded.items.iter().map(key).collect(),
        pacing,
        a.repeat,
        a.max_pairs,
    );
    let mode = if a.preload {
        ImageMode::Preload
    } else {
        ImageMode::Stream
    };
    let mut go_on = going_on(&control);
    let mut images = Images::open(&a.input, wanted, a.repeat, mode, &mut go_on)?;
    // The clock starts once the reader is ahead.
    images.prime(&mut go_on)?;
    let mut r = Replayer {
        a,
        items: &loaded.items,
        frame_pubs,
        typed,
        images,
        control: &control,
        waiter: &waiter,
        taps: &taps,
        seen,
        start: Instant::now(),
        last_copy: Duration::ZERO,
        pairs: 0,
        unanswered: 0,
        sent: 0,
    };
    let finished = r.play(&mut schedule)?;
    // The last pair's answers, then a moment for whatever runs after the answers.
    // After a stop (Ctrl-C, the supervisor) the consumers are going too: no waiting.
    if a.as_fast_as_consumers
        && finished
        && let Some(last) = schedule.last_pair()
    {
        let give_up = Instant::now() + Duration::from_secs_f64(a.consumer_timeout);
        r.wait(Instant::now(), Some((last, give_up)))?;
    }
    let elapsed = r.start.elapsed().as_secs_f64();
    if finished {
        r.wait(Instant::now() + Duration::from_millis(a.linger_ms), None)?;
    }
    let pairs = r.pairs;
    tracing::info!(
        pairs,
        messages = r.sent,
        unanswered = r.unanswered,
        seconds = format!("{elapsed:.2}"),
        pair_rate_hz = format!("{:.1}", pairs as f64 / elapsed.max(1e-9)),
        "replay finished"
    );
    if r.unanswered > 0 {
        tracing::warn!(
            unanswered = r.unanswered,
            "pairs not answered within --consumer-timeout"
        );
    }
    if let (Some(sink), Some(p)) = (r.seen.sink.take(), &a.answers) {
        sink.finish()
            .with_context(|| format!("cannot finish {}", p.display()))?;
    }
    Ok(())
}
