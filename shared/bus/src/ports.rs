//! Publishers and subscribers that always come with their wake-up event.

use crate::{BusError, Result};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::sample_mut_uninit::SampleMutUninit;
use messages::FrameHeader;
use std::fmt::Debug;
use std::mem::MaybeUninit;

/// Quality of service of fixed-size topics. Subscribers keep a few messages so a
/// consumer that wakes late sees every command; older ones are overwritten (safe
/// overflow) rather than blocking the publisher: a real-time producer must never wait
/// for a slow consumer.
const MSG_MAX_PUBLISHERS: usize = 4;
const MSG_MAX_SUBSCRIBERS: usize = 12;
const MSG_BUFFER: usize = 8;
/// Frames: up to 4 trackers plus tools (recorder, echo, hz) and spare ports. A consumer
/// holds one frame and, while skipping to the newest ([`FrameSubscriber::latest`]),
/// briefly a second: two borrowed samples. Preallocated shared memory per publisher is
/// subscribers x (buffer + borrowed) + loans = 34 frames (31 MB at 640x480 RGB).
const FRAME_MAX_PUBLISHERS: usize = 2;
const FRAME_MAX_SUBSCRIBERS: usize = 8;
const FRAME_BUFFER: usize = 2;
const FRAME_BORROWED: usize = 2;
const FRAME_LOANS: usize = 2;

pub(crate) fn service_name(topic: &str) -> Result<ServiceName> {
    ServiceName::new(topic).map_err(|e| BusError::Name {
        name: topic.to_string(),
        reason: format!("{e:?}"),
    })
}

pub(crate) fn svc_err(topic: &str, e: impl Debug) -> BusError {
    BusError::Service {
        service: topic.to_string(),
        reason: format!("{e:?}"),
    }
}

pub(crate) fn port_err(topic: &str, port: &'static str, e: impl Debug) -> BusError {
    BusError::Port {
        service: topic.to_string(),
        port,
        reason: format!("{e:?}"),
    }
}

fn io_err(topic: &str, op: &'static str, e: impl Debug) -> BusError {
    BusError::Io {
        service: topic.to_string(),
        op,
        reason: format!("{e:?}"),
    }
}

pub(crate) fn open_event(
    node: &Node<ipc::Service>,
    topic: &str,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>> {
    node.service_builder(&service_name(topic)?)
        .event()
        .open_or_create()
        .map_err(|e| svc_err(topic, e))
}

fn notifier(node: &Node<ipc::Service>, topic: &str) -> Result<Notifier<ipc::Service>> {
    open_event(node, topic)?
        .notifier_builder()
        .create()
        .map_err(|e| port_err(topic, "notifier", e))
}

fn listener(node: &Node<ipc::Service>, topic: &str) -> Result<Listener> {
    open_event(node, topic)?
        .listener_builder()
        .create()
        .map(|inner| Listener {
            inner,
            topic: topic.to_string(),
        })
        .map_err(|e| port_err(topic, "listener", e))
}

/// The wake-up side of a topic: what an [`crate::EventLoop`] or a [`crate::Waits`]
/// waits on. Opaque, so that no iceoryx2 type leaves this crate.
pub struct Listener {
    pub(crate) inner: iceoryx2::port::listener::Listener<ipc::Service>,
    topic: String,
}

impl Listener {
    /// Blocks until the topic is notified or `timeout` passes, then drains its pending
    /// wake-ups; true if it was notified. For a one-off wait outside a loop (a
    /// benchmark's acknowledgement); a service waits in an [`crate::EventLoop`].
    pub fn wait(&self, timeout: std::time::Duration) -> Result<bool> {
        // Under a microsecond, the socket's receive timeout would round to 0, which
        // means "block for good".
        if timeout.as_micros() == 0 {
            return Ok(self.try_drain());
        }
        let mut woken = false;
        match self.inner.timed_wait(|_| woken = true, timeout) {
            Ok(_) => Ok(woken),
            // A signal (a debugger attaching, SIGCONT) cut the wait short: not woken.
            Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => Ok(false),
            Err(e) => Err(io_err(&self.topic, "wait", e)),
        }
    }

    /// Blocks until the topic is notified, then drains its pending wake-ups.
    pub fn wait_forever(&self) -> Result<()> {
        self.inner
            .blocking_wait(|_| {})
            .map_err(|e| io_err(&self.topic, "wait", e))?;
        Ok(())
    }

    /// Drains pending wake-ups without blocking; true if there were any.
    fn try_drain(&self) -> bool {
        let mut woken = false;
        // A failed try_wait only means no events could be read; the samples themselves
        // are still received from the subscriber, so nothing is lost by ignoring it.
        let _ = self.inner.try_wait(|_| woken = true);
        woken
    }
}

/// Drains pending wake-ups so the WaitSet does not fire again for events already seen.
pub(crate) fn drain(listener: &Listener) {
    listener.try_drain();
}

/// The pub-sub service of a fixed-size topic, with the one QoS every opener shares.
fn message_service<T: ZeroCopySend + Debug + Copy + 'static>(
    node: &Node<ipc::Service>,
    topic: &str,
) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>> {
    node.service_builder(&service_name(topic)?)
        .publish_subscribe::<T>()
        .max_publishers(MSG_MAX_PUBLISHERS)
        .max_subscribers(MSG_MAX_SUBSCRIBERS)
        .subscriber_max_buffer_size(MSG_BUFFER)
        .history_size(0)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| svc_err(topic, e))
}

