//! Portable Float Map (PFM): Middlebury 2014 / ETH3D disparity ground truth.
//!
//! Header `Pf` (1 channel) or `PF` (3 channels), then `W H`, then the scale (negative means
//! little-endian), each followed by one whitespace byte, then `f32` rows **bottom to top**.
//! `inf` (and NaN) mark pixels without ground truth; we decode them as NaN and write them as
//! `inf`, as Middlebury does. The data must have exactly the size the header announces (a
//! `\r\n` after the scale is accepted when it does); fewer or more bytes are errors.

use std::path::Path;

use super::{read_bytes, write_atomic, FormatError, IoError, Limits};
use crate::image::Image;

/// The longest header we accept, in bytes (real headers are ~20 bytes).
const MAX_HEADER: usize = 256;

/// Splits the header into its 4 tokens and returns them with the offset of the data.
fn header_tokens(bytes: &[u8]) -> Result<([&[u8]; 4], usize), FormatError> {
    let mut tokens: [&[u8]; 4] = [&[]; 4];
    let mut pos = 0;
    for (i, token) in tokens.iter_mut().enumerate() {
        while pos < bytes.len() && bytes[pos].is_ascii_whitespace() && i > 0 {
            pos += 1;
        }
        let start = pos;
        while pos < bytes.len() && !bytes[pos].is_ascii_whitespace() {
            pos += 1;
            if pos > MAX_HEADER {
                return Err(FormatError::Header("PFM header too long".into()));
            }
        }
        if pos >= bytes.len() {
            return Err(FormatError::Header("PFM header ends early".into()));
        }
        *token = &bytes[start..pos];
        // Exactly one whitespace byte terminates each token (the last one before the data).
        pos += 1;
    }
    Ok((tokens, pos))
}

fn parse_num<T: std::str::FromStr>(token: &[u8], what: &str) -> Result<T, FormatError> {
    std::str::from_utf8(token)
        .ok()
        .and_then(|s| s.parse().ok())
        .ok_or_else(|| {
            FormatError::Header(format!(
                "PFM {what} `{}` is not a number",
                String::from_utf8_lossy(token)
            ))
        })
}

/// Decodes a PFM file: 1 or 3 channels, rows returned top to bottom, non-finite values as NaN.
pub fn decode_pfm(bytes: &[u8], limits: &Limits) -> Result<Image<f32>, FormatError> {
    let ([magic, w, h, scale], data_start) = header_tokens(bytes)?;
    let channels = match magic {
        b"Pf" => 1,
        b"PF" => 3,
        _ => {
            return Err(FormatError::Header(format!(
                "magic `{}` is not Pf or PF",
                String::from_utf8_lossy(&magic[..magic.len().min(16)])
            )))
        }
    };
    let width: usize = parse_num(w, "width")?;
    let height: usize = parse_num(h, "height")?;
    let scale: f64 = parse_num(scale, "scale")?;
    if scale == 0.0 || !scale.is_finite() {
        return Err(FormatError::Header(format!(
            "PFM scale {scale} must be finite and non-zero"
        )));
    }
    limits.check(width, height, channels, 4)?;
    let little = scale < 0.0;
    let n = width * height * channels;
    let expected = (n as u64) * 4;
    let mut data_start = data_start;
    // A Windows line end (`\r\n`) after the scale: the data starts after the `\n`. The header
    // grammar allows one whitespace byte there, so this is accepted only when the size then
    // matches exactly.
    if bytes[data_start - 1] == b'\r'
        && bytes.get(data_start) == Some(&b'\n')
        && (bytes.len() - data_start - 1) as u64 == expected
    {
        data_start += 1;
    }
    let actual = (bytes.len() - data_start) as u64;
    if actual < expected {
        return Err(FormatError::Truncated { expected, actual });
    }
    if actual > expected {
        return Err(FormatError::TrailingData { expected, actual });
    }
    let data = &bytes[data_start..data_start + n * 4];
    let row_len = width * channels;
    let mut out = vec![0f32; n];
    for (src_row, chunk) in data.chunks_exact(row_len * 4).enumerate() {
        let dst_row = height - 1 - src_row;
        let dst = &mut out[dst_row * row_len..(dst_row + 1) * row_len];
        for (v, b) in dst.iter_mut().zip(chunk.chunks_exact(4)) {
            let b = [b[0], b[1], b[2], b[3]];
            let f = if little {
                f32::from_le_bytes(b)
            } else {
                f32::from_be_bytes(b)
            };
            *v = if f.is_finite() { f } else { f32::NAN };
        }
    }
    Image::from_vec(width, height, channels, out).map_err(|e| FormatError::Codec(e.to_string()))
}

/// Byte order of an encoded PFM.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Endian {
    Little,
    Big,
}

