//! Heartbeats: how a supervised service tells `grasp run` that its loop still turns.
//!
//! The supervisor sees a process that exits, but not one that hangs (a deadlock, a
//! stage stuck in a loop, a process stopped with SIGSTOP and never continued): the
//! servo's watchdog holds the arm, and nothing brings the stage back. So every service
//! started by the supervisor gets a slot (`--heartbeat-slot N`) and, while its
//! [`crate::EventLoop`] or [`crate::Waiter`] runs, notifies the `stereograsp/health`
//! event with that slot as event id about every [`HEARTBEAT_EVERY`] (an interval on
//! its WaitSet wakes an idle loop for it; a busy loop beats on its own wake-ups, at
//! most once per [`MIN_GAP`]). The supervisor's listener reads the slots that beat; one
//! that stays silent longer than `supervisor.liveness_timeout_ms` is killed and
//! restarted like a crash.
//!
//! The beat comes from the wait itself, not from a thread of its own: a thread would
//! go on beating while the loop it vouches for is stuck.

use crate::{BusError, Result, ports};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;
use std::cell::Cell;
use std::time::{Duration, Instant};

/// How often a waiting service beats. A wait lasts at most this long, so a service that
/// idles (a tracker with no camera) still beats; the price is four wake-ups a second.
pub const HEARTBEAT_EVERY: Duration = Duration::from_millis(250);

/// The shortest gap between two beats. Less than [`HEARTBEAT_EVERY`]: the interval
/// fires on a fixed grid while beats land a wake-up latency after it, so "a whole
/// period since the last beat" would skip every other tick whenever one wake-up came
/// a little earlier than the one before.
pub const MIN_GAP: Duration = Duration::from_millis(HEARTBEAT_EVERY.as_millis() as u64 * 3 / 4);

/// Slots on the health channel: event ids `0..MAX_SLOTS`. The supervisor gives each
/// process two and alternates between them from one start to the next, so a beat of
/// the instance before a restart, still unread, is not taken for the new one's.
pub const MAX_SLOTS: usize = 64;

fn open(
    node: &Node<ipc::Service>,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>> {
    let topic = messages::topics::HEALTH;
    node.service_builder(&ports::service_name(topic)?)
        .event()
        // Every process of a run notifies; one listener (the supervisor), a spare for
        // a tool that watches. Fixed here so every opener asks for the same limits.
        .max_notifiers(MAX_SLOTS)
        .max_listeners(2)
        .event_id_max_value(MAX_SLOTS - 1)
        .open_or_create()
        .map_err(|e| ports::svc_err(topic, e))
}

/// The sending side, owned by a service's [`crate::Control`].
pub struct Heartbeat {
    notifier: Notifier<ipc::Service>,
    slot: EventId,
    last: Cell<Option<Instant>>,
}

impl std::fmt::Debug for Heartbeat {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Heartbeat")
            .field("slot", &self.slot.as_value())
            .finish()
    }
}

impl Heartbeat {
    pub(crate) fn create(node: &Node<ipc::Service>, slot: usize) -> Result<Heartbeat> {
        let topic = messages::topics::HEALTH;
        if slot >= MAX_SLOTS {
            return Err(ports::port_err(
                topic,
                "notifier",
                format_args!("heartbeat slot {slot} is not below {MAX_SLOTS}"),
            ));
        }
        let notifier = open(node)?
            .notifier_builder()
            .create()
            .map_err(|e| ports::port_err(topic, "notifier", e))?;
        Ok(Heartbeat {
            notifier,
            slot: EventId::new(slot),
            last: Cell::new(None),
        })
    }

    /// Beats if the last beat is [`MIN_GAP`] old (or there was none). A failed
    /// notify is dropped: the supervisor is gone or restarting its listener, and the
    /// next beat tries again; missing beats is exactly what it watches for.
    pub(crate) fn beat_if_due(&self, now: Instant) {
        if self
            .last
            .get()
            .is_some_and(|t| now.saturating_duration_since(t) < MIN_GAP)
        {
            return;
        }
        let _ = self.notifier.notify_with_custom_event_id(self.slot);
        self.last.set(Some(now));
    }
}

/// The supervisor's side: which slots beat since the last read.
pub struct HealthListener {
    listener: Listener<ipc::Service>,
}

impl HealthListener {
    pub fn create(bus: &crate::Bus) -> Result<HealthListener> {
        let topic = messages::topics::HEALTH;
        let listener = open(bus.node())?
            .listener_builder()
            .create()
            .map_err(|e| ports::port_err(topic, "listener", e))?;
        Ok(HealthListener { listener })
    }

    /// Blocks up to `timeout` (zero: not at all) for beats, then calls `beat` once per
    /// slot that beat. Returns whether it read: false when a signal cut the wait short
    /// (EINTR) before anything was read, which is not an error, but vouches for no
    /// silence either.
    pub fn wait(&self, timeout: Duration, mut beat: impl FnMut(usize)) -> Result<bool> {
        let cb = |a: EventActivation| beat(a.id.as_value());
        // A zero timeout must not reach the socket: SO_RCVTIMEO = 0 means "no
        // timeout", so timed_wait(0) (or anything under the timeval's microsecond)
        // would block for good.
        let r = if timeout.as_micros() == 0 {
            self.listener.try_wait(cb)
        } else {
            self.listener.timed_wait(cb, timeout)
        };
        match r {
            Ok(_) => Ok(true),
            Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => Ok(false),
            Err(e) => Err(BusError::Io {
                service: messages::topics::HEALTH.into(),
                op: "wait",
                reason: format!("{e:?}"),
            }),
        }
    }
}
