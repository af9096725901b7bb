//! The SDC descriptor network: burn modules ([`model`]), dense tiled inference ([`dense`]), a
//! dedicated fast CPU inference path ([`fast`]) and weights in and out ([`weights`]).

pub mod bf16;
pub mod dense;
pub mod fast;
pub mod fast_strided;
pub mod model;
pub(crate) mod pool;
pub mod shipped;
pub mod strided;
pub mod strided_weights;
pub mod weights;

pub use crate::kernels::matmul::{Precision, Tier};
pub use dense::{DenseSdc, InferenceBackend};
pub use model::{SdcBlock, SdcBlockConfig, SdcNet, SdcNetConfig};
pub use shipped::shipped_weights;
pub use strided::{StridedDense, StridedNet, StridedNetConfig};
pub use strided_weights::{load_strided_weights, save_strided_weights};
pub use weights::{
    average_weights, load_weights, random_weights, safetensors_bytes, save_safetensors,
    save_weights, NnError,
};

/// The CPU device used by default (burn's `flex` backend).
pub fn default_device() -> burn::tensor::Device {
    burn::tensor::Device::flex()
}

/// Devices by name: `flex` (CPU, the default) and, with the `wgpu` cargo feature, `wgpu`
/// (burn's wgpu backend on the adapter wgpu prefers, e.g. a discrete GPU).
pub fn device_by_name(name: &str) -> Result<burn::tensor::Device, NnError> {
    match name {
        "flex" | "cpu" => Ok(default_device()),
        #[cfg(feature = "wgpu")]
        "wgpu" => Ok(burn::tensor::Device::wgpu(burn::tensor::DeviceKind::DefaultDevice)),
        #[cfg(not(feature = "wgpu"))]
        "wgpu" => Err(NnError::InvalidConfig(
            "device `wgpu` needs a build with the `wgpu` cargo feature (cargo build --release --features wgpu)".into(),
        )),
        other => Err(NnError::InvalidConfig(format!(
            "unknown device `{other}` (flex, wgpu)"
        ))),
    }
}

#[cfg(test)]
mod tests;
