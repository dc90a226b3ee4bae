//! `grasp calibrate`: the head's chain (per camera: lens with k1/k2, T_wp, pan/tilt
//! encoder offsets, T_gc) and T_wm solved from marker sightings (`shared/calib`), and
//! the calibration file written.
//!
//! Offline from a sightings file (`--sightings FILE.json`): what a rig run collects —
//! the head's joints, the marker where the arm says it is, and its pixel in each
//! camera — so a bench that collected once solves anywhere.

use anyhow::{Context, Result, bail};
use calib::ptu::{CameraCalibration, CameraFit, HeadCalibration, Nominal, Sighting};
use calib::sightings::{SIGHTINGS_VERSION, SightingsFile};
use nalgebra::Isometry3;
use std::io::Write;
use std::path::{Path, PathBuf};

mod file;
pub use geometry::head::{CALIBRATION_FORMAT, CALIBRATION_VERSION};

#[derive(clap::Args, Debug)]
pub struct CalibrateArgs {
    /// Marker sightings to solve from (JSON: `{"version": 1, "sightings": [{"joints":
    /// [lp, lt, rp, rt], "marker_m": [x, y, z], "left_px": [u, v] | null, "right_px":
    /// [u, v] | null}, …]}`; joints in radians, the marker in the arm's base frame).
    #[arg(
        long,
        required_unless_present_any = ["rig", "recording"],
        conflicts_with_all = ["rig", "recording"]
    )]
    pub sightings: Option<PathBuf>,
    /// Solve from a recorded rig run: the `stereograsp/calib/point` messages of an MCAP
    /// file (the rig configs record them beside the sightings, as
    /// `OUT.sightings.json.mcap`; or `grasp record --topics calib/point` during a rig
    /// run).
    #[arg(long, conflicts_with = "rig")]
    pub recording: Option<PathBuf>,
    /// Run this rig config first (`grasp run` with its `{out}` var set; e.g.
    /// config/calibrate.toml) and solve from the sightings it collects, which are kept
    /// beside `--out` as `OUT.sightings.json`.
    #[arg(long)]
    pub rig: Option<PathBuf>,
    /// The head's design values the solve starts from (its `[head]` table).
    #[arg(long, default_value = "config/camera.toml")]
    pub nominal: PathBuf,
    /// Where the calibration goes (TOML); an existing file is never overwritten.
    #[arg(long)]
    pub out: PathBuf,
}

/// The sightings of a file, validated: each bad entry named by its index and key.
pub fn read_sightings(path: &Path) -> Result<Vec<Sighting>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let raw: SightingsFile = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a sightings file", path.display()))?;
    if raw.version != SIGHTINGS_VERSION {
        bail!(
            "{}: version = {}: this build reads version {SIGHTINGS_VERSION}",
            path.display(),
            raw.version
        );
    }
    raw.sightings
        .iter()
        .enumerate()
        .map(|(i, r)| {
            r.sighting().map_err(|k| {
                anyhow::anyhow!("{}: sightings[{i}].{k}: must be finite", path.display())
            })
        })
        .collect()
}

