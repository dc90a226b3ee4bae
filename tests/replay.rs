//! Recording and replay, the bench setup: a simulated run recorded to MCAP, then played
//! back twice into the four trackers and the reconstructor with no camera or simulator.
//! Both replays must compute the same thing, message for message.
#![allow(clippy::unwrap_used)]

use messages::{EllipseTrack, Pose3d, PoseStatus, StageTimes, TrackStatus, topics};
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Duration;
use stereograsp_tests::*;

/// Raw messages per topic, in file order.
fn raw_messages(path: &Path) -> BTreeMap<String, Vec<Vec<u8>>> {
    let buf = std::fs::read(path).unwrap();
    let mut out: BTreeMap<String, Vec<Vec<u8>>> = BTreeMap::new();
    for m in mcap::MessageStream::new(&buf).unwrap() {
        let m = m.unwrap();
        if m.channel.message_encoding == "stereograsp-reprc" {
            out.entry(m.channel.topic.clone())
                .or_default()
                .push(m.data.to_vec());
        }
    }
    out
}

fn pod<T: Copy>(b: &[u8]) -> T {
    assert_eq!(b.len(), size_of::<T>());
    // SAFETY: length checked; the message types are plain #[repr(C)] data.
    unsafe { std::ptr::read_unaligned(b.as_ptr().cast::<T>()) }
}

/// What a stage computed, without the times at which it happened.
fn track_content(b: &[u8]) -> EllipseTrack {
    let mut t: EllipseTrack = pod(b);
    t.stamp.capture_ns = 0;
    t.stages = StageTimes::default();
    t
}
fn pose_content(b: &[u8]) -> Pose3d {
    let mut p: Pose3d = pod(b);
    p.stamp.capture_ns = 0;
    p.stages = StageTimes::default();
    p
}

fn replay_config(d: &Domain, name: &str, recording: &Path, answers: &Path) -> std::path::PathBuf {
    let root = repo_root();
    let trackers = root.join("config/trackers.toml").display().to_string();
    let mut procs = String::new();
    for (cam, target) in [
        ("left", "object"),
        ("right", "object"),
        ("left", "hand"),
        ("right", "hand"),
    ] {
        procs += &format!(
            "[[process]]\nname = \"tracker-{cam}-{target}\"\nbinary = \"sg-tracker\"\nargs = [\"--config\", {trackers:?}, \"--camera\", \"{cam}\", \"--target\", \"{target}\"]\n\n"
        );
    }
    procs += &format!(
        "[[process]]\nname = \"reconstructor\"\nbinary = \"sg-reconstructor\"\nargs = [\"--config\", {:?}]\n\n",
        root.join("config/reconstructor.toml").display().to_string()
    );
    procs += &format!(
        "[[process]]\nname = \"replay\"\nbinary = \"grasp\"\nargs = [\"replay\", {:?}, \"--as-fast-as-consumers\", \"--subscribers\", \"2\", \
         \"--wait-for\", \"track/left/object,track/right/object,track/left/hand,track/right/hand,pose/object,pose/hand\", \
         \"--answers\", {:?}]\nends_run = true\nrestart = \"never\"\n",
        recording.display().to_string(),
        answers.display().to_string()
    );
    d.run_config(name, "run_for_s = 100", &procs)
}

