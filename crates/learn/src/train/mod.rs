//! The training loop: `pairs_per_step` image pairs per step (one forward
//! pass over all their images), comparison type drawn from a declared
//! mixture, augmentation, loss (the mean of the pairs' losses), Adam with
//! step decay, checkpoints that make an interrupted run resume where it
//! left off.
//!
//! Determinism: one `ChaCha8Rng` seeded from `TrainConfig::seed` drives the
//! mixture draw, then for each pair of the step the sampler (it is handed
//! the same generator) and the augmentation, in that order; libtorch's generator is seeded
//! with the same seed before the network is built (no dropout, so training
//! draws nothing from it). A checkpoint stores the weights (and batch-norm
//! statistics), Adam's moments and step count, the generator's exact
//! position and the per-step records so far, so a resumed run continues on
//! the same sequence of pairs as an uninterrupted one.
//!
//! Adam is implemented here (PyTorch's `torch.optim.Adam` update with L2
//! weight decay added to the gradient, no AMSGrad) rather than through
//! libtorch's optimizer, whose moments tch cannot save.

//!
//! By job: `config` (what a run is), `checkpoint` (saving and resuming),
//! `adam` (the optimiser); the loop is here.

mod adam;
mod checkpoint;
mod config;

use adam::Moments;
pub use checkpoint::latest_checkpoint;
pub use config::{MixtureEntry, OptimizerConfig, TrainConfig, draw_comparison, resolve_device};

use std::collections::BTreeMap;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use don_geometry::image::RgbImage;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

use crate::augment::augment_pair;
use crate::image::to_tensor;
use crate::loss::{Comparison, LossParts, contrastive_loss};
use crate::network::{DenseObjectNet, PretrainedReport};
use crate::pairs::{PairSample, PairSampler};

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
    /// Fresh start from another training's model of the same network (every tensor).
    Initialised(PathBuf),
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
    /// The other copies of the network when `replicas` > 1 (`self.net` is the first).
    replicas: Vec<Replica>,
}

/// A copy of the network that trains its share of a step's pairs on its own
/// thread; the first copy's weights and running statistics are its at every
/// step's end.
struct Replica {
    net: DenseObjectNet,
    /// Its trainable variables by name, whose gradients the first copy's sum.
    params: BTreeMap<String, Tensor>,
}

/// The run's network as configured: shape, precision, memory format.
fn network(cfg: &TrainConfig, device: Device) -> Result<DenseObjectNet> {
    let mut net = DenseObjectNet::new(&cfg.network, device)?;
    net.set_precision(cfg.precision);
    net.set_channels_last(cfg.channels_last);
    Ok(net)
}

/// A network's trainable variables, by name.
fn trainable(net: &DenseObjectNet) -> BTreeMap<String, Tensor> {
    net.var_store().variables().into_iter().filter(|(_, t)| t.requires_grad()).collect()
}

