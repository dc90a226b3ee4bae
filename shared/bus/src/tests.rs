use super::*;
use std::time::Duration;

#[test]
fn prefix_alphabet_is_enforced() {
    assert!(validate_prefix("sg_test-1").is_ok());
    assert!(validate_prefix("").is_err());
    assert!(validate_prefix("../etc").is_err());
    assert!(validate_prefix("a b").is_err());
}

#[test]
fn missing_config_file_names_the_path() {
    let opts = BusOptions {
        config_file: Some("/nonexistent/iceoryx2.toml".into()),
        prefix: None,
        ..Default::default()
    };
    let e = load_config(&opts).unwrap_err().to_string();
    assert!(e.contains("/nonexistent/iceoryx2.toml"), "{e}");
}

/// Skipping to the newest of several pending frames holds two samples at once; this
/// once exceeded the subscriber's borrow limit and killed the tracker.
#[test]
fn latest_frame_skips_older_ones() {
    let opts = BusOptions {
        config_file: None,
        prefix: Some(format!("sgut{}_", std::process::id())),
        ..Default::default()
    };
    let bus = Bus::open(&opts, "unit").unwrap();
    let publ = bus.frame_publisher("stereograsp/unit/frames", 64).unwrap();
    let sub = bus.frame_subscriber("stereograsp/unit/frames").unwrap();
    for seq in 0..3 {
        let mut l = publ.loan(64).unwrap();
        l.header_mut().seq = seq;
        l.payload_mut().fill(seq as u8);
        l.send().unwrap();
    }
    let (s, skipped) = sub.latest().unwrap().unwrap();
    // The buffer keeps the newest two (safe overflow dropped frame 0): one skipped.
    assert_eq!((s.user_header().seq, skipped), (2, 1));
    assert!(s.payload().iter().all(|&b| b == 2));
    drop(s);
    assert!(sub.latest().unwrap().is_none());
    drop((sub, publ, bus));
    let cfg = load_config(&opts).unwrap();
    remove_all_resources(&cfg).unwrap();
}

fn unit_bus(tag: &str) -> (Bus, BusOptions) {
    let opts = BusOptions {
        config_file: None,
        prefix: Some(format!("sgut{}{tag}_", std::process::id())),
        ..Default::default()
    };
    (Bus::open(&opts, "unit").unwrap(), opts)
}

fn pending(l: &Listener) -> usize {
    let mut n = 0;
    l.inner.try_wait(|_| n += 1).unwrap();
    n
}

/// A deferred send puts the message in the queue but wakes nobody until `wake`.
#[test]
fn deferred_send_wakes_only_when_told() {
    let (bus, opts) = unit_bus("d");
    let a = bus.publisher::<u64>("stereograsp/unit/a").unwrap();
    let b = bus.publisher::<u64>("stereograsp/unit/b").unwrap();
    let sa = bus.subscriber::<u64>("stereograsp/unit/a").unwrap();
    let sb = bus.subscriber::<u64>("stereograsp/unit/b").unwrap();
    let (_, wa) = a.send_deferred(1).unwrap();
    let (_, wb) = b.send_deferred(2).unwrap();
    assert_eq!((pending(sa.listener()), pending(sb.listener())), (0, 0));
    // Both messages are readable before either wake-up: a consumer woken by the
    // first finds the second too.
    wa.wake().unwrap();
    assert_eq!(pending(sa.listener()), 1);
    assert_eq!(
        (sa.receive().unwrap(), sb.receive().unwrap()),
        (Some(1), Some(2))
    );
    wb.wake().unwrap();
    assert_eq!(pending(sb.listener()), 1);
    drop((sa, sb, a, b, bus));
    remove_all_resources(&load_config(&opts).unwrap()).unwrap();
}

/// One WaitSet serves many waits: a timeout, an input, the supervisor's stop.
#[test]
fn a_waiter_reports_timeouts_inputs_and_stop() {
    let (bus, opts) = unit_bus("w");
    let p = bus.publisher::<u64>("stereograsp/unit/w").unwrap();
    let s = bus.subscriber::<u64>("stereograsp/unit/w").unwrap();
    let control = bus.control().unwrap();
    let stop = bus.control_notifier().unwrap();
    let waits = Waits::new().unwrap();
    let w = waits.attach(Some(&control), &[s.listener()]).unwrap();
    let t = std::time::Instant::now();
    assert_eq!(w.wait(Duration::from_millis(20)).unwrap(), Waited::TimedOut);
    assert!(
        t.elapsed() >= Duration::from_millis(15),
        "{:?}",
        t.elapsed()
    );
    for v in 0..3 {
        p.send(v).unwrap();
        assert_eq!(w.wait(Duration::from_secs(5)).unwrap(), Waited::Woken);
        assert_eq!(s.receive().unwrap(), Some(v));
        // The wake-up was drained: the next wait does not fire again for it.
        assert_eq!(w.wait(Duration::from_millis(5)).unwrap(), Waited::TimedOut);
    }
    stop.request_stop().unwrap();
    assert_eq!(
        w.wait(Duration::from_secs(5)).unwrap(),
        Waited::Stop(Exit::StopRequested)
    );
    drop(w);
    drop((waits, stop, control, s, p, bus));
    remove_all_resources(&load_config(&opts).unwrap()).unwrap();
}

