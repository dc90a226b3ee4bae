//! Two network namespaces joined by a veth pair: two "hosts" on one machine, each with
//! its own network stack (its own loopback, one address on the link between them), so
//! the two-host tests cross a real link, and cut it by taking the link down.
//!
//! Needs root and iproute2's `ip` (CI runs as root; `scripts/setup-system.sh` installs
//! iproute2). Where either is missing, [`NetPair::new`] says why and the caller falls
//! back to loopback, saying so.

use std::path::Path;
use std::process::{Command, Stdio};

/// Host A's and host B's addresses on the link.
pub const ADDR: [&str; 2] = ["10.47.0.1", "10.47.0.2"];
const VETH: [&str; 2] = ["veth-a", "veth-b"];

/// The pair of namespaces, deleted (with their link) on drop.
pub struct NetPair {
    names: [String; 2],
}

fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip")
        .args(args)
        .stdin(Stdio::null())
        .output()
        .map_err(|e| format!("cannot run `ip`: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "`ip {}` failed: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

/// Deletes the namespaces of test processes that are gone (a test killed before its
/// drop ran), so they do not pile up across runs.
fn remove_orphans() {
    let Ok(out) = Command::new("ip").args(["netns", "list"]).output() else {
        return;
    };
    for line in String::from_utf8_lossy(&out.stdout).lines() {
        let Some(name) = line.split_whitespace().next() else {
            continue;
        };
        let Some(pid) = name
            .strip_prefix("sgt-")
            .and_then(|r| r.split('-').next())
            .and_then(|p| p.parse::<u32>().ok())
        else {
            continue;
        };
        if !Path::new(&format!("/proc/{pid}")).exists() {
            let _ = ip(&["netns", "del", name]);
        }
    }
}

impl NetPair {
    /// Two fresh namespaces `sgt-<pid>-<tag>-a|b`, a veth pair between them, each end
    /// up with its address, loopback up in both. An error says why they cannot be made.
    pub fn new(tag: &str) -> Result<NetPair, String> {
        remove_orphans();
        let base = format!("sgt-{}-{tag}", std::process::id());
        let names = [format!("{base}-a"), format!("{base}-b")];
        let pair = NetPair {
            names: names.clone(),
        };
        for n in &names {
            ip(&["netns", "add", n])?;
        }
        ip(&[
            "link", "add", VETH[0], "netns", &names[0], "type", "veth", "peer", "name", VETH[1],
            "netns", &names[1],
        ])?;
        for i in 0..2 {
            ip(&[
                "-n",
                &names[i],
                "addr",
                "add",
                &format!("{}/24", ADDR[i]),
                "dev",
                VETH[i],
            ])?;
            ip(&["-n", &names[i], "link", "set", VETH[i], "up"])?;
            ip(&["-n", &names[i], "link", "set", "lo", "up"])?;
        }
        Ok(pair)
    }

    /// `program` to be run inside host `host`'s namespace (0: A, 1: B). `ip netns exec`
    /// execs it in place, so the child's pid is the program's.
    pub fn command(&self, host: usize, program: &Path) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.names[host]]).arg(program);
        c
    }

    pub fn name(&self, host: usize) -> &str {
        &self.names[host]
    }

    /// Takes host A's end of the link down (a cable pulled) or up again.
    pub fn set_link(&self, up: bool) {
        let state = if up { "up" } else { "down" };
        if let Err(e) = ip(&["-n", &self.names[0], "link", "set", VETH[0], state]) {
            panic!("cannot set the link {state}: {e}");
        }
    }
}

impl Drop for NetPair {
    fn drop(&mut self) {
        for n in &self.names {
            let _ = ip(&["netns", "del", n]);
        }
    }
}
