//! Two "hosts" on one machine: two supervisors in two separate iceoryx2 domains (other
//! prefix, other root folder), joined only by `sg-bridge` over Zenoh. Each host runs in
//! a network namespace of its own, the two joined by a veth pair (`netns.rs`), so the
//! bridges cross a real link that the link-cut fixture takes down; where namespaces
//! cannot be made (not root, no iproute2) both hosts use loopback and the test says so.
#![allow(clippy::unwrap_used)]

use messages::topics;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};
use stereograsp_tests::netns::{ADDR, NetPair};
use stereograsp_tests::*;

/// A TCP port nobody listens on now (the OS's pick, released for the bridge).
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Where the two hosts meet: network namespaces joined by a veth pair, or loopback.
struct Net {
    pair: Option<NetPair>,
    port: u16,
}

impl Net {
    fn new(tag: &str) -> Net {
        match NetPair::new(tag) {
            Ok(p) => {
                eprintln!(
                    "host A in network namespace {} ({}), host B in {} ({}), joined by a veth pair",
                    p.name(0),
                    ADDR[0],
                    p.name(1),
                    ADDR[1]
                );
                // Fresh namespaces: nobody else listens there.
                Net {
                    pair: Some(p),
                    port: 7447,
                }
            }
            Err(why) => {
                eprintln!("network namespaces unavailable ({why}): both hosts on loopback");
                Net {
                    pair: None,
                    port: free_port(),
                }
            }
        }
    }

    /// Host A's endpoint, for A to listen on and B to connect to.
    fn endpoint_a(&self) -> String {
        self.endpoint(None)
    }

    /// `tcp/`, or `tls/` when `tls` (a `[zenoh.tls]` section) is given.
    fn endpoint(&self, tls: Option<&str>) -> String {
        let host = if self.pair.is_some() {
            ADDR[0]
        } else {
            "127.0.0.1"
        };
        let scheme = if tls.is_some() { "tls" } else { "tcp" };
        format!("{scheme}/{host}:{}", self.port)
    }

    /// The `[zenoh]` lines of a bridge that listens (host A) or connects (host B),
    /// with its TLS section when given.
    fn zenoh_lines(&self, listen: bool, tls: Option<&str>) -> String {
        let key = if listen { "listen" } else { "connect" };
        format!(
            "{key} = [\"{}\"]\n{}",
            self.endpoint(tls),
            tls.unwrap_or_default()
        )
    }

    /// `grasp ARGS` on host `host` (0: A, 1: B).
    fn grasp<S: AsRef<std::ffi::OsStr>>(&self, host: usize, args: &[S]) -> Run {
        let mut cmd = match &self.pair {
            Some(p) => p.command(host, &bin("grasp")),
            None => Command::new(bin("grasp")),
        };
        cmd.args(args);
        Run::spawn(cmd)
    }