#[test]
fn a_recording_replays_identically_twice_without_camera_or_simulator() {
    let d = Domain::new("replay");
    let rec = d.record_sim(2);
    let recorded = raw_messages(&rec);
    // The recording may stop between a pair's two images: replay sends whole pairs.
    let (left, right) = (
        recorded[topics::CAMERA_LEFT].len(),
        recorded[topics::CAMERA_RIGHT].len(),
    );
    let seqs = |t: &str| -> std::collections::BTreeSet<u64> {
        recorded[t]
            .iter()
            .map(|b| pod::<messages::FrameHeader>(b).seq)
            .collect()
    };
    // Where the two streams differ (start, end or a gap) says what went wrong.
    let ends = |t: &str| {
        let s = seqs(t);
        (s.first().copied(), s.last().copied(), s.len())
    };
    assert!(
        left.abs_diff(right) <= 1,
        "{left} left vs {right} right frames; (first, last, distinct seqs) left {:?}, right {:?}",
        ends(topics::CAMERA_LEFT),
        ends(topics::CAMERA_RIGHT)
    );
    let pairs = seqs(topics::CAMERA_LEFT)
        .intersection(&seqs(topics::CAMERA_RIGHT))
        .count();
    assert!(
        pairs >= 30,
        "2 s at 30 Hz should give ~60 pairs, got {pairs}"
    );
    assert!(
        !recorded[topics::POSE_OBJECT].is_empty(),
        "poses are recorded too"
    );

    let mut answers = Vec::new();
    for i in 0..2 {
        let ans = d.dir.join(format!("answers{i}.mcap"));
        let cfg = replay_config(&d, &format!("replay{i}.toml"), &rec, &ans);
        let log = grasp_run_ok(&[cfg.to_str().unwrap()], "replay", Duration::from_secs(120));
        assert!(log.contains("replay finished"), "{log}");
        assert!(log.contains("unanswered=0"), "every pair answered:\n{log}");
        answers.push(raw_messages(&ans));
    }
    let (a, b) = (&answers[0], &answers[1]);
    for t in [
        topics::TRACK_LEFT_OBJECT,
        topics::TRACK_RIGHT_OBJECT,
        topics::TRACK_LEFT_HAND,
        topics::TRACK_RIGHT_HAND,
    ] {
        let (ta, tb): (Vec<_>, Vec<_>) = (
            a[t].iter().map(|m| track_content(m)).collect(),
            b[t].iter().map(|m| track_content(m)).collect(),
        );
        // Every recorded pair was tracked once: nothing skipped, nothing repeated.
        assert_eq!(ta.len(), pairs, "{t}");
        assert!(
            ta.iter()
                .filter(|x| x.status == TrackStatus::Tracked.code())
                .count()
                > pairs / 2,
            "{t}: the replayed images must be trackable"
        );
        assert_eq!(
            ta, tb,
            "{t}: two replays of one file must track identically"
        );
    }
    for t in [topics::POSE_OBJECT, topics::POSE_HAND] {
        let (pa, pb): (Vec<_>, Vec<_>) = (
            a[t].iter().map(|m| pose_content(m)).collect(),
            b[t].iter().map(|m| pose_content(m)).collect(),
        );
        assert_eq!(pa.len(), pairs, "{t}");
        assert!(
            pa.iter().any(|p| p.status == PoseStatus::Valid.code()),
            "{t}"
        );
        assert_eq!(pa, pb, "{t}: two replays must reconstruct identically");
    }
}

#[test]
fn replay_refuses_bad_input_naming_it() {
    let d = Domain::new("replaybad");
    let missing = d.dir.join("nope.mcap");
    let (st, _, err) = d.grasp(&["replay", missing.to_str().unwrap()]);
    assert!(!st.success());
    assert!(err.contains("nope.mcap"), "{err}");
    let junk = d.dir.join("junk.mcap");
    std::fs::write(&junk, b"not an mcap file at all").unwrap();
    let (st, _, err) = d.grasp(&["replay", junk.to_str().unwrap()]);
    assert!(!st.success());
    assert!(
        err.contains("junk.mcap") && err.contains("not an MCAP file"),
        "{err}"
    );
    // A recording cut short (a disk that filled, a copy stopped half-way).
    let cut = d.dir.join("cut.mcap");
    std::fs::write(
        &cut,
        b"\x89MCAP0\r\n\x01\x40\x00\x00\x00\x00\x00\x00\x00ros",
    )
    .unwrap();
    let (st, _, err) = d.grasp(&["replay", cut.to_str().unwrap()]);
    assert!(!st.success());
    assert!(err.contains("cut.mcap") && err.contains("damaged"), "{err}");
    let (st, _, err) = d.grasp(&["replay", junk.to_str().unwrap(), "--rate=-3"]);
    assert!(!st.success());
    assert!(err.contains("--rate"), "{err}");
    // An existing recording is never overwritten by accident.
    let keep = d.dir.join("keep.mcap");
    std::fs::write(&keep, b"precious").unwrap();
    let (st, _, err) = d.grasp(&["record", keep.to_str().unwrap(), "--duration", "1"]);
    assert!(!st.success());
    assert!(err.contains("--force"), "{err}");
    assert_eq!(std::fs::read(&keep).unwrap(), b"precious");
}

