//! The command: rounds per rate, the table and the JSON report.

use anyhow::{Context, Result, bail};
use profile::Span;
use serde::Serialize;

use super::*;

#[derive(Serialize)]
pub(crate) struct RateResult {
    rate_hz: f64,
    /// The round whose processes' p50 is the median of the rounds (the upper of the two
    /// middle ones for an even count; the only one with `--rounds 1`), with the
    /// baseline measured right after it.
    multi_process: Measured,
    one_process: Option<Measured>,
    /// multi / one, capture → command: the ratio of the medians over the rounds.
    ratio_p50: Option<f64>,
    ratio_p99: Option<f64>,
    /// Every round's capture → command p50 and p99 (ms): processes, then the baseline.
    rounds: Vec<RoundFigures>,
    /// No drops in any round (processes, baseline).
    zero_drops_every_round: (bool, Option<bool>),
    /// Every round reached 97 % of the rate (always true for `max`).
    kept_up_every_round: (bool, Option<bool>),
}

#[derive(Debug, Serialize)]
pub(crate) struct RoundFigures {
    processes_p50_ms: f64,
    processes_p99_ms: f64,
    one_process_p50_ms: Option<f64>,
    one_process_p99_ms: Option<f64>,
    processes_drops: u64,
    one_process_drops: Option<u64>,
    /// The probe's late wake-ups (the host's stalls) during each side's run.
    processes_host_stalls: u64,
    one_process_host_stalls: Option<u64>,
}

pub(crate) fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => v[n / 2],
        n => (v[n / 2 - 1] + v[n / 2]) / 2.0,
    }
}

pub(crate) fn p(m: &Measured, s: Span) -> (f64, f64) {
    m.latency
        .get(s)
        .map_or((f64::NAN, f64::NAN), |x| (x.p50_ms, x.p99_ms))
}

/// Where a side's time goes, hop by hop: p50 of each hand-over and of each stage's
/// work (see [`Span::SPLIT`]), on one line.
pub(crate) fn split_row(label: &str, m: &Measured) {
    let cells: Vec<String> = Span::SPLIT
        .iter()
        .map(|&s| {
            m.latency
                .get(s)
                .map_or(format!("{:>9}", "-"), |x| format!("{:>9.3}", x.p50_ms))
        })
        .collect();
    println!("{:<20} {}", label, cells.join(" "));
}

/// A rate in the table's rate column: Hz, or `max` for a consumer-paced run.
pub(crate) fn column(rate: f64) -> String {
    if rate > 0.0 {
        format!("{rate:.0}")
    } else {
        "max".into()
    }
}

pub(crate) fn label(rate: f64) -> String {
    if rate > 0.0 {
        format!("{rate} Hz")
    } else {
        "max".into()
    }
}

pub(crate) fn row(label: &str, rate: f64, m: &Measured) {
    let (e50, e99) = p(m, Span::CaptureToCommand);
    let (c50, c99) = p(m, Span::CameraToCommand);
    println!(
        "{label:<13} {:>6} {:>8.1} {:>6} {:>7} {:>8.3} {:>8.3} {:>8.3} {:>8.3} {:>7.1} {:>7} {:>8.1}",
        if rate > 0.0 {
            format!("{rate:.0}")
        } else {
            "max".into()
        },
        m.sustained_hz,
        m.pairs,
        m.drops.total(),
        e50,
        e99,
        c50,
        c99,
        m.cpu_total_percent,
        m.host_stalls,
        m.host_worst_stall_ms
    );
}

/// The host tuning a run was made under, for the table's title.
pub(crate) fn tuning(a: &PipelineArgs) -> String {
    let mut t = vec![
        match (a.no_pin, a.pin_baseline) {
            (true, _) => "unpinned",
            (false, false) => "pinned (baseline unpinned)",
            (false, true) => "pinned, baseline too",
        }
        .to_string(),
    ];
    if let Some(p) = a.rt_priority {
        t.push(format!("SCHED_FIFO {p}"));
    }
    if let Some(us) = a.cpu_dma_latency {
        t.push(format!("cpu_dma_latency {us} µs"));
    }
    match a.liveness_timeout_ms {
        Some(0) => t.push("no heartbeats".to_string()),
        Some(ms) => t.push(format!("liveness timeout {ms} ms")),
        None => {}
    }
    // Another holder (a tuning daemon, a second bench) changes the figures too.
    if let Ok(limit) = supervisor::pmqos::current()
        && limit < supervisor::pmqos::NO_LIMIT_US
        && a.cpu_dma_latency.is_none_or(|us| limit < us)
    {
        t.push(format!("kernel's wake-up limit {limit} µs"));
    }
    format!("; {}", t.join(", "))
}

