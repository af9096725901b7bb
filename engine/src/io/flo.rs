//! Middlebury `.flo` optical flow (Middlebury, Sintel, FlyingChairs).
//!
//! Little-endian: `f32` tag 202021.25 ("PIEH"), `i32` width, `i32` height, then interleaved
//! `f32` `u, v` row-major. A vector is unknown if `|u|` or `|v|` exceeds 1e9; we decode unknown
//! vectors as NaN in both channels and write them as 1e10. NaN inside a file is not part of the
//! format and is rejected.

use std::path::Path;

use super::{read_bytes, write_atomic, FormatError, IoError, Limits};
use crate::image::Image;

/// The tag float 202021.25, whose bytes read "PIEH".
pub const FLO_TAG: f32 = 202021.25;
/// Components above this magnitude mean "unknown".
pub const UNKNOWN_THRESHOLD: f32 = 1e9;
const UNKNOWN_WRITTEN: f32 = 1e10;

/// Decodes a `.flo` file into a 2-channel image (`u`, `v`), unknown vectors as NaN.
pub fn decode_flo(bytes: &[u8], limits: &Limits) -> Result<Image<f32>, FormatError> {
    if bytes.len() < 12 {
        return Err(FormatError::Truncated {
            expected: 12,
            actual: bytes.len() as u64,
        });
    }
    let word = |i: usize| [bytes[i], bytes[i + 1], bytes[i + 2], bytes[i + 3]];
    let tag = f32::from_le_bytes(word(0));
    if tag != FLO_TAG {
        return Err(FormatError::Header(format!(
            "tag {tag} is not {FLO_TAG} (PIEH)"
        )));
    }
    let w = i32::from_le_bytes(word(4));
    let h = i32::from_le_bytes(word(8));
    if w <= 0 || h <= 0 {
        return Err(FormatError::Header(format!("size {w}x{h} is not positive")));
    }
    let (width, height) = (w as usize, h as usize);
    limits.check(width, height, 2, 4)?;
    let n = width * height * 2;
    let expected = n as u64 * 4;
    let actual = (bytes.len() - 12) as u64;
    if actual < expected {
        return Err(FormatError::Truncated { expected, actual });
    }
    if actual > expected {
        return Err(FormatError::TrailingData { expected, actual });
    }
    let mut out = Vec::with_capacity(n);
    for (i, b) in bytes[12..12 + n * 4].chunks_exact(4).enumerate() {
        let v = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
        if v.is_nan() {
            let p = i / 2;
            return Err(FormatError::InvalidValue(format!(
                "NaN at pixel ({}, {})",
                p % width,
                p / width
            )));
        }
        out.push(v);
    }
    for px in out.chunks_exact_mut(2) {
        if px[0].abs() > UNKNOWN_THRESHOLD || px[1].abs() > UNKNOWN_THRESHOLD {
            px[0] = f32::NAN;
            px[1] = f32::NAN;
        }
    }
    Image::from_vec(width, height, 2, out).map_err(|e| FormatError::Codec(e.to_string()))
}

