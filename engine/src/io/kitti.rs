//! KITTI ground truth PNGs.
//!
//! * Disparity: 16-bit gray, `d = value / 256`, `value == 0` = no ground truth.
//! * Flow: 16-bit RGB, `u = (R - 32768) / 64`, `v = (G - 32768) / 64`, valid iff `B > 0`.
//!
//! Anything else (8-bit PNG, wrong channel count) is refused rather than guessed.

use std::path::Path;

use image::DynamicImage;

use super::image_io::{decode_dynamic, encode_png_u16};
use super::{read_bytes, write_atomic, FormatError, IoError, Limits};
use crate::image::Image;

fn describe(d: &DynamicImage) -> String {
    format!("{:?}", d.color())
}

/// Decodes a KITTI disparity PNG to a 1-channel map, NaN where there is no ground truth.
pub fn decode_kitti_disparity(bytes: &[u8], limits: &Limits) -> Result<Image<f32>, FormatError> {
    let d = decode_dynamic(bytes, limits)?;
    let (w, h) = (d.width() as usize, d.height() as usize);
    let DynamicImage::ImageLuma16(buf) = d else {
        return Err(FormatError::Unsupported(format!(
            "KITTI disparity must be a 16-bit gray PNG, this is {}",
            describe(&d)
        )));
    };
    let data = buf
        .into_raw()
        .into_iter()
        .map(|v| {
            if v == 0 {
                f32::NAN
            } else {
                f32::from(v) / 256.0
            }
        })
        .collect();
    Image::from_vec(w, h, 1, data).map_err(|e| FormatError::Codec(e.to_string()))
}

/// Encodes a disparity map as a KITTI PNG. Non-finite values become 0 (no GT); disparities must
/// lie in `[0, 255.99]` (what 16 bits / 256 can hold) — others are an error, not clipped.
pub fn encode_kitti_disparity(disp: &Image<f32>) -> Result<Vec<u8>, FormatError> {
    if disp.channels() != 1 {
        return Err(FormatError::Unsupported("disparity needs 1 channel".into()));
    }
    let mut out = Vec::with_capacity(disp.len_pixels());
    for &d in disp.as_slice() {
        if !d.is_finite() {
            out.push(0);
            continue;
        }
        let v = (f64::from(d) * 256.0).round();
        if !(0.0..=65535.0).contains(&v) {
            return Err(FormatError::InvalidValue(format!(
                "disparity {d} does not fit the KITTI encoding"
            )));
        }
        // A valid disparity of exactly 0 would read back as "no GT": store the smallest step.
        out.push((v as u16).max(1));
    }
    let img = Image::from_vec(disp.width(), disp.height(), 1, out)
        .map_err(|e| FormatError::Codec(e.to_string()))?;
    encode_png_u16(&img)
}

/// Decodes a KITTI flow PNG to a 2-channel field, NaN where the valid flag is 0.
pub fn decode_kitti_flow(bytes: &[u8], limits: &Limits) -> Result<Image<f32>, FormatError> {
    let d = decode_dynamic(bytes, limits)?;
    let (w, h) = (d.width() as usize, d.height() as usize);
    let DynamicImage::ImageRgb16(buf) = d else {
        return Err(FormatError::Unsupported(format!(
            "KITTI flow must be a 16-bit RGB PNG, this is {}",
            describe(&d)
        )));
    };
    let raw = buf.into_raw();
    let mut data = Vec::with_capacity(w * h * 2);
    for px in raw.chunks_exact(3) {
        if px[2] > 0 {
            data.push((f32::from(px[0]) - 32768.0) / 64.0);
            data.push((f32::from(px[1]) - 32768.0) / 64.0);
        } else {
            data.extend_from_slice(&[f32::NAN, f32::NAN]);
        }
    }
    Image::from_vec(w, h, 2, data).map_err(|e| FormatError::Codec(e.to_string()))
}

