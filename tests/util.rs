//! Helpers for the system tests: locate the workspace's binaries, give each test its own
//! iceoryx2 domain and scratch folder, run `grasp` with its output captured line by line,
//! and look for leftover shared-memory files.
//!
//! Not a test framework: no retries and no sleeps standing in for conditions — every
//! wait is for an observable fact (a log line, a report value, a process exit) with a
//! generous deadline so a loaded CI machine is slow but not flaky.
#![allow(clippy::unwrap_used)]

pub mod netns;

use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

/// How long a short `grasp` tool command (`echo --count`, `hz`, `topics`) may take.
pub const SHORT_COMMAND: Duration = Duration::from_secs(120);

/// The directory holding the workspace binaries of this profile (target/debug).
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    // target/<profile>/deps/<test>-<hash>
    exe.parent().unwrap().parent().unwrap().to_path_buf()
}

pub fn bin(name: &str) -> PathBuf {
    let p = bin_dir().join(name);
    assert!(
        p.is_file(),
        "{} is missing: build the binaries first (cargo build --workspace --bins, or scripts/test)",
        p.display()
    );
    p
}

pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

/// One test's isolated world: an iceoryx2 prefix nobody else uses and a scratch folder.
pub struct Domain {
    pub prefix: String,
    pub dir: PathBuf,
}

impl Domain {
    pub fn new(tag: &str) -> Domain {
        static N: AtomicU32 = AtomicU32::new(0);
        let n = N.fetch_add(1, Ordering::Relaxed);
        let prefix = format!("sgt{}{}x{n}_", tag, std::process::id());
        let dir = std::env::temp_dir().join(format!("stereograsp-test-{prefix}"));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Domain { prefix, dir }
    }

    pub fn iceoryx_config(&self) -> PathBuf {
        repo_root().join("config/iceoryx2.toml")
    }