/// Publisher of a fixed-size message type `T`, notifying subscribers on every send.
pub struct Publisher<T: ZeroCopySend + Debug + Copy + 'static> {
    publisher: iceoryx2::port::publisher::Publisher<ipc::Service, T, ()>,
    notifier: Notifier<ipc::Service>,
    topic: String,
}

impl<T: ZeroCopySend + Debug + Copy + 'static> Publisher<T> {
    pub(crate) fn create(node: &Node<ipc::Service>, topic: &str) -> Result<Self> {
        let svc = message_service::<T>(node, topic)?;
        let publisher = svc
            .publisher_builder()
            .create()
            .map_err(|e| port_err(topic, "publisher", e))?;
        Ok(Publisher {
            publisher,
            notifier: notifier(node, topic)?,
            topic: topic.to_string(),
        })
    }

    pub fn topic(&self) -> &str {
        &self.topic
    }

    /// Sends a copy of `value` (messages are a few hundred bytes: the copy is cheaper
    /// than managing a loan) and wakes the subscribers. Returns how many received it.
    pub fn send(&self, value: T) -> Result<usize> {
        let n = self
            .publisher
            .send_copy(value)
            .map_err(|e| io_err(&self.topic, "send", e))?;
        self.notifier
            .notify()
            .map_err(|e| io_err(&self.topic, "notify", e))?;
        Ok(n)
    }

    /// Sends a copy of `value` but wakes nobody yet, for a producer that publishes
    /// several topics from one input (the reconstructor's two poses of a frame): a
    /// consumer woken by the first would otherwise find the second missing, sleep, and
    /// be woken again for it before it could act. Call [`DeferredWake::wake`] once
    /// everything is out; the consumer is still notified once per topic, but it acts on
    /// the first and finds nothing new on the rest.
    pub fn send_deferred(&self, value: T) -> Result<(usize, DeferredWake<'_>)> {
        let n = self
            .publisher
            .send_copy(value)
            .map_err(|e| io_err(&self.topic, "send", e))?;
        Ok((
            n,
            DeferredWake {
                notifier: &self.notifier,
                topic: &self.topic,
            },
        ))
    }
}

/// Subscriber without a wake-up listener, for an observer that reads a topic whenever
/// something else wakes it: its publishers then notify nobody on its behalf, so
/// watching a topic costs the watched process nothing. Messages wait in the queue
/// (`MSG_BUFFER` deep, oldest dropped first) until read.
pub struct QuietSubscriber<T: ZeroCopySend + Debug + Copy + 'static> {
    subscriber: iceoryx2::port::subscriber::Subscriber<ipc::Service, T, ()>,
    topic: String,
}

impl<T: ZeroCopySend + Debug + Copy + 'static> QuietSubscriber<T> {
    pub(crate) fn create(node: &Node<ipc::Service>, topic: &str) -> Result<Self> {
        let svc = message_service::<T>(node, topic)?;
        let subscriber = svc
            .subscriber_builder()
            .create()
            .map_err(|e| port_err(topic, "subscriber", e))?;
        Ok(QuietSubscriber {
            subscriber,
            topic: topic.to_string(),
        })
    }

    pub fn receive(&self) -> Result<Option<T>> {
        Ok(self
            .subscriber
            .receive()
            .map_err(|e| io_err(&self.topic, "receive", e))?
            .map(|s| *s.payload()))
    }
}

