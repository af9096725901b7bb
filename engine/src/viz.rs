//! Colour maps: disparity (Turbo), optical flow (the Middlebury colour wheel) and the KITTI
//! error-map colouring. All return 8-bit RGB images; pixels without a value are black.

use std::path::Path;

use crate::image::{Image, Mask};
use crate::io::{self, write_atomic, IoError};

/// Turbo colormap (Mikhailov 2019), polynomial approximation; `t` in `[0, 1]`.
pub fn turbo(t: f32) -> [u8; 3] {
    let t = f64::from(t.clamp(0.0, 1.0));
    let r = 0.13572138
        + t * (4.61539260
            + t * (-42.66032258 + t * (132.13108234 + t * (-152.94239396 + t * 59.28637943))));
    let g = 0.09140261
        + t * (2.19418839
            + t * (4.84296658 + t * (-14.18503333 + t * (4.27729857 + t * 2.82956604))));
    let b = 0.10667330
        + t * (12.64194608
            + t * (-60.58204836 + t * (110.36276771 + t * (-89.90310912 + t * 27.34824973))));
    let q = |v: f64| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
    [q(r), q(g), q(b)]
}

/// Value range for a disparity colouring.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Range {
    /// `0 ..= max` of the finite values.
    Auto,
    Fixed {
        min: f32,
        max: f32,
    },
}

/// Colours a disparity map with Turbo (near = warm); NaN is black.
pub fn colorize_disparity(disp: &Image<f32>, range: Range) -> Image<u8> {
    let (lo, hi) = match range {
        Range::Fixed { min, max } => (min, max),
        Range::Auto => (
            0.0,
            disp.as_slice()
                .iter()
                .copied()
                .filter(|v| v.is_finite())
                .fold(0.0f32, f32::max),
        ),
    };
    let span = (hi - lo).max(1e-6);
    let mut out = Vec::with_capacity(disp.len_pixels() * 3);
    for px in disp.as_slice().chunks_exact(disp.channels()) {
        let v = px[0];
        if v.is_finite() {
            out.extend_from_slice(&turbo((v - lo) / span));
        } else {
            out.extend_from_slice(&[0, 0, 0]);
        }
    }
    Image::from_vec(disp.width(), disp.height(), 3, out).expect("3 values per pixel")
}

/// The Middlebury colour wheel (Baker et al. 2011): 55 hues in RY 15, YG 6, GC 4, CB 11, BM 13,
/// MR 6 steps.
fn color_wheel() -> Vec<[f32; 3]> {
    let (ry, yg, gc, cb, bm, mr) = (15, 6, 4, 11, 13, 6);
    let mut w = Vec::with_capacity(55);
    for i in 0..ry {
        w.push([255.0, (255 * i / ry) as f32, 0.0]);
    }
    for i in 0..yg {
        w.push([(255 - 255 * i / yg) as f32, 255.0, 0.0]);
    }
    for i in 0..gc {
        w.push([0.0, 255.0, (255 * i / gc) as f32]);
    }
    for i in 0..cb {
        w.push([0.0, (255 - 255 * i / cb) as f32, 255.0]);
    }
    for i in 0..bm {
        w.push([(255 * i / bm) as f32, 0.0, 255.0]);
    }
    for i in 0..mr {
        w.push([255.0, 0.0, (255 - 255 * i / mr) as f32]);
    }
    w
}

/// The largest finite value of an image (0 when none), e.g. a disparity colour range.
pub fn max_finite(img: &Image<f32>) -> f32 {
    img.as_slice()
        .iter()
        .copied()
        .filter(|v| v.is_finite())
        .fold(0.0, f32::max)
}

/// The largest finite vector magnitude of a 2-channel flow field (0 for none): the colour
/// wheel's default scale.
pub fn max_flow_radius(flow: &Image<f32>) -> f32 {
    flow.as_slice()
        .chunks_exact(2)
        .filter(|p| p[0].is_finite() && p[1].is_finite())
        .map(|p| p[0].hypot(p[1]))
        .fold(0.0f32, f32::max)
}

/// Colours a flow field with the Middlebury wheel: hue = direction, saturation = magnitude /
/// `max_radius` (`None`: the largest finite magnitude). Unknown vectors are black.
pub fn colorize_flow(flow: &Image<f32>, max_radius: Option<f32>) -> Image<u8> {
    let wheel = color_wheel();
    let n = wheel.len() as f32;
    let maxr = max_radius.unwrap_or_else(|| max_flow_radius(flow));
    let maxr = maxr.max(1e-6);
    let mut out = Vec::with_capacity(flow.len_pixels() * 3);
    for p in flow.as_slice().chunks_exact(flow.channels().max(1)) {
        let (u, v) = (p[0], *p.get(1).unwrap_or(&f32::NAN));
        if !(u.is_finite() && v.is_finite()) {
            out.extend_from_slice(&[0, 0, 0]);
            continue;
        }
        let (u, v) = (u / maxr, v / maxr);
        let rad = u.hypot(v);
        let a = (-v).atan2(-u) / std::f32::consts::PI;
        let fk = (a + 1.0) / 2.0 * (n - 1.0);
        let k0 = (fk.floor() as usize).min(wheel.len() - 1);
        let k1 = (k0 + 1) % wheel.len();
        let f = fk - k0 as f32;
        for (&c0, &c1) in wheel[k0].iter().zip(&wheel[k1]) {
            let col = ((1.0 - f) * c0 + f * c1) / 255.0;
            let col = if rad <= 1.0 {
                1.0 - rad * (1.0 - col)
            } else {
                col * 0.75
            };
            out.push((col * 255.0).round().clamp(0.0, 255.0) as u8);
        }
    }
    Image::from_vec(flow.width(), flow.height(), 3, out).expect("3 values per pixel")
}

