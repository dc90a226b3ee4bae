//! SIGINT and SIGTERM as a flag that stays set.
//!
//! iceoryx2 records signals in one slot that keeps only the last one, and its WaitSet
//! checks that slot before it blocks. A SIGTERM followed by any other signal before
//! that check (systemd and a shell's `kill %job` send SIGCONT right after SIGTERM; a
//! profiler sends SIGPROF) overwrites it, and the service would go on. Our handler sets
//! a flag nothing clears, then calls iceoryx2's recorder, so both see the request.

use std::sync::Once;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

static TERMINATION: AtomicBool = AtomicBool::new(false);
/// The handlers ours replaced, per signal (index as in `SIGNALS`), and whether each
/// takes siginfo (SA_SIGINFO: signal-hook's do, iceoryx2's does not).
static PREVIOUS: [AtomicUsize; 2] = [AtomicUsize::new(0), AtomicUsize::new(0)];
static PREVIOUS_SIGINFO: [AtomicBool; 2] = [AtomicBool::new(false), AtomicBool::new(false)];
const SIGNALS: [libc::c_int; 2] = [libc::SIGINT, libc::SIGTERM];

extern "C" fn on_termination(sig: libc::c_int, info: *mut libc::siginfo_t, ctx: *mut libc::c_void) {
    // Async-signal-safe: atomics, then the previous handler.
    TERMINATION.store(true, Ordering::SeqCst);
    let Some(i) = SIGNALS.iter().position(|&s| s == sig) else {
        return;
    };
    let prev = PREVIOUS[i].load(Ordering::SeqCst);
    if prev == libc::SIG_DFL || prev == libc::SIG_IGN || prev == libc::SIG_ERR {
        return;
    }
    // SAFETY: `prev` came from sigaction with the calling convention its SA_SIGINFO
    // flag says; handlers live as long as the program.
    unsafe {
        if PREVIOUS_SIGINFO[i].load(Ordering::SeqCst) {
            let f: extern "C" fn(libc::c_int, *mut libc::siginfo_t, *mut libc::c_void) =
                std::mem::transmute(prev);
            f(sig, info, ctx);
        } else {
            let f: extern "C" fn(libc::c_int) = std::mem::transmute(prev);
            f(sig);
        }
    }
}

/// Installs the handlers, once per process, after iceoryx2's (which it installs on
/// first use and which would otherwise replace ours).
pub(crate) fn install() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // Creates iceoryx2's handler now. It reads (and clears) its slot: at start-up
        // nothing is lost, as our flag is not in place yet either.
        let _ = iceoryx2_bb_posix::signal::SignalHandler::last_signal();
        for (i, &sig) in SIGNALS.iter().enumerate() {
            // SAFETY: zeroed sigaction structs are valid; the handler is
            // async-signal-safe; both pointers outlive the call.
            unsafe {
                let mut sa: libc::sigaction = std::mem::zeroed();
                sa.sa_sigaction = on_termination as *const () as usize;
                sa.sa_flags = libc::SA_SIGINFO;
                libc::sigemptyset(&mut sa.sa_mask);
                let mut old: libc::sigaction = std::mem::zeroed();
                if libc::sigaction(sig, &sa, &mut old) != 0 {
                    tracing::warn!(sig, "cannot install the termination handler");
                    continue;
                }
                PREVIOUS_SIGINFO[i].store(old.sa_flags & libc::SA_SIGINFO != 0, Ordering::SeqCst);
                PREVIOUS[i].store(old.sa_sigaction, Ordering::SeqCst);
            }
        }
    });
}

/// True once SIGINT or SIGTERM has arrived in a process whose bus handles them.
pub fn termination_requested() -> bool {
    TERMINATION.load(Ordering::SeqCst)
}
