//! The one way a service waits: a WaitSet over its inputs' listeners, the supervisor's
//! control channel, optional per-input deadlines and an optional periodic tick. It
//! blocks in the kernel between events, so an idle service costs no CPU.
//!
//! A send or receive that fails at run time ([`BusError::is_transient`]) is logged and
//! the loop goes on: one lost message costs a frame, while ending the service costs its
//! state (a tracker's window, the servo's phase) and a restart. Only
//! [`DEFAULT_IO_ERROR_BUDGET`] such failures with no failure-free
//! [`IO_ERROR_WINDOW`] between them end the loop (successes in between do not reset
//! the count: a service whose every publish fails still has wake-ups that succeed), so
//! a bus that is truly gone still surfaces as an exit the supervisor acts on.

use crate::{BusError, Control, health::HEARTBEAT_EVERY, ports::Listener, ports::drain};
use iceoryx2::prelude::*;
use iceoryx2::waitset::{WaitSet, WaitSetGuard, WaitSetRunResult};
use std::time::Duration;

/// Why the callback is being called (ordered as [`EventLoop::run_passes`] reports them:
/// inputs by index, then missed deadlines, then the tick).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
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

/// Transient bus failures, each within [`IO_ERROR_WINDOW`] of the one before, after
/// which the loop gives up and returns the last of them.
pub const DEFAULT_IO_ERROR_BUDGET: u32 = 20;
/// A failure-free time this long starts the count of [`DEFAULT_IO_ERROR_BUDGET`] again.
pub const IO_ERROR_WINDOW: Duration = Duration::from_secs(1);

pub struct EventLoop<'a> {
    control: Option<&'a Control>,
    inputs: Vec<(&'a Listener, Option<Duration>)>,
    tick: Option<Duration>,
    io_error_budget: u32,
    io_error_window: Duration,
}

impl Default for EventLoop<'_> {
    fn default() -> Self {
        Self {
            control: None,
            inputs: Vec::new(),
            tick: None,
            io_error_budget: DEFAULT_IO_ERROR_BUDGET,
            io_error_window: IO_ERROR_WINDOW,
        }
    }
}

impl<'a> EventLoop<'a> {
    pub fn new() -> Self {
        Self::default()
    }

    /// Ends the loop at the `n`-th transient bus failure that follows the one before
    /// within `window` (1 = at the first; 0 counts as 1).
    pub fn io_error_budget(mut self, n: u32, window: Duration) -> Self {
        self.io_error_budget = n.max(1);
        self.io_error_window = window;
        self
    }

    /// Ends the loop with [`Exit::StopRequested`] when the supervisor broadcasts stop,
    /// and beats on the control's heartbeat (if it has one) while the loop turns.
    pub fn control(mut self, control: &'a Control) -> Self {
        self.control = Some(control);
        self
    }

    /// Adds an input; its index in [`Wake`] is the number of inputs added before it.
    pub fn input(mut self, listener: &'a Listener, deadline: Option<Duration>) -> Self {
        self.inputs.push((listener, deadline));
        self
    }

    pub fn tick(mut self, every: Duration) -> Self {
        self.tick = Some(every);
        self
    }

    /// Runs until a signal, a stop request, the callback's `Stop`, an error that is not
    /// a transient bus failure, or the budget of those in a row is spent. The callback
    /// is called once per wake-up reason; see [`EventLoop::run_passes`] for once per
    /// wake-up.
    pub fn run<E>(self, mut f: impl FnMut(Wake) -> Result<Flow, E>) -> Result<Exit, E>
    where
        E: From<BusError>
            + AsRef<dyn std::error::Error + Send + Sync + 'static>
            + std::fmt::Display,
    {
        self.run_passes(|wakes| {
            // Every reason is served even after one failed (its wake-up is already
            // drained: skipping it would leave its messages waiting for the next one);
            // the pass then reports its first error.
            let mut first_err = None;
            for &w in wakes {
                match f(w) {
                    Ok(Flow::Stop) => return Ok(Flow::Stop),
                    Ok(Flow::Continue) => {}
                    Err(e) => {
                        if first_err.is_none() {
                            first_err = Some(e);
                        }
                    }
                }
            }
            first_err.map_or(Ok(Flow::Continue), Err)
        })
    }

