//! The running system as the page shows it, read from the bus's own registry: each
//! topic's publishing and subscribing nodes (the dataflow graph of what runs, not of
//! what a config says), and each node's process, alive or not, and how often the UI has
//! seen it come back under a new pid (a restart by the supervisor).

use bus::Bus;
use messages::topics;
use serde::Serialize;
use std::collections::BTreeMap;

#[derive(Debug, Clone, Serialize, PartialEq, Default)]
pub struct Process {
    pub name: String,
    pub pid: Option<i32>,
    pub alive: bool,
    /// New pids seen for this node since the UI started.
    pub restarts: u32,
}

#[derive(Debug, Clone, Serialize, PartialEq, Default)]
pub struct Graph {
    /// One line per topic: "publishers ─topic─▶ subscribers".
    pub flows: Vec<String>,
    pub processes: Vec<Process>,
}

/// What the UI remembers between looks: each node's last pid and restarts.
#[derive(Default)]
pub struct Watch {
    seen: BTreeMap<String, (Option<i32>, u32)>,
}

/// A node's name without the pid suffix a tool appends, and without the UI's own.
fn short(topic: &str) -> &str {
    topic.strip_prefix("stereograsp/").unwrap_or(topic)
}

impl Watch {
    pub fn look(&mut self, bus: &Bus) -> bus::Result<Graph> {
        let mut g = Graph::default();
        for name in bus::service_names(bus.domain())? {
            let Some(t) = topics::find(&name) else {
                continue;
            };
            let ports = bus.topic_ports(t.name, t.kind)?;
            if ports.publishers.is_empty() && ports.subscribers.is_empty() {
                continue;
            }
            g.flows.push(format!(
                "{} ─{}─▶ {}",
                list(&ports.publishers),
                short(t.name),
                list(&ports.subscribers)
            ));
        }
        g.flows.sort();
        for n in bus::list_nodes(bus.domain())? {
            let e = self.seen.entry(n.name.clone()).or_insert((n.pid, 0));
            if n.alive && n.pid.is_some() && e.0.is_some() && e.0 != n.pid {
                e.1 += 1;
            }
            if n.alive {
                e.0 = n.pid;
            }
            g.processes.push(Process {
                name: n.name,
                pid: n.pid,
                alive: n.alive,
                restarts: e.1,
            });
        }
        g.processes.sort_by(|a, b| a.name.cmp(&b.name));
        // A node that came back under a new pid is listed once, alive.
        g.processes.dedup_by(|a, b| {
            let same = a.name == b.name;
            if same && a.alive {
                *b = a.clone();
            }
            same
        });
        Ok(g)
    }
}

fn list(nodes: &[String]) -> String {
    if nodes.is_empty() {
        "(none)".into()
    } else {
        let mut v = nodes.to_vec();
        v.sort();
        v.dedup();
        v.join(", ")
    }
}
