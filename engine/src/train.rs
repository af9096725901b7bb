//! Triplet training of the SDC networks (paper section 3.3): patches cut to the receptive field
//! around each triplet's points, the thresholded hinge embedding loss of Bailer et al. 2017,
//! Adam with an exponentially decaying learning rate.
//!
//! `L = max(0, |f(r) - f(p)|² - tau) + max(0, m + tau - |f(r) - f(n)|²)`, averaged over the
//! batch. The paper does not give tau and m; the defaults are Bailer et al.'s (tau = 0.3,
//! m = 1.0) applied to squared distances of unit-length descriptors (range [0, 4]). A margin of
//! 2.0 (negatives pushed past 2.3, i.e. anti-correlated) kept every negative term active and made
//! Tiny worse than its random initialisation in 300-step runs on `../shared/data` (validation
//! accuracy 77 % vs 93 % with m = 1.0).
//!
//! The learning rate default is 0.001, not the paper's 0.01: with 0.01 Adam, Tiny's validation
//! accuracy after 300 steps was 92.8 % (and oscillated), with 0.001 it was 96.0 % and the
//! validation loss was 0.28 instead of 0.73.
//!
//! This is the training *step* and its data path; the `sdc train` command (data mixing,
//! validation, checkpoints, resume) builds on it.

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};

use crate::nn::dense::prepare_input;
use crate::nn::fast::Activation;
use crate::nn::fast_train::FastTrainer;
use crate::nn::{NnError, SdcNet, SdcNetConfig};
use crate::scene::Scene;
use crate::triplets::Triplet;

/// Parameters of a [`Trainer`].
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrainConfig {
    pub net: SdcNetConfig,
    /// Triplets per step. Default 32 (the paper's batch).
    pub batch: usize,
    /// Initial learning rate. Default 0.001 (the paper's 0.01 diverges in short runs; see the
    /// module docs).
    pub learning_rate: f64,
    /// Multiply the learning rate by `decay` every `decay_every` steps, continuously
    /// (`lr * decay^(step / decay_every)`). Paper: 0.7 every 100 k of 1 M steps.
    pub decay: f64,
    pub decay_every: f64,
    /// Hinge threshold tau. Default 0.3.
    pub tau: f32,
    /// Hinge margin m. Default 1.0 (Bailer et al.).
    pub margin: f32,
    pub seed: u64,
}

impl TrainConfig {
    /// Defaults for `net`, with the decay period scaled to `steps` (the paper's 100 k of 1 M).
    pub fn new(net: SdcNetConfig, steps: usize) -> Self {
        Self {
            net,
            batch: 32,
            learning_rate: 0.001,
            decay: 0.7,
            decay_every: (steps as f64 / 10.0).max(1.0),
            tau: 0.3,
            margin: 1.0,
            seed: 0,
        }
    }

    /// Learning rate at `step`.
    pub fn learning_rate_at(&self, step: usize) -> f64 {
        self.learning_rate * self.decay.powf(step as f64 / self.decay_every)
    }
}

/// The three patches of a triplet, each `3 x rf x rf` (channel-major), normalised.
#[derive(Debug, Clone)]
pub struct PatchTriplet {
    pub reference: Vec<f32>,
    pub positive: Vec<f32>,
    pub negative: Vec<f32>,
}

