//! One round of the stages as processes under the supervisor.

use anyhow::{Context, Result, bail};
use std::path::{Path, PathBuf};

use super::*;

pub(crate) fn abs(p: &Path) -> Result<PathBuf> {
    std::fs::canonicalize(p).with_context(|| format!("{}: no such file or folder", p.display()))
}

pub(crate) fn run_multi(a: &PipelineArgs, rate: f64, k: usize, scratch: &Path) -> Result<Measured> {
    let dir = abs(&a.config_dir)?;
    let c = |name: &str| dir.join(name).display().to_string();
    let out = scratch.join(format!("observer-{k}.json"));
    let _ = std::fs::remove_file(&out);
    let quiet = r#""--log", "warn""#;
    let mut procs = String::new();
    let pin = !a.no_pin;
    let mut add = |name: &str, binary: &str, args: String, core: Option<u8>, extra: &str| {
        let core = core.filter(|_| pin);
        // The observer measures; it does not get the pipeline's priority.
        let rt = a.rt_priority.filter(|_| name != "observer");
        procs += &format!(
            "[[process]]\nname = \"{name}\"\nbinary = \"{binary}\"\nargs = [{args}]\n{}{}{extra}\n",
            core.map(|c| format!("core = {c}\n")).unwrap_or_default(),
            rt.map(|p| format!("rt_priority = {p}\n"))
                .unwrap_or_default()
        );
    };
    let total = a.frames + a.warmup;
    let pace = if rate > 0.0 {
        format!("\"--rate\", \"{rate}\"")
    } else {
        // The previous pair is done when both its poses are out and the servo has
        // stepped on it.
        "\"--as-fast-as-consumers\", \"--wait-for\", \"pose/object,pose/hand,servo/status\""
            .to_string()
    };
    match a.source {
        Source::Replay => add(
            "replay",
            "grasp",
            format!(
                "\"replay\", {:?}, \"--preload\", {pace}, \"--repeat\", \"1000000\", \"--max-pairs\", \"{total}\", \"--subscribers\", \"2\", \"--linger-ms\", \"0\", {quiet}",
                abs(&a.recording)?.display().to_string()
            ),
            Some(0),
            "restart = \"never\"\n",
        ),
        Source::Sim => {
            add(
                "camera",
                "sg-camera",
                format!(
                    "\"--config\", {:?}, \"--rate-hz\", \"{rate}\", \"--frames\", \"{total}\", {quiet}",
                    c("camera.toml")
                ),
                Some(0),
                "restart = \"never\"\n",
            );
            add(
                "gaze",
                "sg-gaze",
                format!("\"--head-config\", {:?}, {quiet}", c("reconstructor.toml")),
                Some(1),
                "",
            );
            // The simulator draws the hand where the arm really is.
            add(
                "arm",
                "sg-arm",
                format!(
                    "\"--config\", {:?}, \"--rate-hz\", \"200\", {quiet}",
                    c("arm.toml")
                ),
                Some(1),
                "",
            );
        }
    }
    for (i, (cam, target)) in [
        ("left", "object"),
        ("right", "object"),
        ("left", "hand"),
        ("right", "hand"),
    ]
    .iter()
    .enumerate()
    {
        add(
            &format!("tracker-{cam}-{target}"),
            "sg-tracker",
            format!(
                "\"--config\", {:?}, \"--camera\", \"{cam}\", \"--target\", \"{target}\", {quiet}",
                c("trackers.toml")
            ),
            // As config/grasp.toml: left trackers on core 1, away from the source.
            Some(((i + 1) % 2) as u8),
            "",
        );
    }
    add(
        "reconstructor",
        "sg-reconstructor",
        format!("\"--config\", {:?}, {quiet}", c("reconstructor.toml")),
        Some(1),
        "",
    );
    add(
        "servo",
        "sg-servo",
        format!("\"--config\", {:?}, {quiet}", c("servo.toml")),
        Some(1),
        "",
    );
    add(
        "observer",
        "grasp",
        format!(
            "\"bench-observe\", \"--pairs\", \"{total}\", \"--warmup\", \"{}\", \"--idle-ms\", \"4000\", \"--out\", {:?}",
            a.warmup,
            out.display().to_string()
        ),
        None,
        "ends_run = true\nrestart = \"never\"\n",
    );
    let liveness = a
        .liveness_timeout_ms
        .map(|ms| format!("liveness_timeout_ms = {ms}\n"))
        .unwrap_or_default();
    let text = format!(
        "[bus]\niceoryx_config = {:?}\nprefix = \"sgbench{}x{k}_\"\n\n[supervisor]\nrun_for_s = {}\n{liveness}\n{procs}",
        c("iceoryx2.toml"),
        std::process::id(),
        (total as f64 / if rate > 0.0 { rate } else { 30.0 } + 90.0).ceil()
    );
    let cfg_path = scratch.join(format!("pipeline-{k}.toml"));
    std::fs::write(&cfg_path, &text)?;
    let cfg = supervisor::load_for_this_host(&cfg_path)?;
    let probe = StallProbe::start(stall_limit(rate))?;
    let outcome = supervisor::run(&cfg);
    let mut stalls = Measured::empty();
    probe.finish(&mut stalls);
    let outcome = outcome?;
    // Ctrl-C ends the bench, not only this run: the supervisor took the signal, so the
    // baseline would not see it, and a cut-short run's figures are not a measurement.
    if let supervisor::Ending::Signal(sig) = outcome.ending {
        bail!("interrupted by signal {sig}: the bench stops here, no figures for this run");
    }
    // Figures from a run that failed or restarted a stage would describe something else.
    if !outcome.ending.success() {
        bail!(
            "the process run ended badly ({:?}): see the log above",
            outcome.ending
        );
    }
    if let Some(u) = outcome
        .usage
        .iter()
        .find(|u| u.starts > 1 || u.failed_exits > 0)
    {
        bail!(
            "{} failed during the run ({} starts, {} failed exits, {} killed as hung): see the log above",
            u.name,
            u.starts,
            u.failed_exits,
            u.hung_kills
        );
    }
    let text = std::fs::read_to_string(&out).with_context(|| {
        format!(
            "the observer wrote no figures ({}): see the log above",
            out.display()
        )
    })?;
    let mut m: Measured = serde_json::from_str(&text)?;
    m.cpu = outcome
        .usage
        .iter()
        .filter(|u| u.name != "observer")
        .map(|u| (u.name.clone(), u.cpu_percent))
        .collect();
    m.cpu_total_percent = m.cpu.iter().map(|c| c.1).sum();
    m.host_stalls = stalls.host_stalls;
    m.host_worst_stall_ms = stalls.host_worst_stall_ms;
    Ok(m)
}

impl Measured {
    pub(crate) fn empty() -> Measured {
        Tally::default().measured()
    }
}
