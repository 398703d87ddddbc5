//! The on-disk cache: a store of artifacts by stage key, per-key locks, and
//! a sled index over the store.
//!
//! ```text
//! CACHE/
//!   artifacts/KEY/        a published artifact: the stage's files, read-only,
//!     .don/provenance.json  key, digest, kind, version, params, seed, inputs, times, log name
//!     .don/log.txt          what the worker printed
//!     .don/fingerprint      stat fingerprint of its files when last hashed (integrity.rs)
//!   tmp/KEY.HOST.PID.N/   an artifact being built; never read as a result
//!   locks/KEY.lock        the lease of the process computing KEY (lease.rs)
//!   failed/KEY.log        the log of the last failed attempt at KEY
//!   scratch/KEY/          a stage's private files across attempts (checkpoints);
//!                         removed when KEY is published
//!   index/                sled: key → provenance, (pipeline, stage) → head
//!                         (or `$DON_INDEX`: one per machine when several run
//!                         `don` on a shared cache)
//! ```
//!
//! Invariants:
//! - `artifacts/KEY` exists only complete: it is built under `tmp/` and
//!   published by one `rename`, after its provenance (with the digest) is
//!   written. A crash or SIGKILL at any moment leaves at most a `tmp/` folder,
//!   which the next holder of KEY's lock deletes.
//! - One computation per key at a time across processes: a process holds
//!   `locks/KEY.lock` from its check of the store to the publish.
//! - The store is the truth: the index can be deleted and is rebuilt from
//!   provenance files; `don cache verify` recomputes digests.

mod digest;
mod index;
pub mod integrity;
mod key;
pub mod lease;
pub mod space;
mod view;

pub use digest::{META_DIR, digest_dir};
pub use index::{Head, Index};
pub use key::{KeyInput, canonical_json, stage_key};
pub use view::{GROUND_TRUTH_DIR, make_view, views_dir};

use crate::error::{Error, Result, short};
use serde::{Deserialize, Serialize};
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

/// What an artifact records about how it was made.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Provenance {
    pub key: String,
    /// Merkle digest of the artifact's files (`.don/` excluded).
    pub digest: String,
    pub kind: String,
    pub version: u32,
    pub params: serde_json::Value,
    pub seed: u64,
    pub inputs: Vec<InputRecord>,
    /// The pipeline and stage that first made it (others may share it).
    pub pipeline: String,
    pub stage: String,
    pub started_unix: f64,
    pub finished_unix: f64,
    pub duration_s: f64,
    pub threads: usize,
    pub don_version: String,
    /// Path of the log inside the artifact.
    pub log: String,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct InputRecord {
    pub stage: String,
    pub kind: String,
    pub key: String,
    /// The input's digest, checked against its files before the stage started.
    pub digest: String,
    /// The input's stat fingerprint when it was checked (`integrity`); none
    /// in artifacts made before inputs were checked.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fingerprint: Option<String>,
}

#[derive(Debug, Clone)]
pub struct Cache {
    pub root: PathBuf,
}

/// A folder an artifact is being built in.
pub struct BuildDir {
    pub path: PathBuf,
    pub key: String,
}

/// Held while computing a key; released on drop. A holder that dies leaves
/// its lease, which others judge stale (see [`lease`]).
pub struct KeyLock {
    lease: lease::Lease,
}

impl KeyLock {
    /// False when the lease was stolen (this process stalled past the stale period).
    pub fn still_held(&self) -> bool {
        self.lease.still_held()
    }
}

/// The folders of a cache (see the module's documentation).
const LAYOUT: [&str; 6] = ["artifacts", "tmp", "locks", "failed", "scratch", "index"];

static BUILD_COUNTER: AtomicU64 = AtomicU64::new(0);

impl Cache {
    /// Open (creating) a cache folder.
    ///
    /// Every folder of the layout must be a real folder inside the cache: gc
    /// deletes what `artifacts/` lists, so a symlinked `artifacts/` would
    /// have it delete a user's files elsewhere. (The cache folder itself may
    /// be a symlink.)
    pub fn open(root: impl Into<PathBuf>) -> Result<Cache> {
        let root: PathBuf = root.into();
        for sub in LAYOUT {
            let p = root.join(sub);
            if let Ok(m) = std::fs::symlink_metadata(&p)
                && m.file_type().is_symlink()
            {
                let target = std::fs::read_link(&p)
                    .map(|t| t.display().to_string())
                    .unwrap_or_else(|_| "?".into());
                return Err(Error::cache(
                    &p,
                    format!(
                        "`{sub}` is a symlink (to {target}); don works only on a cache whose folders are its own: replace the link by a folder, or point DON_CACHE (--cache) at a whole cache folder elsewhere"
                    ),
                ));
            }
        }
        for sub in ["artifacts", "tmp", "locks", "failed"] {
            let p = root.join(sub);
            std::fs::create_dir_all(&p)
                .map_err(|e| Error::cache(&p, format!("cannot create: {e}")))?;
        }
        let root = std::fs::canonicalize(&root).unwrap_or(root);
        Ok(Cache { root })
    }