/// Cuts the `rf x rf` patch centred on `(x, y)` (sub-pixel: bilinear) out of a normalised
/// image padded by at least `rf / 2` (from [`prepare_input`]; `pad` is its padding).
pub fn cut_patch(padded: &Activation, pad: usize, rf: usize, center: (f32, f32)) -> Vec<f32> {
    let half = (rf / 2) as f32;
    let mut out = vec![0f32; 3 * rf * rf];
    let max_x = (padded.width - 1) as f32;
    let max_y = (padded.rows - 1) as f32;
    for py in 0..rf {
        for px in 0..rf {
            let x = (center.0 + px as f32 - half + pad as f32).clamp(0.0, max_x);
            let y = (center.1 + py as f32 - half + pad as f32).clamp(0.0, max_y);
            let (x0, y0) = (x.floor() as usize, y.floor() as usize);
            let (x1, y1) = (
                (x0 + 1).min(padded.width - 1),
                (y0 + 1).min(padded.rows - 1),
            );
            let (fx, fy) = (x - x0 as f32, y - y0 as f32);
            for c in 0..3 {
                let v = (1.0 - fx) * (1.0 - fy) * padded.get(c, x0, y0)
                    + fx * (1.0 - fy) * padded.get(c, x1, y0)
                    + (1.0 - fx) * fy * padded.get(c, x0, y1)
                    + fx * fy * padded.get(c, x1, y1);
                out[(c * rf + py) * rf + px] = v;
            }
        }
    }
    out
}

/// Patches for `triplets` of `scene` under `net`'s normalisation and receptive field.
pub fn scene_patches(scene: &Scene, net: &SdcNetConfig, triplets: &[Triplet]) -> Vec<PatchTriplet> {
    let rf = net.receptive_field();
    let pad = rf / 2 + 1;
    let a = prepare_input(&scene.first, net, pad);
    let b = prepare_input(&scene.second, net, pad);
    triplets
        .iter()
        .map(|t| PatchTriplet {
            reference: cut_patch(&a, pad, rf, t.reference),
            positive: cut_patch(&b, pad, rf, t.positive),
            negative: cut_patch(&b, pad, rf, t.negative),
        })
        .collect()
}

/// Network + optimizer state.
pub struct Trainer {
    pub config: TrainConfig,
    /// On the autodiff device.
    pub net: SdcNet,
    optim: ModuleOptimizer,
    pub step: usize,
    device: Device,
}

impl std::fmt::Debug for Trainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Trainer")
            .field("net", &self.config.net.name)
            .field("step", &self.step)
            .finish_non_exhaustive()
    }
}

impl Trainer {
    /// A seeded random network on `device` (made an autodiff device).
    pub fn new(config: TrainConfig, device: &Device) -> Result<Self, NnError> {
        config.net.validate().map_err(NnError::InvalidConfig)?;
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if config.batch == 0 || !positive(config.learning_rate) || !positive(config.decay) {
            return Err(NnError::InvalidConfig(
                "batch, learning rate and decay must be positive".into(),
            ));
        }
        let device = device.clone().autodiff();
        let net = config.net.init_seeded(&device, config.seed);
        Ok(Self {
            optim: AdamConfig::new().init(),
            net,
            step: 0,
            device,
            config,
        })
    }

    /// The loss of a batch (no update), and its per-triplet `(d_pos², d_neg²)`.
    fn loss(&self, batch: &[PatchTriplet]) -> (Tensor<1>, Tensor<1>, Tensor<1>) {
        let rf = self.config.net.receptive_field();
        let n = batch.len();
        let mut data = Vec::with_capacity(3 * n * 3 * rf * rf);
        for t in batch {
            data.extend_from_slice(&t.reference);
        }
        for t in batch {
            data.extend_from_slice(&t.positive);
        }
        for t in batch {
            data.extend_from_slice(&t.negative);
        }
        let x = Tensor::<4>::from_data(TensorData::new(data, [3 * n, 3, rf, rf]), &self.device);
        let f = self.net.forward(x).flatten::<2>(1, 3); // [3n, dim]
        let dims = f.dims();
        let r = f.clone().slice([0..n, 0..dims[1]]);
        let p = f.clone().slice([n..2 * n, 0..dims[1]]);
        let q = f.slice([2 * n..3 * n, 0..dims[1]]);
        let dp = (r.clone() - p).powi_scalar(2).sum_dim(1).flatten::<1>(0, 1);
        let dn = (r - q).powi_scalar(2).sum_dim(1).flatten::<1>(0, 1);
        let tau = self.config.tau;
        let loss = burn::tensor::activation::relu(dp.clone().sub_scalar(tau))
            + burn::tensor::activation::relu(dn.clone().neg().add_scalar(self.config.margin + tau));
        (loss.mean(), dp, dn)
    }