/// Subscriber of a fixed-size message type `T` with its wake-up listener: a
/// [`QuietSubscriber`] plus the listener its publishers notify.
pub struct Subscriber<T: ZeroCopySend + Debug + Copy + 'static> {
    inner: QuietSubscriber<T>,
    listener: Listener,
}

impl<T: ZeroCopySend + Debug + Copy + 'static> Subscriber<T> {
    pub(crate) fn create(node: &Node<ipc::Service>, topic: &str) -> Result<Self> {
        Ok(Subscriber {
            inner: QuietSubscriber::create(node, topic)?,
            listener: listener(node, topic)?,
        })
    }

    pub fn topic(&self) -> &str {
        &self.inner.topic
    }

    pub fn listener(&self) -> &Listener {
        &self.listener
    }

    /// The next message, if any, copied out of shared memory.
    pub fn receive(&self) -> Result<Option<T>> {
        self.inner.receive()
    }

    /// Every pending message, oldest first.
    pub fn drain_into(&self, out: &mut Vec<T>) -> Result<()> {
        while let Some(v) = self.receive()? {
            out.push(v);
        }
        Ok(())
    }

    /// The newest pending message, dropping older ones (state topics).
    pub fn latest(&self) -> Result<Option<T>> {
        let mut last = None;
        while let Some(v) = self.receive()? {
            last = Some(v);
        }
        Ok(last)
    }
}

/// Publisher of camera frames: `[u8]` payload, [`FrameHeader`] user header, memory
/// allocated once at the largest frame size (a static allocation never reallocates, so
/// a subscriber never sees its segment swapped under it).
pub struct FramePublisher {
    service: iceoryx2::service::port_factory::publish_subscribe::PortFactory<
        ipc::Service,
        [u8],
        FrameHeader,
    >,
    publisher: iceoryx2::port::publisher::Publisher<ipc::Service, [u8], FrameHeader>,
    notifier: Notifier<ipc::Service>,
    topic: String,
    max_len: usize,
}

impl FramePublisher {
    pub(crate) fn create(node: &Node<ipc::Service>, topic: &str, max_len: usize) -> Result<Self> {
        let svc = frame_service(node, topic)?;
        let publisher = svc
            .publisher_builder()
            .initial_max_slice_len(max_len.max(1))
            .allocation_strategy(AllocationStrategy::Static)
            .max_loaned_samples(FRAME_LOANS)
            .create()
            .map_err(|e| port_err(topic, "frame publisher", e))?;
        Ok(FramePublisher {
            service: svc,
            publisher,
            notifier: notifier(node, topic)?,
            topic: topic.to_string(),
            max_len,
        })
    }

    pub fn topic(&self) -> &str {
        &self.topic
    }

    pub fn max_len(&self) -> usize {
        self.max_len
    }

    /// Subscribers currently connected to the topic (from any process).
    pub fn subscriber_count(&self) -> usize {
        use iceoryx2::service::port_factory::PortFactory as _;
        self.service.dynamic_config().number_of_subscribers()
    }

    /// Loans `len` bytes of shared memory to fill in place; nothing is copied on send.
    pub fn loan(&self, len: usize) -> Result<FrameLoan<'_>> {
        if len > self.max_len {
            return Err(BusError::Frame {
                service: self.topic.clone(),
                reason: format!(
                    "payload of {len} B exceeds the publisher's {} B",
                    self.max_len
                ),
            });
        }
        let sample = self
            .publisher
            .loan_slice_uninit(len)
            .map_err(|e| io_err(&self.topic, "loan", e))?;
        Ok(FrameLoan {
            sample,
            owner: self,
        })
    }
}

/// A frame being written in shared memory.
pub struct FrameLoan<'a> {
    sample: SampleMutUninit<ipc::Service, [MaybeUninit<u8>], FrameHeader>,
    owner: &'a FramePublisher,
}

impl<'a> FrameLoan<'a> {
    pub fn header_mut(&mut self) -> &mut FrameHeader {
        self.sample.user_header_mut()
    }

    /// The payload as plain bytes, for writers that fill every byte (renderer, file
    /// reader, benchmarks).
    pub fn payload_mut(&mut self) -> &mut [u8] {
        let p = self.sample.payload_mut();
        // SAFETY: `u8` has no invalid bit patterns and no drop glue, and the data segment
        // is a shared-memory mapping that the OS zero-fills when it is created, so every
        // byte already holds a valid `u8`; exposing it as `&mut [u8]` lets writers render
        // straight into shared memory without a zero-fill pass (`loan_slice` would write
        // every byte once more per frame).
        unsafe { std::slice::from_raw_parts_mut(p.as_mut_ptr().cast::<u8>(), p.len()) }
    }

