//! BRIEF (Calonder et al., ECCV 2010): 256 binary intensity comparisons on a Gaussian-smoothed
//! patch, Hamming distance.
//!
//! Parameters of the paper's recommended variant: patch side S = 48 (as OpenCV's
//! `BriefDescriptorExtractor`), smoothing with a Gaussian of sigma 2 (9x9 support), test pairs
//! drawn i.i.d. from an isotropic Gaussian with variance S²/25 ("G II"), clipped to the patch.
//! The "standard random pattern" is drawn from our deterministic RNG with seed
//! [`BriefConfig::pattern_seed`] (OpenCV ships a table drawn the same way, not the same draw).
//! Dense: every pixel gets a code; samples outside the image use the nearest edge pixel.

use super::{binary_feature_map, Descriptor, DescriptorError, Distance, FeatureMap};
use crate::image::Image;
use crate::imgproc::{gaussian_blur, Rng};

/// Parameters of [`Brief`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BriefConfig {
    /// Number of tests (bits). Default 256.
    pub bits: usize,
    /// Patch side. Default 48.
    pub patch: usize,
    /// Pre-smoothing sigma. Default 2.
    pub sigma: f32,
    /// Seed of the test pattern. Default 0x0B1EF.
    pub pattern_seed: u64,
}

impl Default for BriefConfig {
    fn default() -> Self {
        Self {
            bits: 256,
            patch: 48,
            sigma: 2.0,
            pattern_seed: 0x0B1EF,
        }
    }
}

/// The BRIEF descriptor.
#[derive(Debug, Clone)]
pub struct Brief {
    config: BriefConfig,
    pairs: Vec<[(isize, isize); 2]>,
}

impl Brief {
    pub fn new(config: BriefConfig) -> Result<Self, DescriptorError> {
        if config.bits == 0 || config.patch < 3 {
            return Err(DescriptorError::Failed {
                descriptor: "brief".into(),
                message: "needs at least one bit and a patch of 3 pixels".into(),
            });
        }
        let mut rng = Rng::new(config.pattern_seed);
        let s = config.patch as f64;
        let half = (config.patch / 2) as isize;
        let mut draw = || {
            let v = (rng.normal() * s / 5.0).round() as isize;
            v.clamp(-half, half)
        };
        let pairs = (0..config.bits)
            .map(|_| [(draw(), draw()), (draw(), draw())])
            .collect();
        Ok(Self { config, pairs })
    }

    /// The test pairs `[(dx1, dy1), (dx2, dy2)]`.
    pub fn pairs(&self) -> &[[(isize, isize); 2]] {
        &self.pairs
    }
}

impl Default for Brief {
    fn default() -> Self {
        Self::new(BriefConfig::default()).expect("the default configuration is valid")
    }
}

impl Descriptor for Brief {
    fn name(&self) -> &str {
        "brief"
    }

    fn dim(&self) -> usize {
        self.config.bits
    }

    fn distance(&self) -> Distance {
        Distance::Hamming
    }

    fn peak_bytes_per_pixel(&self) -> usize {
        // Measured 44 B/px: 256 bits and the smoothed gray image.
        48
    }

    fn describe_unchecked(&self, image: &Image<f32>) -> Result<FeatureMap, DescriptorError> {
        let smooth = gaussian_blur(&image.to_gray(), self.config.sigma);
        let (w, h) = smooth.size();
        let src = smooth.as_slice();
        let at = |x: isize, y: isize| {
            src[y.clamp(0, h as isize - 1) as usize * w + x.clamp(0, w as isize - 1) as usize]
        };
        binary_feature_map(w, h, self.config.bits, |x, y, k| {
            let [(ax, ay), (bx, by)] = self.pairs[k];
            at(x + ax, y + ay) < at(x + bx, y + by)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pattern_is_deterministic_and_inside_the_patch() {
        let a = Brief::default();
        let b = Brief::default();
        assert_eq!(a.pairs(), b.pairs());
        assert_eq!(a.pairs().len(), 256);
        assert!(a
            .pairs()
            .iter()
            .flatten()
            .all(|&(x, y)| x.abs() <= 24 && y.abs() <= 24));
        // G II: most offsets lie within 2 sigma = 2 * 48 / 5 ~ 19 px.
        let inside = a
            .pairs()
            .iter()
            .flatten()
            .filter(|(x, _)| x.abs() <= 19)
            .count();
        assert!(inside * 100 >= 512 * 90, "{inside}");
    }

    #[test]
    fn invariant_to_brightness_and_contrast() -> Result<(), DescriptorError> {
        let img = Image::from_fn(40, 30, 1, |x, y, _| {
            ((x * 7 + y * 13) % 23) as f32 / 23.0 * 0.5
        })?;
        let brighter = img.map(|v| 0.2 + 1.5 * v);
        let d = Brief::default();
        let (a, b) = (d.describe(&img)?, d.describe(&brighter)?);
        for (x, y) in [(20, 15), (0, 0), (39, 29)] {
            assert_eq!(a.distance_to((x, y), &b, (x, y)), 0.0);
        }
        Ok(())
    }
}