    /// The sled index's folder: `$DON_INDEX`, else `index/` in the cache.
    /// sled keeps out a second opener by flock, which a network file system
    /// may not honour across machines, so machines that share a cache each
    /// name a local folder; each is a view rebuilt from the store.
    pub fn index_path(&self) -> PathBuf {
        std::env::var_os("DON_INDEX")
            .filter(|v| !v.is_empty())
            .map_or_else(|| self.root.join("index"), PathBuf::from)
    }

    pub fn scratch_path(&self, key: &str) -> PathBuf {
        self.root.join("scratch").join(key)
    }

    /// Whoever computes `key` now: the live holder of its lease, if any (see [`lease::live_holder`]).
    pub fn computing(&self, key: &str) -> Option<lease::Holder> {
        lease::live_holder(&self.root.join("locks").join(format!("{key}.lock")))
    }

    pub fn artifact_path(&self, key: &str) -> PathBuf {
        self.root.join("artifacts").join(key)
    }

    /// The provenance of a published artifact, if there is one.
    pub fn lookup(&self, key: &str) -> Option<Provenance> {
        self.read_provenance(key).ok()
    }

    pub fn read_provenance(&self, key: &str) -> Result<Provenance> {
        let p = self.artifact_path(key).join(META_DIR).join("provenance.json");
        let bytes = std::fs::read(&p).map_err(|source| Error::Read { path: p.clone(), source })?;
        serde_json::from_slice(&bytes)
            .map_err(|e| Error::cache(&p, format!("unreadable provenance: {e}")))
    }

    /// Keys of every published artifact.
    pub fn artifact_keys(&self) -> Result<Vec<String>> {
        let dir = self.root.join("artifacts");
        let mut keys = Vec::new();
        for e in std::fs::read_dir(&dir)? {
            let name = e?.file_name().to_string_lossy().into_owned();
            if !name.starts_with('.') {
                keys.push(name);
            }
        }
        keys.sort();
        Ok(keys)
    }

    /// Take the lock for `key`, calling `waiting` once if another process
    /// (on this machine or another sharing the cache) holds it. The wait
    /// polls, so that `cancel` (Ctrl-C) ends it promptly with
    /// [`Error::Interrupted`].
    pub fn lock(&self, key: &str, waiting: impl FnOnce(), cancel: &AtomicBool) -> Result<KeyLock> {
        let path = self.root.join("locks").join(format!("{key}.lock"));
        lease::acquire(&path, waiting, cancel).map(|lease| KeyLock { lease })
    }

    /// A fresh build folder for `key`. The caller must hold the key's lock, so
    /// leftovers of earlier attempts at this key (crashed or killed) are
    /// deleted here.
    pub fn begin(&self, key: &str, _lock: &KeyLock) -> Result<BuildDir> {
        let tmp = self.root.join("tmp");
        for e in std::fs::read_dir(&tmp)? {
            let e = e?;
            if e.file_name().to_string_lossy().starts_with(&format!("{key}.")) {
                remove_tree(&e.path())?;
            }
        }
        let n = BUILD_COUNTER.fetch_add(1, Ordering::Relaxed);
        // The host too: pids of two machines sharing the cache may be equal.
        let path = tmp.join(format!("{key}.{}.{}.{n}", lease::hostname(), std::process::id()));
        std::fs::create_dir_all(path.join(META_DIR))?;
        Ok(BuildDir { path, key: key.to_string() })
    }

