//! `grasp bench pipeline`: the perception-to-command pipeline for a fixed number of
//! stereo pairs at a given rate, as separate processes under the supervisor (the
//! product) and, in the same invocation, as its baseline: the same stages (the
//! `stages` crate, the same tracker/reconstructor/servo code) on the same frames in one
//! process, threads passing data over crossbeam channels. The ratio of the two is the
//! measured cost of the process boundary.
//!
//! Sources: `replay` (a recording: bit-identical frames for both, the renderer's cost
//! out of the measure; no arm process, and the baseline's servo has no arm pose either)
//! or `sim` (the simulator renders in the loop with the arm and gaze processes; the
//! baseline renders the same scene through the same head with the hand held at the
//! arm's home pose).
//!
//! The observer process reads tracks and poses without being woken by them (quiet
//! subscribers), so measuring adds no wake-up to the pipeline's hops.
//!
//! Measured per pair from the stamps (capture → camera publish → tracker → reconstructor
//! → servo command), drops per stage against the pairs the source published, the
//! sustained pair rate, and CPU per process (baseline: per thread).

use anyhow::{Context, Result, bail};
use bus::{Bus, EventLoop, Flow};
use crossbeam_channel::{RecvTimeoutError, Sender, unbounded};
use messages::{
    ArmVelocityCommand, CameraId, EllipseTrack, FrameHeader, HeadState, Pose3d, PoseStatus, Stage,
    TargetId, topics,
};
use profile::{LatencyProfile, LatencyReport, Span};
use serde::{Deserialize, Serialize};
use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

#[derive(clap::Args, Debug)]
pub struct PipelineArgs {
    /// Frame source: replay (a recording; see --recording) or sim.
    #[arg(long, default_value = "replay")]
    pub source: String,
    /// Recording for --source replay (make one with `grasp run config/record-sim.toml`).
    #[arg(long, default_value = "target/recordings/sim.mcap")]
    pub recording: PathBuf,
    /// Stereo pairs per measurement.
    #[arg(long, default_value_t = 300)]
    pub frames: u64,
    /// Pair rates (Hz) to measure, comma separated; `max` (replay only): each pair is
    /// sent when the servo has stepped on the previous one, so nothing can be dropped and
    /// the rate reached is the pipeline's zero-drop capacity.
    #[arg(long, value_delimiter = ',', default_value = "30")]
    pub rates: Vec<String>,
    /// Pairs at the start left out of the figures (acquisition, page faults).
    #[arg(long, default_value_t = 10)]
    pub warmup: u64,
    /// Measure each rate this many times, processes and baseline in turn, and report
    /// the ratio of their median p50s: on a shared host one run of either side can be
    /// off by a third, and alternating spreads slow drifts of the host's load over both.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=20))]
    pub rounds: u32,
    /// Skip the one-process baseline.
    #[arg(long)]
    pub no_baseline: bool,
    /// Leave the processes unpinned (default: pinned as in config/grasp.toml — source
    /// and right trackers on core 0; left trackers, reconstructor, servo on core 1). The
    /// baseline's threads are unpinned unless `--pin-baseline`.
    #[arg(long)]
    pub no_pin: bool,
    /// Pin the baseline's threads as the processes are pinned (source and right
    /// trackers on core 0; left trackers, reconstructor, servo on core 1), so that the
    /// two sides differ in the process boundary alone.
    #[arg(long, conflicts_with = "no_pin")]
    pub pin_baseline: bool,
    /// Run every pipeline process (and, in the baseline, every stage thread) under
    /// SCHED_FIFO at this priority (1..=99; needs CAP_SYS_NICE).
    #[arg(long)]
    pub rt_priority: Option<i32>,
    /// Hold a CPU wake-up latency request (µs) for the whole bench, both sides: no
    /// core enters an idle state slower to leave (0 = idle cores poll). Needs write
    /// access to /dev/cpu_dma_latency (root).
    #[arg(long, value_name = "US", value_parser = clap::value_parser!(u32).range(0..=2_000_000))]
    pub cpu_dma_latency: Option<u32>,
    /// The supervisor's `liveness_timeout_ms` for the processes' run (its default when
    /// absent); 0 turns heartbeats off, to measure what they cost.
    #[arg(long, value_name = "MS")]
    pub liveness_timeout_ms: Option<u64>,
    /// Folder of the stage configs (trackers.toml, reconstructor.toml, …).
    #[arg(long, default_value = "config")]
    pub config_dir: PathBuf,
    /// Write the figures as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Write the latency distributions (capture → command, both ways) as SVG here.
    #[arg(long)]
    pub svg: Option<PathBuf>,
}

/// What one measurement found.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Measured {
    /// Pairs the source published after the warm-up.
    pub pairs: u64,
    pub sustained_hz: f64,
    pub latency: LatencyReport,
    /// Distribution points per span, for plots.
    pub curves: Vec<(String, Vec<(f64, f64)>)>,
    pub drops: Drops,
    pub zero_drops: bool,
    /// (process or thread, CPU % of one core).
    pub cpu: Vec<(String, f64)>,
    pub cpu_total_percent: f64,
    /// The machine's own scheduling stalls during the run: 1 ms sleeps of a probe
    /// thread that woke more than a pair period late (10 ms for `max`), and the worst.
    pub host_stalls: u64,
    pub host_worst_stall_ms: f64,
}

