//! The sightings file (JSON) between the rig (`sg-calibrator` writes it) and the solve
//! (`grasp calibrate --sightings` reads it): one definition for both.

use crate::ptu::Sighting;
use nalgebra::{Point2, Point3};
use serde::{Deserialize, Serialize};

/// The layout's version; a reader refuses others.
pub const SIGHTINGS_VERSION: u32 = 1;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SightingsFile {
    pub version: u32,
    pub sightings: Vec<SightingRecord>,
}

/// One sighting: head joints `[lp, lt, rp, rt]` (rad), the marker in the arm's base
/// frame (m), its pixel in each camera or `null`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SightingRecord {
    pub joints: [f64; 4],
    pub marker_m: [f64; 3],
    pub left_px: Option<[f64; 2]>,
    pub right_px: Option<[f64; 2]>,
}

impl From<&Sighting> for SightingRecord {
    fn from(s: &Sighting) -> Self {
        let px = |p: Option<Point2<f64>>| p.map(|p| [p.x, p.y]);
        SightingRecord {
            joints: s.joints,
            marker_m: s.marker.coords.into(),
            left_px: px(s.pixels[0]),
            right_px: px(s.pixels[1]),
        }
    }
}

impl SightingRecord {
    /// The sighting, or the key of its first non-finite value.
    pub fn sighting(&self) -> Result<Sighting, &'static str> {
        if !self.joints.iter().all(|v| v.is_finite()) {
            return Err("joints");
        }
        if !self.marker_m.iter().all(|v| v.is_finite()) {
            return Err("marker_m");
        }
        for (k, p) in [("left_px", self.left_px), ("right_px", self.right_px)] {
            if p.is_some_and(|p| !p.iter().all(|v| v.is_finite())) {
                return Err(k);
            }
        }
        Ok(Sighting {
            joints: self.joints,
            marker: Point3::from(self.marker_m),
            pixels: [self.left_px, self.right_px].map(|p| p.map(|p| Point2::new(p[0], p[1]))),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sighting_goes_through_its_record_unchanged_and_a_bad_value_is_named() {
        let s = Sighting {
            joints: [0.1, -0.2, 0.05, -0.21],
            marker: Point3::new(0.1, 0.4, 0.2),
            pixels: [Some(Point2::new(300.25, 200.5)), None],
        };
        let r = SightingRecord::from(&s);
        assert_eq!(r.sighting(), Ok(s));
        let bad = SightingRecord {
            right_px: Some([f64::NAN, 1.0]),
            ..r
        };
        assert_eq!(bad.sighting(), Err("right_px"));
    }
}
