//! The ground-truth firewall as the kernel enforces it (Landlock).
//!
//! Views (`cache::view`) keep ground truth out of what a stage is given;
//! this keeps it out of what a stage can open. A worker of a kind that does
//! not read ground truth runs its stage on a thread restricted (with every
//! thread it starts) to:
//! - reading: its input views, the paths its params name (resolved when
//!   the worker starts, and refused then if one lies inside an artifact of
//!   any cache, recognised by its `.don/provenance.json`, holds one, or is a
//!   file with a second name, a hard link that may be an artifact's file),
//!   the system's folders (`/usr`, `/etc`, `/proc`, …, less any part that
//!   holds the cache) and the folders of the libraries it has mapped
//!   (libtorch, MuJoCo);
//! - writing: its build folder, its scratch folder, its own temporary
//!   folder (`TMPDIR`, in the folder of its input views) and `/dev`.
//!
//! So a path named in advance to an artifact published only during the run,
//! a symlink that becomes valid, a path into another cache, a hard link, and
//! a path joined by the stage onto a folder it may read (`../../cache/…`)
//! all fail: the first ones when the worker starts, with a message, the last
//! by the kernel's denial (EACCES). The quality report runs afterwards on
//! the worker's unrestricted main thread, as before.
//!
//! Where the kernel offers no Landlock, `don run` says so and the worker
//! keeps today's checks (views, `InputArtifact::path`, preflight).

use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};

/// The Landlock ABI version the kernel offers; none where it offers none.
pub fn kernel_abi() -> Option<i64> {
    // landlock_create_ruleset(NULL, 0, LANDLOCK_CREATE_RULESET_VERSION)
    let v = unsafe {
        libc::syscall(libc::SYS_landlock_create_ruleset, std::ptr::null::<u8>(), 0usize, 1u32)
    };
    (v > 0).then_some(v)
}

/// Folders of the system a worker reads (its libraries, the loader's
/// configuration, Mesa's EGL vendor files and drivers, /proc, /sys).
const SYSTEM_READ: [&str; 10] =
    ["/usr", "/lib", "/lib64", "/lib32", "/bin", "/sbin", "/etc", "/opt", "/proc", "/sys"];
/// Written as well: devices (/dev/null, /dev/shm, a GPU's nodes).
const SYSTEM_WRITE: [&str; 1] = ["/dev"];
/// More entries than this under a folder a param names are not walked: refused.
const MAX_WALK: usize = 200_000;

/// Paths outside the cache that the worker binary itself writes for every
/// stage (the testkit's records of computations), set by its `main`.
static INSTRUMENTS: std::sync::OnceLock<Vec<PathBuf>> = std::sync::OnceLock::new();

/// Let every stage this worker binary runs write `paths` (which must exist
/// and lie outside any cache). For a test binary's records; `don-worker`
/// sets none.
pub fn allow_writing(paths: Vec<PathBuf>) {
    let _ = INSTRUMENTS.set(paths);
}

/// What a restricted stage may reach.
#[derive(Debug, Default)]
pub struct Allowed {
    /// The system's folders and the libraries', opened up around `except`.
    pub system: Vec<PathBuf>,
    /// The input views and the params' paths, exactly.
    pub read: Vec<PathBuf>,
    pub write: Vec<PathBuf>,
    /// Folders not to open up however wide a system folder is allowed (the cache).
    pub except: Vec<PathBuf>,
}

/// The artifact folder holding `path` (an ancestor with `.don/provenance.json`), if any.
fn artifact_holding(path: &Path) -> Option<PathBuf> {
    path.ancestors()
        .find(|a| a.join(crate::cache::META_DIR).join("provenance.json").is_file())
        .map(Path::to_path_buf)
}

