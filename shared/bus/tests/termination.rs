//! A SIGTERM followed by another signal before the loop looks is still a stop.
//!
//! In a file of its own: it runs as its own process, and the flag it sets is sticky.
#![allow(clippy::unwrap_used)]

use bus::{Bus, BusOptions, Exit, Waited, Waits, remove_all_resources};
use std::time::Duration;

#[test]
fn a_sigterm_then_sigcont_still_stops_the_loop() {
    let opts = BusOptions {
        config_file: None,
        prefix: Some(format!("sgut{}t_", std::process::id())),
        ..Default::default()
    };
    let bus = Bus::open(&opts, "unit").unwrap();
    let s = bus.subscriber::<u64>("stereograsp/unit/t").unwrap();
    let waits = Waits::new().unwrap();
    let w = waits.attach(None, &[s.listener()]).unwrap();
    assert_eq!(w.wait(Duration::from_millis(20)).unwrap(), Waited::TimedOut);
    assert!(!bus::termination_requested());
    // What systemd and a shell's `kill %job` do: SIGTERM, then SIGCONT. Sent to this
    // thread, so both handlers have run, in that order, when pthread_kill returns.
    // SAFETY: pthread_kill to the calling thread with signals the bus handles.
    unsafe {
        libc::pthread_kill(libc::pthread_self(), libc::SIGTERM);
        libc::pthread_kill(libc::pthread_self(), libc::SIGCONT);
    }
    assert!(bus::termination_requested());
    // iceoryx2's own record now says SIGCONT; the wait must still see the stop.
    assert_eq!(
        w.wait(Duration::from_secs(5)).unwrap(),
        Waited::Stop(Exit::Signal)
    );
    drop(w);
    drop((waits, s, bus));
    remove_all_resources(&bus::load_config(&opts).unwrap()).unwrap();
}
