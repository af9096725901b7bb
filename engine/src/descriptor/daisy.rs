//! DAISY (Tola, Lepetit & Fua, PAMI 2010), dense, in its standard configuration R = 15, Q = 3,
//! T = 8, H = 8: (1 + Q T) H = 200 values per pixel, compared with L2.
//!
//! H orientation maps `G_o = max(cos(o) dI/dx + sin(o) dI/dy, 0)` are convolved with Gaussians
//! of growing sigma; the histogram at a sample point is the H values of the convolved maps
//! there. The centre uses the first level; ring `j` (radius `R (j + 1) / Q`) uses level `j`,
//! with `sigma_j = R (j + 1) / (2 Q)` (the paper's choice, sigma proportional to the ring
//! radius so neighbouring regions overlap). Each histogram is L2-normalised separately (the
//! paper's partial normalisation). Samples outside the image use the nearest edge pixel.

use super::{Descriptor, DescriptorError, Distance, FeatureMap, Features};
use crate::image::Image;
use crate::imgproc::{gaussian_blur, gradients};

/// Parameters of [`Daisy`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DaisyConfig {
    /// Radius of the outer ring. Default 15.
    pub radius: f32,
    /// Rings. Default 3.
    pub rings: usize,
    /// Histograms per ring. Default 8.
    pub ring_points: usize,
    /// Orientation bins. Default 8.
    pub orientations: usize,
}

impl Default for DaisyConfig {
    fn default() -> Self {
        Self {
            radius: 15.0,
            rings: 3,
            ring_points: 8,
            orientations: 8,
        }
    }
}

/// The DAISY descriptor.
#[derive(Debug, Clone, Copy, Default)]
pub struct Daisy {
    pub config: DaisyConfig,
}

impl Descriptor for Daisy {
    fn name(&self) -> &str {
        "daisy"
    }

    fn dim(&self) -> usize {
        (1 + self.config.rings * self.config.ring_points) * self.config.orientations
    }

    fn distance(&self) -> Distance {
        Distance::L2
    }

    fn peak_bytes_per_pixel(&self) -> usize {
        // Measured 929 B/px at the default (200 floats): the output, the orientation maps and
        // their blurred levels.
        4 * self.dim() + 4 * self.config.orientations * (self.config.rings + 2) + 16
    }

    fn describe_unchecked(&self, image: &Image<f32>) -> Result<FeatureMap, DescriptorError> {
        let c = self.config;
        if c.rings == 0 || c.ring_points == 0 || c.orientations == 0 || c.radius <= 0.0 {
            return Err(DescriptorError::Failed {
                descriptor: "daisy".into(),
                message: "rings, points, orientations and radius must be positive".into(),
            });
        }
        let h_bins = c.orientations;
        let gray = gaussian_blur(&image.to_gray(), 0.5);
        let (dx, dy) = gradients(&gray);
        let (w, h) = gray.size();
        let mut g = vec![0f32; w * h * h_bins];
        for (i, (gx, gy)) in dx.as_slice().iter().zip(dy.as_slice()).enumerate() {
            for o in 0..h_bins {
                let a = o as f32 * std::f32::consts::TAU / h_bins as f32;
                g[i * h_bins + o] = (a.cos() * gx + a.sin() * gy).max(0.0);
            }
        }
        let g = Image::from_vec(w, h, h_bins, g)?;
        let levels: Vec<Image<f32>> = (0..c.rings)
            .map(|j| gaussian_blur(&g, c.radius * (j + 1) as f32 / (2.0 * c.rings as f32)))
            .collect();
        // Sample offsets: (level, dx, dy), centre first.
        let mut samples = vec![(0usize, 0isize, 0isize)];
        for j in 0..c.rings {
            let r = c.radius * (j + 1) as f32 / c.rings as f32;
            for t in 0..c.ring_points {
                let a = t as f32 * std::f32::consts::TAU / c.ring_points as f32;
                samples.push((
                    j,
                    (r * a.cos()).round() as isize,
                    (r * a.sin()).round() as isize,
                ));
            }
        }
        let dim = self.dim();
        let mut out = vec![0f32; w * h * dim];
        use rayon::prelude::*;
        out.par_chunks_mut(w * dim)
            .enumerate()
            .for_each(|(y, row)| {
                for x in 0..w {
                    let d = &mut row[x * dim..(x + 1) * dim];
                    for (s, &(lvl, ox, oy)) in samples.iter().enumerate() {
                        let sx = (x as isize + ox).clamp(0, w as isize - 1) as usize;
                        let sy = (y as isize + oy).clamp(0, h as isize - 1) as usize;
                        let hist = &mut d[s * h_bins..(s + 1) * h_bins];
                        hist.copy_from_slice(levels[lvl].pixel(sx, sy));
                        let n = hist.iter().map(|v| v * v).sum::<f32>().sqrt();
                        if n > 1e-12 {
                            for v in hist.iter_mut() {
                                *v /= n;
                            }
                        }
                    }
                }
            });
        Ok(FeatureMap {
            features: Features::Float(Image::from_vec(w, h, dim, out)?),
            distance: Distance::L2,
            native_elas_costs: false,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn standard_configuration_is_200_d_and_brightness_invariant() -> Result<(), DescriptorError> {
        let d = Daisy::default();
        assert_eq!(d.dim(), 200);
        let img = Image::from_fn(48, 40, 1, |x, y, _| {
            (((x * 11) ^ (y * 3)) % 19) as f32 / 40.0 + 0.1
        })?;
        let a = d.describe(&img)?;
        let b = d.describe(&img.map(|v| v + 0.25))?;
        assert!(a.distance_to((24, 20), &b, (24, 20)) < 1e-4);
        // Each of the 25 histograms has unit norm on a textured image.
        let Features::Float(m) = &a.features else {
            panic!("float")
        };
        for hist in m.pixel(24, 20).chunks(8) {
            let n: f32 = hist.iter().map(|v| v * v).sum();
            assert!((n - 1.0).abs() < 1e-4, "{n}");
        }
        // A different place of the texture has a different descriptor.
        assert!(a.distance_to((24, 20), &a, (10, 30)) > 0.1);
        Ok(())
    }
}
