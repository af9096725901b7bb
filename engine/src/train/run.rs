//! A training run: triplets sampled from scenes in shuffled chunks, validation on held-out
//! scenes, checkpoints that resume exactly.

use burn::module::Module;
use burn::tensor::Device;

use super::dense::{draw_crop, group_crops, DenseConfig, Sampler};
use super::{
    cut_patch, cut_patch_warped, random_warp, scene_patches_sized, PatchTriplet, StridedTrainer,
    TrainConfig, Trainer, IDENTITY,
};
use crate::nn::dense::prepare_input_norm;
use crate::nn::fast::Activation;
use crate::nn::{NnError, SdcNet, StridedNet};
use crate::scene::triplets::Triplet;
use crate::scene::Scene;
use crate::train::fast::{DenseBatch, FastTrainer};

/// Where training pairs come from and how the run is scheduled.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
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
    /// Sampling weight of each training scene (same order); empty = uniform. Used when
    /// `scene_datasets` is empty.
    #[serde(default)]
    pub scene_weights: Vec<f64>,
    /// The dataset of each training scene (same order). With it, sampling follows the paper's
    /// supplement: a dataset drawn with its `dataset_weights` probability, then its next image
    /// pair from a shuffled deck (no pair twice before every pair of the dataset was drawn),
    /// then one of the pair's tasks at random (scenes of one dataset with the same name are one
    /// pair: a KITTI folder's stereo and flow).
    #[serde(default)]
    pub scene_datasets: Vec<String>,
    /// Sampling probability of each dataset (normalised over those present; every dataset of
    /// `scene_datasets` needs one).
    #[serde(default)]
    pub dataset_weights: std::collections::BTreeMap<String, f64>,
    /// Geometric augmentation: each training triplet's second-view patches (positive and
    /// negative alike) are cut on a grid deformed by [`super::random_warp`] with this largest
    /// flow gradient, so the descriptor learns the local scale, shear and rotation real
    /// correspondences have. 0 (the default, the paper's): plain patches. Below
    /// [`super::MAX_WARP_GRADIENT`]. Drawn from the run's seed, the step and the triplet's
    /// place in the batch, so a resumed run draws the same warps.
    #[serde(default)]
    pub warp: f32,
    /// How triplets reach the network: the paper's patch triplets (`batch` per step, the
    /// default) or dense crops ([`super::dense`]).
    #[serde(default)]
    pub sampler: Sampler,
    /// The dense sampler's crops (used with `sampler: dense`).
    #[serde(default)]
    pub dense: DenseConfig,
}

/// Serializable progress, saved with every checkpoint so a resumed run continues exactly.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RunState {
    pub step: usize,
    /// RNG state at the start of the next chunk.
    pub rng: u64,
    /// The triplets left in the current chunk (scene index, triplet), consumed from the back.
    pub chunk: Vec<(usize, Triplet)>,
    /// Per dataset, the image pairs (indices into the run's pairs) not drawn yet in this pass
    /// over the dataset, drawn from the back.
    #[serde(default)]
    pub decks: std::collections::BTreeMap<String, Vec<usize>>,
}

/// The image pairs of `scenes` under `config.scene_datasets` (empty without): scenes of one
/// dataset with the same name are one pair. Errors name a dataset without a weight.
fn pairs_of(config: &RunConfig, scenes: &[Scene]) -> Result<Vec<(String, Vec<usize>)>, NnError> {
    let d = &config.scene_datasets;
    if d.is_empty() {
        return Ok(Vec::new());
    }
    if d.len() != scenes.len() {
        return Err(NnError::InvalidConfig(format!(
            "{} scene datasets for {} training scenes",
            d.len(),
            scenes.len()
        )));
    }
    let mut pairs: Vec<(String, Vec<usize>)> = Vec::new();
    for (i, (s, ds)) in scenes.iter().zip(d).enumerate() {
        match config.dataset_weights.get(ds) {
            Some(w) if w.is_finite() && *w >= 0.0 => {}
            _ => {
                return Err(NnError::InvalidConfig(format!(
                    "dataset `{ds}` (of scene {}) has no sampling weight",
                    s.name
                )))
            }
        }
        match pairs
            .iter_mut()
            .find(|(pd, idx)| pd == ds && scenes[idx[0]].name == s.name)
        {
            Some((_, idx)) => idx.push(i),
            None => pairs.push((ds.clone(), vec![i])),
        }
    }
    if !pairs
        .iter()
        .any(|(ds, _)| config.dataset_weights.get(ds).is_some_and(|w| *w > 0.0))
    {
        return Err(NnError::InvalidConfig(
            "no training dataset has a positive sampling weight".into(),
        ));
    }
    Ok(pairs)
}

