//! Inputs checked by content before a stage reads them, and what
//! `cache verify` concludes from the provenance of inputs.
//!
//! Hashing every input before every stage would cost as much as reading it,
//! so, as cargo and DVC do, publish records a *stat fingerprint* of the
//! artifact (`.don/fingerprint`: BLAKE3 over every entry's relative path,
//! type, size, mtime in ns and inode, `.don/` left out, with the digest it
//! was taken for, so an edited provenance is not trusted). Before a stage
//! starts, and again before its build is published, each input's fingerprint
//! is taken again; when it matches, the files are the ones digested at
//! publish, as far as the file system can tell. When it does not (a write,
//! a copy of the cache, an artifact published before fingerprints), the
//! input is hashed in full against its provenance's digest: equal, the new
//! fingerprint is recorded; different, the stage does not start.
//!
//! A change that keeps a file's size, mtime and inode (a bit flipped by the
//! disk itself, or mtime put back by hand) passes the cheap check, as it
//! would cargo's; `cache verify` hashes everything. To keep such damage from
//! surviving a repair, an artifact's provenance records, per input, the
//! fingerprint the input had when it was checked: an artifact whose damaged
//! input still has that fingerprint may have read the damage, and
//! `--remove-damaged` removes it with the input.

use super::{Cache, META_DIR, Provenance, digest_dir};
use crate::error::short;
use std::collections::{BTreeMap, BTreeSet};
use std::io;
use std::os::unix::fs::MetadataExt;
use std::path::Path;

/// The stat fingerprint's file in `.don/`.
pub const FINGERPRINT: &str = "fingerprint";

/// Stat fingerprint of an artifact folder (see the module's documentation).
pub fn fingerprint(dir: &Path) -> io::Result<String> {
    let mut h = blake3::Hasher::new();
    h.update(b"fingerprint v1\0");
    walk(dir, Path::new(""), &mut h)?;
    Ok(h.finalize().to_hex().to_string())
}

fn walk(dir: &Path, rel: &Path, h: &mut blake3::Hasher) -> io::Result<()> {
    let mut entries: Vec<_> = std::fs::read_dir(dir)?.collect::<io::Result<_>>()?;
    entries.sort_by_key(|e| e.file_name());
    for e in entries {
        let name = e.file_name();
        if rel.as_os_str().is_empty() && name == META_DIR {
            continue;
        }
        let m = std::fs::symlink_metadata(e.path())?;
        let path = rel.join(&name);
        let bytes = path.as_os_str().as_encoded_bytes();
        h.update(&(bytes.len() as u64).to_le_bytes());
        h.update(bytes);
        let kind: u8 = if m.is_dir() {
            b'd'
        } else if m.is_file() {
            b'f'
        } else {
            b'o'
        };
        h.update(&[kind]);
        if m.is_dir() {
            walk(&e.path(), &path, h)?;
            h.update(b"end\0");
        } else {
            for n in [m.len(), m.mtime() as u64, m.mtime_nsec() as u64, m.ino()] {
                h.update(&n.to_le_bytes());
            }
        }
    }
    Ok(())
}

/// The recorded fingerprint and the digest it was taken for.
fn recorded(dir: &Path) -> Option<(String, String)> {
    let text = std::fs::read_to_string(dir.join(META_DIR).join(FINGERPRINT)).ok()?;
    let (fingerprint, digest) = text.trim().split_once(' ')?;
    Some((fingerprint.to_string(), digest.to_string()))
}

/// Record `fingerprint` as the artifact's, taken when its files digested to
/// `digest` (a provenance whose digest was changed since then is not
/// trusted on the cheap path), replacing a read-only one: `.don/` stays writable.
pub fn record_fingerprint(dir: &Path, fingerprint: &str, digest: &str) -> io::Result<()> {
    let meta = dir.join(META_DIR);
    let tmp = meta.join(format!("{FINGERPRINT}.tmp.{}", std::process::id()));
    std::fs::write(&tmp, format!("{fingerprint} {digest}\n"))?;
    std::fs::rename(&tmp, meta.join(FINGERPRINT))
}

/// How an input was found intact.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Checked {
    /// Its stat fingerprint is the one recorded when it was last hashed.
    Fingerprint(String),
    /// Hashed in full (the fingerprint differed or was missing); the new one is recorded.
    Hashed(String),
}

impl Checked {
    pub fn fingerprint(&self) -> &str {
        match self {
            Checked::Fingerprint(f) | Checked::Hashed(f) => f,
        }
    }
}

/// Check the published artifact of `prov` against its digest: cheaply when
/// its fingerprint is unchanged, else in full. `Err` says what is wrong and
/// the fix, naming the input `stage`.
pub fn check_input(cache: &Cache, stage: &str, prov: &Provenance) -> Result<Checked, String> {
    let dir = cache.artifact_path(&prov.key);
    let damaged = |what: String| {
        format!(
            "input `{stage}` (artifact {} of stage `{}`, {}) is damaged: {what}; `don cache verify --remove-damaged` removes it and what was built from it, then `don run` recomputes it",
            short(&prov.key),
            prov.stage,
            dir.display()
        )
    };
    let now = fingerprint(&dir).map_err(|e| damaged(format!("cannot list its files: {e}")))?;
    if recorded(&dir).is_some_and(|(f, d)| f == now && d == prov.digest) {
        return Ok(Checked::Fingerprint(now));
    }
    let digest = digest_dir(&dir).map_err(|e| damaged(format!("cannot read its files: {e}")))?;
    if digest != prov.digest {
        return Err(damaged(format!(
            "its files digest to {}, its provenance says {}",
            short(&digest),
            short(&prov.digest)
        )));
    }
    // Hashed intact: the next check is cheap again. (Not recording it only costs a hash next time.)
    let _ = record_fingerprint(&dir, &now, &digest);
    Ok(Checked::Hashed(now))
}

