//! `don show FILE STAGE`: the artifact's path and provenance.

use super::App;
use crate::cache::Index;
use crate::engine::{Freshness, Graph, explain, freshness};
use crate::error::{Error, Result};
use std::path::Path;

pub fn show(app: &App, file: &Path, stage: &str) -> Result<()> {
    let graph = Graph::build(app.load(file)?, &app.registry);
    let cache = app.cache()?;
    let fresh = freshness(&graph, &cache);
    for (pi, p) in graph.pipelines.iter().enumerate() {
        p.require_stage(stage)?;
        let id = graph.by_stage[&(pi, stage.to_string())];
        if graph.pipelines.len() > 1 {
            println!("# {}", p.name);
        }
        match &fresh[id] {
            Freshness::Fresh(prov) => {
                println!("{}", cache.artifact_path(&prov.key).display());
                println!("{}", serde_json::to_string_pretty(prov).expect("json"));
            }
            Freshness::Stale(_) => {
                let index = Index::open(&cache).ok();
                let why = explain(&graph, &fresh, &graph.nodes[id], pi, stage, index.as_ref());
                if graph.pipelines.len() == 1 {
                    return Err(Error::usage_with_help(
                        format!("stage `{stage}` is stale ({why}): it has no artifact yet"),
                        format!("run it with `don run {} --until {stage}`", file.display()),
                    ));
                }
                println!("stale: {why}");
            }
        }
    }
    Ok(())
}