/// Why `path` (canonical) may not be read by a stage, if it may not.
fn refusal(path: &Path) -> Option<String> {
    if let Some(a) = artifact_holding(path) {
        return Some(format!(
            "{} lies inside the artifact {} (it holds .don/provenance.json)",
            path.display(),
            a.display()
        ));
    }
    let meta = std::fs::metadata(path).ok()?;
    if meta.is_file() {
        return (meta.nlink() > 1).then(|| {
            format!(
                "{} has {} names (hard links): one may be a file of an artifact",
                path.display(),
                meta.nlink()
            )
        });
    }
    // A folder: nothing in it may be an artifact or a second name of a file.
    let mut stack = vec![path.to_path_buf()];
    let mut seen = 0usize;
    while let Some(dir) = stack.pop() {
        if dir.join(crate::cache::META_DIR).join("provenance.json").is_file() {
            return Some(format!("{} holds the artifact {}", path.display(), dir.display()));
        }
        for e in std::fs::read_dir(&dir).into_iter().flatten().flatten() {
            seen += 1;
            if seen > MAX_WALK {
                return Some(format!(
                    "{} holds more than {MAX_WALK} entries, too many to check for artifacts",
                    path.display()
                ));
            }
            let Ok(m) = std::fs::symlink_metadata(e.path()) else { continue };
            if m.is_dir() {
                stack.push(e.path());
            } else if m.is_file() && m.nlink() > 1 {
                return Some(format!(
                    "{} in {} has {} names (hard links): one may be a file of an artifact",
                    e.path().display(),
                    path.display(),
                    m.nlink()
                ));
            }
        }
    }
    None
}

/// The paths a stage's params name (every string naming an existing path,
/// and the kind's declared sources), resolved now, symlinks followed; `Err`
/// says which param names what and why it is refused.
pub fn param_paths(
    params: &serde_json::Value,
    sources: Vec<PathBuf>,
) -> Result<Vec<PathBuf>, String> {
    fn walk(name: &str, v: &serde_json::Value, out: &mut Vec<(String, PathBuf)>) {
        match v {
            serde_json::Value::String(s) if !s.is_empty() => {
                out.push((name.to_string(), PathBuf::from(s)))
            }
            serde_json::Value::Array(items) => items.iter().for_each(|x| walk(name, x, out)),
            serde_json::Value::Object(map) => {
                map.iter().for_each(|(k, x)| walk(if name.is_empty() { k } else { name }, x, out))
            }
            _ => {}
        }
    }
    let mut named = Vec::new();
    walk("", params, &mut named);
    named.extend(sources.into_iter().map(|p| ("(declared source)".to_string(), p)));
    let mut out = Vec::new();
    for (param, path) in named {
        let Ok(real) = std::fs::canonicalize(&path) else { continue };
        if let Some(why) = refusal(&real) {
            return Err(format!(
                "param `{param}` names {}: {why}; a stage reads artifacts only as its declared inputs (copy the file out of the cache if it is yours)",
                path.display()
            ));
        }
        if !out.contains(&real) {
            out.push(real);
        }
    }
    Ok(out)
}

/// Folders of the shared libraries this process has mapped (libtorch, MuJoCo,
/// EGL). Outside the system's folders, a library in a `lib` folder opens up
/// its package (`torch-2.15.0/` of `torch-2.15.0/torch/lib/`), whose siblings
/// hold what it loads later (a CUDA wheel's `nvidia/*/lib`).
fn mapped_library_dirs() -> Vec<PathBuf> {
    let maps = std::fs::read_to_string("/proc/self/maps").unwrap_or_default();
    let package = |dir: &Path| -> PathBuf {
        let system = SYSTEM_READ.iter().any(|r| dir.starts_with(r));
        match dir.parent().and_then(Path::parent) {
            Some(up)
                if !system
                    && dir.file_name().is_some_and(|n| n == "lib")
                    && up.components().count() > 2 =>
            {
                up.to_path_buf()
            }
            _ => dir.to_path_buf(),
        }
    };
    let mut dirs: Vec<PathBuf> = maps
        .lines()
        .filter_map(|l| l.split_whitespace().nth(5))
        .filter(|p| p.starts_with('/'))
        .filter_map(|p| Path::new(p).parent().map(package))
        .collect();
    dirs.sort();
    dirs.dedup();
    dirs
}