    /// Seal and publish a finished build: digest, provenance, read-only, rename.
    /// `fill` completes the provenance given the digest.
    ///
    /// A key's content never changes once published: onto an existing
    /// artifact of the same key (a forced rerun) the build is dropped when
    /// its digest is the published one, and refused when it differs (the
    /// build is kept under `failed/KEY.rerun/` to compare).
    pub fn publish(
        &self,
        build: BuildDir,
        lock: &KeyLock,
        fill: impl FnOnce(String) -> Provenance,
    ) -> Result<Provenance> {
        if !lock.still_held() {
            // Another process took the key over; its build is the one to publish.
            let _ = remove_tree(&build.path);
            return Err(Error::cache(
                self.root.join("locks"),
                format!(
                    "the lease on {} was taken over by another process while this one built it (this process stalled longer than DON_LEASE_STALE_S); the build was dropped",
                    short(&build.key)
                ),
            ));
        }
        let digest = digest_dir(&build.path).map_err(|e| {
            Error::cache(&build.path, format!("cannot digest the built artifact: {e}"))
        })?;
        let dest = self.artifact_path(&build.key);
        if dest.exists() {
            return self.publish_onto_existing(build, &digest);
        }
        let prov = fill(digest);
        let meta = build.path.join(META_DIR);
        let tmp_prov = meta.join("provenance.json.tmp");
        std::fs::write(&tmp_prov, serde_json::to_vec_pretty(&prov).expect("json"))?;
        File::open(&tmp_prov)?.sync_all()?;
        std::fs::rename(&tmp_prov, meta.join("provenance.json"))?;
        make_read_only(&build.path)?;
        // After the chmods (which leave mtimes alone) and before the rename (which keeps inodes).
        let fingerprint = integrity::fingerprint(&build.path)?;
        integrity::record_fingerprint(&build.path, &fingerprint, &prov.digest)?;
        std::fs::rename(&build.path, &dest)?;
        if let Ok(d) = File::open(self.root.join("artifacts")) {
            let _ = d.sync_all();
        }
        Ok(prov)
    }

    fn publish_onto_existing(&self, build: BuildDir, digest: &str) -> Result<Provenance> {
        let published = self.read_provenance(&build.key)?;
        if published.digest == digest {
            remove_tree(&build.path)?;
            return Ok(published);
        }
        let kept = self.root.join("failed").join(format!("{}.rerun", build.key));
        remove_tree(&kept)?;
        let kept_note = match std::fs::rename(&build.path, &kept) {
            Ok(()) => format!("the new build is at {}", kept.display()),
            Err(_) => {
                remove_tree(&build.path)?;
                "the new build was deleted".into()
            }
        };
        Err(Error::NotReproducible {
            key: build.key,
            published: published.digest,
            rebuilt: digest.to_string(),
            kept: kept_note,
        })
    }

    /// Drop a build that failed, keeping its log under `failed/`.
    pub fn abandon(&self, build: BuildDir) -> Option<PathBuf> {
        let log = build.path.join(META_DIR).join("log.txt");
        let kept = self.root.join("failed").join(format!("{}.log", build.key));
        let kept = std::fs::copy(&log, &kept).ok().map(|_| kept);
        let _ = remove_tree(&build.path);
        kept
    }

    /// Delete a published artifact (gc). Its index record is the caller's.
    pub fn remove_artifact(&self, key: &str) -> Result<()> {
        let dest = self.artifact_path(key);
        let doomed =
            self.root.join("artifacts").join(format!(".removing.{key}.{}", std::process::id()));
        std::fs::rename(&dest, &doomed)?;
        remove_tree(&doomed)
    }

    /// Build folders left by processes that died (no live process holds their
    /// lease; a holder on another machine counts as live).
    pub fn stale_builds(&self) -> Result<Vec<PathBuf>> {
        let mut out = Vec::new();
        for e in std::fs::read_dir(self.root.join("tmp"))? {
            let e = e?;
            let name = e.file_name().to_string_lossy().into_owned();
            let key = name.split('.').next().unwrap_or("");
            let lock = self.root.join("locks").join(format!("{key}.lock"));
            if lease::live_holder(&lock).is_none() {
                out.push(e.path());
            }
        }
        Ok(out)
    }
}

fn make_read_only(dir: &Path) -> std::io::Result<()> {
    for e in std::fs::read_dir(dir)? {
        let e = e?;
        let ft = e.file_type()?;
        if ft.is_dir() {
            make_read_only(&e.path())?;
        } else {
            let mut perm = e.metadata()?.permissions();
            perm.set_readonly(true);
            std::fs::set_permissions(e.path(), perm)?;
        }
    }
    Ok(())
}

/// Remove a tree whose files may be read-only.
pub fn remove_tree(path: &Path) -> Result<()> {
    match std::fs::remove_dir_all(path) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(Error::cache(path, format!("cannot remove: {e}"))),
    }
}

/// Recompute every artifact's digest, judge each against its recorded
/// inputs (`integrity::judge`), and check the index (when there is one to
/// check) against the store. Writes nothing.
pub fn verify(cache: &Cache, index: Option<&Index>) -> Result<integrity::Verdict> {
    let keys = cache.artifact_keys()?;
    let mut verdict = integrity::judge(cache, &keys);
    for key in index.map(Index::record_keys).transpose()?.unwrap_or_default() {
        if keys.binary_search(&key).is_err() {
            verdict
                .problems
                .push(format!("{}: in the index but missing from the store", short(&key)));
        }
    }
    Ok(verdict)
}
