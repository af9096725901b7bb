//! CENSUS: the 9x7 center-symmetric census transform used by the reference SGM the paper
//! compared with (gishi523/semi-global-matching, `SYMMETRIC_CENSUS_9x7`), Hamming distance.
//!
//! Each of the 31 bits compares a pixel of the 9x7 window with its mirror image through the
//! centre (`I(u + du, v + dv) > I(u - du, v - dv)`): the upper 3 rows fully and the left half of
//! the centre row. Unlike the reference, which leaves a border of 4/3 pixels at zero, the image is
//! extended by edge replication so every pixel gets a code.

use super::{binary_feature_map, Descriptor, DescriptorError, Distance, FeatureMap};
use crate::image::Image;

/// Parameters of [`Census`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct CensusConfig {
    /// Window width (odd). Default 9, as the reference SGM.
    pub width: usize,
    /// Window height (odd). Default 7.
    pub height: usize,
}

impl Default for CensusConfig {
    fn default() -> Self {
        Self {
            width: 9,
            height: 7,
        }
    }
}

/// The center-symmetric census descriptor.
#[derive(Debug, Clone)]
pub struct Census {
    config: CensusConfig,
    /// Pixel offsets `(du, dv)` whose comparison with `(-du, -dv)` gives one bit each.
    pairs: Vec<(isize, isize)>,
}

impl Census {
    /// Fails for even or too large windows (over 64 bits per word is fine, but over 1024 bits is
    /// not a census any more).
    pub fn new(config: CensusConfig) -> Result<Self, DescriptorError> {
        let bad = |m: &str| DescriptorError::Failed {
            descriptor: "census".into(),
            message: m.into(),
        };
        if config.width.is_multiple_of(2) || config.height.is_multiple_of(2) {
            return Err(bad("window sides must be odd"));
        }
        if config.width * config.height > 2049 {
            return Err(bad("window over 2049 pixels"));
        }
        let (ru, rv) = ((config.width / 2) as isize, (config.height / 2) as isize);
        let mut pairs = Vec::new();
        for dv in -rv..=-1 {
            for du in -ru..=ru {
                pairs.push((du, dv));
            }
        }
        for du in -ru..=-1 {
            pairs.push((du, 0));
        }
        Ok(Self { config, pairs })
    }

    pub fn config(&self) -> &CensusConfig {
        &self.config
    }

    /// Number of bits (31 for 9x7).
    pub fn bits(&self) -> usize {
        self.pairs.len()
    }
}

impl Default for Census {
    fn default() -> Self {
        Self::new(CensusConfig::default()).expect("the default window is valid")
    }
}

impl Descriptor for Census {
    fn name(&self) -> &str {
        "census"
    }

    fn dim(&self) -> usize {
        self.bits()
    }

    fn distance(&self) -> Distance {
        Distance::Hamming
    }

    fn describe(&self, image: &Image<f32>) -> Result<FeatureMap, DescriptorError> {
        let gray = image.to_gray_u8();
        let (w, h) = gray.size();
        let src = gray.as_slice();
        let at = |x: isize, y: isize| -> u8 {
            src[y.clamp(0, h as isize - 1) as usize * w + x.clamp(0, w as isize - 1) as usize]
        };
        binary_feature_map(w, h, self.bits(), |x, y, k| {
            let (du, dv) = self.pairs[k];
            at(x + du, y + dv) > at(x - du, y - dv)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn textured(w: usize, h: usize, shift: usize) -> Image<f32> {
        Image::from_fn(w, h, 1, |x, y, _| {
            let x = x + shift;
            (((x * 7 + y * 13) ^ (x * y)) % 97) as f32 / 97.0
        })
        .expect("valid size")
    }

    #[test]
    fn has_31_bits() {
        assert_eq!(Census::default().bits(), 31);
    }

    #[test]
    fn invariant_to_monotonic_intensity_changes() -> Result<(), DescriptorError> {
        let img = textured(20, 15, 0);
        // A gamma curve keeps the order of gray values; its slope stays >= 0.8, so the source's
        // gray levels (1/97 apart) stay distinct after 8-bit quantisation.
        let changed = img.map(|v| v.powf(0.8));
        let c = Census::default();
        let a = c.describe(&img)?;
        let b = c.describe(&changed)?;
        for y in 0..15 {
            for x in 0..20 {
                assert_eq!(a.distance_to((x, y), &b, (x, y)), 0.0, "({x}, {y})");
            }
        }
        Ok(())
    }

    #[test]
    fn shifted_image_matches_at_the_shift() -> Result<(), DescriptorError> {
        let left = textured(40, 12, 3);
        let right = textured(40, 12, 0);
        let c = Census::default();
        let (a, b) = (c.describe(&left)?, c.describe(&right)?);
        // left(x) = right(x + 3): the right match of left pixel x is at x + 3 = x - d, d = -3;
        // check the distance is zero there and positive at another offset.
        assert_eq!(a.distance_to((20, 6), &b, (23, 6)), 0.0);
        assert!(a.distance_to((20, 6), &b, (21, 6)) > 0.0);
        Ok(())
    }
}
