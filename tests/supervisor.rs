//! The foundation under `grasp run`: real processes, real shared memory.
#![allow(clippy::unwrap_used)]

use std::time::Duration;
use stereograsp_tests::*;

const LONG: Duration = Duration::from_secs(30);

fn demo_pair(d: &Domain, pub_args: &str, sub_args: &str, sub_extra: &str) -> String {
    let report = d.dir.join("report.json");
    format!(
        r#"
[[process]]
name = "demo-sub"
binary = {sub:?}
args = [{sub_args} "--report", {report:?}]
restart = "on-failure"
backoff_ms = 100
{sub_extra}

[[process]]
name = "demo-pub"
binary = {pubb:?}
args = [{pub_args}]
restart = "on-failure"
backoff_ms = 100
"#,
        sub = bin("sg-demo-sub").display().to_string(),
        pubb = bin("sg-demo-pub").display().to_string(),
        report = report.display().to_string(),
    )
}

#[test]
fn frames_are_delivered_complete_in_order_and_intact() {
    let d = Domain::new("dl");
    let cfg = d.run_config(
        "run.toml",
        "stop_timeout_ms = 3000",
        &demo_pair(
            &d,
            r#""--rate-hz", "50", "--count", "150", "--wait-subscribers", "1""#,
            r#""--until-seq", "149","#,
            "ends_run = true",
        ),
    );
    let mut run = Run::start(&cfg);
    let status = run.wait(Duration::from_secs(60));
    assert!(status.success(), "grasp run failed:\n{}", run.output());
    let r = wait_report(&d.dir.join("report.json"), LONG, |v| v["last_seq"] == 149);
    assert_eq!(r["received"], 150, "{r}");
    assert_eq!(r["missing"], 0, "{r}");
    assert_eq!(r["out_of_order"], 0, "{r}");
    assert_eq!(r["corrupt"], 0, "{r}");
    assert_eq!(r["epochs"], 1, "{r}");
    assert!(d.shm_files().is_empty(), "left behind: {:?}", d.shm_files());
}

