//! `grasp profile`: joins a running system for a while and reports capture → command
//! latency per stage (HDR percentiles, from the stamps every command carries), the
//! frames that never reached the end, and the CPU each node's process used and where it
//! ran. Writes the same figures as JSON and the distributions as an SVG plot.

use anyhow::{Context, Result};
use bus::{Bus, EventLoop, Flow, Wake};
use messages::{ArmVelocityCommand, HeadState, topics};
use profile::{LatencyProfile, ProcStat, Span};
use serde_json::json;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

#[derive(clap::Args, Debug)]
pub struct ProfileArgs {
    /// Seconds to listen.
    #[arg(long, default_value_t = 10.0)]
    pub duration: f64,
    /// Write the figures as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Write the latency distributions as an SVG plot here.
    #[arg(long)]
    pub svg: Option<PathBuf>,
    #[command(flatten)]
    pub bus: bus::cli::BusArgs,
}

/// CPU of one process between the first and the last sample of the window.
struct CpuWatch {
    node: String,
    pid: i32,
    first: ProcStat,
    last: ProcStat,
    /// When `first` and `last` were read: a process that started or ended inside the
    /// window is divided by its own part of it.
    first_at: Instant,
    last_at: Instant,
    usage: profile::cpu::CpuUsage,
}

fn read_stat(pid: i32) -> Option<ProcStat> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    ProcStat::parse(&text).ok()
}

fn clock_ticks() -> f64 {
    // SAFETY: sysconf has no preconditions.
    let t = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    if t > 0 { t as f64 } else { 100.0 }
}

/// Writes an SVG of the spans' distributions (the hops whole: twelve curves would not
/// read; the split is in the tables and the JSON).
pub fn write_plot(path: &Path, title: &str, p: &LatencyProfile) -> Result<()> {
    let series: Vec<(String, Vec<(f64, f64)>)> = Span::CHAIN
        .iter()
        .map(|s| (s.name().to_string(), p.curve(*s)))
        .collect();
    std::fs::write(path, profile::svg::percentile_plot(title, &series))
        .with_context(|| format!("cannot write the plot to {}", path.display()))
}

pub fn run(bus: &Bus, a: &ProfileArgs, duration: Duration) -> Result<()> {
    let cmd_sub = bus.subscriber::<ArmVelocityCommand>(topics::ARM_VELOCITY)?;
    let head_sub = bus.subscriber::<HeadState>(topics::HEAD_STATE)?;
    let mut latency = LatencyProfile::new();
    let (mut pairs, mut pair_gaps, mut last_pair) = (0u64, 0u64, None::<u64>);
    let mut watches: BTreeMap<i32, CpuWatch> = BTreeMap::new();
    let me = std::process::id() as i32;
    let sample = |watches: &mut BTreeMap<i32, CpuWatch>| -> Result<()> {
        for n in bus::list_nodes(bus.domain())? {
            let Some(pid) = n.pid.filter(|p| n.alive && *p != me) else {
                continue;
            };
            let Some(st) = read_stat(pid) else { continue };
            let now = Instant::now();
            let w = watches.entry(pid).or_insert_with(|| CpuWatch {
                node: n.name.clone(),
                pid,
                first: st,
                last: st,
                first_at: now,
                last_at: now,
                usage: Default::default(),
            });
            w.last = st;
            w.last_at = now;
            w.usage.see_core(st.processor);
        }
        Ok(())
    };
    sample(&mut watches)?;
    let start = Instant::now();
    let mut last_sample = start;
    let exit = EventLoop::new()
        .input(cmd_sub.listener(), None)
        .input(head_sub.listener(), None)
        .tick(Duration::from_millis(250))
        .run(|w| -> Result<Flow> {
            match w {
                Wake::Input(0) => {
                    while let Some(c) = cmd_sub.receive()? {
                        latency.record_command(c.stamp, &c.stages);
                    }
                }
                Wake::Input(_) => {
                    while let Some(h) = head_sub.receive()? {
                        pairs += 1;
                        if let Some(l) = last_pair {
                            if h.seq < l {
                                latency.reset_sequence();
                            } else {
                                pair_gaps += h.seq.saturating_sub(l + 1);
                            }
                        }
                        last_pair = Some(h.seq);
                    }
                }
                Wake::Missed(_) | Wake::Tick => {}
            }
            if last_sample.elapsed() >= Duration::from_millis(500) {
                sample(&mut watches)?;
                last_sample = Instant::now();
            }
            Ok(if start.elapsed() >= duration {
                Flow::Stop
            } else {
                Flow::Continue
            })
        })?;
    sample(&mut watches)?;
    let wall = start.elapsed().as_secs_f64();
    let hz = clock_ticks();
    let report = latency.report();
    println!(
        "== latency over {wall:.1} s: {} frames reached a command ({} commands, {pairs} camera pairs, {pair_gaps} pairs never seen) [{exit:?}]",
        report.frames, report.commands
    );
    print!("{}", report.table());
    println!("== CPU per process over the window");
    println!(
        "{:<28} {:>8} {:>7} {:>8}  cores seen (samples)",
        "node", "pid", "cpu %", "threads"
    );
    let mut procs = Vec::new();
    for w in watches.values_mut() {
        w.usage.cpu_s = w.last.cpu_ticks().saturating_sub(w.first.cpu_ticks()) as f64 / hz;
        w.usage.wall_s = w.last_at.duration_since(w.first_at).as_secs_f64();
        let cores: Vec<String> = w
            .usage
            .cores_seen
            .iter()
            .map(|(c, n)| format!("{c}:{n}"))
            .collect();
        println!(
            "{:<28} {:>8} {:>7.1} {:>8}  {}",
            w.node,
            w.pid,
            w.usage.percent(),
            w.last.threads,
            cores.join(" ")
        );
        procs.push(json!({
            "node": w.node, "pid": w.pid, "cpu_s": w.usage.cpu_s,
            "cpu_percent": w.usage.percent(), "cores_seen": w.usage.cores_seen,
        }));
    }
    if let Some(p) = &a.json {
        let mut lat = serde_json::Map::new();
        for (name, s) in &report.spans {
            lat.insert(name.clone(), json!(s));
        }
        let v = json!({
            "duration_s": wall,
            "frames": report.frames,
            "commands": report.commands,
            "camera_pairs": pairs,
            "camera_pairs_missed": pair_gaps,
            "latency": lat,
            "processes": procs,
        });
        std::fs::write(p, serde_json::to_string_pretty(&v)?)
            .with_context(|| format!("cannot write {}", p.display()))?;
    }
    if let Some(p) = &a.svg {
        write_plot(p, "stereograsp latency per span (grasp profile)", &latency)?;
    }
    Ok(())
}
