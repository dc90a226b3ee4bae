//! A PM QoS CPU wake-up latency request (`/dev/cpu_dma_latency`), held for a run.
//!
//! Why: between frames every process sleeps, and an idle core goes into an idle state.
//! On a VM that state is a halt the hypervisor must undo, so the first wake-up after
//! 33 ms of idle costs ~150 µs per process hop (`grasp bench transport --rate-hz 30`)
//! against ~25 µs with the request held. The kernel honours the request only while the
//! file stays open, so it ends with the process however that ends (no setting outlives a
//! crash). The cost: idle cores poll instead of halting, so the machine's idle power
//! (or, on a VM, the host's CPU) goes up. Opt-in for bench and real-time setups.

use anyhow::{Context, Result};
use std::fs::File;
use std::io::{Read, Write};
use std::path::Path;

pub const DEVICE: &str = "/dev/cpu_dma_latency";
/// What [`current`] reads when nobody holds a request (the kernel's default).
pub const NO_LIMIT_US: u32 = 2_000_000_000;

/// While alive, no CPU enters an idle state whose exit latency exceeds `us`.
#[derive(Debug)]
pub struct LatencyRequest {
    _file: File,
    pub us: u32,
}

/// Makes the request. Fails (naming the device and the cause) when the device is
/// missing or not writable: it needs root, or write access given by the administrator.
pub fn hold(us: u32) -> Result<LatencyRequest> {
    hold_at(Path::new(DEVICE), us)
}

fn hold_at(dev: &Path, us: u32) -> Result<LatencyRequest> {
    let mut f = File::options().write(true).open(dev).with_context(|| {
        format!(
            "cannot open {} to keep CPUs out of idle states deeper than {us} µs (needs root or write access)",
            dev.display()
        )
    })?;
    // The kernel takes a 32-bit binary value (or an ASCII hex string); binary it is.
    f.write_all(&(us as i32).to_ne_bytes())
        .with_context(|| format!("cannot write {us} µs to {}", dev.display()))?;
    Ok(LatencyRequest { _file: f, us })
}

/// The latency limit the kernel applies now (the smallest request held by anyone).
pub fn current() -> Result<u32> {
    let mut b = [0u8; 4];
    File::open(DEVICE)
        .and_then(|mut f| f.read_exact(&mut b))
        .with_context(|| format!("cannot read {DEVICE}"))?;
    Ok(i32::from_ne_bytes(b).max(0) as u32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_device_is_named_with_the_request() {
        let e = hold_at(Path::new("/nonexistent/cpu_dma_latency"), 0).unwrap_err();
        let msg = format!("{e:#}");
        assert!(msg.contains("/nonexistent/cpu_dma_latency"), "{msg}");
        assert!(msg.contains("0 µs"), "{msg}");
    }

    #[test]
    fn a_request_holds_while_open() {
        // Writable only as root: elsewhere the refusal must say so, which is the
        // behaviour a user without rights gets.
        match hold(7) {
            Ok(r) => {
                assert_eq!(r.us, 7);
                assert!(current().unwrap() <= 7);
            }
            Err(e) => assert!(format!("{e:#}").contains(DEVICE), "{e:#}"),
        }
    }
}
