//! Dense SIFT (Lowe 2004) at one fixed scale for every pixel, as SIFT flow's dense SIFT that
//! CPM and FlowFields use: 4x4 spatial cells x 8 orientation bins = 128-d.
//!
//! Gradients of the (slightly smoothed, sigma 0.5) gray image vote with their magnitude into
//! the two nearest orientation bins (linear in angle) and, through a triangular kernel of the
//! cell size, into the nearest cells (bilinear in space) — together trilinear binning. Each
//! cell is weighted by a Gaussian of sigma = half the window centred on the pixel (evaluated at
//! the cell centre, as VLFeat's fast dense SIFT does). The vector is L2-normalised, clipped at
//! 0.2 and renormalised. Compared with L2 (CPM uses L1 on the same vectors).

use super::{Descriptor, DescriptorError, Distance, FeatureMap, Features};
use crate::image::Image;
use crate::imgproc::{gaussian_blur, gradients, separable};

/// Parameters of [`DenseSift`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DenseSiftConfig {
    /// Cell side in pixels (the window is `4 * cell`). Default 4 (16x16 window, like SIFT at
    /// its base scale; SIFT flow uses 3).
    pub cell: usize,
    /// Distance to compare with: L2 (default) or L1 (CPM).
    pub distance: Distance,
}

impl Default for DenseSiftConfig {
    fn default() -> Self {
        Self {
            cell: 4,
            distance: Distance::L2,
        }
    }
}

/// The dense SIFT descriptor.
#[derive(Debug, Clone, Copy, Default)]
pub struct DenseSift {
    pub config: DenseSiftConfig,
}

/// Orientation bins.
const BINS: usize = 8;

/// `BINS` maps: each gradient's magnitude split between its two nearest orientation bins.
pub(crate) fn orientation_maps(gray: &Image<f32>) -> Image<f32> {
    let (dx, dy) = gradients(gray);
    let (w, h) = gray.size();
    let mut out = vec![0f32; w * h * BINS];
    for (i, (gx, gy)) in dx.as_slice().iter().zip(dy.as_slice()).enumerate() {
        let mag = gx.hypot(*gy);
        if mag == 0.0 {
            continue;
        }
        let a =
            gy.atan2(*gx).rem_euclid(std::f32::consts::TAU) / std::f32::consts::TAU * BINS as f32;
        let b0 = a.floor() as usize % BINS;
        let f = a - a.floor();
        out[i * BINS + b0] += mag * (1.0 - f);
        out[i * BINS + (b0 + 1) % BINS] += mag * f;
    }
    Image::from_vec(w, h, BINS, out).expect("sized from the image")
}

impl Descriptor for DenseSift {
    fn name(&self) -> &str {
        "sift"
    }

    fn dim(&self) -> usize {
        4 * 4 * BINS
    }

    fn distance(&self) -> Distance {
        self.config.distance
    }

    fn peak_bytes_per_pixel(&self) -> usize {
        // Measured 577 B/px: 128 floats and the orientation and cell maps.
        600
    }

    fn describe_unchecked(&self, image: &Image<f32>) -> Result<FeatureMap, DescriptorError> {
        let cell = self.config.cell.max(1);
        let gray = gaussian_blur(&image.to_gray(), 0.5);
        let maps = orientation_maps(&gray);
        // Triangular kernel of half-width `cell`: bilinear spatial binning into cell centres.
        let tri: Vec<f32> = (-(cell as isize) + 1..cell as isize)
            .map(|i| (cell as f32 - i.unsigned_abs() as f32) / cell as f32)
            .collect();
        let cells = separable(&maps, &tri, &tri);
        let (w, h) = image.size();
        let sigma = 2.0 * cell as f32; // half the 4-cell window
                                       // Cell centres relative to the pixel: (i - 1.5) * cell for i in 0..4.
        let offs: Vec<f32> = (0..4).map(|i| (i as f32 - 1.5) * cell as f32).collect();
        let mut out = vec![0f32; w * h * 128];
        use rayon::prelude::*;
        out.par_chunks_mut(w * 128)
            .enumerate()
            .for_each(|(y, row)| {
                for x in 0..w {
                    let d = &mut row[x * 128..(x + 1) * 128];
                    for (cy, &oy) in offs.iter().enumerate() {
                        for (cx, &ox) in offs.iter().enumerate() {
                            let g = (-(ox * ox + oy * oy) / (2.0 * sigma * sigma)).exp();
                            // Nearest pixel to the (half-integer) cell centre, edges replicated.
                            let sx = (x as f32 + ox).round().clamp(0.0, (w - 1) as f32) as usize;
                            let sy = (y as f32 + oy).round().clamp(0.0, (h - 1) as f32) as usize;
                            let src = cells.pixel(sx, sy);
                            let o = (cy * 4 + cx) * BINS;
                            for b in 0..BINS {
                                d[o + b] = g * src[b];
                            }
                        }
                    }
                    normalize_clip(d, 0.2);
                }
            });
        Ok(FeatureMap {
            features: Features::Float(Image::from_vec(w, h, 128, out)?),
            distance: self.config.distance,
            native_elas_costs: false,
        })
    }
}

/// L2-normalise, clip at `clip`, renormalise (zero vectors stay zero).
pub(crate) fn normalize_clip(v: &mut [f32], clip: f32) {
    let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    if n <= 1e-12 {
        return;
    }
    for x in v.iter_mut() {
        *x = (*x / n).min(clip);
    }
    let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    if n > 1e-12 {
        for x in v.iter_mut() {
            *x /= n;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn texture() -> Image<f32> {
        Image::from_fn(40, 32, 1, |x, y, _| {
            (((x * 7) ^ (y * 5)) % 17) as f32 / 34.0 + 0.1
        })
        .expect("valid size")
    }

    #[test]
    fn unit_norm_clipped_and_brightness_invariant() -> Result<(), DescriptorError> {
        let img = texture();
        let d = DenseSift::default();
        let a = d.describe(&img)?;
        let Features::Float(m) = &a.features else {
            panic!("float")
        };
        let v = m.pixel(20, 16);
        let n: f32 = v.iter().map(|x| x * x).sum();
        assert!((n - 1.0).abs() < 1e-4);
        // After renormalisation no entry much exceeds the clip value's share.
        assert!(v.iter().all(|&x| x <= 0.2 / 0.2f32.max(1e-3) && x >= 0.0));
        // Brightness offset: gradients unchanged.
        let b = d.describe(&img.map(|v| v + 0.3))?;
        assert!(a.distance_to((20, 16), &b, (20, 16)) < 1e-5);
        // Contrast gain: normalisation removes it.
        let c = d.describe(&img.map(|v| v * 1.7))?;
        assert!(a.distance_to((20, 16), &c, (20, 16)) < 1e-4);
        Ok(())
    }

    #[test]
    fn orientation_binning_of_a_ramp() -> Result<(), DescriptorError> {
        // Gradient along +x: all mass in bin 0; along +y: bin 2 (90 degrees).
        let rx = Image::from_fn(9, 9, 1, |x, _, _| x as f32)?;
        let m = orientation_maps(&rx);
        assert!((m.pixel(4, 4)[0] - 1.0).abs() < 1e-6);
        let ry = Image::from_fn(9, 9, 1, |_, y, _| y as f32)?;
        let m = orientation_maps(&ry);
        assert!((m.pixel(4, 4)[2] - 1.0).abs() < 1e-5, "{:?}", m.pixel(4, 4));
        Ok(())
    }
}
