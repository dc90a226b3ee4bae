//! `grasp record OUT.mcap`: writes chosen bus topics, frames included, to an MCAP file
//! (layout in `mcapfmt`). Writes to `OUT.mcap.part` and renames on a clean finish, so a
//! file named OUT.mcap is always complete; refuses to overwrite a recording unless
//! told to.

use crate::mcapfmt::{self, Recordable};
use anyhow::{Context, Result, bail};
use bus::{Bus, EventLoop, Flow, Wake};
use foxglove::Encode;
use messages::topics::{self, Kind, Topic};
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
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
    /// Chunk compression: lz4 or none.
    #[arg(long, default_value = "lz4")]
    pub compression: String,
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

/// The open MCAP file and its channel ids.
pub struct Sink {
    w: mcap::Writer<BufWriter<File>>,
    raw: HashMap<&'static str, u16>,
    images: HashMap<&'static str, u16>,
    tf: Option<u16>,
    head: Option<geometry::HeadModel>,
    /// `/camera/{left,right}/calibration`, with a head model and the head state.
    calibration: Option<[u16; 2]>,
    buf: Vec<u8>,
    pub counts: BTreeMap<&'static str, u64>,
    pub gaps: BTreeMap<&'static str, u64>,
    last_seq: HashMap<&'static str, u64>,
    /// When the file last got everything written so far (see [`Sink::flush_if_due`]),
    /// and whether anything was written since.
    flushed_at: Instant,
    unflushed: bool,
}

/// How much of a recording a killed recorder may lose at most (see
/// [`Sink::flush_if_due`]).
pub const FLUSH_EVERY: Duration = Duration::from_secs(1);