/// Sleeps 1 ms at a time until told to stop; counts wake-ups later than `limit`. A VM's
/// vCPU can be descheduled for tens of ms: such stalls, not the pipeline, explain drops
/// at low rates, so every measurement reports them.
struct StallProbe {
    stop: Arc<std::sync::atomic::AtomicBool>,
    handle: std::thread::JoinHandle<(u64, f64)>,
}

impl StallProbe {
    fn start(limit: Duration) -> Result<StallProbe> {
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let s = stop.clone();
        let handle = std::thread::Builder::new()
            .name("stall-probe".into())
            .spawn(move || {
                let (mut n, mut worst) = (0u64, Duration::ZERO);
                while !s.load(std::sync::atomic::Ordering::Relaxed) {
                    let t = Instant::now();
                    std::thread::sleep(Duration::from_millis(1));
                    let late = t.elapsed().saturating_sub(Duration::from_millis(1));
                    worst = worst.max(late);
                    if late > limit {
                        n += 1;
                    }
                }
                (n, worst.as_secs_f64() * 1e3)
            })?;
        Ok(StallProbe { stop, handle })
    }
    fn finish(self, m: &mut Measured) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Ok((n, w)) = self.handle.join() {
            m.host_stalls = n;
            m.host_worst_stall_ms = w;
        }
    }
}

fn stall_limit(rate: f64) -> Duration {
    if rate > 0.0 {
        Duration::from_secs_f64(1.0 / rate)
    } else {
        Duration::from_millis(10)
    }
}

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Drops {
    /// Per tracker (left/object, right/object, left/hand, right/hand): pairs it never
    /// reported (skipped because a newer frame was waiting, or lost in transport).
    pub tracker_skipped: [u64; 4],
    /// Per target: pairs without a pose.
    pub pose_missing: [u64; 2],
    /// Poses reported with one side missing (a track came too late to pair).
    pub pose_one_side: u64,
    /// Pairs the servo never stepped on (its status names the pair of every step;
    /// a step may rightly send no velocity command, e.g. while the hand is unseen).
    pub without_servo_step: u64,
}

impl Drops {
    fn total(&self) -> u64 {
        self.tracker_skipped.iter().sum::<u64>()
            + self.pose_missing.iter().sum::<u64>()
            + self.pose_one_side
            + self.without_servo_step
    }
}

/// Per-pair bookkeeping shared by the observer and the baseline's servo thread.
#[derive(Default)]
struct Tally {
    pairs: HashSet<u64>,
    first_pair: Option<u64>,
    pair_times: Vec<u64>,
    tracks: [HashSet<u64>; 4],
    poses: [HashSet<u64>; 2],
    one_side: u64,
    commanded: HashSet<u64>,
    stepped: HashSet<u64>,
    latency: LatencyProfile,
}

impl Tally {
    fn counted(&self, seq: u64, warmup: u64) -> bool {
        self.first_pair.is_some_and(|f| seq >= f + warmup)
    }
    fn pair(&mut self, seq: u64, now: u64, warmup: u64) {
        self.first_pair.get_or_insert(seq);
        if self.counted(seq, warmup) {
            self.pairs.insert(seq);
            self.pair_times.push(now);
        }
    }
    fn track(&mut self, i: usize, t: &EllipseTrack, warmup: u64) {
        if self.counted(t.stamp.seq, warmup) {
            self.tracks[i].insert(t.stamp.seq);
        }
    }
    fn pose(&mut self, k: usize, p: &Pose3d, warmup: u64) {
        if self.counted(p.stamp.seq, warmup) {
            self.poses[k].insert(p.stamp.seq);
            if p.status == PoseStatus::MissingLeft.code()
                || p.status == PoseStatus::MissingRight.code()
            {
                self.one_side += 1;
            }
        }
    }
    fn command(&mut self, c: &ArmVelocityCommand, warmup: u64) {
        if self.counted(c.stamp.seq, warmup) && self.latency.record_command(c.stamp, &c.stages) {
            self.commanded.insert(c.stamp.seq);
        }
    }
    fn servo_step(&mut self, seq: u64, warmup: u64) {
        if self.counted(seq, warmup) {
            self.stepped.insert(seq);
        }
    }
    fn measured(&self) -> Measured {
        let missing =
            |s: &HashSet<u64>| self.pairs.iter().filter(|p| !s.contains(p)).count() as u64;
        let drops = Drops {
            tracker_skipped: [0, 1, 2, 3].map(|i| missing(&self.tracks[i])),
            pose_missing: [0, 1].map(|k| missing(&self.poses[k])),
            pose_one_side: self.one_side,
            without_servo_step: missing(&self.stepped),
        };
        let mut t = self.pair_times.clone();
        t.sort_unstable();
        let sustained_hz = match (t.first(), t.last()) {
            (Some(a), Some(b)) if b > a => (t.len() - 1) as f64 / ((b - a) as f64 * 1e-9),
            _ => 0.0,
        };
        Measured {
            pairs: self.pairs.len() as u64,
            sustained_hz,
            latency: self.latency.report(),
            curves: Span::ALL
                .iter()
                .map(|s| (s.name().to_string(), self.latency.curve(*s)))
                .collect(),
            zero_drops: drops.total() == 0 && !self.pairs.is_empty(),
            drops,
            cpu: Vec::new(),
            cpu_total_percent: 0.0,
            host_stalls: 0,
            host_worst_stall_ms: 0.0,
        }
    }
}

// ---------------------------------------------------------------- the observer

