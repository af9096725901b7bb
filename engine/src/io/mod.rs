//! Reading and writing images, ground truth and masks.
//!
//! Every format has a pure `decode_*(bytes, &Limits)` / `encode_*(..) -> Vec<u8>` pair (what the
//! fuzz targets and round-trip tests drive) and file-level `read_*(path, &Limits)` /
//! `write_*(path, .., overwrite)` wrappers that name the file in every error and write
//! atomically (temporary file in the same folder, then rename).
//!
//! Conventions (as `../shared/data/MANIFEST.md`): disparity maps and flow fields are
//! [`Image<f32>`] with 1 resp. 2 channels, and **a non-finite value (NaN) marks a pixel without
//! ground truth**. Stereo: left pixel `(x, y)` matches right pixel `(x - d, y)`. Flow: pixel
//! `(x, y)` of frame t moves to `(x + u, y + v)` in frame t+1.

pub mod flo;
pub mod image_io;
pub mod kitti;
pub mod mask;
pub mod middlebury;
pub mod npy;
pub mod pfm;

use std::io::Write;
use std::path::{Path, PathBuf};

use thiserror::Error;

pub use flo::{decode_flo, encode_flo, read_flo, write_flo};
pub use image_io::{decode_image, read_image, DecodedImage};
pub use kitti::{
    decode_kitti_disparity, decode_kitti_flow, encode_kitti_disparity, encode_kitti_flow,
    read_kitti_disparity, read_kitti_flow, write_kitti_disparity, write_kitti_flow,
};
pub use mask::{decode_mask, encode_mask, read_mask, write_mask, MaskEncoding};
pub use middlebury::{
    decode_scaled_disparity, encode_scaled_disparity, read_scaled_disparity, write_scaled_disparity,
};
pub use npy::{
    decode_npy, encode_npy_f16, encode_npy_f32, encode_npy_u8, read_npy, write_npy_f32,
    write_npy_u8, NpyImage,
};
pub use pfm::{decode_pfm, encode_pfm, read_pfm, write_pfm};

/// Limits checked against header values *before* anything is allocated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Limits {
    /// Largest accepted width in pixels. Default 32768.
    pub max_width: usize,
    /// Largest accepted height in pixels. Default 32768.
    pub max_height: usize,
    /// Largest accepted `width * height`. Default 64 M pixels (ten times a 6 MP Middlebury 2014
    /// image).
    pub max_pixels: usize,
    /// Largest file read into memory, in bytes. Default 1 GiB.
    pub max_file_bytes: u64,
    /// Largest single decode allocation, in bytes. Default 2 GiB.
    pub max_alloc_bytes: u64,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_width: 32_768,
            max_height: 32_768,
            max_pixels: 64 << 20,
            max_file_bytes: 1 << 30,
            max_alloc_bytes: 2 << 30,
        }
    }
}

impl Limits {
    /// Checks a `width x height x channels` buffer of `bytes_per_value`-byte values.
    pub fn check(
        &self,
        width: usize,
        height: usize,
        channels: usize,
        bytes_per_value: usize,
    ) -> Result<(), FormatError> {
        let too_large = |reason: String| FormatError::TooLarge {
            width,
            height,
            reason,
        };
        if width == 0 || height == 0 {
            return Err(FormatError::Header(format!(
                "image size {width}x{height} is empty"
            )));
        }
        if width > self.max_width {
            return Err(too_large(format!(
                "width over the limit {}",
                self.max_width
            )));
        }
        if height > self.max_height {
            return Err(too_large(format!(
                "height over the limit {}",
                self.max_height
            )));
        }
        let pixels = width
            .checked_mul(height)
            .ok_or_else(|| too_large("pixel count overflows".into()))?;
        if pixels > self.max_pixels {
            return Err(too_large(format!(
                "{pixels} pixels over the limit {}",
                self.max_pixels
            )));
        }
        let bytes = (pixels as u64)
            .saturating_mul(channels as u64)
            .saturating_mul(bytes_per_value as u64);
        if bytes > self.max_alloc_bytes {
            return Err(too_large(format!(
                "{bytes} bytes over the allocation limit {}",
                self.max_alloc_bytes
            )));
        }
        Ok(())
    }
}

/// What is wrong with the bytes of a file (no path: see [`IoError`]).
#[derive(Debug, Error, Clone, PartialEq)]
pub enum FormatError {
    /// The magic number / tag / header line is not the expected one.
    #[error("bad header: {0}")]
    Header(String),
    /// The file ends before the data its header announces.
    #[error("truncated: header announces {expected} bytes of data, file has {actual}")]
    Truncated { expected: u64, actual: u64 },
    /// The file holds more bytes than its header announces (a wrong header, or a wrong
    /// offset: reading on would give silently wrong values).
    #[error("trailing data: header announces {expected} bytes of data, file has {actual}")]
    TrailingData { expected: u64, actual: u64 },
    /// Header values exceed [`Limits`].
    #[error("image {width}x{height} refused: {reason}")]
    TooLarge {
        width: usize,
        height: usize,
        reason: String,
    },
    /// A value that the format does not allow (e.g. NaN in a `.flo`).
    #[error("invalid value: {0}")]
    InvalidValue(String),
    /// Well-formed, but a variant we do not read (e.g. a 16-bit mask where 8 bits are expected).
    #[error("unsupported: {0}")]
    Unsupported(String),
    /// The image codec failed (PNG/JPEG/PNM decoding or encoding).
    #[error("{0}")]
    Codec(String),
}