    /// As [`EventLoop::run`], but the callback is called once per wake-up with every
    /// reason of that wake-up (inputs drained, in the order added; deadlines; the
    /// tick), for a stage that must see all its inputs of a moment before it acts: the
    /// reconstructor woken by four tracks at once solves and announces once, not four
    /// times. A failed pass counts once against the I/O error budget.
    pub fn run_passes<E>(self, mut f: impl FnMut(&[Wake]) -> Result<Flow, E>) -> Result<Exit, E>
    where
        E: From<BusError>
            + AsRef<dyn std::error::Error + Send + Sync + 'static>
            + std::fmt::Display,
    {
        crate::quiet_iceoryx2();
        let waitset = WaitSetBuilder::new()
            .create::<ipc::Service>()
            .map_err(|e| ws_err(&e))?;
        let control_guard = match self.control {
            Some(c) => Some(
                waitset
                    .attach_notification(&c.listener)
                    .map_err(|e| ws_err(&e))?,
            ),
            None => None,
        };
        // Not reported to the callback.
        let _beat_guard = attach_beat(&waitset, self.control)?;
        let mut guards = Vec::with_capacity(self.inputs.len());
        for (l, deadline) in &self.inputs {
            let g = match deadline {
                Some(d) => waitset.attach_deadline(&l.inner, *d),
                None => waitset.attach_notification(&l.inner),
            }
            .map_err(|e| ws_err(&e))?;
            guards.push(g);
        }
        let tick_guard = match self.tick {
            Some(d) => Some(waitset.attach_interval(d).map_err(|e| ws_err(&e))?),
            None => None,
        };

        let mut failures = 0u32;
        let mut last_failure: Option<std::time::Instant> = None;
        let (budget, window) = (self.io_error_budget, self.io_error_window);
        let mut wakes: Vec<Wake> = Vec::with_capacity(self.inputs.len() + 2);
        loop {
            // Our flag, not only iceoryx2's slot: a later signal can overwrite that.
            if crate::signals::termination_requested() {
                return Ok(Exit::Signal);
            }
            if let Some(c) = self.control {
                c.beat();
            }
            wakes.clear();
            let mut stop_requested = false;
            let result = waitset.wait_and_process_once(|id| {
                if let (Some(g), Some(c)) = (&control_guard, self.control)
                    && id.has_event_from(g)
                {
                    stop_requested = read_stop(&c.listener);
                    return if stop_requested {
                        CallbackProgression::Stop
                    } else {
                        CallbackProgression::Continue
                    };
                }
                if let Some(g) = &tick_guard
                    && id.has_event_from(g)
                {
                    wakes.push(Wake::Tick);
                    return CallbackProgression::Continue;
                }
                for (i, g) in guards.iter().enumerate() {
                    if id.has_event_from(g) {
                        drain(self.inputs[i].0);
                        wakes.push(Wake::Input(i));
                        break;
                    } else if id.has_missed_deadline(g) {
                        wakes.push(Wake::Missed(i));
                        break;
                    }
                }
                CallbackProgression::Continue
            });
            match result.map_err(|e| ws_err(&e))? {
                WaitSetRunResult::TerminationRequest => return Ok(Exit::Signal),
                // EINTR, no callback ran. SIGINT/SIGTERM set our flag (checked at the
                // top); any other signal asks for no stop (job control's SIGSTOP and
                // SIGCONT, a debugger or strace attaching, a profiler's SIGPROF).
                WaitSetRunResult::Interrupt => continue,
                _ if stop_requested => return Ok(Exit::StopRequested),
                _ => {}
            }
            if wakes.is_empty() {
                continue;
            }
            // The WaitSet reports in the kernel's order; the stages get a fixed one.
            wakes.sort_unstable();
            let r = f(&wakes);
            if let Err(e) = &r
                && crate::is_transient(e.as_ref())
            {
                let now = std::time::Instant::now();
                if last_failure.is_none_or(|t| now.duration_since(t) > window) {
                    failures = 0;
                }
                failures += 1;
                last_failure = Some(now);
            }
            match r {
                Ok(Flow::Continue) => {}
                Ok(Flow::Stop) => return Ok(Exit::Finished),
                Err(e) if crate::is_transient(e.as_ref()) && failures < budget => {
                    // The first of a run, then sparsely: a flood would bury the rest.
                    if failures.is_power_of_two() {
                        tracing::warn!(error = %e, failures, "bus I/O failed; going on");
                    }
                }
                Err(e) => {
                    if failures > 1 {
                        tracing::error!(failures, "giving up on the bus");
                    }
                    return Err(e);
                }
            }
        }
    }
}