#[derive(clap::Args, Debug)]
pub struct ObserveArgs {
    /// Pairs the source will publish.
    #[arg(long)]
    pub pairs: u64,
    #[arg(long, default_value_t = 10)]
    pub warmup: u64,
    /// Write the figures (JSON) here.
    #[arg(long)]
    pub out: PathBuf,
    /// End after this long without any message once pairs have flowed.
    #[arg(long, default_value_t = 2000)]
    pub idle_ms: u64,
    #[arg(long, default_value = "warn")]
    pub log: String,
    #[command(flatten)]
    pub bus: bus::cli::BusArgs,
}

/// The bench's eyes inside the multi-process run: every stage's output, by pair.
pub fn observe(a: &ObserveArgs) -> Result<()> {
    let bus = Bus::open(&a.bus.options(), "bench-observer")?;
    // Only the servo's status wakes the observer: it is the last message of every
    // servo step, so the observer runs after the pair's command is out, never between
    // the stages it measures (a wake-up there takes a pipeline core, and waking it
    // across cores costs the waker tens of µs on this VM: counted as the pipeline's
    // cost). Everything else is
    // read quietly then, and on a 20 ms tick while the servo is not stepping (the
    // queues hold 8 messages: 20 ms of pairs up to 400 Hz).
    let tracks = [
        bus.quiet_subscriber::<EllipseTrack>(topics::TRACK_LEFT_OBJECT)?,
        bus.quiet_subscriber::<EllipseTrack>(topics::TRACK_RIGHT_OBJECT)?,
        bus.quiet_subscriber::<EllipseTrack>(topics::TRACK_LEFT_HAND)?,
        bus.quiet_subscriber::<EllipseTrack>(topics::TRACK_RIGHT_HAND)?,
    ];
    let poses = [
        bus.quiet_subscriber::<Pose3d>(topics::POSE_OBJECT)?,
        bus.quiet_subscriber::<Pose3d>(topics::POSE_HAND)?,
    ];
    let cmds = bus.quiet_subscriber::<ArmVelocityCommand>(topics::ARM_VELOCITY)?;
    let status = bus.subscriber::<messages::ServoStatus>(topics::SERVO_STATUS)?;
    // The pairs' topic last: a pair is counted from its head state, so everything that
    // answers it must be subscribed before the first pair is seen (at `max` pacing a
    // few pairs go by while the other subscribers connect, and their answers would be
    // counted as the pipeline's drops).
    let head = bus.quiet_subscriber::<HeadState>(topics::HEAD_STATE)?;
    let control = bus.control()?;
    let mut tally = Tally::default();
    // Pairs seen (head states), the newest, and when the source last sent one.
    let mut src = (0u64, 0u64, Instant::now());
    let idle = Duration::from_millis(a.idle_ms);
    let start = Instant::now();
    let lp = EventLoop::new()
        .control(&control)
        .input(status.listener(), None)
        .tick(Duration::from_millis(20));
    let drain = |tally: &mut Tally, src: &mut (u64, u64, Instant)| -> Result<()> {
        // The pair first (its capture time), then what answered it, oldest stage first.
        while let Some(h) = head.receive()? {
            // The pair's own time, not when it was read (up to a tick later).
            tally.pair(h.seq, h.time_ns, a.warmup);
            // Only the source counts as activity: the servo's watchdog keeps
            // publishing commands after the last pair.
            *src = (src.0 + 1, h.seq, Instant::now());
        }
        for (i, t) in tracks.iter().enumerate() {
            while let Some(m) = t.receive()? {
                tally.track(i, &m, a.warmup);
            }
        }
        for (k, p) in poses.iter().enumerate() {
            while let Some(m) = p.receive()? {
                tally.pose(k, &m, a.warmup);
            }
        }
        while let Some(c) = cmds.receive()? {
            tally.command(&c, a.warmup);
        }
        while let Some(m) = status.receive()? {
            tally.servo_step(m.stamp.seq, a.warmup);
        }
        Ok(())
    };
    lp.run(|_| -> Result<Flow> {
        drain(&mut tally, &mut src)?;
        let (seen, last_seq, last_activity) = src;
        let all_in = seen >= a.pairs
            && (tally.stepped.contains(&last_seq)
                || last_activity.elapsed() > Duration::from_millis(500));
        let stalled = seen > 0 && last_activity.elapsed() > idle;
        let never = seen == 0 && start.elapsed() > Duration::from_secs(60);
        Ok(if all_in || stalled || never {
            Flow::Stop
        } else {
            Flow::Continue
        })
    })?;
    drain(&mut tally, &mut src)?;
    let m = tally.measured();
    std::fs::write(&a.out, serde_json::to_string(&m)?)
        .with_context(|| format!("cannot write {}", a.out.display()))?;
    Ok(())
}

// ---------------------------------------------------------------- multi-process

fn abs(p: &Path) -> Result<PathBuf> {
    std::fs::canonicalize(p).with_context(|| format!("{}: no such file or folder", p.display()))
}

