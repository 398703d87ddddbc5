//! `don gc`: remove artifacts that no declaration in pipelines/ or
//! experiments/ references (a referenced artifact is one a declaration's
//! stage would be fresh with), plus build folders of dead processes.

use super::App;
use crate::cache::{Index, remove_tree};
use crate::engine::{Freshness, Graph, freshness};
use crate::error::short;
use crate::error::{Error, Result};
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

pub fn gc(app: &App, dirs: &[PathBuf], dry_run: bool) -> Result<()> {
    let cache = app.cache()?;
    let mut files = Vec::new();
    for d in dirs {
        if !d.is_dir() {
            continue;
        }
        for e in std::fs::read_dir(d)? {
            let p = e?.path();
            if p.extension().is_some_and(|x| x == "toml") {
                files.push(p);
            }
        }
    }
    files.sort();
    if files.is_empty() {
        return Err(Error::usage_with_help(
            format!(
                "no declarations found in {}; gc would remove everything",
                dirs.iter().map(|d| d.display().to_string()).collect::<Vec<_>>().join(", ")
            ),
            "run gc from the project folder, or name the folders holding your pipelines",
        ));
    }
    let mut keep: BTreeSet<String> = BTreeSet::new();
    let mut live: BTreeSet<String> = BTreeSet::new();
    for f in &files {
        // A declaration that does not load could reference anything: refuse.
        let pipelines = app.load(f).map_err(|e| {
            Error::usage_with_help(
                format!(
                    "{} does not load, so gc cannot tell what it references:\n{e}",
                    f.display()
                ),
                "fix or move the file, then run gc again",
            )
        })?;
        let graph = Graph::build(pipelines, &app.registry);
        for fr in freshness(&graph, &cache) {
            match fr {
                Freshness::Fresh(p) => {
                    keep.insert(p.key);
                }
                // A stale stage whose key is known may have checkpoints to resume from.
                Freshness::Stale(key) if !key.is_empty() => {
                    live.insert(key);
                }
                Freshness::Stale(_) => {}
            }
        }
    }
    let index = Index::open(&cache)?;
    let mut removed = 0usize;
    for key in cache.artifact_keys()? {
        if keep.contains(&key) {
            continue;
        }
        // What has no provenance naming its key may not be ours: leave it.
        let what = match cache.read_provenance(&key) {
            Ok(p) if p.key == key => format!("{} of {}", p.stage, p.pipeline),
            _ => {
                println!(
                    "leaving {} alone: it has no provenance of its own (`don cache verify` lists it)",
                    cache.artifact_path(&key).display()
                );
                continue;
            }
        };
        println!("{} {} ({what})", if dry_run { "would remove" } else { "removing" }, short(&key));
        if !dry_run {
            cache.remove_artifact(&key)?;
            index.remove_record(&key)?;
            let _ = std::fs::remove_file(cache.root.join("failed").join(format!("{key}.log")));
            remove_tree(&cache.root.join("failed").join(format!("{key}.rerun")))?;
            let _ = std::fs::remove_file(cache.root.join("locks").join(format!("{key}.lock")));
        }
        removed += 1;
    }
    // Checkpoints of keys no declaration references any more.
    if let Ok(entries) = std::fs::read_dir(cache.root.join("scratch")) {
        for e in entries.flatten() {
            let key = e.file_name().to_string_lossy().into_owned();
            if !keep.contains(&key) && !live.contains(&key) {
                println!(
                    "{} checkpoints of {}",
                    if dry_run { "would remove" } else { "removing" },
                    short(&key)
                );
                if !dry_run {
                    remove_tree(&e.path())?;
                }
            }
        }
    }
    for tmp in cache.stale_builds()? {
        println!(
            "{} unfinished build {}",
            if dry_run { "would remove" } else { "removing" },
            file_name(&tmp)
        );
        if !dry_run {
            remove_tree(&tmp)?;
        }
    }
    index.flush()?;
    println!(
        "{} {removed} artifact(s), kept {} referenced by {} file(s)",
        if dry_run { "would remove" } else { "removed" },
        keep.len(),
        files.len()
    );
    Ok(())
}

fn file_name(p: &Path) -> String {
    p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()
}
