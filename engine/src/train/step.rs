//! One optimisation step with burn's autodiff (the reference trainer; the dedicated one is
//! [`crate::nn::fast_train::FastTrainer`]).

use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};

use super::{PatchTriplet, TrainConfig};
use crate::nn::{NnError, SdcNet};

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
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if config.batch == 0 || !positive(config.learning_rate) || !positive(config.decay) {
            return Err(NnError::InvalidConfig(
                "batch, learning rate and decay must be positive".into(),
            ));
        }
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
    use crate::nn::{SdcBlockConfig, SdcNetConfig};
    use crate::train::scene_patches;
    use crate::train::test_util::{scene, serial};
    use crate::triplets::{sample_triplets, TripletConfig};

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