fn run_multi(a: &PipelineArgs, rate: f64, k: usize, scratch: &Path) -> Result<Measured> {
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
    match a.source.as_str() {
        "replay" => add(
            "replay",
            "grasp",
            format!(
                "\"replay\", {:?}, {pace}, \"--repeat\", \"1000000\", \"--max-pairs\", \"{total}\", \"--subscribers\", \"2\", \"--linger-ms\", \"0\", {quiet}",
                abs(&a.recording)?.display().to_string()
            ),
            Some(0),
            "restart = \"never\"\n",
        ),
        _ => {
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
    fn empty() -> Measured {
        Tally::default().measured()
    }
}

// ---------------------------------------------------------------- one process

struct Frame {
    header: FrameHeader,
    pixels: Arc<Vec<u8>>,
}

/// SCHED_FIFO at `prio` for the calling thread (None: back to SCHED_OTHER).
fn set_thread_fifo(prio: Option<i32>) -> Result<()> {
    let (policy, p) = match prio {
        Some(p) => (libc::SCHED_FIFO, p),
        None => (libc::SCHED_OTHER, 0),
    };
    let param = libc::sched_param { sched_priority: p };
    // SAFETY: pid 0 is the calling thread; `param` outlives the call.
    if unsafe { libc::sched_setscheduler(0, policy, &param) } != 0 {
        bail!(
            "cannot set SCHED_FIFO priority {prio:?}: {}",
            std::io::Error::last_os_error()
        );
    }
    Ok(())
}

/// The calling thread's cores, put back when dropped.
struct Affinity(libc::cpu_set_t);

impl Affinity {
    /// The cores the calling thread may run on.
    fn allowed() -> Result<libc::cpu_set_t> {
        // SAFETY: a zeroed cpu_set_t is an empty set for sched_getaffinity to fill;
        // pid 0 is the calling thread.
        unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
                bail!("sched_getaffinity: {}", std::io::Error::last_os_error());
            }
            Ok(set)
        }
    }

    /// Pins the calling thread to `core` (None: leaves it as it is).
    fn pin(core: Option<usize>) -> Result<Affinity> {
        let was = Affinity::allowed()?;
        if let Some(c) = core {
            crate::transport::pin_self(c).context("a baseline thread")?;
        }
        Ok(Affinity(was))
    }
}

impl Drop for Affinity {
    fn drop(&mut self) {
        // SAFETY: as in `pin`; failing to widen the set again only leaves it pinned.
        unsafe {
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &self.0);
        }
    }
}

fn thread_cpu_s() -> f64 {
    // SAFETY: getrusage writes the struct; RUSAGE_THREAD is Linux's per-thread usage.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    if unsafe { libc::getrusage(libc::RUSAGE_THREAD, &mut ru) } != 0 {
        return 0.0;
    }
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    tv(ru.ru_utime) + tv(ru.ru_stime)
}

/// Where the baseline's frames come from.
enum BaseSource {
    Pairs(Vec<[(FrameHeader, Vec<u8>); 2]>),
    Sim(Box<SimSource>),
}

struct SimSource {
    scene: scene::Scene,
    head: geometry::HeadModel,
    intr: geometry::Intrinsics,
    joints: [f64; 4],
    tool: nalgebra::Isometry3<f64>,
    seed: u64,
    renderer: scene::Renderer,
    /// Reused image buffers per camera (the camera renders into reused shared memory).
    pool: [Vec<Arc<Vec<u8>>>; 2],
}

impl SimSource {
    fn open(dir: &Path) -> Result<SimSource> {
        let cam_path = dir.join("camera.toml");
        let text = std::fs::read_to_string(&cam_path)
            .with_context(|| format!("cannot read {}", cam_path.display()))?;
        let v: toml::Value =
            toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", cam_path.display()))?;
        let head_cfg: geometry::head::PtuHeadConfig = v
            .get("head")
            .cloned()
            .context("camera.toml: [head] missing")?
            .try_into()
            .map_err(|e| anyhow::anyhow!("{}: head: {e}", cam_path.display()))?;
        let head = head_cfg
            .build()
            .map_err(|e| anyhow::anyhow!("{}: head.{e}", cam_path.display()))?;
        let scene_rel = v
            .get("scene")
            .and_then(|s| s.as_str())
            .context("camera.toml: scene missing")?;
        let scene_path = dir.join(scene_rel);
        let st = std::fs::read_to_string(&scene_path)
            .with_context(|| format!("cannot read {}", scene_path.display()))?;
        let scene = scene::Scene::from_toml_str(&st, &scene_path.display().to_string())?;
        let seed = v.get("seed").and_then(|s| s.as_integer()).unwrap_or(0) as u64;
        let t = scene.target_truth().context("the scene has no target")?;
        let sol = head.fixate(&t.centre, &[0.0; 4])?;
        let mut joints = [0.0; 4];
        joints.copy_from_slice(&sol.joints.as_slice()[..4]);
        let arm_path = dir.join("arm.toml");
        let at = std::fs::read_to_string(&arm_path)
            .with_context(|| format!("cannot read {}", arm_path.display()))?;
        let arm_cfg: arm::ArmConfig =
            toml::from_str(&at).map_err(|e| anyhow::anyhow!("{}: {e}", arm_path.display()))?;
        let (true_model, _, home) = arm_cfg
            .build()
            .map_err(|e| anyhow::anyhow!("{}: {e}", arm_path.display()))?;
        Ok(SimSource {
            intr: head_cfg.intrinsics(),
            scene,
            head,
            joints,
            tool: true_model.fk(&home),
            seed,
            renderer: scene::Renderer::new(),
            pool: [Vec::new(), Vec::new()],
        })
    }

