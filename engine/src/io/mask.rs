//! Masks (occlusion, invalid, non-occluded) stored as 8-bit PNG/PGM, gray or palette.
//!
//! Datasets disagree on what a value means, so the caller says how to read it
//! ([`MaskEncoding`]); the result is always "`true` = pixel selected".

use std::path::Path;

use super::image_io::{decode_dynamic, encode_png_u8};
use super::{read_bytes, write_atomic, FormatError, IoError, Limits};
use crate::image::{Image, Mask};

/// How mask values map to "selected".
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MaskEncoding {
    /// Selected where the value is non-zero (e.g. Pandora's `occlusion_pandora.png`: 1 = visible).
    NonZero,
    /// Selected where the value is zero (e.g. Sintel `occlusions/` read as "not occluded").
    Zero,
    /// Selected where the value equals this (e.g. Middlebury 2014 `mask0nocc.png`: 255 = visible).
    Equals(u8),
}

/// Decodes a mask. For RGB (expanded palette) files a pixel's value is its largest channel.
pub fn decode_mask(
    bytes: &[u8],
    encoding: MaskEncoding,
    limits: &Limits,
) -> Result<Mask, FormatError> {
    let d = decode_dynamic(bytes, limits)?;
    let (w, h) = (d.width() as usize, d.height() as usize);
    let values: Vec<u8> = match d {
        image::DynamicImage::ImageLuma8(b) => b.into_raw(),
        image::DynamicImage::ImageRgb8(b) => b
            .into_raw()
            .chunks_exact(3)
            .map(|p| p[0].max(p[1]).max(p[2]))
            .collect(),
        image::DynamicImage::ImageRgba8(b) => b
            .into_raw()
            .chunks_exact(4)
            .map(|p| p[0].max(p[1]).max(p[2]))
            .collect(),
        other => {
            return Err(FormatError::Unsupported(format!(
                "masks must be 8-bit gray, RGB or palette images, this is {:?}",
                other.color()
            )))
        }
    };
    let data = values
        .into_iter()
        .map(|v| match encoding {
            MaskEncoding::NonZero => v != 0,
            MaskEncoding::Zero => v == 0,
            MaskEncoding::Equals(t) => v == t,
        })
        .collect();
    Image::from_vec(w, h, 1, data).map_err(|e| FormatError::Codec(e.to_string()))
}

/// Encodes a mask as an 8-bit gray PNG, 255 = selected, 0 = not.
pub fn encode_mask(mask: &Mask) -> Result<Vec<u8>, FormatError> {
    encode_png_u8(&mask.map(|b| if b { 255u8 } else { 0 }))
}

pub fn read_mask(path: &Path, encoding: MaskEncoding, limits: &Limits) -> Result<Mask, IoError> {
    let bytes = read_bytes(path, limits)?;
    decode_mask(&bytes, encoding, limits).map_err(|e| IoError::format(path, e))
}

pub fn write_mask(path: &Path, mask: &Mask, overwrite: bool) -> Result<(), IoError> {
    let bytes = encode_mask(mask).map_err(|e| IoError::format(path, e))?;
    write_atomic(path, &bytes, overwrite)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_encodings() -> Result<(), Box<dyn std::error::Error>> {
        let m = Image::from_fn(4, 3, 1, |x, y, _| (x + y) % 2 == 0)?;
        let bytes = encode_mask(&m)?;
        let l = Limits::default();
        assert_eq!(decode_mask(&bytes, MaskEncoding::NonZero, &l)?, m);
        assert_eq!(decode_mask(&bytes, MaskEncoding::Equals(255), &l)?, m);
        assert_eq!(decode_mask(&bytes, MaskEncoding::Zero, &l)?, m.map(|b| !b));
        Ok(())
    }
}
