//! The sled index: stage key → provenance record, and (pipeline, stage) →
//! the last configuration run there ("head", for `don status` explanations).
//!
//! The store is the truth; this is a fast view of it. sled allows one open
//! handle per database across processes, so every use opens it briefly and
//! retries while another `don` holds it. A missing index is rebuilt from the
//! store's provenance files.

use super::{Cache, Provenance};
use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};
use std::time::{Duration, Instant};

/// The last configuration of a pipeline's stage that was run or found fresh.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Head {
    pub key: String,
    pub kind: String,
    pub version: u32,
    pub params: serde_json::Value,
    pub seed: u64,
    /// (input stage name, input digest)
    pub inputs: Vec<(String, String)>,
}

pub struct Index {
    path: std::path::PathBuf,
    db: sled::Db,
    records: sled::Tree,
    heads: sled::Tree,
}

fn head_key(pipeline: &str, stage: &str) -> Vec<u8> {
    format!("{pipeline}\0{stage}").into_bytes()
}

impl Index {
    /// Open (waiting up to a minute for other processes), rebuilding from the
    /// store when the index folder is missing.
    pub fn open(cache: &Cache) -> Result<Index> {
        Index::try_open(cache).map_err(|(path, e)| {
            Error::cache(&path, format!("cannot open the index: {}", describe(&e, &path)))
        })?
    }

    /// The index, or the sled error that kept it closed (the outer result);
    /// the inner one is the rebuild's.
    fn try_open(
        cache: &Cache,
    ) -> std::result::Result<Result<Index>, (std::path::PathBuf, sled::Error)> {
        let path = cache.index_path();
        let existed = path.exists();
        let start = Instant::now();
        let opened = loop {
            match sled::Config::new().path(&path).mode(sled::Mode::LowSpace).open() {
                Ok(db) => break (|| Ok((db.open_tree("records")?, db.open_tree("heads")?, db)))(),
                Err(e) if start.elapsed() < Duration::from_secs(60) && is_lock_error(&e) => {
                    std::thread::sleep(Duration::from_millis(5))
                }
                Err(e) => break Err(e),
            }
        };
        let (records, heads, db) = opened.map_err(|e| (path.clone(), e))?;
        let index = Index { path, db, records, heads };
        if !existed && let Err(e) = index.rebuild(cache) {
            return Ok(Err(e));
        }
        Ok(Ok(index))
    }

    /// Replace every record with what the store holds; heads come from the
    /// newest artifact made for each (pipeline, stage).
    pub fn rebuild(&self, cache: &Cache) -> Result<usize> {
        self.records.clear().map_err(|e| self.err(e))?;
        let mut newest: std::collections::BTreeMap<(String, String), (f64, Head)> =
            Default::default();
        let mut n = 0;
        for key in cache.artifact_keys()? {
            let Ok(p) = cache.read_provenance(&key) else { continue };
            self.put_record(&p)?;
            let head = Head {
                key: p.key.clone(),
                kind: p.kind.clone(),
                version: p.version,
                params: p.params.clone(),
                seed: p.seed,
                inputs: p.inputs.iter().map(|i| (i.stage.clone(), i.digest.clone())).collect(),
            };
            let slot = newest
                .entry((p.pipeline.clone(), p.stage.clone()))
                .or_insert((f64::MIN, head.clone()));
            if p.finished_unix >= slot.0 {
                *slot = (p.finished_unix, head);
            }
            n += 1;
        }
        for ((pipeline, stage), (_, head)) in newest {
            self.put_head(&pipeline, &stage, &head)?;
        }
        self.db.flush().map_err(|e| self.err(e))?;
        Ok(n)
    }

    pub fn put_record(&self, p: &Provenance) -> Result<()> {
        let bytes = serde_json::to_vec(p).expect("json");
        self.records.insert(p.key.as_bytes(), bytes).map_err(|e| self.err(e))?;
        Ok(())
    }

    pub fn remove_record(&self, key: &str) -> Result<()> {
        self.records.remove(key.as_bytes()).map_err(|e| self.err(e))?;
        Ok(())
    }

    pub fn record(&self, key: &str) -> Result<Option<Provenance>> {
        let v = self.records.get(key.as_bytes()).map_err(|e| self.err(e))?;
        Ok(v.and_then(|b| serde_json::from_slice(&b).ok()))
    }

    pub fn record_keys(&self) -> Result<Vec<String>> {
        self.records
            .iter()
            .keys()
            .map(|k| k.map(|k| String::from_utf8_lossy(&k).into_owned()).map_err(|e| self.err(e)))
            .collect()
    }

    pub fn head(&self, pipeline: &str, stage: &str) -> Result<Option<Head>> {
        let v = self.heads.get(head_key(pipeline, stage)).map_err(|e| self.err(e))?;
        Ok(v.and_then(|b| serde_json::from_slice(&b).ok()))
    }

    pub fn put_head(&self, pipeline: &str, stage: &str, head: &Head) -> Result<()> {
        self.heads
            .insert(head_key(pipeline, stage), serde_json::to_vec(head).expect("json"))
            .map_err(|e| self.err(e))?;
        Ok(())
    }

    pub fn flush(&self) -> Result<()> {
        self.db.flush().map_err(|e| self.err(e))?;
        Ok(())
    }

    fn err(&self, e: sled::Error) -> Error {
        Error::cache(&self.path, describe(&e, &self.path))
    }

    /// Open the index, and if it cannot be opened (damaged, not merely busy),
    /// move it aside to `index.broken-UNIXTIME` and start a new one from the
    /// store. Returns where the broken one went.
    pub fn open_or_replace(cache: &Cache) -> Result<(Index, Option<std::path::PathBuf>)> {
        match Index::try_open(cache) {
            Ok(index) => Ok((index?, None)),
            // Busy, or the disk full or unreadable: the index may be fine.
            Err((path, e)) if is_lock_error(&e) || matches!(e, sled::Error::Io(_)) => {
                Err(Error::cache(&path, format!("cannot open the index: {}", describe(&e, &path))))
            }
            Err((path, _)) => {
                let now = std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(0, |d| d.as_secs());
                let aside = path.with_file_name(format!(
                    "{}.broken-{now}",
                    path.file_name().map_or("index".into(), |n| n.to_string_lossy())
                ));
                std::fs::rename(&path, &aside).map_err(|e| {
                    Error::cache(&path, format!("cannot move the broken index aside: {e}"))
                })?;
                Ok((Index::open(cache)?, Some(aside)))
            }
        }
    }
}

/// A sled error in words; a full disk is named as such.
fn describe(e: &sled::Error, path: &std::path::Path) -> String {
    match e {
        sled::Error::Io(io) if super::space::is_no_space(io) => {
            super::space::no_space_message(path, None)
        }
        other => other.to_string(),
    }
}

fn is_lock_error(e: &sled::Error) -> bool {
    match e {
        sled::Error::Io(io) => {
            io.kind() == std::io::ErrorKind::WouldBlock || io.to_string().contains("lock")
        }
        other => other.to_string().contains("lock"),
    }
}