/// The sightings a recorded rig run holds (its `stereograsp/calib/point` messages), in
/// the order taken; a recording without them is refused, and points the recorder missed
/// (gaps in their numbers) are counted and said.
pub fn read_recording(path: &Path) -> Result<Vec<Sighting>> {
    let topic = messages::topics::find(messages::topics::CALIB_POINT)
        .context("the rig's topic is missing from the topic table")?;
    let loaded = recording::reader::load(path, &[topic], &mut || true)
        .with_context(|| format!("--recording {}", path.display()))?;
    let mut got: Vec<messages::CalibPoint> = Vec::with_capacity(loaded.items.len());
    for it in &loaded.items {
        if let recording::reader::Payload::Raw(raw) = &it.payload {
            got.push(recording::layout::read(raw, topic.name)?);
        }
    }
    if got.is_empty() {
        bail!(
            "--recording {}: no {} messages: not a recording of a calibration rig run (config/calibrate-grid.toml records one beside the sightings; or run `grasp record --topics calib/point` during a rig run)",
            path.display(),
            topic.name
        );
    }
    got.sort_by_key(|p| p.seq);
    got.dedup_by_key(|p| p.seq);
    let last = got.last().map_or(0, |p| p.seq);
    let missing = (last + 1).saturating_sub(got.len() as u64);
    if missing > 0 {
        println!(
            "--recording {}: {missing} of {} points were not recorded (the recorder fell behind); solving from the {} there",
            path.display(),
            last + 1,
            got.len()
        );
    }
    let px = |seen: bool, p: [f64; 2]| seen.then(|| nalgebra::Point2::new(p[0], p[1]));
    let mut out = Vec::new();
    for p in &got {
        let n = (p.markers as usize).min(messages::MAX_RIG_MARKERS);
        for k in 0..n {
            out.push(Sighting {
                joints: p.joints,
                marker: nalgebra::Point3::from(p.marker_m[k]),
                pixels: [
                    px(p.seen[k] & 1 != 0, p.left_px[k]),
                    px(p.seen[k] & 2 != 0, p.right_px[k]),
                ],
            });
        }
    }
    calib::ptu::check_finite(&out)
        .map_err(|e| anyhow::anyhow!("--recording {}: {e}", path.display()))?;
    Ok(out)
}

/// The nominal head: the `[head]` table's optical offset.
fn read_nominal(path: &Path) -> Result<Nominal> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let v: toml::Value =
        toml::from_str(&text).with_context(|| format!("{}: not TOML", path.display()))?;
    let cfg: geometry::head::PtuHeadConfig = v
        .get("head")
        .cloned()
        .with_context(|| format!("{}: no [head] table", path.display()))?
        .try_into()
        .with_context(|| format!("{}: [head]", path.display()))?;
    // Validated as the services validate it (a bad table named here, not mid-solve).
    cfg.build()
        .map_err(|e| anyhow::anyhow!("{}: head.{e}", path.display()))?;
    Ok(Nominal {
        optical_offset: cfg.optical_offset_m,
    })
}

/// Solves from `--sightings`, or runs `--rig` first through `run_rig(config, out_var)`
/// (the caller's `grasp run`; `out_var` is `out=FILE`) and solves from what it wrote.
pub fn run(a: &CalibrateArgs, run_rig: &dyn Fn(&Path, &str) -> Result<()>) -> Result<()> {
    if a.out.exists() {
        bail!(
            "--out {}: exists; a calibration is never overwritten (move it away or name another file)",
            a.out.display()
        );
    }
    let mut rig_s = None;
    let recorded = match &a.recording {
        Some(r) => Some(read_recording(r)?),
        None => None,
    };
    let src = match (&a.sightings, &a.rig) {
        _ if a.recording.is_some() => a.recording.clone().unwrap_or_default(),
        (Some(s), _) => s.clone(),
        (None, Some(rig)) => {
            let mut name = a.out.as_os_str().to_owned();
            name.push(".sightings.json");
            let s = PathBuf::from(name);
            if s.exists() {
                bail!("{}: exists; sightings are never overwritten", s.display());
            }
            let started = std::time::Instant::now();
            run_rig(rig, &format!("out={}", s.display()))
                .with_context(|| format!("--rig {}: the rig run failed", rig.display()))?;
            if !s.exists() {
                bail!(
                    "--rig {}: the rig wrote no sightings (see its log above)",
                    rig.display()
                );
            }
            let took = started.elapsed().as_secs_f64();
            println!("rig: sightings in {} after {took:.1} s", s.display());
            rig_s = Some(took);
            s
        }
        (None, None) => bail!("give --sightings FILE or --rig CONFIG"),
    };
    let sightings = match recorded {
        Some(s) => s,
        None => read_sightings(&src)?,
    };
    let nominal = read_nominal(&a.nominal)?;
    let started = std::time::Instant::now();
    // Every fifth sighting held out: the file's calibration is the one solved without
    // them, so the held-out errors are that calibration's.
    let (solve, held) = calib::check::split(&sightings, HELD_OUT_EVERY);
    let cal = calib::ptu::calibrate(&solve, &nominal)
        .with_context(|| format!("{}: cannot calibrate from these sightings", src.display()))?;
    let check = calib::check::held_out(&cal, &held);
    let paper_wm = calib::check::absolute_world_from_arm(&cal, &solve);
    let solve_s = started.elapsed().as_secs_f64();
    print_summary(&cal, &check, solve_s);
    if let Some((wm, rms)) = paper_wm {
        println!(
            "T_wm by absolute orientation of the triangulated markers (the paper's eq. 1-2, {:.2} mm rms): {:.2} mm and {:.3} deg from the solve's",
            rms * 1e3,
            (wm.translation.vector - cal.world_from_arm.translation.vector).norm() * 1e3,
            wm.rotation
                .angle_to(&cal.world_from_arm.rotation)
                .to_degrees()
        );
    }
    let text = file::render(&cal, &check, &src, std::time::SystemTime::now());
    write_new(&a.out, &text)?;
    match rig_s {
        Some(r) => println!(
            "calibration written to {} (rig {r:.1} s + solve {solve_s:.2} s = {:.1} s)",
            a.out.display(),
            r + solve_s
        ),
        None => println!(
            "calibration written to {} (solve {solve_s:.2} s)",
            a.out.display()
        ),
    }
    Ok(())
}

