//! Small image-processing kernels shared by the hand-made descriptors: separable filtering with
//! edge replication, Gaussian kernels, image gradients, and a deterministic RNG.

use crate::image::Image;

/// Normalised 1-D Gaussian kernel of standard deviation `sigma`, radius `ceil(3 sigma)`.
pub fn gaussian_kernel(sigma: f32) -> Vec<f32> {
    if sigma <= 0.0 {
        return vec![1.0];
    }
    let r = (3.0 * sigma).ceil() as isize;
    let mut k: Vec<f32> = (-r..=r)
        .map(|i| (-((i * i) as f32) / (2.0 * sigma * sigma)).exp())
        .collect();
    let s: f32 = k.iter().sum();
    for v in &mut k {
        *v /= s;
    }
    k
}

/// Convolves every channel of `img` with `kx` along x then `ky` along y (odd lengths, centred),
/// replicating edge pixels.
pub fn separable(img: &Image<f32>, kx: &[f32], ky: &[f32]) -> Image<f32> {
    let (w, h, c) = (img.width(), img.height(), img.channels());
    let rx = (kx.len() / 2) as isize;
    let ry = (ky.len() / 2) as isize;
    let src = img.as_slice();
    let mut tmp = vec![0f32; w * h * c];
    for y in 0..h {
        for x in 0..w {
            for ch in 0..c {
                let mut s = 0.0;
                for (i, &k) in kx.iter().enumerate() {
                    let xx = (x as isize + i as isize - rx).clamp(0, w as isize - 1) as usize;
                    s += k * src[(y * w + xx) * c + ch];
                }
                tmp[(y * w + x) * c + ch] = s;
            }
        }
    }
    let mut out = vec![0f32; w * h * c];
    for y in 0..h {
        for x in 0..w {
            for ch in 0..c {
                let mut s = 0.0;
                for (i, &k) in ky.iter().enumerate() {
                    let yy = (y as isize + i as isize - ry).clamp(0, h as isize - 1) as usize;
                    s += k * tmp[(yy * w + x) * c + ch];
                }
                out[(y * w + x) * c + ch] = s;
            }
        }
    }
    Image::from_vec(w, h, c, out).expect("same size as the input")
}

/// Gaussian blur with standard deviation `sigma` (no-op for `sigma <= 0`).
pub fn gaussian_blur(img: &Image<f32>, sigma: f32) -> Image<f32> {
    if sigma <= 0.0 {
        return img.clone();
    }
    let k = gaussian_kernel(sigma);
    separable(img, &k, &k)
}

/// Central-difference gradients `(dx, dy)` of a 1-channel image (one-sided at the borders).
pub fn gradients(gray: &Image<f32>) -> (Image<f32>, Image<f32>) {
    let (w, h) = gray.size();
    let at = |x: isize, y: isize| {
        gray.get(
            x.clamp(0, w as isize - 1) as usize,
            y.clamp(0, h as isize - 1) as usize,
            0,
        )
    };
    let dx = Image::from_fn(w, h, 1, |x, y, _| {
        let (x, y) = (x as isize, y as isize);
        (at(x + 1, y) - at(x - 1, y)) * 0.5
    })
    .expect("same size");
    let dy = Image::from_fn(w, h, 1, |x, y, _| {
        let (x, y) = (x as isize, y as isize);
        (at(x, y + 1) - at(x, y - 1)) * 0.5
    })
    .expect("same size");
    (dx, dy)
}

/// Deterministic white-noise texture in `[0, 1)` (SplitMix64 of the coordinates): the same
/// value for the same `(x, y, c)` everywhere, for synthetic test scenes.
pub fn noise(x: usize, y: usize, c: usize) -> f32 {
    let mut z = (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (y as u64).wrapping_mul(0xBF58_476D_1CE4_E5B9)
        ^ (c as u64).wrapping_mul(0x94D0_49BB_1331_11EB);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z % 251) as f32 / 251.0
}

/// Deterministic multi-scale texture in `[0, 1]`: [`noise`] value-noise octaves of 1, 2, 4, 8
/// and 16 px, bilinearly interpolated and averaged, so it stays textured down an image
/// pyramid. For synthetic test scenes of the matchers.
pub fn octave_texture(width: usize, height: usize, seed: usize) -> Image<f32> {
    Image::from_fn(width, height, 1, |x, y, _| {
        let mut s = 0.0;
        for (k, cell) in [1usize, 2, 4, 8, 16].into_iter().enumerate() {
            let (fx, fy) = (x as f32 / cell as f32, y as f32 / cell as f32);
            let (x0, y0) = (fx.floor() as usize, fy.floor() as usize);
            let (tx, ty) = (fx - x0 as f32, fy - y0 as f32);
            let c = seed * 8 + k;
            let a = noise(x0, y0, c) * (1.0 - tx) + noise(x0 + 1, y0, c) * tx;
            let b = noise(x0, y0 + 1, c) * (1.0 - tx) + noise(x0 + 1, y0 + 1, c) * tx;
            s += a * (1.0 - ty) + b * ty;
        }
        s / 5.0
    })
    .expect("sized from width and height")
}

/// A small deterministic RNG (SplitMix64): same seed, same sequence, on every platform.
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `[0, 1)`.
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform integer in `0..n` (`n > 0`).
    pub fn below(&mut self, n: usize) -> usize {
        (self.uniform() * n as f64) as usize % n.max(1)
    }

    /// Standard normal (Box-Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-300);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blur_keeps_constants_and_mass() -> Result<(), crate::image::ImageError> {
        let c = Image::filled(9, 7, 2, 0.25f32)?;
        let b = gaussian_blur(&c, 1.5);
        assert!(b.as_slice().iter().all(|v| (v - 0.25).abs() < 1e-6));
        let k = gaussian_kernel(2.0);
        assert_eq!(k.len(), 13);
        assert!((k.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        Ok(())
    }

    #[test]
    fn gradients_of_a_ramp() -> Result<(), crate::image::ImageError> {
        let ramp = Image::from_fn(8, 5, 1, |x, y, _| 2.0 * x as f32 + 0.5 * y as f32)?;
        let (dx, dy) = gradients(&ramp);
        assert_eq!(dx.get(4, 2, 0), 2.0);
        assert_eq!(dy.get(4, 2, 0), 0.5);
        Ok(())
    }

    #[test]
    fn rng_is_deterministic_and_uniform() {
        let mut a = Rng::new(42);
        let mut b = Rng::new(42);
        let xs: Vec<u64> = (0..5).map(|_| a.next_u64()).collect();
        let ys: Vec<u64> = (0..5).map(|_| b.next_u64()).collect();
        assert_eq!(xs, ys);
        let mut r = Rng::new(1);
        let mean = (0..20_000).map(|_| r.uniform()).sum::<f64>() / 20_000.0;
        assert!((mean - 0.5).abs() < 0.01, "{mean}");
    }
}