    /// Publishes the frame and wakes the subscribers.
    pub fn send(self) -> Result<usize> {
        let (n, wake) = self.send_deferred()?;
        wake.wake()?;
        Ok(n)
    }

    /// Publishes the frame but wakes nobody yet: a stereo pair is announced only once
    /// both images are out (otherwise the first image's readers preempt the sender on
    /// a shared core before the second is sent). Call [`DeferredWake::wake`] next.
    pub fn send_deferred(self) -> Result<(usize, DeferredWake<'a>)> {
        // SAFETY: see `payload_mut`: every byte of the segment is a valid u8.
        let sample = unsafe { self.sample.assume_init() };
        let n = sample
            .send()
            .map_err(|e| io_err(&self.owner.topic, "send", e))?;
        Ok((
            n,
            DeferredWake {
                notifier: &self.owner.notifier,
                topic: &self.owner.topic,
            },
        ))
    }
}

/// The wake-up of a message sent with [`Publisher::send_deferred`] or
/// [`FrameLoan::send_deferred`].
#[must_use = "subscribers sleep until woken"]
pub struct DeferredWake<'a> {
    notifier: &'a Notifier<ipc::Service>,
    topic: &'a str,
}

impl DeferredWake<'_> {
    pub fn wake(self) -> Result<()> {
        self.notifier
            .notify()
            .map_err(|e| io_err(self.topic, "notify", e))?;
        Ok(())
    }
}

fn frame_service(
    node: &Node<ipc::Service>,
    topic: &str,
) -> Result<
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<
        ipc::Service,
        [u8],
        FrameHeader,
    >,
> {
    node.service_builder(&service_name(topic)?)
        .publish_subscribe::<[u8]>()
        .user_header::<FrameHeader>()
        .max_publishers(FRAME_MAX_PUBLISHERS)
        .max_subscribers(FRAME_MAX_SUBSCRIBERS)
        .subscriber_max_buffer_size(FRAME_BUFFER)
        .subscriber_max_borrowed_samples(FRAME_BORROWED)
        .history_size(0)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| svc_err(topic, e))
}

/// A received frame, still in shared memory until dropped.
pub struct FrameSample(Sample<ipc::Service, [u8], FrameHeader>);

impl FrameSample {
    /// The frame's bytes, read in place.
    pub fn payload(&self) -> &[u8] {
        self.0.payload()
    }

    pub fn user_header(&self) -> &FrameHeader {
        self.0.user_header()
    }
}

/// Subscriber of camera frames with its wake-up listener.
pub struct FrameSubscriber {
    subscriber: iceoryx2::port::subscriber::Subscriber<ipc::Service, [u8], FrameHeader>,
    listener: Listener,
    topic: String,
}

impl FrameSubscriber {
    pub(crate) fn create(node: &Node<ipc::Service>, topic: &str) -> Result<Self> {
        let svc = frame_service(node, topic)?;
        let subscriber = svc
            .subscriber_builder()
            .create()
            .map_err(|e| port_err(topic, "frame subscriber", e))?;
        Ok(FrameSubscriber {
            subscriber,
            listener: listener(node, topic)?,
            topic: topic.to_string(),
        })
    }

    pub fn topic(&self) -> &str {
        &self.topic
    }

    pub fn listener(&self) -> &Listener {
        &self.listener
    }

    /// The next frame, if any. The sample borrows shared memory until dropped.
    pub fn receive(&self) -> Result<Option<FrameSample>> {
        self.subscriber
            .receive()
            .map(|s| s.map(FrameSample))
            .map_err(|e| io_err(&self.topic, "receive", e))
    }

    /// The newest pending frame; older ones are released unread (a tracker that fell
    /// behind skips frames instead of lagging further). Returns it with the number
    /// skipped.
    pub fn latest(&self) -> Result<Option<(FrameSample, u64)>> {
        let mut last = None;
        let mut skipped = 0u64;
        while let Some(s) = self.receive()? {
            if last.is_some() {
                skipped += 1;
            }
            last = Some(s);
        }
        Ok(last.map(|s| (s, skipped)))
    }
}
