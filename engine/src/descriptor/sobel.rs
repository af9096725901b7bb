//! The ELAS descriptor (Geiger et al., ACCV 2010; libelas `descriptor.cpp`): 16 bytes per pixel
//! taken from the horizontal (`du`, 12 values) and vertical (`dv`, 4 values) 3x3 Sobel responses
//! at fixed offsets around the pixel, compared with the L1 distance.
//!
//! As in libelas, the Sobel responses of the 8-bit image are scaled to bytes as
//! `clamp(response / 4 + 128, 0, 255)`. The 16 samples, relative to the pixel `(u, v)`:
//! `du` at (0,-2), (-2,-1), (0,-1), (2,-1), (-1,0), (0,0), (0,0), (1,0), (-2,1), (0,1), (2,1),
//! (0,2) and `dv` at (0,-1), (-1,0), (1,0), (0,1). libelas leaves a 3-pixel border at zero; we
//! replicate edge pixels so every pixel gets a descriptor.

use super::{Descriptor, DescriptorError, Distance, FeatureMap, Features};
use crate::image::Image;

const DU: [(isize, isize); 12] = [
    (0, -2),
    (-2, -1),
    (0, -1),
    (2, -1),
    (-1, 0),
    (0, 0),
    (0, 0),
    (1, 0),
    (-2, 1),
    (0, 1),
    (2, 1),
    (0, 2),
];
const DV: [(isize, isize); 4] = [(0, -1), (-1, 0), (1, 0), (0, 1)];

/// The 16-byte ELAS Sobel descriptor (stored as floats 0..=255 for the L1 distance).
#[derive(Debug, Clone, Copy, Default)]
pub struct SobelElas;

/// 3x3 Sobel responses of an 8-bit gray image, scaled to bytes as libelas does.
pub fn sobel_bytes(gray: &Image<u8>) -> (Image<u8>, Image<u8>) {
    let (w, h) = gray.size();
    let at = |x: isize, y: isize| {
        i32::from(gray.get(
            x.clamp(0, w as isize - 1) as usize,
            y.clamp(0, h as isize - 1) as usize,
            0,
        ))
    };
    let scale = |v: i32| (v / 4 + 128).clamp(0, 255) as u8;
    let du = Image::from_fn(w, h, 1, |x, y, _| {
        let (x, y) = (x as isize, y as isize);
        let v = (at(x + 1, y - 1) + 2 * at(x + 1, y) + at(x + 1, y + 1))
            - (at(x - 1, y - 1) + 2 * at(x - 1, y) + at(x - 1, y + 1));
        scale(v)
    })
    .expect("same size");
    let dv = Image::from_fn(w, h, 1, |x, y, _| {
        let (x, y) = (x as isize, y as isize);
        let v = (at(x - 1, y + 1) + 2 * at(x, y + 1) + at(x + 1, y + 1))
            - (at(x - 1, y - 1) + 2 * at(x, y - 1) + at(x + 1, y - 1));
        scale(v)
    })
    .expect("same size");
    (du, dv)
}

/// The byte at `(x, y)` with coordinates clamped into the image (edge pixels replicated).
fn clamped(img: &Image<u8>, x: isize, y: isize) -> f32 {
    let (w, h) = img.size();
    f32::from(img.get(
        x.clamp(0, w as isize - 1) as usize,
        y.clamp(0, h as isize - 1) as usize,
        0,
    ))
}

/// libelas' texture of every pixel: the sum of `|b - 128|` over the 16 bytes of its descriptor
/// (0 on a flat patch), what libelas' `support_texture` / `match_texture` tests read.
pub fn texture(image: &Image<f32>) -> Image<f32> {
    let (du, dv) = sobel_bytes(&image.to_gray_u8());
    let (w, h) = du.size();
    Image::from_fn(w, h, 1, |x, y, _| {
        let (x, y) = (x as isize, y as isize);
        let du_sum: f32 = DU
            .iter()
            .map(|&(dx, dy)| (clamped(&du, x + dx, y + dy) - 128.0).abs())
            .sum();
        let dv_sum: f32 = DV
            .iter()
            .map(|&(dx, dy)| (clamped(&dv, x + dx, y + dy) - 128.0).abs())
            .sum();
        du_sum + dv_sum
    })
    .expect("same size")
}

impl Descriptor for SobelElas {
    fn name(&self) -> &str {
        "sobel"
    }

    fn dim(&self) -> usize {
        16
    }

    fn distance(&self) -> Distance {
        Distance::L1
    }

    fn peak_bytes_per_pixel(&self) -> usize {
        // Measured 69 B/px: 16 floats and the gradients.
        80
    }

    fn describe_unchecked(&self, image: &Image<f32>) -> Result<FeatureMap, DescriptorError> {
        let (du, dv) = sobel_bytes(&image.to_gray_u8());
        let (w, h) = du.size();
        let mut out = Vec::with_capacity(w * h * 16);
        for y in 0..h as isize {
            for x in 0..w as isize {
                out.extend(DU.iter().map(|&(dx, dy)| clamped(&du, x + dx, y + dy)));
                out.extend(DV.iter().map(|&(dx, dy)| clamped(&dv, x + dx, y + dy)));
            }
        }
        Ok(FeatureMap {
            features: Features::Float(Image::from_vec(w, h, 16, out)?),
            distance: Distance::L1,
            native_elas_costs: true,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flat_image_gives_the_offset_and_a_vertical_edge_shows_in_du() -> Result<(), DescriptorError>
    {
        let flat = Image::filled(10, 8, 1, 0.5f32)?;
        let f = SobelElas.describe(&flat)?;
        let Features::Float(m) = &f.features else {
            panic!("float features")
        };
        assert!(m.pixel(5, 4).iter().all(|&v| v == 128.0));
        // Vertical step from 0 to 1 at x = 5: du large at x = 4/5, dv unchanged.
        let step = Image::from_fn(10, 8, 1, |x, _, _| if x >= 5 { 1.0 } else { 0.0 })?;
        let (du, dv) = sobel_bytes(&step.to_gray_u8());
        assert_eq!(du.get(5, 4, 0), 255);
        assert_eq!(du.get(1, 4, 0), 128);
        assert_eq!(dv.get(5, 4, 0), 128);
        // Invariant to a brightness offset (Sobel kills constants).
        let a = SobelElas.describe(&step.map(|v| 0.1 + 0.5 * v))?;
        let b = SobelElas.describe(&step.map(|v| 0.3 + 0.5 * v))?;
        assert_eq!(a.distance_to((5, 4), &b, (5, 4)), 0.0);
        Ok(())
    }

    #[test]
    fn texture_is_the_descriptor_bytes_off_their_flat_value() -> Result<(), DescriptorError> {
        let flat = Image::filled(10, 8, 1, 0.5f32)?;
        assert!(texture(&flat).as_slice().iter().all(|&t| t == 0.0));
        let img = Image::from_fn(12, 9, 1, |x, y, _| ((x * 7 + y * 3) % 5) as f32 / 4.0)?;
        let (t, f) = (texture(&img), SobelElas.describe(&img)?);
        let Features::Float(m) = &f.features else {
            panic!("float features")
        };
        for (x, y) in [(0, 0), (5, 4), (11, 8)] {
            let sum: f32 = m.pixel(x, y).iter().map(|b| (b - 128.0).abs()).sum();
            assert_eq!(t.get(x, y, 0), sum);
        }
        assert!(t.get(5, 4, 0) > 0.0);
        Ok(())
    }
}