/// A WaitSet kept across waits, for a loop that is not driven by its inputs (the
/// replay's pacing: wait until a time, or until answers arrive). An [`EventLoop`] per
/// wait would create and tear down a WaitSet each time, a dozen syscalls on the
/// sender's core right after it announced a frame, which the frame's readers on that
/// core wait behind. Attach once with [`Waits::attach`], then call [`Waiter::wait`].
pub struct Waits {
    waitset: WaitSet<ipc::Service>,
}

/// What one [`Waiter::wait`] saw.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Waited {
    /// An input was notified (its pending wake-ups are drained).
    Woken,
    /// The timeout passed with no input.
    TimedOut,
    /// A signal or the supervisor's stop: end the loop.
    Stop(Exit),
}

/// The attachments of a [`Waits`]: the control channel, its heartbeat and the inputs.
pub struct Waiter<'w, 'l> {
    waitset: &'w WaitSet<ipc::Service>,
    control: Option<(WaitSetGuard<'w, 'l, ipc::Service>, &'l Control)>,
    /// Wakes a long wait often enough to beat.
    _beat: Option<WaitSetGuard<'w, 'static, ipc::Service>>,
    inputs: Vec<(WaitSetGuard<'w, 'l, ipc::Service>, &'l Listener)>,
}

/// Drains the supervisor's control channel; true if it asked for a stop. A failed read
/// only means no event was read: the next notification wakes the loop again.
pub(crate) fn read_stop(control: &iceoryx2::port::listener::Listener<ipc::Service>) -> bool {
    let mut stop = false;
    let _ = control.try_wait(|a| stop |= a.id == EventId::new(messages::CONTROL_EVENT_STOP));
    stop
}

/// An interval that wakes an idle wait often enough to beat, if `control` has a
/// heartbeat.
fn attach_beat<'w>(
    waitset: &'w WaitSet<ipc::Service>,
    control: Option<&Control>,
) -> Result<Option<WaitSetGuard<'w, 'static, ipc::Service>>, BusError> {
    match control.and_then(|c| c.heartbeat.as_ref()) {
        Some(_) => Ok(Some(
            waitset
                .attach_interval(HEARTBEAT_EVERY)
                .map_err(|e| ws_err(&e))?,
        )),
        None => Ok(None),
    }
}

fn ws_err(e: &dyn std::fmt::Debug) -> BusError {
    BusError::WaitSet(format!("{e:?}"))
}

impl Waits {
    pub fn new() -> Result<Self, BusError> {
        Ok(Waits {
            waitset: {
                crate::quiet_iceoryx2();
                WaitSetBuilder::new()
            }
            .create::<ipc::Service>()
            .map_err(|e| ws_err(&e))?,
        })
    }

    /// Attaches the supervisor's control listener (if any) and the inputs, for as long
    /// as the returned [`Waiter`] lives.
    pub fn attach<'w, 'l>(
        &'w self,
        control: Option<&'l Control>,
        inputs: &[&'l Listener],
    ) -> Result<Waiter<'w, 'l>, BusError> {
        let control = match control {
            Some(c) => Some((
                self.waitset
                    .attach_notification(&c.listener)
                    .map_err(|e| ws_err(&e))?,
                c,
            )),
            None => None,
        };
        let beat = attach_beat(&self.waitset, control.as_ref().map(|(_, c)| *c))?;
        let mut attached = Vec::with_capacity(inputs.len());
        for l in inputs {
            attached.push((
                self.waitset
                    .attach_notification(&l.inner)
                    .map_err(|e| ws_err(&e))?,
                *l,
            ));
        }
        let waiter = Waiter {
            waitset: &self.waitset,
            control,
            _beat: beat,
            inputs: attached,
        };
        // The loop starts here: from now on the supervisor may judge it, even if it
        // goes on without ever waiting.
        waiter.beat();
        Ok(waiter)
    }
}

impl Waiter<'_, '_> {
    /// Beats on the control's heartbeat if one is due, for a loop that can go on
    /// without waiting (a replay at a rate above what it sustains publishes back to
    /// back): its waits would be its only beats.
    pub fn beat(&self) {
        if let Some((_, c)) = &self.control {
            c.beat();
        }
    }

