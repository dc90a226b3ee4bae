//! Spans as Chrome trace events ("JSON array format", which chrome://tracing and
//! ui.perfetto.dev open), timestamped on CLOCK_MONOTONIC so the files written by
//! several processes share one time axis: a merged file shows a track per process.
//!
//! Each span's time inside (`enter` → `exit`) becomes one complete event ("ph": "X");
//! log events become instant events. The file is written as the process goes: a
//! process that dies leaves a file whose complete lines are still readable (the
//! format allows the closing bracket to be missing).

use std::fmt::Write as _;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;
use std::sync::{Arc, Mutex};
use tracing::field::{Field, Visit};
use tracing::span::{Attributes, Id, Record};
use tracing::{Event, Subscriber};
use tracing_subscriber::layer::Context;
use tracing_subscriber::registry::LookupSpan;

type Sink = Arc<Mutex<Option<BufWriter<File>>>>;

/// Flushes the trace file when dropped.
pub struct TraceGuard(Option<Sink>);

impl TraceGuard {
    pub fn none() -> TraceGuard {
        TraceGuard(None)
    }
}

impl Drop for TraceGuard {
    fn drop(&mut self) {
        if let Some(s) = &self.0
            && let Ok(mut g) = s.lock()
            && let Some(w) = g.as_mut()
        {
            let _ = w.flush();
        }
    }
}

pub struct ChromeLayer {
    sink: Sink,
    pid: u32,
}

struct Open {
    enter_ns: u64,
    args: String,
}

#[derive(Default)]
struct Args(String);

impl Visit for Args {
    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        let v = format!("{value:?}");
        self.push(field.name(), &v);
    }
    fn record_str(&mut self, field: &Field, value: &str) {
        self.push(field.name(), value);
    }
}

impl Args {
    fn push(&mut self, k: &str, v: &str) {
        if !self.0.is_empty() {
            self.0.push(',');
        }
        let _ = write!(self.0, "\"{}\":\"{}\"", escape(k), escape(v));
    }
}

fn escape(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '"' => o.push_str("\\\""),
            '\\' => o.push_str("\\\\"),
            c if (c as u32) < 0x20 => {
                let _ = write!(o, "\\u{:04x}", c as u32);
            }
            c => o.push(c),
        }
    }
    o
}

fn tid() -> i64 {
    // SAFETY: gettid has no preconditions.
    unsafe { libc::syscall(libc::SYS_gettid) }
}

impl ChromeLayer {
    /// Creates FILE; the process is named after it (`tracker-left-object` for
    /// `tracker-left-object.trace.json`).
    pub fn create(path: &Path) -> std::io::Result<(ChromeLayer, TraceGuard)> {
        let mut w = BufWriter::with_capacity(1 << 16, File::create(path)?);
        let pid = std::process::id();
        let name = path
            .file_name()
            .map(|n| {
                n.to_string_lossy()
                    .trim_end_matches(".json")
                    .trim_end_matches(".trace")
                    .to_string()
            })
            .unwrap_or_else(|| "process".into());
        writeln!(w, "[")?;
        writeln!(
            w,
            "{{\"ph\":\"M\",\"name\":\"process_name\",\"pid\":{pid},\"tid\":0,\"args\":{{\"name\":\"{}\"}}}},",
            escape(&name)
        )?;
        let sink: Sink = Arc::new(Mutex::new(Some(w)));
        Ok((
            ChromeLayer {
                sink: sink.clone(),
                pid,
            },
            TraceGuard(Some(sink)),
        ))
    }

    fn write(&self, line: &str) {
        if let Ok(mut g) = self.sink.lock()
            && let Some(w) = g.as_mut()
        {
            let _ = writeln!(w, "{line},");
        }
    }
}

fn us(ns: u64) -> f64 {
    ns as f64 / 1000.0
}

impl<S> tracing_subscriber::Layer<S> for ChromeLayer
where
    S: Subscriber + for<'a> LookupSpan<'a>,
{
    fn on_new_span(&self, attrs: &Attributes<'_>, id: &Id, ctx: Context<'_, S>) {
        let mut a = Args::default();
        attrs.record(&mut a);
        if let Some(span) = ctx.span(id) {
            span.extensions_mut().insert(Open {
                enter_ns: 0,
                args: a.0,
            });
        }
    }

    fn on_record(&self, id: &Id, values: &Record<'_>, ctx: Context<'_, S>) {
        if let Some(span) = ctx.span(id)
            && let Some(o) = span.extensions_mut().get_mut::<Open>()
        {
            let mut a = Args(std::mem::take(&mut o.args));
            values.record(&mut a);
            o.args = a.0;
        }
    }

    fn on_enter(&self, id: &Id, ctx: Context<'_, S>) {
        if let Some(span) = ctx.span(id)
            && let Some(o) = span.extensions_mut().get_mut::<Open>()
        {
            o.enter_ns = crate::monotonic_ns();
        }
    }

    fn on_exit(&self, id: &Id, ctx: Context<'_, S>) {
        let now = crate::monotonic_ns();
        let Some(span) = ctx.span(id) else { return };
        let ext = span.extensions();
        let Some(o) = ext.get::<Open>() else { return };
        self.write(&format!(
            "{{\"ph\":\"X\",\"name\":\"{}\",\"cat\":\"{}\",\"ts\":{:.3},\"dur\":{:.3},\"pid\":{},\"tid\":{},\"args\":{{{}}}}}",
            escape(span.name()),
            escape(span.metadata().target()),
            us(o.enter_ns),
            us(now.saturating_sub(o.enter_ns)),
            self.pid,
            tid(),
            o.args
        ));
    }

    fn on_event(&self, event: &Event<'_>, _ctx: Context<'_, S>) {
        let mut a = Args::default();
        event.record(&mut a);
        self.write(&format!(
            "{{\"ph\":\"i\",\"s\":\"t\",\"name\":\"{}\",\"cat\":\"log\",\"ts\":{:.3},\"pid\":{},\"tid\":{},\"args\":{{{}}}}}",
            escape(event.metadata().level().as_str()),
            us(crate::monotonic_ns()),
            self.pid,
            tid(),
            a.0
        ));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tracing_subscriber::layer::SubscriberExt as _;

    #[test]
    fn spans_become_complete_events_on_the_monotonic_clock() {
        let dir = std::env::temp_dir().join(format!("sg-trace-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("tracker-left-object.trace.json");
        let (layer, guard) = ChromeLayer::create(&path).unwrap();
        let subscriber = tracing_subscriber::registry().with(layer);
        let before = crate::monotonic_ns();
        tracing::subscriber::with_default(subscriber, || {
            let s = tracing::info_span!("track", seq = 42u64, note = "a \"quoted\" value");
            let _e = s.enter();
            tracing::info!(mass = 3.5, "target acquired");
        });
        drop(guard);
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.starts_with("[\n"));
        assert!(text.contains("\"name\":\"tracker-left-object\""));
        let span = text.lines().find(|l| l.contains("\"ph\":\"X\"")).unwrap();
        assert!(span.contains("\"name\":\"track\""), "{span}");
        assert!(span.contains("\"seq\":\"42\""), "{span}");
        assert!(span.contains("a \\\"quoted\\\" value"), "{span}");
        let ts: f64 = span
            .split("\"ts\":")
            .nth(1)
            .unwrap()
            .split(',')
            .next()
            .unwrap()
            .parse()
            .unwrap();
        assert!(
            ts >= before as f64 / 1000.0,
            "monotonic µs, not a per-process origin"
        );
        assert!(text.contains("target acquired"));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
