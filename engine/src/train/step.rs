//! One optimisation step with burn's autodiff (the reference trainer; the dedicated one is
//! [`crate::train::fast::FastTrainer`]).

use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};

use super::{PatchTriplet, TrainConfig};
use crate::nn::{NnError, SdcNet};
use crate::train::fast::{bilinear_taps, DenseBatch, MapPoint};

/// Network + optimizer state.
pub struct Trainer {
    pub config: TrainConfig,
    /// On the autodiff device.
    pub net: SdcNet,
    pub(super) optim: ModuleOptimizer,
    pub step: usize,
    pub(super) device: Device,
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
        config.validate_schedule().map_err(NnError::InvalidConfig)?;
        let device = device.clone().autodiff();
        let net = config.net.init_seeded(&device, config.seed);
        Ok(Self {
            optim: config.optimizer.init(),
            net,
            step: 0,
            device,
            config,
        })
    }

    /// The loss of a batch (no update), and its per-triplet `(d_pos², d_neg²)`.
    fn loss(&self, batch: &[PatchTriplet]) -> (Tensor<1>, Tensor<1>, Tensor<1>) {
        let x = patch_input(batch, self.config.net.receptive_field(), &self.device);
        let f = self.net.forward(x).flatten::<2>(1, 3); // [3n, dim]
        triplet_loss(f, batch.len(), &self.config)
    }

    /// The loss over the triplets of dense crops (the fast trainer's dense step, with burn's
    /// autodiff): each group's crops through the network at once, features gathered
    /// bilinearly before the normalisation.
    pub(crate) fn dense_loss(
        &self,
        groups: &[DenseBatch],
    ) -> Result<(Tensor<1>, Tensor<1>, Tensor<1>), NnError> {
        let rf = self.config.net.receptive_field();
        let mut parts: [Vec<Tensor<2>>; 3] = Default::default();
        for b in groups.iter().filter(|b| !b.triplets.is_empty()) {
            b.check(&self.config.net)?;
            if !b.candidates.is_empty() {
                return Err(NnError::InvalidConfig(
                    "hard negatives run on the fast trainer only (--backend fast)".into(),
                ));
            }
            let (w, h, n) = (b.width, b.height, b.images.len());
            let data: Vec<f32> = b.images.iter().flatten().copied().collect();
            let shape = [n, 3, h + rf - 1, w + rf - 1];
            let x = Tensor::<4>::from_data(TensorData::new(data, shape), &self.device);
            let f = self.net.features(x); // [n, dim, h, w]
            let dim = f.dims()[1];
            let f = f.permute([0, 2, 3, 1]).reshape([n * h * w, dim]);
            let gather = |pick: fn(&crate::train::fast::DenseTriplet) -> MapPoint| {
                // Four taps per point (weight 0 where a point has fewer).
                let mut idx = vec![vec![0i64; b.triplets.len()]; 4];
                let mut wts = vec![vec![0f32; b.triplets.len()]; 4];
                for (i, t) in b.triplets.iter().enumerate() {
                    let p = pick(t);
                    for (k, (x, y, wt)) in bilinear_taps(&p, w, h).into_iter().enumerate() {
                        idx[k][i] = ((p.image * h + y) * w + x) as i64;
                        wts[k][i] = wt;
                    }
                }
                let m = b.triplets.len();
                let mut acc: Option<Tensor<2>> = None;
                for (idx, wts) in idx.into_iter().zip(wts) {
                    let ix = Tensor::<1, burn::tensor::Int>::from_data(
                        TensorData::new(idx, [m]),
                        &self.device,
                    );
                    let wt = Tensor::<2>::from_data(TensorData::new(wts, [m, 1]), &self.device);
                    let v = f.clone().select(0, ix) * wt;
                    acc = Some(match acc {
                        Some(a) => a + v,
                        None => v,
                    });
                }
                let g = acc.expect("four taps");
                let norm = g
                    .clone()
                    .powi_scalar(2)
                    .sum_dim(1)
                    .add_scalar(crate::nn::model::NORM_EPS)
                    .sqrt();
                g.div(norm)
            };
            parts[0].push(gather(|t| t.reference));
            parts[1].push(gather(|t| t.positive));
            parts[2].push(gather(|t| t.negative));
        }
        if parts[0].is_empty() {
            return Err(NnError::Training(
                "a dense batch without any triplet".into(),
            ));
        }
        let [r, p, q] = parts.map(|v| Tensor::cat(v, 0));
        Ok(hinge(r, p, q, &self.config))
    }

    /// One optimisation step on the triplets of dense crops; returns their mean loss before
    /// the update.
    pub fn train_step_dense(&mut self, groups: &[DenseBatch]) -> Result<f32, NnError> {
        let (loss, _, _) = self.dense_loss(groups)?;
        Ok(self.descend(loss))
    }

    /// One optimisation step down `loss`; returns its value before the update (a non-finite
    /// one is returned without an update).
    fn descend(&mut self, loss: Tensor<1>) -> f32 {
        descend(
            &mut self.optim,
            &mut self.net,
            &mut self.step,
            &self.config,
            loss,
        )
    }

    /// Mean loss and triplet accuracy (%) over the triplets of dense crops, no update.
    pub fn evaluate_dense(&self, groups: &[DenseBatch]) -> Result<(f32, f64), NnError> {
        let (loss, dp, dn) = self.dense_loss(groups)?;
        Ok(loss_and_accuracy(&loss, dp, dn))
    }

    /// One optimisation step on `batch`; returns the batch's mean loss before the update.
    pub fn train_step(&mut self, batch: &[PatchTriplet]) -> f32 {
        let (loss, _, _) = self.loss(batch);
        self.descend(loss)
    }

    /// Mean loss and triplet accuracy (% with `d_pos < d_neg`) of `batch`, no update.
    pub fn evaluate(&self, batch: &[PatchTriplet]) -> (f32, f64) {
        let (loss, dp, dn) = self.loss(batch);
        loss_and_accuracy(&loss, dp, dn)
    }

    /// The network without autodiff, for inference or saving.
    pub fn inference_net(&self) -> SdcNet {
        self.net.valid()
    }
}