    /// Blocks until an input or the control channel is notified, a signal arrives or
    /// `timeout` passes. Beats on the control's heartbeat on the way in and about
    /// every [`HEARTBEAT_EVERY`] while it waits.
    pub fn wait(&self, timeout: Duration) -> Result<Waited, BusError> {
        // None: a timeout too long to add up (iceoryx2 takes Duration::MAX as "block").
        let until = std::time::Instant::now().checked_add(timeout);
        let mut left = timeout;
        loop {
            if crate::signals::termination_requested() {
                return Ok(Waited::Stop(Exit::Signal));
            }
            self.beat();
            let mut woken = false;
            let mut stop = false;
            let r = self
                .waitset
                .wait_and_process_once_with_timeout(
                    |id| {
                        if let Some((g, c)) = &self.control
                            && id.has_event_from(g)
                        {
                            stop |= read_stop(&c.listener);
                        }
                        for (g, l) in &self.inputs {
                            if id.has_event_from(g) {
                                drain(l);
                                woken = true;
                            }
                        }
                        CallbackProgression::Continue
                    },
                    left,
                )
                .map_err(|e| ws_err(&e))?;
            match r {
                WaitSetRunResult::TerminationRequest => return Ok(Waited::Stop(Exit::Signal)),
                _ if stop => return Ok(Waited::Stop(Exit::StopRequested)),
                _ if woken => return Ok(Waited::Woken),
                // EINTR (see `EventLoop::run_passes`; SIGINT/SIGTERM are caught at the
                // top), the heartbeat's interval or the timeout: wait out what is left.
                _ => {}
            }
            if let Some(u) = until {
                left = u.saturating_duration_since(std::time::Instant::now());
            }
            if left.is_zero() {
                return Ok(Waited::TimedOut);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Clone, Copy)]
    enum Step {
        Ok,
        Fail,
        /// Succeeds after a pause longer than the test's window.
        Pause,
    }
    use Step::*;

    // Far above this VM's longest stalls (~0.1 s), so a stall cannot pass for a quiet window.
    const WINDOW: Duration = Duration::from_millis(400);

    /// A tick-only loop whose callback plays `script`, then stops.
    fn play(
        budget: u32,
        script: &[Step],
        err: fn() -> BusError,
    ) -> Result<(Exit, usize), anyhow::Error> {
        let mut calls = 0usize;
        let exit = EventLoop::new()
            .tick(Duration::from_millis(1))
            .io_error_budget(budget, WINDOW)
            .run(|_| -> anyhow::Result<Flow> {
                calls += 1;
                match script.get(calls - 1) {
                    None => Result::Ok(Flow::Stop),
                    // Wrapped in context, as the services' errors are.
                    Some(Fail) => Err(anyhow::Error::from(err()).context("publish pose")),
                    Some(Ok) => Result::Ok(Flow::Continue),
                    Some(Pause) => {
                        std::thread::sleep(WINDOW * 2);
                        Result::Ok(Flow::Continue)
                    }
                }
            })?;
        Result::Ok((exit, calls))
    }

    fn io() -> BusError {
        BusError::Io {
            service: "stereograsp/pose/object".into(),
            op: "send",
            reason: "ExceedsMaxLoans".into(),
        }
    }

    #[test]
    fn failures_short_of_the_budget_are_survived() {
        let (exit, calls) = play(3, &[Fail, Ok, Fail, Pause, Fail, Fail, Ok], io).unwrap();
        assert_eq!(exit, Exit::Finished);
        assert_eq!(calls, 8, "every wake-up after a failure was served");
    }

    #[test]
    fn the_budget_within_the_window_ends_the_loop_with_the_error() {
        // Successes in between do not reset the count: only a quiet window does.
        let e = play(3, &[Fail, Ok, Fail, Ok, Fail, Ok], io).unwrap_err();
        let msg = format!("{e:#}");
        assert!(
            msg.contains("publish pose") && msg.contains("ExceedsMaxLoans"),
            "{msg}"
        );
        assert!(
            play(1, &[Fail], io).is_err(),
            "budget 1: the first failure ends it"
        );
    }

    #[test]
    fn other_errors_end_the_loop_at_once() {
        let e = play(20, &[Fail], || BusError::WaitSet("gone".into())).unwrap_err();
        assert!(format!("{e:#}").contains("gone"));
    }
}
