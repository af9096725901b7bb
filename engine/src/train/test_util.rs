//! Shared fixtures of the training tests.

use super::{RunConfig, TrainConfig};
use crate::image::Image;
use crate::nn::SdcBlockConfig;
use crate::nn::SdcNetConfig;
use crate::scene::Scene;
use crate::scene::Task;

pub fn texture(x: usize, y: usize, c: usize) -> f32 {
    crate::imgproc::noise(x, y, c)
}

/// A stereo pair with constant disparity 3 over random texture.
pub fn scene() -> Scene {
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

pub fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

pub fn small_net() -> SdcNetConfig {
    SdcNetConfig::new(
        "test".into(),
        vec![
            SdcBlockConfig::new(3, 4, 3, vec![1, 2]),
            SdcBlockConfig::new(8, 4, 3, vec![1, 2]),
        ],
    )
}

pub fn run_config() -> RunConfig {
    let mut train = TrainConfig::for_steps(small_net(), 8);
    train.batch = 8;
    RunConfig {
        train,
        steps: 8,
        triplets_per_image: 20,
        chunk_batches: 2,
        val_every: 4,
        val_triplets: 40,
        scene_weights: Vec::new(),
        scene_datasets: Vec::new(),
        dataset_weights: Default::default(),
        warp: 0.0,
        sampler: Default::default(),
        dense: Default::default(),
    }
}

/// The largest element-wise difference of two feature maps.
pub fn max_abs_diff(a: &Image<f32>, b: &Image<f32>) -> f32 {
    a.as_slice()
        .iter()
        .zip(b.as_slice())
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max)
}
