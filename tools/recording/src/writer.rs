//! The MCAP file being written: channels per topic (layout in [`crate::layout`]),
//! sequence gaps counted, everything handed to the kernel every [`FLUSH_EVERY`].

use crate::layout::{self, Recordable};
use crate::spool::Entry;
use anyhow::{Context, Result};
use foxglove::Encode;
use messages::topics::{self, Kind, Topic};
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;
use std::time::{Duration, Instant};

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
        compression: layout::Compression,
        head: Option<geometry::HeadModel>,
    ) -> Result<Sink> {
        let compression = compression.mcap();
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
            let (name, _) = layout::raw_type(t.kind);
            let schema = w.add_schema(
                name,
                layout::RAW_ENCODING,
                layout::raw_schema_text(t.kind).as_bytes(),
            )?;
            let meta = BTreeMap::from([("about".to_string(), t.about.to_string())]);
            raw.insert(
                t.name,
                w.add_channel(schema, t.name, layout::RAW_ENCODING, &meta)?,
            );
            if t.kind == Kind::Frame {
                let s = foxglove::messages::RawImage::get_schema().context("RawImage schema")?;
                let sid = w.add_schema(&s.name, &s.encoding, &s.data)?;
                let meta =
                    BTreeMap::from([(layout::META_FRAME_OF.to_string(), t.name.to_string())]);
                images.insert(
                    t.name,
                    w.add_channel(sid, &layout::image_topic(t.name), "protobuf", &meta)?,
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
                tf = Some(w.add_channel(sid, layout::TF_TOPIC, "protobuf", &BTreeMap::new())?);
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

    /// A message read off the bus at `log_ns` (CLOCK_MONOTONIC).
    pub fn write_message<T: Recordable>(
        &mut self,
        topic: &'static str,
        m: &T,
        log_ns: u64,
    ) -> Result<()> {
        self.write_raw(topic, m.seq(), log_ns, m.time_ns(), layout::bytes_of(m))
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
            (Some(h), topics::HEAD_STATE) => layout::camera_transforms(h, raw),
            _ => layout::transforms(topic, raw),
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
                let c = layout::calibration(head, cam, name, time_ns);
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
            layout::bytes_of(h),
        )?;
        let img = layout::image(h, pixels);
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

    pub(crate) fn write_entry(&mut self, e: &Entry) -> Result<()> {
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
