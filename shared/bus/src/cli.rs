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
}

impl BusArgs {
    pub fn options(&self) -> BusOptions {
        BusOptions {
            config_file: self.iceoryx_config.clone(),
            prefix: self.bus_prefix.clone(),
        }
    }
}

/// Logs to stderr, one line per event, without colour codes (the supervisor forwards
/// the lines with a per-process prefix). `RUST_LOG` is not read: the level comes from
/// the `--log` flag of each binary so nothing hides in the environment.
pub fn init_logging(level: &str) {
    let filter = tracing_subscriber::EnvFilter::try_new(level)
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(false)
        .without_time()
        .with_target(false)
        .try_init();
}
