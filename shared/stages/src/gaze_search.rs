//! The gaze controller's search: when the target has not been seen (a valid stereo
//! pose: both trackers have it) for `after` — or, once it had been seen, for the longer
//! `after_lost`, since the hand hides it for a while in every grasp and the head must
//! not swing away then — the head scans a grid of points on the support plane, row by
//! row in a serpentine, dwelling on each long enough for the trackers to acquire;
//! seeing the target ends the scan. Pure: time is passed in.

use crate::ConfigError;
use nalgebra::Point3;
use serde::Deserialize;
use std::path::Path;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Raw {
    search: RawSearch,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSearch {
    /// [x_min, x_max, y_min, y_max] of the scanned region (m, world).
    region_m: [f64; 4],
    /// Height of the scanned points (m, world z: the table top).
    height_m: f64,
    /// Points per row and rows.
    grid: [u32; 2],
    after_ms: u64,
    after_lost_ms: u64,
    dwell_ms: u64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct SearchConfig {
    pub points: Vec<Point3<f64>>,
    pub after_ns: u64,
    pub after_lost_ns: u64,
    pub dwell_ns: u64,
}

impl SearchConfig {
    pub fn parse(text: &str, path: &Path) -> Result<SearchConfig, ConfigError> {
        let f = path.display();
        let raw: Raw = toml::from_str(text).map_err(|e| ConfigError(format!("{f}: {e}")))?;
        let s = raw.search;
        let r = s.region_m;
        if !(r.iter().all(|v| v.is_finite()) && r[0] <= r[1] && r[2] <= r[3]) {
            return Err(ConfigError(format!(
                "{f}: search.region_m = {r:?}: expected finite [x_min, x_max, y_min, y_max]"
            )));
        }
        if !s.height_m.is_finite() {
            return Err(ConfigError(format!(
                "{f}: search.height_m = {}: not finite",
                s.height_m
            )));
        }
        let [nx, ny] = s.grid;
        if !(1..=20).contains(&nx) || !(1..=20).contains(&ny) {
            return Err(ConfigError(format!(
                "{f}: search.grid = {:?}: each 1..=20",
                s.grid
            )));
        }
        if s.dwell_ms == 0 || s.dwell_ms > 60_000 {
            return Err(ConfigError(format!(
                "{f}: search.dwell_ms = {}: must be 1..=60000",
                s.dwell_ms
            )));
        }
        for (k, v) in [("after_ms", s.after_ms), ("after_lost_ms", s.after_lost_ms)] {
            if v > 600_000 {
                return Err(ConfigError(format!(
                    "{f}: search.{k} = {v}: at most 600000"
                )));
            }
        }
        let at = |i: u32, n: u32, lo: f64, hi: f64| {
            if n == 1 {
                0.5 * (lo + hi)
            } else {
                lo + (hi - lo) * f64::from(i) / f64::from(n - 1)
            }
        };
        // Near rows first (the arm's workspace), serpentine so each move is short.
        let mut points = Vec::new();
        for j in 0..ny {
            for k in 0..nx {
                let i = if j % 2 == 0 { k } else { nx - 1 - k };
                points.push(Point3::new(
                    at(i, nx, r[0], r[1]),
                    at(j, ny, r[2], r[3]),
                    s.height_m,
                ));
            }
        }
        Ok(SearchConfig {
            points,
            after_ns: s.after_ms * 1_000_000,
            after_lost_ns: s.after_lost_ms * 1_000_000,
            dwell_ns: s.dwell_ms * 1_000_000,
        })
    }
}

pub struct Search {
    cfg: SearchConfig,
    /// When the target was last seen (or the search was created).
    seen_ns: u64,
    /// The point being looked at and since when.
    current: Option<(usize, u64)>,
    /// The target has been seen since the start.
    ever_seen: bool,
}

impl Search {
    pub fn new(cfg: SearchConfig, now_ns: u64) -> Search {
        Search {
            cfg,
            seen_ns: now_ns,
            current: None,
            ever_seen: false,
        }
    }

    /// The target was seen at `now_ns`: the search stops.
    pub fn seen(&mut self, now_ns: u64) {
        self.seen_ns = now_ns;
        self.current = None;
        self.ever_seen = true;
    }

    pub fn searching(&self) -> bool {
        self.current.is_some()
    }

    /// At `now_ns`: a new point to look at, when the search starts or the dwell on the
    /// current point is over (`None`: keep looking where the head looks).
    pub fn next(&mut self, now_ns: u64) -> Option<Point3<f64>> {
        let after = if self.ever_seen {
            self.cfg.after_lost_ns
        } else {
            self.cfg.after_ns
        };
        if now_ns.saturating_sub(self.seen_ns) < after {
            return None;
        }
        let n = self.cfg.points.len();
        let k = match self.current {
            None => 0,
            Some((k, since)) if now_ns.saturating_sub(since) >= self.cfg.dwell_ns => (k + 1) % n,
            Some(_) => return None,
        };
        self.current = Some((k, now_ns));
        Some(self.cfg.points[k])
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn cfg() -> SearchConfig {
        SearchConfig::parse(
            include_str!("../../../config/gaze.toml"),
            Path::new("config/gaze.toml"),
        )
        .unwrap()
    }

    #[test]
    fn the_scan_starts_after_the_target_is_unseen_and_walks_the_grid() {
        let c = cfg();
        let n = c.points.len();
        let (after, dwell) = (c.after_ns, c.dwell_ns);
        let mut s = Search::new(c.clone(), 0);
        assert_eq!(s.next(after - MS), None);
        assert_eq!(s.next(after), Some(c.points[0]));
        assert_eq!(s.next(after + dwell - MS), None);
        assert_eq!(s.next(after + dwell), Some(c.points[1]));
        // Seen: no more points until it has been unseen for `after_lost`, longer than
        // `after` (the hand hides it in a grasp).
        let lost = c.after_lost_ns;
        assert!(lost > after);
        s.seen(after + dwell + MS);
        assert!(!s.searching());
        assert_eq!(s.next(after + dwell + MS + after), None);
        let t = after + dwell + MS + lost;
        assert_eq!(s.next(t), Some(c.points[0]));
        // The scan wraps around.
        let mut t = t;
        for k in 1..=n {
            t += dwell;
            assert_eq!(s.next(t), Some(c.points[k % n]));
        }
    }

    #[test]
    fn a_bad_region_is_refused_naming_the_key() {
        // x_min > x_max.
        let text = include_str!("../../../config/gaze.toml")
            .replace("region_m = [-0.45, 0.55,", "region_m = [0.55, -0.45,");
        let e = SearchConfig::parse(&text, Path::new("g.toml"))
            .err()
            .unwrap();
        assert!(
            e.0.contains("g.toml: search.region_m = [0.55, -0.45"),
            "{}",
            e.0
        );
    }
}
