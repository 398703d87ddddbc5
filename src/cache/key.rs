//! Stage keys: what decides whether a cached artifact can stand for a stage.
//!
//! key = BLAKE3 over the canonical JSON of
//!   { "format": 1,
//!     "kind": kind name,
//!     "version": the kind's implementation version,
//!     "params": every param with defaults filled in (keys sorted),
//!     "seed": the stage seed (derived from the pipeline seed and stage name),
//!     "pipeline_seed": the pipeline seed (stages may draw from it directly),
//!     "inputs": [[input kind, input artifact digest], ...] in declared order,
//!     "sources": digest of the files outside the cache the kind reads
//!                (only kinds that declare them: `import`'s logs) }
//!
//! Nothing else enters: no path, stage name, pipeline name, time, host,
//! user or environment. Input *digests* (not keys) enter, so a stage whose
//! input was recomputed to identical content stays fresh (early cutoff).

use serde_json::json;

pub struct KeyInput<'a> {
    pub kind: &'a str,
    pub version: u32,
    pub params: &'a serde_json::Value,
    pub seed: u64,
    pub pipeline_seed: u64,
    /// (input kind, input digest), in declared order.
    pub inputs: Vec<(&'a str, &'a str)>,
    /// Digest of the files outside the cache it reads; absent for other kinds, so their keys are as before.
    pub sources: Option<&'a str>,
}

pub fn stage_key(k: &KeyInput<'_>) -> String {
    let mut doc = json!({
        "format": 1,
        "kind": k.kind,
        "version": k.version,
        "params": k.params,
        "seed": k.seed,
        "pipeline_seed": k.pipeline_seed,
        "inputs": k.inputs,
    });
    if let Some(s) = k.sources {
        doc["sources"] = json!(s);
    }
    blake3::hash(canonical_json(&doc).as_bytes()).to_hex().to_string()
}

/// JSON text with object keys sorted at every level, whatever the map type
/// (a dependency enabling serde_json's `preserve_order` must not change keys).
pub fn canonical_json(v: &serde_json::Value) -> String {
    use serde_json::Value as J;
    match v {
        J::Object(m) => {
            let mut keys: Vec<&String> = m.keys().collect();
            keys.sort();
            let parts: Vec<String> = keys
                .iter()
                .map(|k| format!("{}:{}", J::String((*k).clone()), canonical_json(&m[*k])))
                .collect();
            format!("{{{}}}", parts.join(","))
        }
        J::Array(a) => format!("[{}]", a.iter().map(canonical_json).collect::<Vec<_>>().join(",")),
        other => other.to_string(),
    }
}
