//! Finding and removing what dead processes left in shared memory.

use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;

/// A node of the domain as iceoryx2 sees it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeInfo {
    pub name: String,
    pub pid: Option<i32>,
    pub alive: bool,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CleanupReport {
    pub alive: usize,
    pub removed: usize,
    pub failed: usize,
}

fn details_of(view: &impl NodeView) -> (String, Option<i32>) {
    match view.details() {
        Some(d) => (d.name().to_string(), Some(d.process_id().value())),
        None => ("?".to_string(), None),
    }
}

/// Every node registered in the domain, alive or dead.
pub fn list_nodes(cfg: &crate::Domain) -> crate::Result<Vec<NodeInfo>> {
    let mut out = Vec::new();
    Node::<ipc::Service>::list(&cfg.0, |state| {
        match &state {
            NodeState::Alive(v) => {
                let (name, pid) = details_of(v);
                out.push(NodeInfo {
                    name,
                    pid,
                    alive: true,
                });
            }
            NodeState::Dead(v) => {
                let (name, pid) = details_of(v);
                out.push(NodeInfo {
                    name,
                    pid,
                    alive: false,
                });
            }
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => {}
        }
        CallbackProgression::Continue
    })
    .map_err(|e| crate::BusError::Node {
        node: "(list)".into(),
        reason: format!("{e:?}"),
    })?;
    Ok(out)
}

/// Removes the shared memory, node and service files of every dead node of the domain
/// (a process killed with SIGKILL cannot clean up after itself). A zombie child still
/// counts as alive: the supervisor reaps its children before calling this.
pub fn cleanup_dead_nodes(cfg: &crate::Domain) -> crate::Result<CleanupReport> {
    let mut report = CleanupReport::default();
    Node::<ipc::Service>::list(&cfg.0, |state| {
        match state {
            NodeState::Alive(_) => report.alive += 1,
            // A node being created looks dead until it holds its monitor lock: one
            // whose process still runs (or that has no details yet) is left alone, or
            // two tools starting at once would delete each other's ports.
            NodeState::Dead(view) if !process_gone(details_of(&view).1) => report.alive += 1,
            NodeState::Dead(view) => match view.try_remove_stale_resources() {
                Ok(()) => report.removed += 1,
                Err(_) => report.failed += 1,
            },
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => report.failed += 1,
        }
        CallbackProgression::Continue
    })
    .map_err(|e| crate::BusError::Node {
        node: "(cleanup)".into(),
        reason: format!("{e:?}"),
    })?;
    Ok(report)
}

/// Whether the process of a dead-looking node is really gone: no such process, or a
/// zombie (the supervisor reaps its children before it cleans up). Unknown: not gone.
fn process_gone(pid: Option<i32>) -> bool {
    let Some(pid) = pid else {
        return false;
    };
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        // The state follows the command name, which is in parentheses.
        Ok(stat) => stat
            .rsplit_once(')')
            .is_some_and(|(_, rest)| rest.trim_start().starts_with(['Z', 'X'])),
        Err(_) => true,
    }
}

/// After the last node of a domain is gone, removes the few files iceoryx2 keeps by
/// design (its global management segment) so nothing of the run remains. Only files
/// whose names start with the domain's prefix are touched, and only when no node of
/// the domain is alive. Returns the paths removed.
pub fn remove_all_resources(cfg: &crate::Domain) -> crate::Result<Vec<std::path::PathBuf>> {
    // Only when every node is known dead: an alive node, or one we cannot inspect
    // (another user's, or being created), may still be using the files.
    let mut only_dead = true;
    Node::<ipc::Service>::list(&cfg.0, |state| {
        if !matches!(state, NodeState::Dead(_)) {
            only_dead = false;
        }
        CallbackProgression::Continue
    })
    .map_err(|e| crate::BusError::Node {
        node: "(list)".into(),
        reason: format!("{e:?}"),
    })?;
    if !only_dead {
        return Ok(Vec::new());
    }
    let prefix = cfg.0.global.prefix.to_string();
    let mut removed = Vec::new();
    let root = std::path::PathBuf::from(cfg.0.global.root_path().to_string());
    for dir in [std::path::PathBuf::from("/dev/shm"), root] {
        remove_prefixed(&dir, &prefix, &mut removed);
    }
    Ok(removed)
}

fn remove_prefixed(dir: &std::path::Path, prefix: &str, removed: &mut Vec<std::path::PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let path = e.path();
        let Ok(ft) = e.file_type() else { continue };
        if ft.is_dir() {
            remove_prefixed(&path, prefix, removed);
            continue;
        }
        let name = e.file_name();
        if name.to_string_lossy().starts_with(prefix) && std::fs::remove_file(&path).is_ok() {
            removed.push(path);
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::process_gone;

    #[test]
    fn a_running_process_or_an_unknown_one_is_not_gone_a_reaped_one_is() {
        assert!(!process_gone(Some(std::process::id() as i32)));
        assert!(!process_gone(None));
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let pid = child.id() as i32;
        child.wait().unwrap();
        assert!(process_gone(Some(pid)));
    }
}
