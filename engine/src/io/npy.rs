//! NumPy `.npy` arrays of images: `(height, width, channels)` or `(height, width)`, C order.
//!
//! The format (NumPy's `lib.format`, versions 1.0, 2.0 and 3.0): the magic `\x93NUMPY`, a
//! major and a minor version byte, the header length (`u16` little-endian in 1.0, `u32` in
//! 2.0 / 3.0), then a Python dict literal `{'descr': '<f4', 'fortran_order': False, 'shape':
//! (h, w, c), }` padded with spaces to a multiple of 64 bytes and ended by `\n`, then the raw
//! values. Read: `f2`, `f4` and `f8` (either byte order; widened or narrowed to `f32`) and
//! `u1`; written: `<f4`, `<f2` (half the size) and `|u1`, version 1.0, as `np.save` does.
//!
//! What is refused, before anything is allocated: a header over 64 KiB, a shape that is not
//! 2-D or 3-D or exceeds [`Limits`], Fortran order, data shorter or longer than the shape.

use std::path::Path;

use super::{read_bytes, write_atomic_with, FormatError, IoError, Limits};
use crate::image::Image;

const MAGIC: &[u8] = b"\x93NUMPY";
/// Longest header read (NumPy itself refuses headers over 10 000 bytes by default).
const MAX_HEADER: usize = 65_536;

/// The values of a decoded array, as an image of `(width, height, channels)`.
#[derive(Debug, Clone, PartialEq)]
pub enum NpyImage {
    /// `f4` or `f8` values.
    F32(Image<f32>),
    /// `u1` values.
    U8(Image<u8>),
}

