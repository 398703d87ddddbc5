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
        let path = cache.root.join("index");
        let existed = path.exists();
        let start = Instant::now();
        let db = loop {
            match sled::Config::new().path(&path).mode(sled::Mode::LowSpace).open() {
                Ok(db) => break db,
                Err(e) if start.elapsed() < Duration::from_secs(60) && is_lock_error(&e) => std::thread::sleep(Duration::from_millis(5)),
                Err(e) => return Err(Error::cache(&path, format!("cannot open the index: {e}"))),
            }
        };
        let records = db.open_tree("records").map_err(|e| Error::cache(&path, e.to_string()))?;
        let heads = db.open_tree("heads").map_err(|e| Error::cache(&path, e.to_string()))?;
        let index = Index { db, records, heads };
        if !existed {
            index.rebuild(cache)?;
        }
        Ok(index)
    }

    /// Replace every record with what the store holds; heads come from the
    /// newest artifact made for each (pipeline, stage).
    pub fn rebuild(&self, cache: &Cache) -> Result<usize> {
        self.records.clear().map_err(|e| self.err(e))?;
        let mut newest: std::collections::BTreeMap<(String, String), (f64, Head)> = Default::default();
        let mut n = 0;
        for key in cache.artifact_keys()? {
            let Ok(p) = cache.read_provenance(&key) else { continue };
            self.put_record(&p)?;
            let head = Head { key: p.key.clone(), kind: p.kind.clone(), version: p.version, params: p.params.clone(), seed: p.seed, inputs: p.inputs.iter().map(|i| (i.stage.clone(), i.digest.clone())).collect() };
            let slot = newest.entry((p.pipeline.clone(), p.stage.clone())).or_insert((f64::MIN, head.clone()));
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
        self.records.iter().keys().map(|k| k.map(|k| String::from_utf8_lossy(&k).into_owned()).map_err(|e| self.err(e))).collect()
    }

    pub fn head(&self, pipeline: &str, stage: &str) -> Result<Option<Head>> {
        let v = self.heads.get(head_key(pipeline, stage)).map_err(|e| self.err(e))?;
        Ok(v.and_then(|b| serde_json::from_slice(&b).ok()))
    }

    pub fn put_head(&self, pipeline: &str, stage: &str, head: &Head) -> Result<()> {
        self.heads.insert(head_key(pipeline, stage), serde_json::to_vec(head).expect("json")).map_err(|e| self.err(e))?;
        Ok(())
    }

    pub fn flush(&self) -> Result<()> {
        self.db.flush().map_err(|e| self.err(e))?;
        Ok(())
    }

    fn err(&self, e: sled::Error) -> Error {
        Error::cache("index", e.to_string())
    }
}

fn is_lock_error(e: &sled::Error) -> bool {
    match e {
        sled::Error::Io(io) => io.kind() == std::io::ErrorKind::WouldBlock || io.to_string().contains("lock"),
        other => other.to_string().contains("lock"),
    }
}
