//! The rig's config (`config/calibrator.toml`), validated into its plan.

use crate::run::Args;
use anyhow::{Context, Result, bail};
use geometry::HeadModel;
use nalgebra::{Point3, UnitQuaternion, Vector3};
use serde::Deserialize;
use stages::calib_rig::{RigPlan, Workspace, image_points};
use vision::marker::DotSpec;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Raw {
    rig: RawRig,
    marker: RawMarker,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRig {
    fixations_m: Vec<[f64; 3]>,
    points_per_pose: usize,
    depth_m: [f64; 2],
    margin_px: f64,
    table_z_m: f64,
    clearance_m: f64,
    reach_m: [f64; 2],
    tool_rpy_deg: [f64; 3],
    tool_from_marker_m: [f64; 3],
    /// A grid plate of dots centred on `tool_from_marker_m` (the scene's `[hand]
    /// markers` entry with the same `grid`).
    grid: Option<geometry::grid::PlateSpec>,
    arm_speed_m_s: f64,
    arm_gain_per_s: f64,
    settle_ms: u64,
    move_timeout_ms: u64,
    seed: u64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawMarker {
    search_px: f64,
    min_chroma: u8,
    min_value: u8,
    max_red_blue_ratio: f64,
    min_area_px: f64,
    max_area_px: f64,
}

pub struct Rig {
    pub plan: RigPlan,
    pub dot: DotSpec,
    /// Half the side of the window searched around where the marker should show (px).
    pub search_px: f64,
    /// The design head the plan's head poses and the search windows come from.
    pub head: HeadModel,
    /// The arm's moves: top speed (m/s) and gain (1/s, how briskly a move ends).
    pub arm_speed: f64,
    pub arm_gain: f64,
}

pub fn load(a: &Args) -> Result<Rig> {
    let f = a.config.display();
    let text = std::fs::read_to_string(&a.config).with_context(|| format!("cannot read {f}"))?;
    let raw: Raw = toml::from_str(&text).map_err(|e| anyhow::anyhow!("{f}: {e}"))?;
    let head = head(&a.head_config)?;
    let base = believed_base(&a.arm_config)?;
    let r = &raw.rig;
    if r.fixations_m.len() < calib::ptu::MIN_HEAD_POSES {
        bail!(
            "{f}: rig.fixations_m has {} head poses: the solve needs at least {}",
            r.fixations_m.len(),
            calib::ptu::MIN_HEAD_POSES
        );
    }
    if !(1..=10_000).contains(&r.points_per_pose) {
        bail!(
            "{f}: rig.points_per_pose = {}: must be 1..=10000",
            r.points_per_pose
        );
    }
    if !(r.depth_m[0] > 0.1 && r.depth_m[1] > r.depth_m[0]) {
        bail!(
            "{f}: rig.depth_m = {:?}: need 0.1 < near < far (m)",
            r.depth_m
        );
    }
    if !(r.reach_m[0] >= 0.0 && r.reach_m[1] > r.reach_m[0]) {
        bail!(
            "{f}: rig.reach_m = {:?}: need 0 <= inner < outer (m)",
            r.reach_m
        );
    }
    if !(r.margin_px >= 0.0 && r.clearance_m >= 0.0 && r.table_z_m.is_finite()) {
        bail!("{f}: rig.margin_px, rig.clearance_m must be >= 0 and rig.table_z_m finite");
    }
    let ws = Workspace {
        table_z: r.table_z_m,
        clearance: r.clearance_m,
        base: Point3::from(base.translation.vector),
        reach: (r.reach_m[0], r.reach_m[1]),
    };
    if !(r.arm_speed_m_s > 0.0 && r.arm_speed_m_s <= 2.0) {
        bail!(
            "{f}: rig.arm_speed_m_s = {}: must be in (0, 2]",
            r.arm_speed_m_s
        );
    }
    if !(r.arm_gain_per_s > 0.0 && r.arm_gain_per_s <= 100.0) {
        bail!(
            "{f}: rig.arm_gain_per_s = {}: must be in (0, 100]",
            r.arm_gain_per_s
        );
    }
    let markers = markers(r).map_err(|e| anyhow::anyhow!("{f}: rig.grid.{e}"))?;
    let mut rng = geometry::rng::XorShift64::new(r.seed);
    let mut stations = Vec::new();
    let centres: Vec<Point3<f64>> = r.fixations_m.iter().map(|p| Point3::from(*p)).collect();
    let mut at = centres[0];
    for (i, c) in centres.iter().enumerate() {
        let sol = head
            .fixate(c, &[0.0; 4])
            .with_context(|| format!("{f}: rig.fixations_m[{i}]"))?;
        if sol.clamped {
            bail!(
                "{f}: rig.fixations_m[{i}] = {:?}: the head cannot look there",
                c.coords.as_slice()
            );
        }
        let mut j = [0.0; 4];
        j.copy_from_slice(&sol.joints.as_slice()[..4]);
        let depth = (r.depth_m[0], r.depth_m[1]);
        let pts = image_points(
            &head,
            &j,
            r.points_per_pose,
            depth,
            r.margin_px,
            &ws,
            &mut rng,
        );
        if pts.len() < r.points_per_pose / 2 {
            bail!(
                "{f}: rig.fixations_m[{i}]: only {} of {} points found in view, above the table and in reach",
                pts.len(),
                r.points_per_pose
            );
        }
        // Neighbours in turn: the arm's time goes into moving.
        let pts = stages::calib_rig::tour(&pts, &at);
        at = pts.last().copied().unwrap_or(at);
        stations.push((j, pts));
    }
    let [ro, pi, ya] = r.tool_rpy_deg.map(f64::to_radians);
    let m = &raw.marker;
    if !(m.search_px > 0.0 && m.min_area_px > 0.0 && m.max_area_px > m.min_area_px) {
        bail!("{f}: marker: search_px and min_area_px must be > 0, max_area_px > min_area_px");
    }
    if !(m.max_red_blue_ratio > 0.0 && m.max_red_blue_ratio < 1.0) {
        bail!(
            "{f}: marker.max_red_blue_ratio = {}: must be in (0, 1)",
            m.max_red_blue_ratio
        );
    }
    Ok(Rig {
        plan: RigPlan {
            stations,
            tool_orientation: UnitQuaternion::from_euler_angles(ro, pi, ya),
            tool_from_markers: markers,
            believed_base: base,
            settle_ns: r.settle_ms * 1_000_000,
            move_timeout_ns: r.move_timeout_ms.max(1) * 1_000_000,
        },
        dot: DotSpec {
            min_chroma: m.min_chroma,
            min_value: m.min_value,
            max_red_blue_ratio: m.max_red_blue_ratio,
            min_area: m.min_area_px,
            max_area: m.max_area_px,
        },
        search_px: m.search_px,
        head,
        arm_speed: r.arm_speed_m_s,
        arm_gain: r.arm_gain_per_s,
    })
}

/// The markers' centres in the tool frame: the one dot, or the grid plate's dots.
fn markers(r: &RawRig) -> Result<Vec<Vector3<f64>>, String> {
    let centre = Vector3::from(r.tool_from_marker_m);
    match &r.grid {
        None => Ok(vec![centre]),
        Some(g) if g.rows * g.cols > messages::MAX_RIG_MARKERS => Err(format!(
            "rows = {}, cols = {}: at most {} dots (what a rig point's message carries)",
            g.rows,
            g.cols,
            messages::MAX_RIG_MARKERS
        )),
        Some(g) => g.layout(centre).map_err(|(k, why)| format!("{k}: {why}")),
    }
}

/// The head's design values (`[head]` of the given config).
fn head(path: &std::path::Path) -> Result<HeadModel> {
    let f = path.display();
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {f}"))?;
    let v: toml::Value = toml::from_str(&text).map_err(|e| anyhow::anyhow!("{f}: {e}"))?;
    let cfg: geometry::head::PtuHeadConfig = v
        .get("head")
        .cloned()
        .with_context(|| format!("{f}: no [head] table"))?
        .try_into()
        .map_err(|e| anyhow::anyhow!("{f}: head: {e}"))?;
    cfg.build().map_err(|e| anyhow::anyhow!("{f}: head.{e}"))
}

/// The base the arm reports its tool through (its believed base).
fn believed_base(path: &std::path::Path) -> Result<nalgebra::Isometry3<f64>> {
    let f = path.display();
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {f}"))?;
    let mut cfg: arm::ArmConfig = toml::from_str(&text).map_err(|e| anyhow::anyhow!("{f}: {e}"))?;
    stages::head_source::believed_arm_base(&mut cfg, path, &|p| std::fs::read_to_string(p))?;
    Ok(cfg.believed_base.unwrap_or(cfg.base).to_isometry())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use clap::Parser;

    /// `load` of the shipped rig config edited by `edit`, run from the repository.
    fn load_edited(edit: impl Fn(String) -> String) -> Result<Rig> {
        let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../..");
        let text = std::fs::read_to_string(format!("{root}/config/calibrator-grid.toml")).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("rig.toml");
        std::fs::write(&p, edit(text)).unwrap();
        let a = Args::try_parse_from([
            "sg-calibrator",
            "--config",
            p.to_str().unwrap(),
            "--head-config",
            &format!("{root}/config/reconstructor.toml"),
            "--arm-config",
            &format!("{root}/config/arm-miscalibrated.toml"),
            "--out",
            "unused.json",
        ])
        .unwrap();
        load(&a)
    }

    #[test]
    fn the_shipped_grid_rig_loads_with_its_25_dots() {
        let rig = load_edited(|t| t).unwrap();
        assert_eq!(rig.plan.tool_from_markers.len(), 25);
        assert_eq!(rig.plan.stations.len(), 16);
    }

    #[test]
    fn too_few_head_poses_or_too_many_dots_are_refused_naming_the_key() {
        let e = load_edited(|t| {
            let s = t.find("fixations_m = [").unwrap();
            let e = s + t[s..].find("\n]\n").unwrap() + 2;
            format!(
                "{}fixations_m = [[0.0, 1.3, 0.0], [0.3, 1.3, 0.0]]{}",
                &t[..s],
                &t[e..]
            )
        })
        .err()
        .unwrap()
        .to_string();
        assert!(
            e.contains("rig.fixations_m has 2 head poses") && e.contains("at least 3"),
            "{e}"
        );
        let e = load_edited(|t| t.replace("rows = 5, cols = 5", "rows = 6, cols = 6"))
            .err()
            .unwrap()
            .to_string();
        assert!(
            e.contains("rig.grid.rows = 6") && e.contains("at most 25"),
            "{e}"
        );
    }
}
