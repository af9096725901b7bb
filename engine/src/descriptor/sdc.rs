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
        checked_float_map(self.name(), self.dense.describe(image))
    }
}

/// A learned descriptor's map as a [`FeatureMap`] (L2), refused when a value is not finite:
/// finite weights can still overflow float32 inside a network (e.g. weights scaled by 1e18),
/// and a map with a non-finite value would give matchers silent garbage.
pub(super) fn checked_float_map(
    name: &str,
    map: Image<f32>,
) -> Result<FeatureMap, DescriptorError> {
    if let Some(i) = map.as_slice().iter().position(|v| !v.is_finite()) {
        let c = map.channels().max(1);
        let (x, y) = ((i / c) % map.width().max(1), (i / c) / map.width().max(1));
        return Err(DescriptorError::Failed {
            descriptor: name.to_string(),
            message: format!(
                "the network's features are not finite ({} at pixel ({x}, {y})): the weights overflow float32",
                map.as_slice()[i]
            ),
        });
    }
    Ok(FeatureMap {
        features: Features::Float(map),
        distance: Distance::L2,
        native_elas_costs: false,
    })
}
