//! `don cache verify` and `don cache rebuild-index`.

use super::App;
use crate::cache::{Index, verify as verify_store};
use crate::error::{Error, Result};

pub fn verify(app: &App, remove_damaged: bool) -> Result<()> {
    let cache = app.cache()?;
    // The store is checked even when the index cannot be opened (a full
    // disk, a damaged index): that is when verify is needed most.
    let index = match Index::open(&cache) {
        Ok(i) => Some(i),
        Err(e) if !remove_damaged => {
            eprintln!(
                "warning: the index is not checked: {e}\n  (`don cache rebuild-index` makes a new one from the store)"
            );
            None
        }
        Err(e) => return Err(e),
    };
    let verdict = verify_store(&cache, index.as_ref())?;
    let problems = &verdict.problems;
    let n = cache.artifact_keys()?.len();
    if problems.is_empty() {
        println!("{n} artifacts, all intact");
        return Ok(());
    }
    for p in problems {
        println!("{p}");
    }
    if let Some(index) = index.as_ref().filter(|_| remove_damaged) {
        // The damaged, those built from other content than their inputs', and their descendants.
        for key in &verdict.remove {
            cache.remove_artifact(key)?;
            index.remove_record(key)?;
            println!("removed {}", crate::error::short(key));
        }
        for key in index.record_keys()? {
            if !cache.artifact_path(&key).exists() {
                index.remove_record(&key)?;
            }
        }
        index.flush()?;
        println!("removed the damaged artifacts; they are recomputed when next needed");
        return Ok(());
    }
    Err(Error::cache(
        &cache.root,
        format!(
            "{} problem(s) in {n} artifacts; `don cache verify --remove-damaged` removes them",
            problems.len()
        ),
    ))
}

pub fn rebuild(app: &App) -> Result<()> {
    let cache = app.cache()?;
    let (index, broken) = Index::open_or_replace(&cache)?;
    if let Some(b) = broken {
        println!(
            "the index could not be opened; moved it to {} (delete it when you like)",
            b.display()
        );
    }
    let n = index.rebuild(&cache)?;
    println!("index rebuilt from {n} artifacts");
    Ok(())
}