impl Allowed {
    /// What a stage of a job may reach: `inputs` and `params` to read,
    /// `out`, `scratch` and `tmp` to write, inside `cache`.
    pub fn for_job(
        inputs: &[PathBuf],
        params: &[PathBuf],
        out: &Path,
        scratch: &Path,
        tmp: &Path,
        cache: &Path,
    ) -> Allowed {
        let mut system: Vec<PathBuf> = SYSTEM_READ.iter().map(PathBuf::from).collect();
        system.extend(mapped_library_dirs());
        let mut read: Vec<PathBuf> = inputs.to_vec();
        read.extend(params.iter().cloned());
        let mut write: Vec<PathBuf> = SYSTEM_WRITE.iter().map(PathBuf::from).collect();
        write.extend([out.to_path_buf(), scratch.to_path_buf(), tmp.to_path_buf()]);
        write.extend(INSTRUMENTS.get().into_iter().flatten().cloned());
        let except = vec![std::fs::canonicalize(cache).unwrap_or_else(|_| cache.to_path_buf())];
        Allowed { system, read, write, except }
    }
}

/// How the stage's thread was restricted.
#[derive(Debug, PartialEq, Eq)]
pub enum Enforced {
    /// Every access outside the allowed paths is denied.
    Fully,
    /// Only some rights (an older kernel's Landlock).
    Partly,
    /// The kernel offers no Landlock: today's checks only.
    Not,
}

/// Restrict the calling thread, and every thread it starts from now on, to `allowed`.
pub fn enter(allowed: &Allowed) -> anyhow::Result<Enforced> {
    use landlock::{
        ABI, Access, AccessFs, PathBeneath, PathFd, Ruleset, RulesetAttr, RulesetCreatedAttr,
        RulesetStatus,
    };
    let abi = ABI::V5;
    let mut ruleset = Ruleset::default().handle_access(AccessFs::from_all(abi))?.create()?;
    let mut rules: Vec<(PathBuf, landlock::BitFlags<AccessFs>)> = Vec::new();
    for p in &allowed.system {
        opened_up(p, AccessFs::from_read(abi), &allowed.except, &mut rules);
    }
    rules.extend(allowed.read.iter().map(|p| (p.clone(), AccessFs::from_read(abi))));
    for p in &allowed.write {
        rules.push((p.clone(), AccessFs::from_all(abi)));
    }
    for (path, access) in rules {
        let Ok(fd) = PathFd::new(&path) else { continue };
        let is_dir = std::fs::metadata(&path).is_ok_and(|m| m.is_dir());
        let access = if is_dir { access } else { access & AccessFs::from_file(abi) };
        ruleset = ruleset.add_rule(PathBeneath::new(fd, access))?;
    }
    Ok(match ruleset.restrict_self()?.ruleset {
        RulesetStatus::FullyEnforced => Enforced::Fully,
        RulesetStatus::PartiallyEnforced => Enforced::Partly,
        RulesetStatus::NotEnforced => Enforced::Not,
    })
}

/// `path` with `access`, less any folder of `except` inside it: then its
/// entries one by one, down to the excepted folder's siblings.
fn opened_up<A: Copy>(path: &Path, access: A, except: &[PathBuf], out: &mut Vec<(PathBuf, A)>) {
    let real = std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf());
    if except.iter().any(|e| real.starts_with(e)) {
        return;
    }
    if !except.iter().any(|e| e.starts_with(&real)) {
        out.push((path.to_path_buf(), access));
        return;
    }
    for e in std::fs::read_dir(&real).into_iter().flatten().flatten() {
        opened_up(&e.path(), access, except, out);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_folder_holding_the_cache_is_opened_up_around_it() {
        let d = tempfile::tempdir().unwrap();
        for f in ["lib/a.so", "share/cache/artifacts/K/x", "share/fonts/f.ttf", "share/doc.txt"] {
            std::fs::create_dir_all(d.path().join(f).parent().unwrap()).unwrap();
            std::fs::write(d.path().join(f), "").unwrap();
        }
        let root = std::fs::canonicalize(d.path()).unwrap();
        let mut out = Vec::new();
        opened_up(&root, 1u8, &[root.join("share/cache")], &mut out);
        let mut got: Vec<PathBuf> =
            out.into_iter().map(|(p, _)| p.strip_prefix(&root).unwrap().to_path_buf()).collect();
        got.sort();
        assert_eq!(got, [PathBuf::from("lib"), "share/doc.txt".into(), "share/fonts".into()]);
    }

    #[test]
    fn paths_inside_an_artifact_holding_one_or_hard_linked_are_refused() {
        let d = tempfile::tempdir().unwrap();
        let art = d.path().join("other-cache/artifacts/K");
        std::fs::create_dir_all(art.join(".don")).unwrap();
        std::fs::create_dir_all(art.join("gt")).unwrap();
        std::fs::write(art.join(".don/provenance.json"), "{}").unwrap();
        std::fs::write(art.join("gt/meta.json"), "truth").unwrap();
        std::fs::create_dir_all(d.path().join("mine")).unwrap();
        std::fs::write(d.path().join("mine/model.bin"), "weights").unwrap();
        std::fs::hard_link(art.join("gt/meta.json"), d.path().join("linked.json")).unwrap();
        let p = |s: &Path| serde_json::json!({ "pretrained": s.display().to_string() });
        assert_eq!(param_paths(&p(&d.path().join("mine/model.bin")), vec![]).unwrap().len(), 1);
        assert!(param_paths(&p(&d.path().join("missing")), vec![]).unwrap().is_empty());
        for (path, why) in [
            (art.join("gt/meta.json"), "lies inside the artifact"),
            (d.path().join("other-cache"), "holds the artifact"),
            (d.path().join("linked.json"), "has 2 names"),
        ] {
            let err = param_paths(&p(&path), vec![]).unwrap_err();
            assert!(err.contains("param `pretrained` names") && err.contains(why), "{err}");
        }
        // A symlink in a folder it may read is the kernel's to deny (its target is not allowed).
        std::os::unix::fs::symlink(art.join("gt"), d.path().join("mine/link")).unwrap();
        assert_eq!(
            param_paths(&serde_json::json!({}), vec![d.path().join("mine")]).unwrap().len(),
            1
        );
        std::fs::hard_link(art.join("gt/meta.json"), d.path().join("mine/depth.png")).unwrap();
        let err = param_paths(&serde_json::json!({}), vec![d.path().join("mine")]).unwrap_err();
        assert!(
            err.contains("param `(declared source)`") && err.contains("mine/depth.png in "),
            "{err}"
        );
    }
}