/// What `cache verify` found: problems in words, and the artifacts that
/// `--remove-damaged` removes (damaged ones, those built from content other
/// than their inputs' now, and everything built from those).
#[derive(Debug, Default)]
pub struct Verdict {
    pub problems: Vec<String>,
    pub remove: BTreeSet<String>,
}

/// Hash every artifact and judge it and its recorded inputs. Writes nothing.
pub fn judge(cache: &Cache, keys: &[String]) -> Verdict {
    let mut v = Verdict::default();
    let mut provs: BTreeMap<&str, Provenance> = BTreeMap::new();
    // Content digests as they are now, of every artifact (readable provenance or not).
    let mut actual: BTreeMap<&str, String> = BTreeMap::new();
    let mut damaged: BTreeSet<&str> = BTreeSet::new();
    for key in keys {
        let digest = digest_dir(&cache.artifact_path(key));
        if let Ok(d) = &digest {
            actual.insert(key, d.clone());
        }
        match cache.read_provenance(key) {
            Err(e) => {
                v.problems.push(format!("{}: no readable provenance ({e})", short(key)));
                damaged.insert(key);
            }
            Ok(p) if p.key != *key => {
                v.problems.push(format!("{}: provenance names key {}", short(key), short(&p.key)));
                damaged.insert(key);
            }
            Ok(p) => {
                match digest {
                    Ok(d) if d == p.digest => {}
                    Ok(d) => {
                        v.problems.push(format!(
                            "{}: corrupt: digest {} but provenance says {} (stage `{}` of `{}`)",
                            short(key),
                            short(&d),
                            short(&p.digest),
                            p.stage,
                            p.pipeline
                        ));
                        damaged.insert(key);
                    }
                    Err(e) => {
                        v.problems.push(format!("{}: unreadable: {e}", short(key)));
                        damaged.insert(key);
                    }
                }
                provs.insert(key, p);
            }
        }
    }
    // Built from other content than its inputs hold now. An input damaged
    // since (its fingerprint is not the one this artifact's check saw) does
    // not make the artifact wrong: it read the intact files.
    let mut wrong: BTreeSet<&str> = BTreeSet::new();
    for (key, p) in &provs {
        for input in &p.inputs {
            let Some(now) = actual.get(input.key.as_str()) else { continue };
            if *now == input.digest {
                continue;
            }
            let input_damaged_since = damaged.contains(input.key.as_str())
                && provs.get(input.key.as_str()).is_some_and(|ip| ip.digest == input.digest)
                && input.fingerprint.as_deref().is_some_and(|f| {
                    fingerprint(&cache.artifact_path(&input.key)).ok().as_deref() != Some(f)
                });
            if input_damaged_since {
                continue;
            }
            v.problems.push(format!(
                "{}: built from input `{}` ({}) with digest {}, which digests to {} now (stage `{}` of `{}`)",
                short(key),
                input.stage,
                short(&input.key),
                short(&input.digest),
                short(now),
                p.stage,
                p.pipeline
            ));
            wrong.insert(key);
        }
    }
    // And everything built from a wrong artifact, however far down.
    loop {
        let more: Vec<&str> = provs
            .iter()
            .filter(|(k, p)| {
                !wrong.contains(**k) && p.inputs.iter().any(|i| wrong.contains(i.key.as_str()))
            })
            .map(|(k, _)| *k)
            .collect();
        if more.is_empty() {
            break;
        }
        for k in more {
            let p = &provs[k];
            v.problems.push(format!(
                "{}: built from an artifact built from damaged content (stage `{}` of `{}`)",
                short(k),
                p.stage,
                p.pipeline
            ));
            wrong.insert(k);
        }
    }
    v.remove = damaged.iter().chain(&wrong).map(|k| k.to_string()).collect();
    v
}

/// Check each input of a stage, `(stage, kind, provenance)` as the scheduler
/// holds them; the first damaged one's message if any.
pub fn check_inputs(
    cache: &Cache,
    inputs: &[(String, String, Provenance)],
) -> Result<Vec<Checked>, String> {
    inputs.iter().map(|(stage, _, p)| check_input(cache, stage, p)).collect()
}

/// A published artifact at `key` whose provenance cannot be read (truncated,
/// deleted by hand): the store lookup does not see it, so the key would be
/// computed and then refused at publish. Its message names the fix.
pub fn unreadable_published(cache: &Cache, key: &str) -> Option<String> {
    let dir = cache.artifact_path(key);
    if std::fs::symlink_metadata(&dir).is_err() {
        return None;
    }
    let e = cache.read_provenance(key).err()?;
    Some(format!(
        "artifact {} ({}) is published but damaged: {e}; `don cache verify --remove-damaged` removes it and what was built from it, then `don run` recomputes it",
        short(key),
        dir.display()
    ))
}