/// One optimizer step of `net` down `loss` at the schedule's learning rate for `step`, which
/// then counts on; returns the loss before the update (a non-finite one is returned without
/// an update).
pub(crate) fn descend<M: burn::module::Module>(
    optim: &mut ModuleOptimizer,
    net: &mut M,
    step: &mut usize,
    config: &TrainConfig,
    loss: Tensor<1>,
) -> f32 {
    let value = scalar(&loss);
    if !value.is_finite() {
        return value;
    }
    let grads = GradientsParams::from_grads(loss.backward(), &*net);
    let lr = config.learning_rate_at(*step);
    *net = optim.step(lr, net.clone(), grads);
    *step += 1;
    value
}

/// The patches of `batch` (`side x side` each) as one `[3n, 3, side, side]` input: all
/// references, then all positives, then all negatives.
pub(crate) fn patch_input(batch: &[PatchTriplet], side: usize, device: &Device) -> Tensor<4> {
    let n = batch.len();
    let mut data = Vec::with_capacity(3 * n * 3 * side * side);
    for t in batch {
        data.extend_from_slice(&t.reference);
    }
    for t in batch {
        data.extend_from_slice(&t.positive);
    }
    for t in batch {
        data.extend_from_slice(&t.negative);
    }
    Tensor::<4>::from_data(TensorData::new(data, [3 * n, 3, side, side]), device)
}

/// The thresholded hinge loss of the `[3n, dim]` descriptors of [`patch_input`]'s order
/// (mean, and per triplet `d_pos²`, `d_neg²`).
pub(crate) fn triplet_loss(
    f: Tensor<2>,
    n: usize,
    config: &TrainConfig,
) -> (Tensor<1>, Tensor<1>, Tensor<1>) {
    let dim = f.dims()[1];
    let r = f.clone().slice([0..n, 0..dim]);
    let p = f.clone().slice([n..2 * n, 0..dim]);
    let q = f.slice([2 * n..3 * n, 0..dim]);
    hinge(r, p, q, config)
}