/// An error reading or writing a file: always names the file.
#[derive(Debug, Error)]
pub enum IoError {
    #[error("{path}: cannot read: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: cannot write: {source}")]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: refusing to overwrite an existing file (pass --overwrite to replace it)")]
    Exists { path: PathBuf },
    #[error("{path}: {source}")]
    Format { path: PathBuf, source: FormatError },
    #[error("{path}: file is {size} bytes, over the limit of {limit} bytes")]
    FileTooLarge {
        path: PathBuf,
        size: u64,
        limit: u64,
    },
    /// An image, mask or ground truth whose size does not match the image it belongs to.
    #[error("{path}: size {actual_width}x{actual_height} does not match the expected {expected_width}x{expected_height}")]
    SizeMismatch {
        path: PathBuf,
        expected_width: usize,
        expected_height: usize,
        actual_width: usize,
        actual_height: usize,
    },
}

impl IoError {
    /// Attaches a path to a [`FormatError`].
    pub fn format(path: &Path, source: FormatError) -> Self {
        Self::Format {
            path: path.to_path_buf(),
            source,
        }
    }

    /// The file the error is about.
    pub fn path(&self) -> &Path {
        match self {
            Self::Read { path, .. }
            | Self::Write { path, .. }
            | Self::Exists { path }
            | Self::Format { path, .. }
            | Self::FileTooLarge { path, .. }
            | Self::SizeMismatch { path, .. } => path,
        }
    }
}

/// Reads a whole file, refusing files over `limits.max_file_bytes` before reading them.
pub fn read_bytes(path: &Path, limits: &Limits) -> Result<Vec<u8>, IoError> {
    let read_err = |source| IoError::Read {
        path: path.to_path_buf(),
        source,
    };
    let file = std::fs::File::open(path).map_err(read_err)?;
    let size = file.metadata().map_err(read_err)?.len();
    if size > limits.max_file_bytes {
        return Err(IoError::FileTooLarge {
            path: path.to_path_buf(),
            size,
            limit: limits.max_file_bytes,
        });
    }
    let mut bytes = Vec::with_capacity(size as usize);
    use std::io::Read;
    file.take(limits.max_file_bytes + 1)
        .read_to_end(&mut bytes)
        .map_err(read_err)?;
    if bytes.len() as u64 > limits.max_file_bytes {
        return Err(IoError::FileTooLarge {
            path: path.to_path_buf(),
            size: bytes.len() as u64,
            limit: limits.max_file_bytes,
        });
    }
    Ok(bytes)
}

/// Writes `bytes` to `path` atomically: a temporary file in the same folder, flushed, then
/// renamed over the target. Unless `overwrite`, an existing file is an error
/// ([`IoError::Exists`]) and is left untouched.
pub fn write_atomic(path: &Path, bytes: &[u8], overwrite: bool) -> Result<(), IoError> {
    write_atomic_with(path, overwrite, |w| w.write_all(bytes))
}

/// [`write_atomic`] with the bytes streamed by `write` (through a buffer), so a large output
/// is never held in memory whole.
pub fn write_atomic_with(
    path: &Path,
    overwrite: bool,
    write: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> Result<(), IoError> {
    let write_err = |source| IoError::Write {
        path: path.to_path_buf(),
        source,
    };
    if !overwrite && path.exists() {
        return Err(IoError::Exists {
            path: path.to_path_buf(),
        });
    }
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let file_name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    // Unique per process and call, so concurrent writers never share a temporary file.
    static COUNTER: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let tmp = dir.join(format!(".{file_name}.{}.{n}.tmp", std::process::id()));
    let result = (|| {
        let mut f = std::io::BufWriter::new(std::fs::File::create(&tmp)?);
        write(&mut f)?;
        let f = f
            .into_inner()
            .map_err(std::io::IntoInnerError::into_error)?;
        f.sync_all()?;
        if !overwrite && path.exists() {
            return Err(std::io::Error::new(
                std::io::ErrorKind::AlreadyExists,
                "file appeared while writing",
            ));
        }
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result.map_err(write_err)
}

/// Lower-case file extension, or "".
pub(crate) fn extension(path: &Path) -> String {
    path.extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limits_refuse_before_allocating() {
        let l = Limits::default();
        assert!(l.check(100, 100, 2, 4).is_ok());
        assert!(matches!(
            l.check(40_000, 10, 1, 1),
            Err(FormatError::TooLarge { .. })
        ));
        assert!(matches!(
            l.check(30_000, 30_000, 1, 1),
            Err(FormatError::TooLarge { .. })
        ));
        assert!(matches!(l.check(0, 10, 1, 1), Err(FormatError::Header(_))));
    }

    #[test]
    fn atomic_write_does_not_overwrite_unless_asked() -> Result<(), Box<dyn std::error::Error>> {
        let dir = tempfile::tempdir()?;
        let p = dir.path().join("a.bin");
        write_atomic(&p, b"one", false)?;
        let err = write_atomic(&p, b"two", false);
        assert!(matches!(err, Err(IoError::Exists { .. })));
        assert_eq!(std::fs::read(&p)?, b"one");
        write_atomic(&p, b"two", true)?;
        assert_eq!(std::fs::read(&p)?, b"two");
        // No temporary files left behind.
        assert_eq!(std::fs::read_dir(dir.path())?.count(), 1);
        Ok(())
    }

    #[test]
    fn file_size_limit() -> Result<(), Box<dyn std::error::Error>> {
        let dir = tempfile::tempdir()?;
        let p = dir.path().join("big");
        std::fs::write(&p, vec![0u8; 100])?;
        let l = Limits {
            max_file_bytes: 50,
            ..Limits::default()
        };
        assert!(matches!(
            read_bytes(&p, &l),
            Err(IoError::FileTooLarge { size: 100, .. })
        ));
        assert!(matches!(
            read_bytes(&dir.path().join("missing"), &l),
            Err(IoError::Read { .. })
        ));
        Ok(())
    }
}