impl Sink {
    pub fn create(
        path: &Path,
        topics: &[&'static Topic],
        compression: &str,
        head: Option<geometry::HeadModel>,
    ) -> Result<Sink> {
        let compression = match compression {
            "lz4" => Some(mcap::Compression::Lz4),
            "none" => None,
            other => bail!("--compression {other:?}: expected lz4 or none"),
        };
        // create_new: two recorders aimed at one file must not truncate each other.
        let file = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(path)
            .with_context(|| {
                format!(
                    "cannot create {} (left by an unfinished recording: `grasp recover` saves what it holds, `--force` discards it; or another recorder is writing it?)",
                    path.display()
                )
            })?;
        let mut w = mcap::WriteOptions::new()
            .compression(compression)
            .profile("")
            .library("stereograsp")
            .create(BufWriter::with_capacity(4 << 20, file))
            .with_context(|| format!("cannot start MCAP in {}", path.display()))?;
        let mut raw = HashMap::new();
        let mut images = HashMap::new();
        let mut tf = None;
        for t in topics {
            let (name, _) = mcapfmt::raw_type(t.kind);
            let schema = w.add_schema(
                name,
                mcapfmt::RAW_ENCODING,
                mcapfmt::raw_schema_text(t.kind).as_bytes(),
            )?;
            let meta = BTreeMap::from([("about".to_string(), t.about.to_string())]);
            raw.insert(
                t.name,
                w.add_channel(schema, t.name, mcapfmt::RAW_ENCODING, &meta)?,
            );
            if t.kind == Kind::Frame {
                let s = foxglove::messages::RawImage::get_schema().context("RawImage schema")?;
                let sid = w.add_schema(&s.name, &s.encoding, &s.data)?;
                let meta =
                    BTreeMap::from([(mcapfmt::META_FRAME_OF.to_string(), t.name.to_string())]);
                images.insert(
                    t.name,
                    w.add_channel(sid, &mcapfmt::image_topic(t.name), "protobuf", &meta)?,
                );
            }
            let shows_tf = matches!(
                t.name,
                topics::POSE_OBJECT | topics::POSE_HAND | topics::ARM_STATE | topics::GROUND_TRUTH
            ) || (t.name == topics::HEAD_STATE && head.is_some());
            if shows_tf && tf.is_none() {
                let s = foxglove::messages::FrameTransforms::get_schema()
                    .context("FrameTransforms schema")?;
                let sid = w.add_schema(&s.name, &s.encoding, &s.data)?;
                tf = Some(w.add_channel(sid, mcapfmt::TF_TOPIC, "protobuf", &BTreeMap::new())?);
            }
        }
        let mut calibration = None;
        if head.is_some() && topics.iter().any(|t| t.name == topics::HEAD_STATE) {
            let s = foxglove::messages::CameraCalibration::get_schema()
                .context("CameraCalibration schema")?;
            let sid = w.add_schema(&s.name, &s.encoding, &s.data)?;
            let none = BTreeMap::new();
            calibration = Some([
                w.add_channel(sid, "/camera/left/calibration", "protobuf", &none)?,
                w.add_channel(sid, "/camera/right/calibration", "protobuf", &none)?,
            ]);
        }
        Ok(Sink {
            calibration,
            w,
            raw,
            images,
            tf,
            head,
            buf: Vec::with_capacity(1 << 20),
            counts: BTreeMap::new(),
            gaps: BTreeMap::new(),
            last_seq: HashMap::new(),
            flushed_at: Instant::now(),
            unflushed: false,
        })
    }

    fn header(channel_id: u16, seq: u64, log_ns: u64, pub_ns: u64) -> mcap::records::MessageHeader {
        mcap::records::MessageHeader {
            channel_id,
            sequence: seq as u32,
            log_time: log_ns,
            publish_time: pub_ns,
        }
    }

    fn count(&mut self, topic: &'static str, seq: u64) {
        self.unflushed = true;
        *self.counts.entry(topic).or_default() += 1;
        if let Some(l) = self.last_seq.insert(topic, seq)
            && seq > l + 1
        {
            *self.gaps.entry(topic).or_default() += seq - l - 1;
        }
    }

    pub fn write_message<T: Recordable>(&mut self, topic: &'static str, m: &T) -> Result<()> {
        self.write_raw(
            topic,
            m.seq(),
            bus::monotonic_ns(),
            m.time_ns(),
            mcapfmt::bytes_of(m),
        )
    }

    /// A message as its bytes, read off the bus at `now` (the log time).
    fn write_raw(
        &mut self,
        topic: &'static str,
        seq: u64,
        now: u64,
        time_ns: u64,
        raw: &[u8],
    ) -> Result<()> {
        let id = self.raw[topic];
        self.w
            .write_to_known_channel(&Self::header(id, seq, now, time_ns), raw)?;
        let tf = match (&self.head, topic) {
            (Some(h), topics::HEAD_STATE) => mcapfmt::camera_transforms(h, raw),
            _ => mcapfmt::transforms(topic, raw),
        };
        if let (Some(tf_id), Some(tf)) = (self.tf, tf) {
            self.buf.clear();
            tf.encode(&mut self.buf)?;
            self.w
                .write_to_known_channel(&Self::header(tf_id, seq, now, time_ns), &self.buf)?;
        }
        if let (Some(ids), Some(head), topics::HEAD_STATE) = (self.calibration, &self.head, topic) {
            for (id, (cam, name)) in ids.into_iter().zip([
                (geometry::CameraId::Left, "camera_left"),
                (geometry::CameraId::Right, "camera_right"),
            ]) {
                let c = mcapfmt::calibration(head, cam, name, time_ns);
                self.buf.clear();
                c.encode(&mut self.buf)?;
                self.w
                    .write_to_known_channel(&Self::header(id, seq, now, time_ns), &self.buf)?;
            }
        }
        self.count(topic, seq);
        Ok(())
    }

    /// An image read off the bus at `now` (the log time).
    fn write_frame(
        &mut self,
        topic: &'static str,
        h: &messages::FrameHeader,
        pixels: &[u8],
        now: u64,
    ) -> Result<()> {
        let id = self.raw[topic];
        self.w.write_to_known_channel(
            &Self::header(id, h.seq, now, h.capture_ns),
            mcapfmt::bytes_of(h),
        )?;
        let img = mcapfmt::image(h, pixels);
        self.buf.clear();
        self.buf.reserve(img.data.len() + 256);
        img.encode(&mut self.buf)?;
        let iid = self.images[topic];
        self.w
            .write_to_known_channel(&Self::header(iid, h.seq, now, h.capture_ns), &self.buf)?;
        self.count(topic, h.seq);
        Ok(())
    }

    /// Every [`FLUSH_EVERY`], ends the open chunk and hands what was written to the
    /// kernel, so a recorder killed later (SIGKILL, a hung-process kill) loses at most
    /// the last second: the file is then cut short, and `grasp recover` keeps the rest.
    /// Without it, a chunk of small messages only (poses, states: tens of kB/s) would
    /// stay in this process's memory for half a minute before its 1 MiB filled.
    pub fn flush_if_due(&mut self) -> Result<()> {
        if self.unflushed && self.flushed_at.elapsed() >= FLUSH_EVERY {
            self.w.flush()?;
            self.flushed_at = Instant::now();
            self.unflushed = false;
        }
        Ok(())
    }

    pub fn finish(mut self) -> Result<()> {
        self.w.finish()?;
        Ok(())
    }

    fn write_entry(&mut self, e: &Entry) -> Result<()> {
        match e {
            Entry::Message {
                topic,
                seq,
                log_ns,
                time_ns,
                raw,
            } => self.write_raw(topic, *seq, *log_ns, *time_ns, raw),
            Entry::Frame {
                topic,
                header,
                log_ns,
                pixels,
            } => self.write_frame(topic, header, pixels, *log_ns),
        }
    }
}

/// A message taken off the bus (at `log_ns`), on its way to the writer thread.
enum Entry {
    Message {
        topic: &'static str,
        seq: u64,
        log_ns: u64,
        time_ns: u64,
        raw: Vec<u8>,
    },
    Frame {
        topic: &'static str,
        header: messages::FrameHeader,
        log_ns: u64,
        pixels: Vec<u8>,
    },
}

impl Entry {
    const OVERHEAD: usize = 64;
    /// What it holds in memory, for the spool's budget.
    fn bytes(&self) -> usize {
        Self::OVERHEAD
            + match self {
                Entry::Message { raw, .. } => raw.len(),
                Entry::Frame { pixels, .. } => pixels.len(),
            }
    }
}

/// The loop's side of the writer thread: messages go in as they are read off the bus,
/// within a memory budget; past it they are dropped and counted, never waited for (a
/// wait would leave them to be overwritten in shared memory, uncounted).
struct Spool {
    tx: crossbeam_channel::Sender<Entry>,
    in_flight: std::sync::Arc<std::sync::atomic::AtomicUsize>,
    /// Set by the writer thread when it fails: its error is in its join.
    failed: std::sync::Arc<std::sync::atomic::AtomicBool>,
    budget: usize,
    dropped: BTreeMap<&'static str, u64>,
}

/// The writer thread is gone (it failed: its error is in its join).
struct WriterGone;

impl Spool {
    /// Whether a message of `bytes` fits the budget, asked before it is copied; a
    /// refusal is counted. One message is always taken while nothing is in flight, so a
    /// budget smaller than a frame slows the recording down instead of emptying it.
    fn admit(&mut self, topic: &'static str, bytes: usize) -> Result<bool, WriterGone> {
        use std::sync::atomic::Ordering::Relaxed;
        if self.failed.load(Relaxed) {
            return Err(WriterGone);
        }
        let held = self.in_flight.load(Relaxed);
        if held == 0 || held + Entry::OVERHEAD + bytes <= self.budget {
            return Ok(true);
        }
        let d = self.dropped.entry(topic).or_default();
        *d += 1;
        if d.is_power_of_two() {
            tracing::warn!(
                topic,
                dropped = *d,
                budget_mib = self.budget >> 20,
                "the disk is not keeping up: dropping messages (--buffer-mib)"
            );
        }
        Ok(false)
    }