    /// Renders pair `seq` as the camera does: capture stamp, then each image, handed
    /// to `send` as soon as it is rendered (sg-camera publishes the left image before
    /// rendering the right one).
    fn pair(&mut self, seq: u64, mut send: impl FnMut(usize, Frame)) -> Result<()> {
        let capture_ns = bus::monotonic_ns();
        let (w, h) = (self.intr.width, self.intr.height);
        let stride = w * 3;
        for (k, (gcam, mcam)) in [
            (geometry::CameraId::Left, CameraId::Left),
            (geometry::CameraId::Right, CameraId::Right),
        ]
        .into_iter()
        .enumerate()
        {
            let pose = self.head.camera_pose(gcam, &self.joints)?;
            let len = stride as usize * h as usize;
            let ring = &mut self.pool[k];
            let slot = seq as usize % 8;
            while ring.len() <= slot {
                ring.push(Arc::new(vec![0u8; len]));
            }
            if Arc::get_mut(&mut ring[slot]).is_none() {
                ring[slot] = Arc::new(vec![0u8; len]);
            }
            let Some(buf) = Arc::get_mut(&mut ring[slot]) else {
                bail!("image buffer still in use");
            };
            self.renderer.render(
                &self.scene,
                Some(&self.tool),
                &pose,
                &self.intr,
                scene::frame_seed(self.seed, 2 * seq + k as u64),
                buf,
                stride as usize,
            )?;
            send(
                k,
                Frame {
                    header: FrameHeader::rgb8(
                        mcam,
                        seq,
                        capture_ns,
                        bus::monotonic_ns(),
                        w,
                        h,
                        stride,
                        &self.joints,
                    ),
                    pixels: ring[slot].clone(),
                },
            );
        }
        Ok(())
    }
}