    /// One optimisation step on `batch`; returns the batch's mean loss before the update.
    pub fn train_step(&mut self, batch: &[PatchTriplet]) -> f32 {
        let (loss, _, _) = self.loss(batch);
        let value = scalar(&loss);
        let grads = GradientsParams::from_grads(loss.backward(), &self.net);
        let lr = self.config.learning_rate_at(self.step);
        self.net = self.optim.step(lr, self.net.clone(), grads);
        self.step += 1;
        value
    }

    /// Mean loss and triplet accuracy (% with `d_pos < d_neg`) of `batch`, no update.
    pub fn evaluate(&self, batch: &[PatchTriplet]) -> (f32, f64) {
        let (loss, dp, dn) = self.loss(batch);
        let dp: Vec<f32> = dp
            .into_data()
            .convert::<f32>()
            .try_to_vec::<f32>()
            .unwrap_or_default();
        let dn: Vec<f32> = dn
            .into_data()
            .convert::<f32>()
            .try_to_vec::<f32>()
            .unwrap_or_default();
        let ok = dp.iter().zip(&dn).filter(|(a, b)| a < b).count();
        (scalar(&loss), 100.0 * ok as f64 / batch.len().max(1) as f64)
    }

    /// The network without autodiff, for inference or saving.
    pub fn inference_net(&self) -> SdcNet {
        self.net.valid()
    }
}

