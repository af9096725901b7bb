//! One optimisation step of a strided baseline of Table 1 ([`crate::nn::StridedNet`]) with
//! burn's autodiff: patch triplets cut to the network's own patch side (its paper's input
//! size), each patch described by [`crate::nn::StridedNet::forward_patches`], the same
//! thresholded hinge loss and Adam schedule as SDC ([`TrainConfig`]). Batch-normalised layers
//! (PatchBatch) use the batch's statistics while training and their running statistics in
//! [`StridedTrainer::evaluate`] and in the weights it hands out.

use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::tensor::Device;

use super::step::{descend, loss_and_accuracy, patch_input, triplet_loss};
use super::{PatchTriplet, TrainConfig};
use crate::nn::{NnError, StridedNet, StridedNetConfig};

/// A strided network, its Adam state and step count.
pub struct StridedTrainer {
    pub config: TrainConfig,
    /// The architecture trained (`config.strided`).
    pub strided: StridedNetConfig,
    /// On the autodiff device.
    pub net: StridedNet,
    pub(super) optim: ModuleOptimizer,
    pub step: usize,
    /// The autodiff device, and the device it wraps (for evaluation without autodiff).
    pub(super) device: Device,
    base: Device,
}

impl std::fmt::Debug for StridedTrainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StridedTrainer")
            .field("net", &self.strided.name)
            .field("step", &self.step)
            .finish_non_exhaustive()
    }
}

impl StridedTrainer {
    /// Seeded random weights of `config.strided` on `device` (made an autodiff device).
    pub fn new(config: TrainConfig, device: &Device) -> Result<Self, NnError> {
        let strided = config.strided.clone().ok_or_else(|| {
            NnError::InvalidConfig("a strided trainer needs a strided network".into())
        })?;
        if strided.layers.is_empty() || strided.patch == 0 {
            return Err(NnError::InvalidConfig(format!(
                "{}: a strided network needs layers and a patch side",
                strided.name
            )));
        }
        config.validate_schedule().map_err(NnError::InvalidConfig)?;
        let autodiff = device.clone().autodiff();
        let net = strided.init_seeded(&autodiff, config.seed);
        Ok(Self {
            optim: config.optimizer.init(),
            net,
            step: 0,
            device: autodiff,
            base: device.clone(),
            strided,
            config,
        })
    }

    /// Starts from `net`'s weights with a fresh optimizer state.
    pub fn init_from(&mut self, net: &StridedNet) {
        let loaded = self.net.clone().load_record(net.clone().into_record());
        // `fork`, not `to_device`: the parameters become leaves of the autodiff device.
        self.net = loaded.fork(&self.device);
        self.optim = self.config.optimizer.init();
    }

    /// One optimisation step on `batch`; returns the batch's mean loss before the update (a
    /// non-finite one is returned without an update).
    pub fn train_step(&mut self, batch: &[PatchTriplet]) -> f32 {
        let x = patch_input(batch, self.strided.patch, &self.device);
        let (loss, _, _) = triplet_loss(self.net.forward_patches(x), batch.len(), &self.config);
        descend(
            &mut self.optim,
            &mut self.net,
            &mut self.step,
            &self.config,
            loss,
        )
    }

    /// Mean loss and triplet accuracy (%) of `batch` with the inference network (running
    /// batch-norm statistics), no update.
    pub fn evaluate(&self, batch: &[PatchTriplet]) -> (f32, f64) {
        let x = patch_input(batch, self.strided.patch, &self.base);
        let f = self.inference_net().forward_patches(x);
        let (loss, dp, dn) = triplet_loss(f, batch.len(), &self.config);
        loss_and_accuracy(&loss, dp, dn)
    }

    /// The network without autodiff, for inference or saving.
    pub fn inference_net(&self) -> StridedNet {
        self.net.valid()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::triplets::{sample_triplets, TripletConfig};
    use crate::train::scene_patches_sized;
    use crate::train::test_util::{scene, serial};

    #[test]
    fn every_strided_preset_learns_on_patches_of_its_own_side() -> Result<(), NnError> {
        let _serial = serial();
        let s = scene();
        let triplets = sample_triplets(
            &s,
            &TripletConfig {
                count: 16,
                seed: 5,
                ..TripletConfig::default()
            },
        );
        for name in StridedNetConfig::PRESETS {
            let strided = StridedNetConfig::preset(name)
                .ok_or_else(|| NnError::InvalidConfig(format!("no preset {name}")))?;
            let side = strided.patch;
            let patches = scene_patches_sized(&s, strided.mean, strided.std, side, &triplets);
            assert_eq!(patches[0].reference.len(), 3 * side * side, "{name}");
            let mut cfg = TrainConfig::strided_for_steps(strided, 100);
            cfg.batch = 16;
            // 1e-3 (SDC's default) makes L2Net without batch norm oscillate here.
            cfg.learning_rate = 1e-4;
            let mut t = StridedTrainer::new(cfg, &crate::nn::default_device())?;
            // The training loss of one batch, stepped on repeatedly, falls (batch statistics
            // in training; the running ones of `evaluate` lag behind a few steps).
            let first = t.train_step(&patches);
            let mut last = first;
            for _ in 0..5 {
                last = t.train_step(&patches);
            }
            assert!(last < first, "{name}: loss {first} -> {last}");
            let (loss, acc) = t.evaluate(&patches);
            assert!(loss.is_finite() && (0.0..=100.0).contains(&acc), "{name}");
            assert_eq!(t.step, 6);
            // The weights written are the trained ones, batch-norm running statistics
            // included (they moved off their initial zeros).
            let net = t.inference_net();
            if let Some(norm) = net.streams[0].norms.first() {
                let mean = crate::nn::model::to_vec(norm.running_mean.value());
                assert!(
                    mean.iter().any(|v| *v != 0.0),
                    "{name}: running mean unchanged"
                );
            }
            let dir = tempfile::tempdir().map_err(|e| NnError::Training(e.to_string()))?;
            crate::nn::save_strided_weights(dir.path(), &net, &t.strided, false)?;
            let device = crate::nn::default_device();
            let loaded = crate::nn::load_strided_weights(dir.path(), &t.strided, &device)?;
            let describe = |net| {
                crate::nn::StridedDense::new(t.strided.clone(), net, device.clone())
                    .describe(&s.first)
            };
            assert_eq!(
                describe(loaded)?.as_slice(),
                describe(net)?.as_slice(),
                "{name}: reloaded weights differ"
            );
        }
        Ok(())
    }
}
