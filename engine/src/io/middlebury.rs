//! Middlebury 8-bit scaled disparity (PGM / PNG): `d = value / scale`, `value == 0` = unknown.
//!
//! Known scales (`../shared/data/MANIFEST.md`): Middlebury 2001 tsukuba 16, the other 2001
//! scenes 8, Middlebury 2003 quarter size 4. The scale is given by the caller or guessed from
//! the dataset layout by [`crate::scene`].

use std::path::Path;

use image::DynamicImage;

use super::image_io::{decode_dynamic, encode_png_u8};
use super::{read_bytes, write_atomic, FormatError, IoError, Limits};
use crate::image::Image;

fn check_scale(scale: f32) -> Result<(), FormatError> {
    if !(scale.is_finite() && scale > 0.0) {
        return Err(FormatError::InvalidValue(format!(
            "disparity scale {scale} must be positive"
        )));
    }
    Ok(())
}

/// Decodes an 8-bit disparity image. Gray, or RGB with the gray value repeated in every channel
/// (Middlebury 2003); an RGB file whose channels differ is refused, not guessed.
pub fn decode_scaled_disparity(
    bytes: &[u8],
    scale: f32,
    limits: &Limits,
) -> Result<Image<f32>, FormatError> {
    check_scale(scale)?;
    let d = decode_dynamic(bytes, limits)?;
    let (w, h) = (d.width() as usize, d.height() as usize);
    let values: Vec<u8> = match d {
        DynamicImage::ImageLuma8(b) => b.into_raw(),
        DynamicImage::ImageRgb8(b) => {
            let raw = b.into_raw();
            let mut out = Vec::with_capacity(w * h);
            for (i, px) in raw.chunks_exact(3).enumerate() {
                if px[0] != px[1] || px[0] != px[2] {
                    return Err(FormatError::InvalidValue(format!(
                        "RGB disparity with differing channels at pixel ({}, {}): not a gray-coded disparity",
                        i % w,
                        i / w
                    )));
                }
                out.push(px[0]);
            }
            out
        }
        other => {
            return Err(FormatError::Unsupported(format!(
                "scaled disparity must be 8-bit gray or gray-in-RGB, this is {:?}",
                other.color()
            )))
        }
    };
    let data = values
        .into_iter()
        .map(|v| {
            if v == 0 {
                f32::NAN
            } else {
                f32::from(v) / scale
            }
        })
        .collect();
    Image::from_vec(w, h, 1, data).map_err(|e| FormatError::Codec(e.to_string()))
}

/// Encodes a disparity map as an 8-bit gray PNG with `value = round(d * scale)`.
/// Non-finite = 0 (unknown). A valid disparity that does not fit `1..=255` is an error.
pub fn encode_scaled_disparity(disp: &Image<f32>, scale: f32) -> Result<Vec<u8>, FormatError> {
    check_scale(scale)?;
    if disp.channels() != 1 {
        return Err(FormatError::Unsupported("disparity needs 1 channel".into()));
    }
    let mut out = Vec::with_capacity(disp.len_pixels());
    for &d in disp.as_slice() {
        if !d.is_finite() {
            out.push(0);
            continue;
        }
        let v = (d * scale).round();
        if !(1.0..=255.0).contains(&v) {
            return Err(FormatError::InvalidValue(format!(
                "disparity {d} at scale {scale} does not fit 1..=255"
            )));
        }
        out.push(v as u8);
    }
    let img = Image::from_vec(disp.width(), disp.height(), 1, out)
        .map_err(|e| FormatError::Codec(e.to_string()))?;
    encode_png_u8(&img)
}

pub fn read_scaled_disparity(
    path: &Path,
    scale: f32,
    limits: &Limits,
) -> Result<Image<f32>, IoError> {
    let bytes = read_bytes(path, limits)?;
    decode_scaled_disparity(&bytes, scale, limits).map_err(|e| IoError::format(path, e))
}

pub fn write_scaled_disparity(
    path: &Path,
    disp: &Image<f32>,
    scale: f32,
    overwrite: bool,
) -> Result<(), IoError> {
    let bytes = encode_scaled_disparity(disp, scale).map_err(|e| IoError::format(path, e))?;
    write_atomic(path, &bytes, overwrite)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip() -> Result<(), Box<dyn std::error::Error>> {
        let d = Image::from_fn(5, 4, 1, |x, y, _| {
            if x == y {
                f32::NAN
            } else {
                (x + 4 * y + 1) as f32 / 4.0
            }
        })?;
        let back =
            decode_scaled_disparity(&encode_scaled_disparity(&d, 4.0)?, 4.0, &Limits::default())?;
        for (a, b) in d.as_slice().iter().zip(back.as_slice()) {
            assert!(a == b || (a.is_nan() && b.is_nan()), "{a} vs {b}");
        }
        assert!(encode_scaled_disparity(&Image::filled(1, 1, 1, 100.0)?, 4.0).is_err());
        assert!(decode_scaled_disparity(&[], 0.0, &Limits::default()).is_err());
        Ok(())
    }

    #[test]
    fn rgb_with_differing_channels_is_refused() -> Result<(), Box<dyn std::error::Error>> {
        let png = encode_png_u8(&Image::from_fn(2, 2, 3, |_, _, c| c as u8 * 10)?)?;
        assert!(matches!(
            decode_scaled_disparity(&png, 4.0, &Limits::default()),
            Err(FormatError::InvalidValue(_))
        ));
        let png = encode_png_u8(&Image::filled(2, 2, 3, 40u8)?)?;
        let d = decode_scaled_disparity(&png, 4.0, &Limits::default())?;
        assert_eq!(d.get(1, 1, 0), 10.0);
        Ok(())
    }
}
