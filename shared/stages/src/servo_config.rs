//! Servo config: TOML into raw structs, validated into `servo::ServoConfig` plus the
//! service's own settings. Errors name the file and the key.

use crate::ConfigError;
use nalgebra::{Unit, Vector3};
use serde::Deserialize;
use servo::{ApproachRule, Convergence, PbvsGains, SafeOffset, ServoConfig};
use std::path::Path;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Raw {
    law: RawLaw,
    goal: RawGoal,
    convergence: RawConvergence,
    reach: RawReach,
    watchdog: RawWatchdog,
    hand: RawHand,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawHand {
    /// The tracked hand's centre in the arm's tool frame (the scene's [hand] position).
    centre_in_tool_m: [f64; 3],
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
struct RawGoal {
    offset_m: [f64; 3],
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawConvergence {
    position_m: f64,
    angle_deg: f64,
    dwell_steps: u32,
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
    /// Where the hand's centre should end up relative to the target's (world frame).
    pub goal_offset: Vector3<f64>,
    pub command_valid_ns: u64,
    pub hand_in_tool: Vector3<f64>,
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
    if !raw
        .goal
        .offset_m
        .iter()
        .all(|v| v.is_finite() && v.abs() < 1.0)
    {
        bail!(
            "{f}: goal.offset_m = {:?}: must be finite, under 1 m",
            raw.goal.offset_m
        );
    }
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
        timeout_ns: (pos("watchdog.timeout_s", w.timeout_s)? * 1e9) as u64,
        ..d
    };
    servo
        .validate()
        .map_err(|e| ConfigError(format!("{f}: {e}")))?;
    Ok(Config {
        servo,
        goal_offset: Vector3::from(raw.goal.offset_m),
        command_valid_ns: w.command_valid_ms * 1_000_000,
        hand_in_tool: {
            let h = raw.hand.centre_in_tool_m;
            if !h.iter().all(|v| v.is_finite() && v.abs() < 1.0) {
                bail!("{f}: hand.centre_in_tool_m = {h:?}: must be finite, under 1 m");
            }
            Vector3::from(h)
        },
    })
}