    fn send(&mut self, e: Entry) -> Result<(), WriterGone> {
        self.in_flight
            .fetch_add(e.bytes(), std::sync::atomic::Ordering::Relaxed);
        self.tx.send(e).map_err(|_| WriterGone)
    }
}

/// The writer thread: everything the spool hands over goes into the file, which gets
/// what was written at least every [`FLUSH_EVERY`]; ends with the sink, unfinished,
/// once the spool is dropped and drained.
fn write_all(
    mut sink: Sink,
    rx: crossbeam_channel::Receiver<Entry>,
    in_flight: std::sync::Arc<std::sync::atomic::AtomicUsize>,
    mut stall: Option<Duration>,
) -> Result<Sink> {
    let start = Instant::now();
    loop {
        if let Some(d) = stall.filter(|_| start.elapsed() >= Duration::from_secs(1)) {
            tracing::warn!(ms = d.as_millis() as u64, "injected disk stall");
            std::thread::sleep(d);
            stall = None;
        }
        match rx.recv_timeout(Duration::from_millis(200)) {
            Ok(e) => {
                sink.write_entry(&e)?;
                in_flight.fetch_sub(e.bytes(), std::sync::atomic::Ordering::Relaxed);
            }
            Err(crossbeam_channel::RecvTimeoutError::Timeout) => {}
            Err(crossbeam_channel::RecvTimeoutError::Disconnected) => return Ok(sink),
        }
        sink.flush_if_due()?;
    }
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
    let sink = Sink::create(&part, &topics, &a.compression, head)?;
    // The file is written by a thread of its own: a disk that stalls must not keep the
    // loop from taking frames off the bus before the camera reuses their samples.
    let (tx, rx) = crossbeam_channel::unbounded();
    let in_flight = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let failed = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let stall = a.inject_disk_stall_ms.map(Duration::from_millis);
    let writer = {
        let (in_flight, failed) = (in_flight.clone(), failed.clone());
        std::thread::Builder::new()
            .name("mcap-writer".into())
            .spawn(move || {
                let r = write_all(sink, rx, in_flight, stall);
                if r.is_err() {
                    failed.store(true, std::sync::atomic::Ordering::Relaxed);
                }
                r
            })?
    };
    let mut spool = Spool {
        tx,
        in_flight,
        failed,
        budget: (a.buffer_mib as usize) << 20,
        dropped: BTreeMap::new(),
    };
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
        if spool.failed.load(std::sync::atomic::Ordering::Relaxed) {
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
    let dropped = std::mem::take(&mut spool.dropped);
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

/// Gives the finished `part` its final name `out`. Unless `replace` (`--force`), never
/// over a file that appeared at `out` meanwhile (another recorder, a recover, a copy):
/// an atomic rename that refuses an existing target (`RENAME_NOREPLACE`); where the
/// file system has none, a hard link, which fails on an existing target too; where it
/// has neither (FAT, some FUSE), a rename after a last check.
pub fn move_into_place(part: &Path, out: &Path, replace: bool) -> Result<()> {
    let named = || format!("cannot name {} {}", part.display(), out.display());
    if replace {
        return std::fs::rename(part, out).with_context(named);
    }
    let exists = || anyhow::anyhow!("{} appeared meanwhile; not replacing it", out.display());
    match rename_noreplace(part, out) {
        Ok(()) => return Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => return Err(exists()),
        Err(e) if matches!(e.raw_os_error(), Some(libc::EINVAL | libc::ENOSYS)) => {}
        Err(e) => return Err(e).with_context(named),
    }
    match std::fs::hard_link(part, out) {
        Ok(()) => std::fs::remove_file(part).with_context(|| {
            format!(
                "{} is in place; cannot remove {}",
                out.display(),
                part.display()
            )
        }),
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => Err(exists()),
        Err(e)
            if matches!(
                e.kind(),
                std::io::ErrorKind::PermissionDenied | std::io::ErrorKind::Unsupported
            ) =>
        {
            if out.exists() {
                return Err(exists());
            }
            std::fs::rename(part, out).with_context(named)
        }
        Err(e) => Err(e).with_context(named),
    }
}

fn rename_noreplace(from: &Path, to: &Path) -> std::io::Result<()> {
    use std::os::unix::ffi::OsStrExt;
    let c = |p: &Path| {
        std::ffi::CString::new(p.as_os_str().as_bytes())
            .map_err(|_| std::io::Error::from(std::io::ErrorKind::InvalidInput))
    };
    let (f, t) = (c(from)?, c(to)?);
    // SAFETY: two valid NUL-terminated paths; renameat2 reads them and nothing else.
    let r = unsafe {
        libc::renameat2(
            libc::AT_FDCWD,
            f.as_ptr(),
            libc::AT_FDCWD,
            t.as_ptr(),
            libc::RENAME_NOREPLACE,
        )
    };
    if r == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_final_name_never_replaces_a_file_unless_told_to() {
        let dir = std::env::temp_dir().join(format!("sg-move-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let (part, out) = (dir.join("r.mcap.part"), dir.join("r.mcap"));
        std::fs::write(&part, b"new").unwrap();
        move_into_place(&part, &out, false).unwrap();
        assert_eq!(std::fs::read(&out).unwrap(), b"new");
        assert!(!part.exists());
        // A file that appeared at OUT meanwhile is kept, and so is the finished part.
        std::fs::write(&part, b"newer").unwrap();
        let e = format!("{:#}", move_into_place(&part, &out, false).unwrap_err());
        assert!(e.contains("appeared meanwhile"), "{e}");
        assert_eq!(std::fs::read(&out).unwrap(), b"new");
        assert_eq!(std::fs::read(&part).unwrap(), b"newer");
        // --force: replaced.
        move_into_place(&part, &out, true).unwrap();
        assert_eq!(std::fs::read(&out).unwrap(), b"newer");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
