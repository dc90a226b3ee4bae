//! The simulated world under `grasp run`: camera/head and arm processes.
#![allow(clippy::unwrap_used)]

use std::time::{Duration, Instant};
use stereograsp_tests::*;

fn sim_config(d: &Domain) -> std::path::PathBuf {
    let root = repo_root();
    d.run_config(
        "sim.toml",
        "",
        &format!(
            r#"
[[process]]
name = "camera"
binary = {cam:?}
args = ["--config", {cc:?}]

[[process]]
name = "arm"
binary = {arm:?}
args = ["--config", {ac:?}, "--rate-hz", "200"]
"#,
            cam = bin("sg-camera").display().to_string(),
            arm = bin("sg-arm").display().to_string(),
            cc = root.join("config/camera.toml").display().to_string(),
            ac = root.join("config/arm.toml").display().to_string(),
        ),
    )
}

#[test]
fn cameras_publish_at_the_configured_rate_and_the_arm_follows_velocity_commands() {
    let d = Domain::new("sim");
    let mut run = Run::start(&sim_config(&d));
    run.wait_line("camera ready", 0, Duration::from_secs(30));
    run.wait_line("arm ready", 0, Duration::from_secs(30));
    for topic in ["camera/left", "camera/right"] {
        let (status, out, err) = d.grasp(&["hz", topic, "--duration", "3"]);
        assert!(status.success(), "{err}");
        let rate = hz_median_window_rate(&out);
        assert!((rate - 30.0).abs() < 3.0, "{topic}: {rate} Hz\n{out}");
    }

    let bus = bus::Bus::open(
        &bus::BusOptions {
            config_file: Some(d.iceoryx_config()),
            prefix: Some(d.prefix.clone()),
            ..Default::default()
        },
        "test-servo",
    )
    .unwrap();
    let cmd = bus
        .publisher::<messages::ArmVelocityCommand>(messages::topics::ARM_VELOCITY)
        .unwrap();
    let state = bus
        .subscriber::<messages::ArmState>(messages::topics::ARM_STATE)
        .unwrap();
    let latest = |timeout: Duration| {
        let end = Instant::now() + timeout;
        loop {
            if let Some(s) = state.latest().unwrap() {
                return s;
            }
            assert!(Instant::now() < end, "no arm state");
            std::thread::sleep(Duration::from_millis(10));
        }
    };
    let before = latest(Duration::from_secs(10));
    // 4 cm/s upward for 1 s, renewed every 20 ms with a 100 ms validity horizon.
    let start = Instant::now();
    let mut seq = 0;
    while start.elapsed() < Duration::from_secs(1) {
        cmd.send(messages::ArmVelocityCommand {
            seq,
            linear: [0.0, 0.0, 0.04],
            valid_for_ns: 100_000_000,
            ..Default::default()
        })
        .unwrap();
        seq += 1;
        std::thread::sleep(Duration::from_millis(20));
    }
    // The horizon runs out: the arm must come to rest on its own — a state stamped
    // after the last command's horizon, every joint still.
    let horizon_end = bus::monotonic_ns() + 100_000_000;
    let rest = Instant::now() + Duration::from_secs(5);
    let after = loop {
        let s = latest(Duration::from_secs(5));
        if s.time_ns > horizon_end && s.joint_velocities.iter().all(|v| v.abs() < 1e-9) {
            break s;
        }
        assert!(
            Instant::now() < rest,
            "the arm did not come to rest within 5 s of the horizon: {:?}",
            s.joint_velocities
        );
    };
    let dz = after.tcp_position[2] - before.tcp_position[2];
    let dxy = ((after.tcp_position[0] - before.tcp_position[0]).powi(2)
        + (after.tcp_position[1] - before.tcp_position[1]).powi(2))
    .sqrt();
    assert!((dz - 0.04).abs() < 0.012, "moved {dz} m up, expected ~0.04");
    assert!(dxy < 0.005, "drifted {dxy} m sideways");
    assert!(
        after.joint_velocities.iter().all(|v| v.abs() < 1e-9),
        "still moving: {:?}",
        after.joint_velocities
    );
    drop((cmd, state, bus));

    run.signal(libc::SIGINT);
    assert!(
        run.wait(Duration::from_secs(30)).success(),
        "{}",
        run.output()
    );
    let (status, _, _) = d.grasp(&["topics"]);
    assert!(status.success());
    assert!(d.shm_files().is_empty(), "left behind: {:?}", d.shm_files());
}