/// Encodes a 1- or 3-channel float image as PFM; non-finite values are written as `inf`.
pub fn encode_pfm(img: &Image<f32>, endian: Endian) -> Result<Vec<u8>, FormatError> {
    let magic = match img.channels() {
        1 => "Pf",
        3 => "PF",
        c => return Err(FormatError::Unsupported(format!("{c}-channel PFM"))),
    };
    let scale = match endian {
        Endian::Little => "-1.0",
        Endian::Big => "1.0",
    };
    let mut out = format!("{magic}\n{} {}\n{scale}\n", img.width(), img.height()).into_bytes();
    out.reserve(img.as_slice().len() * 4);
    for y in (0..img.height()).rev() {
        for &v in img.row(y) {
            let v = if v.is_finite() { v } else { f32::INFINITY };
            match endian {
                Endian::Little => out.extend_from_slice(&v.to_le_bytes()),
                Endian::Big => out.extend_from_slice(&v.to_be_bytes()),
            }
        }
    }
    Ok(out)
}

/// Reads a PFM file (see [`decode_pfm`]).
pub fn read_pfm(path: &Path, limits: &Limits) -> Result<Image<f32>, IoError> {
    let bytes = read_bytes(path, limits)?;
    decode_pfm(&bytes, limits).map_err(|e| IoError::format(path, e))
}

/// Writes a little-endian PFM atomically.
pub fn write_pfm(path: &Path, img: &Image<f32>, overwrite: bool) -> Result<(), IoError> {
    let bytes = encode_pfm(img, Endian::Little).map_err(|e| IoError::format(path, e))?;
    write_atomic(path, &bytes, overwrite)
}

#[cfg(test)]
mod tests {
    #[test]
    fn crlf_after_the_scale_is_read_at_the_right_offset_and_sizes_must_match() {
        let limits = crate::io::Limits::default();
        let img = crate::image::Image::from_fn(3, 2, 1, |x, y, _| (10 * y + x) as f32 + 0.5)
            .expect("size");
        let lf = super::encode_pfm(&img, super::Endian::Little).expect("encode");
        // The same file written with Windows line ends.
        let text_end = lf.len() - 3 * 2 * 4;
        let mut crlf = Vec::new();
        for &b in &lf[..text_end] {
            if b == b'\n' {
                crlf.push(b'\r');
            }
            crlf.push(b);
        }
        crlf.extend_from_slice(&lf[text_end..]);
        let back = super::decode_pfm(&crlf, &limits).expect("crlf pfm");
        assert_eq!(back.as_slice(), img.as_slice());
        // One byte too many or too few is an error, never a shifted read.
        let mut long = lf.clone();
        long.push(0);
        assert!(matches!(
            super::decode_pfm(&long, &limits),
            Err(crate::io::FormatError::TrailingData {
                expected: 24,
                actual: 25
            })
        ));
        assert!(matches!(
            super::decode_pfm(&lf[..lf.len() - 1], &limits),
            Err(crate::io::FormatError::Truncated { .. })
        ));
    }

    use super::*;

    fn sample() -> Image<f32> {
        Image::from_fn(5, 3, 1, |x, y, _| {
            if x == 4 && y == 0 {
                f32::NAN
            } else {
                x as f32 + 10.0 * y as f32 + 0.25
            }
        })
        .expect("valid size")
    }

    #[test]
    fn round_trip_both_endiannesses() -> Result<(), FormatError> {
        for endian in [Endian::Little, Endian::Big] {
            let img = sample();
            let back = decode_pfm(&encode_pfm(&img, endian)?, &Limits::default())?;
            assert_eq!(back.size(), (5, 3));
            for y in 0..3 {
                for x in 0..5 {
                    let (a, b) = (img.get(x, y, 0), back.get(x, y, 0));
                    assert!(a == b || (a.is_nan() && b.is_nan()), "{x},{y}: {a} vs {b}");
                }
            }
        }
        Ok(())
    }

    #[test]
    fn rows_are_bottom_to_top_on_disk() -> Result<(), FormatError> {
        let img = sample();
        let bytes = encode_pfm(&img, Endian::Little)?;
        let header = b"Pf\n5 3\n-1.0\n".len();
        // The first stored value is the bottom-left pixel (y = 2).
        let first = f32::from_le_bytes([
            bytes[header],
            bytes[header + 1],
            bytes[header + 2],
            bytes[header + 3],
        ]);
        assert_eq!(first, 20.25);
        Ok(())
    }

    #[test]
    fn bad_headers_and_truncation() {
        let l = Limits::default();
        assert!(matches!(
            decode_pfm(b"P6\n2 2\n-1\n", &l),
            Err(FormatError::Header(_))
        ));
        assert!(matches!(
            decode_pfm(b"Pf\n2 x\n-1\n", &l),
            Err(FormatError::Header(_))
        ));
        assert!(matches!(
            decode_pfm(b"Pf\n2 2\n-1\n\0\0\0\0", &l),
            Err(FormatError::Truncated {
                expected: 16,
                actual: 4
            })
        ));
        assert!(matches!(
            decode_pfm(b"Pf\n99999999 99999999\n-1\n", &l),
            Err(FormatError::TooLarge { .. })
        ));
        assert!(matches!(
            decode_pfm(b"Pf\n2 2\n0\n", &l),
            Err(FormatError::Header(_))
        ));
        assert!(decode_pfm(b"", &l).is_err());
    }
}
