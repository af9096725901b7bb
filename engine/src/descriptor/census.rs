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

impl Census {
    /// Codes of at most 64 bits: the image padded once by edge replication, then per row and
    /// per bit one straight loop over x (the compiler vectorises it), no clamping per pixel.
    /// The same codes as the per-pixel definition (tested).
    fn one_word(&self, gray: &Image<u8>) -> Result<FeatureMap, DescriptorError> {
        use rayon::prelude::*;
        let (w, h) = gray.size();
        let (ru, rv) = (self.config.width / 2, self.config.height / 2);
        let (pw, ph) = (w + 2 * ru, h + 2 * rv);
        let src = gray.as_slice();
        let mut padded = vec![0u8; pw * ph];
        for (py, row) in padded.chunks_mut(pw).enumerate() {
            let y = py.saturating_sub(rv).min(h - 1);
            let s = &src[y * w..(y + 1) * w];
            row[..ru].fill(s[0]);
            row[ru..ru + w].copy_from_slice(s);
            row[ru + w..].fill(s[w - 1]);
        }
        let mut out = vec![0u64; w * h];
        out.par_chunks_mut(w).enumerate().for_each(|(y, codes)| {
            census_row(&padded, pw, (ru, rv), &self.pairs, y, codes);
        });
        Ok(FeatureMap {
            features: super::Features::Binary {
                words: Image::from_vec(w, h, 1, out)?,
                bits: self.bits(),
            },
            distance: Distance::Hamming,
            native_elas_costs: false,
        })
    }
}

crate::kernels::simd::multiversion! {
    /// Row `y` of [`Census::one_word`] (`codes`: one word per pixel), compiled for the widest
    /// SIMD the CPU has.
    fn census_row, census_row_at(
        padded: &[u8],
        pw: usize,
        radius: (usize, usize),
        pairs: &[(isize, isize)],
        y: usize,
        codes: &mut [u64],
    ) {
        let (ru, rv) = radius;
        let w = codes.len();
        for (k, &(du, dv)) in pairs.iter().enumerate() {
            // Pixel (x + du, y + dv) against its mirror (x - du, y - dv), in padded coordinates.
            let a = ((y + rv) as isize + dv) as usize * pw;
            let b = ((y + rv) as isize - dv) as usize * pw;
            let ax = (ru as isize + du) as usize;
            let bx = (ru as isize - du) as usize;
            let (ra, rb) = (&padded[a + ax..a + ax + w], &padded[b + bx..b + bx + w]);
            for ((c, &p), &q) in codes.iter_mut().zip(ra).zip(rb) {
                *c |= u64::from(p > q) << k;
            }
        }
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

    fn peak_bytes_per_pixel(&self) -> usize {
        // Measured 13 B/px (1000x750 vs 2000x1500): the words and a blurred gray image.
        24
    }

    fn describe_unchecked(&self, image: &Image<f32>) -> Result<FeatureMap, DescriptorError> {
        let gray = image.to_gray_u8();
        if self.bits() <= 64 && gray.width() > 0 && gray.height() > 0 {
            return self.one_word(&gray);
        }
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
    fn the_row_loops_give_the_per_pixel_definition() -> Result<(), DescriptorError> {
        for (w, h) in [(1, 1), (3, 2), (20, 15), (41, 9)] {
            let img = textured(w, h, 3);
            let c = Census::default();
            let gray = img.to_gray_u8();
            let src = gray.as_slice();
            let at = |x: isize, y: isize| -> u8 {
                src[y.clamp(0, h as isize - 1) as usize * w + x.clamp(0, w as isize - 1) as usize]
            };
            let want = super::super::binary_feature_map(w, h, c.bits(), |x, y, k| {
                let (du, dv) = c.pairs[k];
                at(x + du, y + dv) > at(x - du, y - dv)
            })?;
            let got = c.describe(&img)?;
            match (&got.features, &want.features) {
                (
                    super::super::Features::Binary { words: a, bits: ba },
                    super::super::Features::Binary { words: b, bits: bb },
                ) => {
                    assert_eq!(ba, bb);
                    assert_eq!(a.as_slice(), b.as_slice(), "{w}x{h}");
                }
                _ => panic!("census is binary"),
            }
        }
        Ok(())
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
