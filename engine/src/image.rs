//! The one image type of the engine: a pixel-interleaved (pixel-contiguous) 2-D array with a
//! runtime channel count.
//!
//! The same type holds 8/16-bit input images (`Image<u8>`, `Image<u16>`), normalised `f32`
//! images in `[0, 1]` for algorithms (`Image<f32>`), disparity maps (1 channel), flow fields
//! (2 channels) and dense feature maps (`dim` channels): one pixel's values are always contiguous,
//! so a matcher reads a descriptor vector as one slice.

use thiserror::Error;

/// Errors constructing or combining images.
#[derive(Debug, Error, Clone, PartialEq, Eq)]
pub enum ImageError {
    /// The buffer length does not equal `width * height * channels`.
    #[error("buffer holds {len} values but a {width}x{height}x{channels} image needs {expected}")]
    BufferSize {
        width: usize,
        height: usize,
        channels: usize,
        len: usize,
        expected: usize,
    },
    /// An image must have at least one channel.
    #[error("an image needs at least one channel")]
    NoChannels,
    /// Two images that must have the same size do not.
    #[error("image sizes differ: {left_width}x{left_height} vs {right_width}x{right_height}")]
    SizeMismatch {
        left_width: usize,
        left_height: usize,
        right_width: usize,
        right_height: usize,
    },
    /// `width * height * channels` overflows `usize`.
    #[error("image dimensions {width}x{height}x{channels} overflow")]
    Overflow {
        width: usize,
        height: usize,
        channels: usize,
    },
}

/// A `width x height` image with `channels` interleaved values per pixel, rows top to bottom.
#[derive(Clone, PartialEq)]
pub struct Image<T> {
    width: usize,
    height: usize,
    channels: usize,
    data: Vec<T>,
}

impl<T> std::fmt::Debug for Image<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Image")
            .field("width", &self.width)
            .field("height", &self.height)
            .field("channels", &self.channels)
            .field("type", &std::any::type_name::<T>())
            .finish()
    }
}

fn checked_len(width: usize, height: usize, channels: usize) -> Result<usize, ImageError> {
    if channels == 0 {
        return Err(ImageError::NoChannels);
    }
    width
        .checked_mul(height)
        .and_then(|n| n.checked_mul(channels))
        .ok_or(ImageError::Overflow {
            width,
            height,
            channels,
        })
}

impl<T: Copy> Image<T> {
    /// Channels `first .. first + count` of every pixel (e.g. the flow of a scene-flow field).
    /// Panics when they are not channels of the image.
    pub fn select_channels(&self, first: usize, count: usize) -> Image<T> {
        assert!(
            count > 0 && first + count <= self.channels(),
            "channels out of range"
        );
        let c = self.channels();
        let data = self
            .as_slice()
            .chunks_exact(c)
            .flat_map(|px| px[first..first + count].iter().copied())
            .collect();
        Image::from_vec(self.width(), self.height(), count, data).expect("size of the source")
    }

    /// An image filled with `value`.
    pub fn filled(
        width: usize,
        height: usize,
        channels: usize,
        value: T,
    ) -> Result<Self, ImageError> {
        let len = checked_len(width, height, channels)?;
        Ok(Self {
            width,
            height,
            channels,
            data: vec![value; len],
        })
    }

    /// Wraps an existing pixel-interleaved buffer.
    pub fn from_vec(
        width: usize,
        height: usize,
        channels: usize,
        data: Vec<T>,
    ) -> Result<Self, ImageError> {
        let expected = checked_len(width, height, channels)?;
        if data.len() != expected {
            return Err(ImageError::BufferSize {
                width,
                height,
                channels,
                len: data.len(),
                expected,
            });
        }
        Ok(Self {
            width,
            height,
            channels,
            data,
        })
    }

    /// Builds an image from a function of `(x, y, channel)`.
    pub fn from_fn(
        width: usize,
        height: usize,
        channels: usize,
        mut f: impl FnMut(usize, usize, usize) -> T,
    ) -> Result<Self, ImageError> {
        let len = checked_len(width, height, channels)?;
        let mut data = Vec::with_capacity(len);
        for y in 0..height {
            for x in 0..width {
                for c in 0..channels {
                    data.push(f(x, y, c));
                }
            }
        }
        Ok(Self {
            width,
            height,
            channels,
            data,
        })
    }

    pub fn width(&self) -> usize {
        self.width
    }

    pub fn height(&self) -> usize {
        self.height
    }

    pub fn channels(&self) -> usize {
        self.channels
    }

    /// `(width, height)`.
    pub fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    /// Number of pixels.
    pub fn len_pixels(&self) -> usize {
        self.width * self.height
    }

    pub fn as_slice(&self) -> &[T] {
        &self.data
    }

    pub fn as_mut_slice(&mut self) -> &mut [T] {
        &mut self.data
    }

    pub fn into_vec(self) -> Vec<T> {
        self.data
    }

    /// The `channels` values of pixel `(x, y)`. Panics when out of bounds (a programming error).
    #[inline]
    pub fn pixel(&self, x: usize, y: usize) -> &[T] {
        let i = (y * self.width + x) * self.channels;
        &self.data[i..i + self.channels]
    }

    #[inline]
    pub fn pixel_mut(&mut self, x: usize, y: usize) -> &mut [T] {
        let i = (y * self.width + x) * self.channels;
        &mut self.data[i..i + self.channels]
    }

    /// Value of channel `c` at `(x, y)`.
    #[inline]
    pub fn get(&self, x: usize, y: usize, c: usize) -> T {
        self.data[(y * self.width + x) * self.channels + c]
    }

