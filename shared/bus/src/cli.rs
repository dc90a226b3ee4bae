//! Command-line glue every service shares: how a process is told which bus domain to
//! join (the supervisor appends these flags to each child), and log set-up.

use crate::BusOptions;
use std::path::PathBuf;

/// `--iceoryx-config` and `--bus-prefix`, flattened into each service's arguments.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct BusArgs {
    /// iceoryx2 config file (TOML); iceoryx2's built-in defaults when absent.
    #[arg(long, value_name = "FILE")]
    pub iceoryx_config: Option<PathBuf>,
    /// iceoryx2 domain prefix; overrides the config file's `global.prefix`.
    #[arg(long, value_name = "PREFIX")]
    pub bus_prefix: Option<String>,
    /// Write this process's spans as Chrome/Perfetto trace events (JSON array) to FILE;
    /// `grasp run --trace` gives each child one and merges them.
    #[arg(long, value_name = "FILE")]
    pub trace: Option<PathBuf>,
    /// Slot on the supervisor's health channel: `grasp run` gives each child one, and
    /// the service's loop beats on it so a hung process is found (see `bus::health`).
    #[arg(long, value_name = "N")]
    pub heartbeat_slot: Option<usize>,
}

impl BusArgs {
    pub fn options(&self) -> BusOptions {
        BusOptions {
            config_file: self.iceoryx_config.clone(),
            prefix: self.bus_prefix.clone(),
            heartbeat_slot: self.heartbeat_slot,
        }
    }
}

/// Logs to stderr, one line per event, without colour codes (the supervisor forwards
/// the lines with a per-process prefix). `RUST_LOG` is not read: the level comes from
/// the `--log` flag of each binary so nothing hides in the environment.
pub fn init_logging(level: &str) {
    let _ = init_service(level, &BusArgs::default());
}

/// Logging as [`init_logging`], plus, with `--trace FILE`, every span of the process
/// as a Chrome trace event on CLOCK_MONOTONIC (the clock every stamp uses), so the
/// files of all processes merge into one timeline. Keep the guard until the process
/// ends: dropping it flushes the file. A trace file that cannot be created is reported
/// and the process runs without it.
pub fn init_service(level: &str, bus: &BusArgs) -> crate::trace::TraceGuard {
    use tracing_subscriber::Layer as _;
    use tracing_subscriber::layer::SubscriberExt as _;
    use tracing_subscriber::util::SubscriberInitExt as _;
    let filter = tracing_subscriber::EnvFilter::try_new(level)
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let fmt = tracing_subscriber::fmt::layer()
        .with_writer(std::io::stderr)
        .with_ansi(false)
        .without_time()
        .with_target(false)
        .with_filter(filter);
    let (layer, guard, error) = match &bus.trace {
        Some(path) => match crate::trace::ChromeLayer::create(path) {
            Ok((l, g)) => (Some(l), g, None),
            Err(e) => (
                None,
                crate::trace::TraceGuard::none(),
                Some(format!("--trace {}: {e}", path.display())),
            ),
        },
        None => (None, crate::trace::TraceGuard::none(), None),
    };
    // Spans are TRACE-level so the log lines stay free of span context (the fmt layer
    // filters them out); the trace file takes every span and the INFO+ events.
    let layer = layer.map(|l| {
        l.with_filter(tracing_subscriber::filter::filter_fn(|m| {
            m.is_span() || *m.level() <= tracing::Level::INFO
        }))
    });
    let _ = tracing_subscriber::registry()
        .with(fmt)
        .with(layer)
        .try_init();
    if let Some(e) = error {
        tracing::warn!("{e}; running without a trace");
    }
    guard
}
