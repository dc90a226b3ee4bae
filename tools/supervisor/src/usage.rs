use crate::*;
use std::time::{Duration, Instant};

/// CPU time of one configured process over the run (a part of the run summary).
pub use messages::summary::ProcessUsage;

/// Seconds between the /proc samples of where each child runs.
pub(crate) const SAMPLE_EVERY: Duration = Duration::from_secs(1);

pub(crate) fn sample_cores(procs: &mut [Proc]) {
    for p in procs.iter_mut() {
        if let State::Running { pid, .. } = p.state
            && let Ok(text) = std::fs::read_to_string(format!("/proc/{pid}/stat"))
            && let Ok(st) = profile::ProcStat::parse(&text)
        {
            p.usage.see_core(st.processor);
        }
    }
}

/// Books a reaped instance's CPU and wall time on its process.
pub(crate) fn account(p: &mut Proc, since: Instant, cpu_s: f64) {
    p.usage.cpu_s += cpu_s;
    p.usage.wall_s += since.elapsed().as_secs_f64();
}

pub fn usage_table(usage: &[ProcessUsage]) -> String {
    let mut out = format!(
        "{:<22} {:>6} {:>6} {:>5} {:>9} {:>7}  {}\n",
        "process", "pinned", "starts", "hung", "cpu s", "cpu %", "cores seen (samples)"
    );
    for u in usage {
        let cores: Vec<String> = u
            .cores_seen
            .iter()
            .map(|(c, n)| format!("{c}:{n}"))
            .collect();
        out.push_str(&format!(
            "{:<22} {:>6} {:>6} {:>5} {:>9.3} {:>7.1}  {}\n",
            u.name,
            u.pinned_core
                .map(|c| c.to_string())
                .unwrap_or_else(|| "-".into()),
            u.starts,
            u.hung_kills,
            u.cpu_s,
            u.cpu_percent,
            cores.join(" ")
        ));
    }
    out
}
