//! `grasp eval`: N randomized scenes, each a full multi-process closed-loop run under
//! the supervisor, with success rate and error distributions.
//!
//! Per scene, from `--seed` and the scene index: the target's position on the table,
//! yaw, length, thickness and colour (within the orange family the object tracker is
//! configured for), the head's starting pan/tilt (a few degrees off the target), and
//! the arm's believed base (0–3 cm and 0–5° from the true one). Everything else is the
//! default run (`config/grasp.toml`). A scene succeeds when the servo reports
//! convergence and the TRUE hand is within 1 cm and 3° of the TRUE goal.

use anyhow::{Context, Result, bail};
use messages::summary::RunSummary;
use serde::Serialize;
use std::path::{Path, PathBuf};
use toml::Value;

#[derive(clap::Args, Debug)]
pub struct EvalArgs {
    /// How many scenes.
    #[arg(long, default_value_t = 10)]
    scenes: u32,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// The run config every scene starts from.
    #[arg(long, default_value = "config/grasp.toml")]
    base: PathBuf,
    /// Write the results (JSON) here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Keep each scene's configs and summary in this folder (default: a temp folder,
    /// removed afterwards).
    #[arg(long)]
    keep: Option<PathBuf>,
    /// iceoryx2 prefix for the runs (each scene runs after the previous has ended).
    #[arg(long, default_value = "sgeval_")]
    bus_prefix: String,
}

#[derive(Debug, Serialize)]
struct SceneParams {
    index: u32,
    target_position_m: [f64; 3],
    target_yaw_deg: f64,
    target_length_m: f64,
    target_diameter_m: f64,
    target_color: [i64; 3],
    head_offset_deg: [f64; 4],
    base_error_m: [f64; 3],
    base_error_yaw_deg: f64,
}

#[derive(Debug, Serialize)]
struct SceneResult {
    params: SceneParams,
    outcome: String,
    success: bool,
    elapsed_s: f64,
    final_position_error_m: f64,
    final_angle_error_deg: f64,
    target_position_error_m: f64,
    target_axis_error_deg: f64,
    initial_theta_deg: f64,
}

fn read_toml(p: &Path) -> Result<Value> {
    let text =
        std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))?;
    toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))
}

fn write_toml(p: &Path, v: &Value) -> Result<()> {
    std::fs::write(p, toml::to_string(v)?).with_context(|| format!("cannot write {}", p.display()))
}

fn table<'a>(v: &'a mut Value, key: &str, file: &str) -> Result<&'a mut toml::Table> {
    v.get_mut(key)
        .and_then(|t| t.as_table_mut())
        .with_context(|| format!("{file}: no [{key}] table"))
}

fn arr(xs: &[f64]) -> Value {
    Value::Array(xs.iter().map(|x| Value::Float(*x)).collect())
}

/// Writes one scene's configs into `dir` and returns its run config.
fn prepare(base: &Path, dir: &Path, p: &SceneParams, prefix: &str) -> Result<PathBuf> {
    let repo = base
        .parent()
        .and_then(|c| c.parent())
        .unwrap_or_else(|| Path::new("."))
        .to_path_buf();
    let cfg_dir = repo.join("config");
    let scene_path = scene_file(&cfg_dir, dir, p)?;
    let cam_path = camera_file(&cfg_dir, dir, p, &scene_path)?;
    let arm_path = arm_file(&cfg_dir, dir, p)?;
    let servo_path = servo_file(&cfg_dir, dir)?;
    let files = Files {
        repo: &repo,
        cfg_dir: &cfg_dir,
        camera: &cam_path,
        arm: &arm_path,
        servo: &servo_path,
    };
    run_file(base, dir, prefix, &files)
}

/// The scene: the default one with the target changed.
fn scene_file(cfg_dir: &Path, dir: &Path, p: &SceneParams) -> Result<PathBuf> {
    let scene_src = cfg_dir.join("scenes/default.toml");
    let mut scene = read_toml(&scene_src)?;
    let objects = scene
        .get_mut("objects")
        .and_then(|o| o.as_array_mut())
        .context("default scene: no [[objects]]")?;
    let target = objects
        .iter_mut()
        .find(|o| o.get("role").and_then(|r| r.as_str()) == Some("target"))
        .and_then(|o| o.as_table_mut())
        .context("default scene: no target object")?;
    target.insert(
        "size".into(),
        arr(&[p.target_diameter_m, p.target_diameter_m, p.target_length_m]),
    );
    target.insert("position".into(), arr(&p.target_position_m));
    target.insert("rpy_deg".into(), arr(&[0.0, 90.0, p.target_yaw_deg]));
    target.insert(
        "color".into(),
        Value::Array(p.target_color.iter().map(|c| Value::Integer(*c)).collect()),
    );
    let scene_path = dir.join("scene.toml");
    write_toml(&scene_path, &scene)?;

    Ok(scene_path)
}

