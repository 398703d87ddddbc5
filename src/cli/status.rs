//! `don status FILE`: fresh or stale per stage, and why in words.

use super::App;
use crate::cache::Index;
use crate::engine::{Freshness, Graph, explain, freshness};
use crate::error::Result;
use crate::error::short;
use std::path::Path;

pub fn status(app: &App, file: &Path) -> Result<()> {
    let graph = Graph::build(app.load(file)?, &app.registry);
    let cache = app.cache()?;
    let fresh = freshness(&graph, &cache);
    let index = Index::open(&cache).ok();
    let width = graph
        .pipelines
        .iter()
        .flat_map(|p| p.stages.iter().map(|s| s.name.len()))
        .max()
        .unwrap_or(4);
    for (pi, p) in graph.pipelines.iter().enumerate() {
        if graph.pipelines.len() > 1 {
            println!("{}:", p.name);
        }
        for s in &p.stages {
            let id = graph.by_stage[&(pi, s.name.clone())];
            let node = &graph.nodes[id];
            let shared = if node.uses.len() > 1 {
                format!(" (shared by {} variants)", node.uses.len())
            } else {
                String::new()
            };
            match &fresh[id] {
                Freshness::Fresh(prov) => {
                    println!("{:width$}  fresh  [{}] {}{shared}", s.name, short(&prov.key), s.kind)
                }
                Freshness::Stale(_) => println!(
                    "{:width$}  stale  {}{shared}",
                    s.name,
                    explain(&graph, &fresh, node, pi, &s.name, index.as_ref())
                ),
            }
        }
    }
    Ok(())
}
