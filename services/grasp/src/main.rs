//! `grasp`: the one command of stereograsp — runs a system of processes from a config,
//! inspects the bus, and benchmarks the transport.

mod profile_cmd;
mod record;
mod replay;
mod scene_corners;
mod spec;
mod summary;
mod tools;
mod track;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

#[derive(Parser, Debug)]
#[command(
    name = "grasp",
    version,
    about = "stereograsp: visual servoing from stereo ellipses"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Start every process of a run config under supervision until Ctrl-C, the
    /// config's `run_for_s`, or a process marked `ends_run` exits.
    Run(RunArgs),
    /// List nodes and topics with their publishers and subscribers.
    Topics(#[command(flatten)] bus::cli::BusArgs),
    /// Print messages of a topic as they arrive.
    Echo {
        /// Topic name, e.g. stereograsp/camera/left or camera/left.
        topic: String,
        /// Stop after this many messages.
        #[arg(long)]
        count: Option<u64>,
        #[command(flatten)]
        bus: bus::cli::BusArgs,
    },
    /// Print the message rate of a topic.
    Hz {
        topic: String,
        /// Seconds per printed rate.
        #[arg(long, default_value_t = 1.0)]
        window: f64,
        /// Stop after this many seconds and print a summary.
        #[arg(long)]
        duration: Option<f64>,
        #[command(flatten)]
        bus: bus::cli::BusArgs,
    },
    /// Latency per stage (HDR percentiles), missed frames and CPU per process of a
    /// running system, for `--duration` seconds; optional JSON and SVG plot.
    Profile(profile_cmd::ProfileArgs),
    /// Record bus topics (frames included) to an MCAP file that Foxglove and Rerun open.
    Record(record::RecordArgs),
    /// Save the complete messages of a recording cut short (a `.part` left by a
    /// recorder that was killed) into a whole MCAP file; IN is never changed.
    Recover(recording::recover::RecoverArgs),
    /// Publish a recording back onto the bus (recorded timing, a fixed rate, or as fast
    /// as the consumers allow), so trackers and everything downstream run without a camera.
    Replay(replay::ReplayArgs),
    /// Track a PNG sequence with CAMSHIFT (OpenCV-sample semantics), one JSON line per frame.
    Track(track::TrackArgs),
    /// Specify a grasp on a face: its outline's corners in both images and the edge
    /// the fingers close across; published for the servo's plane-and-edge mode.
    Spec(spec::SpecArgs),
    /// Randomized scenes, each a full closed-loop run: success rate and errors.
    Eval(eval::EvalArgs),
    /// Calibrate the head (per camera: lens, T_wp, encoder offsets, T_gc) and T_wm from
    /// marker sightings, and write the calibration file.
    Calibrate(calibrate::CalibrateArgs),
    /// Benchmarks.
    #[command(subcommand)]
    Bench(BenchCmd),
    /// Internal: the observer process of `grasp bench pipeline`.
    #[command(hide = true)]
    BenchObserve(bench::pipeline::ObserveArgs),
    /// Internal (tests): where a face of the scene's target shows in both images of the
    /// true head at given joints, as JSON.
    #[command(hide = true)]
    SceneCorners(scene_corners::SceneCornersArgs),
    /// Internal: the receiving side of `grasp bench transport`.
    #[command(hide = true)]
    BenchPeer(bench::transport::PeerArgs),
}

#[derive(clap::Args, Debug)]
struct RunArgs {
    /// Run config (TOML), e.g. config/demo.toml.
    config: PathBuf,
    /// Override the config's iceoryx2 prefix (isolates parallel runs).
    #[arg(long)]
    bus_prefix: Option<String>,
    /// Write the run summary (JSON) here; it replaces `{summary}` in process args
    /// (the monitor's). Without it the summary goes to a temporary file and is
    /// printed at the end.
    #[arg(long)]
    summary: Option<PathBuf>,
    /// Set a `{NAME}` placeholder of the config's process args (declared with its
    /// default in the config's [vars]), e.g. --var recording=bench.mcap. Repeatable.
    #[arg(long = "var", value_name = "NAME=VALUE")]
    vars: Vec<String>,
    /// Write one Chrome/Perfetto trace (JSON) of every process's spans here, a
    /// track per process on the shared monotonic clock.
    #[arg(long, value_name = "FILE")]
    trace: Option<PathBuf>,
    /// Override the config's `supervisor.liveness_timeout_ms`: a child with no
    /// heartbeat for this long is killed and restarted; 0 turns the check off (while
    /// a debugger holds a process at a breakpoint).
    #[arg(long, value_name = "MS", allow_negative_numbers = true)]
    liveness_timeout_ms: Option<i64>,
}

#[derive(Subcommand, Debug)]
enum BenchCmd {
    /// Zero-copy iceoryx2 frames vs a copying Unix-socket baseline, process to process.
    Transport(bench::transport::TransportArgs),
    /// The full pipeline as processes vs the same stages in one process (crossbeam).
    Pipeline(bench::pipeline::PipelineArgs),
}

fn secs(v: f64, flag: &str) -> Result<Duration> {
    if !(v.is_finite() && v > 0.0) {
        anyhow::bail!("--{flag} = {v}: must be a positive number of seconds");
    }
    Ok(Duration::from_secs_f64(v))
}

/// A bus command started on its own (not under `grasp run`) is the last node of its
/// domain when it ends: the files iceoryx2 keeps for a domain go with it, however the
/// command ended. Under a supervisor other nodes are alive and nothing is removed.
fn leaving_domain(opts: &bus::BusOptions, r: Result<()>) -> Result<()> {
    if let Ok(domain) = bus::load_config(opts)
        && let Err(e) = supervisor::clean_domain(&domain, false)
    {
        supervisor::log(format!("cannot clean up the bus domain: {e:#}"));
    }
    r
}