/// Crops drawn per image pair of a dense step before the pair is skipped.
pub const CROP_TRIES: usize = 4;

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
    /// A strided baseline of Table 1 with burn's autodiff ([`StridedTrainer`]).
    Strided(StridedTrainer),
}

/// Writes a burn trainer's training record (`train_state.bpk`, with the parameter ids the
/// optimizer state refers to) and its optimizer state (`optimizer.bpk`) into `dir`.
fn save_burn_state<M: Module>(
    dir: &std::path::Path,
    net: &M,
    optim: &burn::optim::ModuleOptimizer,
) -> Result<(), NnError> {
    let rec = dir.join("train_state.bpk");
    let tmp = dir.join(".train_state.bpk.tmp");
    net.clone()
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
    let path = dir.join("optimizer.bpk");
    optim.save(&path).map_err(|e| NnError::Weights {
        path: path.clone(),
        message: e.to_string(),
    })?;
    Ok(())
}

/// A burn trainer's network and optimizer state from [`save_burn_state`]'s files in `dir`.
fn load_burn_state<M: Module>(
    dir: &std::path::Path,
    net: &M,
    optim: &mut burn::optim::ModuleOptimizer,
    fresh: burn::optim::ModuleOptimizer,
) -> Result<M, NnError> {
    let rec_path = dir.join("train_state.bpk");
    let record = burn::store::ModuleRecord::load(&rec_path).map_err(|e| NnError::Weights {
        path: rec_path.clone(),
        message: e.to_string(),
    })?;
    let net = net.clone().load_record(record);
    let optim_path = dir.join("optimizer.bpk");
    let old = std::mem::replace(optim, fresh);
    *optim = old.load(&optim_path).map_err(|e| NnError::Weights {
        path: optim_path.clone(),
        message: e.to_string(),
    })?;
    Ok(net)
}

impl RunTrainer {
    pub fn train_step(&mut self, batch: &[PatchTriplet]) -> f32 {
        match self {
            RunTrainer::Burn(t) => t.train_step(batch),
            RunTrainer::Fast(t) => t.train_step(batch),
            RunTrainer::Strided(t) => t.train_step(batch),
        }
    }

    /// One step on the triplets of dense crops.
    pub fn train_step_dense(&mut self, groups: &[DenseBatch]) -> Result<f32, NnError> {
        match self {
            RunTrainer::Burn(t) => t.train_step_dense(groups),
            RunTrainer::Fast(t) => t.train_step_dense(groups),
            RunTrainer::Strided(t) => Err(strided_dense(&t.strided.name)),
        }
    }

    pub fn evaluate(&self, batch: &[PatchTriplet]) -> (f32, f64) {
        match self {
            RunTrainer::Burn(t) => t.evaluate(batch),
            RunTrainer::Fast(t) => t.evaluate(batch),
            RunTrainer::Strided(t) => t.evaluate(batch),
        }
    }

    /// The current SDC-family network without autodiff (on the CPU device for the fast
    /// trainer); a strided one is [`Self::strided_net`].
    pub fn inference_net(&self) -> Result<SdcNet, NnError> {
        match self {
            RunTrainer::Burn(t) => Ok(t.inference_net()),
            RunTrainer::Fast(t) => Ok(t.to_net(&crate::nn::default_device())),
            RunTrainer::Strided(t) => Err(NnError::InvalidConfig(format!(
                "{} is a strided network, not an SDC-family one",
                t.strided.name
            ))),
        }
    }

