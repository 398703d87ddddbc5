//! Planning: pipelines → a graph of unique stage nodes, and each node's
//! freshness against the cache, explained in words.
//!
//! A node's *identity* is the hash of (kind, version, params, seed, input
//! identities): two pipelines (e.g. suite variants) whose stage and all its
//! ancestors are declared alike share one node, so it runs once. The cache
//! *key* (see `cache::key`) needs the input artifacts' digests, so it is
//! known only once the inputs are fresh.

use crate::cache::{Cache, Head, Index, KeyInput, Provenance, canonical_json, stage_key};
use crate::error::short;
use crate::kind::{KindDef, Registry};
use crate::spec::Pipeline;
use std::collections::BTreeMap;

pub type NodeId = usize;

#[derive(Clone)]
pub struct Node {
    pub id: NodeId,
    pub def: KindDef,
    pub params: serde_json::Value,
    pub seed: u64,
    pub pipeline_seed: u64,
    /// Input nodes, in declared order, with the input stage names of the first user.
    pub inputs: Vec<NodeId>,
    /// (pipeline index, stage name) of every declaration this node stands for.
    pub uses: Vec<(usize, String)>,
    /// Digest of the files outside the cache the kind reads (`KindDef::sources`), taken when the graph is built.
    pub sources: Option<String>,
    identity: String,
}

impl Node {
    /// A name for people: the stage name, with the pipelines when shared.
    pub fn label(&self, graph: &Graph) -> String {
        let (p, s) = &self.uses[0];
        if graph.pipelines.len() == 1 {
            s.clone()
        } else if self.uses.len() == 1 {
            format!("{}:{s}", graph.pipelines[*p].name.rsplit('/').next().unwrap_or(""))
        } else {
            format!("{s} (shared by {})", self.uses.len())
        }
    }
}

pub struct Graph {
    pub pipelines: Vec<Pipeline>,
    /// In dependency order.
    pub nodes: Vec<Node>,
    /// (pipeline index, stage name) → node
    pub by_stage: BTreeMap<(usize, String), NodeId>,
}

impl Graph {
    pub fn build(pipelines: Vec<Pipeline>, registry: &Registry) -> Graph {
        let mut nodes: Vec<Node> = Vec::new();
        let mut by_identity: BTreeMap<String, NodeId> = BTreeMap::new();
        let mut by_stage = BTreeMap::new();
        for (pi, p) in pipelines.iter().enumerate() {
            for s in &p.stages {
                let def = registry.get(s.kind).expect("validated kind").clone();
                let inputs: Vec<NodeId> =
                    s.inputs.iter().map(|i| by_stage[&(pi, i.clone())]).collect();
                let sources = def.sources.map(|f| sources_digest(&f(&s.params)));
                let ident_doc = serde_json::json!({
                    "kind": def.name, "version": def.version, "params": s.params, "seed": s.seed, "pipeline_seed": p.seed,
                    "inputs": inputs.iter().map(|i| nodes[*i].identity.clone()).collect::<Vec<_>>(), "sources": sources,
                });
                let identity =
                    blake3::hash(canonical_json(&ident_doc).as_bytes()).to_hex().to_string();
                let id = *by_identity.entry(identity.clone()).or_insert_with(|| {
                    nodes.push(Node {
                        id: nodes.len(),
                        def,
                        params: s.params.clone(),
                        seed: s.seed,
                        pipeline_seed: p.seed,
                        inputs,
                        uses: Vec::new(),
                        sources,
                        identity,
                    });
                    nodes.len() - 1
                });
                nodes[id].uses.push((pi, s.name.clone()));
                by_stage.insert((pi, s.name.clone()), id);
            }
        }
        Graph { pipelines, nodes, by_stage }
    }

    /// The input stage names of a node as its first user declared them.
    pub fn input_names(&self, node: &Node) -> Vec<String> {
        let (p, s) = &node.uses[0];
        self.pipelines[*p].stage(s).expect("stage").inputs.clone()
    }

    /// The key of a node given its inputs' provenance (None if any is unknown).
    pub fn key_of(&self, node: &Node, done: &BTreeMap<NodeId, Provenance>) -> Option<String> {
        let mut inputs = Vec::new();
        for i in &node.inputs {
            let p = done.get(i)?;
            inputs.push((self.nodes[*i].def.name, p.digest.as_str()));
        }
        Some(stage_key(&KeyInput {
            kind: node.def.name,
            version: node.def.version,
            params: &node.params,
            seed: node.seed,
            pipeline_seed: node.pipeline_seed,
            inputs,
            sources: node.sources.as_deref(),
        }))
    }

    /// Only `targets` and their ancestors.
    pub fn ancestors_of(&self, targets: &[NodeId]) -> Vec<bool> {
        let mut keep = vec![false; self.nodes.len()];
        let mut stack: Vec<NodeId> = targets.to_vec();
        while let Some(n) = stack.pop() {
            if !keep[n] {
                keep[n] = true;
                stack.extend(&self.nodes[n].inputs);
            }
        }
        keep
    }

    pub fn head_for(
        &self,
        node: &Node,
        key: &str,
        prov_of_inputs: &BTreeMap<NodeId, Provenance>,
    ) -> Head {
        Head {
            key: key.to_string(),
            kind: node.def.name.to_string(),
            version: node.def.version,
            params: node.params.clone(),
            seed: node.seed,
            inputs: self
                .input_names(node)
                .into_iter()
                .zip(&node.inputs)
                .map(|(n, i)| {
                    (n, prov_of_inputs.get(i).map(|p| p.digest.clone()).unwrap_or_default())
                })
                .collect(),
        }
    }
}