    fn run(&self, host: usize, config: &Path) -> Run {
        self.grasp(host, &[Path::new("run").as_os_str(), config.as_os_str()])
    }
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
fn demo_host_b(net: &Net, b: &Domain, ns: &str, schema: Option<u32>, tls: Option<&str>) -> Run {
    let bridge = bridge_cfg(
        b,
        "b",
        ns,
        &net.zenoh_lines(false, tls),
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
    net.run(
        1,
        &host_run(
            b,
            "b.toml",
            &host_b_iceoryx(),
            "stop_timeout_ms = 3000",
            &procs,
        ),
    )
}

/// Host A's bridge: listens on `port`, imports the demo frames.
fn demo_bridge_a(net: &Net, a: &Domain, ns: &str, tls: Option<&str>) -> PathBuf {
    bridge_cfg(
        a,
        "a",
        ns,
        &net.zenoh_lines(true, tls),
        "",
        "\"demo/frames\"",
    )
}

/// Host A: a bridge importing the demo frames and a demo subscriber that ends the run
/// once it has `expect` of them (its report in the returned file).
fn demo_host_a(net: &Net, a: &Domain, ns: &str, expect: u32, tls: Option<&str>) -> (Run, PathBuf) {
    let bridge_a = demo_bridge_a(net, a, ns, tls);
    let report = a.dir.join("report.json");
    let procs = format!(
        "{}\n[[process]]\nname = \"demo-sub\"\nbinary = {:?}\nargs = [\"--expect\", \"{expect}\", \"--report\", {:?}]\nends_run = true\n",
        bridge_process(&bridge_a, ""),
        bin("sg-demo-sub").display().to_string(),
        report.display().to_string()
    );
    let cfg_a = host_run(
        a,
        "a.toml",
        &a.iceoryx_config(),
        "stop_timeout_ms = 3000\nrun_for_s = 60",
        &procs,
    );
    (net.run(0, &cfg_a), report)
}

#[test]
fn frames_cross_between_two_domains_intact_and_in_order_with_the_clock_offset_known() {
    let _beside = beside_others();
    let (a, b) = (Domain::new("ha"), Domain::new("hb"));
    let (net, ns) = (
        Net::new("ha"),
        format!("sg{}", a.prefix.trim_end_matches('_')),
    );
    let (mut host_a, report) = demo_host_a(&net, &a, &ns, 90, None);
    let mut host_b = demo_host_b(&net, &b, &ns, None, None);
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

/// A CA and a certificate it signed for both hosts' addresses (on the link and on
/// loopback), made with the `openssl` command (scripts/setup-system.sh installs it):
/// the `[zenoh.tls]` section of a bridge that trusts that CA.
fn certificates(dir: &Path, name: &str) -> String {
    let run = |args: &[&str]| {
        let out = Command::new("openssl")
            .args(args)
            .current_dir(dir)
            .output()
            .unwrap_or_else(|e| {
                panic!("cannot run openssl (scripts/setup-system.sh installs it): {e}")
            });
        assert!(
            out.status.success(),
            "openssl {args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    };
    let ec = [
        "-newkey",
        "ec",
        "-pkeyopt",
        "ec_paramgen_curve:prime256v1",
        "-nodes",
    ];
    let (ca, ca_key) = (format!("{name}-ca.pem"), format!("{name}-ca-key.pem"));
    let (cert, key, csr) = (
        format!("{name}-host.pem"),
        format!("{name}-host-key.pem"),
        format!("{name}-host.csr"),
    );
    let subj = format!("/CN=stereograsp test CA {name}");
    run(&[
        &["req", "-x509"],
        &ec[..],
        &[
            "-keyout", &ca_key, "-out", &ca, "-days", "2", "-subj", &subj,
        ],
    ]
    .concat());
    run(&[
        &["req"],
        &ec[..],
        &[
            "-keyout",
            &key,
            "-out",
            &csr,
            "-subj",
            "/CN=stereograsp host",
        ],
    ]
    .concat());
    let ext = dir.join(format!("{name}-ext.cnf"));
    std::fs::write(
        &ext,
        format!(
            "subjectAltName = IP:{}, IP:{}, IP:127.0.0.1\nbasicConstraints = CA:FALSE\n\
             keyUsage = digitalSignature\nextendedKeyUsage = serverAuth, clientAuth\n",
            ADDR[0], ADDR[1]
        ),
    )
    .unwrap();
    run(&[
        "x509",
        "-req",
        "-in",
        &csr,
        "-CA",
        &ca,
        "-CAkey",
        &ca_key,
        "-CAcreateserial",
        "-out",
        &cert,
        "-days",
        "2",
        "-extfile",
        ext.to_str().unwrap(),
    ]);
    let p = |f: &str| dir.join(f).display().to_string();
    format!(
        "[zenoh.tls]\nroot_ca = {:?}\ncertificate = {:?}\nprivate_key = {:?}\n",
        p(&ca),
        p(&cert),
        p(&key)
    )
}

/// The bridges over mutual TLS: frames cross intact. A host B whose certificate comes
/// from another CA gets nothing across.
#[test]
fn frames_cross_over_mutual_tls_and_a_peer_from_another_ca_gets_nothing_across() {
    let _beside = beside_others();
    let (a, b) = (Domain::new("ta"), Domain::new("tb"));
    let (net, ns) = (
        Net::new("ta"),
        format!("sg{}", a.prefix.trim_end_matches('_')),
    );
    let tls = certificates(&a.dir, "good");
    let (mut host_a, report) = demo_host_a(&net, &a, &ns, 60, Some(&tls));
    // First a host B from another CA: refused at the handshake, nothing crosses.
    let foreign = certificates(&b.dir, "foreign");
    let mut stranger = demo_host_b(&net, &b, &ns, None, Some(&foreign));
    // Zenoh's TLS layer logs the stranger's refusal of A's certificate on host A.
    host_a.wait_line("UnknownCA", 0, Duration::from_secs(30));
    assert!(
        !host_a.output().contains("peer clock known"),
        "a host from another CA got through:\n{}",
        host_a.output()
    );
    stranger.signal(libc::SIGINT);
    let _ = stranger.finish(Duration::from_secs(20));
    let mut host_b = demo_host_b(&net, &b, &ns, None, Some(&tls));
    let status = host_a.wait(Duration::from_secs(60));
    host_b.signal(libc::SIGINT);
    let _ = host_b.finish(Duration::from_secs(20));
    let (out_a, out_b) = (host_a.output(), host_b.output());
    assert!(status.success(), "host A:\n{out_a}\nhost B:\n{out_b}");
    let r = wait_report(&report, Duration::from_secs(10), |v| {
        v["received"].as_u64() >= Some(60)
    });
    assert_eq!(r["corrupt"], 0, "{r}");
    assert_eq!(r["out_of_order"], 0, "{r}");
    eprintln!("frames across mutual TLS: {r}");
}

#[test]
fn a_peer_built_with_another_message_layout_is_refused_with_the_topic_and_both_versions() {
    let _beside = beside_others();
    let (a, b) = (Domain::new("va"), Domain::new("vb"));
    let (net, ns) = (
        Net::new("va"),
        format!("sg{}", a.prefix.trim_end_matches('_')),
    );
    let bridge_a = demo_bridge_a(&net, &a, &ns, None);
    let cfg_a = host_run(
        &a,
        "a.toml",
        &a.iceoryx_config(),
        "stop_timeout_ms = 3000\nrun_for_s = 60",
        &bridge_process(&bridge_a, ""),
    );
    let mut host_a = net.run(0, &cfg_a);
    let ours = messages::bridge::SCHEMA_VERSION;
    let mut host_b = demo_host_b(&net, &b, &ns, Some(ours + 1), None);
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

/// The servo's `[watchdog] pose_deadline_ms` in config/servo.toml (what host A runs).
fn pose_deadline_ns() -> u64 {
    let text = std::fs::read_to_string(repo_root().join("config/servo.toml")).unwrap();
    let v: toml::Value = toml::from_str(&text).unwrap();
    v["watchdog"]["pose_deadline_ms"].as_integer().unwrap() as u64 * 1_000_000
}

/// One velocity command as host A's arm sees it: when the servo published it, the
/// capture time of the frame its poses came from, and whether it moves the arm.
#[derive(Debug, Clone, Copy)]
struct SeenCommand {
    publish_ns: u64,
    capture_ns: u64,
    moving: bool,
    valid_for_ns: u64,
}

/// Host A's arm commands and arm states, read from its bus by a thread of the test
/// (which runs on the machine's one CLOCK_MONOTONIC, like both hosts).
struct ArmWatch {
    stop: Arc<AtomicBool>,
    commands: Arc<AtomicU64>,
    handle: std::thread::JoinHandle<(Vec<SeenCommand>, Vec<messages::ArmState>)>,
}

impl ArmWatch {
    fn start(a: &Domain) -> ArmWatch {
        let opts = bus::BusOptions {
            config_file: Some(a.iceoryx_config()),
            prefix: Some(a.prefix.clone()),
            ..Default::default()
        };
        let (stop, commands) = (
            Arc::new(AtomicBool::new(false)),
            Arc::new(AtomicU64::new(0)),
        );
        let (flag, count) = (stop.clone(), commands.clone());
        let handle = std::thread::spawn(move || {
            let bus = bus::Bus::open(&opts, "test-arm-watch").unwrap();
            let cmd = bus
                .subscriber::<messages::ArmVelocityCommand>(topics::ARM_VELOCITY)
                .unwrap();
            let state = bus
                .subscriber::<messages::ArmState>(topics::ARM_STATE)
                .unwrap();
            let (mut cmds, mut states) = (Vec::new(), Vec::new());
            while !flag.load(Ordering::Relaxed) {
                while let Some(c) = cmd.receive().unwrap() {
                    let moving = c.linear.iter().chain(&c.angular).any(|v| *v != 0.0);
                    cmds.push(SeenCommand {
                        publish_ns: c.stages.get(messages::Stage::Servo).unwrap_or(0),
                        capture_ns: c.stamp.capture_ns,
                        moving,
                        valid_for_ns: c.valid_for_ns,
                    });
                    count.fetch_add(1, Ordering::Relaxed);
                }
                while let Some(s) = state.receive().unwrap() {
                    states.push(s);
                }
                // A reader of the test's, not a service: a short nap between reads.
                std::thread::sleep(Duration::from_millis(2));
            }
            (cmds, states)
        });
        ArmWatch {
            stop,
            commands,
            handle,
        }
    }

    /// Waits until the watch has seen `n` commands (it is connected and the servo
    /// drives).
    fn wait_commands(&self, n: u64, timeout: Duration) {
        let end = Instant::now() + timeout;
        while self.commands.load(Ordering::Relaxed) < n {
            assert!(Instant::now() < end, "no arm commands seen on host A's bus");
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    fn finish(self) -> (Vec<SeenCommand>, Vec<messages::ArmState>) {
        self.stop.store(true, Ordering::Relaxed);
        self.handle.join().unwrap()
    }
}

/// What the watch saw around a fault at `cut_ns`: no command moved the arm on poses
/// older than the deadline; the arm itself stood still within the deadline of the last
/// fresh pose (the last command's validity runs out there) and stayed still; the
/// servo's hold came within the deadline plus two watchdog periods, and the arm stayed
/// still under it. Returns when the arm stood still and when the hold came, ms after
/// the last fresh pose.
fn check_hold(cmds: &[SeenCommand], states: &[messages::ArmState], cut_ns: u64) -> (f64, f64) {
    let deadline = pose_deadline_ns();
    let watchdog = stages::servo_step::watchdog_period(stages::servo_step::DEFAULT_WATCHDOG_HZ)
        .as_nanos() as u64;
    // The step's clock read, its publish and the watchdog's tick each come a little
    // late on a loaded machine (2 cores, a dozen processes): 20 ms of slack.
    let slack = 20_000_000;
    for c in cmds.iter().filter(|c| c.publish_ns >= cut_ns && c.moving) {
        let age = c.publish_ns - c.capture_ns;
        assert!(
            age <= deadline + slack,
            "a command drove the arm on a pose {} ms old (deadline {} ms): {c:?}",
            age / 1_000_000,
            deadline / 1_000_000
        );
        // Nor may it stay valid past the moment its pose goes stale.
        assert!(
            c.publish_ns + c.valid_for_ns <= c.capture_ns + deadline + slack,
            "a command valid {} ms past its pose's deadline: {c:?}",
            (c.publish_ns + c.valid_for_ns).saturating_sub(c.capture_ns + deadline) / 1_000_000
        );
    }
    // The last command that moved the arm before the hold, and the hold itself.
    let first_zero = cmds
        .iter()
        .position(|c| c.publish_ns >= cut_ns && !c.moving)
        .expect("no zero-velocity command after the fault");
    let last_moving = cmds[..first_zero]
        .iter()
        .rev()
        .find(|c| c.moving)
        .expect("no command moved the arm before the hold");
    let hold = cmds[first_zero];
    let is_still = |s: &&messages::ArmState| s.joint_velocities.iter().all(|v| v.abs() < 1e-9);
    let stopped = states
        .iter()
        .filter(is_still)
        .find(|s| s.time_ns > last_moving.publish_ns)
        .expect("the arm never stood still after the last command that moved it");
    let stopped_after = stopped.time_ns.saturating_sub(last_moving.capture_ns);
    assert!(
        stopped_after <= deadline + slack,
        "the arm stood still {} ms after the last fresh pose (deadline {} ms); last moving command {last_moving:?}; states after it: {:?}",
        stopped_after / 1_000_000,
        deadline / 1_000_000,
        states
            .iter()
            .filter(|s| s.time_ns > last_moving.publish_ns)
            .take(60)
            .map(|s| (
                (s.time_ns - last_moving.capture_ns) / 1_000_000,
                s.joint_velocities
                    .iter()
                    .map(|v| v.abs())
                    .fold(0.0, f64::max)
            ))
            .collect::<Vec<_>>()
    );
    // And it stays still: every state from the deadline (+ slack) to the hold.
    let deadline_at = last_moving.capture_ns + deadline + slack;
    if let Some(s) = states
        .iter()
        .filter(|s| s.time_ns > deadline_at && s.time_ns < hold.publish_ns)
        .find(|s| !is_still(s))
    {
        panic!(
            "the arm moved {} ms after the last fresh pose, before the hold: {:?}",
            (s.time_ns - last_moving.capture_ns) / 1_000_000,
            s.joint_velocities
        );
    }
    // The watchdog steps a full period after the last step, so a tick a hair early is
    // skipped: the zero command comes within two periods of the deadline.
    let delay = hold.publish_ns.saturating_sub(last_moving.capture_ns);
    assert!(
        delay <= deadline + 2 * watchdog + slack,
        "the hold came {} ms after the last fresh pose (deadline {} ms, watchdog {} ms)",
        delay / 1_000_000,
        deadline / 1_000_000,
        watchdog / 1_000_000
    );
    let still = states
        .iter()
        .filter(is_still)
        .find(|s| s.time_ns > hold.publish_ns);
    let still = still.expect("the arm never stood still after the hold");
    assert!(
        still.time_ns - hold.publish_ns < 100_000_000,
        "the arm stood still only {} ms after the hold",
        (still.time_ns - hold.publish_ns) / 1_000_000
    );
    (stopped_after as f64 / 1e6, delay as f64 / 1e6)
}

/// What a fixture does to the link once host A's servo is in grasp preparation.
struct Fault<'a> {
    net: &'a Net,
    domain_a: &'a Domain,
    host_a: &'a Run,
    host_b: &'a Run,
}

/// The closed loop with the trackers on host B; `during` runs once host A's servo is in
/// grasp preparation. Returns the summary and both hosts' output.
fn two_host_grasp(
    tag: &str,
    during: impl FnOnce(&Fault<'_>),
) -> (serde_json::Value, String, String) {
    let (a, b) = (
        Domain::new(&format!("{tag}a")),
        Domain::new(&format!("{tag}b")),
    );
    let (net, ns) = (
        Net::new(tag),
        format!("sg{}", a.prefix.trim_end_matches('_')),
    );
    let tracks =
        "\"track/left/object\", \"track/right/object\", \"track/left/hand\", \"track/right/hand\"";
    let frames = "\"camera/left\", \"camera/right\"";
    let bridge_a = bridge_cfg(
        &a,
        "a",
        &ns,
        &format!("listen = [\"{}\"]", net.endpoint_a()),
        frames,
        tracks,
    );
    let bridge_b = bridge_cfg(
        &b,
        "b",
        &ns,
        &format!("connect = [\"{}\"]", net.endpoint_a()),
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
    let var_b = format!("bridge={}", bridge_b.display());
    let mut host_b = net.grasp(1, &["run", cfg_b.to_str().unwrap(), "--var", &var_b]);
    let summary = a.dir.join("summary.json");
    let var_a = format!("bridge={}", bridge_a.display());
    let mut host_a = net.grasp(
        0,
        &[
            "run",
            cfg_a.to_str().unwrap(),
            "--var",
            &var_a,
            "--summary",
            summary.to_str().unwrap(),
        ],
    );
    host_a.wait_line(
        "servo phase phase=GraspPreparation",
        0,
        Duration::from_secs(90),
    );
    during(&Fault {
        net: &net,
        domain_a: &a,
        host_a: &host_a,
        host_b: &host_b,
    });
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
    // The summary carries host A's bridge: the peer's clock offset with its bound.
    let bridge = &s["bridges"][0];
    assert_eq!(bridge["host"], "a", "{s}");
    assert!(bridge["peer_clock_offset_us"].is_number(), "{s}");
    let bound = bridge["offset_uncertainty_us"].as_f64().unwrap();
    // One machine, one clock: the true offset is 0, and it lies within the bound.
    assert!(
        bridge["peer_clock_offset_us"].as_f64().unwrap().abs() <= bound + 1.0,
        "{s}"
    );
    assert!(bridge["imported"].as_u64().unwrap() > 0, "{s}");
    eprintln!(
        "two hosts ({tag}): {:.1} mm / {:.2} deg in {:.1} s; peer clock {:+.1} us +- {bound:.1} us",
        s["final_position_error_m"].as_f64().unwrap() * 1e3,
        s["final_angle_error_deg"].as_f64().unwrap(),
        s["elapsed_s"].as_f64().unwrap(),
        bridge["peer_clock_offset_us"].as_f64().unwrap()
    );
    (s, out_a, out_b)
}

#[test]
fn the_closed_loop_converges_with_the_trackers_on_the_other_host() {
    let _beside = beside_others();
    two_host_grasp("g", |_| {});
}

/// Fault fixture: host B's bridge killed with SIGKILL in the middle of grasp
/// preparation. B's supervisor restarts it; meanwhile no ellipse reaches host A, so the
/// servo's watchdog holds the arm within the pose deadline; the restarted bridge learns
/// the clock again (what arrives before is dropped and counted, not delivered) and the
/// grasp still succeeds.
#[test]
fn a_killed_bridge_is_restarted_the_arm_held_meanwhile_and_the_grasp_still_succeeds() {
    let _beside = beside_others();
    let (_, out_a, out_b) = two_host_grasp("k", |f| {
        let watch = ArmWatch::start(f.domain_a);
        watch.wait_commands(5, Duration::from_secs(20));
        let held = f.host_a.output().matches("holding the arm").count();
        let cut = bus::monotonic_ns();
        kill9(f.host_b.started_pid("bridge", 0));
        f.host_b.started_pid("bridge", 1);
        f.host_a
            .wait_line("holding the arm", held, Duration::from_secs(10));
        f.host_b
            .wait_line("peer clock known", 1, Duration::from_secs(20));
        let (cmds, states) = watch.finish();
        let (still, hold) = check_hold(&cmds, &states, cut);
        eprintln!(
            "bridge killed: arm still {still:.0} ms, servo's hold {hold:.0} ms after the last fresh pose"
        );
    });
    assert!(out_a.contains("poses fresh again"), "{out_a}");
    assert!(out_b.matches("started bridge pid ").count() >= 2, "{out_b}");
}

/// The stale-drop counters of a host's `bridge stopped` lines.
fn stale(out: &str) -> u64 {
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
}

/// How a fixture interrupts the link for 2 s.
#[derive(Clone, Copy, PartialEq)]
enum Cut {
    /// Host A's end of the veth taken down (loopback: falls back to `Stall`).
    LinkDown,
    /// Host B's bridge stopped with SIGSTOP: it reads nothing meanwhile, so what A sent
    /// waits in the socket and arrives late when it goes on.
    Stall,
}

/// The closed loop with the link interrupted for 2 s in grasp preparation; checks the
/// hold (`check_hold`) and returns both hosts' output.
fn interrupted_grasp(tag: &str, how: Cut) -> (String, String) {
    let (_, out_a, out_b) = two_host_grasp(tag, |f| {
        let watch = ArmWatch::start(f.domain_a);
        watch.wait_commands(5, Duration::from_secs(20));
        let held = f.host_a.output().matches("holding the arm").count();
        let pid = f.host_b.started_pid("bridge", 0);
        let link = f.net.pair.as_ref().filter(|_| how == Cut::LinkDown);
        let cut = bus::monotonic_ns();
        match link {
            Some(p) => p.set_link(false),
            // SAFETY: kill(2) on a child of host B's supervisor.
            None => unsafe {
                libc::kill(pid, libc::SIGSTOP);
            },
        }
        f.host_a
            .wait_line("holding the arm", held, Duration::from_secs(10));
        std::thread::sleep(Duration::from_secs(2));
        match link {
            Some(p) => p.set_link(true),
            // SAFETY: as above.
            None => unsafe {
                libc::kill(pid, libc::SIGCONT);
            },
        }
        let (cmds, states) = watch.finish();
        let (still, hold) = check_hold(&cmds, &states, cut);
        eprintln!(
            "link {}: arm still {still:.0} ms, servo's hold {hold:.0} ms after the last fresh pose",
            if link.is_some() { "down" } else { "stalled" }
        );
    });
    assert!(out_a.contains("poses fresh again"), "{out_a}");
    eprintln!(
        "stale dropped: host A {}, host B {}",
        stale(&out_a),
        stale(&out_b)
    );
    (out_a, out_b)
}

/// Fault fixture: the link cut for 2 s (host A's end of the veth taken down). Host A's
/// arm stands still within the pose deadline and the servo holds it; the grasp resumes
/// and succeeds. (Whether anything arrives stale afterwards depends on what was in
/// flight: Zenoh drops what it cannot send while the link is down, so the count is
/// printed, not required; the stall fixture below requires it.)
#[test]
fn a_cut_link_holds_the_arm_and_the_grasp_resumes() {
    let _beside = beside_others();
    interrupted_grasp("c", Cut::LinkDown);
}

/// Fault fixture: the link stalls for 2 s (host B's bridge stopped with SIGSTOP): what
/// queued meanwhile is older than `max_age_ms` when it arrives, and is dropped and
/// counted, never delivered late; the arm held meanwhile, the grasp succeeds.
#[test]
fn a_stalled_link_holds_the_arm_and_what_queued_is_dropped_as_stale_not_delivered() {
    let _beside = beside_others();
    let (out_a, out_b) = interrupted_grasp("s", Cut::Stall);
    assert!(
        stale(&out_a) + stale(&out_b) > 0,
        "nothing dropped as stale:\n{out_a}\n{out_b}"
    );
}

/// The bench's loss-free stereo row is a claim about hosts doing nothing else: on 2
/// cores a closed-loop test beside it starves the peer long enough for a frame to be
/// overwritten in its buffer (1 of 180 once in CI). The bench runs alone; the other
/// tests of this file run beside each other.
static EXCLUSIVE: std::sync::RwLock<()> = std::sync::RwLock::new(());

fn beside_others() -> std::sync::RwLockReadGuard<'static, ()> {
    // A test that panicked holding it poisons nothing the others rely on.
    EXCLUSIVE
        .read()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

fn alone() -> std::sync::RwLockWriteGuard<'static, ()> {
    EXCLUSIVE
        .write()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// `grasp bench transport` measures the bridged path in the same run as the local ones,
/// and the stereo pair crosses the bridges at 30 Hz with no frame lost.
#[test]
fn the_transport_bench_measures_the_bridged_path_beside_tcp_and_the_stereo_pair_loses_nothing() {
    let _alone = alone();
    let bench = |args: &[&str]| {
        let out = Command::new(bin("grasp"))
            .args(["bench", "transport"])
            .args(args)
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout).into_owned();
        assert!(
            out.status.success(),
            "{text}\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        text
    };
    let text = bench(&[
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
    ]);
    for t in ["iceoryx2", "tcp", "zenoh-bridge"] {
        let rows = text
            .lines()
            .filter(|l| l.split_whitespace().nth(1) == Some(t))
            .count();
        assert_eq!(rows, 2, "{t}: {text}");
    }
    let text = bench(&[
        "--sizes",
        "921600",
        "--count",
        "90",
        "--warmup",
        "10",
        "--rate-hz",
        "30",
        "--transports",
        "zenoh-stereo",
    ]);
    let row = text
        .lines()
        .find(|l| l.split_whitespace().nth(1) == Some("zenoh-stereo"))
        .unwrap_or_else(|| panic!("no stereo row: {text}"));
    assert_eq!(row.split_whitespace().last(), Some("0/180"), "{text}");
}
