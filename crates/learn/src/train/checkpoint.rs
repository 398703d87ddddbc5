//! Checkpoints: weights, Adam's moments, the generator's exact position
//! and the records so far, written atomically; resuming refuses another
//! configuration.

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

#[derive(Serialize, Deserialize)]
struct RngState {
    seed: Vec<u8>,
    stream: u64,
    /// u128 as decimal text.
    word_pos: String,
}

impl RngState {
    fn of(rng: &ChaCha8Rng) -> Self {
        RngState { seed: rng.get_seed().to_vec(), stream: rng.get_stream(), word_pos: rng.get_word_pos().to_string() }
    }
    fn restore(&self) -> Result<ChaCha8Rng> {
        let seed: [u8; 32] = self.seed.as_slice().try_into().context("rng seed must be 32 bytes")?;
        let mut rng = ChaCha8Rng::from_seed(seed);
        rng.set_stream(self.stream);
        rng.set_word_pos(self.word_pos.parse().context("rng word_pos")?);
        Ok(rng)
    }
}

#[derive(Serialize, Deserialize)]
struct CheckpointState {
    step: u64,
    config: serde_json::Value,
    rng: RngState,
    records: Vec<StepRecord>,
}

fn checkpoint_name(step: u64) -> String {
    format!("step-{step:08}")
}

/// The complete checkpoint with the most steps in `dir`, if any.
pub fn latest_checkpoint(dir: &Path) -> Result<Option<(u64, PathBuf)>> {
    if !dir.exists() {
        return Ok(None);
    }
    let mut best = None;
    for e in std::fs::read_dir(dir).with_context(|| format!("listing {}", dir.display()))? {
        let e = e?;
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(n) = name.strip_prefix("step-").and_then(|s| s.parse::<u64>().ok()) else { continue };
        if e.path().join(STATE_FILE).is_file() && best.as_ref().is_none_or(|(b, _)| n > *b) {
            best = Some((n, e.path()));
        }
    }
    Ok(best)
}

impl Trainer {
    pub(super) fn restore(&mut self, path: &Path) -> Result<()> {
        let text = std::fs::read_to_string(path.join(STATE_FILE))?;
        let state: CheckpointState =
            serde_json::from_str(&text).with_context(|| format!("parsing {}", path.join(STATE_FILE).display()))?;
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
                for (key, dst) in [(format!("m.{name}"), &mut mo.m), (format!("v.{name}"), &mut mo.v)] {
                    let src = moments.get(&key).with_context(|| format!("checkpoint lacks {key}"))?;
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
        Ok(())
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
            step: self.step,
            config: self.cfg.resume_key(),
            rng: RngState::of(&self.rng),
            records: self.records.clone(),
        };
        std::fs::write(tmp.join(STATE_FILE), serde_json::to_vec(&state)?)?;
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
