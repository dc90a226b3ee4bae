//! `grasp topics`, `grasp echo`, `grasp hz`, and the domain clean-up every command runs.

use anyhow::{Context, Result};
use bus::{Bus, EventLoop, Exit, Flow, Wake};
use messages::topics;
use std::time::{Duration, Instant};
pub use supervisor::{ECHO_NODE, HZ_NODE, PROFILE_NODE, SPEC_NODE, TOPICS_NODE};
use supervisor::{clean_domain, is_node_of};

/// Runs `f` with a tool node, then leaves the domain clean.
pub fn with_tool_bus<T>(
    opts: &bus::BusOptions,
    name: &str,
    f: impl FnOnce(&Bus) -> Result<T>,
) -> Result<T> {
    let cfg = bus::load_config(opts)?;
    clean_domain(&cfg, false)?;
    let bus = Bus::with_config(&cfg, &format!("{name}-{}", std::process::id()))?;
    let out = f(&bus);
    drop(bus);
    clean_domain(&cfg, false)?;
    out
}

fn lookup(name: &str) -> Result<&'static topics::Topic> {
    topics::find(name).with_context(|| {
        let known: Vec<&str> = topics::ALL.iter().map(|t| t.name).collect();
        format!("unknown topic {name:?}; known topics: {}", known.join(", "))
    })
}

pub fn topics_cmd(bus: &Bus) -> Result<()> {
    let present = bus::service_names(bus.domain())?;
    let mut nodes = bus::list_nodes(bus.domain())?;
    nodes.sort_by(|a, b| a.name.cmp(&b.name));
    println!("nodes on prefix {:?}:", bus.domain().prefix());
    for n in nodes.iter().filter(|n| !is_node_of(TOPICS_NODE, &n.name)) {
        println!(
            "  {:<28} pid {:<8} {}",
            n.name,
            n.pid.unwrap_or(-1),
            if n.alive { "alive" } else { "dead" }
        );
    }
    println!("topics:");
    for name in &present {
        match topics::find(name) {
            Some(t) => {
                let ports = bus.topic_ports(t.name, t.kind)?;
                println!("  {}  ({})", t.name, t.about);
                println!("      publishers:  {}", list_or_none(&ports.publishers));
                println!("      subscribers: {}", list_or_none(&ports.subscribers));
            }
            None => println!("  {name}  (not a stereograsp topic)"),
        }
    }
    if present.is_empty() {
        println!("  (none)");
    }
    Ok(())
}

fn list_or_none(v: &[String]) -> String {
    if v.is_empty() {
        "-".into()
    } else {
        v.join(", ")
    }
}

/// What a topic subscription hands its handler.
enum Ev {
    Msg(String, u64),
    Tick,
}

/// Feeds `handler` a printable line per message (and a tick every `tick`, if given)
/// until it returns `Stop` or a signal arrives. Blocks on the topic's event: no polling.
fn subscribe_lines(
    bus: &Bus,
    topic: &topics::Topic,
    tick: Option<Duration>,
    mut handler: impl FnMut(Ev) -> Flow,
) -> Result<Exit> {
    macro_rules! run_loop {
        ($sub:expr, $line:expr) => {{
            let sub = $sub;
            let mut lp = EventLoop::new().input(sub.listener(), None);
            if let Some(d) = tick {
                lp = lp.tick(d);
            }
            lp.run(|w| -> Result<Flow> {
                if w == Wake::Tick {
                    return Ok(handler(Ev::Tick));
                }
                while let Some(m) = sub.receive()? {
                    #[allow(clippy::redundant_closure_call)]
                    let line: String = ($line)(&m);
                    if handler(Ev::Msg(line, bus::monotonic_ns())) == Flow::Stop {
                        return Ok(Flow::Stop);
                    }
                }
                Ok(Flow::Continue)
            })
        }};
    }
    messages::with_kind_type!(topic.kind,
        frame => run_loop!(
            bus.frame_subscriber(topic.name)?,
            |s: &bus::FrameSample| format!("{:?} payload={}B", s.user_header(), s.payload().len())
        ),
        T => run_loop!(bus.subscriber::<T>(topic.name)?, |m: &T| format!("{m:?}"))
    )
}

pub fn echo_cmd(bus: &Bus, topic: &str, count: Option<u64>) -> Result<()> {
    let t = lookup(topic)?;
    let mut n = 0u64;
    subscribe_lines(bus, t, None, |ev| {
        if let Ev::Msg(line, _) = ev {
            println!("{line}");
            n += 1;
        }
        if count.is_some_and(|c| n >= c) {
            Flow::Stop
        } else {
            Flow::Continue
        }
    })?;
    Ok(())
}

/// Prints the rate once per `window` and a closing summary; with `duration`, stops then.
pub fn hz_cmd(bus: &Bus, topic: &str, window: Duration, duration: Option<Duration>) -> Result<()> {
    let t = lookup(topic)?;
    let start = Instant::now();
    let mut window_start = start;
    let mut in_window = 0u64;
    let mut total = 0u64;
    let mut first_ns: Option<u64> = None;
    let mut last_ns = 0u64;
    let mut max_gap_ns = 0u64;
    let exit = subscribe_lines(bus, t, Some(window), |ev| {
        if let Ev::Msg(_, now) = ev {
            if first_ns.is_some() {
                max_gap_ns = max_gap_ns.max(now.saturating_sub(last_ns));
            } else {
                first_ns = Some(now);
            }
            last_ns = now;
            total += 1;
            in_window += 1;
        }
        if window_start.elapsed() >= window {
            let rate = in_window as f64 / window_start.elapsed().as_secs_f64();
            println!("{}: {rate:.2} Hz", t.name);
            window_start = Instant::now();
            in_window = 0;
        }
        if duration.is_some_and(|d| start.elapsed() >= d) {
            Flow::Stop
        } else {
            Flow::Continue
        }
    })?;
    let mean = match first_ns {
        Some(f) if total > 1 && last_ns > f => (total - 1) as f64 / ((last_ns - f) as f64 * 1e-9),
        _ => 0.0,
    };
    println!(
        "summary {}: {total} messages, mean rate {mean:.2} Hz, max gap {:.1} ms ({exit:?})",
        t.name,
        max_gap_ns as f64 * 1e-6
    );
    Ok(())
}