/// The thresholded hinge loss of reference, positive and negative descriptors (module docs of
/// [`crate::train`]): its mean, and per triplet `d_pos²` and `d_neg²`.
fn hinge(
    r: Tensor<2>,
    p: Tensor<2>,
    q: Tensor<2>,
    config: &TrainConfig,
) -> (Tensor<1>, Tensor<1>, Tensor<1>) {
    let dp = (r.clone() - p).powi_scalar(2).sum_dim(1).flatten::<1>(0, 1);
    let dn = (r - q).powi_scalar(2).sum_dim(1).flatten::<1>(0, 1);
    let tau = config.tau;
    let loss = burn::tensor::activation::relu(dp.clone().sub_scalar(tau))
        + burn::tensor::activation::relu(dn.clone().neg().add_scalar(config.margin + tau));
    (loss.mean(), dp, dn)
}

/// Loss and accuracy (% of triplets with `d_pos < d_neg`) as numbers.
pub(crate) fn loss_and_accuracy(loss: &Tensor<1>, dp: Tensor<1>, dn: Tensor<1>) -> (f32, f64) {
    let (dp, dn) = (values(dp), values(dn));
    let ok = dp.iter().zip(&dn).filter(|(a, b)| a < b).count();
    (scalar(loss), 100.0 * ok as f64 / dp.len().max(1) as f64)
}

fn values(t: Tensor<1>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .unwrap_or_default()
}

pub(crate) fn scalar(t: &Tensor<1>) -> f32 {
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
    use crate::nn::{SdcBlockConfig, SdcNetConfig};
    use crate::scene::triplets::{sample_triplets, TripletConfig};
    use crate::train::scene_patches;
    use crate::train::test_util::{scene, serial};

    #[test]
    fn dense_step_matches_burn_autodiff_at_sub_pixel_points() -> Result<(), NnError> {
        // The fast trainer's dense gradients (bilinear gather and scatter between pixels)
        // against burn's autodiff through the same gather, from the same seeded weights.
        use crate::nn::Precision;
        use crate::train::fast::FastTrainer;
        let _serial = serial();
        let net = SdcNetConfig::new(
            "test".into(),
            vec![
                SdcBlockConfig::new(3, 8, 5, vec![1, 2]),
                SdcBlockConfig::new(16, 6, 3, vec![1, 3]),
            ],
        );
        let mut cfg = TrainConfig::for_steps(net.clone(), 10);
        cfg.seed = 21;
        let mut groups = Vec::new();
        for (salt, size) in [(1, (9, 6)), (2, (5, 7))] {
            let (mut b, _) = crate::train::fast::tests::dense_and_patches(&net, size, 12, salt);
            for (i, t) in b.triplets.iter_mut().enumerate() {
                let f = 0.37 * (i % 3) as f32;
                for p in [&mut t.reference, &mut t.positive, &mut t.negative] {
                    p.x = (p.x + f).min((size.0 - 1) as f32);
                    p.y = (p.y + 0.5 * f).min((size.1 - 1) as f32);
                }
            }
            groups.push(b);
        }
        let fast = FastTrainer::new(cfg.clone(), Precision::Fp32)?;
        let (loss, got) = fast.dense_gradients(&groups)?;
        let trainer = Trainer::new(cfg, &crate::nn::default_device())?;
        let (want_loss, _, _) = trainer.dense_loss(&groups)?;
        let value = scalar(&want_loss);
        assert!(
            (loss - value).abs() <= 1e-5 * value.abs().max(1e-3),
            "loss {loss} vs burn {value}"
        );
        let g = want_loss.backward();
        for (bi, (block, gb)) in trainer.net.blocks.iter().zip(&got).enumerate() {
            for (ci, (c, gc)) in block.convs.iter().zip(gb).enumerate() {
                let w = crate::nn::model::to_vec(
                    c.weight.val().grad(&g).expect("weight grad").flatten(0, 3),
                );
                let err = crate::train::fast::tests::max_relative_error(&gc.weight, &w);
                assert!(err <= 1e-4, "block {bi} conv {ci}: relative error {err}");
            }
        }
        // And burn's own dense step runs and learns on them.
        let mut trainer = trainer;
        let first = trainer.train_step_dense(&groups)?;
        for _ in 0..20 {
            trainer.train_step_dense(&groups)?;
        }
        let (after, _) = trainer.evaluate_dense(&groups)?;
        assert!(after < first, "burn dense: {first} -> {after}");
        Ok(())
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
        let mut cfg = TrainConfig::for_steps(net, 60);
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
