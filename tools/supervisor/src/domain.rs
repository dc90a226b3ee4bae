//! The iceoryx2 domain of a run: left clean by every command, refused when another run owns it.

use anyhow::{Result, bail};

/// Node names of the read-only tools. A tool may watch a domain before a run starts
/// on it (`grasp echo camera/left` in one terminal, then `grasp run`), so its node is
/// not "another run".
pub const ECHO_NODE: &str = "grasp-echo";
pub const HZ_NODE: &str = "grasp-hz";
pub const TOPICS_NODE: &str = "grasp-topics";
pub const PROFILE_NODE: &str = "grasp-profile";
pub const TOOL_NODES: [&str; 4] = [ECHO_NODE, HZ_NODE, TOPICS_NODE, PROFILE_NODE];
/// `grasp spec`'s node: it publishes into a run (not a read-only tool).
pub const SPEC_NODE: &str = "grasp-spec";

/// A tool's node is named after it, with the tool's pid appended.
pub fn is_node_of(tool: &str, node: &str) -> bool {
    node.strip_prefix(tool)
        .is_some_and(|rest| rest.is_empty() || rest.starts_with('-'))
}

/// Removes what dead processes left in the domain and, when no node of it is alive,
/// the last files iceoryx2 keeps, so nothing of a finished or killed run remains.
/// With `refuse_if_alive`, a live node other than a tool's means another run owns the
/// domain: refuse rather than have two supervisors fight over it.
pub fn clean_domain(cfg: &bus::Domain, refuse_if_alive: bool) -> Result<()> {
    let report = bus::cleanup_dead_nodes(cfg)?;
    if report.removed > 0 {
        crate::log(format!(
            "removed stale resources of {} dead node(s) on prefix {}",
            report.removed,
            cfg.prefix()
        ));
    }
    if refuse_if_alive && report.alive > 0 {
        let alive: Vec<String> = bus::list_nodes(cfg)?
            .into_iter()
            .filter(|n| n.alive && !TOOL_NODES.iter().any(|t| is_node_of(t, &n.name)))
            .map(|n| format!("{} (pid {})", n.name, n.pid.unwrap_or(-1)))
            .collect();
        if alive.is_empty() {
            // Only tools are watching; their files are theirs, nothing to remove.
            return Ok(());
        }
        bail!(
            "another run is active on iceoryx2 prefix {:?}: {}; stop it or use another prefix",
            cfg.prefix().to_string(),
            alive.join(", ")
        );
    }
    bus::remove_all_resources(cfg)?;
    Ok(())
}
