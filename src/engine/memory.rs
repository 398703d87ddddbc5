//! Before anything starts: refuse a stage whose kind estimates more memory
//! than this machine has ("needs about 56 GB, this machine has 24"), so a
//! declaration that cannot fit fails in a second with its location instead
//! of aborting a worker (or swapping the machine) an hour in.

use super::plan::{Freshness, Graph, NodeId, freshness};
use crate::cache::Cache;
use crate::diagnostic::Diagnostic;
use crate::error::{Error, Result};
use std::collections::BTreeSet;

const GB: f64 = 1e9;

/// Physical memory of this machine (`MemTotal`), in bytes.
pub fn machine_memory() -> Option<u64> {
    let info = std::fs::read_to_string("/proc/meminfo").ok()?;
    let kb: u64 = info.lines().find_map(|l| l.strip_prefix("MemTotal:"))?.trim().trim_end_matches("kB").trim().parse().ok()?;
    Some(kb * 1024)
}

/// Every selected stage that will run (stale or forced) must fit in `limit` bytes.
pub fn check(graph: &Graph, cache: &Cache, selected: &[bool], force: &BTreeSet<NodeId>, limit: u64) -> Result<()> {
    let fresh = freshness(graph, cache);
    let mut errors = Vec::new();
    for node in &graph.nodes {
        let runs = selected[node.id] && (force.contains(&node.id) || matches!(fresh[node.id], Freshness::Stale(_)));
        let Some(need) = node.def.memory.as_ref().filter(|_| runs).and_then(|estimate| estimate(&node.params)) else { continue };
        if need.bytes <= limit {
            continue;
        }
        let (p, stage) = &node.uses[0];
        let loc = graph.pipelines[*p].stage(stage).map(|d| d.loc.clone());
        errors.push(Diagnostic::new(
            format!("stage `{stage}` ({}) needs about {:.1} GB of memory ({}), this machine has {:.1} GB", node.def.name, need.bytes as f64 / GB, need.what, limit as f64 / GB),
            loc.as_ref(),
            Some(format!("`{}` drives it: change it (`don stages {}` gives its range), or run on a larger machine", need.param, node.def.name)),
        ));
    }
    if errors.is_empty() { Ok(()) } else { Err(Error::Spec(errors)) }
}
