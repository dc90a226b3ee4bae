use anyhow::{Context, Result};
use bus::{Bus, EventLoop, Flow, Wake};
use messages::topics;
use serde::Serialize;
use std::path::PathBuf;
use std::time::Duration;

#[derive(clap::Parser, Debug)]
#[command(about = "Receive frames, verify order and content, report")]
pub struct Args {
    #[arg(long, default_value = topics::DEMO_FRAMES)]
    pub topic: String,
    /// Write the report (JSON) here once per second and at exit.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Exit after this many frames (0 = until stopped).
    #[arg(long, default_value_t = 0)]
    pub expect: u64,
    /// Exit after the frame with this sequence number (the publisher's last).
    #[arg(long)]
    pub until_seq: Option<u64>,
    #[arg(long, default_value = "info")]
    pub log: String,
    #[command(flatten)]
    pub bus: bus::cli::BusArgs,
}

/// What the subscriber observed. An epoch starts whenever the sequence restarts (the
/// publisher was restarted): order and gaps are judged within an epoch.
#[derive(Debug, Default, Serialize)]
pub struct Report {
    pub received: u64,
    pub epochs: u64,
    pub received_this_epoch: u64,
    pub out_of_order: u64,
    pub missing: u64,
    pub corrupt: u64,
    pub last_seq: Option<u64>,
    pub latency_us_max: f64,
    pub latency_us_mean: f64,
}

// Same rule as the publisher's: byte at `offset` of frame `seq`.
fn pattern(seq: u64, offset: usize) -> u8 {
    (seq.wrapping_mul(31).wrapping_add(offset as u64) % 251) as u8
}

impl Report {
    fn observe(&mut self, seq: u64, payload: &[u8], latency_ns: u64) {
        self.received += 1;
        match self.last_seq {
            None => self.new_epoch(),
            Some(last) if seq == 0 || seq + 8 < last => self.new_epoch(),
            Some(last) if seq <= last => self.out_of_order += 1,
            Some(last) => self.missing += seq - last - 1,
        }
        self.received_this_epoch += 1;
        self.last_seq = Some(seq);
        // Check one byte per page: enough to catch a wrong or torn frame without the
        // subscriber reading the whole payload.
        if payload
            .iter()
            .enumerate()
            .step_by(4096)
            .any(|(i, &b)| b != pattern(seq, i))
        {
            self.corrupt += 1;
        }
        let us = latency_ns as f64 / 1000.0;
        self.latency_us_max = self.latency_us_max.max(us);
        self.latency_us_mean += (us - self.latency_us_mean) / self.received as f64;
    }
    fn new_epoch(&mut self) {
        self.epochs += 1;
        self.received_this_epoch = 0;
    }
}

fn write_report(path: &Option<PathBuf>, r: &Report) -> Result<()> {
    if let Some(p) = path {
        // Write then rename, so a reader never sees half a report.
        let tmp = p.with_extension("tmp");
        std::fs::write(&tmp, serde_json::to_vec_pretty(r)?)
            .with_context(|| format!("cannot write {}", tmp.display()))?;
        std::fs::rename(&tmp, p).with_context(|| format!("cannot write {}", p.display()))?;
    }
    Ok(())
}

pub fn run(a: &Args) -> Result<()> {
    let bus = Bus::open(&a.bus.options(), "demo-sub")?;
    let frames = bus.frame_subscriber(&a.topic)?;
    let control = bus.control()?;
    let mut r = Report::default();
    write_report(&a.report, &r)?;
    let exit = EventLoop::new()
        .control(&control)
        .input(frames.listener(), Some(Duration::from_secs(2)))
        .tick(Duration::from_secs(1))
        .run(|w| -> Result<Flow> {
            match w {
                Wake::Input(_) => {
                    while let Some(s) = frames.receive()? {
                        let h = *s.user_header();
                        let lat = bus::monotonic_ns().saturating_sub(h.publish_ns);
                        r.observe(h.seq, s.payload(), lat);
                        if (a.expect > 0 && r.received >= a.expect)
                            || a.until_seq.is_some_and(|u| h.seq >= u)
                        {
                            return Ok(Flow::Stop);
                        }
                    }
                }
                Wake::Missed(_) => tracing::warn!(topic = %a.topic, "no frame for 2 s"),
                Wake::Tick => {
                    tracing::info!(
                        received = r.received,
                        epochs = r.epochs,
                        missing = r.missing,
                        out_of_order = r.out_of_order,
                        corrupt = r.corrupt,
                        latency_us_mean = format!("{:.0}", r.latency_us_mean),
                        "frames"
                    );
                    write_report(&a.report, &r)?;
                }
            }
            Ok(Flow::Continue)
        })?;
    write_report(&a.report, &r)?;
    tracing::info!(received = r.received, ?exit, "stopped");
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(seq: u64) -> Vec<u8> {
        (0..10_000).map(|i| pattern(seq, i)).collect()
    }

    #[test]
    fn gaps_reorders_restarts_and_corruption_are_counted() {
        let mut r = Report::default();
        for s in [0, 1, 2, 4, 3] {
            r.observe(s, &frame(s), 10);
        }
        assert_eq!((r.missing, r.out_of_order, r.epochs), (1, 1, 1));
        r.observe(0, &frame(0), 10);
        assert_eq!(r.epochs, 2);
        r.observe(1, &frame(7), 10);
        assert_eq!(r.corrupt, 1);
    }
}
