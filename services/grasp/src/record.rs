//! `grasp record OUT.mcap`: writes chosen bus topics, frames included, to an MCAP file
//! (layout in `mcapfmt`). Writes to `OUT.mcap.part` and renames on a clean finish, so a
//! file named OUT.mcap is always complete; refuses to overwrite a recording unless
//! told to.

use anyhow::{Context, Result, bail};
use bus::{Bus, EventLoop, Flow, Wake};
use messages::topics::{self, Topic};
use recording::layout::{self as mcapfmt, Recordable};
use recording::place::move_into_place;
use recording::spool::{Entry, Spool, WriterGone};
use recording::writer::Sink;
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(clap::Args, Debug)]
pub struct RecordArgs {
    /// Output file (.mcap).
    pub out: PathBuf,
    /// Topics to record, comma separated (full or short names, e.g. camera/left);
    /// default: every pipeline topic.
    #[arg(long, value_delimiter = ',')]
    pub topics: Vec<String>,
    /// Stop after this many seconds (default: until Ctrl-C or the supervisor's stop).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Chunk compression.
    #[arg(long, value_enum, default_value_t = recording::layout::Compression::Lz4)]
    pub compression: recording::layout::Compression,
    /// Replace OUT if it exists.
    #[arg(long)]
    pub force: bool,
    /// Memory (MiB) for messages taken off the bus and not yet on disk. The writer runs
    /// on a thread of its own, so a disk that stalls (writeback, another recording) does
    /// not stop the recorder from taking frames off the bus; past this, messages are
    /// dropped, counted and named at the end. 128 MiB: over two seconds of both cameras.
    #[arg(long, default_value_t = 128)]
    pub buffer_mib: u64,
    /// Fault injection: the writer thread stalls this long once, a second into the
    /// recording, as a disk in writeback does (the fixture of the slow-disk test).
    #[arg(long, hide = true)]
    pub inject_disk_stall_ms: Option<u64>,
    /// Camera config with the head's `[head]` table (e.g. config/camera.toml): adds
    /// world → camera_left / camera_right to /tf from each head state.
    #[arg(long)]
    pub head_config: Option<PathBuf>,
    #[arg(long, default_value = "info")]
    pub log: String,
    #[command(flatten)]
    pub bus: bus::cli::BusArgs,
}

/// One subscribed topic.
trait Tap {
    fn listener(&self) -> &bus::Listener;
    /// Moves what is pending into the spool.
    fn drain(&self, spool: &mut Spool) -> Result<std::result::Result<(), WriterGone>>;
    /// Drops what is pending.
    fn skip(&self) -> Result<()>;
}

struct TypedTap<T: Recordable + bus::Payload> {
    sub: bus::Subscriber<T>,
    topic: &'static str,
}

impl<T: Recordable + bus::Payload> Tap for TypedTap<T> {
    fn listener(&self) -> &bus::Listener {
        self.sub.listener()
    }
    fn drain(&self, spool: &mut Spool) -> Result<std::result::Result<(), WriterGone>> {
        while let Some(m) = self.sub.receive()? {
            let log_ns = bus::monotonic_ns();
            let raw = mcapfmt::bytes_of(&m);
            match spool.admit(self.topic, raw.len()) {
                Err(g) => return Ok(Err(g)),
                Ok(false) => continue,
                Ok(true) => {}
            }
            let e = Entry::Message {
                topic: self.topic,
                seq: m.seq(),
                log_ns,
                time_ns: m.time_ns(),
                raw: raw.to_vec(),
            };
            if let Err(g) = spool.send(e) {
                return Ok(Err(g));
            }
        }
        Ok(Ok(()))
    }
    fn skip(&self) -> Result<()> {
        while self.sub.receive()?.is_some() {}
        Ok(())
    }
}

struct FrameTap {
    sub: bus::FrameSubscriber,
    topic: &'static str,
}

impl Tap for FrameTap {
    fn listener(&self) -> &bus::Listener {
        self.sub.listener()
    }
    fn drain(&self, spool: &mut Spool) -> Result<std::result::Result<(), WriterGone>> {
        while let Some(s) = self.sub.receive()? {
            let log_ns = bus::monotonic_ns();
            match spool.admit(self.topic, s.payload().len()) {
                Err(g) => return Ok(Err(g)),
                Ok(false) => continue,
                Ok(true) => {}
            }
            let e = Entry::Frame {
                topic: self.topic,
                header: *s.user_header(),
                log_ns,
                pixels: s.payload().to_vec(),
            };
            // The sample goes back to the camera at once: the copy is what waits.
            drop(s);
            if let Err(g) = spool.send(e) {
                return Ok(Err(g));
            }
        }
        Ok(Ok(()))
    }
    fn skip(&self) -> Result<()> {
        while self.sub.receive()?.is_some() {}
        Ok(())
    }
}

fn tap(bus: &Bus, t: &'static Topic) -> Result<Box<dyn Tap>> {
    Ok(messages::with_kind_type!(t.kind,
        frame => Box::new(FrameTap {
            sub: bus.frame_subscriber(t.name)?,
            topic: t.name,
        }) as Box<dyn Tap>,
        T => Box::new(TypedTap::<T> {
            sub: bus.subscriber::<T>(t.name)?,
            topic: t.name,
        })
    ))
}

