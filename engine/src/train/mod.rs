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
mod data;
pub mod dense;
pub mod families;
pub mod fast;
mod run;
mod step;
mod strided;
pub mod synthetic;
#[cfg(test)]
mod test_util;

pub use data::{
    cut_patch, cut_patch_warped, random_warp, scene_patches, scene_patches_sized, PatchTriplet,
    Warp, IDENTITY, MAX_WARP_GRADIENT,
};
pub use dense::{DenseConfig, Sampler};
pub use fast::{DenseBatch, DenseTriplet, FastTrainer, MapPoint};
pub use run::{RunConfig, RunState, RunTrainer, TrainingRun, CROP_TRIES, FAST_OPTIMIZER};
pub use step::Trainer;
pub use strided::StridedTrainer;

use burn::optim::AdamConfig;

use crate::nn::{SdcNetConfig, StridedNetConfig};

/// Parameters of a [`Trainer`] (and of the fast trainer): a burn `Config`, so every setting,
/// the optimizer's included, is written to a run's `train_config.json`.
#[derive(burn::config::Config, Debug)]
pub struct TrainConfig {
    pub net: SdcNetConfig,
    /// Multiply the learning rate by `decay` every `decay_every` steps, continuously
    /// (`lr * decay^(step / decay_every)`). Paper: 0.7 every 100 k of 1 M steps.
    pub decay_every: f64,
    /// Triplets per step. Default 32 (the paper's batch).
    #[config(default = 32)]
    pub batch: usize,
    /// Initial learning rate. Default 0.001 (the paper's 0.01 diverges in short runs; see the
    /// module docs).
    #[config(default = 0.001)]
    pub learning_rate: f64,
    /// Default 0.7 (the paper's).
    #[config(default = 0.7)]
    pub decay: f64,
    /// Hinge threshold tau. Default 0.3.
    #[config(default = 0.3)]
    pub tau: f32,
    /// Hinge margin m. Default 1.0 (Bailer et al.).
    #[config(default = 1.0)]
    pub margin: f32,
    #[config(default = 0)]
    pub seed: u64,
    /// Adam (burn's; β 0.9 / 0.999, ε 1e-5 by default). The fast trainer implements the same
    /// rule with these β and ε, without weight decay, gradient clipping or AMSGrad.
    #[config(default = "AdamConfig::new()")]
    pub optimizer: AdamConfig,
    /// A strided baseline of Table 1 to train instead of `net` (`sdc train --preset l2net`
    /// and the others): patch triplets of its own patch side through burn's autodiff
    /// ([`StridedTrainer`]). `net` is then unused (it keeps SDC's preset); the strided presets
    /// share SDC's input normalisation. Default: none (train `net`).
    #[config(default = "None")]
    pub strided: Option<StridedNetConfig>,
}

impl TrainConfig {
    /// Defaults for `net`, with the decay period scaled to `steps` (the paper's 100 k of 1 M).
    pub fn for_steps(net: SdcNetConfig, steps: usize) -> Self {
        Self::new(net, (steps as f64 / 10.0).max(1.0))
    }

    /// A strided network's config for `preset` (`l2net`, `patchbatch`, `2stream`, `ffcnn`),
    /// with the defaults of [`Self::for_steps`].
    pub fn strided_for_steps(strided: StridedNetConfig, steps: usize) -> Self {
        let mut c = Self::for_steps(SdcNetConfig::sdc(), steps);
        c.strided = Some(strided);
        c
    }

    /// The side of the patches a triplet is cut to: the strided network's patch, else the
    /// receptive field of `net`.
    pub fn patch_side(&self) -> usize {
        self.strided
            .as_ref()
            .map_or_else(|| self.net.receptive_field(), |s| s.patch)
    }

    /// The trained network's name.
    pub fn net_name(&self) -> &str {
        self.strided.as_ref().map_or(&self.net.name, |s| &s.name)
    }

    /// Checks that the batch, learning rate and decay are positive.
    pub fn validate_schedule(&self) -> Result<(), String> {
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if self.batch == 0 || !positive(self.learning_rate) || !positive(self.decay) {
            return Err("batch, learning rate and decay must be positive".into());
        }
        Ok(())
    }

    /// Learning rate at `step`.
    pub fn learning_rate_at(&self, step: usize) -> f64 {
        self.learning_rate * self.decay.powf(step as f64 / self.decay_every)
    }

    /// Adam's β1, β2 and ε, read from [`Self::optimizer`] (burn keeps them private to its
    /// config: its serialised form is the way to read them). Errors name an option the fast
    /// trainer does not implement.
    pub fn adam_parameters(&self) -> Result<(f32, f32, f32), String> {
        let v = serde_json::to_value(&self.optimizer).map_err(|e| e.to_string())?;
        let num = |k: &str| {
            v.get(k)
                .and_then(serde_json::Value::as_f64)
                .map(|x| x as f32)
                .ok_or_else(|| format!("Adam config without `{k}`"))
        };
        for k in ["weight_decay", "grad_clipping"] {
            if v.get(k).is_some_and(|x| !x.is_null()) {
                return Err(format!("the fast trainer has no Adam `{k}`"));
            }
        }
        if v.get("amsgrad").and_then(serde_json::Value::as_bool) == Some(true) {
            return Err("the fast trainer has no AMSGrad".into());
        }
        Ok((num("beta_1")?, num("beta_2")?, num("epsilon")?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn learning_rate_decays_continuously() {
        let c = TrainConfig::for_steps(SdcNetConfig::tiny(), 1000);
        assert_eq!(c.learning_rate_at(0), 0.001);
        assert!((c.learning_rate_at(100) - 0.0007).abs() < 1e-12);
        assert!(c.learning_rate_at(50) < 0.001 && c.learning_rate_at(50) > 0.0007);
    }

    #[test]
    fn the_optimizer_settings_are_part_of_the_config() {
        let c = TrainConfig::for_steps(SdcNetConfig::tiny(), 1000);
        assert_eq!(c.adam_parameters(), Ok((0.9, 0.999, 1e-5)));
        let json = serde_json::to_value(&c).expect("serialises");
        assert_eq!(json["optimizer"]["beta_2"], serde_json::json!(0.999f32));
        assert_eq!(json["batch"], 32);
        let back: TrainConfig = serde_json::from_value(json).expect("reads back");
        assert_eq!(back.decay_every, 100.0);
        let mut other = c.clone();
        other.optimizer = AdamConfig::new().with_beta_1(0.8).with_epsilon(1e-8);
        assert_eq!(other.adam_parameters(), Ok((0.8, 0.999, 1e-8)));
        other.optimizer = AdamConfig::new().with_amsgrad(true);
        assert!(other.adam_parameters().is_err());
    }
}