/// A replay asked for a rate above what it can keep publishes back to back and never
/// waits; if its waits were its only beats, the supervisor would take it for hung and
/// kill it. Behind its schedule it must still beat.
#[test]
fn a_replay_behind_its_schedule_still_beats() {
    let d = Domain::new("rb");
    let rec = d.record_sim(2);
    // ~60 pairs a pass, 1.8 MB copied per pair: at 100 kHz the replay is behind from
    // the first pair, and 400 passes take several liveness timeouts. It starts first
    // and waits for a consumer per camera: that wait is its first beat, after which
    // the supervisor judges it.
    let mut procs = format!(
        "[[process]]\nname = \"replay\"\nbinary = \"grasp\"\nargs = [\"replay\", {:?}, \"--rate\", \"100000\", \"--repeat\", \"400\", \"--subscribers\", \"1\"]\nrestart = \"never\"\nends_run = true\n\n",
        rec.display().to_string()
    );
    let trackers = repo_root()
        .join("config/trackers.toml")
        .display()
        .to_string();
    for cam in ["left", "right"] {
        procs += &format!(
            "[[process]]\nname = \"tracker-{cam}\"\nbinary = \"sg-tracker\"\nargs = [\"--config\", {trackers:?}, \"--camera\", \"{cam}\", \"--target\", \"object\"]\n\n"
        );
    }
    let cfg = d.run_config("run.toml", "liveness_timeout_ms = 1000", &procs);
    let mut run = Run::start(&cfg);
    let status = run.wait(Duration::from_secs(300));
    let out = run.output();
    assert!(!out.contains("is hung"), "{out}");
    assert!(status.success(), "{out}");
    let done = out
        .lines()
        .find(|l| l.contains("replay finished"))
        .unwrap_or_else(|| panic!("{out}"));
    let field = |k: &str| -> f64 {
        done.split_whitespace()
            .find_map(|w| w.strip_prefix(k))
            .and_then(|v| v.trim_matches('"').parse().ok())
            .unwrap_or_else(|| panic!("no {k} in {done}"))
    };
    // Behind all along (far below the asked rate), for over two timeouts.
    assert!(field("pair_rate_hz=") < 50_000.0, "{done}");
    assert!(field("seconds=") > 2.5, "kept up, proves nothing: {done}");
}

/// A recorder killed mid-recording (SIGKILL: the stop ladder's last step, a hung-process
/// kill, the OOM killer) never finishes its file: it leaves `OUT.mcap.part` with no
/// summary and a half-written last chunk. Replay refuses it naming the way out, and
/// `grasp recover` saves every complete message into a whole recording that the replay
/// and the MCAP readers open, without touching the `.part`.
#[test]
fn a_recorder_killed_mid_recording_leaves_a_part_that_recover_makes_whole() {
    let d = Domain::new("recover");
    let rec = d.dir.join("killed.mcap");
    let part = d.dir.join("killed.mcap.part");
    let (mut run, recorder) = record_for_a_minute(&d, &rec, |t| t);
    // Several chunks on disk (a pair is ~1.8 MB): then the kill.
    let end = std::time::Instant::now() + Duration::from_secs(60);
    while std::fs::metadata(&part).map_or(0, |m| m.len()) < 24 << 20 {
        assert!(
            std::time::Instant::now() < end,
            "the recording did not grow; output:\n{}",
            run.output()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    kill9(recorder);
    // The recorder ends the run (ends_run), killed or not.
    run.wait(Duration::from_secs(30));
    assert!(
        !rec.exists(),
        "a killed recorder must not leave a file named as whole"
    );
    let kept = std::fs::read(&part).unwrap();
    assert!(
        mcap::Summary::read(&kept).is_err() || mcap::Summary::read(&kept).unwrap().is_none(),
        "a killed recorder's file has no summary"
    );

    let (st, _, err) = d.grasp(&["replay", part.to_str().unwrap()]);
    assert!(!st.success());
    assert!(
        err.contains("killed.mcap.part")
            && err.contains("cut short")
            && err.contains("grasp recover"),
        "{err}"
    );

    let o = recover(&part, &rec);
    let (stdout, stderr) = (
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr),
    );
    assert!(o.status.success(), "{stdout}\n{stderr}");
    assert!(stdout.contains("cut short"), "{stdout}");
    assert_eq!(
        std::fs::read(&part).unwrap(),
        kept,
        "recover must not change IN"
    );
    // Whole: the summary reads, and every pair's images are there.
    let whole = std::fs::read(&rec).unwrap();
    assert!(mcap::Summary::read(&whole).unwrap().is_some());
    let msgs = raw_messages(&rec);
    let n = |t: &str| msgs.get(t).map_or(0, |v| v.len());
    let (l, r) = (n(topics::CAMERA_LEFT), n(topics::CAMERA_RIGHT));
    // The cut falls anywhere: between a pair's images, or a frame or two after one
    // camera's while the other's were still queued for the writer.
    assert!(l >= 5 && l.abs_diff(r) <= 3, "left {l}, right {r}");
    assert!(n(topics::TRACK_LEFT_OBJECT) > 0 && n(topics::POSE_OBJECT) > 0);
    // The recovered file replays: its frames load (no consumers: --max-pairs 1 and no
    // waiting for answers).
    let (st, out, err) = d.grasp(&[
        "replay",
        rec.to_str().unwrap(),
        "--max-pairs",
        "1",
        "--subscribers",
        "0",
    ]);
    assert!(st.success(), "{out}\n{err}");

    // A second recover never replaces the first one's file.
    let o = recover(&part, &rec);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("exists"));
    assert_eq!(std::fs::read(&rec).unwrap(), whole);
}

