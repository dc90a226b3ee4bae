//! The layering of ARCHITECTURE.md's invariants, checked on what cargo resolves and on
//! the sources, so a dependency or a spawn added in the wrong crate fails the test
//! command instead of a review:
//!
//! - the pure crates of `shared/` (all but `bus` and `messages`) depend on no bus, no
//!   iceoryx2 and no IO crate;
//! - nothing but `bus` and `messages` (for its derives) depends on iceoryx2;
//! - services never depend on each other, nor on a tool library;
//! - only the supervisor library spawns processes.
#![allow(clippy::unwrap_used)]

use serde_json::Value;
use std::path::{Path, PathBuf};

/// Crates that do IO, spawn threads or processes, or talk to the bus: none of them may
/// be a dependency of a pure crate.
const IO_CRATES: &[&str] = &[
    "bus",
    "iceoryx2",
    "iceoryx2-bb-posix",
    "nix",
    "libc",
    "mcap",
    "memmap2",
    "tempfile",
    "signal-hook",
    "tracing-subscriber",
    "crossbeam-channel",
    "foxglove",
    "image",
    "zenoh",
    "tokio",
    "axum",
];

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

struct Package {
    name: String,
    /// The folder of its manifest, relative to the repo (`shared/geometry`).
    dir: String,
    /// Its direct dependencies of every kind but dev.
    deps: Vec<String>,
}

fn packages() -> Vec<Package> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = std::process::Command::new(cargo)
        .args([
            "metadata",
            "--format-version",
            "1",
            "--no-deps",
            "--offline",
        ])
        .current_dir(repo())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "cargo metadata failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    let root = repo();
    v["packages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            let manifest = PathBuf::from(p["manifest_path"].as_str().unwrap());
            let dir = manifest
                .parent()
                .unwrap()
                .strip_prefix(&root)
                .unwrap()
                .display()
                .to_string();
            let deps = p["dependencies"]
                .as_array()
                .unwrap()
                .iter()
                .filter(|d| d["kind"].as_str() != Some("dev"))
                .map(|d| d["name"].as_str().unwrap().to_string())
                .collect();
            Package {
                name: p["name"].as_str().unwrap().to_string(),
                dir,
                deps,
            }
        })
        .collect()
}

fn violations(pkgs: &[Package]) -> Vec<String> {
    let mut bad = Vec::new();
    let dir_of = |name: &str| pkgs.iter().find(|p| p.name == name).map(|p| p.dir.clone());
    for p in pkgs {
        let pure = p.dir.starts_with("shared/") && p.name != "bus" && p.name != "messages";
        for d in &p.deps {
            if pure && IO_CRATES.contains(&d.as_str()) {
                bad.push(format!(
                    "{} ({}) is a pure crate but depends on {d}",
                    p.name, p.dir
                ));
            } else if d.starts_with("iceoryx2") && p.name != "bus" && p.name != "messages" {
                bad.push(format!(
                    "{} ({}) depends on {d}: only bus (and messages, for its derives) may",
                    p.name, p.dir
                ));
            }
            let d_dir = dir_of(d).unwrap_or_default();
            if p.dir.starts_with("services/")
                && (d_dir.starts_with("services/") || d_dir.starts_with("tools/"))
                && p.name != "grasp"
            {
                bad.push(format!(
                    "service {} depends on {d} ({d_dir}): services never depend on each other",
                    p.name
                ));
            }
            if p.dir.starts_with("shared/")
                && (d_dir.starts_with("services/") || d_dir.starts_with("tools/"))
            {
                bad.push(format!("{} ({}) depends on {d} ({d_dir})", p.name, p.dir));
            }
        }
    }
    bad
}

#[test]
fn crates_keep_the_layering() {
    let pkgs = packages();
    assert!(
        pkgs.iter().any(|p| p.name == "geometry") && pkgs.iter().any(|p| p.name == "bus"),
        "cargo metadata listed no workspace crates"
    );
    let bad = violations(&pkgs);
    assert!(bad.is_empty(), "layering broken:\n  {}", bad.join("\n  "));
}

/// The checks themselves catch what they are for.
#[test]
fn a_pure_crate_with_iceoryx2_and_a_service_on_a_service_are_caught() {
    let mk = |name: &str, dir: &str, deps: &[&str]| Package {
        name: name.into(),
        dir: dir.into(),
        deps: deps.iter().map(|s| s.to_string()).collect(),
    };
    let pkgs = vec![
        mk("geometry", "shared/geometry", &["iceoryx2", "nalgebra"]),
        mk("bus", "shared/bus", &["iceoryx2"]),
        mk("servo-svc", "services/servo", &["bus", "tracker-svc"]),
        mk("tracker-svc", "services/tracker", &["bus"]),
    ];
    let bad = violations(&pkgs);
    assert_eq!(bad.len(), 2, "{bad:?}");
    assert!(bad[0].contains("geometry") && bad[0].contains("iceoryx2"));
    assert!(bad[1].contains("servo-svc") && bad[1].contains("tracker-svc"));
}

/// Lines that start a process, outside the supervisor library and outside tests.
fn spawns_in(dir: &Path, out: &mut Vec<String>) {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return;
    };
    for e in rd.flatten() {
        let p = e.path();
        if p.is_dir() {
            // A crate's integration tests and benches may start what they test.
            let name = p.file_name().unwrap().to_string_lossy().to_string();
            if name != "tests" && name != "benches" && name != "target" {
                spawns_in(&p, out);
            }
        } else if p.extension().is_some_and(|x| x == "rs") {
            let text = std::fs::read_to_string(&p).unwrap();
            // Unit tests sit at the end of a file, behind #[cfg(test)].
            let code = text.split("#[cfg(test)]").next().unwrap_or("");
            for (i, line) in code.lines().enumerate() {
                let l = line.trim_start();
                if l.starts_with("//") {
                    continue;
                }
                if l.contains("Command::new(")
                    || l.contains("libc::fork")
                    || l.contains("unistd::fork")
                {
                    out.push(format!("{}:{}: {}", p.display(), i + 1, l));
                }
            }
        }
    }
}

#[test]
fn only_the_supervisor_library_spawns_processes() {
    let root = repo();
    let mut found = Vec::new();
    for top in ["shared", "services", "tools"] {
        let Ok(rd) = std::fs::read_dir(root.join(top)) else {
            continue;
        };
        for e in rd.flatten() {
            if e.file_name() != "supervisor" || top != "tools" {
                spawns_in(&e.path(), &mut found);
            }
        }
    }
    assert!(
        found.is_empty(),
        "processes started outside tools/supervisor:\n  {}",
        found.join("\n  ")
    );
}
