use crate::*;
use anyhow::{Context, Result};
use crossbeam_channel::Sender;
use std::io::{BufRead, BufReader};
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::Instant;

/// The command line of process `idx`'s next instance, with everything that runs
/// between fork and exec: its own process group, SIGTERM when the supervisor dies,
/// SCHED_FIFO and the pinning its spec asks for.
fn command(
    p: &Proc,
    idx: usize,
    bus_args: &[String],
    heartbeat: bool,
    trace_dir: Option<&std::path::Path>,
) -> Command {
    let spec = &p.spec;
    let mut cmd = Command::new(&spec.binary);
    cmd.args(&spec.args).args(bus_args);
    if heartbeat {
        // The instance about to start is number generation + 1.
        cmd.arg("--heartbeat-slot")
            .arg(heartbeat_slot(idx, p.generation + 1).to_string());
    }
    if let Some(dir) = trace_dir {
        // One file per instance: a restarted process must not truncate its
        // predecessor's trace.
        let file = match p.generation {
            0 => format!("{}.trace.json", spec.name),
            g => format!("{}~{}.trace.json", spec.name, g + 1),
        };
        cmd.arg("--trace").arg(dir.join(file));
    }
    cmd.stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        // Own process group: a Ctrl-C in the terminal reaches only the supervisor,
        // which then runs the stop ladder instead of every child dying at once.
        .process_group(0);
    let core = spec.core;
    let rt = spec.rt_priority;
    // SAFETY: only async-signal-safe syscalls (prctl, getppid, sched_setscheduler,
    // sched_setaffinity)
    // run between fork and exec, and they touch no memory shared with the parent.
    unsafe {
        cmd.pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            if libc::getppid() == 1 {
                // The supervisor died between fork and prctl: do not run orphaned.
                return Err(std::io::Error::other("supervisor exited"));
            }
            if let Some(prio) = rt {
                let param = libc::sched_param {
                    sched_priority: prio,
                };
                if libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
            }
            pin_to(core)
        });
    }
    cmd
}

pub(crate) fn spawn(
    p: &mut Proc,
    idx: usize,
    bus_args: &[String],
    heartbeat: bool,
    trace_dir: Option<&std::path::Path>,
    tx: &Sender<Event>,
) -> Result<()> {
    p.last_beat = None;
    p.killed_hung = false;
    let spec = &p.spec;
    let mut cmd = command(p, idx, bus_args, heartbeat, trace_dir);
    let mut child: Child = cmd.spawn().with_context(|| {
        format!(
            "cannot start {} ({}){}",
            spec.name,
            spec.binary.display(),
            match (spec.rt_priority, spec.core) {
                (Some(p), _) => format!(
                    " — rt_priority = {p} needs SCHED_FIFO rights (CAP_SYS_NICE or an rtprio limit)"
                ),
                (None, Some(c)) => format!(" — core = {c} may be outside this process's CPU set"),
                _ => String::new(),
            }
        )
    })?;
    let pid = child.id() as i32;
    p.generation += 1;
    let generation = p.generation;
    log(format!(
        "started {} pid {pid}{}",
        spec.name,
        spec.core
            .map(|c| format!(" on core {c}"))
            .unwrap_or_default()
    ));
    // Both pipes are forwarded all along (a child whose pipe fills blocks); the exit
    // is reported once both reached their end, so a child's last lines come before
    // its exit and before the run ends.
    let (done_tx, done_rx) = crossbeam_channel::bounded::<()>(0);
    let mut forwarded = Vec::new();
    for (stream, is_err) in [
        (
            child
                .stdout
                .take()
                .map(|s| Box::new(s) as Box<dyn std::io::Read + Send>),
            false,
        ),
        (
            child
                .stderr
                .take()
                .map(|s| Box::new(s) as Box<dyn std::io::Read + Send>),
            true,
        ),
    ] {
        if let Some(s) = stream {
            match forward(spec.name.clone(), s, is_err, done_tx.clone()) {
                Ok(h) => forwarded.push(h),
                Err(e) => {
                    // Nobody would read that pipe: the child would block once it fills.
                    kill_and_reap(pid);
                    return Err(anyhow::Error::from(e)
                        .context(format!("cannot forward the output of {}", spec.name)));
                }
            }
        }
    }
    drop(done_tx);
    let tx = tx.clone();
    let name = spec.name.clone();
    let waiter = std::thread::Builder::new()
        .name(format!("wait-{}", spec.name))
        .spawn(move || {
            // wait4() reaps the child, so it never lingers as a zombie that iceoryx2
            // would still count as alive, and reports the CPU its threads used.
            let _keep = child;
            let mut raw = 0i32;
            // SAFETY: plain syscall on our own child; `ru` is written by the kernel.
            let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
            let r = loop {
                let r = unsafe { libc::wait4(pid, &mut raw, 0, &mut ru) };
                if r < 0
                    && std::io::Error::last_os_error().kind() == std::io::ErrorKind::Interrupted
                {
                    continue;
                }
                break r;
            };
            // Every sender gone: both pipes at their end. A process the child left
            // behind may hold them open: its output is not waited for longer.
            if let Err(crossbeam_channel::RecvTimeoutError::Timeout) =
                done_rx.recv_timeout(FORWARD_GRACE)
            {
                log(format!(
                    "{name} exited; a process it started still holds its output, not waited for"
                ));
            }
            for h in forwarded {
                if h.is_finished() {
                    let _ = h.join();
                }
            }
            if r == pid {
                let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
                let _ = tx.send(Event::Exited {
                    idx,
                    generation,
                    status: ExitStatus::from_raw(raw),
                    cpu_s: tv(ru.ru_utime) + tv(ru.ru_stime),
                });
            }
        });
    if let Err(e) = waiter {
        // Untracked, it would run on beside the instance the restart starts.
        kill_and_reap(pid);
        return Err(anyhow::Error::from(e).context(format!("cannot watch {}", spec.name)));
    }
    p.state = State::Running {
        pid,
        generation,
        since: Instant::now(),
    };
    Ok(())
}