fn scalar(t: &Tensor<1>) -> f32 {
    t.clone()
        .into_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .ok()
        .and_then(|v| v.first().copied())
        .unwrap_or(f32::NAN)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::Image;
    use crate::nn::SdcBlockConfig;
    use crate::scene::Task;
    use crate::triplets::{sample_triplets, TripletConfig};

    fn texture(x: usize, y: usize, c: usize) -> f32 {
        crate::imgproc::noise(x, y, c)
    }

    /// A stereo pair with constant disparity 3 over random texture.
    fn scene() -> Scene {
        let (w, h) = (48, 32);
        let right = Image::from_fn(w, h, 3, |x, y, c| texture(x / 2, y / 2, c)).expect("size");
        let left = Image::from_fn(w, h, 3, |x, y, c| {
            texture(x.saturating_sub(3) / 2, y / 2, c)
        })
        .expect("size");
        let gt = Image::filled(w, h, 1, 3.0f32).expect("size");
        Scene::from_images("synthetic", Task::Stereo, left, right, Some(gt))
    }

    /// Training tests run one at a time: with two autodiff graphs stepping concurrently in one
    /// process we saw the resume comparison differ in about one run of four (burn 0.22; to be
    /// investigated), while each run alone is bit-for-bit deterministic.
    static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

    fn serial() -> std::sync::MutexGuard<'static, ()> {
        SERIAL
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    fn small_net() -> SdcNetConfig {
        SdcNetConfig::new(
            "test".into(),
            vec![
                SdcBlockConfig::new(3, 4, 3, vec![1, 2]),
                SdcBlockConfig::new(8, 4, 3, vec![1, 2]),
            ],
        )
    }

    fn run_config() -> RunConfig {
        let mut train = TrainConfig::new(small_net(), 8);
        train.batch = 8;
        RunConfig {
            train,
            steps: 8,
            triplets_per_image: 20,
            chunk_batches: 2,
            val_every: 4,
            val_triplets: 40,
            scene_weights: Vec::new(),
        }
    }

    #[test]
    fn resumed_run_continues_exactly() -> Result<(), Box<dyn std::error::Error>> {
        let _serial = serial();
        let device = crate::nn::default_device();
        let img = scene().first;
        let describe = |r: &TrainingRun| {
            crate::nn::DenseSdc::new(small_net(), r.trainer.inference_net(), device.clone())
                .describe(&img)
        };
        // Straight through: 4 steps (two chunks).
        let mut a = TrainingRun::new(run_config(), vec![scene()], &[scene()], &device)?;
        for _ in 0..4 {
            a.step();
        }
        // Three steps (mid-chunk), checkpoint, resume in a new run, one more.
        let dir = tempfile::tempdir()?;
        let mut b = TrainingRun::new(run_config(), vec![scene()], &[scene()], &device)?;
        b.step();
        b.step();
        b.step();
        b.checkpoint(dir.path())?;
        let mut c = TrainingRun::new(run_config(), vec![scene()], &[scene()], &device)?;
        c.resume(dir.path())?;
        assert_eq!(c.state.step, 3);
        c.step();
        let (da, dc) = (describe(&a), describe(&c));
        let diff = da
            .as_slice()
            .iter()
            .zip(dc.as_slice())
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max);
        assert!(diff < 1e-5, "resumed run differs by {diff}");
        assert!(a
            .validate()
            .is_some_and(|(l, acc)| l.is_finite() && (0.0..=100.0).contains(&acc)));
        Ok(())
    }

    #[test]
    fn fast_trainer_run_resumes_exactly() -> Result<(), Box<dyn std::error::Error>> {
        let device = crate::nn::default_device();
        let img = scene().first;
        let describe = |r: &TrainingRun| {
            crate::nn::DenseSdc::new(small_net(), r.trainer.inference_net(), device.clone())
                .describe(&img)
        };
        let new_run = || -> Result<TrainingRun, NnError> {
            let mut r = TrainingRun::new(run_config(), vec![scene()], &[scene()], &device)?;
            r.use_fast_trainer(crate::nn::Precision::default_for_cpu())?;
            Ok(r)
        };
        let mut a = new_run()?;
        let first = a.step();
        for _ in 0..3 {
            a.step();
        }
        let dir = tempfile::tempdir()?;
        let mut b = new_run()?;
        for _ in 0..3 {
            b.step();
        }
        b.checkpoint(dir.path())?;
        assert!(dir.path().join(FAST_OPTIMIZER).is_file());
        let mut c = new_run()?;
        c.resume(dir.path())?;
        assert_eq!(c.state.step, 3);
        c.step();
        let (da, dc) = (describe(&a), describe(&c));
        assert_eq!(da.as_slice(), dc.as_slice(), "resumed fast run differs");
        assert!(first.is_finite());
        // A checkpoint without the fast optimizer state is refused with the file named.
        std::fs::remove_file(dir.path().join(FAST_OPTIMIZER))?;
        let err = new_run()?
            .resume(dir.path())
            .expect_err("no optimizer state");
        assert!(err.to_string().contains(FAST_OPTIMIZER), "{err}");
        Ok(())
    }

    #[test]
    fn learning_rate_decays_continuously() {
        let c = TrainConfig::new(SdcNetConfig::tiny(), 1000);
        assert_eq!(c.learning_rate_at(0), 0.001);
        assert!((c.learning_rate_at(100) - 0.0007).abs() < 1e-12);
        assert!(c.learning_rate_at(50) < 0.001 && c.learning_rate_at(50) > 0.0007);
    }

    #[test]
    fn patches_are_centred_and_bilinear() {
        let s = scene();
        let cfg = SdcNetConfig::tiny();
        let rf = cfg.receptive_field();
        let pad = rf / 2 + 1;
        let a = prepare_input(&s.first, &cfg, pad);
        let p = cut_patch(&a, pad, rf, (10.0, 12.0));
        // The patch centre is the (normalised) pixel itself.
        let c = rf / 2;
        let want = (s.first.get(10, 12, 1) - cfg.mean[1]) / cfg.std[1];
        assert!((p[(rf + c) * rf + c] - want).abs() < 1e-6);
        // Half-way between two pixels: their mean.
        let h = cut_patch(&a, pad, rf, (10.5, 12.0));
        let next = (s.first.get(11, 12, 1) - cfg.mean[1]) / cfg.std[1];
        assert!((h[(rf + c) * rf + c] - (want + next) / 2.0).abs() < 1e-5);
    }

    #[test]
    fn training_reduces_the_loss_on_a_synthetic_pair() -> Result<(), NnError> {
        let _serial = serial();
        // A small network keeps the test fast; the step is the same for every preset.
        let net = SdcNetConfig::new(
            "test".into(),
            vec![
                SdcBlockConfig::new(3, 4, 3, vec![1, 2]),
                SdcBlockConfig::new(8, 4, 3, vec![1, 2]),
            ],
        );
        let s = scene();
        let triplets = sample_triplets(
            &s,
            &TripletConfig {
                count: 64,
                seed: 5,
                ..TripletConfig::default()
            },
        );
        let patches = scene_patches(&s, &net, &triplets);
        let mut cfg = TrainConfig::new(net, 60);
        cfg.batch = 64;
        cfg.learning_rate = 0.01;
        let mut t = Trainer::new(cfg, &crate::nn::default_device())?;
        let (before, _) = t.evaluate(&patches);
        for _ in 0..30 {
            t.train_step(&patches);
        }
        let (after, acc) = t.evaluate(&patches);
        assert!(after < before * 0.8, "loss {before} -> {after}");
        assert!(acc > 70.0, "accuracy {acc}");
        assert_eq!(t.step, 30);
        // The trained weights work for dense inference.
        let dense = crate::nn::DenseSdc::new(
            t.config.net.clone(),
            t.inference_net(),
            crate::nn::default_device(),
        );
        assert_eq!(dense.describe(&s.first).channels(), 8);
        Ok(())
    }
}