    /// The current strided network without autodiff, if the run trains one.
    pub fn strided_net(&self) -> Option<StridedNet> {
        match self {
            RunTrainer::Strided(t) => Some(t.inference_net()),
            _ => None,
        }
    }

    /// Writes the current weights (`model.bpk` + `config.json`, loadable with `--weights`)
    /// into `dir`, whichever network the run trains.
    pub fn save_weights(
        &self,
        dir: &std::path::Path,
        config: &TrainConfig,
        overwrite: bool,
    ) -> Result<(), NnError> {
        match self {
            RunTrainer::Strided(t) => {
                crate::nn::save_strided_weights(dir, &t.inference_net(), &t.strided, overwrite)
            }
            _ => crate::nn::save_weights(dir, &self.inference_net()?, &config.net, overwrite),
        }
    }

    /// `burn-<device>`, `fast-<kernel>` or `burn-strided`.
    pub fn describe(&self) -> String {
        match self {
            RunTrainer::Burn(_) => "burn".into(),
            RunTrainer::Fast(t) => format!("fast-{}", t.tier()),
            RunTrainer::Strided(_) => "burn-strided".into(),
        }
    }
}

/// The dense sampler's refusal of a strided network.
fn strided_dense(name: &str) -> NnError {
    NnError::InvalidConfig(format!(
        "{name} is strided: its map is not one descriptor per pixel, so it trains on patch \
         triplets of its own patch side (--sampler patch), not dense crops"
    ))
}

