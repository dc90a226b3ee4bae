//! Servo config: TOML into raw structs, validated into `servo::ServoConfig` plus the
//! service's own settings. Errors name the file and the key.

use crate::ConfigError;
use nalgebra::Point3;
use nalgebra::{Unit, Vector3};
use serde::Deserialize;
use servo::{
    ApproachRule, Convergence, GraspRule, KinematicAxisPrior, PbvsGains, SafeOffset, ServoConfig,
    SupportPlane,
};
use std::path::Path;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Raw {
    law: RawLaw,
    grasp: RawGrasp,
    convergence: RawConvergence,
    reach: RawReach,
    watchdog: RawWatchdog,
    hand: RawHand,
    #[serde(default)]
    target: Option<RawTarget>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTarget {
    /// "trackers" (the object's pose from its trackers, the grasp rule by class) or
    /// "grasp-spec" (a face and an edge a person specified: `grasp spec`, the UI).
    from: String,
    /// grasp-spec: how far the tool centre point goes past the face, between the
    /// fingers (m).
    #[serde(default)]
    grasp_depth_m: Option<f64>,
}

/// What the servo drives the hand to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TargetSource {
    /// The object's tracked pose and the grasp rule.
    Trackers,
    /// A [`messages::GraspSpec`]: approach along the face's normal, the fingers across
    /// the edge, the tool centre point `grasp_depth` past the face.
    GraspSpec { grasp_depth: f64 },
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawHand {
    /// The tracked hand's centre in the arm's tool frame (the scene's [hand] position).
    centre_in_tool_m: [f64; 3],
    /// The tracked hand's length along its axis and its diameter (m).
    length_m: f64,
    diameter_m: f64,
    /// The hand's axis from the arm's pose, fused with the cameras' (absent: the
    /// cameras' alone).
    #[serde(default)]
    arm_axis: Option<RawArmAxis>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawArmAxis {
    /// How level the arm's believed base is with the support (deg).
    tilt_std_deg: f64,
    /// How well its turn about the support's normal is known (deg).
    yaw_std_deg: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawLaw {
    lambda: f64,
    max_linear_m_s: f64,
    max_angular_deg_s: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawGrasp {
    support_point_m: [f64; 3],
    support_normal: [f64; 3],
    top_standoff_m: f64,
    side_standoff_m: f64,
    clearance_m: f64,
    upright_within_deg: f64,
    lying_within_deg: f64,
    viewer_m: [f64; 3],
    side_toward_m: [f64; 3],
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawConvergence {
    position_m: f64,
    angle_deg: f64,
    dwell_steps: u32,
    max_axis_std_deg: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawReach {
    safe_distance_m: f64,
    /// "from-end-effector" or a world direction [x, y, z] of approach.
    approach: toml::Value,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawWatchdog {
    pose_deadline_ms: u64,
    command_valid_ms: u64,
    timeout_s: f64,
}

pub struct Config {
    pub servo: ServoConfig,
    /// Where the hand goes for a target pose (the monitor judges with the same rule).
    pub grasp: GraspRule,
    pub command_valid_ns: u64,
    pub hand_in_tool: Vector3<f64>,
    pub target: TargetSource,
    /// The hand's axis through the arm's reported pose, fused with the cameras' one
    /// (`servo::hand_axis`); `None`: the cameras' alone.
    pub arm_axis: Option<KinematicAxisPrior>,
}

macro_rules! bail {
    ($($t:tt)*) => { return Err(ConfigError(format!($($t)*))) };
}

pub fn parse(text: &str, path: &Path) -> Result<Config, ConfigError> {
    let f = path.display();
    let raw: Raw = toml::from_str(text).map_err(|e| ConfigError(format!("{f}: {e}")))?;
    let pos = |k: &str, v: f64| -> Result<f64, ConfigError> {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(ConfigError(format!(
                "{f}: {k} = {v}: must be a positive number"
            )))
        }
    };
    let gains = PbvsGains {
        lambda: pos("law.lambda", raw.law.lambda)?,
        max_linear: pos("law.max_linear_m_s", raw.law.max_linear_m_s)?,
        max_angular: pos("law.max_angular_deg_s", raw.law.max_angular_deg_s)?.to_radians(),
    };
    let grasp = grasp_rule(&raw.grasp, &raw.hand, &f.to_string())?;
    let rule = match &raw.reach.approach {
        toml::Value::String(s) if s == "from-end-effector" => ApproachRule::FromEndEffector,
        toml::Value::Array(a) if a.len() == 3 => {
            let v: Vec<f64> = a
                .iter()
                .filter_map(|x| x.as_float().or_else(|| x.as_integer().map(|i| i as f64)))
                .collect();
            let d = Vector3::new(
                *v.first().unwrap_or(&0.0),
                *v.get(1).unwrap_or(&0.0),
                *v.get(2).unwrap_or(&0.0),
            );
            if v.len() != 3 || !(d.norm() > 1e-9) {
                bail!("{f}: reach.approach = {a:?}: needs a non-zero [x, y, z]");
            }
            ApproachRule::Fixed(Unit::new_normalize(d))
        }
        v => bail!("{f}: reach.approach = {v}: expected \"from-end-effector\" or [x, y, z]"),
    };
    let w = &raw.watchdog;
    if w.pose_deadline_ms == 0 || w.command_valid_ms == 0 {
        bail!("{f}: watchdog.pose_deadline_ms and command_valid_ms must be > 0");
    }
    let d = ServoConfig::default();
    let servo = ServoConfig {
        gains,
        safe_offset: SafeOffset {
            distance: raw.reach.safe_distance_m,
            rule,
            ..d.safe_offset
        },
        pose_deadline_ns: w.pose_deadline_ms * 1_000_000,
        convergence: Convergence {
            position: pos("convergence.position_m", raw.convergence.position_m)?,
            angle: pos("convergence.angle_deg", raw.convergence.angle_deg)?.to_radians(),
            dwell_steps: raw.convergence.dwell_steps.max(1),
        },
        max_axis_std: pos(
            "convergence.max_axis_std_deg",
            raw.convergence.max_axis_std_deg,
        )?
        .to_radians(),
        timeout_ns: (pos("watchdog.timeout_s", w.timeout_s)? * 1e9) as u64,
        ..d
    };
    servo
        .validate()
        .map_err(|e| ConfigError(format!("{f}: {e}")))?;
    Ok(Config {
        servo,
        command_valid_ns: w.command_valid_ms * 1_000_000,
        hand_in_tool: {
            let h = raw.hand.centre_in_tool_m;
            if !h.iter().all(|v| v.is_finite() && v.abs() < 1.0) {
                bail!("{f}: hand.centre_in_tool_m = {h:?}: must be finite, under 1 m");
            }
            Vector3::from(h)
        },
        target: target_source(raw.target.as_ref(), &f.to_string())?,
        arm_axis: arm_axis(raw.hand.arm_axis.as_ref(), &grasp, &f.to_string())?,
        grasp,
    })
}

/// `[hand.arm_axis]`, validated; the turn is about the support's normal.
fn arm_axis(
    a: Option<&RawArmAxis>,
    grasp: &GraspRule,
    f: &str,
) -> Result<Option<KinematicAxisPrior>, ConfigError> {
    let Some(a) = a else { return Ok(None) };
    let angle = |k: &str, v: f64| -> Result<f64, ConfigError> {
        if v.is_finite() && v > 0.0 && v <= 45.0 {
            Ok(v.to_radians())
        } else {
            Err(ConfigError(format!(
                "{f}: hand.arm_axis.{k} = {v}: must be in (0, 45] degrees"
            )))
        }
    };
    Ok(Some(KinematicAxisPrior {
        up: grasp.support.normal,
        tilt_std: angle("tilt_std_deg", a.tilt_std_deg)?,
        yaw_std: angle("yaw_std_deg", a.yaw_std_deg)?,
    }))
}

fn target_source(t: Option<&RawTarget>, f: &str) -> Result<TargetSource, ConfigError> {
    let Some(t) = t else {
        return Ok(TargetSource::Trackers);
    };
    match (t.from.as_str(), t.grasp_depth_m) {
        ("trackers", None) => Ok(TargetSource::Trackers),
        ("trackers", Some(_)) => {
            bail!("{f}: target.grasp_depth_m: only with target.from = \"grasp-spec\"")
        }
        ("grasp-spec", d) => {
            let d = d.unwrap_or(DEFAULT_GRASP_DEPTH_M);
            if !(d.is_finite() && (-0.05..=0.1).contains(&d)) {
                bail!("{f}: target.grasp_depth_m = {d}: must be -0.05..=0.1");
            }
            Ok(TargetSource::GraspSpec { grasp_depth: d })
        }
        (other, _) => {
            bail!("{f}: target.from = {other:?}: expected \"trackers\" or \"grasp-spec\"")
        }
    }
}

/// How far the tool centre point goes past a specified face by default (m).
pub const DEFAULT_GRASP_DEPTH_M: f64 = 0.015;

/// The `[grasp]` table and the hand's size, validated.
fn grasp_rule(g: &RawGrasp, h: &RawHand, f: &str) -> Result<GraspRule, ConfigError> {
    let point = |k: &str, v: [f64; 3]| -> Result<Point3<f64>, ConfigError> {
        if v.iter().all(|x| x.is_finite() && x.abs() < 100.0) {
            Ok(Point3::from(v))
        } else {
            Err(ConfigError(format!(
                "{f}: {k} = {v:?}: must be finite, under 100 m"
            )))
        }
    };
    let length = |k: &str, v: f64, max: f64| -> Result<f64, ConfigError> {
        if v.is_finite() && v >= 0.0 && v <= max {
            Ok(v)
        } else {
            Err(ConfigError(format!("{f}: {k} = {v}: must be 0..={max}")))
        }
    };
    // A standoff or a size: as `length`, and not zero.
    let size = |k: &str, v: f64, max: f64| -> Result<f64, ConfigError> {
        if v.is_finite() && v > 0.0 && v <= max {
            Ok(v)
        } else {
            Err(ConfigError(format!(
                "{f}: {k} = {v}: must be in (0, {max}]"
            )))
        }
    };
    let angle = |k: &str, v: f64| -> Result<f64, ConfigError> {
        if v.is_finite() && v > 0.0 && v < 45.0 {
            Ok(v.to_radians())
        } else {
            Err(ConfigError(format!(
                "{f}: {k} = {v}: must be in (0, 45) degrees"
            )))
        }
    };
    let normal = Unit::try_new(Vector3::from(g.support_normal), 1e-9)
        .filter(|_| g.support_normal.iter().all(|x| x.is_finite()))
        .ok_or_else(|| {
            ConfigError(format!(
                "{f}: grasp.support_normal = {:?}: needs a non-zero finite [x, y, z]",
                g.support_normal
            ))
        })?;
    let rule = GraspRule {
        support: SupportPlane {
            point: point("grasp.support_point_m", g.support_point_m)?,
            normal,
        },
        top_standoff: size("grasp.top_standoff_m", g.top_standoff_m, 0.5)?,
        side_standoff: size("grasp.side_standoff_m", g.side_standoff_m, 0.5)?,
        hand_half_length: size("hand.length_m", h.length_m, 1.0)? / 2.0,
        hand_radius: size("hand.diameter_m", h.diameter_m, 0.5)? / 2.0,
        clearance: length("grasp.clearance_m", g.clearance_m, 0.2)?,
        upright_within: angle("grasp.upright_within_deg", g.upright_within_deg)?,
        lying_within: angle("grasp.lying_within_deg", g.lying_within_deg)?,
        viewer: point("grasp.viewer_m", g.viewer_m)?,
        side_toward: point("grasp.side_toward_m", g.side_toward_m)?,
    };
    rule.validate()
        .map_err(|e| ConfigError(format!("{f}: [grasp]: {e}")))?;
    Ok(rule)
}
