//! The training loop: one image pair per step, comparison type drawn from a
//! declared mixture, augmentation, loss, Adam with step decay, checkpoints
//! that make an interrupted run resume where it left off.
//!
//! Determinism: one `ChaCha8Rng` seeded from `TrainConfig::seed` drives the
//! mixture draw, the sampler (it is handed the same generator) and the
//! augmentation, in that order each step; libtorch's generator is seeded
//! with the same seed before the network is built (no dropout, so training
//! draws nothing from it). A checkpoint stores the weights (and batch-norm
//! statistics), Adam's moments and step count, the generator's exact
//! position and the per-step records so far, so a resumed run continues on
//! the same sequence of pairs as an uninterrupted one.
//!
//! Adam is implemented here (PyTorch's `torch.optim.Adam` update with L2
//! weight decay added to the gradient, no AMSGrad) rather than through
//! libtorch's optimizer, whose moments tch cannot save.

use std::collections::BTreeMap;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

use crate::augment::{AugmentConfig, augment_pair};
use crate::image::RgbImage;
use crate::pairs::{PairSample, PairSampler};
use crate::loss::{Comparison, LossConfig, contrastive_loss};
use crate::network::{DenseObjectNet, NetworkConfig, PretrainedReport};

/// The libtorch device a declared [`Device`](don_vocab::Device) names:
/// `auto` is CUDA device 0 when `tch::Cuda::is_available()`, else the CPU;
/// `cuda` without a CUDA device is an error.
pub fn resolve_device(choice: don_vocab::Device) -> Result<Device> {
    match choice {
        don_vocab::Device::Auto => Ok(Device::cuda_if_available()),
        don_vocab::Device::Cpu => Ok(Device::Cpu),
        don_vocab::Device::Cuda if tch::Cuda::is_available() => Ok(Device::Cuda(0)),
        don_vocab::Device::Cuda => bail!("device = cuda, but libtorch finds no CUDA device"),
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MixtureEntry {
    pub comparison: Comparison,
    /// Relative probability (need not sum to 1 over the mixture).
    pub weight: f64,
}

/// Adam with L2 weight decay and step decay of the learning rate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OptimizerConfig {
    pub learning_rate: f64,
    pub weight_decay: f64,
    /// Multiply the learning rate by `lr_decay_gamma` every this many steps
    /// (0: never).
    pub lr_decay_every: u64,
    pub lr_decay_gamma: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
}

impl Default for OptimizerConfig {
    /// The paper's: lr 1e-4, weight decay 1e-4, ×0.9 every 250 steps.
    fn default() -> Self {
        OptimizerConfig {
            learning_rate: 1e-4,
            weight_decay: 1e-4,
            lr_decay_every: 250,
            lr_decay_gamma: 0.9,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }
}

impl OptimizerConfig {
    /// Learning rate used for the step with 0-based index `step`.
    pub fn learning_rate_at(&self, step: u64) -> f64 {
        if self.lr_decay_every == 0 {
            return self.learning_rate;
        }
        self.learning_rate * self.lr_decay_gamma.powi((step / self.lr_decay_every) as i32)
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    pub network: NetworkConfig,
    pub loss: LossConfig,
    pub augment: AugmentConfig,
    pub mixture: Vec<MixtureEntry>,
    pub optimizer: OptimizerConfig,
    /// Total optimizer steps (the paper: 3500).
    pub steps: u64,
    pub seed: u64,
    pub device: don_vocab::Device,
    /// Write a checkpoint after every this many steps and after the last
    /// one (0: only after the last one; nothing without a directory).
    pub checkpoint_every: u64,
    /// Local safetensors file with torchvision names; `None`: random
    /// initialisation.
    pub pretrained: Option<PathBuf>,
}

impl TrainConfig {
    /// The paper's settings (standard-SO, single object within scene).
    pub fn paper(network: NetworkConfig) -> Self {
        TrainConfig {
            network,
            loss: LossConfig::default(),
            augment: AugmentConfig::default(),
            mixture: vec![MixtureEntry { comparison: Comparison::SingleObjectWithinScene, weight: 1.0 }],
            optimizer: OptimizerConfig::default(),
            steps: 3500,
            seed: 0,
            device: don_vocab::Device::Auto,
            checkpoint_every: 250,
            pretrained: None,
        }
    }

    pub fn validate(&self) -> Result<()> {
        self.network.validate()?;
        if self.mixture.is_empty() {
            bail!("the comparison mixture is empty");
        }
        if self.mixture.iter().any(|m| !(m.weight.is_finite() && m.weight >= 0.0)) {
            bail!("mixture weights must be finite and non-negative");
        }
        if self.mixture.iter().map(|m| m.weight).sum::<f64>() <= 0.0 {
            bail!("mixture weights sum to zero");
        }
        let o = &self.optimizer;
        if !(o.learning_rate > 0.0 && o.weight_decay >= 0.0 && o.lr_decay_gamma > 0.0) {
            bail!("optimizer: need learning_rate > 0, weight_decay ≥ 0, lr_decay_gamma > 0");
        }
        Ok(())
    }

    /// The parts that must agree for a checkpoint to be resumed (all but
    /// `steps`, `checkpoint_every` and `device`).
    fn resume_key(&self) -> serde_json::Value {
        let mut c = self.clone();
        c.steps = 0;
        c.checkpoint_every = 0;
        c.device = don_vocab::Device::Auto;
        serde_json::to_value(c).expect("config serialises")
    }
}

/// Draws a comparison type with probability proportional to its weight.
pub fn draw_comparison<R: Rng>(mixture: &[MixtureEntry], rng: &mut R) -> Comparison {
    let total: f64 = mixture.iter().map(|m| m.weight).sum();
    let mut x = rng.random::<f64>() * total;
    for m in mixture {
        if x < m.weight {
            return m.comparison;
        }
        x -= m.weight;
    }
    mixture.iter().rev().find(|m| m.weight > 0.0).map(|m| m.comparison).expect("validated mixture")
}

/// What happened in one step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepRecord {
    /// 0-based step index.
    pub step: u64,
    pub comparison: Comparison,
    pub learning_rate: f64,
    pub loss: f64,
    pub match_loss: f64,
    pub non_match_loss: f64,
    pub masked_non_match_loss: f64,
    pub background_non_match_loss: f64,
    pub blind_non_match_loss: f64,
    pub hard_negative_rate: f64,
    pub num_matches: usize,
    pub num_non_matches: usize,
    /// Forward, backward and optimizer update.
    pub seconds_network: f64,
    /// The rest of the step: waiting for the pair (drawn and augmented
    /// ahead by [`Trainer::run`]'s loader, or now by [`Trainer::train_step`]),
    /// upload to the device, loss.
    pub seconds_other: f64,
}

impl StepRecord {
    /// Columns of [`StepRecord::csv_row`]. Timings are left out: a run's
    /// results must be the same bytes every time; see [`StepRecord::timing_summary`].
    pub const CSV_HEADER: &'static str = "step,comparison,learning_rate,loss,match_loss,non_match_loss,\
masked_non_match_loss,background_non_match_loss,blind_non_match_loss,hard_negative_rate,num_matches,\
num_non_matches";

    /// Mean seconds per step in the network and in everything else, and the latter's share.
    pub fn timing_summary(records: &[StepRecord]) -> (f64, f64, f64) {
        let n = records.len().max(1) as f64;
        let net = records.iter().map(|r| r.seconds_network).sum::<f64>() / n;
        let other = records.iter().map(|r| r.seconds_other).sum::<f64>() / n;
        (net, other, other / (net + other).max(1e-12))
    }

    pub fn csv_row(&self) -> String {
        format!(
            "{},{},{:e},{},{},{},{},{},{},{},{},{}",
            self.step,
            self.comparison.name(),
            self.learning_rate,
            self.loss,
            self.match_loss,
            self.non_match_loss,
            self.masked_non_match_loss,
            self.background_non_match_loss,
            self.blind_non_match_loss,
            self.hard_negative_rate,
            self.num_matches,
            self.num_non_matches
        )
    }
}

/// How the network's weights were obtained before the first step of this run.
#[derive(Debug, Clone, PartialEq)]
pub enum Start {
    /// Random initialisation (no pretrained file configured).
    Random,
    /// Fresh start from a pretrained file.
    Pretrained(PretrainedReport),
    /// Continued from a checkpoint after this many completed steps.
    Resumed { step: u64, checkpoint: PathBuf },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunEnd {
    /// All `steps` are done (and checkpointed when there is a directory).
    Finished,
    /// The step callback asked to stop.
    Stopped,
}

/// Adam's state for one variable.
struct Moments {
    m: Tensor,
    v: Tensor,
}

/// A training run in progress.
pub struct Trainer {
    cfg: TrainConfig,
    net: DenseObjectNet,
    device: Device,
    /// Trainable variables by name (sorted), and their Adam moments.
    params: BTreeMap<String, (Tensor, Moments)>,
    /// Completed steps.
    step: u64,
    rng: ChaCha8Rng,
    records: Vec<StepRecord>,
    checkpoint_dir: Option<PathBuf>,
    start: Start,
}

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
    /// Builds the network and either resumes from the latest checkpoint in
    /// `checkpoint_dir` (which must have been written with the same
    /// configuration, `steps`, `checkpoint_every` and `device` aside) or
    /// starts fresh: seeded random initialisation, then the pretrained file
    /// if one is configured.
    pub fn new(cfg: TrainConfig, checkpoint_dir: Option<&Path>) -> Result<Self> {
        cfg.validate()?;
        let device = resolve_device(cfg.device)?;
        tch::manual_seed(cfg.seed as i64);
        let net = DenseObjectNet::new(&cfg.network, device)?;
        let mut params = BTreeMap::new();
        for (name, t) in net.var_store().variables() {
            if t.requires_grad() {
                let moments = Moments { m: t.zeros_like(), v: t.zeros_like() };
                params.insert(name, (t, moments));
            }
        }
        let mut trainer = Trainer {
            rng: ChaCha8Rng::seed_from_u64(cfg.seed),
            net,
            cfg,
            device,
            params,
            step: 0,
            records: Vec::new(),
            checkpoint_dir: checkpoint_dir.map(Path::to_path_buf),
            start: Start::Random,
        };
        let latest = match checkpoint_dir {
            Some(d) => latest_checkpoint(d)?,
            None => None,
        };
        if let Some((_, path)) = latest {
            trainer.restore(&path)?;
        } else if let Some(p) = &trainer.cfg.pretrained {
            trainer.start = Start::Pretrained(trainer.net.load_pretrained(p)?);
        }
        Ok(trainer)
    }

    fn restore(&mut self, path: &Path) -> Result<()> {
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

    pub fn start(&self) -> &Start {
        &self.start
    }
    pub fn device(&self) -> Device {
        self.device
    }
    pub fn config(&self) -> &TrainConfig {
        &self.cfg
    }
    /// Completed steps.
    pub fn step(&self) -> u64 {
        self.step
    }
    /// One record per completed step, from step 0 (a resumed run includes
    /// the records of the run it continues).
    pub fn records(&self) -> &[StepRecord] {
        &self.records
    }
    pub fn net(&self) -> &DenseObjectNet {
        &self.net
    }
    pub fn into_net(self) -> DenseObjectNet {
        self.net
    }

    fn sync(&self) {
        if let Device::Cuda(i) = self.device {
            tch::Cuda::synchronize(i as i64);
        }
    }

    /// One optimizer step on one pair drawn now; returns its record.
    pub fn train_step(&mut self, sampler: &mut dyn PairSampler) -> Result<StepRecord> {
        let t0 = Instant::now();
        let (comparison, sample) = prepare(&self.cfg, sampler, &mut self.rng)?;
        self.step_on(comparison, sample, t0)
    }

    /// One optimizer step on a pair already drawn (`t0`: when the step
    /// began waiting for it).
    fn step_on(&mut self, comparison: Comparison, sample: PairSample, t0: Instant) -> Result<StepRecord> {
        let step = self.step;
        let lr = self.cfg.optimizer.learning_rate_at(step);
        let a = sample.image_a.to_tensor(self.device);
        let b = sample.image_b.to_tensor(self.device);
        self.sync();
        let t1 = Instant::now();
        let (da, db) = if a.size() == b.size() {
            let out = self.net.forward_t(&Tensor::stack(&[a, b], 0), true);
            (out.get(0), out.get(1))
        } else {
            (self.net.forward_t(&a.unsqueeze(0), true).get(0), self.net.forward_t(&b.unsqueeze(0), true).get(0))
        };
        self.sync();
        let t2 = Instant::now();
        let parts = contrastive_loss(&da, &db, &sample.correspondences, comparison, &self.cfg.loss)?;
        let loss = parts.total.double_value(&[]);
        if !loss.is_finite() {
            bail!("step {step}: loss is {loss}");
        }
        let t3 = Instant::now();
        for (p, _) in self.params.values_mut() {
            p.zero_grad();
        }
        parts.total.backward();
        self.adam_update(lr);
        self.sync();
        let t4 = Instant::now();
        let secs = |x: Instant, y: Instant| (y - x).as_secs_f64();
        let record = StepRecord {
            step,
            comparison,
            learning_rate: lr,
            loss,
            match_loss: parts.match_loss,
            non_match_loss: parts.non_match_loss,
            masked_non_match_loss: parts.masked_non_match_loss,
            background_non_match_loss: parts.background_non_match_loss,
            blind_non_match_loss: parts.blind_non_match_loss,
            hard_negative_rate: parts.hard_negative_rate,
            num_matches: parts.num_matches,
            num_non_matches: parts.num_non_matches,
            seconds_network: secs(t1, t2) + secs(t3, t4),
            seconds_other: secs(t0, t1) + secs(t2, t3),
        };
        self.step += 1;
        self.records.push(record.clone());
        Ok(record)
    }

    /// PyTorch's Adam: g ← ∇ + λθ; m ← β₁m + (1−β₁)g; v ← β₂v + (1−β₂)g²;
    /// θ ← θ − lr/(1−β₁ᵗ) · m / (√v/√(1−β₂ᵗ) + ε). Variables without a
    /// gradient are left alone.
    fn adam_update(&mut self, lr: f64) {
        let o = &self.cfg.optimizer;
        let t = (self.step + 1) as i32;
        let bc1 = 1.0 - o.beta1.powi(t);
        let bc2 = 1.0 - o.beta2.powi(t);
        tch::no_grad(|| {
            for (p, mo) in self.params.values_mut() {
                let g = p.grad();
                if !g.defined() {
                    continue;
                }
                let g = if o.weight_decay != 0.0 { &g + &*p * o.weight_decay } else { g };
                mo.m *= o.beta1;
                mo.m += &g * (1.0 - o.beta1);
                mo.v *= o.beta2;
                mo.v += g.square() * (1.0 - o.beta2);
                let denom = mo.v.sqrt() / bc2.sqrt() + o.eps;
                *p -= (&mo.m / denom) * (lr / bc1);
            }
        });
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

    /// Trains until `steps` steps are done or `on_step` breaks. Checkpoints
    /// after every `checkpoint_every` steps and after the last one.
    ///
    /// A loader thread draws and augments the pairs of the coming steps in
    /// order, one step ahead of the network, from its own copy of the
    /// generator; each step adopts the generator state its pair left. The
    /// pairs, and the state a checkpoint saves, are therefore those of
    /// drawing each step's pair in turn: only the waiting overlaps.
    pub fn run(
        &mut self,
        sampler: &mut (dyn PairSampler + Send),
        on_step: &mut dyn FnMut(&StepRecord) -> ControlFlow<()>,
    ) -> Result<RunEnd> {
        let remaining = self.cfg.steps.saturating_sub(self.step);
        if remaining == 0 {
            return Ok(RunEnd::Finished);
        }
        let (cfg, mut rng) = (self.cfg.clone(), self.rng.clone());
        std::thread::scope(|scope| {
            // Rendezvous: the loader hands over a pair when the network asks,
            // then draws the next one while the network works.
            let (tx, rx) = std::sync::mpsc::sync_channel::<Result<(Comparison, PairSample, ChaCha8Rng)>>(0);
            scope.spawn(move || {
                for _ in 0..remaining {
                    let drawn = prepare(&cfg, sampler, &mut rng).map(|(c, s)| (c, s, rng.clone()));
                    let failed = drawn.is_err();
                    if tx.send(drawn).is_err() || failed {
                        break;
                    }
                }
            });
            let end = (|| {
                while self.step < self.cfg.steps {
                    let t0 = Instant::now();
                    let (comparison, sample, rng) = rx.recv().context("the pair loader stopped")??;
                    self.rng = rng;
                    let record = self.step_on(comparison, sample, t0)?;
                    let every = self.cfg.checkpoint_every;
                    if self.step == self.cfg.steps || (every > 0 && self.step.is_multiple_of(every)) {
                        self.checkpoint()?;
                    }
                    if on_step(&record).is_break() {
                        return Ok(RunEnd::Stopped);
                    }
                }
                Ok(RunEnd::Finished)
            })();
            // Dropping the receiver ends a loader that is still ahead.
            drop(rx);
            end
        })
    }
}

/// Draws a step's comparison type and pair and augments it, all from `rng`.
fn prepare(cfg: &TrainConfig, sampler: &mut dyn PairSampler, rng: &mut ChaCha8Rng) -> Result<(Comparison, PairSample)> {
    let comparison = draw_comparison(&cfg.mixture, rng);
    let mut sample = sampler.sample(comparison, rng).context("sampling a pair")?;
    augment_pair(&mut sample, &cfg.augment, rng);
    Ok((comparison, sample))
}

/// Mean descriptor distances of one pair, network in evaluation mode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PairDistances {
    /// Mean ‖f(A)(u_a) − f(B)(u_b)‖ over the matches.
    pub match_distance: f64,
    /// Mean over masked, background and blind non-matches.
    pub non_match_distance: f64,
}

fn mean_distance(fa: &Tensor, fb: &Tensor, a: &[i64], b: &[i64]) -> (f64, usize) {
    if a.is_empty() {
        return (0.0, 0);
    }
    let ia = Tensor::from_slice(a).to_device(fa.device());
    let ib = Tensor::from_slice(b).to_device(fb.device());
    let d = (fa.index_select(1, &ia) - fb.index_select(1, &ib)).square().sum_dim_intlist([0i64].as_slice(), false, Kind::Float).sqrt();
    (d.sum(Kind::Double).double_value(&[]), a.len())
}

/// Descriptor images `[D, H, W]` of one image, evaluation mode, no graph.
pub fn descriptors(net: &DenseObjectNet, image: &RgbImage) -> Tensor {
    tch::no_grad(|| net.forward_t(&image.to_tensor(net.device()).unsqueeze(0), false).get(0))
}

pub fn pair_distances(net: &DenseObjectNet, sample: &PairSample) -> PairDistances {
    let flat = |d: Tensor| {
        let s = d.size();
        d.reshape([s[0], s[1] * s[2]])
    };
    let fa = flat(descriptors(net, &sample.image_a));
    let fb = flat(descriptors(net, &sample.image_b));
    let c = &sample.correspondences;
    let (sm, nm) = mean_distance(&fa, &fb, &c.matches.a_per_pair(), &c.matches.b);
    let mut sn = 0.0;
    let mut nn = 0;
    for p in [&c.masked_non_matches, &c.background_non_matches, &c.blind_non_matches] {
        let (s, n) = mean_distance(&fa, &fb, &p.a_per_pair(), &p.b);
        sn += s;
        nn += n;
    }
    PairDistances {
        match_distance: if nm == 0 { 0.0 } else { sm / nm as f64 },
        non_match_distance: if nn == 0 { 0.0 } else { sn / nn as f64 },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::network::Backbone;
    use crate::synthetic::ShiftedTextureSampler;

    fn tiny_config(steps: u64) -> TrainConfig {
        let network = NetworkConfig::paper(3).with_backbone(Backbone::SmallFcn { width: 8 });
        let mut cfg = TrainConfig::paper(network);
        cfg.steps = steps;
        cfg.device = don_vocab::Device::Cpu;
        cfg.seed = 7;
        cfg.optimizer.learning_rate = 1e-3;
        cfg.optimizer.lr_decay_every = 50;
        cfg.checkpoint_every = 4;
        cfg
    }

    fn sampler() -> ShiftedTextureSampler {
        ShiftedTextureSampler::new(64, 48, 4, 11).with_counts(300, 20)
    }

    fn ratio(net: &DenseObjectNet, held_out: &[PairSample]) -> f64 {
        let (mut m, mut n) = (0.0, 0.0);
        for s in held_out {
            let d = pair_distances(net, s);
            m += d.match_distance;
            n += d.non_match_distance;
        }
        m / n
    }

    #[test]
    fn short_training_lowers_held_out_match_distance_relative_to_non_matches() {
        let _torch = crate::test_threads();
        const STEPS: u64 = 800;
        let mut cfg = tiny_config(STEPS);
        cfg.augment.rotate_180 = false;
        let mut s = sampler();
        let mut hold_rng = ChaCha8Rng::seed_from_u64(999);
        let held_out: Vec<PairSample> =
            (0..6).map(|_| s.sample(Comparison::SingleObjectWithinScene, &mut hold_rng).unwrap()).collect();
        let mut trainer = Trainer::new(cfg, None).unwrap();
        assert_eq!(trainer.start(), &Start::Random);
        let before = ratio(trainer.net(), &held_out);
        assert_eq!(trainer.run(&mut s, &mut |_| ControlFlow::Continue(())).unwrap(), RunEnd::Finished);
        let after = ratio(trainer.net(), &held_out);
        let r = trainer.records();
        assert_eq!(r.len(), STEPS as usize);
        let first: f64 = r[..10].iter().map(|x| x.loss).sum::<f64>() / 10.0;
        let last: f64 = r[r.len() - 10..].iter().map(|x| x.loss).sum::<f64>() / 10.0;
        let net_s: f64 = r.iter().map(|x| x.seconds_network).sum();
        let other_s: f64 = r.iter().map(|x| x.seconds_other).sum();
        eprintln!(
            "match/non-match distance ratio {before:.3} -> {after:.3}; loss {first:.4} -> {last:.4}; \
             {net_s:.2} s network, {other_s:.2} s other"
        );
        assert!(after < 0.5 * before, "ratio {before} -> {after}");
        assert!(last < first);
        assert!(r.iter().all(|x| x.hard_negative_rate >= 0.0 && x.hard_negative_rate <= 1.0));
        let last_lr = 1e-3 * 0.9f64.powi(((STEPS - 1) / 50) as i32);
        assert!((r[r.len() - 1].learning_rate - last_lr).abs() < 1e-12);
    }

    #[test]
    fn interrupted_run_resumes_from_its_checkpoint() {
        let _torch = crate::test_threads();
        let dir = std::env::temp_dir().join(format!("don-learn-resume-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut cfg = tiny_config(10);
        cfg.mixture = vec![
            MixtureEntry { comparison: Comparison::SingleObjectWithinScene, weight: 0.75 },
            MixtureEntry { comparison: Comparison::DifferentObject, weight: 0.25 },
        ];
        // Uninterrupted reference run, no checkpoints.
        let mut reference = Trainer::new(cfg.clone(), None).unwrap();
        reference.run(&mut sampler(), &mut |_| ControlFlow::Continue(())).unwrap();

        // Run "killed" after 7 steps: last checkpoint is at step 4.
        let mut first = Trainer::new(cfg.clone(), Some(&dir)).unwrap();
        let end = first.run(&mut sampler(), &mut |r| if r.step == 6 { ControlFlow::Break(()) } else { ControlFlow::Continue(()) });
        assert_eq!(end.unwrap(), RunEnd::Stopped);
        assert_eq!(first.step(), 7);
        drop(first);
        assert_eq!(latest_checkpoint(&dir).unwrap().unwrap().0, 4);

        let mut second = Trainer::new(cfg.clone(), Some(&dir)).unwrap();
        assert!(matches!(second.start(), Start::Resumed { step: 4, .. }));
        let mut seen = Vec::new();
        let end = second.run(&mut sampler(), &mut |r| {
            seen.push(r.step);
            ControlFlow::Continue(())
        });
        assert_eq!(end.unwrap(), RunEnd::Finished);
        assert_eq!(seen, (4..10).collect::<Vec<_>>());
        assert_eq!(second.step(), 10);
        assert_eq!(latest_checkpoint(&dir).unwrap().unwrap().0, 10);
        // Same pairs, same losses, (nearly) the same weights as the
        // uninterrupted run.
        let (ra, rb) = (reference.records(), second.records());
        assert_eq!(ra.len(), rb.len());
        for (x, y) in ra.iter().zip(rb) {
            assert_eq!((x.step, x.comparison, x.num_matches), (y.step, y.comparison, y.num_matches));
            assert!((x.loss - y.loss).abs() <= 1e-4 * x.loss.abs().max(1e-3), "{} vs {}", x.loss, y.loss);
        }
        assert!(ra.iter().any(|r| r.comparison == Comparison::DifferentObject));
        let va = reference.net().var_store().variables();
        let vb = second.net().var_store().variables();
        for (name, t) in &va {
            let diff = (t - &vb[name]).abs().max().double_value(&[]);
            assert!(diff < 1e-4, "{name} differs by {diff}");
        }
        // A run finished long ago resumes to "finished" without training.
        let mut third = Trainer::new(cfg.clone(), Some(&dir)).unwrap();
        assert_eq!(third.run(&mut sampler(), &mut |_| panic!("no step expected")).unwrap(), RunEnd::Finished);
        // Another configuration refuses to resume.
        let mut other = cfg.clone();
        other.loss.hard_negative_scaling = false;
        assert!(Trainer::new(other, Some(&dir)).is_err());
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn mixture_draw_follows_weights_and_seed() {
        let mix = [
            MixtureEntry { comparison: Comparison::SingleObjectWithinScene, weight: 3.0 },
            MixtureEntry { comparison: Comparison::DifferentObject, weight: 1.0 },
            MixtureEntry { comparison: Comparison::SyntheticMultiObject, weight: 0.0 },
        ];
        let draw = |seed| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            (0..4000).map(|_| draw_comparison(&mix, &mut rng)).collect::<Vec<_>>()
        };
        let a = draw(5);
        assert_eq!(a, draw(5));
        let n_diff = a.iter().filter(|&&c| c == Comparison::DifferentObject).count();
        assert!((n_diff as f64 / 4000.0 - 0.25).abs() < 0.03, "{n_diff}");
        assert!(!a.contains(&Comparison::SyntheticMultiObject));
    }

    #[test]
    fn learning_rate_decays_stepwise() {
        let o = OptimizerConfig::default();
        assert_eq!(o.learning_rate_at(0), 1e-4);
        assert_eq!(o.learning_rate_at(249), 1e-4);
        assert!((o.learning_rate_at(250) - 0.9e-4).abs() < 1e-15);
        assert!((o.learning_rate_at(3499) - 1e-4 * 0.9f64.powi(13)).abs() < 1e-15);
    }

    #[test]
    fn adam_matches_the_closed_form_first_steps() {
        let _torch = crate::test_threads();
        // On f(θ) = ½θ², grad = θ; PyTorch's first Adam step moves θ by
        // lr·sign(g) (bias correction makes m̂/√v̂ = g/|g|), plus weight decay in g.
        let network = NetworkConfig::paper(1).with_backbone(Backbone::SmallFcn { width: 1 });
        let mut cfg = TrainConfig::paper(network);
        cfg.device = don_vocab::Device::Cpu;
        cfg.optimizer.weight_decay = 0.0;
        let mut t = Trainer::new(cfg, None).unwrap();
        let name = "layers.0.conv.weight".to_string();
        let before = t.params[&name].0.detach().copy();
        assert!(before.abs().min().double_value(&[]) > 0.0);
        let p = t.params[&name].0.shallow_clone();
        let loss = (&p * &p).sum(Kind::Float) * 0.5;
        loss.backward();
        t.adam_update(0.01);
        let after = t.params[&name].0.detach();
        let expected = &before - before.sign() * 0.01;
        let diff = (after - expected).abs().max().double_value(&[]);
        assert!(diff < 1e-6, "{diff}");
    }
}