/// A training run over scenes: chunked, shuffled triplet sampling and validation.
#[derive(Debug)]
pub struct TrainingRun {
    pub config: RunConfig,
    pub trainer: RunTrainer,
    train_scenes: Vec<(Scene, Activation, Activation)>,
    /// Image pairs (dataset, the scene index of each of its tasks), with `scene_datasets`.
    pairs: Vec<(String, Vec<usize>)>,
    validation: Vec<PatchTriplet>,
    pub state: RunState,
    /// Dense sampler: crops drawn without a usable triplet, per scene (skipped; a warning
    /// for the caller to print).
    pub skipped_crops: std::collections::BTreeMap<String, usize>,
    /// Triplets of the last step.
    pub last_triplets: usize,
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
        if !(0.0..super::MAX_WARP_GRADIENT).contains(&config.warp) {
            return Err(NnError::InvalidConfig(format!(
                "warp gradient {} is not in [0, {})",
                config.warp,
                super::MAX_WARP_GRADIENT
            )));
        }
        if let (Some(s), Sampler::Dense) = (&config.train.strided, config.sampler) {
            return Err(strided_dense(&s.name));
        }
        if config.sampler == Sampler::Dense {
            config.dense.validate().map_err(NnError::InvalidConfig)?;
            if config.warp > 0.0 {
                return Err(NnError::InvalidConfig(
                    "the warp augmentation deforms patches: it needs the patch sampler".into(),
                ));
            }
            config.dense.check_memory(&config.train.net)?;
        }
        // Some scene that can be drawn must yield triplets, or sampling could never fill a batch.
        let pairs = pairs_of(&config, &train_scenes)?;
        let weights = &config.scene_weights;
        let weighted = !pairs.is_empty()
            || weights.len() == train_scenes.len()
                && weights.iter().any(|v| v.is_finite() && *v > 0.0);
        let drawable = |i: usize| {
            if pairs.is_empty() {
                !weighted || (weights[i].is_finite() && weights[i] > 0.0)
            } else {
                config
                    .dataset_weights
                    .get(&config.scene_datasets[i])
                    .is_some_and(|w| *w > 0.0)
            }
        };
        let productive = train_scenes.iter().enumerate().any(|(i, s)| {
            drawable(i)
                && !crate::scene::triplets::sample_triplets(
                    s,
                    &crate::scene::triplets::TripletConfig {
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
        let side = config.train.patch_side();
        let (mean, std) = match &config.train.strided {
            Some(s) => (s.mean, s.std),
            None => (config.train.net.mean, config.train.net.std),
        };
        let pad = side / 2 + 1;
        let train_scenes = train_scenes
            .into_iter()
            .map(|s| {
                let a = prepare_input_norm(&s.first, mean, std, pad);
                let b = prepare_input_norm(&s.second, mean, std, pad);
                (s, a, b)
            })
            .collect();
        let mut validation = Vec::new();
        let per = config.val_triplets.div_ceil(validation_scenes.len().max(1));
        for (i, s) in validation_scenes.iter().enumerate() {
            let t = crate::scene::triplets::sample_triplets(
                s,
                &crate::scene::triplets::TripletConfig {
                    count: per,
                    seed: 0x5EED + i as u64,
                    ..Default::default()
                },
            );
            validation.extend(scene_patches_sized(s, mean, std, side, &t));
        }
        let trainer = if config.train.strided.is_some() {
            RunTrainer::Strided(StridedTrainer::new(config.train.clone(), device)?)
        } else {
            RunTrainer::Burn(Trainer::new(config.train.clone(), device)?)
        };
        let state = RunState {
            step: 0,
            rng: config.train.seed ^ 0x7121_9E7E,
            chunk: Vec::new(),
            decks: std::collections::BTreeMap::new(),
        };
        Ok(Self {
            config,
            trainer,
            train_scenes,
            pairs,
            validation,
            state,
            skipped_crops: Default::default(),
            last_triplets: 0,
        })
    }

    /// Trains with the dedicated trainer in `precision` from the current weights (call before
    /// the first step or [`Self::resume`]); errors name a missing bf16 unit.
    pub fn use_fast_trainer(&mut self, precision: crate::nn::Precision) -> Result<(), NnError> {
        if let Some(s) = &self.config.train.strided {
            return Err(NnError::InvalidConfig(format!(
                "{}: the fast trainer runs the SDC-family networks only; strided networks train \
                 with burn's autodiff (--backend burn, or wgpu)",
                s.name
            )));
        }
        let net = self.trainer.inference_net()?;
        self.trainer = RunTrainer::Fast(FastTrainer::from_net(
            &net,
            self.config.train.clone(),
            precision,
        )?);
        Ok(())
    }

    /// Starts from `net`'s weights with a fresh optimizer state, on whichever trainer the run
    /// steps with (`sdc train --init`); call before the first step.
    pub fn init_from(&mut self, net: &SdcNet) -> Result<(), NnError> {
        match &mut self.trainer {
            RunTrainer::Fast(t) => {
                let precision = precision_of(t);
                self.trainer = RunTrainer::Fast(FastTrainer::from_net(
                    net,
                    self.config.train.clone(),
                    precision,
                )?);
            }
            RunTrainer::Burn(t) => {
                let loaded = t.net.clone().load_record(net.clone().into_record());
                // `fork`, not `to_device`: the parameters become leaves of the autodiff device.
                t.net = loaded.fork(&t.device);
                t.optim = t.config.optimizer.init();
            }
            RunTrainer::Strided(t) => {
                return Err(NnError::InvalidConfig(format!(
                    "{}: SDC-family weights cannot start a strided network",
                    t.strided.name
                )))
            }
        }
        Ok(())
    }

    /// Starts a strided run from `net`'s weights with a fresh optimizer state (`sdc train
    /// --preset l2net --init`); call before the first step.
    pub fn init_strided_from(&mut self, net: &StridedNet) -> Result<(), NnError> {
        match &mut self.trainer {
            RunTrainer::Strided(t) => {
                t.init_from(net);
                Ok(())
            }
            _ => Err(NnError::InvalidConfig(format!(
                "{}: strided weights cannot start an SDC-family network",
                self.config.train.net.name
            ))),
        }
    }

    /// Starts the fast trainer from `net`'s weights (fresh Adam state).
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

    /// Index of a training scene to sample: by dataset, pair and task (`scene_datasets`), else
    /// drawn with `scene_weights` (uniform without).
    fn pick_scene(&mut self, rng: &mut crate::imgproc::Rng) -> usize {
        if !self.pairs.is_empty() {
            return self.pick_by_dataset(rng);
        }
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

    fn pick_by_dataset(&mut self, rng: &mut crate::imgproc::Rng) -> usize {
        // The datasets present, with their weights (checked positive somewhere in `new`).
        let mut present: Vec<(&str, f64)> = Vec::new();
        for (d, _) in &self.pairs {
            if present.last().is_none_or(|(p, _)| *p != d.as_str())
                && !present.iter().any(|(p, _)| *p == d.as_str())
            {
                let w = self.config.dataset_weights.get(d).copied().unwrap_or(0.0);
                present.push((d.as_str(), w));
            }
        }
        let total: f64 = present.iter().map(|(_, w)| w).sum();
        let mut t = rng.uniform() * total;
        let mut dataset = present[present.len() - 1].0;
        for (d, w) in &present {
            if *w > 0.0 {
                if t < *w {
                    dataset = d;
                    break;
                }
                t -= w;
            }
        }
        let dataset = dataset.to_string();
        let deck = self.state.decks.entry(dataset.clone()).or_default();
        if deck.is_empty() {
            deck.extend(
                self.pairs
                    .iter()
                    .enumerate()
                    .filter(|(_, (d, _))| *d == dataset)
                    .map(|(i, _)| i),
            );
            for k in (1..deck.len()).rev() {
                deck.swap(k, rng.below(k + 1));
            }
        }
        let pair = deck.pop().expect("a dataset present has pairs");
        let tasks = &self.pairs[pair].1;
        tasks[rng.below(tasks.len())]
    }

    /// Samples the next chunk: image pairs drawn by [`Self::pick_scene`], `triplets_per_image`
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
            let t = crate::scene::triplets::sample_triplets(
                &self.train_scenes[i].0,
                &crate::scene::triplets::TripletConfig {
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

    /// One step; returns the mean loss of its triplets. A non-finite loss or gradient stops
    /// the run ([`NnError::Diverged`]); the dense sampler errs when no crop of the drawn
    /// scenes holds a usable triplet.
    pub fn step(&mut self) -> Result<f32, NnError> {
        let loss = match self.config.sampler {
            Sampler::Patch => self.patch_step(),
            Sampler::Dense => self.dense_step()?,
        };
        if !loss.is_finite() {
            return Err(NnError::Diverged {
                step: self.state.step + 1,
                what: format!("loss {loss} (or a non-finite gradient)"),
            });
        }
        self.state.step += 1;
        Ok(loss)
    }

    /// One step of the dense sampler: `pairs_per_step` image pairs drawn like the patch
    /// sampler's, one crop each (up to [`CROP_TRIES`] per pair until one holds a usable
    /// triplet), every crop's triplets in one step.
    fn dense_step(&mut self) -> Result<f32, NnError> {
        let mut rng = crate::imgproc::Rng::new(self.state.rng);
        let rf = self.config.train.net.receptive_field();
        let pad = rf / 2 + 1;
        let want = self.config.dense.pairs_per_step;
        let mut crops = Vec::with_capacity(want);
        let mut magnitude = None;
        let mut draws = 0usize;
        while crops.len() < want {
            draws += 1;
            if draws > 64 * want {
                let names: Vec<&str> = self.skipped_crops.keys().map(String::as_str).collect();
                return Err(NnError::Training(format!(
                    "the dense sampler found no usable triplet in {CROP_TRIES} crops of each of \
                     {} drawn image pairs ({}): no reference pixel with a visible GT match \
                     inside a crop's window",
                    draws - 1,
                    names.join(", ")
                )));
            }
            let i = self.pick_scene(&mut rng);
            let (scene, a, b) = &self.train_scenes[i];
            let dc = &self.config.dense;
            match draw_crop(
                scene,
                (a, b),
                pad,
                rf,
                dc,
                CROP_TRIES,
                &mut rng,
                &mut magnitude,
            ) {
                Some(crop) => crops.push(crop),
                None => *self.skipped_crops.entry(scene.name.clone()).or_default() += 1,
            }
        }
        self.state.rng = rng.next_u64();
        let groups = group_crops(crops);
        self.last_triplets = groups.iter().map(|g| g.triplets.len()).sum();
        self.trainer.train_step_dense(&groups)
    }

    /// One step of the patch sampler; returns the batch loss.
    fn patch_step(&mut self) -> f32 {
        if self.state.chunk.len() < self.config.train.batch {
            self.refill();
        }
        let rf = self.config.train.patch_side();
        let pad = rf / 2 + 1;
        let (g, step) = (self.config.warp, self.state.step as u64);
        let seed = self.config.train.seed;
        let batch: Vec<PatchTriplet> = (0..self.config.train.batch)
            .filter_map(|_| self.state.chunk.pop())
            .enumerate()
            .map(|(k, (i, t))| {
                let (scene, a, b) = &self.train_scenes[i];
                let warp = if g > 0.0 {
                    let mut rng = crate::imgproc::Rng::new(
                        seed ^ step.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ ((k as u64) << 48),
                    );
                    random_warp(&mut rng, scene.task, g)
                } else {
                    IDENTITY
                };
                PatchTriplet {
                    reference: cut_patch(a, pad, rf, t.reference),
                    positive: cut_patch_warped(b, pad, rf, t.positive, warp),
                    negative: cut_patch_warped(b, pad, rf, t.negative, warp),
                }
            })
            .collect();
        self.last_triplets = batch.len();
        self.trainer.train_step(&batch)
    }

    /// Validation loss and accuracy (`None` without validation scenes). A non-finite loss
    /// (finite weights whose features overflow after a huge step) is [`NnError::Diverged`]
    /// at the current step, as a non-finite training loss is in [`Self::step`].
    pub fn validate(&self) -> Result<Option<(f32, f64)>, NnError> {
        if self.validation.is_empty() {
            return Ok(None);
        }
        let (mut loss, mut correct, mut n) = (0.0f64, 0.0f64, 0usize);
        for b in self.validation.chunks(64) {
            let (l, acc) = self.trainer.evaluate(b);
            loss += f64::from(l) * b.len() as f64;
            correct += acc * b.len() as f64 / 100.0;
            n += b.len();
        }
        let loss = (loss / n as f64) as f32;
        if !loss.is_finite() {
            return Err(NnError::Diverged {
                step: self.state.step,
                what: format!(
                    "validation loss {loss} (the weights after this step overflow float32)"
                ),
            });
        }
        Ok(Some((loss, 100.0 * correct / n as f64)))
    }

    /// Saves weights (`model.bpk` + `config.json`, loadable with `--weights`), the training
    /// record (`train_state.bpk`, with the parameter ids the optimizer state refers to), the
    /// optimizer and the run state into `dir`.
    pub fn checkpoint(&self, dir: &std::path::Path) -> Result<(), NnError> {
        self.trainer.save_weights(dir, &self.config.train, true)?;
        match &self.trainer {
            RunTrainer::Burn(trainer) => save_burn_state(dir, &trainer.net, &trainer.optim)?,
            RunTrainer::Strided(trainer) => save_burn_state(dir, &trainer.net, &trainer.optim)?,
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
        if let Some(s) = &self.config.train.strided {
            crate::nn::strided_weights::check_strided_config(&dir.join("config.json"), s)?;
        } else {
            let config = crate::nn::weights::read_config(&dir.join("config.json"))?;
            if config.blocks != self.config.train.net.blocks {
                return Err(NnError::Config {
                    path: dir.join("config.json"),
                    message: "the checkpoint is for another architecture".into(),
                });
            }
        }
        let state_path = dir.join("state.json");
        let bytes = crate::io::read_bytes(&state_path, &crate::io::Limits::default())?;
        let state: RunState = serde_json::from_slice(&bytes).map_err(|e| NnError::Config {
            path: state_path.clone(),
            message: e.to_string(),
        })?;
        match &mut self.trainer {
            RunTrainer::Burn(trainer) => {
                let fresh = trainer.config.optimizer.init();
                trainer.net = load_burn_state(dir, &trainer.net, &mut trainer.optim, fresh)?;
                trainer.step = state.step;
            }
            RunTrainer::Strided(trainer) => {
                let fresh = trainer.config.optimizer.init();
                trainer.net = load_burn_state(dir, &trainer.net, &mut trainer.optim, fresh)?;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::test_util::{max_abs_diff, run_config, scene, serial, small_net};

    #[test]
    fn resumed_run_continues_exactly() -> Result<(), Box<dyn std::error::Error>> {
        let _serial = serial();
        let device = crate::nn::default_device();
        let img = scene().first;
        let describe = |r: &TrainingRun| -> Result<crate::image::Image<f32>, NnError> {
            Ok(
                crate::nn::DenseSdc::new(small_net(), r.trainer.inference_net()?, device.clone())
                    .describe(&img),
            )
        };
        // Straight through: 4 steps (two chunks).
        let mut a = TrainingRun::new(run_config(), vec![scene()], &[scene()], &device)?;
        for _ in 0..4 {
            a.step()?;
        }
        // Three steps (mid-chunk), checkpoint, resume in a new run, one more.
        let dir = tempfile::tempdir()?;
        let mut b = TrainingRun::new(run_config(), vec![scene()], &[scene()], &device)?;
        b.step()?;
        b.step()?;
        b.step()?;
        b.checkpoint(dir.path())?;
        let mut c = TrainingRun::new(run_config(), vec![scene()], &[scene()], &device)?;
        c.resume(dir.path())?;
        assert_eq!(c.state.step, 3);
        c.step()?;
        let diff = max_abs_diff(&describe(&a)?, &describe(&c)?);
        assert!(diff < 1e-5, "resumed run differs by {diff}");
        assert!(a
            .validate()?
            .is_some_and(|(l, acc)| l.is_finite() && (0.0..=100.0).contains(&acc)));
        Ok(())
    }

    #[test]
    fn fast_trainer_run_resumes_exactly() -> Result<(), Box<dyn std::error::Error>> {
        let device = crate::nn::default_device();
        let img = scene().first;
        let describe = |r: &TrainingRun| -> Result<crate::image::Image<f32>, NnError> {
            Ok(
                crate::nn::DenseSdc::new(small_net(), r.trainer.inference_net()?, device.clone())
                    .describe(&img),
            )
        };
        let new_run = || -> Result<TrainingRun, NnError> {
            let mut r = TrainingRun::new(run_config(), vec![scene()], &[scene()], &device)?;
            r.use_fast_trainer(crate::nn::Precision::default_for_cpu())?;
            Ok(r)
        };
        let mut a = new_run()?;
        let first = a.step()?;
        for _ in 0..3 {
            a.step()?;
        }
        let dir = tempfile::tempdir()?;
        let mut b = new_run()?;
        for _ in 0..3 {
            b.step()?;
        }
        b.checkpoint(dir.path())?;
        assert!(dir.path().join(FAST_OPTIMIZER).is_file());
        let mut c = new_run()?;
        c.resume(dir.path())?;
        assert_eq!(c.state.step, 3);
        c.step()?;
        let (da, dc) = (describe(&a)?, describe(&c)?);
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
    fn strided_run_checkpoints_loadable_weights_and_resumes_exactly(
    ) -> Result<(), Box<dyn std::error::Error>> {
        let _serial = serial();
        let device = crate::nn::default_device();
        let img = scene().first;
        let strided = crate::nn::StridedNetConfig::l2net();
        let config = || {
            let mut c = run_config();
            let mut train = TrainConfig::strided_for_steps(strided.clone(), 8);
            train.batch = 8;
            c.train = train;
            c
        };
        let describe = |net: StridedNet| {
            crate::nn::StridedDense::new(strided.clone(), net, device.clone()).describe(&img)
        };
        let net_of = |r: &TrainingRun| r.trainer.strided_net().ok_or("a strided run");
        let mut a = TrainingRun::new(config(), vec![scene()], &[scene()], &device)?;
        assert_eq!(a.validation[0].reference.len(), 3 * 32 * 32);
        for _ in 0..4 {
            a.step()?;
        }
        let dir = tempfile::tempdir()?;
        let mut b = TrainingRun::new(config(), vec![scene()], &[scene()], &device)?;
        for _ in 0..3 {
            b.step()?;
        }
        b.checkpoint(dir.path())?;
        // The checkpoint's weights are the run's, loadable as `--weights`.
        let loaded = crate::nn::load_strided_weights(dir.path(), &strided, &device)?;
        assert_eq!(
            describe(loaded)?.as_slice(),
            describe(net_of(&b)?)?.as_slice()
        );
        let mut c = TrainingRun::new(config(), vec![scene()], &[scene()], &device)?;
        c.resume(dir.path())?;
        assert_eq!(c.state.step, 3);
        c.step()?;
        let diff = max_abs_diff(&describe(net_of(&a)?)?, &describe(net_of(&c)?)?);
        assert!(diff < 1e-5, "resumed strided run differs by {diff}");
        assert!(a.validate()?.is_some_and(|(l, _)| l.is_finite()));
        // Neither the fast trainer, SDC-family weights nor the dense sampler for it.
        assert!(a.use_fast_trainer(crate::nn::Precision::Fp32).is_err());
        assert!(a.init_from(&small_net().init_seeded(&device, 0)).is_err());
        let mut dense = config();
        dense.sampler = Sampler::Dense;
        let e = TrainingRun::new(dense, vec![scene()], &[], &device).expect_err("dense");
        assert!(e.to_string().contains("l2net is strided"), "{e}");
        // A checkpoint of another architecture is refused.
        let mut other = config();
        other.train.strided = Some(crate::nn::StridedNetConfig::ffcnn());
        let mut d = TrainingRun::new(other, vec![scene()], &[], &device)?;
        let e = d
            .resume(dir.path())
            .expect_err("l2net checkpoint for ffcnn");
        assert!(e.to_string().contains("`l2net`"), "{e}");
        Ok(())
    }

    #[test]
    fn datasets_are_drawn_by_weight_pairs_without_repeat_tasks_at_random(
    ) -> Result<(), Box<dyn std::error::Error>> {
        let device = crate::nn::default_device();
        let named = |n: &str| {
            let mut s = scene();
            s.name = n.into();
            s
        };
        // Dataset a: pair a/0 with two tasks (scenes 0 and 1) and pair a/1; dataset b: b/0.
        let scenes = vec![named("a/0"), named("a/0"), named("a/1"), named("b/0")];
        let mut config = run_config();
        config.scene_datasets = ["a", "a", "a", "b"].map(String::from).to_vec();
        config.dataset_weights = [("a".to_string(), 3.0), ("b".to_string(), 1.0)].into();
        let mut run = TrainingRun::new(config.clone(), scenes.clone(), &[], &device)?;
        assert_eq!(run.pairs.len(), 3);
        let mut rng = crate::imgproc::Rng::new(9);
        let mut count = [0usize; 4];
        let mut a_pairs = Vec::new();
        for _ in 0..4000 {
            let i = run.pick_scene(&mut rng);
            count[i] += 1;
            if i < 3 {
                a_pairs.push(usize::from(i == 2));
            }
        }
        let share_b = count[3] as f64 / 4000.0;
        assert!((share_b - 0.25).abs() < 0.03, "dataset b share {share_b}");
        // Within a pass over dataset a each pair comes once: every aligned window of two holds
        // both pairs.
        assert!(
            a_pairs.chunks_exact(2).all(|w| w[0] != w[1]),
            "a pair repeated within a pass"
        );
        // The two tasks of pair a/0 are both drawn, about equally.
        let (t0, t1) = (count[0] as f64, count[1] as f64);
        assert!((t0 / (t0 + t1) - 0.5).abs() < 0.05, "tasks {t0} / {t1}");
        // A dataset without a weight is refused, naming it.
        config.dataset_weights.remove("b");
        let e = TrainingRun::new(config, scenes, &[], &device).expect_err("b has no weight");
        assert!(e.to_string().contains("`b`"), "{e}");
        Ok(())
    }
}
