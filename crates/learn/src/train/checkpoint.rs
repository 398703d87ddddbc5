//! Checkpoints: weights, Adam's moments, the generator's exact position
//! and the records so far, written atomically; resuming refuses another
//! configuration. A resumed run must give the uninterrupted run's bytes, so
//! `state.json` stores every float as its bits: serde_json's parser (without
//! its crate-wide `float_roundtrip` feature) may read a 17-digit number back
//! one ulp off, which changed `steps.csv` after a resume. Each file's BLAKE3
//! is written last (`checksums.json`); a checkpoint whose files do not match
//! (a disk's damage, a truncation) is discarded with a message, not resumed
//! from, and training starts afresh, which gives the same artifact.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::Tensor;

use super::{Start, StepRecord, Trainer};

const STATE_FILE: &str = "state.json";
const WEIGHTS_FILE: &str = "weights.safetensors";
const ADAM_FILE: &str = "adam.safetensors";
/// BLAKE3 of each of the other files, written after them.
const CHECKSUMS_FILE: &str = "checksums.json";
/// Format of `state.json`; 2: floats as bits. A checkpoint of another format is
/// not resumed from (the run starts afresh, which gives the same artifact).
const STATE_FORMAT: u64 = 2;
/// The one key of the object a float is stored as.
const BITS_KEY: &str = "f64_bits";

#[derive(Serialize, Deserialize)]
struct RngState {
    seed: Vec<u8>,
    stream: u64,
    /// u128 as decimal text.
    word_pos: String,
}

impl RngState {
    fn of(rng: &ChaCha8Rng) -> Self {
        RngState {
            seed: rng.get_seed().to_vec(),
            stream: rng.get_stream(),
            word_pos: rng.get_word_pos().to_string(),
        }
    }
    fn restore(&self) -> Result<ChaCha8Rng> {
        let seed: [u8; 32] =
            self.seed.as_slice().try_into().context("rng seed must be 32 bytes")?;
        let mut rng = ChaCha8Rng::from_seed(seed);
        rng.set_stream(self.stream);
        rng.set_word_pos(self.word_pos.parse().context("rng word_pos")?);
        Ok(rng)
    }
}

#[derive(Serialize, Deserialize)]
struct CheckpointState {
    format: u64,
    step: u64,
    config: serde_json::Value,
    rng: RngState,
    records: Vec<StepRecord>,
}

fn checkpoint_name(step: u64) -> String {
    format!("step-{step:08}")
}

/// The complete, intact checkpoint with the most steps in `dir`, if any.
/// A damaged one (its files not those its checksums name) is deleted, with
/// a message on stderr.
pub fn latest_checkpoint(dir: &Path) -> Result<Option<(u64, PathBuf)>> {
    if !dir.exists() {
        return Ok(None);
    }
    let mut found = Vec::new();
    for e in std::fs::read_dir(dir).with_context(|| format!("listing {}", dir.display()))? {
        let e = e?;
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(n) = name.strip_prefix("step-").and_then(|s| s.parse::<u64>().ok()) else {
            continue;
        };
        if e.path().join(STATE_FILE).is_file() {
            found.push((n, e.path()));
        }
    }
    found.sort();
    while let Some((n, path)) = found.pop() {
        match damage(&path) {
            None => return Ok(Some((n, path))),
            Some(why) => {
                eprintln!("checkpoint {} is damaged ({why}); discarding it", path.display());
                std::fs::remove_dir_all(&path).with_context(|| {
                    format!("removing the damaged checkpoint {}", path.display())
                })?;
            }
        }
    }
    Ok(None)
}

fn file_digest(path: &Path) -> std::io::Result<String> {
    let mut h = blake3::Hasher::new();
    h.update_reader(std::fs::File::open(path)?)?;
    Ok(h.finalize().to_hex().to_string())
}