    /// Writes a run config for this domain; `processes` is the `[[process]]` part.
    pub fn run_config(&self, name: &str, supervisor: &str, processes: &str) -> PathBuf {
        let text = format!(
            "[bus]\niceoryx_config = {:?}\nprefix = {:?}\n\n[supervisor]\n{supervisor}\n\n{processes}",
            self.iceoryx_config().display().to_string(),
            self.prefix
        );
        let p = self.dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    pub fn bus_args(&self) -> Vec<String> {
        vec![
            "--iceoryx-config".into(),
            self.iceoryx_config().display().to_string(),
            "--bus-prefix".into(),
            self.prefix.clone(),
        ]
    }

    /// Files of this domain in /dev/shm and under /tmp/iceoryx2.
    pub fn shm_files(&self) -> Vec<PathBuf> {
        let mut out = Vec::new();
        for root in ["/dev/shm", "/tmp/iceoryx2"] {
            collect(Path::new(root), &self.prefix, &mut out);
        }
        out
    }

    /// Runs a short `grasp` command in this domain and returns (status, stdout, stderr).
    /// One that has not ended within `SHORT_COMMAND` is killed and the test fails (a
    /// tool waiting for messages that never come must not hang the suite).
    pub fn grasp(&self, args: &[&str]) -> (ExitStatus, String, String) {
        let mut child = Command::new(bin("grasp"))
            .args(args)
            .args(self.bus_args())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let drain = |r: Option<Box<dyn std::io::Read + Send>>| {
            std::thread::spawn(move || {
                let mut s = String::new();
                if let Some(mut r) = r {
                    let _ = r.read_to_string(&mut s);
                }
                s
            })
        };
        let out = drain(child.stdout.take().map(|r| Box::new(r) as _));
        let err = drain(child.stderr.take().map(|r| Box::new(r) as _));
        let end = Instant::now() + SHORT_COMMAND;
        let status = loop {
            if let Some(st) = child.try_wait().unwrap() {
                break st;
            }
            if Instant::now() >= end {
                let _ = child.kill();
                let _ = child.wait();
                panic!(
                    "grasp {args:?} did not end within {SHORT_COMMAND:?}; stderr:\n{}",
                    err.join().unwrap_or_default()
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        (status, out.join().unwrap(), err.join().unwrap())
    }
}

impl Domain {
    /// Waits until a live node of this domain has a name starting with `name`.
    pub fn wait_node(&self, name: &str, timeout: Duration) -> bus::NodeInfo {
        let domain = bus::load_config(&bus::BusOptions {
            config_file: Some(self.iceoryx_config()),
            prefix: Some(self.prefix.clone()),
            ..Default::default()
        })
        .unwrap();
        let end = Instant::now() + timeout;
        loop {
            // A node half created may not list yet: another turn, not a failure.
            if let Ok(nodes) = bus::list_nodes(&domain)
                && let Some(n) = nodes
                    .into_iter()
                    .find(|n| n.alive && n.name.starts_with(name))
            {
                return n;
            }
            assert!(
                Instant::now() < end,
                "no node {name}* on {} within {timeout:?}",
                self.prefix
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

fn collect(dir: &Path, prefix: &str, out: &mut Vec<PathBuf>) {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return;
    };
    for e in rd.flatten() {
        let p = e.path();
        if p.is_dir() {
            collect(&p, prefix, out);
        } else if e.file_name().to_string_lossy().starts_with(prefix) {
            out.push(p);
        }
    }
}

impl Drop for Domain {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// The lock, poisoned or not: a test that failed holding it must still let its `Run`
/// stop its child and report.
fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// What the reader threads of a [`Run`] collected, and how many pipes are still open.
#[derive(Default)]
struct Out {
    lines: Vec<String>,
    open: usize,
}

/// A running `grasp` command with its output collected as it comes: both pipes are read
/// all along (a child whose pipe fills blocks), and waiters are woken by each line.
pub struct Run {
    pub child: Child,
    out: Arc<(Mutex<Out>, Condvar)>,
    readers: Vec<std::thread::JoinHandle<()>>,
}

impl Run {
    pub fn start(config: &Path) -> Run {
        Run::grasp([std::ffi::OsStr::new("run"), config.as_os_str()])
    }

    /// Any `grasp` command, its output collected line by line as it comes.
    pub fn grasp<I: IntoIterator<Item = S>, S: AsRef<std::ffi::OsStr>>(args: I) -> Run {
        let mut cmd = Command::new(bin("grasp"));
        cmd.args(args);
        Run::spawn(cmd)
    }

    /// Any command (a `grasp` run inside a network namespace, say), its output
    /// collected line by line as it comes.
    pub fn spawn(mut cmd: Command) -> Run {
        let mut child = cmd
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let out = Arc::new((
            Mutex::new(Out {
                lines: Vec::new(),
                open: 2,
            }),
            Condvar::new(),
        ));
        let mut readers = Vec::new();
        for stream in [
            Box::new(child.stdout.take().unwrap()) as Box<dyn std::io::Read + Send>,
            Box::new(child.stderr.take().unwrap()),
        ] {
            let out = out.clone();
            readers.push(std::thread::spawn(move || {
                let mut r = BufReader::new(stream);
                let mut buf = Vec::new();
                // To the end of the stream, whatever its bytes: a reader that stopped at
                // a line that is not UTF-8 would leave the pipe to fill.
                while let Ok(n) = r.read_until(b'\n', &mut buf) {
                    if n == 0 {
                        break;
                    }
                    let line = String::from_utf8_lossy(buf.strip_suffix(b"\n").unwrap_or(&buf));
                    let (m, cv) = &*out;
                    lock(m).lines.push(line.into_owned());
                    cv.notify_all();
                    buf.clear();
                }
                let (m, cv) = &*out;
                lock(m).open -= 1;
                cv.notify_all();
            }));
        }
        Run {
            child,
            out,
            readers,
        }
    }

    pub fn output(&self) -> String {
        lock(&self.out.0).lines.join("\n")
    }

    /// Waits for a line containing `needle`, after skipping `skip` earlier matches;
    /// fails at once when the output has ended without it.
    pub fn wait_line(&self, needle: &str, skip: usize, timeout: Duration) -> String {
        let end = Instant::now() + timeout;
        let (m, cv) = &*self.out;
        let mut g = lock(m);
        loop {
            if let Some(l) = g.lines.iter().filter(|l| l.contains(needle)).nth(skip) {
                return l.clone();
            }
            let left = end.saturating_duration_since(Instant::now());
            if g.open == 0 || left.is_zero() {
                let why = if g.open == 0 {
                    "before the output ended".to_string()
                } else {
                    format!("within {timeout:?}")
                };
                let all = g.lines.join("\n");
                // The lock is let go first: a panic holding it would poison it for the
                // readers and for `Drop`.
                drop(g);
                panic!("no line containing {needle:?} (match #{skip}) {why}; output:\n{all}");
            }
            g = cv
                .wait_timeout(g, left)
                .unwrap_or_else(std::sync::PoisonError::into_inner)
                .0;
        }
    }

    /// The pid in a supervisor line like `[grasp] started NAME pid 123 ...`.
    pub fn started_pid(&self, name: &str, nth: usize) -> i32 {
        let l = self.wait_line(
            &format!("started {name} pid "),
            nth,
            Duration::from_secs(20),
        );
        let rest = l.split(" pid ").nth(1).unwrap();
        rest.split_whitespace().next().unwrap().parse().unwrap()
    }

    pub fn signal(&self, sig: i32) {
        // SAFETY: signalling our own child process.
        unsafe {
            libc::kill(self.child.id() as i32, sig);
        }
    }

    /// The exit, then the end of both pipes (every line read), then the readers
    /// joined; an error when either does not come within `timeout`.
    pub fn finish(&mut self, timeout: Duration) -> Result<ExitStatus, String> {
        let end = Instant::now() + timeout;
        let status = loop {
            match self.child.try_wait() {
                Ok(Some(s)) => break s,
                Ok(None) => {}
                Err(e) => return Err(format!("cannot wait for it: {e}")),
            }
            if Instant::now() >= end {
                let _ = self.child.kill();
                let _ = self.child.wait();
                return Err(format!("did not end within {timeout:?}"));
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        let (m, cv) = &*self.out;
        let mut g = lock(m);
        while g.open > 0 {
            let left = end.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Err("exited, but a process it started still holds its output".into());
            }
            g = cv
                .wait_timeout(g, left)
                .unwrap_or_else(std::sync::PoisonError::into_inner)
                .0;
        }
        drop(g);
        for h in self.readers.drain(..) {
            let _ = h.join();
        }
        Ok(status)
    }

    pub fn wait(&mut self, timeout: Duration) -> ExitStatus {
        match self.finish(timeout) {
            Ok(s) => s,
            Err(e) => panic!("grasp {e}; output:\n{}", self.output()),
        }
    }
}

impl Drop for Run {
    fn drop(&mut self) {
        // No panic here: a test that already failed must report its own failure.
        if let Ok(None) = self.child.try_wait() {
            self.signal(libc::SIGTERM);
            if self.finish(Duration::from_secs(10)).is_err() {
                let _ = self.child.kill();
                let _ = self.finish(Duration::from_secs(5));
            }
        }
    }
}

/// The state letter of `pid` in /proc (`R`, `S`, `T` stopped, `Z` zombie, …); `None`
/// once it is gone.
pub fn proc_state(pid: i32) -> Option<char> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name may hold ')': the state follows the last one.
    s.rsplit(')').next()?.trim_start().chars().next()
}

/// Waits until `pid` is stopped (SIGSTOP delivered, not only sent).
pub fn wait_stopped(pid: i32, timeout: Duration) {
    let end = Instant::now() + timeout;
    loop {
        let st = proc_state(pid);
        if st == Some('T') {
            return;
        }
        assert!(
            Instant::now() < end,
            "process {pid} not stopped after {timeout:?} (state {st:?})"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Waits until the file at `path` has grown `n` times (n writes reached the kernel).
pub fn wait_grows(path: &Path, n: usize, timeout: Duration) -> u64 {
    let end = Instant::now() + timeout;
    let size = || std::fs::metadata(path).map_or(0, |m| m.len());
    let (mut last, mut grew) = (size(), 0);
    while grew < n {
        assert!(
            Instant::now() < end,
            "{} grew {grew} of {n} times within {timeout:?}",
            path.display()
        );
        std::thread::sleep(Duration::from_millis(20));
        let now = size();
        if now > last {
            grew += 1;
            last = now;
        }
    }
    last
}

pub fn alive(pid: i32) -> bool {
    // A zombie has a /proc entry too; state Z counts as gone.
    proc_state(pid).is_some_and(|st| st != 'Z')
}

pub fn wait_gone(pid: i32, timeout: Duration) {
    let end = Instant::now() + timeout;
    while alive(pid) {
        assert!(
            Instant::now() < end,
            "process {pid} still alive after {timeout:?}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

pub fn kill9(pid: i32) {
    // SAFETY: kill(2) on a pid we spawned (indirectly) in this test.
    unsafe {
        libc::kill(pid, libc::SIGKILL);
    }
}

/// Reads a demo-sub report once it satisfies `ok`.
pub fn wait_report(
    path: &Path,
    timeout: Duration,
    ok: impl Fn(&serde_json::Value) -> bool,
) -> serde_json::Value {
    let end = Instant::now() + timeout;
    let mut last = serde_json::Value::Null;
    loop {
        if let Ok(text) = std::fs::read_to_string(path)
            && let Ok(v) = serde_json::from_str::<serde_json::Value>(&text)
        {
            if ok(&v) {
                return v;
            }
            last = v;
        }
        assert!(
            Instant::now() < end,
            "report {} never satisfied the condition; last: {last}",
            path.display()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// CPU time (user + system) a process has used, in seconds.
pub fn cpu_seconds(pid: i32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
    let fields: Vec<&str> = stat
        .rsplit(')')
        .next()
        .unwrap()
        .split_whitespace()
        .collect();
    // After the command: state is field 3; utime and stime are fields 14 and 15.
    let ticks: f64 = fields[11].parse::<f64>().unwrap() + fields[12].parse::<f64>().unwrap();
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
    ticks / hz
}

/// The median of the per-window rates `grasp hz` printed: the steady rate, not skewed
/// by a start-up stall of the processes that just connected.
pub fn hz_median_window_rate(out: &str) -> f64 {
    let mut v: Vec<f64> = out
        .lines()
        .filter(|l| !l.starts_with("summary") && l.ends_with(" Hz"))
        .filter_map(|l| l.rsplit(": ").next()?.trim_end_matches(" Hz").parse().ok())
        .collect();
    assert!(!v.is_empty(), "no rate lines in:\n{out}");
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

impl Domain {
    /// A run config from the repo's `config/NAME`, moved into this domain: its own
    /// iceoryx2 prefix, and every `config/...` path made absolute so the run does not
    /// depend on the test's working directory.
    pub fn repo_run_config(&self, name: &str, edit: impl Fn(String) -> String) -> PathBuf {
        let root = repo_root();
        let text = std::fs::read_to_string(root.join("config").join(name)).unwrap();
        let text = text
            .replace(
                "iceoryx_config = \"iceoryx2.toml\"",
                &format!(
                    "iceoryx_config = {:?}",
                    self.iceoryx_config().display().to_string()
                ),
            )
            .replace(
                "prefix = \"stereograsp_\"",
                &format!("prefix = {:?}", self.prefix),
            )
            .replace("\"config/", &format!("\"{}/config/", root.display()));
        let p = self.dir.join(name);
        std::fs::write(&p, edit(text)).unwrap();
        p
    }
}

/// Runs `grasp run ARGS…` to completion (at most `limit`), asserting success; returns
/// its output (read all along: a run that logs a lot must not block on a full pipe).
pub fn grasp_run_ok(args: &[&str], what: &str, limit: Duration) -> String {
    let mut run = Run::grasp(std::iter::once("run").chain(args.iter().copied()));
    let status = run
        .finish(limit)
        .unwrap_or_else(|e| panic!("{what}: grasp {e}; output:\n{}", run.output()));
    let log = run.output();
    assert!(status.success(), "{what} failed:\n{log}");
    log
}

impl Domain {
    /// Records `seconds` of the simulated closed loop (config/record-sim.toml) into this
    /// domain's folder and returns the file.
    pub fn record_sim(&self, seconds: u32) -> PathBuf {
        let rec = self.dir.join("sim.mcap");
        let cfg = self.repo_run_config("record-sim.toml", |t| t);
        let out_var = format!("out={}", rec.display());
        let secs = format!("seconds={seconds}");
        grasp_run_ok(
            &[cfg.to_str().unwrap(), "--var", &out_var, "--var", &secs],
            "recording",
            Duration::from_secs(120),
        );
        assert!(rec.is_file(), "no recording at {}", rec.display());
        rec
    }
}