/// How long an exited child's output is waited for: its pipes reach their end at once
/// unless a process it started holds them. Shorter than the shortest liveness timeout,
/// so a child that exited is not judged hung meanwhile.
const FORWARD_GRACE: Duration = Duration::from_millis(500);

/// A child that cannot be looked after, killed with its group and reaped (a zombie
/// still counts as alive to iceoryx2 and would hold its ports).
fn kill_and_reap(pid: i32) {
    // SAFETY: kill(2) on the group of a child just started (its own group, set before
    // exec), then waitpid(2) on that child.
    unsafe {
        libc::kill(-pid, libc::SIGKILL);
        libc::waitpid(pid, std::ptr::null_mut(), 0);
    }
}

/// Forwards `stream` line by line behind `[name]` until its end; `done` is dropped then.
pub(crate) fn forward(
    name: String,
    stream: impl std::io::Read + Send + 'static,
    is_err: bool,
    done: crossbeam_channel::Sender<()>,
) -> std::io::Result<std::thread::JoinHandle<()>> {
    std::thread::Builder::new()
        .name(format!("log-{name}"))
        .spawn(move || {
            let _done = done;
            let mut reader = BufReader::new(stream);
            let mut line = Vec::new();
            loop {
                line.clear();
                match reader.read_until(b'\n', &mut line) {
                    Ok(0) => break,
                    Ok(_) => {}
                    // EINTR is retried by read_until; anything else ends the stream.
                    Err(_) => break,
                }
                let text = String::from_utf8_lossy(line.strip_suffix(b"\n").unwrap_or(&line));
                crate::progress::child_line(&name, &text, is_err);
            }
        })
}

/// Between fork and exec: the child onto `core`, if given. Only the async-signal-safe
/// sched_setaffinity runs.
fn pin_to(core: Option<usize>) -> std::io::Result<()> {
    if let Some(core) = core {
        // SAFETY: a zeroed cpu_set_t is an empty set; the call writes nothing shared.
        unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_SET(core, &mut set);
            if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
                return Err(std::io::Error::last_os_error());
            }
        }
    }
    Ok(())
}

/// Starts a helper that is not a process of a run config (the transport bench's peer,
/// one `grasp run` of an evaluation): stdin closed, stdout and stderr piped when
/// `capture` (read them, or the helper blocks once a pipe fills), pinned to `core` if
/// given, and, like every child, sent SIGTERM should this process die.
pub fn spawn_helper(
    program: &std::path::Path,
    args: &[String],
    core: Option<usize>,
    capture: bool,
) -> Result<Child> {
    let mut cmd = Command::new(program);
    cmd.args(args).stdin(Stdio::null());
    if capture {
        cmd.stdout(Stdio::piped()).stderr(Stdio::piped());
    }
    // SAFETY: only async-signal-safe syscalls (prctl, sched_setaffinity) run between
    // fork and exec, and they touch no memory shared with the parent.
    unsafe {
        cmd.pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            pin_to(core)
        });
    }
    cmd.spawn()
        .with_context(|| format!("cannot start {}", program.display()))
}
