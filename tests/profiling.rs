//! The bench tools on a live system: `grasp profile` while a replay runs, the merged
//! trace of `grasp run --trace`, and `grasp bench pipeline` end to end (both ways).
#![allow(clippy::unwrap_used)]

use stereograsp_tests::*;

/// Both tests run a whole pipeline and measure it: on a 2-core machine they must not
/// run at the same time, or each measures the other's load.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn exclusive() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

#[test]
fn profile_and_trace_see_every_stage_of_a_replayed_run() {
    let _one = exclusive();
    let d = Domain::new("prof");
    let rec = d.record_sim(2);
    let cfg = d.repo_run_config("replay.toml", |t| t);
    let trace = d.dir.join("trace.json");
    let rec_var = format!("recording={}", rec.display());
    // Four passes over the recording: long enough for a 2 s profile window.
    let mut run = Run::grasp([
        std::ffi::OsStr::new("run"),
        cfg.as_os_str(),
        "--var".as_ref(),
        rec_var.as_ref(),
        "--var".as_ref(),
        "repeat=4".as_ref(),
        "--trace".as_ref(),
        trace.as_os_str(),
    ]);
    // Wait until pairs flow (five head states seen), then profile for 2 s.
    let (st, out, err) = d.grasp(&["echo", "head/state", "--count", "5"]);
    assert!(st.success(), "{out}\n{err}");
    let json = d.dir.join("profile.json");
    let svg = d.dir.join("profile.svg");
    let (st, out, err) = d.grasp(&[
        "profile",
        "--duration",
        "2",
        "--json",
        json.to_str().unwrap(),
        "--svg",
        svg.to_str().unwrap(),
    ]);
    assert!(st.success(), "{out}\n{err}");
    assert!(out.contains("capture_to_arm_command"), "{out}");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert!(v["frames"].as_u64().unwrap() >= 20, "2 s at 30 Hz: {v}");
    let e2e = &v["latency"]["capture_to_arm_command"];
    assert!(e2e["p50_ms"].as_f64().unwrap() > 0.0, "{e2e}");
    assert!(e2e["p99_ms"].as_f64().unwrap() >= e2e["p50_ms"].as_f64().unwrap());
    // Every stage stamps when its input was in hand, so each hop splits into its
    // hand-over and the next stage's work, and the two parts fit inside the hop.
    for (hand_over, work, whole) in [
        (
            "camera_to_tracker_input",
            "tracker_work",
            "camera_to_tracker",
        ),
        (
            "tracker_to_reconstructor_input",
            "reconstructor_work",
            "tracker_to_reconstructor",
        ),
        (
            "reconstructor_to_servo_input",
            "servo_work",
            "reconstructor_to_servo",
        ),
    ] {
        let l = &v["latency"];
        let n = |s: &str| l[s]["count"].as_u64().unwrap_or(0);
        assert!(n(hand_over) > 0 && n(work) > 0, "{hand_over} / {work}: {l}");
        // Poses with a side missing and watchdog commands count on the whole hop only.
        assert!(
            n(hand_over) == n(work) && n(hand_over) <= n(whole) && 2 * n(hand_over) >= n(whole),
            "{hand_over}: {l}"
        );
        let p50 = |s: &str| l[s]["p50_ms"].as_f64().unwrap();
        assert!(
            p50(work) <= l[whole]["max_ms"].as_f64().unwrap() && p50(hand_over) > 0.0,
            "{hand_over} / {work} / {whole}: {l}"
        );
    }
    let nodes: Vec<&str> = v["processes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["node"].as_str().unwrap())
        .collect();
    for n in [
        "tracker-left-object",
        "tracker-right-hand",
        "reconstructor",
        "servo",
    ] {
        assert!(nodes.contains(&n), "{n} missing from {nodes:?}");
    }
    assert!(std::fs::read_to_string(&svg).unwrap().starts_with("<svg"));

    let status = run.wait(std::time::Duration::from_secs(120));
    assert!(status.success(), "{}", run.output());
    let t: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&trace).unwrap()).unwrap();
    let events = t["traceEvents"].as_array().unwrap();
    let names: std::collections::HashMap<i64, String> = events
        .iter()
        .filter(|e| e["ph"] == "M")
        .map(|e| {
            (
                e["pid"].as_i64().unwrap(),
                e["args"]["name"].as_str().unwrap().to_string(),
            )
        })
        .collect();
    // The complete ("X") events of one span name in one process's track.
    let spans = |process: &str, span: &str| -> Vec<&serde_json::Value> {
        events
            .iter()
            .filter(|e| e["ph"] == "X" && e["name"] == span)
            .filter(|e| {
                names
                    .get(&e["pid"].as_i64().unwrap())
                    .is_some_and(|n| n == process)
            })
            .collect()
    };
    let count = |process: &str, span: &str| spans(process, span).len();
    for tracker in [
        "tracker-left-object",
        "tracker-right-object",
        "tracker-left-hand",
        "tracker-right-hand",
    ] {
        assert!(
            count(tracker, "track") >= 20,
            "{tracker}: {:?}",
            names.values()
        );
    }
    assert!(count("reconstructor", "reconstruct") >= 20);
    assert!(count("servo", "servo_step") >= 20);
    assert!(count("replay", "replay_publish") >= 40);
    // One clock: a tracker's span for a frame starts after the replay published it.
    let first = |process: &str, span: &str| {
        spans(process, span)
            .iter()
            .map(|e| e["ts"].as_f64().unwrap())
            .fold(f64::INFINITY, f64::min)
    };
    assert!(first("tracker-left-object", "track") > first("replay", "replay_publish"));
}