/// The camera: this scene, and a head start a few degrees off the target.
fn camera_file(cfg_dir: &Path, dir: &Path, p: &SceneParams, scene_path: &Path) -> Result<PathBuf> {
    let cam_src = cfg_dir.join("camera.toml");
    let mut cam = read_toml(&cam_src)?;
    cam.as_table_mut().context("camera.toml")?.insert(
        "scene".into(),
        Value::String(scene_path.display().to_string()),
    );
    let head_cfg: geometry::head::PtuHeadConfig = cam
        .get("head")
        .cloned()
        .context("camera.toml: no [head]")?
        .try_into()?;
    let head = head_cfg.build()?;
    let centre = nalgebra::Point3::new(
        p.target_position_m[0],
        p.target_position_m[1],
        p.target_position_m[2],
    );
    let fix = head.fixate(&centre, &[0.0; 4])?;
    let initial: Vec<f64> = fix
        .joints
        .as_slice()
        .iter()
        .zip(p.head_offset_deg)
        .map(|(j, o)| j.to_degrees() + o)
        .collect();
    table(&mut cam, "motion", "camera.toml")?.insert("initial".into(), arr(&initial));
    let cam_path = dir.join("camera.toml");
    write_toml(&cam_path, &cam)?;

    Ok(cam_path)
}

/// The arm: the believed base off by this scene's error.
fn arm_file(cfg_dir: &Path, dir: &Path, p: &SceneParams) -> Result<PathBuf> {
    let arm_src = cfg_dir.join("arm.toml");
    let mut arm = read_toml(&arm_src)?;
    let base_t = arm.get("base").cloned().context("arm.toml: no [base]")?;
    let get3 = |t: &Value, k: &str| -> Result<[f64; 3]> {
        let a = t
            .get(k)
            .and_then(|v| v.as_array())
            .with_context(|| format!("arm.toml: base.{k}"))?;
        let f: Vec<f64> = a
            .iter()
            .filter_map(|x| x.as_float().or_else(|| x.as_integer().map(|i| i as f64)))
            .collect();
        f.try_into()
            .map_err(|_| anyhow::anyhow!("arm.toml: base.{k}: expected 3 numbers"))
    };
    let (pos, rpy) = (get3(&base_t, "position_m")?, get3(&base_t, "rpy_deg")?);
    let mut believed = toml::Table::new();
    believed.insert(
        "position_m".into(),
        arr(&[
            pos[0] + p.base_error_m[0],
            pos[1] + p.base_error_m[1],
            pos[2] + p.base_error_m[2],
        ]),
    );
    believed.insert(
        "rpy_deg".into(),
        arr(&[rpy[0], rpy[1], rpy[2] + p.base_error_yaw_deg]),
    );
    arm.as_table_mut()
        .context("arm.toml")?
        .insert("believed_base".into(), Value::Table(believed));
    let arm_path = dir.join("arm.toml");
    write_toml(&arm_path, &arm)?;

    Ok(arm_path)
}

/// The servo: a shorter timeout than interactive runs (convergence takes seconds).
fn servo_file(cfg_dir: &Path, dir: &Path) -> Result<PathBuf> {
    let mut servo = read_toml(&cfg_dir.join("servo.toml"))?;
    table(&mut servo, "watchdog", "servo.toml")?.insert("timeout_s".into(), Value::Float(30.0));
    let servo_path = dir.join("servo.toml");
    write_toml(&servo_path, &servo)?;

    Ok(servo_path)
}

/// The files of one scene's run, for the run config to point at.
struct Files<'a> {
    repo: &'a Path,
    cfg_dir: &'a Path,
    camera: &'a Path,
    arm: &'a Path,
    servo: &'a Path,
}