fn checksums(dir: &Path) -> Result<BTreeMap<String, String>> {
    [STATE_FILE, WEIGHTS_FILE, ADAM_FILE]
        .iter()
        .map(|f| {
            Ok((f.to_string(), file_digest(&dir.join(f)).with_context(|| format!("reading {f}"))?))
        })
        .collect()
}

/// Why the checkpoint at `path` is not to be trusted, if it is not.
fn damage(path: &Path) -> Option<String> {
    let Ok(text) = std::fs::read(path.join(CHECKSUMS_FILE)) else {
        return Some(format!("no {CHECKSUMS_FILE}"));
    };
    let Ok(recorded) = serde_json::from_slice::<BTreeMap<String, String>>(&text) else {
        return Some(format!("{CHECKSUMS_FILE} unreadable"));
    };
    for f in [STATE_FILE, WEIGHTS_FILE, ADAM_FILE] {
        match file_digest(&path.join(f)) {
            Err(e) => return Some(format!("{f}: {e}")),
            Ok(d) if recorded.get(f) != Some(&d) => {
                return Some(format!("{f} is not the file its checksum names"));
            }
            Ok(_) => {}
        }
    }
    None
}

/// `value` with every float replaced by `{"f64_bits": "0x…"}`.
fn floats_to_bits(value: serde_json::Value) -> serde_json::Value {
    use serde_json::Value;
    match value {
        Value::Number(n) if n.is_f64() => {
            let bits = n.as_f64().expect("an f64 number").to_bits();
            serde_json::json!({ BITS_KEY: format!("{bits:#018x}") })
        }
        Value::Array(items) => Value::Array(items.into_iter().map(floats_to_bits).collect()),
        Value::Object(map) => {
            Value::Object(map.into_iter().map(|(k, v)| (k, floats_to_bits(v))).collect())
        }
        other => other,
    }
}

/// The inverse of [`floats_to_bits`].
fn floats_from_bits(value: serde_json::Value) -> Result<serde_json::Value> {
    use serde_json::Value;
    Ok(match value {
        Value::Object(map) if map.len() == 1 && map.contains_key(BITS_KEY) => {
            let text = map[BITS_KEY].as_str().context("f64_bits must be a string")?;
            let bits = u64::from_str_radix(text.trim_start_matches("0x"), 16)
                .with_context(|| format!("f64_bits {text:?}"))?;
            let x = f64::from_bits(bits);
            Value::Number(
                serde_json::Number::from_f64(x)
                    .with_context(|| format!("non-finite float {x} in a checkpoint"))?,
            )
        }
        Value::Array(items) => {
            Value::Array(items.into_iter().map(floats_from_bits).collect::<Result<_>>()?)
        }
        Value::Object(map) => Value::Object(
            map.into_iter().map(|(k, v)| Ok((k, floats_from_bits(v)?))).collect::<Result<_>>()?,
        ),
        other => other,
    })
}

fn encode_state(state: &CheckpointState) -> Result<Vec<u8>> {
    Ok(serde_json::to_vec(&floats_to_bits(serde_json::to_value(state)?))?)
}

/// The state in `bytes`, or `None` when it was written in another format.
fn decode_state(bytes: &[u8]) -> Result<Option<CheckpointState>> {
    let raw: serde_json::Value = serde_json::from_slice(bytes)?;
    if raw.get("format").and_then(serde_json::Value::as_u64) != Some(STATE_FORMAT) {
        return Ok(None);
    }
    Ok(Some(serde_json::from_value(floats_from_bits(raw)?)?))
}

