//! Unit tests of the supervisor's pure parts: backoff, silence, the usage table.
#![allow(clippy::unwrap_used)]

use crate::config::{ProcessSpec, Restart};
use crate::liveness::*;
use crate::*;
use std::time::{Duration, Instant};

#[test]
fn backoff_doubles_and_caps() {
    let spec = ProcessSpec {
        name: "x".into(),
        binary: "/bin/true".into(),
        args: vec![],
        core: None,
        rt_priority: None,
        restart: Restart::Always,
        max_restarts: 5,
        backoff: Duration::from_millis(100),
        backoff_max: Duration::from_millis(1000),
        ends_run: false,
        startup_timeout: None,
        startup_key: String::new(),
    };
    let ms: Vec<u128> = (0..6).map(|r| backoff(&spec, r).as_millis()).collect();
    assert_eq!(ms, vec![100, 200, 400, 800, 1000, 1000]);
}

#[test]
fn a_restarted_instance_beats_on_the_other_slot_of_its_process() {
    assert_ne!(heartbeat_slot(3, 1), heartbeat_slot(3, 2));
    assert_eq!(heartbeat_slot(3, 1), heartbeat_slot(3, 3));
    let all: std::collections::HashSet<usize> = (0..32)
        .flat_map(|i| [heartbeat_slot(i, 1), heartbeat_slot(i, 2)])
        .collect();
    assert_eq!(all.len(), 64);
    assert!(all.iter().all(|&s| s < bus::health::MAX_SLOTS));
}

#[test]
fn a_child_is_hung_only_once_it_was_silent_longer_than_the_limit() {
    let t0 = Instant::now();
    let limit = Duration::from_secs(3);
    let at = |ms| t0 + Duration::from_millis(ms);
    let hung = |beat, read| silence(beat, t0, read, limit, None);
    assert_eq!(hung(Some(t0), at(2_999)), None);
    assert_eq!(hung(Some(t0), at(3_000)), None);
    assert_eq!(
        hung(Some(t0), at(3_001)),
        Some(Silence::Hung(Duration::from_millis(3_001)))
    );
    // A beat newer than the read (counted as it came in): not silent at all.
    assert_eq!(hung(Some(at(10)), t0), None);
    // Silence counts up to the last read, not up to now: a supervisor that was
    // stopped for a minute has not read the beats of that minute yet.
    // (The caller passes the read's time, whatever the clock says now.)
    assert_eq!(hung(Some(t0), at(500)), None);
}

#[test]
fn a_child_that_never_beat_is_judged_on_its_start_up_timeout() {
    let t0 = Instant::now();
    let limit = Duration::from_secs(3);
    let at = |ms| t0 + Duration::from_millis(ms);
    let startup = Some(Duration::from_secs(30));
    // Started at t0, no beat yet: the liveness limit does not apply, the start-up
    // timeout does.
    assert_eq!(silence(None, t0, at(29_000), limit, startup), None);
    assert_eq!(silence(None, t0, at(30_000), limit, startup), None);
    assert_eq!(
        silence(None, t0, at(30_001), limit, startup),
        Some(Silence::NeverStarted(Duration::from_millis(30_001)))
    );
    // Off for this process: never judged before its first beat.
    assert_eq!(silence(None, t0, at(3_600_000), limit, None), None);
    // Once it beat, the start-up timeout is out of the picture.
    assert_eq!(silence(Some(at(100)), t0, at(2_000), limit, startup), None);
    assert_eq!(
        silence(Some(at(100)), t0, at(3_200), limit, startup),
        Some(Silence::Hung(Duration::from_millis(3_100)))
    );
    // A read taken before the start (a restarted instance, the reader's batch
    // still in flight) is not silence.
    assert_eq!(silence(None, at(500), t0, limit, startup), None);
}
