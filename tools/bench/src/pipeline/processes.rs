//! One round of the stages as processes under the supervisor.

use anyhow::{Context, Result, bail};
use std::path::{Path, PathBuf};

use super::*;

pub(crate) fn abs(p: &Path) -> Result<PathBuf> {
    std::fs::canonicalize(p).with_context(|| format!("{}: no such file or folder", p.display()))
}

/// One `[[process]]` of a generated run config.
struct Proc<'a> {
    name: &'a str,
    binary: &'a str,
    args: Vec<String>,
    core: Option<u8>,
    ends_run: bool,
    restart_never: bool,
}

impl Proc<'_> {
    fn table(&self, pin: bool, rt: Option<i32>) -> toml::Table {
        let mut t = toml::Table::new();
        t.insert("name".into(), self.name.into());
        t.insert("binary".into(), self.binary.into());
        t.insert(
            "args".into(),
            toml::Value::Array(self.args.iter().map(|a| a.as_str().into()).collect()),
        );
        if let Some(c) = self.core.filter(|_| pin) {
            t.insert("core".into(), i64::from(c).into());
        }
        if let Some(p) = rt {
            t.insert("rt_priority".into(), i64::from(p).into());
        }
        if self.ends_run {
            t.insert("ends_run".into(), true.into());
        }
        if self.restart_never {
            t.insert("restart".into(), "never".into());
        }
        t
    }
}

fn strings(v: &[&str]) -> Vec<String> {
    v.iter().map(|s| s.to_string()).collect()
}

/// The processes of one round: the source, the four trackers, the reconstructor, the
/// servo and the observer, pinned as in config/grasp.toml.
fn processes(a: &PipelineArgs, rate: f64, dir: &Path, out: &Path) -> Result<Vec<Proc<'static>>> {
    let c = |name: &str| dir.join(name).display().to_string();
    let quiet = ["--log", "warn"];
    let with_quiet = |mut v: Vec<String>| {
        v.extend(strings(&quiet));
        v
    };
    let total = a.frames + a.warmup;
    let pace = if rate > 0.0 {
        vec!["--rate".to_string(), rate.to_string()]
    } else {
        // The previous pair is done when both its poses are out and the servo has
        // stepped on it.
        strings(&[
            "--as-fast-as-consumers",
            "--wait-for",
            "pose/object,pose/hand,servo/status",
        ])
    };
    let mut procs = Vec::new();
    let p = |name, binary, args, core| Proc {
        name,
        binary,
        args,
        core,
        ends_run: false,
        restart_never: false,
    };
    match a.source {
        Source::Replay => {
            let mut args = vec![
                "replay".to_string(),
                abs(&a.recording)?.display().to_string(),
                "--preload".to_string(),
            ];
            args.extend(pace);
            args.extend(strings(&["--repeat", "1000000", "--max-pairs"]));
            args.push(total.to_string());
            args.extend(strings(&["--subscribers", "2", "--linger-ms", "0"]));
            procs.push(Proc {
                restart_never: true,
                ..p("replay", "grasp", with_quiet(args), Some(0))
            });
        }
        Source::Sim => {
            let args = vec![
                "--config".to_string(),
                c("camera.toml"),
                "--rate-hz".to_string(),
                rate.to_string(),
                "--frames".to_string(),
                total.to_string(),
            ];
            procs.push(Proc {
                restart_never: true,
                ..p("camera", "sg-camera", with_quiet(args), Some(0))
            });
            let args = vec![
                "--head-config".to_string(),
                c("reconstructor.toml"),
                "--config".to_string(),
                c("gaze.toml"),
            ];
            procs.push(p("gaze", "sg-gaze", with_quiet(args), Some(1)));
            // The simulator draws the hand where the arm really is.
            let args = vec![
                "--config".to_string(),
                c("arm.toml"),
                "--rate-hz".to_string(),
                "200".to_string(),
            ];
            procs.push(p("arm", "sg-arm", with_quiet(args), Some(1)));
        }
    }
    for (i, name) in [
        "tracker-left-object",
        "tracker-right-object",
        "tracker-left-hand",
        "tracker-right-hand",
    ]
    .into_iter()
    .enumerate()
    {
        let cam = if i % 2 == 0 { "left" } else { "right" };
        let target = if i < 2 { "object" } else { "hand" };
        let args = vec![
            "--config".to_string(),
            c("trackers.toml"),
            "--camera".to_string(),
            cam.to_string(),
            "--target".to_string(),
            target.to_string(),
        ];
        // As config/grasp.toml: left trackers on core 1, away from the source.
        let core = Some(((i + 1) % 2) as u8);
        procs.push(p(name, "sg-tracker", with_quiet(args), core));
    }
    let args = vec!["--config".to_string(), c("reconstructor.toml")];
    procs.push(p(
        "reconstructor",
        "sg-reconstructor",
        with_quiet(args),
        Some(1),
    ));
    let args = vec!["--config".to_string(), c("servo.toml")];
    procs.push(p("servo", "sg-servo", with_quiet(args), Some(1)));
    let args = vec![
        "bench-observe".to_string(),
        "--pairs".to_string(),
        total.to_string(),
        "--warmup".to_string(),
        a.warmup.to_string(),
        "--idle-ms".to_string(),
        "4000".to_string(),
        "--out".to_string(),
        out.display().to_string(),
    ];
    procs.push(Proc {
        ends_run: true,
        restart_never: true,
        ..p("observer", "grasp", args, None)
    });
    Ok(procs)
}

/// The run config of round `k`, as a TOML document.
fn run_config(a: &PipelineArgs, rate: f64, k: usize, dir: &Path, out: &Path) -> Result<String> {
    let mut bus = toml::Table::new();
    bus.insert(
        "iceoryx_config".into(),
        dir.join("iceoryx2.toml").display().to_string().into(),
    );
    bus.insert(
        "prefix".into(),
        format!("sgbench{}x{k}_", std::process::id()).into(),
    );
    let total = a.frames + a.warmup;
    let mut sup = toml::Table::new();
    let run_for = (total as f64 / if rate > 0.0 { rate } else { 30.0 } + 90.0).ceil();
    sup.insert("run_for_s".into(), run_for.into());
    if let Some(ms) = a.liveness_timeout_ms {
        let ms = i64::try_from(ms).context("--liveness-timeout-ms")?;
        sup.insert("liveness_timeout_ms".into(), ms.into());
    }
    let pin = !a.no_pin;
    let procs: Vec<toml::Value> = processes(a, rate, dir, out)?
        .iter()
        // The observer measures; it does not get the pipeline's priority.
        .map(|p| {
            let rt = a.rt_priority.filter(|_| p.name != "observer");
            toml::Value::Table(p.table(pin, rt))
        })
        .collect();
    let mut doc = toml::Table::new();
    doc.insert("bus".into(), toml::Value::Table(bus));
    doc.insert("supervisor".into(), toml::Value::Table(sup));
    doc.insert("process".into(), toml::Value::Array(procs));
    Ok(toml::to_string(&doc)?)
}

pub(crate) fn run_multi(a: &PipelineArgs, rate: f64, k: usize, scratch: &Path) -> Result<Measured> {
    let dir = abs(&a.config_dir)?;
    let out = scratch.join(format!("observer-{k}.json"));
    let _ = std::fs::remove_file(&out);
    let text = run_config(a, rate, k, &dir, &out)?;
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
