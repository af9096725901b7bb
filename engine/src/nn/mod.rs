//! The SDC descriptor network: burn modules ([`model`]), dense tiled inference ([`dense`]), a
//! dedicated fast CPU inference path ([`fast`]) and weights in and out ([`weights`]).

pub mod dense;
pub mod fast;
pub mod model;
pub mod weights;

pub use dense::{DenseSdc, InferenceBackend};
pub use model::{SdcBlock, SdcBlockConfig, SdcNet, SdcNetConfig};
pub use weights::{load_weights, random_weights, save_weights, NnError};

/// The CPU device used by default (burn's `flex` backend).
pub fn default_device() -> burn::tensor::Device {
    burn::tensor::Device::flex()
}

#[cfg(test)]
mod tests;