fn main() -> ExitCode {
    // Like any Unix filter: `grasp topics | head` ends quietly when the reader goes.
    // SAFETY: restoring the default disposition of SIGPIPE before any thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let cli = Cli::parse();
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("grasp: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// `grasp run`: the config checked and completed, the supervisor's run, the trace
/// merged, the usage table and the run summary's closing lines.
fn run_config(r: RunArgs) -> Result<ExitCode> {
    let RunArgs {
        config,
        bus_prefix,
        summary,
        vars,
        trace,
        liveness_timeout_ms,
    } = r;
    let mut cfg = supervisor::load_for_this_host(&config)?;
    if let Some(ms) = liveness_timeout_ms {
        cfg.set_liveness_timeout_ms(ms)?;
    }
    if let Some(p) = bus_prefix {
        bus::validate_prefix(&p)?;
        cfg.prefix = p;
    }
    let wants_summary = cfg
        .processes
        .iter()
        .any(|p| p.args.iter().any(|a| a.contains("{summary}")));
    // Without --summary, the monitor writes into a temporary file that goes
    // once the summary is printed.
    let temp = if summary.is_none() && wants_summary {
        let t = tempfile::Builder::new()
            .prefix("stereograsp-summary-")
            .suffix(".json")
            .tempfile()
            .context("cannot create a temporary file for the run summary")?;
        Some(t)
    } else {
        None
    };
    let summary_path = summary
        .clone()
        .or_else(|| temp.as_ref().map(|t| t.path().to_path_buf()))
        .unwrap_or_default();
    cfg.substitute(&summary_path.display().to_string(), &vars)?;
    if let Some(t) = &trace {
        let dir = supervisor::trace_merge::parts_dir(t);
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("--trace: cannot create {}", dir.display()))?;
        cfg.trace_dir = Some(dir);
    }
    let outcome = supervisor::run(&cfg)?;
    if let (Some(t), Some(dir)) = (&trace, &cfg.trace_dir) {
        let (files, events, bad) = supervisor::trace_merge::merge(dir, t)?;
        supervisor::log(format!(
            "trace: {events} events from {files} processes in {} ({bad} torn lines dropped)",
            t.display()
        ));
    }
    eprint!("{}", supervisor::usage_table(&outcome.usage));
    let mut ok = outcome.ending.success();
    if wants_summary {
        summary::add_processes(&summary_path, &outcome.usage);
        ok &= summary::report(&summary_path, summary.is_none())?;
    }
    Ok(if ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

fn run(cli: Cli) -> Result<ExitCode> {
    match cli.cmd {
        Cmd::Run(r) => run_config(r),
        Cmd::Profile(p) => {
            let d = secs(p.duration, "duration")?;
            tools::with_tool_bus(&p.bus.options(), tools::PROFILE_NODE, |b| {
                profile_cmd::run(b, &p, d)
            })?;
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Record(r) => {
            let _trace = bus::cli::init_service(&r.log, &r.bus);
            leaving_domain(&r.bus.options(), record::run(&r))?;
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Recover(r) => {
            recording::recover::run(&r)?;
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Replay(r) => {
            let _trace = bus::cli::init_service(&r.log, &r.bus);
            leaving_domain(&r.bus.options(), replay::run(&r))?;
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Topics(b) => {
            tools::with_tool_bus(&b.options(), tools::TOPICS_NODE, tools::topics_cmd)?;
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Echo { topic, count, bus } => {
            tools::with_tool_bus(&bus.options(), tools::ECHO_NODE, |b| {
                tools::echo_cmd(b, &topic, count)
            })?;
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Hz {
            topic,
            window,
            duration,
            bus,
        } => {
            let window = secs(window, "window")?;
            let duration = duration.map(|d| secs(d, "duration")).transpose()?;
            tools::with_tool_bus(&bus.options(), tools::HZ_NODE, |b| {
                tools::hz_cmd(b, &topic, window, duration)
            })?;
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Bench(BenchCmd::Transport(a)) => {
            bench::transport::transport(&a)?;
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Eval(a) => Ok(if eval::run(&a)? {
            ExitCode::SUCCESS
        } else {
            ExitCode::FAILURE
        }),
        Cmd::Calibrate(a) => {
            calibrate::run(&a, &|rig, out_var| {
                let code = run_config(RunArgs {
                    config: rig.to_path_buf(),
                    bus_prefix: None,
                    summary: None,
                    vars: vec![out_var.to_string()],
                    trace: None,
                    liveness_timeout_ms: None,
                })?;
                if code == ExitCode::SUCCESS {
                    Ok(())
                } else {
                    anyhow::bail!("the run ended with a failure")
                }
            })?;
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Spec(a) => {
            tools::with_tool_bus(&a.bus.options(), tools::SPEC_NODE, |b| spec::run(b, &a))?;
            Ok(ExitCode::SUCCESS)
        }
        Cmd::SceneCorners(a) => {
            scene_corners::run(&a)?;
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Track(a) => {
            track::run(&a)?;
            Ok(ExitCode::SUCCESS)
        }
        Cmd::BenchPeer(a) => {
            bench::transport::peer(&a)?;
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Bench(BenchCmd::Pipeline(a)) => {
            bench::pipeline::run(&a)?;
            Ok(ExitCode::SUCCESS)
        }
        Cmd::BenchObserve(a) => {
            let _trace = bus::cli::init_service(&a.log, &a.bus);
            leaving_domain(&a.bus.options(), bench::pipeline::observe(&a))?;
            Ok(ExitCode::SUCCESS)
        }
    }
}
