//! `grasp record OUT.mcap`: writes chosen bus topics, frames included, to an MCAP file
//! (layout in `mcapfmt`). Writes to `OUT.mcap.part` and renames on a clean finish, so a
//! file named OUT.mcap is always complete; refuses to overwrite a recording unless
//! told to.

use crate::mcapfmt::{self, Recordable};
use anyhow::{Context, Result, bail};
use bus::{Bus, EventLoop, Flow, Wake};
use foxglove::Encode;
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::ipc;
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
        let now = bus::monotonic_ns();
        let raw = mcapfmt::bytes_of(m);
        let id = self.raw[topic];
        self.w
            .write_to_known_channel(&Self::header(id, m.seq(), now, m.time_ns()), raw)?;
        let tf = match (&self.head, topic) {
            (Some(h), topics::HEAD_STATE) => mcapfmt::camera_transforms(h, raw),
            _ => mcapfmt::transforms(topic, raw),
        };
        if let (Some(tf_id), Some(tf)) = (self.tf, tf) {
            self.buf.clear();
            tf.encode(&mut self.buf)?;
            self.w.write_to_known_channel(
                &Self::header(tf_id, m.seq(), now, m.time_ns()),
                &self.buf,
            )?;
        }
        if let (Some(ids), Some(head), topics::HEAD_STATE) = (self.calibration, &self.head, topic) {
            for (id, (cam, name)) in ids.into_iter().zip([
                (geometry::CameraId::Left, "camera_left"),
                (geometry::CameraId::Right, "camera_right"),
            ]) {
                let c = mcapfmt::calibration(head, cam, name, m.time_ns());
                self.buf.clear();
                c.encode(&mut self.buf)?;
                self.w.write_to_known_channel(
                    &Self::header(id, m.seq(), now, m.time_ns()),
                    &self.buf,
                )?;
            }
        }
        self.count(topic, m.seq());
        Ok(())
    }

    pub fn write_frame(
        &mut self,
        topic: &'static str,
        h: &messages::FrameHeader,
        pixels: &[u8],
    ) -> Result<()> {
        let now = bus::monotonic_ns();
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
}

/// One subscribed topic.
trait Tap {
    fn listener(&self) -> &Listener<ipc::Service>;
    fn drain(&self, sink: &mut Sink) -> Result<()>;
    /// Drops what is pending.
    fn skip(&self) -> Result<()>;
}

struct TypedTap<T: Recordable + iceoryx2::prelude::ZeroCopySend> {
    sub: bus::Subscriber<T>,
    topic: &'static str,
}

impl<T: Recordable + iceoryx2::prelude::ZeroCopySend> Tap for TypedTap<T> {
    fn listener(&self) -> &Listener<ipc::Service> {
        self.sub.listener()
    }
    fn drain(&self, sink: &mut Sink) -> Result<()> {
        while let Some(m) = self.sub.receive()? {
            sink.write_message(self.topic, &m)?;
        }
        Ok(())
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
    fn listener(&self) -> &Listener<ipc::Service> {
        self.sub.listener()
    }
    fn drain(&self, sink: &mut Sink) -> Result<()> {
        while let Some(s) = self.sub.receive()? {
            sink.write_frame(self.topic, s.user_header(), s.payload())?;
        }
        Ok(())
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
    let mut sink = Sink::create(&part, &topics, &a.compression, head)?;
    let control = bus.control()?;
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
            taps[i].drain(&mut sink)?;
        }
        sink.flush_if_due()?;
        Ok(if limit.is_some_and(|l| start.elapsed() >= l) {
            Flow::Stop
        } else {
            Flow::Continue
        })
    });
    // Whatever ended the loop, what was received so far is kept: drain and finish.
    for t in &taps {
        if let Err(e) = t.drain(&mut sink) {
            tracing::warn!("last drain: {e:#}");
        }
    }
    let (counts, gaps) = (sink.counts.clone(), sink.gaps.clone());
    sink.finish()
        .with_context(|| format!("cannot finish {}", part.display()))?;
    std::fs::rename(&part, &a.out)
        .with_context(|| format!("cannot rename {} to {}", part.display(), a.out.display()))?;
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