/// The run config: the base one pointed at this scene's files, on the eval's prefix.
fn run_file(base: &Path, dir: &Path, prefix: &str, f: &Files<'_>) -> Result<PathBuf> {
    let mut run = read_toml(base)?;
    let bus = table(&mut run, "bus", "run config")?;
    bus.insert("prefix".into(), Value::String(prefix.to_string()));
    bus.insert(
        "iceoryx_config".into(),
        Value::String(f.cfg_dir.join("iceoryx2.toml").display().to_string()),
    );
    let procs = run
        .get_mut("process")
        .and_then(|p| p.as_array_mut())
        .context("run config: no [[process]]")?;
    for proc in procs.iter_mut() {
        let Some(args) = proc.get_mut("args").and_then(|a| a.as_array_mut()) else {
            continue;
        };
        for a in args.iter_mut() {
            let Some(s) = a.as_str() else { continue };
            let new = match s {
                "config/camera.toml" => f.camera.display().to_string(),
                "config/arm-miscalibrated.toml" | "config/arm.toml" => f.arm.display().to_string(),
                "config/servo.toml" => f.servo.display().to_string(),
                s if s.starts_with("config/") => f.repo.join(s).display().to_string(),
                s => s.to_string(),
            };
            *a = Value::String(new);
        }
    }
    let run_path = dir.join("run.toml");
    write_toml(&run_path, &run)?;
    Ok(run_path)
}

fn params(seed: u64, index: u32) -> SceneParams {
    // The scenes' own generator: the same seed gives the same scenes.
    let mut r = scene::SplitMix64::new(
        seed.wrapping_mul(0x9E37_79B9)
            .wrapping_add(u64::from(index) * 7919 + 1),
    );
    // Table region in the arm's reach and both cameras' view; yaw away from the
    // baseline direction by at least 50 deg (an axis near the epipolar plane is not
    // measurable by stereo: see ARCHITECTURE.md / the scene file).
    let yaw = if r.uniform(0.0, 1.0) < 0.5 {
        r.uniform(50.0, 90.0)
    } else {
        r.uniform(90.0, 130.0)
    };
    let length = r.uniform(0.10, 0.18);
    let diameter = r.uniform(0.028, 0.045);
    // Orange family (hue 22–27 deg), varied brightness.
    let v = r.uniform(0.8, 1.0);
    let g = r.uniform(95.0, 120.0);
    let color = [
        (255.0 * v).round() as i64,
        (g * v).round() as i64,
        (10.0 * v).round() as i64,
    ];
    let err_dir = r.uniform(0.0, std::f64::consts::TAU);
    let err_mag = r.uniform(0.0, 0.03);
    SceneParams {
        index,
        target_position_m: [
            r.uniform(-0.15, 0.05),
            r.uniform(1.22, 1.38),
            -0.35 + diameter / 2.0,
        ],
        target_yaw_deg: yaw,
        target_length_m: length,
        target_diameter_m: diameter,
        target_color: color,
        head_offset_deg: [
            r.uniform(-4.0, 4.0),
            r.uniform(-3.0, 3.0),
            r.uniform(-4.0, 4.0),
            r.uniform(-3.0, 3.0),
        ],
        base_error_m: [
            err_mag * err_dir.cos(),
            err_mag * err_dir.sin(),
            r.uniform(-0.01, 0.01),
        ],
        base_error_yaw_deg: r.uniform(-5.0, 5.0),
    }
}

fn percentile(v: &[f64], q: f64) -> f64 {
    let mut s: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if s.is_empty() {
        return f64::NAN;
    }
    s.sort_by(|a, b| a.total_cmp(b));
    s[((s.len() - 1) as f64 * q).round() as usize]
}