/// Encodes a 2-channel flow field; non-finite vectors are written as unknown (1e10).
pub fn encode_flo(flow: &Image<f32>) -> Result<Vec<u8>, FormatError> {
    if flow.channels() != 2 {
        return Err(FormatError::Unsupported(format!(
            ".flo needs 2 channels, got {}",
            flow.channels()
        )));
    }
    let (w, h) = (
        i32::try_from(flow.width()).map_err(|_| FormatError::Unsupported("width".into()))?,
        i32::try_from(flow.height()).map_err(|_| FormatError::Unsupported("height".into()))?,
    );
    let mut out = Vec::with_capacity(12 + flow.as_slice().len() * 4);
    out.extend_from_slice(&FLO_TAG.to_le_bytes());
    out.extend_from_slice(&w.to_le_bytes());
    out.extend_from_slice(&h.to_le_bytes());
    for px in flow.as_slice().chunks_exact(2) {
        let known = px[0].is_finite() && px[1].is_finite();
        for &v in px {
            let v = if known { v } else { UNKNOWN_WRITTEN };
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    Ok(out)
}

/// Reads a `.flo` file (see [`decode_flo`]).
pub fn read_flo(path: &Path, limits: &Limits) -> Result<Image<f32>, IoError> {
    let bytes = read_bytes(path, limits)?;
    decode_flo(&bytes, limits).map_err(|e| IoError::format(path, e))
}

/// Writes a `.flo` file atomically.
pub fn write_flo(path: &Path, flow: &Image<f32>, overwrite: bool) -> Result<(), IoError> {
    let bytes = encode_flo(flow).map_err(|e| IoError::format(path, e))?;
    write_atomic(path, &bytes, overwrite)
}

#[cfg(test)]
mod tests {
    #[test]
    fn trailing_bytes_are_refused() {
        let img =
            crate::image::Image::from_fn(3, 2, 2, |x, y, c| (x + y + c) as f32).expect("size");
        let mut bytes = super::encode_flo(&img).expect("encode");
        assert!(super::decode_flo(&bytes, &crate::io::Limits::default()).is_ok());
        bytes.push(0);
        let err = super::decode_flo(&bytes, &crate::io::Limits::default()).expect_err("trailing");
        assert!(
            matches!(
                err,
                crate::io::FormatError::TrailingData {
                    expected: 48,
                    actual: 49
                }
            ),
            "{err}"
        );
    }

    use super::*;

    #[test]
    fn tag_reads_pieh() {
        assert_eq!(&FLO_TAG.to_le_bytes(), b"PIEH");
    }

    #[test]
    fn round_trip_with_unknown() -> Result<(), Box<dyn std::error::Error>> {
        let flow = Image::from_fn(4, 3, 2, |x, y, c| {
            if x == 1 && y == 2 {
                f32::NAN
            } else {
                x as f32 - y as f32 * 0.5 + c as f32
            }
        })?;
        let back = decode_flo(&encode_flo(&flow)?, &Limits::default())?;
        assert_eq!(back.size(), (4, 3));
        assert!(back.get(1, 2, 0).is_nan() && back.get(1, 2, 1).is_nan());
        assert_eq!(back.get(3, 1, 1), 3.0 - 0.5 + 1.0);
        Ok(())
    }

    #[test]
    fn bad_files() {
        let l = Limits::default();
        let mut header = Vec::new();
        header.extend_from_slice(&1.0f32.to_le_bytes());
        header.extend_from_slice(&2i32.to_le_bytes());
        header.extend_from_slice(&2i32.to_le_bytes());
        assert!(matches!(
            decode_flo(&header, &l),
            Err(FormatError::Header(_))
        ));
        let mut lying = FLO_TAG.to_le_bytes().to_vec();
        lying.extend_from_slice(&100_000i32.to_le_bytes());
        lying.extend_from_slice(&100_000i32.to_le_bytes());
        assert!(matches!(
            decode_flo(&lying, &l),
            Err(FormatError::TooLarge { .. })
        ));
        let mut short = FLO_TAG.to_le_bytes().to_vec();
        short.extend_from_slice(&10i32.to_le_bytes());
        short.extend_from_slice(&10i32.to_le_bytes());
        short.extend_from_slice(&[0u8; 40]);
        assert!(matches!(
            decode_flo(&short, &l),
            Err(FormatError::Truncated { .. })
        ));
        let mut nan = FLO_TAG.to_le_bytes().to_vec();
        nan.extend_from_slice(&1i32.to_le_bytes());
        nan.extend_from_slice(&1i32.to_le_bytes());
        nan.extend_from_slice(&f32::NAN.to_le_bytes());
        nan.extend_from_slice(&0f32.to_le_bytes());
        assert!(matches!(
            decode_flo(&nan, &l),
            Err(FormatError::InvalidValue(_))
        ));
        let mut neg = FLO_TAG.to_le_bytes().to_vec();
        neg.extend_from_slice(&(-3i32).to_le_bytes());
        neg.extend_from_slice(&1i32.to_le_bytes());
        assert!(matches!(decode_flo(&neg, &l), Err(FormatError::Header(_))));
        assert!(decode_flo(b"PIE", &l).is_err());
    }
}