#[test]
fn bench_pipeline_measures_processes_against_one_process() {
    let _one = exclusive();
    let d = Domain::new("bench");
    let rec = d.record_sim(2);
    let json = d.dir.join("pipeline.json");
    let out = std::process::Command::new(bin("grasp"))
        .args([
            "bench",
            "pipeline",
            "--frames",
            "40",
            "--warmup",
            "5",
            "--rates",
            "30,max",
            "--rounds",
            "2",
            "--recording",
        ])
        .arg(&rec)
        .arg("--config-dir")
        .arg(repo_root().join("config"))
        .arg("--json")
        .arg(&json)
        .output()
        .unwrap();
    let log = format!(
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "{log}");
    assert!(log.contains("ratio capture->command"), "{log}");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let runs = v["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 2);
    for r in runs {
        for side in ["multi_process", "one_process"] {
            let m = &r[side];
            let pairs = m["pairs"].as_u64().unwrap();
            assert!(pairs >= 30, "{side} at {}: {pairs} pairs", r["rate_hz"]);
            let e2e = m["latency"]["spans"]
                .as_array()
                .unwrap()
                .iter()
                .find(|s| s[0] == "capture_to_arm_command")
                .unwrap()[1]
                .clone();
            // Pairs whose hand pose was lost send a pose target, not a velocity
            // command: most, not all, pairs have a latency.
            assert!(e2e["count"].as_u64().unwrap() >= pairs / 2, "{side}: {e2e}");
            assert!(e2e["p50_ms"].as_f64().unwrap() > 0.0);
        }
        // The ratio is that of the medians over the rounds (two: their means).
        let rounds = r["rounds"].as_array().unwrap();
        assert_eq!(rounds.len(), 2, "{r}");
        let mean = |k: &str| rounds.iter().map(|x| x[k].as_f64().unwrap()).sum::<f64>() / 2.0;
        let want = mean("processes_p50_ms") / mean("one_process_p50_ms");
        let got = r["ratio_p50"].as_f64().unwrap();
        assert!(
            got > 0.0 && (got - want).abs() < 1e-9 * want,
            "{got} vs {want}: {r}"
        );
    }
    // Paced by its consumers, the pipeline goes faster than the 30 Hz camera and, one
    // pair in flight at a time, cannot skip a frame.
    let max = &runs[1]["multi_process"];
    assert!(max["sustained_hz"].as_f64().unwrap() > 30.0, "{max}");
    let skipped: u64 = max["drops"]["tracker_skipped"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_u64().unwrap())
        .sum();
    // The bench's log names what the processes saw (a consumer that timed out, a
    // restart): the figures alone do not say why a pair went missing.
    assert_eq!(skipped, 0, "{max}\n{log}");
    assert_eq!(max["drops"]["without_servo_step"], 0, "{max}\n{log}");
}

/// Ctrl-C during the processes' run ends the whole bench with an error: ending that run
/// only would let the bench go on to the baseline and report the cut-short run's
/// figures as a result.
#[test]
fn an_interrupted_bench_stops_and_reports_no_figures() {
    let _one = exclusive();
    let d = Domain::new("bint");
    let rec = d.record_sim(2);
    let json = d.dir.join("pipeline.json");
    let cfg_dir = repo_root().join("config");
    let mut run = Run::grasp([
        std::ffi::OsStr::new("bench"),
        "pipeline".as_ref(),
        "--frames".as_ref(),
        "600".as_ref(),
        "--rates".as_ref(),
        "30".as_ref(),
        "--recording".as_ref(),
        rec.as_os_str(),
        "--config-dir".as_ref(),
        cfg_dir.as_os_str(),
        "--json".as_ref(),
        json.as_os_str(),
    ]);
    run.wait_line(
        "started observer pid",
        0,
        std::time::Duration::from_secs(60),
    );
    // Pairs flow: the servo of the first round's domain has stepped three times.
    let prefix = format!("sgbench{}x0_", run.child.id());
    let cfg = cfg_dir.join("iceoryx2.toml");
    let cfg = cfg.display().to_string();
    let mut echo = Run::grasp(
        "echo stereograsp/servo/status --count 3 --iceoryx-config"
            .split(' ')
            .chain([cfg.as_str(), "--bus-prefix", &prefix]),
    );
    assert!(
        echo.wait(std::time::Duration::from_secs(60)).success(),
        "{}\n{}",
        echo.output(),
        run.output()
    );
    run.signal(libc::SIGINT);
    let status = run.wait(std::time::Duration::from_secs(30));
    let out = run.output();
    assert!(!status.success(), "{out}");
    assert!(out.contains("interrupted by signal 2"), "{out}");
    assert!(
        !out.contains("one process (round"),
        "went on to the baseline:\n{out}"
    );
    assert!(!json.exists(), "figures written for a cut-short bench");
}