fn run_baseline(a: &PipelineArgs, rate: f64, source: &mut BaseSource) -> Result<Measured> {
    let dir = abs(&a.config_dir)?;
    let tracker_cfg = dir.join("trackers.toml");
    let tracker_text = std::fs::read_to_string(&tracker_cfg)
        .with_context(|| format!("cannot read {}", tracker_cfg.display()))?;
    let rec_path = dir.join("reconstructor.toml");
    let rec_cfg =
        stages::reconstruct::Config::parse(&std::fs::read_to_string(&rec_path)?, &rec_path)?;
    let servo_path = dir.join("servo.toml");
    let servo_cfg =
        stages::servo_config::parse(&std::fs::read_to_string(&servo_path)?, &servo_path)?;
    let arm_path = dir.join("arm.toml");
    let arm_cfg: arm::ArmConfig = toml::from_str(&std::fs::read_to_string(&arm_path)?)
        .map_err(|e| anyhow::anyhow!("{}: {e}", arm_path.display()))?;
    let (_, believed, home) = arm_cfg
        .build()
        .map_err(|e| anyhow::anyhow!("{}: {e}", arm_path.display()))?;
    // As in the process run: with the simulator the arm reports its (home) pose; a
    // replay runs without an arm.
    let arm_ee = matches!(source, BaseSource::Sim(_)).then(|| believed.fk(&home));

    let rt = a.rt_priority;
    // Where each thread goes with --pin-baseline: the processes' cores.
    let core = |c: usize| a.pin_baseline.then_some(c);
    let (track_tx, track_rx) = unbounded::<(usize, EllipseTrack)>();
    let (pose_tx, pose_rx) = unbounded::<(usize, Pose3d)>();
    let mut frame_txs: Vec<Sender<Arc<Frame>>> = Vec::new();
    let mut handles = Vec::new();
    let targets = [("object", TargetId::Object), ("hand", TargetId::Hand)];
    // Tracker i: camera i % 2, target i / 2 (the observer's topic order).
    for i in 0..4 {
        let (tx, rx) = unbounded::<Arc<Frame>>();
        frame_txs.push(tx);
        let camera = if i % 2 == 0 {
            CameraId::Left
        } else {
            CameraId::Right
        };
        let (tname, target) = targets[i / 2];
        let loaded =
            stages::tracker_config::parse(&tracker_text, &tracker_cfg, tname, &|p: &Path| {
                let img = image::open(p).map_err(|e| e.to_string())?.to_rgb8();
                let (w, h) = (img.width() as usize, img.height() as usize);
                Ok((img.into_raw(), w, h))
            })?;
        let out = track_tx.clone();
        let tracker_core = core(if i % 2 == 0 { 1 } else { 0 });
        handles.push((
            format!(
                "tracker-{}-{tname}",
                if i % 2 == 0 { "left" } else { "right" }
            ),
            std::thread::Builder::new()
                .name(format!("tracker{i}"))
                .spawn(move || -> Result<f64> {
                    let _pinned = Affinity::pin(tracker_core)?;
                    set_thread_fifo(rt)?;
                    let mut tracker = vision::Tracker::new(loaded.model, loaded.tracker)?;
                    while let Ok(mut f) = rx.recv() {
                        // Only the newest frame, as the service does.
                        while let Ok(n) = rx.try_recv() {
                            f = n;
                        }
                        // As the service: the frame is in hand, the work starts.
                        let received_ns = bus::monotonic_ns();
                        let h = f.header;
                        let view = vision::RgbView::new(
                            &f.pixels,
                            h.width as usize,
                            h.height as usize,
                            h.stride as usize,
                        )?;
                        let outcome = tracker.step(view);
                        let mut m = stages::track::message(&outcome, &h, camera, target);
                        m.stages.set_received(Stage::Tracker, received_ns);
                        m.stages.set(Stage::Tracker, bus::monotonic_ns());
                        if out.send((i, m)).is_err() {
                            break;
                        }
                    }
                    Ok(thread_cpu_s())
                })?,
        ));
    }
    drop(track_tx);
    let timeout_ns = rec_cfg.timeout_ns;
    // Which pairs each tracker reported (the observer's view of the track topics).
    let seen_tracks: Arc<std::sync::Mutex<[HashSet<u64>; 4]>> = Arc::default();
    let seen_in_thread = seen_tracks.clone();
    let rec_core = core(1);
    handles.push((
        "reconstructor".into(),
        std::thread::Builder::new()
            .name("reconstructor".into())
            .spawn(move || -> Result<f64> {
                let _pinned = Affinity::pin(rec_core)?;
                set_thread_fifo(rt)?;
                let mut ts = [
                    stages::reconstruct::Target::new(TargetId::Object),
                    stages::reconstruct::Target::new(TargetId::Hand),
                ];
                let mut paired = Vec::new();
                let mut solved = Vec::new();
                let tick = Duration::from_nanos(timeout_ns / 2);
                loop {
                    let msg = track_rx.recv_timeout(tick);
                    let now = bus::monotonic_ns();
                    let done = matches!(msg, Err(RecvTimeoutError::Disconnected));
                    // As the service: every track that is in, before solving.
                    for (i, t) in msg.into_iter().chain(track_rx.try_iter()) {
                        if let Ok(mut s) = seen_in_thread.lock() {
                            s[i].insert(t.stamp.seq);
                        }
                        ts[i / 2].pairer.push(t, i % 2 == 0, now, &mut paired)
                    }
                    // Overdue sides are reported on every pass, as the service's tick
                    // does, not only when the tracks pause; on shutdown all of them.
                    for t in ts.iter_mut() {
                        t.pairer
                            .expire(if done { u64::MAX } else { now }, timeout_ns, &mut paired);
                    }
                    for p in paired.drain(..) {
                        let k = match &p {
                            stages::reconstruct::pairing::Paired::Both(l, _)
                            | stages::reconstruct::pairing::Paired::MissingRight(l) => {
                                l.target as usize
                            }
                            stages::reconstruct::pairing::Paired::MissingLeft(r) => {
                                r.target as usize
                            }
                        };
                        // As the service: the input time of a whole pair only, taken
                        // as its own solve starts.
                        let both = matches!(p, stages::reconstruct::pairing::Paired::Both(..));
                        let started_ns = bus::monotonic_ns();
                        let mut pose = ts[k].solve(&rec_cfg, p);
                        if both {
                            pose.stages.set_received(Stage::Reconstructor, started_ns);
                        }
                        pose.stages.set(Stage::Reconstructor, bus::monotonic_ns());
                        solved.push((k, pose));
                    }
                    // Announced once all are solved, as the service does.
                    for kp in solved.drain(..) {
                        if pose_tx.send(kp).is_err() {
                            return Ok(thread_cpu_s());
                        }
                    }
                    if done {
                        return Ok(thread_cpu_s());
                    }
                }
            })?,
    ));
    let warmup = a.warmup;
    // `max`: the servo tells the source which pair its last command came from.
    let (done_tx, done_rx) = unbounded::<u64>();
    let servo_core = core(1);
    let servo_thread = std::thread::Builder::new().name("servo".into()).spawn(
        move || -> Result<(Tally, f64)> {
            let _pinned = Affinity::pin(servo_core)?;
            set_thread_fifo(rt)?;
            let mut servo = servo::Servo::new(servo_cfg.servo)?;
            // The source numbers pairs from 0; the warm-up counts from there.
            let mut tally = Tally {
                first_pair: Some(0),
                ..Tally::default()
            };
            let (mut target, mut hand): (Option<Pose3d>, Option<Pose3d>) = (None, None);
            let mut newest_pose = [None::<u64>; 2];
            let mut sync = stages::servo_sync::PoseSync::new();
            while let Ok(first) = pose_rx.recv() {
                // As the service: every pose that is in is read on one wake-up, and one
                // step per frame, on both of its poses.
                let mut step = false;
                let mut p = first.1;
                let mut read: Vec<(usize, Pose3d)> =
                    std::iter::once(first).chain(pose_rx.try_iter()).collect();
                let received_ns = bus::monotonic_ns();
                // Oldest frame first, as the service.
                read.sort_by_key(|(_, q)| q.stamp.seq);
                for (k, q) in read {
                    tally.pose(k, &q, warmup);
                    newest_pose[k] =
                        Some(newest_pose[k].map_or(q.stamp.seq, |v| v.max(q.stamp.seq)));
                    if k == 0 {
                        target = Some(q)
                    } else {
                        hand = Some(q)
                    }
                    step |= sync.arrived(k, q.stamp.seq);
                    p = q;
                }
                // `max`: a pair is done when both its poses are in and the servo stepped.
                let both = match newest_pose {
                    [Some(a), Some(b)] => Some(a.min(b)),
                    _ => None,
                };
                if !step {
                    continue;
                }
                let input = servo::ServoInput {
                    now_ns: bus::monotonic_ns(),
                    target: target
                        .as_ref()
                        .and_then(|p| stages::servo_io::tracked(p, &servo_cfg.goal_offset)),
                    hand: hand
                        .as_ref()
                        .and_then(|p| stages::servo_io::tracked(p, &nalgebra::Vector3::zeros())),
                    arm_ee,
                };
                let out = servo.step(&input);
                let src = match &hand {
                    Some(h) if out.phase == servo::Phase::GraspPreparation => h,
                    _ => target.as_ref().unwrap_or(&p),
                };
                tally.servo_step(src.stamp.seq, warmup);
                let mut c = ArmVelocityCommand {
                    stamp: src.stamp,
                    stages: src.stages,
                    valid_for_ns: servo_cfg.command_valid_ns,
                    ..Default::default()
                };
                match out.command {
                    servo::ServoCommand::Velocity(t) => {
                        c.linear = t.linear.into();
                        c.angular = t.angular.into();
                    }
                    // The service sends a pose target, not a velocity command, here.
                    servo::ServoCommand::PoseTarget(_) => {
                        if let Some(d) = both {
                            let _ = done_tx.send(d);
                        }
                        continue;
                    }
                    _ => {}
                }
                c.stages.set_received(Stage::Servo, received_ns);
                c.stages.set(Stage::Servo, bus::monotonic_ns());
                tally.command(&c, warmup);
                if let Some(d) = both {
                    let _ = done_tx.send(d);
                }
            }
            Ok((tally, thread_cpu_s()))
        },
    )?;

    // The source, on this thread: pairs at `rate`, stamped as the camera stamps them.
    let total = a.frames + a.warmup;
    let start = Instant::now();
    let mut pair_log: Vec<(u64, u64)> = Vec::with_capacity(total as usize);
    // The probe first: it must not inherit the stages' SCHED_FIFO.
    let probe = StallProbe::start(stall_limit(rate))?;
    // Before the pin: the first call starts the signal thread, which must not inherit it.
    let signals = supervisor::signal_channel()?;
    // The source on the processes' source core, for this run only.
    let _pinned = Affinity::pin(core(0))?;
    if rt.is_some() {
        set_thread_fifo(rt)?;
    }
    let cpu0 = thread_cpu_s();
    // Frame buffers are reused, like the camera's shared-memory samples: a fresh
    // allocation per frame would pay page faults the processes do not pay.
    const POOL: usize = 8;
    let mut pool: [Vec<Arc<Vec<u8>>>; 2] = [Vec::new(), Vec::new()];
    let mut newest_done: Option<u64> = None;
    let mut last_copy = Duration::ZERO;
    let send = |cam: usize, f: Frame| {
        let f = Arc::new(f);
        for (i, tx) in frame_txs.iter().enumerate() {
            if i % 2 == cam {
                let _ = tx.send(f.clone());
            }
        }
    };
    for n in 0..total {
        if let Ok(sig) = signals.try_recv() {
            bail!("interrupted by signal {sig}");
        }
        let due = (rate > 0.0).then(|| start + Duration::from_secs_f64(n as f64 / rate));
        // Recorded frames go into their buffers shortly before the pair's time, as the
        // replay process does with its shared-memory loans.
        if let Some(d) = due
            .and_then(|d| d.checked_sub(recording::schedule::stage_lead(last_copy)))
            .and_then(|at| at.checked_duration_since(Instant::now()))
        {
            std::thread::sleep(d);
        }
        let copy_start = Instant::now();
        let staged = match &*source {
            BaseSource::Pairs(p) => {
                let pair = &p[n as usize % p.len()];
                let slot = n as usize % POOL;
                let mut out = Vec::with_capacity(2);
                for (cam, (h, px)) in pair.iter().enumerate() {
                    let ring = &mut pool[cam];
                    if ring.len() < POOL {
                        ring.push(Arc::new(px.clone()));
                    }
                    match Arc::get_mut(&mut ring[slot]) {
                        Some(buf) if buf.len() == px.len() => buf.copy_from_slice(px),
                        _ => ring[slot] = Arc::new(px.clone()),
                    }
                    out.push((*h, ring[slot].clone()));
                }
                Some(out)
            }
            BaseSource::Sim(_) => None,
        };
        last_copy = copy_start.elapsed();
        if let Some(due) = due {
            if let Some(d) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(d);
            }
        } else if n > 0 {
            let give_up = Instant::now() + Duration::from_secs(2);
            while newest_done.is_none_or(|d| d < n - 1) {
                match done_rx.recv_deadline(give_up) {
                    Ok(s) => newest_done = Some(newest_done.map_or(s, |d| d.max(s))),
                    Err(_) => break,
                }
            }
        }
        let frames = match (&mut *source, staged) {
            (_, Some(mut staged)) => {
                let capture_ns = bus::monotonic_ns();
                let mut mk = || -> Result<Frame> {
                    let (h, pixels) = staged.remove(0);
                    Ok(Frame {
                        header: FrameHeader {
                            seq: n,
                            capture_ns,
                            publish_ns: bus::monotonic_ns(),
                            ..h
                        },
                        pixels,
                    })
                };
                [mk()?, mk()?]
            }
            (BaseSource::Sim(s), None) => {
                s.pair(n, &send)?;
                pair_log.push((n, bus::monotonic_ns()));
                continue;
            }
            (BaseSource::Pairs(_), None) => bail!("recorded pair {n} was not staged"),
        };
        pair_log.push((n, bus::monotonic_ns()));
        for (cam, f) in frames.into_iter().enumerate() {
            send(cam, f);
        }
    }
    let source_cpu = thread_cpu_s() - cpu0;
    if rt.is_some() {
        set_thread_fifo(None)?;
    }
    let wall = start.elapsed().as_secs_f64();
    drop(frame_txs);
    let mut cpu = vec![("source".to_string(), source_cpu)];
    for (name, h) in handles {
        let s = h
            .join()
            .map_err(|_| anyhow::anyhow!("{name} thread panicked"))??;
        cpu.push((name, s));
    }
    let (mut tally, servo_cpu) = servo_thread
        .join()
        .map_err(|_| anyhow::anyhow!("servo thread panicked"))??;
    cpu.push(("servo".into(), servo_cpu));
    if let Ok(s) = seen_tracks.lock() {
        for (i, set) in s.iter().enumerate() {
            tally.tracks[i] = set.iter().filter(|q| **q >= a.warmup).copied().collect();
        }
    }
    // The pairs, as the observer counts them from the camera's head state.
    for (seq, t) in pair_log {
        tally.pair(seq, t, a.warmup);
    }
    let mut m = tally.measured();
    probe.finish(&mut m);
    m.cpu = cpu
        .into_iter()
        .map(|(n, s)| (n, 100.0 * s / wall))
        .collect();
    m.cpu_total_percent = m.cpu.iter().map(|c| c.1).sum();
    Ok(m)
}