pub fn resolve_topics(names: &[String]) -> Result<Vec<&'static Topic>> {
    if names.is_empty() {
        return Ok(mcapfmt::default_topics());
    }
    let mut out: Vec<&'static Topic> = Vec::new();
    for n in names {
        let t = topics::find(n).with_context(|| {
            let known: Vec<&str> = topics::ALL.iter().map(|t| t.name).collect();
            format!(
                "--topics: unknown topic {n:?}; known topics: {}",
                known.join(", ")
            )
        })?;
        if !out.iter().any(|o| o.name == t.name) {
            out.push(t);
        }
    }
    Ok(out)
}

/// Checks the arguments before anything is opened: bad input must not cost a recording.
pub fn check(
    a: &RecordArgs,
) -> Result<(Vec<&'static Topic>, PathBuf, Option<geometry::HeadModel>)> {
    let topics = resolve_topics(&a.topics)?;
    let head = a
        .head_config
        .as_deref()
        .map(mcapfmt::head_from_config)
        .transpose()?;
    if a.out.exists() && !a.force {
        bail!(
            "{} exists: not overwriting a recording (use --force to replace it)",
            a.out.display()
        );
    }
    if let Some(d) = a.duration
        && !(d.is_finite() && d > 0.0)
    {
        bail!("--duration = {d}: must be a positive number of seconds");
    }
    if !(1..=65_536).contains(&a.buffer_mib) {
        bail!("--buffer-mib = {}: must be 1..=65536 MiB", a.buffer_mib);
    }
    let mut part = a.out.clone().into_os_string();
    part.push(".part");
    Ok((topics, PathBuf::from(part), head))
}

pub fn run(a: &RecordArgs) -> Result<()> {
    let (topics, part, head) = check(a)?;
    if a.force && part.exists() {
        std::fs::remove_file(&part)
            .with_context(|| format!("--force: cannot remove {}", part.display()))?;
    }
    let bus = Bus::open(&a.bus.options(), &format!("record-{}", std::process::id()))?;
    let taps: Vec<Box<dyn Tap>> = topics.iter().map(|t| tap(&bus, t)).collect::<Result<_>>()?;
    // The recording starts once every topic is subscribed: what came while the others
    // were still connecting (the left image of a pair whose right one the recorder
    // joined too late) would be a stream that starts earlier than the rest.
    for t in &taps {
        t.skip()?;
    }
    // Everything that can fail before the file exists: a failure after it would leave a
    // `.part` that blocks the next recording.
    let control = bus.control()?;
    let sink = Sink::create(&part, &topics, a.compression, head)?;
    // The file is written by a thread of its own: a disk that stalls must not keep the
    // loop from taking frames off the bus before the camera reuses their samples.
    let stall = a.inject_disk_stall_ms.map(Duration::from_millis);
    let (mut spool, writer) = Spool::start(sink, (a.buffer_mib as usize) << 20, stall)?;
    let mut writer_gone = false;
    let start = Instant::now();
    let limit = a.duration.map(Duration::from_secs_f64);
    let mut lp = EventLoop::new()
        .control(&control)
        .tick(Duration::from_millis(200));
    for t in &taps {
        lp = lp.input(t.listener(), None);
    }
    tracing::info!(file = %a.out.display(), topics = topics.len(), "recording");
    let exit = lp.run(|w| -> Result<Flow> {
        if let Wake::Input(i) = w {
            let _span = tracing::trace_span!("record", input = i).entered();
            if taps[i].drain(&mut spool)?.is_err() {
                writer_gone = true;
                return Ok(Flow::Stop);
            }
        }
        // A writer that failed while every message was being dropped for the budget
        // would not be noticed by a send: the tick looks.
        if spool.writer_failed() {
            writer_gone = true;
            return Ok(Flow::Stop);
        }
        Ok(if limit.is_some_and(|l| start.elapsed() >= l) {
            Flow::Stop
        } else {
            Flow::Continue
        })
    });
    // Whatever ended the loop, what was received so far is kept: drain and finish.
    for t in taps.iter().filter(|_| !writer_gone) {
        match t.drain(&mut spool) {
            Ok(Ok(())) => {}
            Ok(Err(WriterGone)) => break,
            Err(e) => tracing::warn!("last drain: {e:#}"),
        }
    }
    let dropped = spool.take_dropped();
    drop(spool);
    // Named before the wait for the disk: a stop that ends in SIGKILL still says it.
    for (t, n) in &dropped {
        tracing::warn!(topic = t, dropped = n, "dropped: the disk did not keep up");
    }
    let sink = match writer.join() {
        Ok(Ok(sink)) => sink,
        // What was written is in the .part: `grasp recover` keeps it.
        Ok(Err(e)) => {
            return Err(e.context(format!(
                "cannot write {} (what is in it so far: grasp recover {} OUT.mcap)",
                part.display(),
                part.display()
            )));
        }
        Err(_) => bail!("the writer thread of {} panicked", part.display()),
    };
    let (counts, gaps) = (sink.counts.clone(), sink.gaps.clone());
    sink.finish()
        .with_context(|| format!("cannot finish {}", part.display()))?;
    move_into_place(&part, &a.out, a.force)
        .with_context(|| format!("the finished recording stays in {}", part.display()))?;
    let total: u64 = counts.values().sum();
    tracing::info!(
        messages = total,
        ?gaps,
        "recorded {} ({exit:?})",
        a.out.display()
    );
    for (t, n) in &counts {
        tracing::info!(
            topic = t,
            messages = n,
            missed = gaps.get(t).copied().unwrap_or(0),
            "recorded"
        );
    }
    exit.map(|_| ())
}
