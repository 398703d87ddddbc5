//! Before anything starts, over the stages that will run:
//! - memory: refuse a stage whose kind estimates more than this machine has
//!   ("needs about 56 GB, this machine has 24"), so a declaration that
//!   cannot fit fails in a second with its location instead of aborting a
//!   worker (or swapping the machine) an hour in;
//! - file params: refuse a param naming a path inside the cache. A stage
//!   reads artifacts only as its declared inputs (through the firewall); a
//!   path such as `pretrained = "cache/artifacts/KEY/scenes/000000/gt/…"`
//!   would reach any artifact, ground truth included;
//! - disk: refuse when the stages that estimate what they write (collect,
//!   fuse: `KindDef::disk`) need more together than the cache's file system
//!   has free.

use super::plan::{Freshness, Graph, NodeId, freshness};
use crate::cache::Cache;
use crate::diagnostic::Diagnostic;
use crate::error::{Error, Result};
use std::collections::BTreeSet;

const GB: f64 = 1e9;

/// Physical memory of this machine (`MemTotal`), in bytes.
pub fn machine_memory() -> Option<u64> {
    let info = std::fs::read_to_string("/proc/meminfo").ok()?;
    let kb: u64 = info
        .lines()
        .find_map(|l| l.strip_prefix("MemTotal:"))?
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()
        .ok()?;
    Some(kb * 1024)
}

/// Every selected stage that will run (stale or forced) must fit in
/// `limit` bytes (none: not checked) and may not name the cache in a param.
pub fn check(
    graph: &Graph,
    cache: &Cache,
    selected: &[bool],
    force: &BTreeSet<NodeId>,
    limit: Option<u64>,
) -> Result<()> {
    let fresh = freshness(graph, cache);
    let root = std::fs::canonicalize(&cache.root).unwrap_or_else(|_| cache.root.clone());
    let mut errors = Vec::new();
    let mut disk: Vec<(String, Option<crate::diagnostic::Loc>, crate::kind::MemoryNeed)> =
        Vec::new();
    let mut firewalled = false;
    for node in &graph.nodes {
        if !(selected[node.id]
            && (force.contains(&node.id) || matches!(fresh[node.id], Freshness::Stale(_))))
        {
            continue;
        }
        firewalled |= !node.def.reads_ground_truth;
        let (p, stage) = &node.uses[0];
        let loc = graph.pipelines[*p].stage(stage).map(|d| d.loc.clone());
        for (param, path) in paths_into(&node.params, &root) {
            errors.push(Diagnostic::new(
                format!("param `{param}` of stage `{stage}` ({}) names {}, inside the cache", node.def.name, path.display()),
                loc.as_ref(),
                Some("a stage reads other artifacts only as declared `inputs`; copy the file out of the cache if it is yours".into()),
            ));
        }
        let inputs: Vec<(&str, &serde_json::Value)> = node
            .inputs
            .iter()
            .map(|i| (graph.nodes[*i].def.name, &graph.nodes[*i].params))
            .collect();
        if let Some(need) =
            node.def.disk.as_ref().and_then(|estimate| estimate(&node.params, &inputs))
        {
            disk.push((format!("stage `{stage}` ({})", node.def.name), loc.clone(), need));
        }
        let Some(need) = node.def.memory.as_ref().and_then(|estimate| estimate(&node.params))
        else {
            continue;
        };
        let Some(limit) = limit.filter(|l| need.bytes > *l) else { continue };
        errors.push(Diagnostic::new(
            format!("stage `{stage}` ({}) needs about {:.1} GB of memory ({}), this machine has {:.1} GB", node.def.name, need.bytes as f64 / GB, need.what, limit as f64 / GB),
            loc.as_ref(),
            Some(format!("`{}` drives it: change it (`don stages {}` gives its range), or run on a larger machine", need.param, node.def.name)),
        ));
    }
    if firewalled && crate::firewall::kernel_abi().is_none() {
        eprintln!(
            "note: this kernel offers no Landlock: workers are kept from ground truth by their input views and the checks of named paths only, not by the kernel"
        );
    }
    let total: u64 = disk.iter().map(|(_, _, n)| n.bytes).sum();
    if let Some(free) =
        crate::cache::space::free_bytes(&cache.root.join("tmp")).filter(|free| total > *free)
    {
        for (what, loc, need) in &disk {
            errors.push(Diagnostic::new(
                format!("{what} writes about {:.1} GB ({}); the stages to run write about {:.1} GB together, and the cache's file system ({}) has {:.1} GB free", need.bytes as f64 / GB, need.what, total as f64 / GB, cache.root.display(), free as f64 / GB),
                loc.as_ref(),
                Some(format!("`{}` drives it: write less, free space, or point DON_CACHE (--cache) at a larger disk", need.param)),
            ));
        }
    }
    if errors.is_empty() { Ok(()) } else { Err(Error::Spec(errors)) }
}

/// (param, resolved path) of every string in `params` naming an existing
/// path inside `root` (symlinks resolved).
fn paths_into(
    params: &serde_json::Value,
    root: &std::path::Path,
) -> Vec<(String, std::path::PathBuf)> {
    fn walk(
        name: &str,
        v: &serde_json::Value,
        root: &std::path::Path,
        out: &mut Vec<(String, std::path::PathBuf)>,
    ) {
        match v {
            serde_json::Value::String(s) if !s.is_empty() => {
                if let Ok(p) = std::fs::canonicalize(s)
                    && p.starts_with(root)
                {
                    out.push((name.to_string(), p));
                }
            }
            serde_json::Value::Array(items) => items.iter().for_each(|x| walk(name, x, root, out)),
            serde_json::Value::Object(map) => map
                .iter()
                .for_each(|(k, x)| walk(if name.is_empty() { k } else { name }, x, root, out)),
            _ => {}
        }
    }
    let mut out = Vec::new();
    walk("", params, root, &mut out);
    out
}
