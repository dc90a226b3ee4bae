use super::*;

fn host() -> (tempdir::Dir, Vec<PathBuf>) {
    let d = tempdir::Dir::new();
    let bin = d.path.join("sg-ok");
    std::fs::write(&bin, "#!/bin/sh\n").unwrap();
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&bin, std::fs::Permissions::from_mode(0o755)).unwrap();
    let dirs = vec![d.path.clone()];
    (d, dirs)
}

mod tempdir {
    pub struct Dir {
        pub path: std::path::PathBuf,
    }
    impl Dir {
        pub fn new() -> Dir {
            use std::sync::atomic::{AtomicU32, Ordering};
            static N: AtomicU32 = AtomicU32::new(0);
            let path = std::env::temp_dir().join(format!(
                "grasp-cfg-{}-{}",
                std::process::id(),
                N.fetch_add(1, Ordering::Relaxed)
            ));
            std::fs::create_dir_all(&path).unwrap();
            Dir { path }
        }
    }
    impl Drop for Dir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.path);
        }
    }
}

fn check(text: &str) -> Result<RunConfig> {
    let (d, dirs) = host();
    let h = Host {
        cores: vec![0, 1],
        search_dirs: &dirs,
    };
    parse(text, &d.path.join("run.toml"), &h)
}

const OK: &str = r#"
[[process]]
name = "a"
binary = "sg-ok"
core = 1
"#;

#[test]
fn a_good_config_validates() {
    let c = check(OK).unwrap();
    assert_eq!(c.processes[0].core, Some(1));
    assert_eq!(c.processes[0].restart, Restart::OnFailure);
    assert_eq!(c.prefix, DEFAULT_PREFIX);
}

fn err(text: &str) -> String {
    format!("{:#}", check(text).unwrap_err())
}

#[test]
fn unknown_key_is_named() {
    let e = err("[[process]]\nname = \"a\"\nbinary = \"sg-ok\"\ncroe = 1\n");
    assert!(e.contains("run.toml") && e.contains("croe"), "{e}");
}

#[test]
fn wrong_type_is_named() {
    let e = err("[[process]]\nname = \"a\"\nbinary = \"sg-ok\"\ncore = \"one\"\n");
    assert!(e.contains("run.toml") && e.contains("core"), "{e}");
}

#[test]
fn missing_binary_is_named() {
    let e = err("[[process]]\nname = \"a\"\nbinary = \"sg-not-there\"\n");
    assert!(
        e.contains("process[0].binary") && e.contains("sg-not-there"),
        "{e}"
    );
}

#[test]
fn core_beyond_machine_is_named() {
    let e = err("[[process]]\nname = \"a\"\nbinary = \"sg-ok\"\ncore = 2\n");
    assert!(
        e.contains("process[0].core = 2") && e.contains("cores [0, 1]"),
        "{e}"
    );
    let e = err("[[process]]\nname = \"a\"\nbinary = \"sg-ok\"\ncore = -1\n");
    assert!(e.contains("process[0].core = -1"), "{e}");
}

#[test]
fn other_bad_values_are_named() {
    assert!(
        err("[[process]]\nname = \"a\"\nbinary = \"sg-ok\"\nrestart = \"sometimes\"\n")
            .contains("process[0].restart")
    );
    assert!(err("[[process]]\nname = \"a b\"\nbinary = \"sg-ok\"\n").contains("process[0].name"));
    assert!(
        err("[bus]\nprefix = \"../x\"\n[[process]]\nname = \"a\"\nbinary = \"sg-ok\"\n")
            .contains("bus.prefix")
    );
    assert!(
        err(
            "[bus]\niceoryx_config = \"nope.toml\"\n[[process]]\nname = \"a\"\nbinary = \"sg-ok\"\n"
        )
        .contains("bus.iceoryx_config")
    );
    assert!(err("").contains("no [[process]]"));
    let dup = format!("{OK}{OK}");
    assert!(err(&dup).contains("another process has this name"));
}

#[test]
fn cpu_latency_request_is_range_checked() {
    let c = check(&format!("[supervisor]\ncpu_dma_latency_us = 0\n{OK}")).unwrap();
    assert_eq!(c.cpu_dma_latency_us, Some(0));
    assert_eq!(check(OK).unwrap().cpu_dma_latency_us, None);
    let e = err(&format!("[supervisor]\ncpu_dma_latency_us = -5\n{OK}"));
    assert!(e.contains("supervisor.cpu_dma_latency_us = -5"), "{e}");
    let e = err(&format!("[supervisor]\ncpu_dma_latency_us = 5000000\n{OK}"));
    assert!(e.contains("cpu_dma_latency_us = 5000000"), "{e}");
}

#[test]
fn liveness_timeout_is_on_by_default_off_at_zero_and_range_checked() {
    assert_eq!(
        check(OK).unwrap().liveness_timeout,
        Some(Duration::from_millis(DEFAULT_LIVENESS_MS))
    );
    let c = check(&format!("[supervisor]\nliveness_timeout_ms = 0\n{OK}")).unwrap();
    assert_eq!(c.liveness_timeout, None);
    let c = check(&format!("[supervisor]\nliveness_timeout_ms = 1500\n{OK}")).unwrap();
    assert_eq!(c.liveness_timeout, Some(Duration::from_millis(1500)));
    let mut c = check(OK).unwrap();
    c.set_liveness_timeout_ms(0).unwrap();
    assert_eq!(c.liveness_timeout, None);
    let e = format!("{:#}", c.set_liveness_timeout_ms(300).unwrap_err());
    assert!(e.contains("--liveness-timeout-ms = 300"), "{e}");
    for bad in ["300", "-1", "99999999"] {
        let e = err(&format!("[supervisor]\nliveness_timeout_ms = {bad}\n{OK}"));
        assert!(
            e.contains(&format!("supervisor.liveness_timeout_ms = {bad}")),
            "{e}"
        );
    }
}

#[test]
fn start_up_timeout_defaults_is_off_at_zero_can_be_set_per_process_and_is_range_checked() {
    let c = check(OK).unwrap();
    let p = &c.processes[0];
    assert_eq!(
        p.startup_timeout,
        Some(Duration::from_millis(DEFAULT_STARTUP_MS))
    );
    assert_eq!(p.startup_key, "supervisor.startup_timeout_ms");
    let c = check(&format!("[supervisor]\nstartup_timeout_ms = 0\n{OK}")).unwrap();
    assert_eq!(c.processes[0].startup_timeout, None);
    // A process's own key wins over the supervisor's, and names itself.
    let two = format!(
        "[supervisor]\nstartup_timeout_ms = 5000\n{OK}\n[[process]]\nname = \"slow\"\nbinary = \"sg-ok\"\nstartup_timeout_ms = 120000\n"
    );
    let c = check(&two).unwrap();
    assert_eq!(c.processes[0].startup_timeout, Some(Duration::from_secs(5)));
    assert_eq!(
        c.processes[1].startup_timeout,
        Some(Duration::from_secs(120))
    );
    assert_eq!(c.processes[1].startup_key, "process[1].startup_timeout_ms");
    for bad in ["999", "-5", "3600001"] {
        let e = err(&format!("[supervisor]\nstartup_timeout_ms = {bad}\n{OK}"));
        assert!(
            e.contains(&format!("supervisor.startup_timeout_ms = {bad}")),
            "{e}"
        );
        let e = err(&format!("{OK}startup_timeout_ms = {bad}\n"));
        assert!(
            e.contains(&format!("process[0].startup_timeout_ms = {bad}")),
            "{e}"
        );
    }
}