// ---------------------------------------------------------------- the command

#[derive(Serialize)]
struct RateResult {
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
struct RoundFigures {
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

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => v[n / 2],
        n => (v[n / 2 - 1] + v[n / 2]) / 2.0,
    }
}

fn p(m: &Measured, s: Span) -> (f64, f64) {
    m.latency
        .get(s)
        .map_or((f64::NAN, f64::NAN), |x| (x.p50_ms, x.p99_ms))
}

/// Where a side's time goes, hop by hop: p50 of each hand-over and of each stage's
/// work (see [`Span::SPLIT`]), on one line.
fn split_row(label: &str, m: &Measured) {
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
fn column(rate: f64) -> String {
    if rate > 0.0 {
        format!("{rate:.0}")
    } else {
        "max".into()
    }
}

fn label(rate: f64) -> String {
    if rate > 0.0 {
        format!("{rate} Hz")
    } else {
        "max".into()
    }
}

fn row(label: &str, rate: f64, m: &Measured) {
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
fn tuning(a: &PipelineArgs) -> String {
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
    if !matches!(a.source.as_str(), "replay" | "sim") {
        bail!("--source {:?}: expected replay or sim", a.source);
    }
    if a.frames < 10 {
        bail!("--frames = {}: at least 10 pairs", a.frames);
    }
    // 0 stands for `max`.
    let mut rates = Vec::new();
    for r in &a.rates {
        let v = match r.trim() {
            "max" if a.source == "replay" => 0.0,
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
    if a.source == "replay" && !a.recording.is_file() {
        bail!(
            "--recording {}: no such file (record one with: grasp run config/record-sim.toml)",
            a.recording.display()
        );
    }
    // Held until the bench returns, so the processes and the baseline run under it alike.
    let _latency = match a.cpu_dma_latency {
        Some(us) => Some(supervisor::pmqos::hold(us).context("--cpu-dma-latency")?),
        None => None,
    };
    let scratch = std::env::temp_dir().join(format!("stereograsp-bench-{}", std::process::id()));
    std::fs::create_dir_all(&scratch)?;
    let mut base_source = if a.no_baseline {
        None
    } else if a.source == "replay" {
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
    };
    let mut results = Vec::new();
    for (k, &rate) in rates.iter().enumerate() {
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
            let multi = run_multi(a, rate, k * a.rounds as usize + round as usize, &scratch)?;
            let one = match &mut base_source {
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
        results.push(RateResult {
            rate_hz: rate,
            ratio_p50,
            ratio_p99,
            multi_process: multi,
            one_process: one,
            rounds: figures,
            zero_drops_every_round,
            kept_up_every_round,
        });
    }
    let _ = std::fs::remove_dir_all(&scratch);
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
    for r in &results {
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
    let best = |f: fn(&RateResult) -> Option<&Measured>| {
        results
            .iter()
            .filter_map(|r| {
                // `f` answers only for a side with no drops and the rate kept in every
                // round; `max` runs reach whatever rate the consumers allow: the median
                // round's rate counts.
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
    };
    let max_multi = best(|r| {
        Some(&r.multi_process).filter(|_| r.zero_drops_every_round.0 && r.kept_up_every_round.0)
    });
    let max_one = best(|r| {
        r.one_process.as_ref().filter(|_| {
            r.zero_drops_every_round.1 == Some(true) && r.kept_up_every_round.1 == Some(true)
        })
    });
    println!(
        "highest rate with zero drops: processes {}, one process {}",
        max_multi.map_or("none".into(), |v| format!("{v:.0} Hz")),
        max_one.map_or("none".into(), |v| format!("{v:.0} Hz"))
    );
    for r in &results {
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
    if let Some(path) = &a.json {
        let v = serde_json::json!({
            "source": a.source,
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

#[cfg(test)]
mod affinity_tests {
    use super::Affinity;

    fn cores() -> usize {
        // SAFETY: CPU_COUNT reads the set it is given.
        unsafe { libc::CPU_COUNT(&Affinity::allowed().unwrap()) as usize }
    }

    /// A pinned baseline thread runs on its core; the source's thread gets its cores
    /// back after its run.
    #[test]
    fn a_pin_holds_until_dropped() {
        let before = cores();
        // The first core this thread may use (a cpuset or taskset may leave out 0).
        let set = Affinity::allowed().unwrap();
        // SAFETY: CPU_ISSET reads the set it is given, at indices below its size.
        let first = (0..libc::CPU_SETSIZE as usize)
            .find(|&c| unsafe { libc::CPU_ISSET(c, &set) })
            .unwrap();
        {
            let _p = Affinity::pin(Some(first)).unwrap();
            assert_eq!(cores(), 1);
            // SAFETY: sched_getcpu has no preconditions.
            assert_eq!(unsafe { libc::sched_getcpu() }, first as i32);
        }
        assert_eq!(cores(), before);
        let _q = Affinity::pin(None).unwrap();
        assert_eq!(cores(), before, "None leaves the thread as it is");
    }
}