#[test]
fn a_bad_camera_config_is_refused_naming_the_key() {
    let d = Domain::new("bcam");
    let text = std::fs::read_to_string(repo_root().join("config/camera.toml"))
        .unwrap()
        .replace("rate_hz = 30.0", "rate_hz = \"fast\"")
        .replace(
            "scene = \"scenes/default.toml\"",
            &format!(
                "scene = {:?}",
                repo_root()
                    .join("config/scenes/default.toml")
                    .display()
                    .to_string()
            ),
        );
    let bad = d.dir.join("camera-bad.toml");
    std::fs::write(&bad, text).unwrap();
    let out = std::process::Command::new(bin("sg-camera"))
        .arg("--config")
        .arg(&bad)
        .args(d.bus_args())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("camera-bad.toml") && err.contains("rate_hz"),
        "{err}"
    );
}

#[test]
fn the_files_source_replays_pngs_with_their_recorded_head_angles() {
    let d = Domain::new("files");
    let rec = d.dir.join("rec");
    for side in ["left", "right"] {
        std::fs::create_dir_all(rec.join(side)).unwrap();
        for i in 0..3u8 {
            let img = image::RgbImage::from_pixel(
                640,
                480,
                image::Rgb([10 * i, 100, if side == "left" { 1 } else { 2 }]),
            );
            img.save(rec.join(side).join(format!("{i:04}.png")))
                .unwrap();
        }
    }
    std::fs::write(
        rec.join("joints.csv"),
        "# lp, lt, rp, rt\n0.1, -0.2, 0.0, -0.2\n0.11,-0.2,0.01,-0.2\n0.12,-0.2,0.02,-0.2\n",
    )
    .unwrap();
    let cam_cfg = std::fs::read_to_string(repo_root().join("config/camera.toml"))
        .unwrap()
        .replace("source = \"sim\"", "source = \"files\"")
        .replace(
            "initial = \"fixate-target\"",
            "initial = [0.0, 0.0, 0.0, 0.0]",
        )
        .replace(
            "# [files]\n# dir = \"../recordings/bench1\"",
            "[files]\ndir = \"rec\"",
        );
    let cam_path = d.dir.join("camera-files.toml");
    std::fs::write(&cam_path, cam_cfg).unwrap();
    let cfg = d.run_config(
        "files.toml",
        "",
        &format!(
            "[[process]]\nname = \"camera\"\nbinary = {:?}\nargs = [\"--config\", {:?}]\n",
            bin("sg-camera").display().to_string(),
            cam_path.display().to_string()
        ),
    );
    let _run = Run::start(&cfg);
    let (status, out, err) = d.grasp(&["echo", "camera/left", "--count", "6"]);
    assert!(status.success(), "{err}");
    let lines: Vec<&str> = out.lines().collect();
    assert_eq!(lines.len(), 6, "{out}");
    assert!(
        lines
            .iter()
            .all(|l| l.contains("payload=921600B") && l.contains("head_joint_count: 4")),
        "{out}"
    );
    // Frame k carries the angles of line k % 3 of joints.csv.
    for l in &lines {
        let seq: u64 = l
            .split("seq: ")
            .nth(1)
            .unwrap()
            .split(',')
            .next()
            .unwrap()
            .parse()
            .unwrap();
        let want = format!(
            "head_joints: [{}, -0.2,",
            [0.1, 0.11, 0.12][(seq % 3) as usize]
        );
        assert!(l.contains(&want), "frame {seq}: {l}");
    }
}