/// A digest of files and folders outside the cache (Merkle, as artifacts'); a
/// path that cannot be read enters as such, and its stage fails saying why.
fn sources_digest(paths: &[std::path::PathBuf]) -> String {
    let mut h = blake3::Hasher::new();
    for p in paths {
        let d = if p.is_dir() {
            crate::cache::digest_dir(p).ok()
        } else {
            std::fs::read(p).ok().map(|b| blake3::hash(&b).to_hex().to_string())
        };
        h.update(p.to_string_lossy().as_bytes());
        h.update(d.as_deref().unwrap_or("unreadable").as_bytes());
    }
    h.finalize().to_hex().to_string()
}

/// Fresh or stale, and why.
#[derive(Debug, Clone)]
pub enum Freshness {
    Fresh(Provenance),
    Stale(String),
}

/// Freshness of every node, in dependency order, without running anything.
pub fn freshness(graph: &Graph, cache: &Cache) -> Vec<Freshness> {
    let mut done: BTreeMap<NodeId, Provenance> = BTreeMap::new();
    let mut out = Vec::with_capacity(graph.nodes.len());
    for node in &graph.nodes {
        let f = match graph.key_of(node, &done) {
            Some(key) => match cache.lookup(&key) {
                Some(p) => {
                    done.insert(node.id, p.clone());
                    Freshness::Fresh(p)
                }
                None => Freshness::Stale(key),
            },
            None => Freshness::Stale(String::new()),
        };
        out.push(f);
    }
    out
}

/// Why a stale stage is stale, relative to what was last run for it.
pub fn explain(
    graph: &Graph,
    fresh: &[Freshness],
    node: &Node,
    pipeline: usize,
    stage: &str,
    index: Option<&Index>,
) -> String {
    let input_names =
        graph.pipelines[pipeline].stage(stage).map(|s| s.inputs.clone()).unwrap_or_default();
    let stale_inputs: Vec<&String> = input_names
        .iter()
        .zip(&node.inputs)
        .filter(|(_, i)| matches!(fresh[**i], Freshness::Stale(_)))
        .map(|(n, _)| n)
        .collect();
    let head = index.and_then(|ix| ix.head(&graph.pipelines[pipeline].name, stage).ok().flatten());
    let mut reasons = Vec::new();
    if let Some(h) = &head {
        if h.kind != node.def.name {
            reasons.push(format!("kind {} -> {}", h.kind, node.def.name));
        } else if h.version != node.def.version {
            reasons.push(format!(
                "kind {} version {} -> {}",
                node.def.name, h.version, node.def.version
            ));
        }
        reasons.extend(param_changes(&h.params, &node.params));
        if h.seed != node.seed {
            reasons.push("seed changed".to_string());
        }
    }
    for n in &stale_inputs {
        reasons.push(format!("input {n} is stale"));
    }
    if stale_inputs.is_empty()
        && let Some(h) = &head
    {
        let mut done = BTreeMap::new();
        for (i, f) in fresh.iter().enumerate() {
            if let Freshness::Fresh(p) = f {
                done.insert(i, p.clone());
            }
        }
        let now = graph.head_for(node, "", &done);
        for (name, digest) in &now.inputs {
            let before = h.inputs.iter().find(|(n, _)| n == name).map(|(_, d)| d);
            if before != Some(digest) {
                reasons.push(format!("input {name} changed"));
            }
        }
        if reasons.is_empty() {
            let key = graph.key_of(node, &done).unwrap_or_default();
            reasons.push(if h.key == key {
                "artifact missing from the cache".to_string()
            } else if let Some(sources) = node.def.sources {
                // A relative log path read from another folder is not there at all: say so, and from where.
                let missing: Vec<String> = sources(&node.params).iter().filter(|p| !p.exists()).map(|p| p.display().to_string()).collect();
                match missing.as_slice() {
                    [] => "its recorded files changed".to_string(),
                    m => format!("its recorded files are not at {} (relative paths resolve from where `don` runs, here {})", m.join(", "), std::env::current_dir().map_or_else(|_| "?".into(), |d| d.display().to_string())),
                }
            } else {
                format!("not in the cache (key {})", short(&key))
            });
        }
    }
    if reasons.is_empty() {
        reasons.push(if head.is_none() {
            "never run".to_string()
        } else {
            "not in the cache".to_string()
        });
    }
    reasons.join(", ")
}

/// `param lr 1e-4 -> 2e-4` for every top-level param that differs.
pub fn param_changes(before: &serde_json::Value, now: &serde_json::Value) -> Vec<String> {
    let empty = serde_json::Map::new();
    let b = before.as_object().unwrap_or(&empty);
    let n = now.as_object().unwrap_or(&empty);
    let mut keys: Vec<&String> = b.keys().chain(n.keys()).collect();
    keys.sort();
    keys.dedup();
    keys.into_iter()
        .filter_map(|k| match (b.get(k), n.get(k)) {
            (Some(x), Some(y)) if x == y => None,
            (Some(x), Some(y)) => Some(format!("param {k} {} -> {}", show(x), show(y))),
            (None, Some(y)) => Some(format!("param {k} new ({})", show(y))),
            (Some(_), None) => Some(format!("param {k} removed")),
            (None, None) => None,
        })
        .collect()
}

fn show(v: &serde_json::Value) -> String {
    match v {
        serde_json::Value::Number(n) if n.is_f64() => {
            let x = n.as_f64().unwrap_or(0.0);
            if x != 0.0 && (x.abs() < 1e-3 || x.abs() >= 1e6) {
                format!("{x:e}")
            } else {
                format!("{x}")
            }
        }
        other => other.to_string(),
    }
}
