//! Two "hosts" on one machine: two supervisors in two separate iceoryx2 domains (other
//! prefix, other root folder), joined only by `sg-bridge` over Zenoh on loopback TCP.
//! Network namespaces are not used here: the domains' separation is iceoryx2's own.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::time::Duration;
use stereograsp_tests::*;

/// A TCP port nobody listens on now (the OS's pick, released for the bridge).
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Files under `root` (recursively) whose name contains `prefix`.
fn files_with(root: &Path, prefix: &str) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut dirs = vec![root.to_path_buf()];
    while let Some(d) = dirs.pop() {
        for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            let p = e.path();
            if p.is_dir() {
                dirs.push(p);
            } else if p
                .file_name()
                .is_some_and(|n| n.to_string_lossy().contains(prefix))
            {
                out.push(p);
            }
        }
    }
    out
}

fn host_b_iceoryx() -> PathBuf {
    repo_root().join("config/iceoryx2-host-b.toml")
}

/// A run config in `d` on the iceoryx2 config `iceoryx`.
fn host_run(d: &Domain, name: &str, iceoryx: &Path, supervisor: &str, processes: &str) -> PathBuf {
    let text = format!(
        "[bus]\niceoryx_config = {:?}\nprefix = {:?}\n\n[supervisor]\n{supervisor}\n\n{processes}",
        iceoryx.display().to_string(),
        d.prefix
    );
    let p = d.dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// A bridge config: `endpoint` is `listen = [...]` or `connect = [...]`.
fn bridge_cfg(
    d: &Domain,
    host: &str,
    ns: &str,
    endpoint: &str,
    export: &str,
    import: &str,
) -> PathBuf {
    let p = d.dir.join(format!("bridge-{host}.toml"));
    std::fs::write(
        &p,
        format!(
            "host = {host:?}\n[zenoh]\nnamespace = {ns:?}\n{endpoint}\n[export]\ntopics = [{export}]\n[import]\ntopics = [{import}]\nmax_age_ms = 500\n[clock]\nping_period_ms = 100\n"
        ),
    )
    .unwrap();
    p
}

fn bridge_process(cfg: &Path, extra: &str) -> String {
    format!(
        "[[process]]\nname = \"bridge\"\nbinary = {:?}\nargs = [\"--config\", {:?}{extra}]\n",
        bin("sg-bridge").display().to_string(),
        cfg.display().to_string()
    )
}

/// Host B: demo frames out through a bridge (claiming `schema` if given).
fn demo_host_b(b: &Domain, ns: &str, port: u16, schema: Option<u32>) -> Run {
    let bridge = bridge_cfg(
        b,
        "b",
        ns,
        &format!("connect = [\"tcp/127.0.0.1:{port}\"]"),
        "\"demo/frames\"",
        "",
    );
    let extra = schema.map_or(String::new(), |s| {
        format!(", \"--schema-version\", \"{s}\"")
    });
    let procs = format!(
        "{}\n[[process]]\nname = \"demo-pub\"\nbinary = {:?}\nargs = [\"--rate-hz\", \"30\", \"--wait-subscribers\", \"1\"]\n",
        bridge_process(&bridge, &extra),
        bin("sg-demo-pub").display().to_string()
    );
    Run::start(&host_run(
        b,
        "b.toml",
        &host_b_iceoryx(),
        "stop_timeout_ms = 3000",
        &procs,
    ))
}

/// Host A's bridge: listens on `port`, imports the demo frames.
fn demo_bridge_a(a: &Domain, ns: &str, port: u16) -> PathBuf {
    bridge_cfg(
        a,
        "a",
        ns,
        &format!("listen = [\"tcp/127.0.0.1:{port}\"]"),
        "",
        "\"demo/frames\"",
    )
}

#[test]
fn frames_cross_between_two_domains_intact_and_in_order_with_the_clock_offset_known() {
    let (a, b) = (Domain::new("ha"), Domain::new("hb"));
    let (port, ns) = (free_port(), format!("sg{}", a.prefix.trim_end_matches('_')));
    let bridge_a = demo_bridge_a(&a, &ns, port);
    let report = a.dir.join("report.json");
    let procs = format!(
        "{}\n[[process]]\nname = \"demo-sub\"\nbinary = {:?}\nargs = [\"--expect\", \"90\", \"--report\", {:?}]\nends_run = true\n",
        bridge_process(&bridge_a, ""),
        bin("sg-demo-sub").display().to_string(),
        report.display().to_string()
    );
    let cfg_a = host_run(
        &a,
        "a.toml",
        &a.iceoryx_config(),
        "stop_timeout_ms = 3000\nrun_for_s = 60",
        &procs,
    );
    let mut host_a = Run::start(&cfg_a);
    let mut host_b = demo_host_b(&b, &ns, port, None);
    let status = host_a.wait(Duration::from_secs(60));
    // While B still runs: its domain's files are under its own root, none under A's.
    let b_root = files_with(Path::new("/tmp/iceoryx2-host-b"), &b.prefix);
    let b_in_a = files_with(Path::new("/tmp/iceoryx2"), &b.prefix);
    host_b.signal(libc::SIGINT);
    let _ = host_b.finish(Duration::from_secs(20));
    let (out_a, out_b) = (host_a.output(), host_b.output());
    assert!(status.success(), "host A:\n{out_a}\nhost B:\n{out_b}");
    assert!(
        !b_root.is_empty(),
        "host B made no files under its own root"
    );
    assert!(
        b_in_a.is_empty(),
        "host B's files under A's root: {b_in_a:?}"
    );
    let r = wait_report(&report, Duration::from_secs(10), |v| {
        v["received"].as_u64() >= Some(90)
    });
    assert_eq!(r["corrupt"], 0, "{r}");
    assert_eq!(r["out_of_order"], 0, "{r}");
    assert!(out_a.contains("peer clock known"), "{out_a}");
    eprintln!("frames across the bridge: {r}");
}

#[test]
fn a_peer_built_with_another_message_layout_is_refused_with_the_topic_and_both_versions() {
    let (a, b) = (Domain::new("va"), Domain::new("vb"));
    let (port, ns) = (free_port(), format!("sg{}", a.prefix.trim_end_matches('_')));
    let bridge_a = demo_bridge_a(&a, &ns, port);
    let cfg_a = host_run(
        &a,
        "a.toml",
        &a.iceoryx_config(),
        "stop_timeout_ms = 3000\nrun_for_s = 60",
        &bridge_process(&bridge_a, ""),
    );
    let mut host_a = Run::start(&cfg_a);
    let ours = messages::bridge::SCHEMA_VERSION;
    let mut host_b = demo_host_b(&b, &ns, port, Some(ours + 1));
    let line = host_a.wait_line(
        "refusing stereograsp/demo/frames",
        0,
        Duration::from_secs(30),
    );
    assert!(
        line.contains(&format!(
            "schema version {} from the peer, {ours} here",
            ours + 1
        )),
        "{line}"
    );
    for run in [&mut host_a, &mut host_b] {
        run.signal(libc::SIGINT);
        let _ = run.finish(Duration::from_secs(20));
    }
    assert!(
        !host_a.output().contains("imported=1"),
        "{}",
        host_a.output()
    );
}

/// The closed loop with the trackers on host B; `during` runs once host A's servo is in
/// grasp preparation. Returns the summary and both hosts' output.
fn two_host_grasp(
    tag: &str,
    during: impl FnOnce(&Run, &Run),
) -> (serde_json::Value, String, String) {
    let (a, b) = (
        Domain::new(&format!("{tag}a")),
        Domain::new(&format!("{tag}b")),
    );
    let (port, ns) = (free_port(), format!("sg{}", a.prefix.trim_end_matches('_')));
    let tracks =
        "\"track/left/object\", \"track/right/object\", \"track/left/hand\", \"track/right/hand\"";
    let frames = "\"camera/left\", \"camera/right\"";
    let bridge_a = bridge_cfg(
        &a,
        "a",
        &ns,
        &format!("listen = [\"tcp/127.0.0.1:{port}\"]"),
        frames,
        tracks,
    );
    let bridge_b = bridge_cfg(
        &b,
        "b",
        &ns,
        &format!("connect = [\"tcp/127.0.0.1:{port}\"]"),
        tracks,
        frames,
    );
    let cfg_b = b.repo_run_config("two-hosts-b.toml", |t| {
        t.replace(
            "iceoryx_config = \"iceoryx2-host-b.toml\"",
            &format!(
                "iceoryx_config = {:?}",
                host_b_iceoryx().display().to_string()
            ),
        )
        .replace(
            "prefix = \"stereograsp_b_\"",
            &format!("prefix = {:?}", b.prefix),
        )
    });
    let cfg_a = a.repo_run_config("two-hosts-a.toml", |t| t);
    let mut host_b = Run::grasp([
        "run",
        cfg_b.to_str().unwrap(),
        "--var",
        &format!("bridge={}", bridge_b.display()),
    ]);
    let summary = a.dir.join("summary.json");
    let mut host_a = Run::grasp([
        "run",
        cfg_a.to_str().unwrap(),
        "--var",
        &format!("bridge={}", bridge_a.display()),
        "--summary",
        summary.to_str().unwrap(),
    ]);
    host_a.wait_line(
        "servo phase phase=GraspPreparation",
        0,
        Duration::from_secs(90),
    );
    during(&host_a, &host_b);
    let status = host_a.finish(Duration::from_secs(150));
    host_b.signal(libc::SIGINT);
    let _ = host_b.finish(Duration::from_secs(20));
    let (out_a, out_b) = (host_a.output(), host_b.output());
    let status = status.unwrap_or_else(|e| panic!("host A: {e}\n{out_a}\nhost B:\n{out_b}"));
    let text = std::fs::read_to_string(&summary)
        .unwrap_or_else(|_| panic!("no summary\nhost A:\n{out_a}\nhost B:\n{out_b}"));
    let s: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert!(status.success(), "{s}\nhost A:\n{out_a}\nhost B:\n{out_b}");
    assert_eq!(s["servo_outcome"], "converged", "{s}");
    assert_eq!(s["success"], true, "{s}");
    assert!(s["final_position_error_m"].as_f64().unwrap() <= 0.01, "{s}");
    assert!(out_a.contains("peer clock known") && out_b.contains("peer clock known"));
    eprintln!(
        "two hosts ({tag}): {:.1} mm / {:.2} deg in {:.1} s",
        s["final_position_error_m"].as_f64().unwrap() * 1e3,
        s["final_angle_error_deg"].as_f64().unwrap(),
        s["elapsed_s"].as_f64().unwrap()
    );
    (s, out_a, out_b)
}

#[test]
fn the_closed_loop_converges_with_the_trackers_on_the_other_host() {
    two_host_grasp("g", |_, _| {});
}

/// Fault fixture: host B's bridge killed with SIGKILL in the middle of grasp
/// preparation. B's supervisor restarts it; meanwhile no ellipse reaches host A, so the
/// servo's watchdog holds the arm; the restarted bridge learns the clock again (what
/// arrives before is dropped and counted, not delivered) and the grasp still succeeds.
#[test]
fn a_killed_bridge_is_restarted_the_arm_held_meanwhile_and_the_grasp_still_succeeds() {
    let (_, out_a, out_b) = two_host_grasp("k", |host_a, host_b| {
        let held = host_a.output().matches("holding the arm").count();
        kill9(host_b.started_pid("bridge", 0));
        host_b.started_pid("bridge", 1);
        host_a.wait_line("holding the arm", held, Duration::from_secs(10));
        host_b.wait_line("peer clock known", 1, Duration::from_secs(20));
    });
    assert!(out_a.contains("poses fresh again"), "{out_a}");
    assert!(out_b.matches("started bridge pid ").count() >= 2, "{out_b}");
}

/// Fault fixture: the link stalls for 2 s (host B's bridge stopped with SIGSTOP, as a
/// cable pulled and plugged back would leave it). Host A's servo holds the arm; when the
/// bridge goes on, what queued meanwhile is older than `max_age_ms` and is dropped and
/// counted, never delivered late; the grasp resumes and succeeds.
#[test]
fn a_stalled_link_holds_the_arm_and_what_queued_is_dropped_as_stale_not_delivered() {
    let (_, out_a, out_b) = two_host_grasp("s", |host_a, host_b| {
        let held = host_a.output().matches("holding the arm").count();
        let pid = host_b.started_pid("bridge", 0);
        // SAFETY: kill(2) on a child of host B's supervisor.
        unsafe { libc::kill(pid, libc::SIGSTOP) };
        host_a.wait_line("holding the arm", held, Duration::from_secs(10));
        std::thread::sleep(Duration::from_secs(2));
        // SAFETY: as above.
        unsafe { libc::kill(pid, libc::SIGCONT) };
    });
    assert!(out_a.contains("poses fresh again"), "{out_a}");
    let stale = |out: &str| -> u64 {
        out.lines()
            .filter(|l| l.contains("bridge stopped"))
            .filter_map(|l| {
                l.split("stale_dropped=")
                    .nth(1)?
                    .split_whitespace()
                    .next()?
                    .parse::<u64>()
                    .ok()
            })
            .sum()
    };
    assert!(
        stale(&out_a) + stale(&out_b) > 0,
        "nothing dropped as stale:\n{out_a}\n{out_b}"
    );
    eprintln!(
        "stale dropped: host A {}, host B {}",
        stale(&out_a),
        stale(&out_b)
    );
}

/// `grasp bench transport` measures the bridged path in the same run as the local ones.
#[test]
fn the_transport_bench_measures_the_bridged_path_beside_tcp() {
    let out = std::process::Command::new(bin("grasp"))
        .args([
            "bench",
            "transport",
            "--sizes",
            "8,921600",
            "--count",
            "30",
            "--warmup",
            "5",
            "--rate-hz",
            "100",
            "--transports",
            "iceoryx2,tcp,zenoh-bridge",
        ])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for t in ["iceoryx2", "tcp", "zenoh-bridge"] {
        let rows = text
            .lines()
            .filter(|l| l.split_whitespace().nth(1) == Some(t))
            .count();
        assert_eq!(rows, 2, "{t}: {text}");
    }
}
