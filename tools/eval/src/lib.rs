//! `grasp eval`: N randomized scenes, each a full multi-process closed-loop run under
//! the supervisor, judged on the simulator's ground truth, reported per class.
//!
//! The scenes (`sample.rs`) come from the whole space of everyday poses by default —
//! standing, leaning, lying at any yaw, cylinders and boxes, anywhere in the arm's
//! reach, a distractor near the target, the head starting at its home pose — with the
//! arm's believed base 0–3 cm and 0–5° off. A scene succeeds when the run summary says
//! `success` (the servo converged and the TRUE hand is within 1 cm and 3° of the
//! grasp rule applied to the TRUE pose); what the servo believed is reported beside it.

mod report;
mod sample;
mod visibility;

use sample::SceneParams;
pub use sample::{Class, Space};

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
    /// The first scene's index: `--first 18 --scenes 1` runs scene 18 of the seed's
    /// sequence again, as a full evaluation printed it.
    #[arg(long, default_value_t = 0)]
    first: u32,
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
    /// Where the scenes are drawn from.
    #[arg(long, value_enum, default_value_t = Space::Whole)]
    space: Space,
    /// Only scenes of this class (whole space).
    #[arg(long, value_enum)]
    class: Option<Class>,
}

#[derive(Debug, Serialize)]
pub(crate) struct SceneResult {
    pub(crate) params: SceneParams,
    pub(crate) servo_outcome: String,
    pub(crate) success: bool,
    pub(crate) failure: Option<String>,
    pub(crate) grasp_class: Option<String>,
    pub(crate) elapsed_s: f64,
    pub(crate) final_position_error_m: f64,
    pub(crate) final_angle_error_deg: f64,
    /// A lying grasp: the true fingers' line from across the true axis (deg; NaN for a
    /// grasp whose roll is free).
    pub(crate) fingers_error_deg: f64,
    pub(crate) target_position_error_m: f64,
    pub(crate) target_axis_error_deg: f64,
    pub(crate) initial_theta_deg: f64,
    /// The fraction of the target's silhouette the left and right cameras see from the
    /// TRUE head fixated on it (the scene's property; see `visibility`).
    pub(crate) seen_fraction: [f64; 2],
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

fn color(c: &[i64; 3]) -> Value {
    Value::Array(c.iter().map(|x| Value::Integer(*x)).collect())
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
    let reconstructor_path = reconstructor_file(&cfg_dir, dir, p)?;
    let files = Files {
        repo: &repo,
        cfg_dir: &cfg_dir,
        camera: &cam_path,
        arm: &arm_path,
        servo: &servo_path,
        reconstructor: &reconstructor_path,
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
    target.insert("shape".into(), Value::String(p.shape.to_string()));
    target.insert("size".into(), arr(&p.size_m));
    target.insert("position".into(), arr(&p.position_m));
    target.insert("rpy_deg".into(), arr(&p.rpy_deg));
    target.insert("color".into(), color(&p.color));
    if let Some(d) = &p.distractor {
        let mut t = toml::Table::new();
        t.insert("name".into(), Value::String("near-distractor".into()));
        t.insert("role".into(), Value::String("distractor".into()));
        t.insert("shape".into(), Value::String("ellipsoid".into()));
        t.insert("size".into(), arr(&[0.05, 0.05, 0.05]));
        t.insert("position".into(), arr(&d.position_m));
        t.insert("color".into(), color(&d.color));
        objects.push(Value::Table(t));
    }
    let scene_path = dir.join("scene.toml");
    write_toml(&scene_path, &scene)?;

    Ok(scene_path)
}

/// The camera: this scene; the head at the camera config's home pose, or (the
/// lying-across preset) a few degrees off the TRUE target.
fn camera_file(cfg_dir: &Path, dir: &Path, p: &SceneParams, scene_path: &Path) -> Result<PathBuf> {
    let cam_src = cfg_dir.join("camera.toml");
    let mut cam = read_toml(&cam_src)?;
    cam.as_table_mut().context("camera.toml")?.insert(
        "scene".into(),
        Value::String(scene_path.display().to_string()),
    );
    let Some(offsets) = p.head_offset_deg else {
        let cam_path = dir.join("camera.toml");
        write_toml(&cam_path, &cam)?;
        return Ok(cam_path);
    };
    let head_cfg: geometry::head::PtuHeadConfig = cam
        .get("head")
        .cloned()
        .context("camera.toml: no [head]")?
        .try_into()?;
    let head = head_cfg.build()?;
    let centre = nalgebra::Point3::from(p.position_m);
    let fix = head.fixate(&centre, &[0.0; 4])?;
    let initial: Vec<f64> = fix
        .joints
        .as_slice()
        .iter()
        .zip(offsets)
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

/// The reconstructor (and the gaze's head model, the same file): told what the target
/// is, as a user who places a box sets `[shape] object = "box"` as they set its hue.
fn reconstructor_file(cfg_dir: &Path, dir: &Path, p: &SceneParams) -> Result<PathBuf> {
    let mut r = read_toml(&cfg_dir.join("reconstructor.toml"))?;
    let shape = if p.shape == "box" { "box" } else { "cylinder" };
    table(&mut r, "shape", "reconstructor.toml")?
        .insert("object".into(), Value::String(shape.into()));
    let path = dir.join("reconstructor.toml");
    write_toml(&path, &r)?;
    Ok(path)
}

/// The files of one scene's run, for the run config to point at.
struct Files<'a> {
    repo: &'a Path,
    cfg_dir: &'a Path,
    camera: &'a Path,
    arm: &'a Path,
    servo: &'a Path,
    reconstructor: &'a Path,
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
                "config/reconstructor.toml" => f.reconstructor.display().to_string(),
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

/// A scene's configs written, ready to run, and how much of its target the head sees.
struct Prepared {
    params: SceneParams,
    dir: PathBuf,
    run_cfg: PathBuf,
    seen: [f64; 2],
}

fn prepare_scene(
    a: &EvalArgs,
    base: &Path,
    root: &Path,
    p: SceneParams,
    attempt: u32,
) -> Result<Prepared> {
    let i = p.index;
    let dir = root.join(if attempt == 0 {
        format!("scene-{i:03}")
    } else {
        format!("scene-{i:03}-draw-{attempt}")
    });
    std::fs::create_dir_all(&dir)?;
    let run_cfg = prepare(base, &dir, &p, &a.bus_prefix)?;
    let seen = seen_in(&dir)?;
    Ok(Prepared {
        params: p,
        dir,
        run_cfg,
        seen,
    })
}

/// Scene `i`: the first of its draws whose target each camera sees at least
/// [`report::FULL_VIEW`] of, and the draws before it (partly hidden: run and
/// reported apart). The old slice is taken as drawn.
fn draw_scene(a: &EvalArgs, base: &Path, root: &Path, i: u32) -> Result<(Prepared, Vec<Prepared>)> {
    let mut hidden = Vec::new();
    for attempt in 0.. {
        let p = prepare_scene(
            a,
            base,
            root,
            sample::draw(a.space, a.seed, i, a.class, attempt),
            attempt,
        )?;
        let in_view = p.seen.iter().all(|f| *f >= report::FULL_VIEW);
        if in_view || a.space == Space::LyingAcross || attempt >= MAX_DRAWS {
            return Ok((p, hidden));
        }
        hidden.push(p);
    }
    unreachable!("the draws end at MAX_DRAWS")
}

/// Draws of one scene tried before one is kept with its target partly hidden.
const MAX_DRAWS: u32 = 20;

/// One prepared scene's run: `grasp run` under the supervisor, its summary read
/// (none: the run wrote none, why is in its run.log).
fn run_scene(exe: &Path, p: &Prepared) -> Result<Option<RunSummary>> {
    let i = p.params.index;
    let (dir, run_cfg) = (&p.dir, &p.run_cfg);
    let summary = dir.join("summary.json");
    let args = [
        "run".to_string(),
        run_cfg.display().to_string(),
        "--summary".to_string(),
        summary.display().to_string(),
    ];
    let out = supervisor::spawn_helper(exe, &args, None, true)
        .context("cannot start grasp run")?
        .wait_with_output()
        .context("grasp run")?;
    std::fs::write(dir.join("run.log"), [out.stdout, out.stderr].concat())?;
    let s = match std::fs::read_to_string(&summary) {
        Ok(t) => match serde_json::from_str(&t) {
            Ok(s) => Some(s),
            Err(e) => {
                eprintln!("[eval] scene {i}: {}: {e}", summary.display());
                None
            }
        },
        Err(_) => None,
    };
    Ok(s)
}

/// How much of the target the cameras see in the scene prepared in `dir` (its
/// `scene.toml` through the TRUE head of its `camera.toml`).
fn seen_in(dir: &Path) -> Result<[f64; 2]> {
    let scene_path = dir.join("scene.toml");
    let text = std::fs::read_to_string(&scene_path)
        .with_context(|| format!("cannot read {}", scene_path.display()))?;
    let scene = scene::Scene::from_toml_str(&text, &scene_path.display().to_string())?;
    let cam = read_toml(&dir.join("camera.toml"))?;
    let head_cfg: geometry::head::PtuHeadConfig = cam
        .get("head")
        .cloned()
        .context("camera.toml: no [head]")?
        .try_into()?;
    visibility::seen_fraction(&scene, &head_cfg.build()?)
}

fn result_of(p: SceneParams, s: Option<RunSummary>, seen: [f64; 2]) -> SceneResult {
    let nan = |x: Option<f64>| x.unwrap_or(f64::NAN);
    SceneResult {
        servo_outcome: s
            .as_ref()
            .map_or("no-summary", |s| s.servo_outcome.name())
            .to_string(),
        success: s.as_ref().is_some_and(|s| s.success == Some(true)),
        failure: s
            .as_ref()
            .map_or(Some("no run summary".to_string()), |s| s.failure.clone()),
        grasp_class: s.as_ref().and_then(|s| s.grasp_class.clone()),
        elapsed_s: nan(s.as_ref().map(|s| s.elapsed_s)),
        final_position_error_m: nan(s.as_ref().and_then(|s| s.final_position_error_m)),
        final_angle_error_deg: nan(s.as_ref().and_then(|s| s.final_angle_error_deg)),
        fingers_error_deg: nan(s.as_ref().and_then(|s| s.fingers_error_deg)),
        target_position_error_m: nan(s.as_ref().and_then(|s| s.target.position_error_m)),
        target_axis_error_deg: nan(s.as_ref().and_then(|s| s.target.axis_error_deg)),
        initial_theta_deg: nan(s.as_ref().and_then(|s| s.initial_theta_deg)),
        seen_fraction: seen,
        params: p,
    }
}

fn print_result(what: &str, r: &SceneResult) {
    eprintln!(
        "[eval] {what}: {:<20} {:<10} {:>6.1} mm {:>5.2} deg  target axis {:>5.2} deg  seen {:>3.0}/{:>3.0} %  {}{}",
        r.params.class.name(),
        r.servo_outcome,
        r.final_position_error_m * 1e3,
        r.final_angle_error_deg,
        r.target_axis_error_deg,
        100.0 * r.seen_fraction[0],
        100.0 * r.seen_fraction[1],
        if r.success { "ok" } else { "FAIL" },
        r.failure
            .as_deref()
            .map_or(String::new(), |f| format!(" ({f})")),
    );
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
    let last = a
        .first
        .checked_add(a.scenes)
        .context("--first + --scenes is past the last scene index")?;
    let mut hidden = Vec::new();
    for i in a.first..last {
        let (p, h) = draw_scene(a, &base, &root, i)?;
        hidden.extend(h);
        let r = result_of(p.params.clone(), run_scene(&exe, &p)?, p.seen);
        print_result(&format!("scene {i:>3}"), &r);
        results.push(r);
    }
    // Every draw is run: the partly hidden ones apart, as a finding of their own.
    let mut hidden_results = Vec::new();
    for p in &hidden {
        let r = result_of(p.params.clone(), run_scene(&exe, p)?, p.seen);
        print_result(
            &format!("scene {:>3}, partly hidden draw", p.params.index),
            &r,
        );
        hidden_results.push(r);
    }
    let report = report::Report::new(&results, &hidden_results);
    report.print(a.seed, a.space);
    if let Some(path) = &a.json {
        let v = serde_json::json!({
            "seed": a.seed,
            "first": a.first,
            "space": a.space,
            "summary": report.json(),
            "runs": results,
            "hidden_runs": hidden_results,
        });
        std::fs::write(path, serde_json::to_string_pretty(&v)?)
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(report.meets_goal())
}