/// Encodes a 2-channel flow field as a KITTI flow PNG; non-finite vectors get valid = 0.
/// Components must lie within ±512 px (the encoding's range) — others are an error.
pub fn encode_kitti_flow(flow: &Image<f32>) -> Result<Vec<u8>, FormatError> {
    if flow.channels() != 2 {
        return Err(FormatError::Unsupported("flow needs 2 channels".into()));
    }
    let mut out = Vec::with_capacity(flow.len_pixels() * 3);
    for px in flow.as_slice().chunks_exact(2) {
        if !(px[0].is_finite() && px[1].is_finite()) {
            out.extend_from_slice(&[32768, 32768, 0]);
            continue;
        }
        let mut enc = [0u16; 2];
        for (e, &c) in enc.iter_mut().zip(px) {
            let v = (f64::from(c) * 64.0 + 32768.0).round();
            if !(0.0..=65535.0).contains(&v) {
                return Err(FormatError::InvalidValue(format!(
                    "flow component {c} does not fit the KITTI encoding"
                )));
            }
            *e = v as u16;
        }
        out.extend_from_slice(&[enc[0], enc[1], 1]);
    }
    let img = Image::from_vec(flow.width(), flow.height(), 3, out)
        .map_err(|e| FormatError::Codec(e.to_string()))?;
    encode_png_u16(&img)
}

pub fn read_kitti_disparity(path: &Path, limits: &Limits) -> Result<Image<f32>, IoError> {
    let bytes = read_bytes(path, limits)?;
    decode_kitti_disparity(&bytes, limits).map_err(|e| IoError::format(path, e))
}

pub fn read_kitti_flow(path: &Path, limits: &Limits) -> Result<Image<f32>, IoError> {
    let bytes = read_bytes(path, limits)?;
    decode_kitti_flow(&bytes, limits).map_err(|e| IoError::format(path, e))
}

pub fn write_kitti_disparity(
    path: &Path,
    disp: &Image<f32>,
    overwrite: bool,
) -> Result<(), IoError> {
    let bytes = encode_kitti_disparity(disp).map_err(|e| IoError::format(path, e))?;
    write_atomic(path, &bytes, overwrite)
}

pub fn write_kitti_flow(path: &Path, flow: &Image<f32>, overwrite: bool) -> Result<(), IoError> {
    let bytes = encode_kitti_flow(flow).map_err(|e| IoError::format(path, e))?;
    write_atomic(path, &bytes, overwrite)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::image_io::encode_png_u8;

    #[test]
    fn disparity_round_trip() -> Result<(), Box<dyn std::error::Error>> {
        let d = Image::from_fn(6, 4, 1, |x, y, _| {
            if x == 0 {
                f32::NAN
            } else {
                x as f32 * 10.5 + y as f32 / 256.0
            }
        })?;
        let back = decode_kitti_disparity(&encode_kitti_disparity(&d)?, &Limits::default())?;
        for (a, b) in d.as_slice().iter().zip(back.as_slice()) {
            assert!(a == b || (a.is_nan() && b.is_nan()), "{a} vs {b}");
        }
        assert!(encode_kitti_disparity(&Image::filled(1, 1, 1, 300.0)?).is_err());
        Ok(())
    }

    #[test]
    fn flow_round_trip() -> Result<(), Box<dyn std::error::Error>> {
        let f = Image::from_fn(5, 3, 2, |x, y, c| {
            if x == 2 && y == 1 {
                f32::NAN
            } else {
                (x as f32 - 2.0) * 3.25 + c as f32 * 0.015625 - y as f32
            }
        })?;
        let back = decode_kitti_flow(&encode_kitti_flow(&f)?, &Limits::default())?;
        for (a, b) in f.as_slice().iter().zip(back.as_slice()) {
            assert!(a == b || (a.is_nan() && b.is_nan()), "{a} vs {b}");
        }
        Ok(())
    }

    #[test]
    fn eight_bit_png_is_refused() -> Result<(), Box<dyn std::error::Error>> {
        let png = encode_png_u8(&Image::filled(4, 4, 1, 7u8)?)?;
        assert!(matches!(
            decode_kitti_disparity(&png, &Limits::default()),
            Err(FormatError::Unsupported(_))
        ));
        assert!(matches!(
            decode_kitti_flow(&png, &Limits::default()),
            Err(FormatError::Unsupported(_))
        ));
        Ok(())
    }
}
