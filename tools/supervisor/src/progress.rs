//! A child's progress as a bar on a terminal and as plain lines when piped: a child
//! prints `@progress DONE/TOTAL MESSAGE` on a line of its own (the calibration rig
//! does, per point); the supervisor draws one bar per child with counts and an ETA
//! when its stderr is a terminal, and forwards the line with the share and the ETA
//! otherwise. While bars are drawn every other line of the run goes above them, on its
//! own stream.

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::collections::HashMap;
use std::io::{IsTerminal, Write};
use std::sync::{Mutex, OnceLock};
use std::time::Instant;

/// What a progress line starts with.
pub const PREFIX: &str = "@progress ";

struct Progress {
    /// Bars' home when stderr is a terminal.
    multi: Option<MultiProgress>,
    /// Per child: its bar (terminal), and when its first progress line came and the
    /// count it gave (the pace since, for the ETA).
    bars: Mutex<HashMap<String, Shown>>,
}

/// A child's bar (terminal only), when its first progress line came and its count.
type Shown = (Option<ProgressBar>, Instant, u64);

fn progress() -> &'static Progress {
    static P: OnceLock<Progress> = OnceLock::new();
    P.get_or_init(|| Progress {
        multi: std::io::stderr()
            .is_terminal()
            .then(|| MultiProgress::with_draw_target(ProgressDrawTarget::stderr())),
        bars: Mutex::new(HashMap::new()),
    })
}

/// `DONE/TOTAL MESSAGE` of a progress line's rest.
fn parse(rest: &str) -> Option<(u64, u64, &str)> {
    let (counts, msg) = rest.split_once(' ').unwrap_or((rest, ""));
    let (d, t) = counts.split_once('/')?;
    Some((d.parse().ok()?, t.parse().ok()?, msg.trim()))
}

/// A line to print, above any bars (stderr or stdout when there are none).
pub fn print(line: &str, to_stderr: bool) {
    match &progress().multi {
        // Above the bars, on the line's own stream (a redirected stdout keeps its lines).
        Some(m) => m.suspend(|| {
            if to_stderr {
                let _ = writeln!(std::io::stderr().lock(), "{line}");
            } else {
                let _ = writeln!(std::io::stdout().lock(), "{line}");
            }
        }),
        None if to_stderr => {
            let _ = writeln!(std::io::stderr().lock(), "{line}");
        }
        None => {
            let _ = writeln!(std::io::stdout().lock(), "{line}");
        }
    }
}

/// One line a child `name` wrote: a progress line moves its bar (or is forwarded with
/// its share and ETA), any other is printed.
pub fn child_line(name: &str, text: &str, to_stderr: bool) {
    let Some((done, total, msg)) = text.strip_prefix(PREFIX).and_then(parse) else {
        print(&format!("[{name}] {text}"), to_stderr);
        return;
    };
    let p = progress();
    let Ok(mut bars) = p.bars.lock() else { return };
    let (bar, since, first) = bars.entry(name.to_string()).or_insert_with(|| {
        let bar = p.multi.as_ref().map(|m| {
            let b = m.add(ProgressBar::new(total));
            let style = ProgressStyle::with_template(
                "[{prefix}] {bar:30} {pos}/{len} {msg} ({percent} %), ETA {eta}",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar());
            b.set_style(style);
            b.set_prefix(name.to_string());
            b
        });
        (bar, Instant::now(), done)
    });
    match bar {
        Some(b) => {
            b.set_length(total);
            b.set_position(done);
            b.set_message(msg.to_string());
            if done >= total {
                b.finish();
            }
        }
        None => {
            let share = (100 * done).checked_div(total).unwrap_or(100);
            let eta = eta_s(
                since.elapsed().as_secs_f64(),
                done - (*first).min(done),
                total.saturating_sub(done),
            )
            .map_or("ETA -".to_string(), |s| format!("ETA {s:.0} s"));
            print(
                &format!("[{name}] {done}/{total} {msg} ({share} %), {eta}"),
                to_stderr,
            );
        }
    }
}

/// Seconds left for `left` more at the pace of `done` in `elapsed_s`; `None` before
/// there is a pace.
fn eta_s(elapsed_s: f64, done: u64, left: u64) -> Option<f64> {
    (done > 0 && elapsed_s > 0.0).then(|| elapsed_s / done as f64 * left as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn progress_lines_parse_and_others_do_not() {
        assert_eq!(
            parse("3/48 rig: 45 sightings"),
            Some((3, 48, "rig: 45 sightings"))
        );
        assert_eq!(parse("10/10"), Some((10, 10, "")));
        assert_eq!(parse("x/10 m"), None);
        assert_eq!(parse("10 m"), None);
    }

    #[test]
    fn the_eta_is_the_pace_so_far() {
        assert_eq!(eta_s(10.0, 5, 15), Some(30.0));
        assert_eq!(eta_s(10.0, 0, 20), None);
        assert_eq!(eta_s(10.0, 20, 0), Some(0.0));
    }
}