/// Run `stage` as the firewall has it for a job of `def`: for a kind that
/// does not read ground truth, on a thread restricted to what [`Allowed::for_job`]
/// gives (param paths refused as [`param_paths`] says, as a bad input);
/// else as it is.
pub fn run_stage(
    def: &crate::kind::KindDef,
    job: &crate::worker::Job,
    stage: impl FnOnce() -> anyhow::Result<()> + Send,
) -> anyhow::Result<()> {
    if def.reads_ground_truth {
        return stage();
    }
    let Some(abi) = kernel_abi() else {
        eprintln!(
            "don worker: the kernel offers no Landlock: the firewall is the input views and the checks of paths only"
        );
        return stage();
    };
    let sources = def.sources.map(|s| s(&job.params)).unwrap_or_default();
    let params = param_paths(&job.params, sources).map_err(crate::kind::bad_input)?;
    let cache = job.out.parent().and_then(Path::parent).unwrap_or(&job.out).to_path_buf();
    // In the folder of the input views, which `don` removes after the worker, however it ended.
    let tmp = crate::cache::views_dir(&job.out).join("tmp");
    std::fs::create_dir_all(&tmp)?;
    std::fs::create_dir_all(&job.scratch)?;
    // SAFETY: the worker has no other thread yet.
    unsafe {
        std::env::set_var("TMPDIR", &tmp);
        // Mesa's shader cache would be written under $HOME, which the stage may not write.
        std::env::set_var("MESA_SHADER_CACHE_DISABLE", "true");
    }
    let inputs: Vec<PathBuf> = job.inputs.iter().map(|i| i.path.clone()).collect();
    let allowed = Allowed::for_job(&inputs, &params, &job.out, &job.scratch, &tmp, &cache);
    let result = std::thread::scope(|s| {
        std::thread::Builder::new()
            .name("stage".into())
            .stack_size(64 << 20)
            .spawn_scoped(s, || {
                let how = enter(&allowed)?;
                eprintln!("don worker: firewall: Landlock (ABI {abi}) {how:?} enforced: reads {} system and library folders, {} inputs and {} paths named by params; writes the build, scratch and temporary folders", allowed.system.len(), inputs.len(), params.len());
                stage()
            })
            .map_err(|e| anyhow::anyhow!("cannot start the stage's thread: {e}"))?
            .join()
            .unwrap_or_else(|_| Err(anyhow::anyhow!("the stage panicked")))
    });
    let _ = std::fs::remove_dir_all(&tmp);
    result
}