#[test]
fn a_killed_child_is_restarted_and_the_stream_resumes() {
    let d = Domain::new("rs");
    let cfg = d.run_config(
        "run.toml",
        "",
        &demo_pair(&d, r#""--rate-hz", "50""#, "", ""),
    );
    let report = d.dir.join("report.json");
    let mut run = Run::start(&cfg);
    let pub1 = run.started_pid("demo-pub", 0);
    wait_report(&report, LONG, |v| v["received"].as_u64() >= Some(20));

    kill9(pub1);
    run.wait_line("demo-pub exited (killed by signal 9)", 0, LONG);
    let pub2 = run.started_pid("demo-pub", 1);
    assert_ne!(pub1, pub2);
    let r = wait_report(&report, LONG, |v| {
        v["epochs"].as_u64() >= Some(2) && v["received_this_epoch"].as_u64() >= Some(20)
    });
    assert_eq!(r["corrupt"], 0, "{r}");
    assert_eq!(r["out_of_order"], 0, "{r}");

    // The subscriber too: the new one picks the stream up from the running publisher.
    let sub1 = run.started_pid("demo-sub", 0);
    kill9(sub1);
    let sub2 = run.started_pid("demo-sub", 1);
    assert_ne!(sub1, sub2);
    let _ = std::fs::remove_file(&report);
    wait_report(&report, LONG, |v| v["received"].as_u64() >= Some(20));

    run.signal(libc::SIGINT);
    let status = run.wait(LONG);
    assert!(status.success(), "{}", run.output());
    assert!(run.output().contains("stop 1/3: cooperative stop"));
    for pid in [pub2, sub2] {
        assert!(!alive(pid), "child {pid} outlived the supervisor");
    }
    // A killed child's files are cleaned when the run ends.
    assert!(d.shm_files().is_empty(), "left behind: {:?}", d.shm_files());
}

/// A running demo pair that has delivered a few frames: (domain, run, pub pid, sub pid).
fn streaming_pair(tag: &str) -> (Domain, Run, i32, i32) {
    streaming_pair_with(tag, "", &[])
}

/// As [`streaming_pair`], with these lines in the run config's `[supervisor]` and these
/// arguments after `grasp run CONFIG`.
fn streaming_pair_with(tag: &str, supervisor: &str, args: &[&str]) -> (Domain, Run, i32, i32) {
    let d = Domain::new(tag);
    let cfg = d.run_config(
        "run.toml",
        supervisor,
        &demo_pair(&d, r#""--rate-hz", "50""#, "", ""),
    );
    let run = Run::grasp(
        [std::ffi::OsStr::new("run"), cfg.as_os_str()]
            .into_iter()
            .chain(args.iter().map(std::ffi::OsStr::new)),
    );
    let p = run.started_pid("demo-pub", 0);
    let s = run.started_pid("demo-sub", 0);
    wait_report(&d.dir.join("report.json"), LONG, |v| {
        v["received"].as_u64() >= Some(10)
    });
    (d, run, p, s)
}

/// The next `grasp` command on the domain succeeds and leaves no file of it.
fn next_command_leaves_nothing(d: &Domain) {
    let (status, _, err) = d.grasp(&["topics"]);
    assert!(status.success(), "{err}");
    assert!(d.shm_files().is_empty(), "left behind: {:?}", d.shm_files());
}

#[test]
fn after_kill9_of_everything_the_next_grasp_command_leaves_nothing() {
    let (d, mut run, p, s) = streaming_pair("k9");
    // Children first, so none of them gets the chance to clean up; then the supervisor.
    kill9(p);
    kill9(s);
    kill9(run.child.id() as i32);
    let _ = run.wait(LONG);
    wait_gone(p, LONG);
    wait_gone(s, LONG);
    assert!(
        !d.shm_files().is_empty(),
        "kill -9 should have left files to clean"
    );
    next_command_leaves_nothing(&d);
}

/// Ctrl-Z and `fg`, a debugger or `strace -p` attaching: a stop and continue makes a
/// blocked wait fail with EINTR, which must not end a service as if it was told to
/// stop.
#[test]
fn a_stopped_and_continued_child_goes_on_where_it_was() {
    let (d, mut run, p, s) = streaming_pair("sc");
    let report = d.dir.join("report.json");
    for pid in [s, p] {
        // SAFETY: kill(2) on children of this test's supervisor.
        unsafe { libc::kill(pid, libc::SIGSTOP) };
    }
    // Stopped, not only signalled: a SIGCONT drops a SIGSTOP still pending.
    wait_stopped(s, LONG);
    wait_stopped(p, LONG);
    for pid in [p, s] {
        // SAFETY: as above.
        unsafe { libc::kill(pid, libc::SIGCONT) };
    }
    let before = wait_report(&report, LONG, |v| v["received"].as_u64() > Some(0))["received"]
        .as_u64()
        .unwrap();
    let r = wait_report(&report, LONG, |v| {
        v["received"].as_u64() >= Some(before + 20)
    });
    assert_eq!(
        r["epochs"], 1,
        "the subscriber saw a restart of the publisher: {r}"
    );
    assert_eq!(r["corrupt"], 0, "{r}");
    for pid in [p, s] {
        assert!(alive(pid), "{pid} ended after SIGCONT:\n{}", run.output());
    }
    assert!(!run.output().contains("exited"), "{}", run.output());
    run.signal(libc::SIGINT);
    assert!(run.wait(LONG).success(), "{}", run.output());
}

/// A child that hangs (SIGSTOP, never continued) sends no heartbeat; after
/// `liveness_timeout_ms` the supervisor kills it and restarts it, and the stream
/// resumes. The publisher, beating all along, is left alone.
#[test]
fn a_hung_child_is_killed_and_restarted() {
    let (d, mut run, publisher, sub1) =
        streaming_pair_with("hg", "liveness_timeout_ms = 1000", &[]);
    let report = d.dir.join("report.json");
    // SAFETY: kill(2) on a child of this test's supervisor.
    unsafe { libc::kill(sub1, libc::SIGSTOP) };
    let line = run.wait_line(&format!("demo-sub (pid {sub1}) is hung"), 0, LONG);
    assert!(line.contains("run.toml"), "names the config: {line}");
    run.wait_line(
        "demo-sub exited (killed by signal 9, killed as hung)",
        0,
        LONG,
    );
    let sub2 = run.started_pid("demo-sub", 1);
    assert_ne!(sub1, sub2);
    let _ = std::fs::remove_file(&report);
    let r = wait_report(&report, LONG, |v| v["received"].as_u64() >= Some(20));
    assert_eq!(r["corrupt"], 0, "{r}");
    assert!(alive(publisher), "{}", run.output());
    assert!(
        !run.output().contains("demo-pub exited"),
        "{}",
        run.output()
    );
    run.signal(libc::SIGINT);
    assert!(run.wait(LONG).success(), "{}", run.output());
    assert!(d.shm_files().is_empty(), "left behind: {:?}", d.shm_files());
}

/// A child stuck before its loop ever turns (a device that never opens, a deadlock in
/// its set-up) never beats, so the liveness timeout cannot judge it. Its start-up
/// timeout does: the supervisor kills it and starts it again, naming the key, and the
/// children that did start are left alone. The fixture is a shell that sleeps (the bus
/// arguments the supervisor appends become its unused positional parameters).
#[test]
fn a_child_stuck_in_its_start_up_is_killed_and_started_again() {
    let d = Domain::new("su");
    let stuck = r#"
[[process]]
name = "never-beats"
binary = "/bin/sh"
args = ["-c", "exec sleep 600", "sh"]
restart = "on-failure"
backoff_ms = 100
startup_timeout_ms = 1000
"#;
    let cfg = d.run_config(
        "run.toml",
        "liveness_timeout_ms = 1000\nstartup_timeout_ms = 5000",
        &format!("{}{stuck}", demo_pair(&d, r#""--rate-hz", "50""#, "", "")),
    );
    let mut run = Run::start(&cfg);
    let first = run.started_pid("never-beats", 0);
    let publisher = run.started_pid("demo-pub", 0);
    let line = run.wait_line(
        &format!("never-beats (pid {first}) is stuck starting"),
        0,
        LONG,
    );
    assert!(
        line.contains("run.toml") && line.contains("process[2].startup_timeout_ms = 1000"),
        "names the config and the key: {line}"
    );
    run.wait_line(
        "never-beats exited (killed by signal 9, killed as hung)",
        0,
        LONG,
    );
    let second = run.started_pid("never-beats", 1);
    assert_ne!(first, second);
    assert!(!alive(first));
    // Judged again on its own start, not on the first instance's.
    run.wait_line(
        &format!("never-beats (pid {second}) is stuck starting"),
        0,
        LONG,
    );
    let report = d.dir.join("report.json");
    let _ = std::fs::remove_file(&report);
    let r = wait_report(&report, LONG, |v| v["received"].as_u64() >= Some(20));
    assert_eq!(r["corrupt"], 0, "{r}");
    assert!(alive(publisher), "{}", run.output());
    let out = run.output();
    assert!(
        !out.contains("demo-pub exited") && !out.contains("demo-sub exited"),
        "{out}"
    );
    assert!(
        !out.contains("demo-sub (pid") && !out.contains("demo-pub (pid"),
        "{out}"
    );
    run.signal(libc::SIGINT);
    run.wait(LONG);
}

/// Ctrl-Z on `grasp run` stops the supervisor alone (each child has its own process
/// group); its children go on beating. Continued, it must not take the beats it has not
/// read yet for silence and kill every child.
#[test]
fn a_supervisor_stopped_longer_than_the_liveness_timeout_kills_no_child() {
    let (_d, mut run, p, s) = streaming_pair_with("ss", "liveness_timeout_ms = 1000", &[]);
    // A starved supervisor says so too: only a line after this stop counts.
    let gaps = run
        .output()
        .lines()
        .filter(|l| l.contains("beats read again after a"))
        .count();
    run.signal(libc::SIGSTOP);
    wait_stopped(run.child.id() as i32, LONG);
    // Stopped for longer than the liveness timeout, the children beating meanwhile.
    std::thread::sleep(Duration::from_millis(2500));
    run.signal(libc::SIGCONT);
    // The supervisor read the beats again and judged the children on them.
    run.wait_line("beats read again after a", gaps, LONG);
    let out = run.output();
    assert!(!out.contains("is hung"), "{out}");
    assert!(!out.contains("exited"), "{out}");
    assert!(alive(p) && alive(s), "{out}");
    run.signal(libc::SIGINT);
    assert!(run.wait(LONG).success(), "{}", run.output());
}

/// With liveness off (a debugger holding a process at a breakpoint) a stopped child is
/// left stopped, however long. Turned off by `grasp run --liveness-timeout-ms 0` over
/// a config that has it on: no config to edit for a debugging session.
#[test]
fn with_liveness_off_a_stopped_child_is_left_alone() {
    let (d, mut run, _, sub) = streaming_pair_with(
        "lo",
        "liveness_timeout_ms = 1000",
        &["--liveness-timeout-ms", "0"],
    );
    let report = d.dir.join("report.json");
    // SAFETY: kill(2) on a child of this test's supervisor.
    unsafe { libc::kill(sub, libc::SIGSTOP) };
    wait_stopped(sub, LONG);
    // Stopped past the shortest timeout a config may set, with room to spare.
    std::thread::sleep(Duration::from_millis(2500));
    // SAFETY: as above.
    unsafe { libc::kill(sub, libc::SIGCONT) };
    let _ = std::fs::remove_file(&report);
    wait_report(&report, LONG, |v| v["received"].as_u64() >= Some(10));
    let out = run.output();
    assert!(!out.contains("is hung"), "{out}");
    assert!(!out.contains("demo-sub exited"), "{out}");
    assert!(alive(sub), "{out}");
    run.signal(libc::SIGINT);
    assert!(run.wait(LONG).success(), "{}", run.output());
}

#[test]
fn children_stop_when_the_supervisor_is_killed() {
    let (d, mut run, p, s) = streaming_pair("ps");
    kill9(run.child.id() as i32);
    let _ = run.wait(LONG);
    // PR_SET_PDEATHSIG: the kernel sends SIGTERM; they leave their loops cleanly.
    wait_gone(p, LONG);
    wait_gone(s, LONG);
    next_command_leaves_nothing(&d);
}

#[test]
fn hz_reports_the_configured_rate() {
    let d = Domain::new("hz");
    let cfg = d.run_config(
        "run.toml",
        "",
        &demo_pair(&d, r#""--rate-hz", "30""#, "", ""),
    );
    let _run = Run::start(&cfg);
    wait_report(&d.dir.join("report.json"), LONG, |v| {
        v["received"].as_u64() >= Some(5)
    });
    let (status, out, err) = d.grasp(&["hz", "demo/frames", "--duration", "4"]);
    assert!(status.success(), "{err}");
    let rate = hz_median_window_rate(&out);
    assert!((rate - 30.0).abs() < 3.0, "{rate} Hz\n{out}");
    let (status, out, _) = d.grasp(&["topics"]);
    assert!(status.success());
    assert!(out.contains("stereograsp/demo/frames"), "{out}");
    assert!(out.contains("publishers:  demo-pub"), "{out}");
    assert!(out.contains("demo-sub"), "{out}");
}

fn refused(d: &Domain, processes: &str, supervisor: &str, expect: &[&str]) {
    let cfg = d.run_config("bad.toml", supervisor, processes);
    let mut run = Run::start(&cfg);
    let status = run.wait(LONG);
    let out = run.output();
    assert!(!status.success(), "accepted a bad config:\n{out}");
    assert!(
        out.contains("bad.toml"),
        "error does not name the file:\n{out}"
    );
    for e in expect {
        assert!(out.contains(e), "error does not mention {e:?}:\n{out}");
    }
    assert!(!out.contains("] started "), "something started:\n{out}");
    assert!(d.shm_files().is_empty());
}

#[test]
fn bad_configs_are_refused_before_anything_starts() {
    let d = Domain::new("bc");
    let sub = bin("sg-demo-sub").display().to_string();
    let ok = format!("[[process]]\nname = \"a\"\nbinary = {sub:?}\n");
    refused(&d, &format!("{ok}cores = 1\n"), "", &["cores"]);
    refused(&d, &format!("{ok}core = \"zero\"\n"), "", &["core"]);
    refused(
        &d,
        "[[process]]\nname = \"a\"\nbinary = \"sg-no-such-binary\"\n",
        "",
        &["process[0].binary", "sg-no-such-binary"],
    );
    refused(
        &d,
        &format!("{ok}core = 4096\n"),
        "",
        &["process[0].core = 4096"],
    );
    refused(&d, &ok, "stop_timeout = 3", &["stop_timeout"]);
}

#[test]
fn a_cpu_latency_request_is_held_while_the_children_run_or_refused_before_they_start() {
    let d = Domain::new("ql");
    let seen = d.dir.join("latency.txt");
    // The child reads the limit the kernel applies while it runs.
    let procs = format!(
        "[[process]]\nname = \"probe\"\nbinary = \"/bin/sh\"\nargs = [\"-c\", \"od -An -td4 /dev/cpu_dma_latency > {}\"]\nrestart = \"never\"\nends_run = true\n",
        seen.display()
    );
    let cfg = d.run_config("run.toml", "cpu_dma_latency_us = 3", &procs);
    let mut run = Run::start(&cfg);
    let status = run.wait(LONG);
    let out = run.output();
    let writable = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/cpu_dma_latency")
        .is_ok();
    if writable {
        assert!(status.success(), "{out}");
        let v: i64 = std::fs::read_to_string(&seen)
            .unwrap()
            .trim()
            .parse()
            .unwrap();
        assert!(v <= 3, "limit while running: {v} µs\n{out}");
        assert!(out.contains("holding CPU wake-up latency at 3 µs"), "{out}");
    } else {
        // Without the rights: refused by name, and nothing ran.
        assert!(!status.success(), "{out}");
        assert!(out.contains("supervisor.cpu_dma_latency_us = 3"), "{out}");
        assert!(!seen.exists(), "the child ran:\n{out}");
    }
}

#[test]
fn a_tool_watching_before_the_run_starts_is_not_another_run() {
    let d = Domain::new("tw");
    // `grasp echo` first, as in a second terminal, then the run on the same domain.
    let mut args = vec![
        "echo".to_string(),
        "demo/frames".into(),
        "--count".into(),
        "3".into(),
    ];
    args.extend(d.bus_args());
    let mut echo = Run::grasp(&args);
    // Its node is on the bus before the run starts.
    d.wait_node("grasp-echo-", LONG);
    let cfg = d.run_config(
        "run.toml",
        "",
        &demo_pair(&d, r#""--rate-hz", "30""#, "", ""),
    );
    let run = Run::start(&cfg);
    run.started_pid("demo-pub", 0);
    let status = echo.wait(LONG);
    assert!(
        status.success(),
        "echo: {}\nrun:\n{}",
        echo.output(),
        run.output()
    );
    let frames = echo.output();
    assert_eq!(
        frames.lines().filter(|l| l.contains("payload=")).count(),
        3,
        "{frames}"
    );
    assert!(
        !run.output().contains("another run is active"),
        "{}",
        run.output()
    );
}