/// A supervised loop beats on its slot while it idles (no input at all), and a
/// Waiter's long wait still lasts its whole timeout though the heartbeat's interval
/// wakes it on the way. Without a slot nothing beats.
#[test]
fn idle_loops_and_waits_beat_on_their_slot() {
    let opts = BusOptions {
        config_file: None,
        prefix: Some(format!("sgut{}hb_", std::process::id())),
        heartbeat_slot: Some(5),
    };
    let bus = Bus::open(&opts, "unit").unwrap();
    let health = health::HealthListener::create(&bus).unwrap();
    let control = bus.control().unwrap();
    let mut slots = Vec::new();
    let mut ticks = 0;
    // Ticks are read-outs only: every 100 ms, what beat since the last one.
    let exit = EventLoop::new()
        .control(&control)
        .tick(Duration::from_millis(100))
        .run(|_| {
            health.wait(Duration::ZERO, |s| slots.push(s))?;
            ticks += 1;
            Ok::<_, anyhow::Error>(if ticks == 12 {
                Flow::Stop
            } else {
                Flow::Continue
            })
        })
        .unwrap();
    assert_eq!(exit, Exit::Finished);
    // 1.2 s of idling at one beat per 250 ms: 4 or 5, each seen at one read-out.
    assert!(slots.len() >= 3, "{slots:?}");
    assert!(slots.iter().all(|&s| s == 5), "{slots:?}");

    let waits = Waits::new().unwrap();
    let w = waits.attach(Some(&control), &[]).unwrap();
    health.wait(Duration::ZERO, |_| {}).unwrap();
    let t = std::time::Instant::now();
    assert_eq!(
        w.wait(Duration::from_millis(700)).unwrap(),
        Waited::TimedOut
    );
    assert!(
        t.elapsed() >= Duration::from_millis(690),
        "{:?}",
        t.elapsed()
    );
    let mut seen = Vec::new();
    health.wait(Duration::ZERO, |s| seen.push(s)).unwrap();
    assert_eq!(seen, vec![5]);
    drop(w);
    drop((waits, control));

    let (quiet, quiet_opts) = unit_bus("hq");
    let health_q = health::HealthListener::create(&quiet).unwrap();
    let control_q = quiet.control().unwrap();
    let waits = Waits::new().unwrap();
    let w = waits.attach(Some(&control_q), &[]).unwrap();
    assert_eq!(
        w.wait(Duration::from_millis(300)).unwrap(),
        Waited::TimedOut
    );
    let mut none = Vec::new();
    health_q.wait(Duration::ZERO, |s| none.push(s)).unwrap();
    assert!(none.is_empty(), "{none:?}");
    drop(w);
    drop((waits, control_q, health_q, quiet));
    drop((health, bus));
    remove_all_resources(&load_config(&opts).unwrap()).unwrap();
    remove_all_resources(&load_config(&quiet_opts).unwrap()).unwrap();
}

/// A handler for SIGUSR1 without SA_RESTART, so the signal makes a blocked
/// epoll_wait fail with EINTR, as a stop and continue does.
fn interrupting_handler() {
    extern "C" fn nothing(_: libc::c_int) {}
    // SAFETY: a zeroed sigaction with an async-signal-safe handler that does nothing.
    unsafe {
        let mut sa: libc::sigaction = std::mem::zeroed();
        sa.sa_sigaction = nothing as *const () as usize;
        libc::sigemptyset(&mut sa.sa_mask);
        assert_eq!(libc::sigaction(libc::SIGUSR1, &sa, std::ptr::null_mut()), 0);
    }
}

/// From another thread, interrupts the calling thread with SIGUSR1 every 10 ms for
/// `for_` (so some land while it is blocked, however slow the machine), then runs
/// `then` there.
fn interrupt_me(
    for_: Duration,
    then: impl FnOnce() + Send + 'static,
) -> std::thread::JoinHandle<()> {
    interrupting_handler();
    // SAFETY: pthread_self has no preconditions.
    let me = unsafe { libc::pthread_self() } as usize;
    std::thread::spawn(move || {
        let end = std::time::Instant::now() + for_;
        while std::time::Instant::now() < end {
            std::thread::sleep(Duration::from_millis(10));
            // SAFETY: the test thread outlives the wait this interrupts (it joins us).
            unsafe { libc::pthread_kill(me as libc::pthread_t, libc::SIGUSR1) };
        }
        then();
    })
}

