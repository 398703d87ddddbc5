//! What a stage that may not read ground truth is given instead of its
//! inputs: a tree per input of hard links to the artifact's files, without
//! its `gt/` folders and its `.don/`. The firewall is then structural: no
//! path the stage can form from what it is given (joining, listing,
//! `job.json`, symlinks it makes) reaches ground truth, because none is
//! there. Hard links cost no space and keep the artifact's read-only files
//! read-only. (A stage that goes looking for the cache's own folders on
//! purpose is not stopped; that would take a sandbox.)

use crate::error::{Error, Result};
use std::path::{Path, PathBuf};

/// The folder of ground truth in an artifact (a scene's `gt/`), which views leave out.
pub const GROUND_TRUTH_DIR: &str = "gt";

/// A view of `artifact` at `view` (which must not exist).
pub fn make_view(artifact: &Path, view: &Path) -> Result<()> {
    std::fs::create_dir_all(view)
        .map_err(|e| Error::cache(view, format!("cannot create an input view: {e}")))?;
    mirror(artifact, view, true)
}

fn mirror(from: &Path, to: &Path, top: bool) -> Result<()> {
    let err =
        |p: &Path, e: std::io::Error| Error::cache(p, format!("cannot make the input view: {e}"));
    for e in std::fs::read_dir(from).map_err(|e| err(from, e))? {
        let e = e.map_err(|e| err(from, e))?;
        let name = e.file_name();
        if name == GROUND_TRUTH_DIR || (top && name == super::META_DIR) {
            continue;
        }
        let (src, dst) = (e.path(), to.join(&name));
        if e.file_type().map_err(|e| err(&src, e))?.is_dir() {
            std::fs::create_dir(&dst).map_err(|e| err(&dst, e))?;
            mirror(&src, &dst, false)?;
        } else {
            std::fs::hard_link(&src, &dst).map_err(|e| err(&dst, e))?;
        }
    }
    Ok(())
}

/// Where the views of a build's inputs go: beside the build folder, so they
/// are not part of the artifact and a later holder of the key's lock
/// removes them with the build's other leftovers.
pub fn views_dir(build: &Path) -> PathBuf {
    let mut name = build.file_name().expect("a build folder").to_os_string();
    name.push(".inputs");
    build.with_file_name(name)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_view_has_every_file_but_ground_truth_and_provenance() {
        let d = tempfile::tempdir().unwrap();
        let a = d.path().join("artifact");
        for (rel, text) in [
            ("scenes/000000/images/0_rgb.png", "rgb"),
            ("scenes/000000/gt/meta.json", "truth"),
            ("summary.json", "{}"),
            (".don/job.json", "paths"),
            ("gt/x", "truth"),
        ] {
            std::fs::create_dir_all(a.join(rel).parent().unwrap()).unwrap();
            std::fs::write(a.join(rel), text).unwrap();
        }
        let v = d.path().join("view");
        make_view(&a, &v).unwrap();
        assert_eq!(
            std::fs::read_to_string(v.join("scenes/000000/images/0_rgb.png")).unwrap(),
            "rgb"
        );
        assert_eq!(std::fs::read_to_string(v.join("summary.json")).unwrap(), "{}");
        for hidden in ["scenes/000000/gt", "gt", ".don"] {
            assert!(!v.join(hidden).exists(), "{hidden} is in the view");
        }
        use std::os::unix::fs::MetadataExt;
        assert_eq!(
            std::fs::metadata(v.join("summary.json")).unwrap().ino(),
            std::fs::metadata(a.join("summary.json")).unwrap().ino(),
            "a hard link, not a copy"
        );
        assert_eq!(views_dir(Path::new("/c/tmp/K.12.0")), Path::new("/c/tmp/K.12.0.inputs"));
    }
}