impl NpyImage {
    /// `(width, height, channels)`.
    pub fn shape(&self) -> (usize, usize, usize) {
        match self {
            Self::F32(i) => (i.width(), i.height(), i.channels()),
            Self::U8(i) => (i.width(), i.height(), i.channels()),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Dtype {
    F2 { little: bool },
    F4 { little: bool },
    F8 { little: bool },
    U1,
}

impl Dtype {
    fn parse(descr: &str) -> Result<Self, FormatError> {
        // A descr without a byte-order character (`'f4'`, as some writers put it) is native
        // order, as NumPy reads it.
        let (order, kind) = match descr.chars().next() {
            Some('<' | '>' | '|' | '=') => descr.split_at(1),
            _ => ("=", descr),
        };
        let little = match order {
            "<" | "|" | "=" => true,
            ">" => false,
            _ => return Err(unsupported_dtype(descr)),
        };
        match (kind, order) {
            ("f2", "<" | ">" | "=") => Ok(Self::F2 { little }),
            ("f4", "<" | ">" | "=") => Ok(Self::F4 { little }),
            ("f8", "<" | ">" | "=") => Ok(Self::F8 { little }),
            ("u1", _) => Ok(Self::U1),
            _ => Err(unsupported_dtype(descr)),
        }
    }

    fn bytes(self) -> usize {
        match self {
            Self::F2 { .. } => 2,
            Self::F4 { .. } => 4,
            Self::F8 { .. } => 8,
            Self::U1 => 1,
        }
    }
}

fn unsupported_dtype(descr: &str) -> FormatError {
    FormatError::Unsupported(format!(
        "dtype `{descr}` (float16, float32, float64 or uint8 are read: `a.astype(np.float32)`)"
    ))
}

/// A value of the header dict.
#[derive(Debug, Clone, PartialEq)]
enum Value {
    Str(String),
    Bool(bool),
    Tuple(Vec<usize>),
}

/// Parses the header dict: string keys; string, `True` / `False` or integer-tuple values.
fn parse_header(text: &str) -> Result<Vec<(String, Value)>, FormatError> {
    let bad = |what: &str| FormatError::Header(format!("npy header: {what}"));
    let s = text.trim();
    let inner = s
        .strip_prefix('{')
        .and_then(|s| s.strip_suffix('}'))
        .ok_or_else(|| bad("not a dict"))?;
    let mut rest = inner.trim_start();
    let mut out = Vec::new();
    let quoted = |s: &str| -> Result<(String, usize), FormatError> {
        let q = s.chars().next().filter(|c| *c == '\'' || *c == '"');
        let q = q.ok_or_else(|| bad("expected a quoted string"))?;
        let end = s[1..].find(q).ok_or_else(|| bad("unterminated string"))?;
        Ok((s[1..1 + end].to_string(), end + 2))
    };
    while !rest.is_empty() {
        let (key, used) = quoted(rest)?;
        rest = rest[used..].trim_start();
        rest = rest
            .strip_prefix(':')
            .ok_or_else(|| bad("expected `:` after a key"))?
            .trim_start();
        let value = if rest.starts_with('\'') || rest.starts_with('"') {
            let (v, used) = quoted(rest)?;
            rest = &rest[used..];
            Value::Str(v)
        } else if let Some(r) = rest.strip_prefix("True") {
            rest = r;
            Value::Bool(true)
        } else if let Some(r) = rest.strip_prefix("False") {
            rest = r;
            Value::Bool(false)
        } else if let Some(r) = rest.strip_prefix('(') {
            let end = r.find(')').ok_or_else(|| bad("unterminated shape tuple"))?;
            let mut dims = Vec::new();
            for part in r[..end].split(',').map(str::trim).filter(|p| !p.is_empty()) {
                // NumPy writes plain integers; older versions an `L` suffix.
                let digits = part.strip_suffix('L').unwrap_or(part);
                dims.push(
                    digits
                        .parse::<usize>()
                        .map_err(|_| bad(&format!("shape entry `{part}` is not a size")))?,
                );
            }
            rest = &r[end + 1..];
            Value::Tuple(dims)
        } else {
            return Err(bad(&format!("unexpected value for `{key}`")));
        };
        out.push((key, value));
        rest = rest.trim_start();
        rest = rest.strip_prefix(',').unwrap_or(rest).trim_start();
    }
    Ok(out)
}

/// Decodes a `.npy` array of shape `(h, w, c)` or `(h, w)` (then one channel).
pub fn decode_npy(bytes: &[u8], limits: &Limits) -> Result<NpyImage, FormatError> {
    if bytes.len() < MAGIC.len() + 2 || &bytes[..MAGIC.len()] != MAGIC {
        return Err(FormatError::Header(
            "not a NumPy .npy file (no \\x93NUMPY magic)".into(),
        ));
    }
    let major = bytes[6];
    let (len_bytes, utf8) = match major {
        1 => (2, false),
        2 => (4, false),
        3 => (4, true),
        v => return Err(FormatError::Unsupported(format!("npy format version {v}"))),
    };
    let start = 8 + len_bytes;
    if bytes.len() < start {
        return Err(FormatError::Truncated {
            expected: start as u64,
            actual: bytes.len() as u64,
        });
    }
    let header_len = if len_bytes == 2 {
        u16::from_le_bytes([bytes[8], bytes[9]]) as usize
    } else {
        u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize
    };
    if header_len > MAX_HEADER {
        return Err(FormatError::Header(format!(
            "npy header of {header_len} bytes (over {MAX_HEADER})"
        )));
    }
    let data_start = start + header_len;
    if bytes.len() < data_start {
        return Err(FormatError::Truncated {
            expected: data_start as u64,
            actual: bytes.len() as u64,
        });
    }
    let raw = &bytes[start..data_start];
    if !utf8 && !raw.is_ascii() {
        return Err(FormatError::Header("npy header is not ASCII".into()));
    }
    let text = std::str::from_utf8(raw)
        .map_err(|_| FormatError::Header("npy header is not UTF-8".into()))?;
    let mut descr = None;
    let mut fortran = None;
    let mut shape = None;
    for (key, value) in parse_header(text)? {
        match (key.as_str(), value) {
            ("descr", Value::Str(s)) => descr = Some(s),
            ("fortran_order", Value::Bool(b)) => fortran = Some(b),
            ("shape", Value::Tuple(t)) => shape = Some(t),
            (k @ ("descr" | "fortran_order" | "shape"), v) => {
                return Err(FormatError::Header(format!(
                    "npy header: `{k}` has the wrong kind of value ({v:?})"
                )))
            }
            _ => {}
        }
    }
    let missing = |k: &str| FormatError::Header(format!("npy header has no `{k}`"));
    let dtype = Dtype::parse(&descr.ok_or_else(|| missing("descr"))?)?;
    if fortran.ok_or_else(|| missing("fortran_order"))? {
        return Err(FormatError::Unsupported(
            "Fortran-ordered array (save `np.ascontiguousarray(a)`)".into(),
        ));
    }
    let shape = shape.ok_or_else(|| missing("shape"))?;
    let (h, w, c) = match shape.as_slice() {
        [h, w] => (*h, *w, 1),
        [h, w, c] => (*h, *w, *c),
        other => {
            return Err(FormatError::Unsupported(format!(
                "shape {other:?}: an image is (height, width) or (height, width, channels)"
            )))
        }
    };
    if c == 0 {
        return Err(FormatError::Header("shape has 0 channels".into()));
    }
    // Checked as the decoded values (f32 for f2 and f8), before any allocation.
    limits.check(w, h, c, if dtype == Dtype::U1 { 1 } else { 4 })?;
    let n = w * h * c;
    let expected = (n as u64).saturating_mul(dtype.bytes() as u64);
    let actual = (bytes.len() - data_start) as u64;
    if actual < expected {
        return Err(FormatError::Truncated { expected, actual });
    }
    if actual > expected {
        return Err(FormatError::TrailingData { expected, actual });
    }
    let data = &bytes[data_start..];
    let to_err = |e: crate::image::ImageError| FormatError::Codec(e.to_string());
    // Each value's bytes in little-endian order, then converted to f32.
    fn value<const N: usize>(b: &[u8], little: bool) -> [u8; N] {
        let mut v: [u8; N] = b.try_into().expect("chunks of N bytes");
        if !little {
            v.reverse();
        }
        v
    }
    let values: Vec<f32> = match dtype {
        Dtype::U1 => {
            return Ok(NpyImage::U8(
                Image::from_vec(w, h, c, data.to_vec()).map_err(to_err)?,
            ))
        }
        Dtype::F2 { little } => data
            .chunks_exact(2)
            .map(|b| half::f16::from_le_bytes(value(b, little)).to_f32())
            .collect(),
        Dtype::F4 { little } => data
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes(value(b, little)))
            .collect(),
        Dtype::F8 { little } => {
            let v: Vec<f64> = data
                .chunks_exact(8)
                .map(|b| f64::from_le_bytes(value(b, little)))
                .collect();
            // A finite float64 beyond float32's range would become infinite: say so (not
            // "non-finite", which it is not).
            if let Some(i) = v
                .iter()
                .position(|x| x.is_finite() && x.abs() > f64::from(f32::MAX))
            {
                return Err(FormatError::InvalidValue(format!(
                    "float64 value {:e} at index {i} is outside the float32 range (|x| <= {:e})",
                    v[i],
                    f32::MAX
                )));
            }
            v.into_iter().map(|x| x as f32).collect()
        }
    };
    Ok(NpyImage::F32(
        Image::from_vec(w, h, c, values).map_err(to_err)?,
    ))
}

/// The version 1.0 header of a `(h, w, c)` C-order array of `descr`, padded to 64 bytes.
fn header(descr: &str, h: usize, w: usize, c: usize) -> Vec<u8> {
    let mut dict =
        format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': ({h}, {w}, {c}), }}");
    // magic (6) + version (2) + length (2) + dict + '\n' is a multiple of 64.
    let unpadded = MAGIC.len() + 4 + dict.len() + 1;
    dict.extend(std::iter::repeat_n(
        ' ',
        unpadded.next_multiple_of(64) - unpadded,
    ));
    dict.push('\n');
    let mut out = Vec::with_capacity(MAGIC.len() + 4 + dict.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&[1, 0]);
    out.extend_from_slice(&(dict.len() as u16).to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    out
}

/// Encodes a float image as a `<f4` array of shape `(height, width, channels)`.
pub fn encode_npy_f32(img: &Image<f32>) -> Vec<u8> {
    let mut out = Vec::new();
    write_f32(&mut out, img, false).expect("writing into memory cannot fail");
    out
}

/// Encodes a float image as a `<f2` array (IEEE half, rounded to nearest) of shape
/// `(height, width, channels)`.
pub fn encode_npy_f16(img: &Image<f32>) -> Vec<u8> {
    let mut out = Vec::new();
    write_f32(&mut out, img, true).expect("writing into memory cannot fail");
    out
}

/// Encodes a byte image as a `|u1` array of shape `(height, width, channels)`.
pub fn encode_npy_u8(img: &Image<u8>) -> Vec<u8> {
    let mut out = Vec::new();
    write_u8(&mut out, img).expect("writing into memory cannot fail");
    out
}

/// Writes the header and the values of a float image (`<f2` with `half`, else `<f4`),
/// converted a block at a time: the one float encoder of [`encode_npy_f32`],
/// [`encode_npy_f16`] and [`write_npy`].
fn write_f32(w: &mut dyn std::io::Write, i: &Image<f32>, half: bool) -> std::io::Result<()> {
    let descr = if half { "<f2" } else { "<f4" };
    w.write_all(&header(descr, i.height(), i.width(), i.channels()))?;
    for chunk in i.as_slice().chunks(16_384) {
        let bytes: Vec<u8> = if half {
            chunk
                .iter()
                .flat_map(|v| half::f16::from_f32(*v).to_le_bytes())
                .collect()
        } else {
            chunk.iter().flat_map(|v| v.to_le_bytes()).collect()
        };
        w.write_all(&bytes)?;
    }
    Ok(())
}

fn write_u8(w: &mut dyn std::io::Write, i: &Image<u8>) -> std::io::Result<()> {
    w.write_all(&header("|u1", i.height(), i.width(), i.channels()))?;
    w.write_all(i.as_slice())
}

/// Reads a `.npy` file (see [`decode_npy`]).
pub fn read_npy(path: &Path, limits: &Limits) -> Result<NpyImage, IoError> {
    // The file and its decoded values (at most twice its size) must fit the memory budget
    // before the file is read.
    if let Ok(m) = std::fs::metadata(path) {
        crate::budget::check(
            &format!("reading {}", path.display()),
            m.len().saturating_mul(2),
            None,
            "",
        )
        .map_err(|e| IoError::format(path, FormatError::Unsupported(e.to_string())))?;
    }
    let bytes = read_bytes(path, limits)?;
    decode_npy(&bytes, limits).map_err(|e| IoError::format(path, e))
}

/// Writes a float image as `.npy` (`<f2` with `half`, else `<f4`), atomically and streamed:
/// a large map is never copied whole.
pub fn write_npy_f32(
    path: &Path,
    img: &Image<f32>,
    half: bool,
    overwrite: bool,
) -> Result<(), IoError> {
    write_atomic_with(path, overwrite, |w| write_f32(w, img, half))
}

/// Writes a byte image as a `|u1` `.npy`, atomically.
pub fn write_npy_u8(path: &Path, img: &Image<u8>, overwrite: bool) -> Result<(), IoError> {
    write_atomic_with(path, overwrite, |w| write_u8(w, img))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lim() -> Limits {
        Limits::default()
    }

    #[test]
    fn round_trips_and_header_is_aligned() {
        let img =
            Image::from_fn(5, 3, 4, |x, y, c| (x * 100 + y * 10 + c) as f32 - 7.5).expect("size");
        let bytes = encode_npy_f32(&img);
        let header_end = bytes.iter().position(|b| *b == b'\n').expect("newline") + 1;
        assert_eq!(header_end % 64, 0);
        assert_eq!(bytes.len(), header_end + 5 * 3 * 4 * 4);
        assert_eq!(decode_npy(&bytes, &lim()), Ok(NpyImage::F32(img)));
        let bytes8 = Image::from_fn(2, 2, 3, |x, y, c| (x + 2 * y + 4 * c) as u8).expect("size");
        assert_eq!(
            decode_npy(&encode_npy_u8(&bytes8), &lim()),
            Ok(NpyImage::U8(bytes8))
        );
    }

    #[test]
    fn the_streamed_file_is_the_encoded_bytes() {
        let dir = tempfile::tempdir().expect("tempdir");
        let img =
            Image::from_fn(70, 300, 3, |x, y, c| (x * 3 + y * 7 + c) as f32 * 0.01).expect("size");
        let p = dir.path().join("a.npy");
        write_npy_f32(&p, &img, false, false).expect("write");
        assert_eq!(std::fs::read(&p).expect("read"), encode_npy_f32(&img));
        let h = dir.path().join("h.npy");
        write_npy_f32(&h, &img, true, false).expect("write");
        assert_eq!(std::fs::read(&h).expect("read"), encode_npy_f16(&img));
        let NpyImage::F32(back) = decode_npy(&encode_npy_f16(&img), &lim()).expect("f2") else {
            panic!("float");
        };
        for (a, b) in img.as_slice().iter().zip(back.as_slice()) {
            assert!((a - b).abs() <= a.abs() / 1024.0, "{a} {b}");
        }
        let err = write_npy_f32(&p, &img, false, false).expect_err("exists");
        assert!(matches!(err, IoError::Exists { .. }), "{err}");
    }

    /// Headers written by other versions of NumPy: 2-D shape, `L` suffixes, version 2.0,
    /// big-endian and double values.
    #[test]
    fn reads_the_variants_numpy_writes() {
        let make = |major: u8, dict: &str, data: &[u8]| {
            let mut out = MAGIC.to_vec();
            out.extend_from_slice(&[major, 0]);
            if major == 1 {
                out.extend_from_slice(&(dict.len() as u16).to_le_bytes());
            } else {
                out.extend_from_slice(&(dict.len() as u32).to_le_bytes());
            }
            out.extend_from_slice(dict.as_bytes());
            out.extend_from_slice(data);
            out
        };
        let be: Vec<u8> = [1.5f32, -2.0]
            .iter()
            .flat_map(|v| v.to_be_bytes())
            .collect();
        let a = make(
            1,
            "{'descr': '>f4', 'fortran_order': False, 'shape': (1L, 2L), }\n",
            &be,
        );
        let NpyImage::F32(img) = decode_npy(&a, &lim()).expect("decodes") else {
            panic!("float");
        };
        assert_eq!((img.width(), img.height(), img.channels()), (2, 1, 1));
        assert_eq!(img.as_slice(), &[1.5, -2.0]);
        let le8: Vec<u8> = [0.25f64, 3.0]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let b = make(
            2,
            "{\"shape\": (1, 1, 2), \"fortran_order\": False, \"descr\": \"<f8\"}\n",
            &le8,
        );
        let NpyImage::F32(img) = decode_npy(&b, &lim()).expect("decodes") else {
            panic!("float");
        };
        assert_eq!(img.as_slice(), &[0.25, 3.0]);
        // No byte-order character: native order, as NumPy reads it.
        let le4: Vec<u8> = [1.5f32, -2.0]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let c = make(
            1,
            "{'descr': 'f4', 'fortran_order': False, 'shape': (1, 2), }\n",
            &le4,
        );
        let NpyImage::F32(img) = decode_npy(&c, &lim()).expect("'f4' decodes") else {
            panic!("float");
        };
        assert_eq!(img.as_slice(), &[1.5, -2.0]);
        // A finite float64 past float32's range is refused as such, not as "non-finite".
        let big: Vec<u8> = [1e300f64, 1.0]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let d = make(
            1,
            "{'descr': '<f8', 'fortran_order': False, 'shape': (1, 2), }\n",
            &big,
        );
        let e = decode_npy(&d, &lim())
            .expect_err("out of range")
            .to_string();
        assert!(
            e.contains("outside the float32 range") && e.contains("index 0"),
            "{e}"
        );
    }

    #[test]
    fn refuses_what_it_cannot_read_faithfully() {
        let img = Image::filled(4, 2, 2, 1.0f32).expect("size");
        let good = encode_npy_f32(&img);
        let msg = |b: &[u8]| decode_npy(b, &lim()).expect_err("refused").to_string();
        assert!(msg(&good[..good.len() - 1]).contains("truncated"));
        let mut long = good.clone();
        long.push(0);
        assert!(msg(&long).contains("trailing"));
        assert!(msg(b"P5\n").contains("magic"));
        // Replaces `from` in the header and rewrites the header length.
        let swap = |from: &str, to: &str| {
            let end = good.iter().position(|b| *b == b'\n').expect("newline") + 1;
            let dict = std::str::from_utf8(&good[10..end]).expect("ASCII header");
            let dict = dict.replacen(from, to, 1);
            let mut out = good[..8].to_vec();
            out.extend_from_slice(&(dict.len() as u16).to_le_bytes());
            out.extend_from_slice(dict.as_bytes());
            out.extend_from_slice(&good[end..]);
            out
        };
        assert!(msg(&swap("False", "True")).contains("Fortran"));
        assert!(msg(&swap("'<f4'", "'<i4'")).contains("dtype"));
        assert!(msg(&swap("(2, 4, 2)", "(2, 4, 0)")).contains("0 channels"));
        assert!(msg(&swap("(2, 4, 2)", "(4, 2)")).contains("trailing"));
        assert!(msg(&swap("(2, 4, 2)", "(2, 4, 2, 1)")).contains("shape"));
        assert!(msg(&swap("'descr': '<f4', ", "")).contains("no `descr`"));
        assert!(msg(&swap("(2, 4, 2)", "(2, -4, 2)")).contains("not a size"));
        // A lying shape is refused by the limits, before allocating.
        let lying = swap("(2, 4, 2)", "(99999999, 99999999, 2)");
        assert!(msg(&lying).contains("refused"));
    }
}
