//! `don suite FILE`: run every variant (shared stages once) and write the
//! suite's output folder: which artifact stands behind each variant's
//! stages (provenance.json) and a summary table (summary.md).

use super::{App, ScheduleArgs};
use crate::comparison::comparison;
use crate::error::Result;
use crate::error::short;
use crate::spec::load_suite;
use std::fmt::Write as _;
use std::path::Path;

pub fn suite(app: &App, file: &Path, schedule: &ScheduleArgs) -> Result<()> {
    let suite = load_suite(file, &app.registry)?;
    let out = Path::new("results").join(&suite.name);
    // Before the run: a link found only after hours of work helps no one.
    refuse_links(&out)?;
    let (graph, summary) = super::run::run(app, file, schedule)?;
    refuse_links(&out)?;
    std::fs::create_dir_all(&out)?;
    let cache = app.cache()?;
    let mut variants = serde_json::Map::new();
    let mut md = format!(
        "# {}\n\n| variant | stage | key | digest | shared by |\n|---|---|---|---|---|\n",
        suite.name
    );
    for (pi, v) in suite.variants.iter().enumerate() {
        let mut stages = serde_json::Map::new();
        for s in &v.pipeline.stages {
            let id = graph.by_stage[&(pi, s.name.clone())];
            if let Some(p) = summary.provenance.get(&id) {
                stages.insert(s.name.clone(), serde_json::json!({ "kind": s.kind, "key": p.key, "digest": p.digest, "artifact": cache.artifact_path(&p.key) }));
                if suite.compare.as_deref().is_none_or(|c| c == s.name) {
                    let _ = writeln!(
                        md,
                        "| {} | {} | {} | {} | {} |",
                        v.name,
                        s.name,
                        short(&p.key),
                        short(&p.digest),
                        graph.nodes[id].uses.len()
                    );
                }
            }
        }
        variants.insert(v.name.clone(), serde_json::Value::Object(stages));
    }
    // The compared stage's evaluations, side by side (figures and a table).
    if let Some(c) = comparison(&suite, &app.registry, &cache, |pi, stage| {
        summary.provenance.get(&graph.by_stage[&(pi, stage.to_string())]).cloned()
    }) {
        let table = c.write(&suite.name, &out)?;
        let _ = writeln!(md, "\n## {}\n\n{table}", c.stage);
    }
    let unique = graph.nodes.len();
    let declared: usize = suite.variants.iter().map(|v| v.pipeline.stages.len()).sum();
    let _ = writeln!(
        md,
        "\n{declared} declared stages over {} variants ran as {unique} distinct computations.",
        suite.variants.len()
    );
    std::fs::write(
        out.join("provenance.json"),
        serde_json::to_vec_pretty(
            &serde_json::json!({ "suite": suite.name, "file": file, "variants": variants }),
        )
        .expect("json"),
    )?;
    std::fs::write(out.join("summary.md"), &md)?;
    if !app.quiet {
        print!("{md}");
        eprintln!("{:>12} {}", "wrote", out.display());
    }
    Ok(())
}

/// `results/`, `results/SUITE` and what is in it are written through, never
/// followed: a symlink among them would put the suite's files elsewhere.
fn refuse_links(out: &Path) -> Result<()> {
    let inside = std::fs::read_dir(out).into_iter().flatten().flatten().map(|e| e.path());
    for p in
        [out.parent().unwrap_or(out).to_path_buf(), out.to_path_buf()].into_iter().chain(inside)
    {
        if std::fs::symlink_metadata(&p).is_ok_and(|m| m.file_type().is_symlink()) {
            let to =
                std::fs::read_link(&p).map_or_else(|_| "?".into(), |t| t.display().to_string());
            return Err(crate::error::Error::usage_with_help(
                format!(
                    "{} is a symlink (to {to}); a suite writes its results only into folders of its own",
                    p.display()
                ),
                format!("remove the link {}, or move what it points at there", p.display()),
            ));
        }
    }
    Ok(())
}