impl Trainer {
    /// Restores the checkpoint at `path`; false (and nothing changed) if it
    /// was written in an older format.
    pub(super) fn restore(&mut self, path: &Path) -> Result<bool> {
        let state_path = path.join(STATE_FILE);
        let bytes = std::fs::read(&state_path)
            .with_context(|| format!("reading {}", state_path.display()))?;
        let Some(state) =
            decode_state(&bytes).with_context(|| format!("parsing {}", state_path.display()))?
        else {
            eprintln!("checkpoint {} is of an older format; starting afresh", path.display());
            return Ok(false);
        };
        if state.config != self.cfg.resume_key() {
            bail!(
                "checkpoint {} was written with another configuration; remove it or restore that configuration",
                path.display()
            );
        }
        self.net.load(&path.join(WEIGHTS_FILE))?;
        let moments: BTreeMap<String, Tensor> = Tensor::read_safetensors(path.join(ADAM_FILE))
            .with_context(|| format!("reading {}", path.join(ADAM_FILE).display()))?
            .into_iter()
            .collect();
        tch::no_grad(|| -> Result<()> {
            for (name, (_, mo)) in self.params.iter_mut() {
                for (key, dst) in
                    [(format!("m.{name}"), &mut mo.m), (format!("v.{name}"), &mut mo.v)]
                {
                    let src =
                        moments.get(&key).with_context(|| format!("checkpoint lacks {key}"))?;
                    dst.f_copy_(&src.to_device(self.device))?;
                }
            }
            Ok(())
        })?;
        self.rng = state.rng.restore()?;
        self.step = state.step;
        self.records = state.records;
        self.records.truncate(state.step as usize);
        self.start = Start::Resumed { step: state.step, checkpoint: path.to_path_buf() };
        Ok(true)
    }

    /// Writes a checkpoint of the current state (no-op without a directory)
    /// and removes older ones. Written to a temporary folder and renamed,
    /// so a kill leaves either the old or the new checkpoint complete.
    pub fn checkpoint(&self) -> Result<Option<PathBuf>> {
        let Some(dir) = &self.checkpoint_dir else { return Ok(None) };
        std::fs::create_dir_all(dir)?;
        let final_path = dir.join(checkpoint_name(self.step));
        let tmp = dir.join(format!(".tmp-{}", checkpoint_name(self.step)));
        if tmp.exists() {
            std::fs::remove_dir_all(&tmp)?;
        }
        std::fs::create_dir_all(&tmp)?;
        self.net.save(&tmp.join(WEIGHTS_FILE))?;
        let mut named = Vec::new();
        for (name, (_, mo)) in &self.params {
            named.push((format!("m.{name}"), mo.m.shallow_clone()));
            named.push((format!("v.{name}"), mo.v.shallow_clone()));
        }
        Tensor::write_safetensors(&named, tmp.join(ADAM_FILE))?;
        let state = CheckpointState {
            format: STATE_FORMAT,
            step: self.step,
            config: self.cfg.resume_key(),
            rng: RngState::of(&self.rng),
            records: self.records.clone(),
        };
        std::fs::write(tmp.join(STATE_FILE), encode_state(&state)?)?;
        std::fs::write(tmp.join(CHECKSUMS_FILE), serde_json::to_vec(&checksums(&tmp)?)?)?;
        if final_path.exists() {
            std::fs::remove_dir_all(&final_path)?;
        }
        std::fs::rename(&tmp, &final_path)?;
        for e in std::fs::read_dir(dir)? {
            let e = e?;
            let name = e.file_name().to_string_lossy().into_owned();
            if name.starts_with("step-") && e.path() != final_path {
                std::fs::remove_dir_all(e.path())?;
            }
        }
        Ok(Some(final_path))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::loss::Comparison;
    use rand::RngCore;

    fn record(step: u64, x: [f64; 9]) -> StepRecord {
        StepRecord {
            step,
            comparison: Comparison::SingleObjectWithinScene,
            learning_rate: x[0],
            loss: x[1],
            match_loss: x[2],
            non_match_loss: x[3],
            masked_non_match_loss: x[4],
            background_non_match_loss: x[5],
            blind_non_match_loss: x[6],
            hard_negative_rate: x[7],
            num_matches: 12,
            num_non_matches: 34,
            seconds_network: x[8],
            seconds_other: 0.0,
        }
    }

    /// Random finite floats of every magnitude, and values written with 17
    /// significant digits (where a best-effort parser errs), come back with
    /// the same bits, in the records and in the configuration.
    #[test]
    fn state_round_trips_every_float_exactly() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut floats = vec![
            0.0,
            -0.0,
            1e-4,
            0.1 + 0.2,
            f64::MIN_POSITIVE,
            f64::MAX,
            5e-324,
            0.3010299956639812,
        ];
        while floats.len() < 4000 {
            let x = f64::from_bits(rng.next_u64());
            if x.is_finite() {
                floats.push(x);
            }
            floats.push(rng.next_u64() as f64 / u64::MAX as f64 * 3.0);
        }
        let records: Vec<StepRecord> = floats
            .chunks_exact(9)
            .enumerate()
            .map(|(i, c)| record(i as u64, c.try_into().unwrap()))
            .collect();
        let config = serde_json::json!({ "learning_rate": floats[3], "nested": [{ "margin": floats[9] }], "name": "f64_bits" });
        let state = CheckpointState {
            format: STATE_FORMAT,
            step: 7,
            config: config.clone(),
            rng: RngState::of(&rng),
            records: records.clone(),
        };
        let back = decode_state(&encode_state(&state).unwrap()).unwrap().expect("current format");
        assert_eq!(back.config, config);
        assert_eq!(back.records.len(), records.len());
        for (a, b) in records.iter().zip(&back.records) {
            let bits = |r: &StepRecord| {
                [
                    r.learning_rate,
                    r.loss,
                    r.match_loss,
                    r.non_match_loss,
                    r.masked_non_match_loss,
                    r.background_non_match_loss,
                    r.blind_non_match_loss,
                    r.hard_negative_rate,
                    r.seconds_network,
                ]
                .map(f64::to_bits)
            };
            assert_eq!(bits(a), bits(b), "step {}", a.step);
            assert_eq!(a.csv_row(), b.csv_row());
        }
        assert_eq!(back.rng.restore().unwrap().next_u64(), rng.clone().next_u64());
    }