/// Every this many-th sighting is held out of the solve to check it.
pub const HELD_OUT_EVERY: usize = 5;

fn print_summary(cal: &HeadCalibration, check: &calib::check::HeldOut, solve_s: f64) {
    for (name, (c, f)) in ["left", "right"]
        .iter()
        .zip(cal.cameras.iter().zip(&cal.fits))
    {
        println!("{}", camera_line(name, c, f));
    }
    let (t, r) = pose_parts(&cal.world_from_arm);
    println!(
        "T_wm: translation [{:.4}, {:.4}, {:.4}] m, rotation vector [{:.5}, {:.5}, {:.5}] rad",
        t[0], t[1], t[2], r[0], r[1], r[2]
    );
    println!(
        "held out (every {HELD_OUT_EVERY}th sighting): {} pixels reproject with rms {:.3} px, max {:.3} px; {} markers triangulate {:.2} mm rms, {:.2} mm max from where the arm put them",
        check.pixels,
        check.rms_px,
        check.max_px,
        check.points,
        check.rms_3d_m * 1e3,
        check.max_3d_m * 1e3
    );
    println!("solved in {solve_s:.2} s");
}

fn camera_line(name: &str, c: &CameraCalibration, f: &CameraFit) -> String {
    let l = c.lens;
    format!(
        "{name}: {} sightings ({} dropped as far off the fit) at {} head poses, reprojection rms {:.3} px, max {:.3} px{}; fx {:.2}±{:.2} fy {:.2}±{:.2} cx {:.2}±{:.2} cy {:.2}±{:.2} px, k1 {:.4} k2 {:.4}, pan offset {:.3}° tilt offset {:.3}°",
        f.sightings,
        f.rejected,
        f.head_poses,
        f.rms_px,
        f.max_px,
        if f.converged { "" } else { " (NOT converged)" },
        l.fx,
        f.std[0],
        l.fy,
        f.std[1],
        l.cx,
        f.std[2],
        l.cy,
        f.std[3],
        l.k1,
        l.k2,
        c.pan_offset.to_degrees(),
        c.tilt_offset.to_degrees(),
    )
}

pub(crate) fn pose_parts(p: &Isometry3<f64>) -> ([f64; 3], [f64; 3]) {
    (p.translation.vector.into(), p.rotation.scaled_axis().into())
}

/// Writes a new file whole or not at all (a temp file beside it, then a link that
/// fails if the name was taken meanwhile).
fn write_new(path: &Path, text: &str) -> Result<()> {
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let mut tmp = tempfile::NamedTempFile::new_in(dir)
        .with_context(|| format!("cannot write in {}", dir.display()))?;
    tmp.write_all(text.as_bytes())?;
    tmp.as_file().sync_all()?;
    tmp.persist_noclobber(path)
        .map_err(|e| anyhow::anyhow!("cannot write {}: {}", path.display(), e.error))?;
    Ok(())
}

#[cfg(test)]
mod tests;