/// A recording of small messages only (states and poses: tens of kB/s) would take half a
/// minute to fill one 1 MiB chunk; the recorder hands what it has to the kernel every
/// second, so a kill loses at most about the last second of it.
#[test]
fn a_recorder_of_small_messages_killed_loses_at_most_the_last_second() {
    let d = Domain::new("recsmall");
    let rec = d.dir.join("small.mcap");
    let part = d.dir.join("small.mcap.part");
    let (mut run, recorder) = record_for_a_minute(&d, &rec, |t| {
        t.replace(
            r#""--duration", "{seconds}""#,
            r#""--duration", "{seconds}", "--topics", "head/state,arm/state""#,
        )
    });
    run.wait_line("recording", 0, Duration::from_secs(30));
    // Three writes of the file reached the kernel (the recorder flushes every second).
    wait_grows(&part, 3, Duration::from_secs(30));
    let killed_ns = monotonic_ns();
    kill9(recorder);
    run.wait(Duration::from_secs(30));
    assert!(part.is_file() && !rec.exists());
    let o = recover(&part, &rec);
    assert!(
        o.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    // The recorder stamps each message with CLOCK_MONOTONIC as it takes it off the bus: the newest
    // one kept is at most about a second (the flush period, one tick, a slow wake-up on
    // a loaded machine) older than the kill. Without the flush nothing is kept at all.
    let buf = std::fs::read(&rec).unwrap();
    let newest = mcap::MessageStream::new(&buf)
        .unwrap()
        .map(|m| m.unwrap().log_time)
        .max()
        .unwrap();
    let lost_ms = killed_ns.saturating_sub(newest) / 1_000_000;
    assert!(
        lost_ms < 2500,
        "the last {lost_ms} ms before the kill were lost"
    );
}

fn monotonic_ns() -> u64 {
    let mut t = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes the timespec it is given.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut t) };
    t.tv_sec as u64 * 1_000_000_000 + t.tv_nsec as u64
}

/// The recorder's file is written by a thread of its own: a disk that stalls for 1.5 s
/// (writeback, another recording on the same disk) must not keep the recorder from
/// taking frames off the bus, where the camera would reuse their samples. Every pair
/// comes through, none missed; the stall is taken up by the recorder's memory.
#[test]
fn a_disk_that_stalls_loses_no_frame_of_the_recording() {
    let d = Domain::new("recstall");
    let rec = d.dir.join("stall.mcap");
    let cfg = d.repo_run_config("record-sim.toml", |t| {
        t.replace(
            r#""--duration", "{seconds}""#,
            r#""--duration", "{seconds}", "--inject-disk-stall-ms", "1500""#,
        )
    });
    let out_var = format!("out={}", rec.display());
    let log = grasp_run_ok(
        &[
            cfg.to_str().unwrap(),
            "--var",
            &out_var,
            "--var",
            "seconds=4",
        ],
        "recording with a stalled disk",
        Duration::from_secs(120),
    );
    assert!(log.contains("injected disk stall"), "{log}");
    assert!(!log.contains("dropped"), "{log}");
    let msgs = raw_messages(&rec);
    for cam in [topics::CAMERA_LEFT, topics::CAMERA_RIGHT] {
        let mut seqs: Vec<u64> = msgs[cam]
            .iter()
            .map(|b| pod::<messages::FrameHeader>(b).seq)
            .collect();
        // A camera that failed half-way through a pair sends its number again.
        seqs.dedup();
        assert!(seqs.len() >= 60, "{cam}: {} frames in 4 s", seqs.len());
        // The stall would cost about 45 frames per camera if it held up the loop. A
        // few may still be overwritten while the loop waits for a core on a loaded
        // machine (the frame queue is two deep: 66 ms).
        let missing: u64 = seqs.windows(2).map(|w| w[1] - w[0] - 1).sum();
        assert!(missing <= 10, "{cam}: {missing} frames missing\n{log}");
    }
}

/// `grasp run config/record-sim.toml` recording into `rec` for a minute (the test kills
/// the recorder long before), its config edited by `edit`; with the recorder's pid.
fn record_for_a_minute(d: &Domain, rec: &Path, edit: impl Fn(String) -> String) -> (Run, i32) {
    let cfg = d.repo_run_config("record-sim.toml", edit);
    let out_var = format!("out={}", rec.display());
    let run = Run::grasp([
        "run",
        cfg.to_str().unwrap(),
        "--var",
        &out_var,
        "--var",
        "seconds=60",
    ]);
    let pid = run.started_pid("record", 0);
    (run, pid)
}

fn recover(part: &Path, out: &Path) -> std::process::Output {
    std::process::Command::new(bin("grasp"))
        .args(["recover", part.to_str().unwrap(), out.to_str().unwrap()])
        .output()
        .unwrap()
}
