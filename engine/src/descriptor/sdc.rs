//! SDC and Tiny as [`Descriptor`]s: dense inference of the [`crate::nn`] network, compared with
//! the L2 distance (the network's outputs are unit vectors, so L2 lies in `[0, 2]`).

use super::{Descriptor, DescriptorError, Distance, FeatureMap, Features};
use crate::image::Image;
use crate::nn::DenseSdc;

/// A trained (or seeded random) SDC network as a dense descriptor.
#[derive(Debug, Clone)]
pub struct SdcDescriptor {
    pub dense: DenseSdc,
}

impl SdcDescriptor {
    pub fn new(dense: DenseSdc) -> Self {
        Self { dense }
    }
}

impl Descriptor for SdcDescriptor {
    fn name(&self) -> &str {
        &self.dense.config.name
    }

    fn dim(&self) -> usize {
        self.dense.config.dim()
    }

    fn distance(&self) -> Distance {
        Distance::L2
    }

    fn peak_bytes_per_pixel(&self) -> usize {
        // Measured 487 B/px for Tiny (64 floats), 518 for SDC (128): the output and the
        // network's per-pixel input buffers; the layers run in bounded tiles.
        4 * self.dim() + 256
    }

    fn describe_unchecked(&self, image: &Image<f32>) -> Result<FeatureMap, DescriptorError> {
        if image.width() == 0 || image.height() == 0 {
            return Err(DescriptorError::Failed {
                descriptor: self.name().to_string(),
                message: "empty image".into(),
            });
        }
        Ok(FeatureMap {
            features: Features::Float(self.dense.describe(image)),
            distance: Distance::L2,
            native_elas_costs: false,
        })
    }
}
