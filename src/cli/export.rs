//! `don export authors FILE STAGE DIR`: a stage's scenes in the authors'
//! layout (pytorch-dense-correspondence's `processed/`), one log folder per
//! scene, so their code can train on data made here. The scenes come from
//! the stage's `collect` (or `import`) ancestor, rendered depth and masks
//! from its `fuse` and `mask` ancestors when it has them; never gt/.
//! `import` with `layout = "authors"` reads the result back.

use super::App;
use crate::cache::Index;
use crate::engine::{Freshness, Graph, NodeId, explain, freshness};
use crate::error::{Error, Result};
use crate::kind::Output;
use std::path::Path;

pub fn authors(app: &App, file: &Path, stage: &str, dir: &Path) -> Result<()> {
    let pipelines = app.load(file)?;
    if pipelines.len() != 1 {
        return Err(Error::usage_with_help(
            format!("{} is a suite", file.display()),
            "export from one pipeline (a suite's base, or a variant written out)",
        ));
    }
    let graph = Graph::build(pipelines, &app.registry);
    graph.pipelines[0].require_stage(stage)?;
    let cache = app.cache()?;
    let fresh = freshness(&graph, &cache);
    let id = graph.by_stage[&(0, stage.to_string())];
    // The stage and its ancestors, nearest first, by the slot kind each fills.
    let (mut order, mut stack) = (Vec::<NodeId>::new(), vec![id]);
    while let Some(n) = stack.pop() {
        if !order.contains(&n) {
            order.push(n);
            stack.extend(graph.nodes[n].inputs.iter().rev());
        }
    }
    // The nearest ancestor whose kind writes it.
    let find = |output: Output| order.iter().copied().find(|n| graph.nodes[*n].def.writes(output));
    let Some(scenes) = find(Output::Scenes) else {
        return Err(Error::usage_with_help(
            format!(
                "stage `{stage}` has no scenes above it (no collect or import stage among its inputs)"
            ),
            "name a collect, import, fuse or mask stage",
        ));
    };
    let mut paths = Vec::new();
    for n in [Some(scenes), find(Output::RenderedDepth), find(Output::Masks)] {
        let Some(n) = n else {
            paths.push(None);
            continue;
        };
        let name = &graph.nodes[n].uses[0].1;
        match &fresh[n] {
            Freshness::Fresh(p) => paths.push(Some(cache.artifact_path(&p.key))),
            Freshness::Stale(_) => {
                let why = explain(
                    &graph,
                    &fresh,
                    &graph.nodes[n],
                    0,
                    name,
                    Index::open(&cache).ok().as_ref(),
                );
                return Err(Error::usage_with_help(
                    format!("stage `{name}` is stale ({why}): nothing to export yet"),
                    format!("run `don run {} --until {stage}` first", file.display()),
                ));
            }
        }
    }
    if dir.exists() && std::fs::read_dir(dir)?.next().is_some() {
        return Err(Error::usage_with_help(
            format!("{} exists and is not empty", dir.display()),
            "export into a new or empty folder",
        ));
    }
    let root = paths[0].clone().expect("the scenes' stage is found above");
    let scenes_dir = Output::Scenes.path();
    let mut names: Vec<String> = std::fs::read_dir(root.join(scenes_dir))?
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    for name in &names {
        let per = |i: usize| paths[i].as_ref().map(|p| p.join(scenes_dir).join(name));
        let done = don_import::export::export_scene(
            &root.join(scenes_dir).join(name),
            per(1).as_deref(),
            per(2).as_deref(),
            &dir.join(name),
        )?;
        if !app.quiet {
            let extra = [(done.rendered, "rendered depth"), (done.masks, "masks")]
                .iter()
                .filter(|x| x.0)
                .map(|x| x.1)
                .collect::<Vec<_>>();
            let extra = if extra.is_empty() {
                String::new()
            } else {
                format!(", with {}", extra.join(" and "))
            };
            println!("{}: {} frames{extra}", dir.join(name).display(), done.frames);
        }
    }
    Ok(())
}
