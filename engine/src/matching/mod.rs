//! Matchers: they take two [`FeatureMap`](crate::descriptor::FeatureMap)s and return a
//! disparity map or flow field with NaN where they give no estimate.

pub mod elas;
pub mod sgm;
pub mod wta;

use thiserror::Error;

pub use elas::{elas_stereo, ElasConfig, ElasOutput};
pub use sgm::{sgm_stereo, CostMapping, SgmConfig};
pub use wta::{wta_stereo, WtaConfig};

/// Errors from matchers.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum MatchError {
    #[error("feature maps differ: {0}")]
    Incompatible(String),
    #[error("invalid parameter {name}: {message}")]
    InvalidParameter { name: &'static str, message: String },
}