    /// A checkpoint whose files are those its checksums name is found; one
    /// bit flipped, a file cut short or the checksums missing, the newest is
    /// discarded and the intact one before it found.
    #[test]
    fn a_damaged_checkpoint_is_discarded() {
        let dir = std::env::temp_dir().join(format!("don-learn-damage-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let make = |step: u64| {
            let p = dir.join(checkpoint_name(step));
            std::fs::create_dir_all(&p).unwrap();
            for (i, f) in [STATE_FILE, WEIGHTS_FILE, ADAM_FILE].iter().enumerate() {
                std::fs::write(p.join(f), vec![i as u8 + 1; 4096]).unwrap();
            }
            std::fs::write(
                p.join(CHECKSUMS_FILE),
                serde_json::to_vec(&checksums(&p).unwrap()).unwrap(),
            )
            .unwrap();
            p
        };
        make(4);
        for spoil in [0, 1, 2] {
            let p = make(8);
            assert_eq!(latest_checkpoint(&dir).unwrap().unwrap().0, 8);
            match spoil {
                0 => {
                    let mut b = std::fs::read(p.join(WEIGHTS_FILE)).unwrap();
                    b[1000] ^= 0x10;
                    std::fs::write(p.join(WEIGHTS_FILE), b).unwrap();
                }
                1 => std::fs::write(p.join(ADAM_FILE), vec![3u8; 100]).unwrap(),
                _ => std::fs::remove_file(p.join(CHECKSUMS_FILE)).unwrap(),
            }
            assert_eq!(
                latest_checkpoint(&dir).unwrap().unwrap().0,
                4,
                "damage {spoil} went unseen"
            );
            assert!(!p.exists(), "the damaged checkpoint is deleted");
        }
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_state_of_the_old_format_is_not_resumed() {
        let old =
            br#"{"step":4,"config":{},"rng":{"seed":[],"stream":0,"word_pos":"0"},"records":[]}"#;
        assert!(decode_state(old).unwrap().is_none());
    }
}
