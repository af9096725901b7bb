//! Evaluation: what a descriptor does on its own and inside a matcher, measured against the
//! ground truth, and written out. Everything here sits above the [`crate::registry`] (names and
//! the descriptor factory), the descriptors, the matchers and the scenes; nothing below imports
//! it.
//!
//! - [`stereo`]: describe → match → metrics for a stereo scene (`MatcherSettings`, the
//!   `StereoReport` of `sdc eval --json`);
//! - [`flow`]: the optical-flow stages (matching, filtered, interpolated) and the `FlowReport`;
//! - [`sceneflow`]: SceneFlowFields on KITTI quadruplets and the `SceneFlowReport`;
//! - [`descriptors`]: the paper's descriptor evaluation on triplets (accuracy, ROC, robustness);
//! - [`breakdown`]: metrics per bin of texture, edge distance, GT magnitude and border distance;
//! - [`analysis`]: shared PCA, cost curves and maps, difference maps, support-point overlays;
//! - [`metrics`]: EPE, bad-N, KITTI outliers, density per region;
//! - [`report`]: a run's outputs written to a folder as one run.

use thiserror::Error;

use crate::descriptor::DescriptorError;
use crate::matching::MatchError;
use crate::nn::NnError;
use crate::registry::RegistryError;

pub mod analysis;
pub mod breakdown;
pub mod descriptors;
pub mod flow;
pub mod metrics;
pub mod report;
pub mod sceneflow;
pub mod stereo;

/// Errors from an evaluation run.
#[derive(Debug, Error)]
pub enum EvalError {
    #[error(transparent)]
    Descriptor(#[from] DescriptorError),
    #[error(transparent)]
    Match(#[from] MatchError),
    /// An unknown name, or a descriptor that cannot be built as asked.
    #[error(transparent)]
    Registry(#[from] RegistryError),
    #[error(transparent)]
    Nn(#[from] NnError),
    #[error("{0}")]
    Unsupported(String),
    #[error("metrics: {0}")]
    Metrics(#[from] crate::image::ImageError),
    #[error(transparent)]
    Breakdown(#[from] breakdown::BreakdownError),
}