    #[inline]
    pub fn set(&mut self, x: usize, y: usize, c: usize, v: T) {
        self.data[(y * self.width + x) * self.channels + c] = v;
    }

    /// One row, all channels interleaved.
    #[inline]
    pub fn row(&self, y: usize) -> &[T] {
        let n = self.width * self.channels;
        &self.data[y * n..(y + 1) * n]
    }

    /// Maps every value.
    pub fn map<U: Copy>(&self, f: impl Fn(T) -> U) -> Image<U> {
        Image {
            width: self.width,
            height: self.height,
            channels: self.channels,
            data: self.data.iter().map(|&v| f(v)).collect(),
        }
    }

    /// Fails with [`ImageError::SizeMismatch`] unless both images have the same width and height.
    pub fn check_same_size<U>(&self, other: &Image<U>) -> Result<(), ImageError> {
        if self.width != other.width || self.height != other.height {
            return Err(ImageError::SizeMismatch {
                left_width: self.width,
                left_height: self.height,
                right_width: other.width,
                right_height: other.height,
            });
        }
        Ok(())
    }

    /// Keeps every `step`-th pixel in both directions (nearest subsampling).
    pub fn subsample(&self, step: usize) -> Image<T> {
        let step = step.max(1);
        let w = self.width.div_ceil(step);
        let h = self.height.div_ceil(step);
        let mut data = Vec::with_capacity(w * h * self.channels);
        for y in (0..self.height).step_by(step) {
            for x in (0..self.width).step_by(step) {
                data.extend_from_slice(self.pixel(x, y));
            }
        }
        Image {
            width: w,
            height: h,
            channels: self.channels,
            data,
        }
    }
}

/// Bit depth of a decoded input image.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum BitDepth {
    Eight,
    Sixteen,
}

impl Image<f32> {
    /// Luminance (ITU-R BT.601 weights, as OpenCV's `cvtColor(RGB2GRAY)`) of a 1- or 3-channel
    /// image; a 1-channel image is returned as is.
    pub fn to_gray(&self) -> Image<f32> {
        match self.channels {
            1 => self.clone(),
            _ => {
                let c = self.channels;
                let data = self
                    .data
                    .chunks_exact(c)
                    .map(|p| {
                        if c >= 3 {
                            0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2]
                        } else {
                            p[0]
                        }
                    })
                    .collect();
                Image {
                    width: self.width,
                    height: self.height,
                    channels: 1,
                    data,
                }
            }
        }
    }

    /// Three-channel version: gray is replicated, RGB kept.
    pub fn to_rgb(&self) -> Image<f32> {
        match self.channels {
            3 => self.clone(),
            _ => {
                let c = self.channels;
                let mut data = Vec::with_capacity(self.len_pixels() * 3);
                for p in self.data.chunks_exact(c) {
                    data.extend_from_slice(&[p[0], p[0], p[0]]);
                }
                Image {
                    width: self.width,
                    height: self.height,
                    channels: 3,
                    data,
                }
            }
        }
    }

    /// Gray image quantised to 8 bits (`[0, 1]` → `0..=255`), for integer-based descriptors.
    pub fn to_gray_u8(&self) -> Image<u8> {
        self.to_gray()
            .map(|v| (v * 255.0).round().clamp(0.0, 255.0) as u8)
    }
}

impl Image<u8> {
    /// Values scaled to `[0, 1]`.
    pub fn to_f32(&self) -> Image<f32> {
        self.map(|v| f32::from(v) / 255.0)
    }
}

impl Image<u16> {
    /// Values scaled to `[0, 1]`.
    pub fn to_f32(&self) -> Image<f32> {
        self.map(|v| f32::from(v) / 65535.0)
    }
}

/// A boolean mask (`true` = selected), stored as one byte per pixel.
pub type Mask = Image<bool>;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn construct_and_index() -> Result<(), ImageError> {
        let img = Image::from_fn(4, 3, 2, |x, y, c| (x + 10 * y + 100 * c) as u16)?;
        assert_eq!(img.pixel(2, 1), &[12, 112]);
        assert_eq!(img.get(3, 2, 1), 123);
        assert_eq!(img.row(1).len(), 8);
        Ok(())
    }

    #[test]
    fn wrong_buffer_is_an_error() {
        assert!(matches!(
            Image::from_vec(3, 3, 1, vec![0u8; 8]),
            Err(ImageError::BufferSize { expected: 9, .. })
        ));
        assert!(matches!(
            Image::<u8>::filled(usize::MAX, 2, 1, 0),
            Err(ImageError::Overflow { .. })
        ));
        assert!(matches!(
            Image::<u8>::filled(2, 2, 0, 0),
            Err(ImageError::NoChannels)
        ));
    }

    #[test]
    fn gray_and_rgb_conversions() -> Result<(), ImageError> {
        let rgb = Image::from_vec(1, 1, 3, vec![1.0f32, 0.0, 0.0])?;
        assert!((rgb.to_gray().get(0, 0, 0) - 0.299).abs() < 1e-6);
        let g = Image::from_vec(1, 1, 1, vec![0.5f32])?;
        assert_eq!(g.to_rgb().pixel(0, 0), &[0.5, 0.5, 0.5]);
        assert_eq!(g.to_gray_u8().get(0, 0, 0), 128);
        Ok(())
    }

    #[test]
    fn subsample_takes_every_other_pixel() -> Result<(), ImageError> {
        let img = Image::from_fn(5, 4, 1, |x, y, _| (x + 10 * y) as u8)?;
        let s = img.subsample(2);
        assert_eq!(s.size(), (3, 2));
        assert_eq!(s.get(2, 1, 0), 24);
        Ok(())
    }
}