/// A network's batch-norm running statistics (its floating-point variables
/// without a gradient), by name.
fn running_statistics(net: &DenseObjectNet) -> BTreeMap<String, Tensor> {
    let vars = net.var_store().variables();
    vars.into_iter().filter(|(_, t)| !t.requires_grad() && t.is_floating_point()).collect()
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
        let net = network(&cfg, device)?;
        let params = trainable(&net)
            .into_iter()
            .map(|(name, t)| {
                let moments = Moments { m: t.zeros_like(), v: t.zeros_like() };
                (name, (t, moments))
            })
            .collect();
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
            replicas: Vec::new(),
        };
        let latest = match checkpoint_dir {
            Some(d) => latest_checkpoint(d)?,
            None => None,
        };
        let resumed = match latest {
            Some((_, path)) => trainer.restore(&path)?,
            None => false,
        };
        if !resumed && let Some(p) = &trainer.cfg.init_weights {
            trainer.net.load(p)?;
            trainer.start = Start::Initialised(p.clone());
        } else if !resumed && let Some(p) = &trainer.cfg.pretrained {
            trainer.start = Start::Pretrained(trainer.net.load_pretrained(p)?);
        }
        for _ in 1..trainer.cfg.replicas {
            let mut net = network(&trainer.cfg, device)?;
            net.var_store_mut().copy(trainer.net.var_store())?;
            let params = trainable(&net);
            trainer.replicas.push(Replica { net, params });
        }
        Ok(trainer)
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

    /// One optimizer step on the pairs drawn now; returns its record.
    pub fn train_step(&mut self, sampler: &mut dyn PairSampler) -> Result<StepRecord> {
        let t0 = Instant::now();
        let (comparison, samples) = prepare(&self.cfg, sampler, &mut self.rng)?;
        self.step_on(comparison, samples, t0)
    }

    /// One optimizer step on pairs already drawn (`t0`: when the step
    /// began waiting for them).
    fn step_on(
        &mut self,
        comparison: Comparison,
        samples: Vec<PairSample>,
        t0: Instant,
    ) -> Result<StepRecord> {
        let step = self.step;
        let lr = self.cfg.optimizer.learning_rate_at(step);
        let (parts, loss, seconds_network, seconds_other) = if self.replicas.is_empty() {
            self.one_network(comparison, &samples, t0)?
        } else {
            self.replicated(comparison, &samples, t0)?
        };
        let t3 = Instant::now();
        self.adam_update(lr);
        if !self.replicas.is_empty() {
            self.share_weights()?;
        }
        self.sync();
        let seconds_network = seconds_network + t3.elapsed().as_secs_f64();
        let n = parts.len() as f64;
        let mean = |f: fn(&crate::loss::LossParts) -> f64| parts.iter().map(f).sum::<f64>() / n;
        let record = StepRecord {
            step,
            comparison,
            learning_rate: lr,
            loss,
            match_loss: mean(|p| p.match_loss),
            non_match_loss: mean(|p| p.non_match_loss),
            masked_non_match_loss: mean(|p| p.masked_non_match_loss),
            background_non_match_loss: mean(|p| p.background_non_match_loss),
            blind_non_match_loss: mean(|p| p.blind_non_match_loss),
            hard_negative_rate: mean(|p| p.hard_negative_rate),
            num_matches: parts.iter().map(|p| p.num_matches).sum(),
            num_non_matches: parts.iter().map(|p| p.num_non_matches).sum(),
            seconds_network,
            seconds_other,
        };
        self.step += 1;
        self.records.push(record.clone());
        Ok(record)
    }

    /// The step's loss and gradients through the one network: its parts, the
    /// loss's value, and the seconds of network and of the rest so far.
    fn one_network(
        &mut self,
        comparison: Comparison,
        samples: &[PairSample],
        t0: Instant,
    ) -> Result<(Vec<LossParts>, f64, f64, f64)> {
        let images: Vec<Tensor> = samples
            .iter()
            .flat_map(|s| [to_tensor(&s.image_a, self.device), to_tensor(&s.image_b, self.device)])
            .collect();
        self.sync();
        let t1 = Instant::now();
        let descriptors = forward_pairs(&self.net, &images);
        self.sync();
        let t2 = Instant::now();
        let parts = pair_losses(&descriptors, samples, comparison, &self.cfg)?;
        // The mean of the pairs' losses; one pair's is used as it is, so a
        // step of one pair computes exactly what it did before batches.
        let n = parts.len() as f64;
        let total = match parts.as_slice() {
            [one] => one.total.shallow_clone(),
            many => {
                Tensor::stack(&many.iter().map(|p| p.total.shallow_clone()).collect::<Vec<_>>(), 0)
                    .sum(Kind::Float)
                    / n
            }
        };
        let loss = total.double_value(&[]);
        if !loss.is_finite() {
            bail!("step {}: loss is {loss}", self.step);
        }
        let t3 = Instant::now();
        for (p, _) in self.params.values_mut() {
            p.zero_grad();
        }
        total.backward();
        let secs = |x: Instant, y: Instant| (y - x).as_secs_f64();
        Ok((parts, loss, secs(t1, t2) + t3.elapsed().as_secs_f64(), secs(t0, t1) + secs(t2, t3)))
    }

    /// The step's loss and gradients through every copy at once, each on its
    /// own thread with its share of libtorch's threads and its share of the
    /// pairs (in order), its loss the sum of its pairs' over all the step's
    /// pairs; the first copy's gradients are then the sum of all copies'
    /// (added in copy order), the gradient of the mean. Upload and loss are
    /// inside the threads, so counted as network.
    fn replicated(
        &mut self,
        comparison: Comparison,
        samples: &[PairSample],
        t0: Instant,
    ) -> Result<(Vec<LossParts>, f64, f64, f64)> {
        let t1 = Instant::now();
        let copies = 1 + self.replicas.len();
        let threads = (tch::get_num_threads() / copies as i32).max(1);
        let (cfg, device, n) = (&self.cfg, self.device, samples.len() as f64);
        for (p, _) in self.params.values_mut() {
            p.zero_grad();
        }
        for p in self.replicas.iter_mut().flat_map(|r| r.params.values_mut()) {
            p.zero_grad();
        }
        // Each copy is one thread's alone (`&mut`: a tensor is not to be shared).
        let nets =
            std::iter::once(&mut self.net).chain(self.replicas.iter_mut().map(|r| &mut r.net));
        let shares = samples.chunks(samples.len() / copies);
        let results: Vec<Result<(Vec<LossParts>, f64)>> = std::thread::scope(|scope| {
            let running: Vec<_> = nets
                .zip(shares)
                .map(|(net, share)| {
                    scope.spawn(move || {
                        // OpenMP's thread count is the calling thread's own.
                        tch::set_num_threads(threads);
                        let images: Vec<Tensor> = share
                            .iter()
                            .flat_map(|s| {
                                [to_tensor(&s.image_a, device), to_tensor(&s.image_b, device)]
                            })
                            .collect();
                        let descriptors = forward_pairs(net, &images);
                        let parts = pair_losses(&descriptors, share, comparison, cfg)?;
                        let totals: Vec<Tensor> =
                            parts.iter().map(|p| p.total.shallow_clone()).collect();
                        let total = Tensor::stack(&totals, 0).sum(Kind::Float) / n;
                        let value = total.double_value(&[]);
                        total.backward();
                        Ok((parts, value))
                    })
                })
                .collect();
            running.into_iter().map(|h| h.join().expect("a copy's thread panicked")).collect()
        });
        let (mut parts, mut loss) = (Vec::new(), 0.0);
        for r in results {
            let (p, value) = r?;
            parts.extend(p);
            loss += value;
        }
        if !loss.is_finite() {
            bail!("step {}: loss is {loss}", self.step);
        }
        tch::no_grad(|| {
            for (name, (p, _)) in &self.params {
                let mut g = p.grad();
                for other in self.replicas.iter().map(|r| r.params[name].grad()) {
                    if g.defined() && other.defined() {
                        g += other;
                    }
                }
            }
        });
        Ok((parts, loss, t1.elapsed().as_secs_f64(), (t1 - t0).as_secs_f64()))
    }

    /// After the Adam step: the running statistics become the copies' mean
    /// (summed in copy order), and every copy takes the first's variables.
    fn share_weights(&mut self) -> Result<()> {
        let copies = (1 + self.replicas.len()) as f64;
        let others: Vec<_> = self.replicas.iter().map(|r| running_statistics(&r.net)).collect();
        tch::no_grad(|| {
            for (name, mut mine) in running_statistics(&self.net) {
                for other in &others {
                    mine += &other[&name];
                }
                mine /= copies;
            }
        });
        for r in &mut self.replicas {
            r.net.var_store_mut().copy(self.net.var_store())?;
        }
        Ok(())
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
            let (tx, rx) = std::sync::mpsc::sync_channel::<
                Result<(Comparison, Vec<PairSample>, ChaCha8Rng)>,
            >(0);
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
                    let (comparison, samples, rng) =
                        rx.recv().context("the pair loader stopped")??;
                    self.rng = rng;
                    let record = self.step_on(comparison, samples, t0)?;
                    let every = self.cfg.checkpoint_every;
                    if self.step == self.cfg.steps || (every > 0 && self.step.is_multiple_of(every))
                    {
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

/// Descriptors of `images` (A and B of each pair, in turn), `(d_a, d_b)`
/// per pair: one forward pass when the images share a size, else one per image.
fn forward_pairs(net: &DenseObjectNet, images: &[Tensor]) -> Vec<(Tensor, Tensor)> {
    let size = images[0].size();
    let out: Vec<Tensor> = if images.iter().all(|t| t.size() == size) {
        let out = net.forward_t(&Tensor::stack(images, 0), true);
        (0..images.len() as i64).map(|i| out.get(i)).collect()
    } else {
        images.iter().map(|t| net.forward_t(&t.unsqueeze(0), true).get(0)).collect()
    };
    let mut out = out.into_iter();
    std::iter::from_fn(|| Some((out.next()?, out.next()?))).collect()
}

/// Each pair's loss, through the fused loss or libtorch's ops.
fn pair_losses(
    descriptors: &[(Tensor, Tensor)],
    samples: &[PairSample],
    comparison: Comparison,
    cfg: &TrainConfig,
) -> Result<Vec<LossParts>> {
    if cfg.fused_loss {
        let pairs: Vec<_> = descriptors
            .iter()
            .zip(samples)
            .map(|((da, db), s)| (da, db, &s.correspondences))
            .collect();
        crate::fused_loss::contrastive_losses_fused(&pairs, comparison, &cfg.loss)
    } else {
        descriptors
            .iter()
            .zip(samples)
            .map(|((da, db), s)| {
                contrastive_loss(da, db, &s.correspondences, comparison, &cfg.loss)
            })
            .collect()
    }
}

/// Draws a step's comparison type, then each of its pairs and their
/// augmentation in turn, all from `rng`.
fn prepare(
    cfg: &TrainConfig,
    sampler: &mut dyn PairSampler,
    rng: &mut ChaCha8Rng,
) -> Result<(Comparison, Vec<PairSample>)> {
    let comparison = draw_comparison(&cfg.mixture, rng);
    let mut samples = Vec::with_capacity(cfg.pairs_per_step as usize);
    for _ in 0..cfg.pairs_per_step {
        let mut sample = sampler.sample(comparison, rng).context("sampling a pair")?;
        augment_pair(&mut sample, &cfg.augment, rng);
        samples.push(sample);
    }
    Ok((comparison, samples))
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
    let d = (fa.index_select(1, &ia) - fb.index_select(1, &ib))
        .square()
        .sum_dim_intlist([0i64].as_slice(), false, Kind::Float)
        .sqrt();
    (d.sum(Kind::Double).double_value(&[]), a.len())
}

/// Descriptor images `[D, H, W]` of one image, evaluation mode, no graph.
pub fn descriptors(net: &DenseObjectNet, image: &RgbImage) -> Tensor {
    tch::no_grad(|| net.forward_t(&to_tensor(image, net.device()).unsqueeze(0), false).get(0))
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
    use crate::network::{Backbone, NetworkConfig, Precision};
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
        let held_out: Vec<PairSample> = (0..6)
            .map(|_| s.sample(Comparison::SingleObjectWithinScene, &mut hold_rng).unwrap())
            .collect();
        let mut trainer = Trainer::new(cfg, None).unwrap();
        assert_eq!(trainer.start(), &Start::Random);
        let before = ratio(trainer.net(), &held_out);
        assert_eq!(
            trainer.run(&mut s, &mut |_| ControlFlow::Continue(())).unwrap(),
            RunEnd::Finished
        );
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

    /// A training started from another's saved model (a pretraining) begins with exactly its
    /// weights, whatever its own seed would have drawn; a model of another network is refused.
    #[test]
    fn a_run_started_from_a_saved_model_begins_with_its_weights() {
        let _torch = crate::test_threads();
        let dir = std::env::temp_dir().join(format!("don-learn-init-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let model = dir.join("model.safetensors");
        let mut pretraining = Trainer::new(tiny_config(20), None).unwrap();
        pretraining.run(&mut sampler(), &mut |_| ControlFlow::Continue(())).unwrap();
        pretraining.net().save(&model).unwrap();
        let mut cfg = tiny_config(5);
        cfg.seed = 8;
        let fresh = Trainer::new(cfg.clone(), None).unwrap();
        cfg.init_weights = Some(model.clone());
        let started = Trainer::new(cfg.clone(), None).unwrap();
        assert_eq!(started.start(), &Start::Initialised(model.clone()));
        let (saved, ours, theirs) = (
            pretraining.net().var_store().variables(),
            started.net().var_store().variables(),
            fresh.net().var_store().variables(),
        );
        assert_eq!(saved.len(), ours.len());
        let mut differs_from_fresh = false;
        for (name, t) in &saved {
            assert!(t.equal(&ours[name]), "{name} was not loaded");
            differs_from_fresh |= !t.equal(&theirs[name]);
        }
        assert!(differs_from_fresh, "the pretraining left every weight where a fresh seed puts it");
        cfg.network = cfg.network.with_backbone(Backbone::SmallFcn { width: 4 });
        assert!(Trainer::new(cfg, None).is_err(), "a model of another network was loaded");
        std::fs::remove_dir_all(&dir).unwrap();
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
        let end = first.run(&mut sampler(), &mut |r| {
            if r.step == 6 { ControlFlow::Break(()) } else { ControlFlow::Continue(()) }
        });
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
        // The same bytes as the uninterrupted run: every record (the
        // artifact's steps.csv) and every weight.
        let (ra, rb) = (reference.records(), second.records());
        assert_eq!(ra.len(), rb.len());
        for (x, y) in ra.iter().zip(rb) {
            assert_eq!(x.csv_row(), y.csv_row());
            assert_eq!(x.loss.to_bits(), y.loss.to_bits(), "step {}", x.step);
        }
        assert!(ra.iter().any(|r| r.comparison == Comparison::DifferentObject));
        let va = reference.net().var_store().variables();
        let vb = second.net().var_store().variables();
        for (name, t) in &va {
            assert!(t.equal(&vb[name]), "{name} differs");
        }
        // A run finished long ago resumes to "finished" without training.
        let mut third = Trainer::new(cfg.clone(), Some(&dir)).unwrap();
        assert_eq!(
            third.run(&mut sampler(), &mut |_| panic!("no step expected")).unwrap(),
            RunEnd::Finished
        );
        // Another configuration refuses to resume.
        let mut other = cfg.clone();
        other.loss.hard_negative_scaling = false;
        assert!(Trainer::new(other, Some(&dir)).is_err());
        std::fs::remove_dir_all(&dir).ok();
    }

    /// The same pair every time (augmentation off: it stays the same).
    struct FixedPair(PairSample);
    impl PairSampler for FixedPair {
        fn sample(&mut self, _: Comparison, _: &mut ChaCha8Rng) -> Result<PairSample> {
            Ok(self.0.clone())
        }
    }

    fn fixed_pair_config(pairs_per_step: u64) -> (TrainConfig, FixedPair) {
        let mut cfg = tiny_config(1);
        cfg.network.backbone = Backbone::UNet { width: 4, context: true };
        cfg.network.output_stride = 2;
        cfg.augment.domain_randomize = false;
        cfg.augment.rotate_180 = false;
        cfg.pairs_per_step = pairs_per_step;
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        (cfg, FixedPair(sampler().sample(Comparison::SingleObjectWithinScene, &mut rng).unwrap()))
    }

    fn gradients(net: &DenseObjectNet) -> BTreeMap<String, Tensor> {
        net.var_store()
            .variables()
            .into_iter()
            .filter(|(_, t)| t.requires_grad())
            .map(|(n, t)| (n, t.grad()))
            .collect()
    }

    #[test]
    fn one_pair_per_step_is_the_single_pair_loss_to_the_last_bit() {
        let _torch = crate::test_threads();
        let (cfg, mut fixed) = fixed_pair_config(1);
        let pair = fixed.0.clone();
        // What a step computed before batches: the pair's two images through
        // the network at once, its loss, its gradients.
        tch::manual_seed(cfg.seed as i64);
        let reference = DenseObjectNet::new(&cfg.network, Device::Cpu).unwrap();
        let images = Tensor::stack(
            &[to_tensor(&pair.image_a, Device::Cpu), to_tensor(&pair.image_b, Device::Cpu)],
            0,
        );
        let out = reference.forward_t(&images, true);
        let parts = contrastive_loss(
            &out.get(0),
            &out.get(1),
            &pair.correspondences,
            Comparison::SingleObjectWithinScene,
            &cfg.loss,
        )
        .unwrap();
        parts.total.backward();
        let loss = parts.total.double_value(&[]);

        let mut trainer = Trainer::new(cfg, None).unwrap();
        let record = trainer.train_step(&mut fixed).unwrap();
        assert_eq!(record.loss.to_bits(), loss.to_bits(), "{} against {loss}", record.loss);
        assert_eq!(record.match_loss.to_bits(), parts.match_loss.to_bits());
        let (want, got) = (gradients(&reference), gradients(trainer.net()));
        assert_eq!(want.len(), got.len());
        for (name, g) in &want {
            assert!(
                g.defined() && g.abs().sum(Kind::Double).double_value(&[]) > 0.0,
                "{name}: no gradient"
            );
            assert!(g.equal(&got[name]), "{name}: gradient differs");
        }
    }

    #[test]
    fn two_identical_pairs_give_the_single_pairs_loss() {
        let _torch = crate::test_threads();
        let (one_cfg, mut one) = fixed_pair_config(1);
        let (two_cfg, mut two) = fixed_pair_config(2);
        let single = Trainer::new(one_cfg, None).unwrap().train_step(&mut one).unwrap();
        let double = Trainer::new(two_cfg, None).unwrap().train_step(&mut two).unwrap();
        // The same numbers, summed over a batch of four images instead of
        // two (batch norm's statistics too): equal up to float32 rounding.
        assert!(
            (single.loss - double.loss).abs() <= 1e-5 * single.loss.abs(),
            "{} against {}",
            single.loss,
            double.loss
        );
        assert!(
            (single.match_loss - double.match_loss).abs()
                <= 1e-5 * single.match_loss.abs().max(1e-9)
        );
        assert_eq!(double.num_matches, 2 * single.num_matches);
        assert_eq!(double.num_non_matches, 2 * single.num_non_matches);
    }

    /// Two copies, each given the same one pair, compute each half the one
    /// pair's loss from the same batch: their sum is the one-pair step to the
    /// last bit (halving is exact in binary floating point), its gradients,
    /// the weights Adam makes of them and the running statistics too.
    #[test]
    fn two_copies_of_one_pair_are_the_one_pair_step_to_the_last_bit() {
        let _torch = crate::test_threads();
        let (one_cfg, mut one) = fixed_pair_config(1);
        let (mut two_cfg, mut two) = fixed_pair_config(2);
        two_cfg.replicas = 2;
        let mut single = Trainer::new(one_cfg, None).unwrap();
        let mut copies = Trainer::new(two_cfg, None).unwrap();
        let (a, b) = (single.train_step(&mut one).unwrap(), copies.train_step(&mut two).unwrap());
        assert_eq!(a.loss.to_bits(), b.loss.to_bits(), "{} against {}", a.loss, b.loss);
        assert_eq!(b.num_matches, 2 * a.num_matches);
        let (want, got) = (gradients(single.net()), gradients(copies.net()));
        for (name, g) in &want {
            assert!(g.defined() && g.abs().sum(Kind::Double).double_value(&[]) > 0.0, "{name}");
            assert!(g.equal(&got[name]), "{name}: gradient differs");
        }
        let (want, got) =
            (single.net().var_store().variables(), copies.net().var_store().variables());
        let second = copies.replicas[0].net.var_store().variables();
        assert_eq!(want.len(), got.len());
        for (name, w) in &want {
            assert!(w.equal(&got[name]), "{name}: weight or statistic differs");
            assert!(got[name].equal(&second[name]), "{name}: the second copy differs");
        }
    }

    /// Different pairs on the copies: the same declaration trains the same
    /// numbers, and the copies hold the same variables after every step.
    #[test]
    fn copies_train_reproducibly_and_stay_the_same() {
        let _torch = crate::test_threads();
        let mut cfg = tiny_config(3);
        (cfg.pairs_per_step, cfg.replicas) = (4, 2);
        let run = || {
            let mut trainer = Trainer::new(cfg.clone(), None).unwrap();
            trainer.run(&mut sampler(), &mut |_| ControlFlow::Continue(())).unwrap();
            let (first, second) = (
                trainer.net().var_store().variables(),
                trainer.replicas[0].net.var_store().variables(),
            );
            for (name, t) in &first {
                assert!(t.equal(&second[name]), "{name}: the copies differ");
            }
            trainer.records().iter().map(|r| r.loss.to_bits()).collect::<Vec<_>>()
        };
        assert_eq!(run(), run());
        cfg.replicas = 3;
        assert!(Trainer::new(cfg, None).is_err(), "3 copies cannot share 4 pairs evenly");
    }

    #[test]
    fn each_pair_of_a_step_is_drawn_on_its_own_and_reproducibly() {
        let _torch = crate::test_threads();
        let mut cfg = tiny_config(3);
        cfg.pairs_per_step = 3;
        let draw = |cfg: &TrainConfig| {
            let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
            (0..2).map(|_| prepare(cfg, &mut sampler(), &mut rng).unwrap()).collect::<Vec<_>>()
        };
        let (a, b) = (draw(&cfg), draw(&cfg));
        for ((ca, sa), (cb, sb)) in a.iter().zip(&b) {
            assert_eq!(ca, cb);
            assert_eq!(sa.len(), 3);
            for (x, y) in sa.iter().zip(sb) {
                assert_eq!(x.correspondences, y.correspondences);
            }
        }
        // Within a step, the pairs differ.
        let s = &a[0].1;
        assert_ne!(s[0].correspondences, s[1].correspondences);
        assert_ne!(s[1].correspondences, s[2].correspondences);
    }

    /// What is freed is reused without being zeroed once the process keeps it
    /// (fresh pages from the kernel are zero): a run must not read what it
    /// did not write. Buffers of 1.2 MB, well above glibc's default 128 KiB.
    #[test]
    fn freed_memory_kept_in_the_process_changes_no_number() {
        let _torch = crate::test_threads();
        let network = NetworkConfig::paper(3).with_backbone(Backbone::SmallFcn { width: 16 });
        let float32 = TrainConfig { network, pairs_per_step: 2, ..tiny_config(6) };
        // And as the quickstart trains: bf16, channels-last, the fused loss.
        let bf16 = TrainConfig {
            precision: Precision::Bf16,
            channels_last: true,
            fused_loss: true,
            ..float32.clone()
        };
        let losses = |cfg: &TrainConfig| {
            let mut trainer = Trainer::new(cfg.clone(), None).unwrap();
            let mut s = ShiftedTextureSampler::new(160, 120, 4, 11).with_counts(300, 20);
            trainer.run(&mut s, &mut |_| ControlFlow::Continue(())).unwrap();
            trainer.records().iter().map(|r| r.loss.to_bits()).collect::<Vec<_>>()
        };
        let returned_to_the_kernel = [losses(&float32), losses(&bf16)];
        assert!(crate::heap::keep_freed_memory());
        assert_eq!([losses(&float32), losses(&bf16)], returned_to_the_kernel);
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
