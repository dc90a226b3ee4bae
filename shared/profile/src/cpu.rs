//! CPU accounting from Linux `/proc/<pid>/stat` lines (the caller reads the file).

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The fields of `/proc/<pid>/stat` a profile needs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ProcStat {
    pub pid: i32,
    /// User and system time in clock ticks (`sysconf(_SC_CLK_TCK)`), all threads.
    pub utime_ticks: u64,
    pub stime_ticks: u64,
    pub threads: u64,
    /// The CPU the process last ran on.
    pub processor: u32,
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ProcStatError {
    #[error("no ')' closing the command name in {0:?}")]
    NoCommand(String),
    #[error("field {field} missing or not a number in {line:?}")]
    Field { field: usize, line: String },
}

impl ProcStat {
    /// Parses one line of `/proc/<pid>/stat` (proc(5)). The command name may hold
    /// spaces and parentheses, so fields are counted after its last `)`.
    pub fn parse(line: &str) -> Result<ProcStat, ProcStatError> {
        let close = line
            .rfind(')')
            .ok_or_else(|| ProcStatError::NoCommand(line.into()))?;
        let pid_text = line[..close].split('(').next().unwrap_or("").trim();
        let rest: Vec<&str> = line[close + 1..].split_whitespace().collect();
        // Field n of proc(5) (1-based, field 3 is the state) is rest[n - 3].
        let num = |field: usize| -> Result<u64, ProcStatError> {
            rest.get(field - 3)
                .and_then(|s| s.parse::<u64>().ok())
                .ok_or_else(|| ProcStatError::Field {
                    field,
                    line: line.into(),
                })
        };
        Ok(ProcStat {
            pid: pid_text.parse().map_err(|_| ProcStatError::Field {
                field: 1,
                line: line.into(),
            })?,
            utime_ticks: num(14)?,
            stime_ticks: num(15)?,
            threads: num(20)?,
            processor: num(39)? as u32,
        })
    }
    pub fn cpu_ticks(&self) -> u64 {
        self.utime_ticks + self.stime_ticks
    }
}

/// CPU use of one process (or of one service across its restarts).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CpuUsage {
    /// User + system CPU seconds.
    pub cpu_s: f64,
    /// Wall-clock seconds over which `cpu_s` was spent.
    pub wall_s: f64,
    /// Samples by the core the process was last seen on ("core" → count).
    pub cores_seen: BTreeMap<String, u64>,
}

impl CpuUsage {
    /// Percent of one core.
    pub fn percent(&self) -> f64 {
        if self.wall_s > 0.0 {
            100.0 * self.cpu_s / self.wall_s
        } else {
            0.0
        }
    }
    pub fn see_core(&mut self, core: u32) {
        *self.cores_seen.entry(core.to_string()).or_default() += 1;
    }
    /// The core seen most often.
    pub fn main_core(&self) -> Option<u32> {
        self.cores_seen
            .iter()
            .max_by_key(|(_, n)| **n)
            .and_then(|(c, _)| c.parse().ok())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // A real line (from a sg-tracker) with a command name holding a space and a ')'.
    const LINE: &str = "4242 (sg tr)acker) S 4200 4242 4200 0 -1 4194560 1220 0 0 0 \
        731 164 0 0 20 0 3 0 98765 123456789 2345 18446744073709551615 1 1 0 0 0 0 0 \
        4096 0 0 0 0 17 1 0 0 0 0 0";

    #[test]
    fn parses_the_fields_after_the_command_name() {
        let s = ProcStat::parse(LINE).unwrap();
        assert_eq!(s.pid, 4242);
        assert_eq!(s.utime_ticks, 731);
        assert_eq!(s.stime_ticks, 164);
        assert_eq!(s.cpu_ticks(), 895);
        assert_eq!(s.threads, 3);
        assert_eq!(s.processor, 1);
    }

    #[test]
    fn a_truncated_line_names_the_missing_field() {
        let e = ProcStat::parse("17 (x) S 1 2 3").unwrap_err();
        assert!(matches!(e, ProcStatError::Field { field: 14, .. }), "{e}");
        assert!(matches!(
            ProcStat::parse("garbage"),
            Err(ProcStatError::NoCommand(_))
        ));
    }

    #[test]
    fn usage_reports_percent_and_the_usual_core() {
        let mut u = CpuUsage {
            cpu_s: 0.5,
            wall_s: 2.0,
            ..Default::default()
        };
        for c in [1, 1, 0, 1] {
            u.see_core(c);
        }
        assert_eq!(u.percent(), 25.0);
        assert_eq!(u.main_core(), Some(1));
    }
}