/// Sends `v` on `topic` from a node of its own (ports stay on their thread), and
/// keeps the publisher until `done`: a subscriber loses what a gone publisher sent.
fn send_from_elsewhere(
    opts: &BusOptions,
    topic: &'static str,
    v: u64,
    done: std::sync::mpsc::Receiver<()>,
) -> impl FnOnce() + Send + 'static {
    let opts = opts.clone();
    move || {
        let bus = Bus::open(&opts, "unit-sender").unwrap();
        let p = bus.publisher::<u64>(topic).unwrap();
        p.send(v).unwrap();
        let _ = done.recv_timeout(Duration::from_secs(10));
        drop((p, bus));
    }
}

/// A signal that asks for no stop interrupts a wait; the wait goes on.
#[test]
fn an_interrupted_wait_is_not_a_stop() {
    const TOPIC: &str = "stereograsp/unit/i";
    let (bus, opts) = unit_bus("i");
    let s = bus.subscriber::<u64>(TOPIC).unwrap();
    let waits = Waits::new().unwrap();
    let w = waits.attach(None, &[s.listener()]).unwrap();
    let t = std::time::Instant::now();
    let quiet = interrupt_me(Duration::from_millis(200), || {});
    // Interrupted every 10 ms; the wait still lasts its whole timeout.
    assert_eq!(
        w.wait(Duration::from_millis(300)).unwrap(),
        Waited::TimedOut
    );
    assert!(
        t.elapsed() >= Duration::from_millis(280),
        "{:?}",
        t.elapsed()
    );
    quiet.join().unwrap();

    let (done, rx) = std::sync::mpsc::channel();
    let sender = interrupt_me(
        Duration::from_millis(200),
        send_from_elsewhere(&opts, TOPIC, 7, rx),
    );
    assert_eq!(w.wait(Duration::from_secs(5)).unwrap(), Waited::Woken);
    assert_eq!(s.receive().unwrap(), Some(7));
    drop(done);
    sender.join().unwrap();
    drop(w);

    // The event loop too: interrupted, then woken by the input.
    let (done, rx) = std::sync::mpsc::channel();
    let sender = interrupt_me(
        Duration::from_millis(200),
        send_from_elsewhere(&opts, TOPIC, 8, rx),
    );
    let mut got = None;
    let t = std::time::Instant::now();
    let exit = EventLoop::new()
        .input(s.listener(), None)
        // Gives up rather than hang if the sender never sends.
        .tick(Duration::from_millis(500))
        .run(|w| -> anyhow::Result<Flow> {
            got = s.receive()?;
            let give_up = w == Wake::Tick && t.elapsed() > Duration::from_secs(10);
            Ok(if got.is_some() || give_up {
                Flow::Stop
            } else {
                Flow::Continue
            })
        })
        .unwrap();
    assert_eq!((exit, got), (Exit::Finished, Some(8)));
    drop(done);
    sender.join().unwrap();
    drop((waits, s, bus));
    remove_all_resources(&load_config(&opts).unwrap()).unwrap();
}

/// Two inputs notified before the loop waits come in one pass, in input order.
#[test]
fn a_pass_brings_every_input_of_the_wake_up() {
    let (bus, opts) = unit_bus("p");
    let pubs =
        ["stereograsp/unit/p0", "stereograsp/unit/p1"].map(|t| bus.publisher::<u64>(t).unwrap());
    let subs =
        ["stereograsp/unit/p0", "stereograsp/unit/p1"].map(|t| bus.subscriber::<u64>(t).unwrap());
    pubs[1].send(11).unwrap();
    pubs[0].send(10).unwrap();
    let mut passes = Vec::new();
    let exit = EventLoop::new()
        .input(subs[0].listener(), None)
        .input(subs[1].listener(), None)
        .tick(Duration::from_secs(5))
        .run_passes(|w| -> anyhow::Result<Flow> {
            passes.push(w.to_vec());
            Ok(Flow::Stop)
        })
        .unwrap();
    assert_eq!(exit, Exit::Finished);
    assert_eq!(passes, vec![vec![Wake::Input(0), Wake::Input(1)]]);
    assert_eq!(
        (subs[0].receive().unwrap(), subs[1].receive().unwrap()),
        (Some(10), Some(11))
    );
    drop((subs, pubs, bus));
    remove_all_resources(&load_config(&opts).unwrap()).unwrap();
}

#[test]
fn options_round_trip_to_args() {
    let o = BusOptions {
        config_file: Some("config/iceoryx2.toml".into()),
        prefix: Some("sgx".into()),
        ..Default::default()
    };
    assert_eq!(
        o.to_args(),
        vec![
            "--iceoryx-config",
            "config/iceoryx2.toml",
            "--bus-prefix",
            "sgx"
        ]
    );
}
