//! The one way a service waits: a WaitSet over its inputs' listeners, the supervisor's
//! control channel, optional per-input deadlines and an optional periodic tick. It
//! blocks in the kernel between events, so an idle service costs no CPU.

use crate::{BusError, ports::drain};
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use std::time::Duration;

/// Why the callback is being called.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    /// Input `i` (in the order added) was notified; its pending wake-ups are drained,
    /// its samples are waiting in the subscriber.
    Input(usize),
    /// Input `i` was silent for longer than its deadline.
    Missed(usize),
    /// The periodic tick fired.
    Tick,
}

/// What the callback wants next.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    Continue,
    Stop,
}

/// Why the loop ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Exit {
    /// SIGINT or SIGTERM.
    Signal,
    /// The supervisor asked for a cooperative stop.
    StopRequested,
    /// The callback returned [`Flow::Stop`].
    Finished,
}

#[derive(Default)]
pub struct EventLoop<'a> {
    control: Option<&'a Listener<ipc::Service>>,
    inputs: Vec<(&'a Listener<ipc::Service>, Option<Duration>)>,
    tick: Option<Duration>,
}

impl<'a> EventLoop<'a> {
    pub fn new() -> Self {
        Self::default()
    }

    /// Ends the loop with [`Exit::StopRequested`] when the supervisor broadcasts stop.
    pub fn control(mut self, listener: &'a Listener<ipc::Service>) -> Self {
        self.control = Some(listener);
        self
    }

    /// Adds an input; its index in [`Wake`] is the number of inputs added before it.
    pub fn input(
        mut self,
        listener: &'a Listener<ipc::Service>,
        deadline: Option<Duration>,
    ) -> Self {
        self.inputs.push((listener, deadline));
        self
    }

    pub fn tick(mut self, every: Duration) -> Self {
        self.tick = Some(every);
        self
    }

    /// Runs until a signal, a stop request, the callback's `Stop`, or its first error.
    pub fn run<E: From<BusError>>(
        self,
        mut f: impl FnMut(Wake) -> Result<Flow, E>,
    ) -> Result<Exit, E> {
        let ws_err = |e: &dyn std::fmt::Debug| BusError::WaitSet(format!("{e:?}"));
        let waitset = WaitSetBuilder::new()
            .create::<ipc::Service>()
            .map_err(|e| ws_err(&e))?;
        let control_guard = match self.control {
            Some(l) => Some(waitset.attach_notification(l).map_err(|e| ws_err(&e))?),
            None => None,
        };
        let mut guards = Vec::with_capacity(self.inputs.len());
        for (l, deadline) in &self.inputs {
            let g = match deadline {
                Some(d) => waitset.attach_deadline(*l, *d),
                None => waitset.attach_notification(*l),
            }
            .map_err(|e| ws_err(&e))?;
            guards.push(g);
        }
        let tick_guard = match self.tick {
            Some(d) => Some(waitset.attach_interval(d).map_err(|e| ws_err(&e))?),
            None => None,
        };

        let mut failure: Option<E> = None;
        let mut stop_requested = false;
        let mut finished = false;
        let result = waitset.wait_and_process(|id| {
            if let (Some(g), Some(l)) = (&control_guard, self.control)
                && id.has_event_from(g)
            {
                let mut stop = false;
                let _ = l.try_wait(|a| {
                    if a.id == EventId::new(messages::CONTROL_EVENT_STOP) {
                        stop = true;
                    }
                });
                if stop {
                    stop_requested = true;
                    return CallbackProgression::Stop;
                }
                return CallbackProgression::Continue;
            }
            let wake = if let Some(g) = &tick_guard
                && id.has_event_from(g)
            {
                Some(Wake::Tick)
            } else {
                guards.iter().enumerate().find_map(|(i, g)| {
                    if id.has_event_from(g) {
                        drain(self.inputs[i].0);
                        Some(Wake::Input(i))
                    } else if id.has_missed_deadline(g) {
                        Some(Wake::Missed(i))
                    } else {
                        None
                    }
                })
            };
            let Some(wake) = wake else {
                return CallbackProgression::Continue;
            };
            match f(wake) {
                Ok(Flow::Continue) => CallbackProgression::Continue,
                Ok(Flow::Stop) => {
                    finished = true;
                    CallbackProgression::Stop
                }
                Err(e) => {
                    failure = Some(e);
                    CallbackProgression::Stop
                }
            }
        });
        if let Some(e) = failure {
            return Err(e);
        }
        match result.map_err(|e| ws_err(&e))? {
            WaitSetRunResult::TerminationRequest | WaitSetRunResult::Interrupt => Ok(Exit::Signal),
            _ if stop_requested => Ok(Exit::StopRequested),
            _ if finished => Ok(Exit::Finished),
            // AllEventsHandled does not end wait_and_process; StopRequest without a flag
            // cannot happen, but treat it as finished rather than looping forever.
            _ => Ok(Exit::Finished),
        }
    }
}
