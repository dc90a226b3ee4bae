//! The four CAMSHIFT tracker processes on live simulated frames under `grasp run`.
#![allow(clippy::unwrap_used)]

use std::time::Duration;
use stereograsp_tests::*;

const INSTANCES: [(&str, &str); 4] = [
    ("left", "object"),
    ("right", "object"),
    ("left", "hand"),
    ("right", "hand"),
];

fn trackers(root: &std::path::Path) -> String {
    INSTANCES
        .iter()
        .map(|(c, t)| {
            format!(
                "[[process]]\nname = \"tracker-{c}-{t}\"\nbinary = {:?}\nargs = [\"--config\", {:?}, \"--camera\", \"{c}\", \"--target\", \"{t}\"]\n\n",
                bin("sg-tracker").display().to_string(),
                root.join("config/trackers.toml").display().to_string()
            )
        })
        .collect()
}

fn camera_and_arm(root: &std::path::Path) -> String {
    format!(
        "[[process]]\nname = \"camera\"\nbinary = {:?}\nargs = [\"--config\", {:?}]\n\n[[process]]\nname = \"arm\"\nbinary = {:?}\nargs = [\"--config\", {:?}]\n\n",
        bin("sg-camera").display().to_string(),
        root.join("config/camera.toml").display().to_string(),
        bin("sg-arm").display().to_string(),
        root.join("config/arm.toml").display().to_string(),
    )
}

#[test]
fn four_trackers_follow_object_and_hand_at_the_camera_rate() {
    let d = Domain::new("trk");
    let root = repo_root();
    let cfg = d.run_config(
        "track.toml",
        "",
        &(camera_and_arm(&root) + &trackers(&root)),
    );
    let run = Run::start(&cfg);
    for (c, t) in INSTANCES {
        run.wait_line(
            &format!("[tracker-{c}-{t}]  INFO target acquired"),
            0,
            Duration::from_secs(30),
        );
    }
    let pids: Vec<i32> = INSTANCES
        .iter()
        .map(|(c, t)| run.started_pid(&format!("tracker-{c}-{t}"), 0))
        .collect();
    let cpu0: Vec<f64> = pids.iter().map(|&p| cpu_seconds(p)).collect();
    // All four rates measured over the same 3 s.
    let handles: Vec<_> = INSTANCES
        .iter()
        .map(|(c, t)| {
            let topic = format!("track/{c}/{t}");
            let args = d.bus_args();
            std::thread::spawn(move || {
                let out = std::process::Command::new(bin("grasp"))
                    .args(["hz", &topic, "--duration", "6"])
                    .args(&args)
                    .output()
                    .unwrap();
                (topic, String::from_utf8_lossy(&out.stdout).into_owned())
            })
        })
        .collect();
    for h in handles {
        let (topic, out) = h.join().unwrap();
        let rate = hz_median_window_rate(&out);
        assert!((rate - 30.0).abs() < 3.0, "{topic}: {rate} Hz\n{out}");
    }
    for (i, &p) in pids.iter().enumerate() {
        assert!(alive(p), "tracker {p} died:\n{}", run.output());
        // ~180 frames in 6 s; tracking a window costs well under a millisecond each
        // (docs/benchmarks.md), so anything near a busy core means polling.
        let used = cpu_seconds(p) - cpu0[i];
        assert!(used < 0.45, "tracker {p} used {used} s of CPU in 6 s");
        eprintln!(
            "tracker pid {p}: {:.1} % of a core while tracking at 30 Hz",
            used / 6.0 * 100.0
        );
    }
    for (c, t) in INSTANCES {
        let (status, out, err) = d.grasp(&["echo", &format!("track/{c}/{t}"), "--count", "3"]);
        assert!(status.success(), "{err}");
        for l in out.lines() {
            assert!(l.contains("status: 1,"), "{c}/{t} not tracked: {l}");
        }
    }
    assert!(!run.output().contains("target lost"), "{}", run.output());
}

#[test]
fn trackers_without_frames_sleep() {
    let d = Domain::new("idle");
    let root = repo_root();
    let cfg = d.run_config("idle.toml", "", &trackers(&root));
    let run = Run::start(&cfg);
    let pids: Vec<i32> = INSTANCES
        .iter()
        .map(|(c, t)| run.started_pid(&format!("tracker-{c}-{t}"), 0))
        .collect();
    for (c, t) in INSTANCES {
        run.wait_line(
            &format!("[tracker-{c}-{t}]  INFO tracker ready"),
            0,
            Duration::from_secs(30),
        );
    }
    let before: Vec<f64> = pids.iter().map(|&p| cpu_seconds(p)).collect();
    std::thread::sleep(Duration::from_secs(3));
    for (i, &p) in pids.iter().enumerate() {
        let used = cpu_seconds(p) - before[i];
        // Blocked in the WaitSet: only the 1 s frame-deadline wake-ups cost anything.
        assert!(
            used < 0.05,
            "tracker {p} used {used} s of CPU in 3 s without frames"
        );
    }
}