pub fn run(a: &PipelineArgs) -> Result<()> {
    let rates = check(a)?;
    // Held until the bench returns, so the processes and the baseline run under it alike.
    let _latency = match a.cpu_dma_latency {
        Some(us) => Some(supervisor::pmqos::hold(us).context("--cpu-dma-latency")?),
        None => None,
    };
    // Removed when the bench ends, however it ends.
    let scratch_dir = tempfile::Builder::new()
        .prefix("stereograsp-bench-")
        .tempdir()
        .context("cannot create the bench's scratch folder")?;
    let scratch = scratch_dir.path().to_path_buf();
    let mut base_source = baseline_source(a)?;
    let mut results = Vec::new();
    for (k, &rate) in rates.iter().enumerate() {
        results.push(measure_rate(a, rate, k, &scratch, base_source.as_mut())?);
    }
    drop(scratch_dir);
    print_results(a, &results);
    let max_multi = best_rate(&results, |r| {
        Some(&r.multi_process).filter(|_| r.zero_drops_every_round.0 && r.kept_up_every_round.0)
    });
    let max_one = best_rate(&results, |r| {
        r.one_process.as_ref().filter(|_| {
            r.zero_drops_every_round.1 == Some(true) && r.kept_up_every_round.1 == Some(true)
        })
    });
    print_drops(&results, max_multi, max_one);
    if let Some(path) = &a.json {
        let v = serde_json::json!({
            "source": a.source.name(),
            "frames": a.frames,
            "warmup": a.warmup,
            "pinned": !a.no_pin,
            "baseline_pinned": a.pin_baseline,
            "rounds": a.rounds,
            "rt_priority": a.rt_priority,
            "cpu_dma_latency_us": a.cpu_dma_latency,
            "liveness_timeout_ms": a.liveness_timeout_ms,
            "kernel_wake_latency_limit_us": supervisor::pmqos::current().ok(),
            "runs": results,
            "max_zero_drop_rate_hz": { "multi_process": max_multi, "one_process": max_one },
        });
        std::fs::write(path, serde_json::to_string_pretty(&v)?)
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    if let Some(path) = &a.svg {
        let mut series = Vec::new();
        for r in &results {
            let pick = |m: &Measured| {
                m.curves
                    .iter()
                    .find(|(n, _)| n == Span::CaptureToCommand.name())
                    .map(|c| c.1.clone())
                    .unwrap_or_default()
            };
            series.push((
                format!("processes {} Hz", r.rate_hz),
                pick(&r.multi_process),
            ));
            if let Some(o) = &r.one_process {
                series.push((format!("one process {} Hz", r.rate_hz), pick(o)));
            }
        }
        std::fs::write(
            path,
            profile::svg::percentile_plot(
                &format!("capture -> arm command, source {}", a.source),
                &series,
            ),
        )
        .with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(())
}

/// The arguments checked before anything runs; the rates to measure (0 stands for `max`).
fn check(a: &PipelineArgs) -> Result<Vec<f64>> {
    if a.frames < 10 {
        bail!("--frames = {}: at least 10 pairs", a.frames);
    }
    let mut rates = Vec::new();
    for r in &a.rates {
        let v = match r.trim() {
            "max" if a.source == Source::Replay => 0.0,
            "max" => {
                bail!("--rates max needs --source replay (a camera cannot wait for its consumers)")
            }
            t => match t.parse::<f64>() {
                Ok(v) if v.is_finite() && v > 0.0 && v <= 1000.0 => v,
                _ => bail!("--rates {t:?}: each must be a rate in (0, 1000] Hz or max"),
            },
        };
        rates.push(v);
    }
    if rates.is_empty() {
        bail!("--rates: give at least one rate");
    }
    if a.source == Source::Replay && !a.recording.is_file() {
        bail!(
            "--recording {}: no such file (record one with: grasp run config/record-sim.toml)",
            a.recording.display()
        );
    }
    Ok(rates)
}

/// What the baseline replays or renders; none with `--no-baseline`.
fn baseline_source(a: &PipelineArgs) -> Result<Option<BaseSource>> {
    Ok(if a.no_baseline {
        None
    } else if a.source == Source::Replay {
        let pairs = recording::reader::load_pairs(&a.recording)?;
        if pairs.is_empty() {
            bail!(
                "{}: no stereo pairs in the recording",
                a.recording.display()
            );
        }
        Some(BaseSource::Pairs(pairs))
    } else {
        Some(BaseSource::Sim(Box::new(SimSource::open(&abs(
            &a.config_dir
        )?)?)))
    })
}

/// One rate: `--rounds` rounds of the processes, each followed by the baseline, and the
/// figures over the rounds.
fn measure_rate(
    a: &PipelineArgs,
    rate: f64,
    k: usize,
    scratch: &std::path::Path,
    mut base_source: Option<&mut BaseSource>,
) -> Result<RateResult> {
    let mut runs = Vec::new();
    for round in 0..a.rounds {
        supervisor::log(format!(
            "bench pipeline: {} at {}, {} pairs, multi-process (round {} of {})",
            a.source,
            label(rate),
            a.frames,
            round + 1,
            a.rounds
        ));
        let multi = run_multi(a, rate, k * a.rounds as usize + round as usize, scratch)?;
        let one = match base_source.as_deref_mut() {
            Some(s) => {
                supervisor::log(format!(
                    "bench pipeline: {} at {}, one process (round {} of {})",
                    a.source,
                    label(rate),
                    round + 1,
                    a.rounds
                ));
                Some(run_baseline(a, rate, s)?)
            }
            None => None,
        };
        runs.push((multi, one));
    }
    let figures: Vec<RoundFigures> = runs
        .iter()
        .map(|(m, o)| {
            let (m50, m99) = p(m, Span::CaptureToCommand);
            let op = o.as_ref().map(|o| p(o, Span::CaptureToCommand));
            RoundFigures {
                processes_p50_ms: m50,
                processes_p99_ms: m99,
                one_process_p50_ms: op.map(|x| x.0),
                one_process_p99_ms: op.map(|x| x.1),
                processes_drops: m.drops.total(),
                one_process_drops: o.as_ref().map(|o| o.drops.total()),
                processes_host_stalls: m.host_stalls,
                one_process_host_stalls: o.as_ref().map(|o| o.host_stalls),
            }
        })
        .collect();
    let med = |f: fn(&RoundFigures) -> Option<f64>| -> Option<f64> {
        let v: Option<Vec<f64>> = figures.iter().map(f).collect();
        v.map(median)
    };
    let ratio = |mq: fn(&RoundFigures) -> Option<f64>, oq: fn(&RoundFigures) -> Option<f64>| {
        Some(med(mq)? / med(oq)?)
    };
    let ratio_p50 = ratio(|f| Some(f.processes_p50_ms), |f| f.one_process_p50_ms);
    let ratio_p99 = ratio(|f| Some(f.processes_p99_ms), |f| f.one_process_p99_ms);
    let zero_drops_every_round = (
        runs.iter().all(|r| r.0.zero_drops),
        runs.iter()
            .map(|r| r.1.as_ref().map(|o| o.zero_drops))
            .collect::<Option<Vec<bool>>>()
            .map(|v| v.iter().all(|&z| z)),
    );
    let kept_up = |m: &Measured| rate == 0.0 || m.sustained_hz >= 0.97 * rate;
    let kept_up_every_round = (
        runs.iter().all(|r| kept_up(&r.0)),
        runs.iter()
            .map(|r| r.1.as_ref().map(&kept_up))
            .collect::<Option<Vec<bool>>>()
            .map(|v| v.iter().all(|&z| z)),
    );
    // The representative round: the processes' median p50.
    let mut order: Vec<usize> = (0..runs.len()).collect();
    order.sort_by(|&i, &j| {
        figures[i]
            .processes_p50_ms
            .total_cmp(&figures[j].processes_p50_ms)
    });
    let (multi, one) = runs.swap_remove(order[order.len() / 2]);
    Ok(RateResult {
        rate_hz: rate,
        ratio_p50,
        ratio_p99,
        multi_process: multi,
        one_process: one,
        rounds: figures,
        zero_drops_every_round,
        kept_up_every_round,
    })
}

/// The figures of every rate, as a table.
fn print_results(a: &PipelineArgs, results: &[RateResult]) {
    println!(
        "== bench pipeline: source {}, {} pairs per run after {} warm-up (ms; cpu % of one core, all processes){}",
        a.source,
        a.frames,
        a.warmup,
        tuning(a)
    );
    println!(
        "{:<13} {:>6} {:>8} {:>6} {:>7} {:>8} {:>8} {:>8} {:>8} {:>7} {:>7} {:>8}",
        "",
        "rate",
        "got Hz",
        "pairs",
        "drops",
        "e2e p50",
        "e2e p99",
        "pipe p50",
        "pipe p99",
        "cpu %",
        "stalls",
        "worst ms"
    );
    for r in results {
        row("processes", r.rate_hz, &r.multi_process);
        if let Some(o) = &r.one_process {
            row("one process", r.rate_hz, o);
            println!(
                "{:<13} {:>6} ratio capture->command p50 {:.2}x, p99 {:.2}x{}",
                "",
                column(r.rate_hz),
                r.ratio_p50.unwrap_or(f64::NAN),
                r.ratio_p99.unwrap_or(f64::NAN),
                if r.rounds.len() > 1 {
                    " (medians of the rounds)"
                } else {
                    ""
                }
            );
        }
        if r.rounds.len() > 1 {
            let list = |f: &dyn Fn(&RoundFigures) -> Option<f64>| {
                r.rounds
                    .iter()
                    .map(|x| f(x).map_or("-".into(), |v| format!("{v:.3}")))
                    .collect::<Vec<String>>()
                    .join(" ")
            };
            type Pick = fn(&RoundFigures) -> Option<f64>;
            let quantiles: [(&str, Pick, Pick); 2] = [
                (
                    "p50",
                    |x| Some(x.processes_p50_ms),
                    |x| x.one_process_p50_ms,
                ),
                (
                    "p99",
                    |x| Some(x.processes_p99_ms),
                    |x| x.one_process_p99_ms,
                ),
            ];
            for (q, multi, one) in quantiles {
                println!(
                    "{:<13} {:>6} rounds e2e {q}: processes {}; one process {}",
                    "",
                    column(r.rate_hz),
                    list(&multi),
                    list(&one)
                );
            }
        }
        // Transport against compute: each hop's hand-over (publish, wake-up, receive)
        // and each stage's work, so a gap between the sides shows where it is.
        println!(
            "{:<13} {:>6} p50 by hop (ms), {}: hand-over to tracker | tracker work | to reconstructor | reconstructor work | to servo | servo work",
            "",
            column(r.rate_hz),
            if r.rounds.len() > 1 {
                "median round"
            } else {
                "this run"
            }
        );
        split_row("  processes", &r.multi_process);
        if let Some(o) = &r.one_process {
            split_row("  one process", o);
        }
    }
}

/// The highest rate at which `f` answers (a side with no drops and the rate kept in
/// every round); `max` runs reach whatever rate the consumers allow: the median round's
/// rate counts.
fn best_rate(results: &[RateResult], f: impl Fn(&RateResult) -> Option<&Measured>) -> Option<f64> {
    results
        .iter()
        .filter_map(|r| {
            let m = f(r)?;
            Some(if r.rate_hz > 0.0 {
                r.rate_hz
            } else {
                m.sustained_hz
            })
        })
        .fold(None, |acc: Option<f64>, v| {
            Some(acc.map_or(v, |a| a.max(v)))
        })
}

/// The highest zero-drop rates, and where the drops were.
fn print_drops(results: &[RateResult], max_multi: Option<f64>, max_one: Option<f64>) {
    println!(
        "highest rate with zero drops: processes {}, one process {}",
        max_multi.map_or("none".into(), |v| format!("{v:.0} Hz")),
        max_one.map_or("none".into(), |v| format!("{v:.0} Hz"))
    );
    for r in results {
        if r.rounds.len() > 1 && !r.zero_drops_every_round.0 {
            println!(
                "drops at {} (processes) per round: {:?}",
                label(r.rate_hz),
                r.rounds
                    .iter()
                    .map(|x| x.processes_drops)
                    .collect::<Vec<_>>()
            );
        }
        let d = &r.multi_process.drops;
        if d.total() > 0 {
            println!(
                "drops at {} (processes): trackers skipped {:?}, poses missing {:?}, one-sided poses {}, pairs the servo never stepped on {}",
                label(r.rate_hz),
                d.tracker_skipped,
                d.pose_missing,
                d.pose_one_side,
                d.without_servo_step
            );
        }
    }
}