/// KITTI's log-spaced error colour bins (devkit `errorImage`): upper bound of the normalised
/// error and its colour, from dark blue (tiny) to dark red (large).
const KITTI_BINS: [(f32, [u8; 3]); 10] = [
    (0.0625, [49, 54, 149]),
    (0.125, [69, 117, 180]),
    (0.25, [116, 173, 209]),
    (0.5, [171, 217, 233]),
    (1.0, [224, 243, 248]),
    (2.0, [254, 224, 144]),
    (4.0, [253, 174, 97]),
    (8.0, [244, 109, 67]),
    (16.0, [215, 48, 39]),
    (f32::INFINITY, [165, 0, 38]),
];

/// KITTI error map: the per-pixel error normalised as `min(err / 3, err / (0.05 |gt|))` (1 =
/// exactly at the KITTI outlier rule), coloured in log-spaced bins; occluded pixels (`noc` false)
/// darkened to half; pixels without GT or without an estimate black.
pub fn kitti_error_map(est: &Image<f32>, gt: &Image<f32>, noc: Option<&Mask>) -> Image<u8> {
    let c = gt.channels();
    let mut out = Vec::with_capacity(gt.len_pixels() * 3);
    for (i, (e, g)) in est
        .as_slice()
        .chunks_exact(c)
        .zip(gt.as_slice().chunks_exact(c))
        .enumerate()
    {
        let ok = e.iter().chain(g).all(|v| v.is_finite());
        if !ok {
            out.extend_from_slice(&[0, 0, 0]);
            continue;
        }
        let err = e
            .iter()
            .zip(g)
            .map(|(a, b)| (a - b) * (a - b))
            .sum::<f32>()
            .sqrt();
        let mag = g.iter().map(|b| b * b).sum::<f32>().sqrt();
        let n_err = (err / 3.0).min(err / (0.05 * mag).max(1e-6));
        let col = KITTI_BINS
            .iter()
            .find(|(hi, _)| n_err < *hi)
            .map(|(_, c)| *c)
            .unwrap_or(KITTI_BINS[9].1);
        let dark = noc.is_some_and(|m| !m.as_slice()[i]);
        for v in col {
            out.push(if dark { v / 2 } else { v });
        }
    }
    Image::from_vec(gt.width(), gt.height(), 3, out).expect("3 values per pixel")
}

/// Writes an 8-bit image as PNG, atomically.
pub fn write_png(path: &Path, img: &Image<u8>, overwrite: bool) -> Result<(), IoError> {
    let bytes = io::image_io::encode_png_u8(img).map_err(|e| IoError::format(path, e))?;
    write_atomic(path, &bytes, overwrite)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn turbo_ends() {
        let lo = turbo(0.15);
        let hi = turbo(0.9);
        assert!(lo[2] > lo[0], "low end is blue-ish: {lo:?}");
        assert!(hi[0] > hi[2], "high end is red-ish: {hi:?}");
    }

    #[test]
    fn flow_wheel_directions() -> Result<(), crate::image::ImageError> {
        // Right (+u) is red-ish, left (-u) cyan-ish, zero white, unknown black.
        let f = Image::from_vec(
            4,
            1,
            2,
            vec![1.0, 0.0, -1.0, 0.0, 0.0, 0.0, f32::NAN, f32::NAN],
        )?;
        let c = colorize_flow(&f, Some(1.0));
        let right = c.pixel(0, 0);
        let left = c.pixel(1, 0);
        assert!(right[0] > 200 && right[2] < 60, "{right:?}");
        assert!(left[0] < 60 && left[2] > 150, "{left:?}");
        assert_eq!(c.pixel(2, 0), &[255, 255, 255]);
        assert_eq!(c.pixel(3, 0), &[0, 0, 0]);
        Ok(())
    }

    #[test]
    fn error_map_bins_and_darkening() -> Result<(), crate::image::ImageError> {
        let gt = Image::from_vec(3, 1, 1, vec![10.0, 10.0, 10.0])?;
        let est = Image::from_vec(3, 1, 1, vec![10.0, 30.0, 30.0])?;
        let noc = Image::from_vec(3, 1, 1, vec![true, true, false])?;
        let m = kitti_error_map(&est, &gt, Some(&noc));
        assert_eq!(m.pixel(0, 0), &[49, 54, 149]);
        assert_eq!(m.pixel(1, 0), &[244, 109, 67]);
        assert_eq!(m.pixel(2, 0), &[122, 54, 33]);
        Ok(())
    }
}