pub fn run(a: &EvalArgs) -> Result<bool> {
    if a.scenes == 0 {
        bail!("--scenes must be at least 1");
    }
    bus::validate_prefix(&a.bus_prefix)?;
    let base = std::fs::canonicalize(&a.base)
        .with_context(|| format!("--base {}: no such file", a.base.display()))?;
    // Without --keep, the scenes' folders go when the evaluation ends, however it ends.
    let tmp = tempfile::Builder::new()
        .prefix("stereograsp-eval-")
        .tempdir()
        .context("cannot create the evaluation's scratch folder")?;
    let root = a.keep.clone().unwrap_or_else(|| tmp.path().to_path_buf());
    let exe = std::env::current_exe()?;
    let mut results = Vec::new();
    for i in 0..a.scenes {
        let p = params(a.seed, i);
        let dir = root.join(format!("scene-{i:03}"));
        std::fs::create_dir_all(&dir)?;
        let run_cfg = prepare(&base, &dir, &p, &a.bus_prefix)?;
        let summary = dir.join("summary.json");
        let args = [
            "run".to_string(),
            run_cfg.display().to_string(),
            "--summary".to_string(),
            summary.display().to_string(),
        ];
        let out = supervisor::spawn_helper(&exe, &args, None, true)
            .context("cannot start grasp run")?
            .wait_with_output()
            .context("grasp run")?;
        std::fs::write(dir.join("run.log"), [out.stdout, out.stderr].concat())?;
        // A run that wrote no summary (or one that does not read) failed; why is in
        // its run.log, and said here.
        let s: Option<RunSummary> = match std::fs::read_to_string(&summary) {
            Ok(t) => match serde_json::from_str(&t) {
                Ok(s) => Some(s),
                Err(e) => {
                    eprintln!("[eval] scene {i}: {}: {e}", summary.display());
                    None
                }
            },
            Err(_) => None,
        };
        let nan = |x: Option<f64>| x.unwrap_or(f64::NAN);
        let outcome = s
            .as_ref()
            .map_or("no-summary", |s| s.servo_outcome.name())
            .to_string();
        let pe = nan(s.as_ref().and_then(|s| s.final_position_error_m));
        let ae = nan(s.as_ref().and_then(|s| s.final_angle_error_deg));
        let success =
            s.as_ref().is_some_and(|s| s.success == Some(true)) && pe <= 0.01 && ae <= 3.0;
        eprintln!(
            "[eval] scene {i:>3}: {outcome:<10} {:>6.1} mm {:>5.2} deg  (yaw {:>5.1}, base error {:.1} cm / {:.1} deg) {}",
            pe * 1e3,
            ae,
            p.target_yaw_deg,
            (p.base_error_m[0].powi(2) + p.base_error_m[1].powi(2) + p.base_error_m[2].powi(2))
                .sqrt()
                * 100.0,
            p.base_error_yaw_deg,
            if success { "ok" } else { "FAIL" }
        );
        results.push(SceneResult {
            params: p,
            outcome,
            success,
            elapsed_s: nan(s.as_ref().map(|s| s.elapsed_s)),
            final_position_error_m: pe,
            final_angle_error_deg: ae,
            target_position_error_m: nan(s.as_ref().and_then(|s| s.target.position_error_m)),
            target_axis_error_deg: nan(s.as_ref().and_then(|s| s.target.axis_error_deg)),
            initial_theta_deg: nan(s.as_ref().and_then(|s| s.initial_theta_deg)),
        });
    }
    let n = results.len() as f64;
    let ok = results.iter().filter(|r| r.success).count();
    let col = |g: fn(&SceneResult) -> f64| results.iter().map(g).collect::<Vec<_>>();
    let dist = |v: Vec<f64>| serde_json::json!({ "p50": percentile(&v, 0.5), "p90": percentile(&v, 0.9), "max": percentile(&v, 1.0) });
    let pe = col(|r| r.final_position_error_m * 1e3);
    let ae = col(|r| r.final_angle_error_deg);
    let te = col(|r| r.target_position_error_m * 1e3);
    let ta = col(|r| r.target_axis_error_deg);
    let el = col(|r| r.elapsed_s);
    println!(
        "scenes {}, succeeded {ok} ({:.1} %), seed {}",
        results.len(),
        100.0 * ok as f64 / n,
        a.seed
    );
    println!("{:<34} {:>8} {:>8} {:>8}", "", "p50", "p90", "max");
    for (name, v) in [
        ("final hand position error (mm)", &pe),
        ("final hand angle error (deg)", &ae),
        ("target position error (mm)", &te),
        ("target axis error (deg)", &ta),
        ("time to converge (s)", &el),
    ] {
        println!(
            "{name:<34} {:>8.2} {:>8.2} {:>8.2}",
            percentile(v, 0.5),
            percentile(v, 0.9),
            percentile(v, 1.0)
        );
    }
    if let Some(path) = &a.json {
        let report = serde_json::json!({
            "scenes": results.len(),
            "succeeded": ok,
            "success_rate": ok as f64 / n,
            "seed": a.seed,
            "final_position_error_mm": dist(pe),
            "final_angle_error_deg": dist(ae),
            "target_position_error_mm": dist(te),
            "target_axis_error_deg": dist(ta),
            "elapsed_s": dist(el),
            "runs": results,
        });
        std::fs::write(path, serde_json::to_string_pretty(&report)?)
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(ok as f64 / n >= 0.95)
}