/// Where training pairs come from and how the run is scheduled.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RunConfig {
    pub train: TrainConfig,
    pub steps: usize,
    /// Triplets sampled per image pair (the paper's 100).
    pub triplets_per_image: usize,
    /// Batches per shuffled chunk (the paper's 3200 triplets = 100 batches of 32).
    pub chunk_batches: usize,
    /// Validation every this many steps (and at the end).
    pub val_every: usize,
    /// Validation triplets (fixed for the run).
    pub val_triplets: usize,
    /// Sampling weight of each training scene (same order); empty = uniform.
    #[serde(default)]
    pub scene_weights: Vec<f64>,
}

/// Serializable progress, saved with every checkpoint so a resumed run continues exactly.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RunState {
    pub step: usize,
    /// RNG state at the start of the next chunk.
    pub rng: u64,
    /// The triplets left in the current chunk (scene index, triplet), consumed from the back.
    pub chunk: Vec<(usize, Triplet)>,
}

/// Adam state of the fast trainer in a checkpoint folder.
pub const FAST_OPTIMIZER: &str = "fast_optimizer.bin";

fn precision_of(t: &FastTrainer) -> crate::nn::Precision {
    if t.tier().is_bf16() {
        crate::nn::Precision::Bf16
    } else {
        crate::nn::Precision::Fp32
    }
}

/// The implementation a [`TrainingRun`] steps with.
#[derive(Debug)]
pub enum RunTrainer {
    /// burn's autodiff (flex on the CPU, wgpu on a GPU): the reference.
    Burn(Trainer),
    /// The dedicated bf16 / fp32 trainer on the CPU's matrix units ([`FastTrainer`]).
    Fast(FastTrainer),
}

impl RunTrainer {
    pub fn train_step(&mut self, batch: &[PatchTriplet]) -> f32 {
        match self {
            RunTrainer::Burn(t) => t.train_step(batch),
            RunTrainer::Fast(t) => t.train_step(batch),
        }
    }

