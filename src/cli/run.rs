//! `don run FILE`: plan, then run what is stale.

use super::{App, ScheduleArgs};
use crate::engine::{Graph, NodeId, Reporter, RunOptions, RunSummary};
use crate::error::Result;
use std::collections::BTreeSet;
use std::path::Path;

pub fn run(app: &App, file: &Path, schedule: &ScheduleArgs) -> Result<(Graph, RunSummary)> {
    let pipelines = app.load(file)?;
    let graph = Graph::build(pipelines, &app.registry);
    let (exec, default_jobs) = app.executor(schedule.executor)?;
    let opts = options(&graph, schedule, default_jobs)?;
    let cache = app.cache()?;
    let reporter = Reporter::new(app.quiet);
    let summary =
        crate::engine::run(&graph, &cache, exec.as_ref(), &opts, &reporter, super::cancel_flag())?;
    if !app.quiet {
        eprintln!(
            "{:>12} {} computed, {} fresh",
            "finished",
            summary.computed.len(),
            summary.cached.len()
        );
        // A stage may leave a few lines for people in `headline.txt` (evaluate does).
        for (pi, p) in graph.pipelines.iter().enumerate() {
            for s in &p.stages {
                let Some(prov) = summary.provenance.get(&graph.by_stage[&(pi, s.name.clone())])
                else {
                    continue;
                };
                if let Ok(text) = std::fs::read_to_string(
                    cache.artifact_path(&prov.key).join(crate::kind::HEADLINE),
                ) {
                    let name = if graph.pipelines.len() > 1 {
                        format!("{}:{}", p.name, s.name)
                    } else {
                        s.name.clone()
                    };
                    for line in text.lines() {
                        println!("{name}: {line}");
                    }
                }
            }
        }
    }
    Ok((graph, summary))
}

/// Resolve stage names in --force/--until against every pipeline loaded.
pub fn options(graph: &Graph, s: &ScheduleArgs, default_jobs: usize) -> Result<RunOptions> {
    let nodes_named = |name: &str| -> Result<Vec<NodeId>> {
        let mut ids = Vec::new();
        for (pi, p) in graph.pipelines.iter().enumerate() {
            p.require_stage(name)?;
            ids.push(graph.by_stage[&(pi, name.to_string())]);
        }
        Ok(ids)
    };
    let mut force = BTreeSet::new();
    for f in &s.force {
        force.extend(nodes_named(f)?);
    }
    let mut until = Vec::new();
    for u in &s.until {
        until.extend(nodes_named(u)?);
    }
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let jobs = s.jobs.unwrap_or(default_jobs).max(1);
    Ok(RunOptions {
        jobs,
        threads: s.threads.unwrap_or((cores / jobs).max(1)),
        threads_from_executor: s.threads.is_none(),
        force,
        until,
        memory_limit: None,
    })
}
