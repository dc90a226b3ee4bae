//! Helpers for the system tests: locate the workspace's binaries, give each test its own
//! iceoryx2 domain and scratch folder, run `grasp` with its output captured line by line,
//! and look for leftover shared-memory files.
//!
//! Not a test framework: no retries and no sleeps standing in for conditions — every
//! wait is for an observable fact (a log line, a report value, a process exit) with a
//! generous deadline so a loaded CI machine is slow but not flaky.
#![allow(clippy::unwrap_used)]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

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
    pub fn grasp(&self, args: &[&str]) -> (ExitStatus, String, String) {
        let out = Command::new(bin("grasp"))
            .args(args)
            .args(self.bus_args())
            .output()
            .unwrap();
        (
            out.status,
            String::from_utf8_lossy(&out.stdout).into_owned(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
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

/// A running `grasp run` with its output collected.
pub struct Run {
    pub child: Child,
    lines: Arc<Mutex<Vec<String>>>,
}

impl Run {
    pub fn start(config: &Path) -> Run {
        Run::grasp([std::ffi::OsStr::new("run"), config.as_os_str()])
    }

    /// Any `grasp` command, its output collected line by line as it comes.
    pub fn grasp<I: IntoIterator<Item = S>, S: AsRef<std::ffi::OsStr>>(args: I) -> Run {
        let mut child = Command::new(bin("grasp"))
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let lines = Arc::new(Mutex::new(Vec::new()));
        for stream in [
            Box::new(child.stdout.take().unwrap()) as Box<dyn std::io::Read + Send>,
            Box::new(child.stderr.take().unwrap()),
        ] {
            let lines = lines.clone();
            std::thread::spawn(move || {
                for l in BufReader::new(stream).lines().map_while(Result::ok) {
                    lines.lock().unwrap().push(l);
                }
            });
        }
        Run { child, lines }
    }

    pub fn output(&self) -> String {
        self.lines.lock().unwrap().join("\n")
    }

    /// Waits for a line containing `needle`, after skipping `skip` earlier matches.
    pub fn wait_line(&self, needle: &str, skip: usize, timeout: Duration) -> String {
        let end = Instant::now() + timeout;
        loop {
            if let Some(l) = self
                .lines
                .lock()
                .unwrap()
                .iter()
                .filter(|l| l.contains(needle))
                .nth(skip)
            {
                return l.clone();
            }
            assert!(
                Instant::now() < end,
                "no line containing {needle:?} (match #{skip}) within {timeout:?}; output:\n{}",
                self.output()
            );
            std::thread::sleep(Duration::from_millis(20));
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

    pub fn wait(&mut self, timeout: Duration) -> ExitStatus {
        let end = Instant::now() + timeout;
        loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                // Let the reader threads take the last lines.
                std::thread::sleep(Duration::from_millis(100));
                return s;
            }
            if Instant::now() >= end {
                let _ = self.child.kill();
                panic!(
                    "grasp run did not end within {timeout:?}; output:\n{}",
                    self.output()
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Run {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            self.signal(libc::SIGTERM);
            let _ = self.wait(Duration::from_secs(10));
        }
    }
}

pub fn alive(pid: i32) -> bool {
    // A zombie has a /proc entry too; state Z counts as gone.
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(s) => !s
            .split(')')
            .nth(1)
            .is_some_and(|r| r.trim_start().starts_with('Z')),
        Err(_) => false,
    }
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
/// its stdout and stderr.
pub fn grasp_run_ok(args: &[&str], what: &str, limit: Duration) -> String {
    let mut child = Command::new(bin("grasp"))
        .arg("run")
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let end = Instant::now() + limit;
    while child.try_wait().unwrap().is_none() {
        if Instant::now() > end {
            let _ = child.kill();
            panic!("{what} did not finish within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let out = child.wait_with_output().unwrap();
    let log = format!(
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "{what} failed:\n{log}");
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