    pub fn evaluate(&self, batch: &[PatchTriplet]) -> (f32, f64) {
        match self {
            RunTrainer::Burn(t) => t.evaluate(batch),
            RunTrainer::Fast(t) => t.evaluate(batch),
        }
    }

    /// The current network without autodiff (on the CPU device for the fast trainer).
    pub fn inference_net(&self) -> SdcNet {
        match self {
            RunTrainer::Burn(t) => t.inference_net(),
            RunTrainer::Fast(t) => t.to_net(&crate::nn::default_device()),
        }
    }

    /// `burn-<device>` or `fast-<kernel>`.
    pub fn describe(&self) -> String {
        match self {
            RunTrainer::Burn(_) => "burn".into(),
            RunTrainer::Fast(t) => format!("fast-{}", t.tier()),
        }
    }
}

/// A training run over scenes: chunked, shuffled triplet sampling and validation.
#[derive(Debug)]
pub struct TrainingRun {
    pub config: RunConfig,
    pub trainer: RunTrainer,
    train_scenes: Vec<(Scene, Activation, Activation)>,
    validation: Vec<PatchTriplet>,
    pub state: RunState,
}

impl TrainingRun {
    /// Prepares a run; `validation_scenes` are never trained on.
    pub fn new(
        config: RunConfig,
        train_scenes: Vec<Scene>,
        validation_scenes: &[Scene],
        device: &Device,
    ) -> Result<Self, NnError> {
        if train_scenes.is_empty() {
            return Err(NnError::InvalidConfig(
                "no training scene with ground truth".into(),
            ));
        }
        // Some scene that can be drawn must yield triplets, or sampling could never fill a batch.
        let weights = &config.scene_weights;
        let weighted = weights.len() == train_scenes.len()
            && weights.iter().any(|v| v.is_finite() && *v > 0.0);
        let productive = train_scenes.iter().enumerate().any(|(i, s)| {
            (!weighted || (weights[i].is_finite() && weights[i] > 0.0))
                && !crate::triplets::sample_triplets(
                    s,
                    &crate::triplets::TripletConfig {
                        count: 1,
                        ..Default::default()
                    },
                )
                .is_empty()
        });
        if !productive {
            return Err(NnError::InvalidConfig(format!(
                "no training triplet: no ground-truth pixel of {} has a visible correspondence \
                 inside the image{}",
                train_scenes
                    .iter()
                    .map(|s| s.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
                if weighted {
                    " (among the scenes with a positive weight)"
                } else {
                    ""
                }
            )));
        }
        let net = config.train.net.clone();
        let pad = net.receptive_field() / 2 + 1;
        let train_scenes = train_scenes
            .into_iter()
            .map(|s| {
                let a = prepare_input(&s.first, &net, pad);
                let b = prepare_input(&s.second, &net, pad);
                (s, a, b)
            })
            .collect();
        let mut validation = Vec::new();
        let per = config.val_triplets.div_ceil(validation_scenes.len().max(1));
        for (i, s) in validation_scenes.iter().enumerate() {
            let t = crate::triplets::sample_triplets(
                s,
                &crate::triplets::TripletConfig {
                    count: per,
                    seed: 0x5EED + i as u64,
                    ..Default::default()
                },
            );
            validation.extend(scene_patches(s, &net, &t));
        }
        let trainer = RunTrainer::Burn(Trainer::new(config.train.clone(), device)?);
        let state = RunState {
            step: 0,
            rng: config.train.seed ^ 0x7121_9E7E,
            chunk: Vec::new(),
        };
        Ok(Self {
            config,
            trainer,
            train_scenes,
            validation,
            state,
        })
    }

    /// Trains with the dedicated trainer in `precision` from the current weights (call before
    /// the first step or [`Self::resume`]); errors name a missing bf16 unit.
    pub fn use_fast_trainer(&mut self, precision: crate::nn::Precision) -> Result<(), NnError> {
        let net = self.trainer.inference_net();
        self.trainer = RunTrainer::Fast(FastTrainer::from_net(
            &net,
            self.config.train.clone(),
            precision,
        )?);
        Ok(())
    }

    /// Starts the fast trainer from `net`'s weights (fresh Adam state): `sdc train --init`.
    pub fn init_fast_from(
        &mut self,
        net: &SdcNet,
        precision: crate::nn::Precision,
    ) -> Result<(), NnError> {
        self.trainer = RunTrainer::Fast(FastTrainer::from_net(
            net,
            self.config.train.clone(),
            precision,
        )?);
        Ok(())
    }

    /// Index of a training scene drawn with the configured weights (uniform without).
    fn pick_scene(&self, rng: &mut crate::imgproc::Rng) -> usize {
        let w = &self.config.scene_weights;
        let n = self.train_scenes.len();
        let total: f64 = w
            .iter()
            .take(n)
            .filter(|v| v.is_finite() && **v > 0.0)
            .sum();
        if w.len() != n || total <= 0.0 {
            return rng.below(n);
        }
        let mut t = rng.uniform() * total;
        for (i, v) in w.iter().enumerate() {
            if v.is_finite() && *v > 0.0 {
                if t < *v {
                    return i;
                }
                t -= v;
            }
        }
        n - 1
    }

    /// Samples the next chunk: images at random (with `scene_weights`), `triplets_per_image`
    /// each, shuffled.
    fn refill(&mut self) {
        let mut rng = crate::imgproc::Rng::new(self.state.rng);
        let need = self.config.chunk_batches * self.config.train.batch;
        let mut chunk = Vec::with_capacity(need);
        // Bounded like the sampler (`new` checked that some drawable scene yields triplets).
        let mut draws = 0usize;
        while chunk.len() < need && draws < need.saturating_mul(1000) {
            draws += 1;
            let i = self.pick_scene(&mut rng);
            let t = crate::triplets::sample_triplets(
                &self.train_scenes[i].0,
                &crate::triplets::TripletConfig {
                    count: self.config.triplets_per_image,
                    seed: rng.next_u64(),
                    ..Default::default()
                },
            );
            chunk.extend(t.into_iter().map(|t| (i, t)));
        }
        chunk.truncate(need);
        for k in (1..chunk.len()).rev() {
            chunk.swap(k, rng.below(k + 1));
        }
        chunk.reverse(); // consumed from the back
        self.state.rng = rng.next_u64();
        self.state.chunk = chunk;
    }

    /// One step; returns the batch loss.
    pub fn step(&mut self) -> f32 {
        if self.state.chunk.len() < self.config.train.batch {
            self.refill();
        }
        let rf = self.config.train.net.receptive_field();
        let pad = rf / 2 + 1;
        let batch: Vec<PatchTriplet> = (0..self.config.train.batch)
            .filter_map(|_| self.state.chunk.pop())
            .map(|(i, t)| {
                let (_, a, b) = &self.train_scenes[i];
                PatchTriplet {
                    reference: cut_patch(a, pad, rf, t.reference),
                    positive: cut_patch(b, pad, rf, t.positive),
                    negative: cut_patch(b, pad, rf, t.negative),
                }
            })
            .collect();
        let loss = self.trainer.train_step(&batch);
        self.state.step += 1;
        loss
    }

    /// Validation loss and accuracy (`None` without validation scenes).
    pub fn validate(&self) -> Option<(f32, f64)> {
        if self.validation.is_empty() {
            return None;
        }
        let (mut loss, mut correct, mut n) = (0.0f64, 0.0f64, 0usize);
        for b in self.validation.chunks(64) {
            let (l, acc) = self.trainer.evaluate(b);
            loss += f64::from(l) * b.len() as f64;
            correct += acc * b.len() as f64 / 100.0;
            n += b.len();
        }
        Some(((loss / n as f64) as f32, 100.0 * correct / n as f64))
    }

    /// Saves weights (`model.bpk` + `config.json`, loadable with `--weights`), the training
    /// record (`train_state.bpk`, with the parameter ids the optimizer state refers to), the
    /// optimizer and the run state into `dir`.
    pub fn checkpoint(&self, dir: &std::path::Path) -> Result<(), NnError> {
        crate::nn::save_weights(
            dir,
            &self.trainer.inference_net(),
            &self.config.train.net,
            true,
        )?;
        match &self.trainer {
            RunTrainer::Burn(trainer) => {
                let rec = dir.join("train_state.bpk");
                let tmp = dir.join(".train_state.bpk.tmp");
                trainer
                    .net
                    .clone()
                    .into_record()
                    .save(&tmp)
                    .map_err(|e| NnError::Weights {
                        path: rec.clone(),
                        message: e.to_string(),
                    })?;
                std::fs::rename(&tmp, &rec).map_err(|source| crate::io::IoError::Write {
                    path: rec.clone(),
                    source,
                })?;
                let optim = dir.join("optimizer.bpk");
                trainer.optim.save(&optim).map_err(|e| NnError::Weights {
                    path: optim.clone(),
                    message: e.to_string(),
                })?;
            }
            RunTrainer::Fast(trainer) => {
                crate::io::write_atomic(
                    &dir.join(FAST_OPTIMIZER),
                    &trainer.optimizer_bytes(),
                    true,
                )?;
            }
        }
        let state = dir.join("state.json");
        let json = serde_json::to_vec_pretty(&self.state).map_err(|e| NnError::Weights {
            path: state.clone(),
            message: e.to_string(),
        })?;
        crate::io::write_atomic(&state, &json, true)?;
        Ok(())
    }

    /// Restores a checkpoint written by [`Self::checkpoint`].
    pub fn resume(&mut self, dir: &std::path::Path) -> Result<(), NnError> {
        // The config must be this run's architecture.
        let config = crate::nn::weights::read_config(&dir.join("config.json"))?;
        if config.blocks != self.config.train.net.blocks {
            return Err(NnError::Config {
                path: dir.join("config.json"),
                message: "the checkpoint is for another architecture".into(),
            });
        }
        let state_path = dir.join("state.json");
        let bytes = crate::io::read_bytes(&state_path, &crate::io::Limits::default())?;
        let state: RunState = serde_json::from_slice(&bytes).map_err(|e| NnError::Config {
            path: state_path.clone(),
            message: e.to_string(),
        })?;
        match &mut self.trainer {
            RunTrainer::Burn(trainer) => {
                let rec_path = dir.join("train_state.bpk");
                let record =
                    burn::store::ModuleRecord::load(&rec_path).map_err(|e| NnError::Weights {
                        path: rec_path.clone(),
                        message: e.to_string(),
                    })?;
                let net = trainer.net.clone().load_record(record);
                let optim_path = dir.join("optimizer.bpk");
                let optim = std::mem::replace(&mut trainer.optim, AdamConfig::new().init());
                trainer.optim = optim.load(&optim_path).map_err(|e| NnError::Weights {
                    path: optim_path.clone(),
                    message: e.to_string(),
                })?;
                trainer.net = net;
                trainer.step = state.step;
            }
            RunTrainer::Fast(trainer) => {
                let device = crate::nn::default_device();
                let (net, _) = crate::nn::load_weights(dir, Some(&self.config.train.net), &device)?;
                let mut fresh =
                    FastTrainer::from_net(&net, self.config.train.clone(), precision_of(trainer))?;
                let path = dir.join(FAST_OPTIMIZER);
                let bytes = crate::io::read_bytes(&path, &crate::io::Limits::default())?;
                fresh
                    .load_optimizer_bytes(&bytes)
                    .map_err(|message| NnError::Weights {
                        path: path.clone(),
                        message: format!("{message} (a checkpoint of --backend fast is needed)"),
                    })?;
                fresh.step = state.step;
                *trainer = fresh;
            }
        }
        self.state = state;
        Ok(())
    }
}
