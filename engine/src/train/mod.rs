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
mod run;
mod step;
#[cfg(test)]
mod test_util;

pub use data::{cut_patch, scene_patches, PatchTriplet};
pub use run::{RunConfig, RunState, RunTrainer, TrainingRun, FAST_OPTIMIZER};
pub use step::Trainer;

use crate::nn::SdcNetConfig;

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
#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn learning_rate_decays_continuously() {
        let c = TrainConfig::new(SdcNetConfig::tiny(), 1000);
        assert_eq!(c.learning_rate_at(0), 0.001);
        assert!((c.learning_rate_at(100) - 0.0007).abs() < 1e-12);
        assert!(c.learning_rate_at(50) < 0.001 && c.learning_rate_at(50) > 0.0007);
    }
}
