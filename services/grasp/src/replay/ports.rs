//! The replay's ports: a publisher per recorded topic (re-stamping what a camera
//! stamps), and the taps on the topics whose messages answer a pair.

use anyhow::{Context, Result, bail};
use bus::Bus;
use messages::topics::{self, Kind, Topic};
use messages::{EllipseTrack, GroundTruth, HeadState, Pose3d};
use recording::layout as mcapfmt;
use std::path::Path;
use std::time::{Duration, Instant};

/// Publishes recorded bytes of one typed topic.
pub(super) trait RawPub {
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
    messages::CalibPoint,
    messages::BridgeStatus,
    messages::GraspSpec,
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

pub(super) fn typed_pub(bus: &Bus, t: &'static Topic) -> Result<Box<dyn RawPub>> {
    Ok(messages::with_kind_type!(t.kind,
        frame => bail!("frames have their own publisher"),
        T => Box::new(TypedPub::<T> {
            p: bus.publisher::<T>(t.name)?,
            topic: t.name,
        })
    ))
}

/// One `--wait-for` topic: a subscriber whose messages name the frame they answer.
pub(super) trait AnswerTap {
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
pub(super) struct Answers {
    pub(super) taps: Vec<Box<dyn AnswerTap>>,
    pub(super) seen: Seen,
}

pub(super) struct Seen {
    newest: Vec<Option<u64>>,
    pub(super) sink: Option<recording::writer::Sink>,
}

impl Answers {
    pub(super) fn open(bus: &Bus, names: &[String], record: Option<&Path>) -> Result<Answers> {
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
            Some(p) => Some(recording::writer::Sink::create(
                p,
                &all,
                recording::layout::Compression::None,
                None,
            )?),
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
pub(super) fn wait(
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
