//! `don suite FILE`: run every variant (shared stages once) and write the
//! suite's output folder: which artifact stands behind each variant's
//! stages (provenance.json) and a summary table (summary.md).

use super::{App, ScheduleArgs};
use crate::cache::short;
use crate::error::Result;
use crate::spec::load_suite;
use std::fmt::Write as _;
use std::path::Path;

pub fn suite(app: &App, file: &Path, schedule: &ScheduleArgs) -> Result<()> {
    let suite = load_suite(file, &app.registry)?;
    let (graph, summary) = super::run::run(app, file, schedule)?;
    let out = Path::new("results").join(&suite.name);
    std::fs::create_dir_all(&out)?;
    let cache = app.cache()?;
    let mut variants = serde_json::Map::new();
    let mut md = format!("# {}\n\n| variant | stage | key | digest | shared by |\n|---|---|---|---|---|\n", suite.name);
    for (pi, v) in suite.variants.iter().enumerate() {
        let mut stages = serde_json::Map::new();
        for s in &v.pipeline.stages {
            let id = graph.by_stage[&(pi, s.name.clone())];
            if let Some(p) = summary.provenance.get(&id) {
                stages.insert(s.name.clone(), serde_json::json!({ "kind": s.kind, "key": p.key, "digest": p.digest, "artifact": cache.artifact_path(&p.key) }));
                if suite.compare.as_deref().is_none_or(|c| c == s.name) {
                    let _ = writeln!(md, "| {} | {} | {} | {} | {} |", v.name, s.name, short(&p.key), short(&p.digest), graph.nodes[id].uses.len());
                }
            }
        }
        variants.insert(v.name.clone(), serde_json::Value::Object(stages));
    }
    // The compared stage's evaluations, side by side (figures and a table).
    if let Some(compare) = &suite.compare {
        // grasp artifacts are compared as grasps, evaluate's (and any other kind's) as matches
        let is_grasp = suite.variants.iter().flat_map(|v| &v.pipeline.stages).any(|s| &s.name == compare && s.kind == "grasp");
        let output = if is_grasp { "summary.json" } else { "cdf.json" };
        let results: Vec<don_eval::suite::VariantResult> = suite
            .variants
            .iter()
            .enumerate()
            .filter_map(|(pi, v)| summary.provenance.get(&graph.by_stage[&(pi, compare.clone())]).map(|p| (v, p)))
            .filter(|(_, p)| cache.artifact_path(&p.key).join(output).exists())
            .map(|(v, p)| don_eval::suite::VariantResult { name: v.name.clone(), dir: cache.artifact_path(&p.key), digest: p.digest.clone() })
            .collect();
        if !results.is_empty() {
            let table = if is_grasp { don_eval::grasp::compare(&results, &suite.name, &out)? } else { don_eval::suite::compare(&results, &suite.name, &out)? };
            let _ = writeln!(md, "\n## {compare}\n\n{table}");
        }
    }
    let unique = graph.nodes.len();
    let declared: usize = suite.variants.iter().map(|v| v.pipeline.stages.len()).sum();
    let _ = writeln!(md, "\n{declared} declared stages over {} variants ran as {unique} distinct computations.", suite.variants.len());
    std::fs::write(out.join("provenance.json"), serde_json::to_vec_pretty(&serde_json::json!({ "suite": suite.name, "file": file, "variants": variants })).expect("json"))?;
    std::fs::write(out.join("summary.md"), &md)?;
    if !app.quiet {
        print!("{md}");
        eprintln!("{:>12} {}", "wrote", out.display());
    }
    Ok(())
}
