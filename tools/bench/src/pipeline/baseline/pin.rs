//! A baseline thread's place: its core, its scheduling class, its CPU time.

//! The baseline: the same stages as threads of this process, crossbeam channels between them.

use anyhow::{Context, Result, bail};

/// SCHED_FIFO at `prio` for the calling thread (None: back to SCHED_OTHER).
pub(crate) fn set_thread_fifo(prio: Option<i32>) -> Result<()> {
    let (policy, p) = match prio {
        Some(p) => (libc::SCHED_FIFO, p),
        None => (libc::SCHED_OTHER, 0),
    };
    let param = libc::sched_param { sched_priority: p };
    // SAFETY: pid 0 is the calling thread; `param` outlives the call.
    if unsafe { libc::sched_setscheduler(0, policy, &param) } != 0 {
        bail!(
            "cannot set SCHED_FIFO priority {prio:?}: {}",
            std::io::Error::last_os_error()
        );
    }
    Ok(())
}

/// The calling thread's cores, put back when dropped.
pub(crate) struct Affinity(libc::cpu_set_t);

impl Affinity {
    /// The cores the calling thread may run on.
    pub(crate) fn allowed() -> Result<libc::cpu_set_t> {
        // SAFETY: a zeroed cpu_set_t is an empty set for sched_getaffinity to fill;
        // pid 0 is the calling thread.
        unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
                bail!("sched_getaffinity: {}", std::io::Error::last_os_error());
            }
            Ok(set)
        }
    }

    /// Pins the calling thread to `core` (None: leaves it as it is).
    pub(crate) fn pin(core: Option<usize>) -> Result<Affinity> {
        let was = Affinity::allowed()?;
        if let Some(c) = core {
            crate::transport::pin_self(c).context("a baseline thread")?;
        }
        Ok(Affinity(was))
    }
}

impl Drop for Affinity {
    fn drop(&mut self) {
        // SAFETY: as in `pin`; failing to widen the set again only leaves it pinned.
        unsafe {
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &self.0);
        }
    }
}

pub(crate) fn thread_cpu_s() -> f64 {
    // SAFETY: getrusage writes the struct; RUSAGE_THREAD is Linux's per-thread usage.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    if unsafe { libc::getrusage(libc::RUSAGE_THREAD, &mut ru) } != 0 {
        return 0.0;
    }
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    tv(ru.ru_utime) + tv(ru.ru_stime)
}

#[cfg(test)]
mod tests {
    use super::Affinity;

    pub(crate) fn cores() -> usize {
        // SAFETY: CPU_COUNT reads the set it is given.
        unsafe { libc::CPU_COUNT(&Affinity::allowed().unwrap()) as usize }
    }

    /// A pinned baseline thread runs on its core; the source's thread gets its cores
    /// back after its run.
    #[test]
    pub(crate) fn a_pin_holds_until_dropped() {
        let before = cores();
        // The first core this thread may use (a cpuset or taskset may leave out 0).
        let set = Affinity::allowed().unwrap();
        // SAFETY: CPU_ISSET reads the set it is given, at indices below its size.
        let first = (0..libc::CPU_SETSIZE as usize)
            .find(|&c| unsafe { libc::CPU_ISSET(c, &set) })
            .unwrap();
        {
            let _p = Affinity::pin(Some(first)).unwrap();
            assert_eq!(cores(), 1);
            // SAFETY: sched_getcpu has no preconditions.
            assert_eq!(unsafe { libc::sched_getcpu() }, first as i32);
        }
        assert_eq!(cores(), before);
        let _q = Affinity::pin(None).unwrap();
        assert_eq!(cores(), before, "None leaves the thread as it is");
    }
}
