//! Input images (PNG, JPEG, PPM/PGM) through the `image` crate, with [`Limits`] checked from the
//! header before the pixels are decoded.

use std::io::Cursor;
use std::path::Path;

use image::{DynamicImage, ImageDecoder, ImageReader};

use super::{read_bytes, FormatError, IoError, Limits};
use crate::image::{BitDepth, Image};

/// A decoded input image: values in `[0, 1]`, 1 channel (gray) or 3 (RGB; alpha dropped).
#[derive(Debug, Clone)]
pub struct DecodedImage {
    pub image: Image<f32>,
    pub depth: BitDepth,
}

/// The JPEG decoder fills the rows of a truncated file with guesses and reports success; a
/// complete file has an end-of-image marker (`FF D9`) after its last start-of-scan (`FF DA`):
/// entropy-coded data stuffs every `FF` byte, so neither pair can occur inside it, and scanning
/// from the *last* scan skips EXIF thumbnails, which come before the image's own scans.
fn check_jpeg_complete(bytes: &[u8]) -> Result<(), FormatError> {
    let last = |marker: u8| {
        bytes
            .windows(2)
            .rposition(|w| w[0] == 0xFF && w[1] == marker)
    };
    match (last(0xDA), last(0xD9)) {
        (Some(sos), Some(eoi)) if eoi > sos => Ok(()),
        (None, _) => Err(FormatError::Header(
            "JPEG has no image data (no start-of-scan marker)".into(),
        )),
        _ => Err(FormatError::Codec(
            "JPEG ends before its end-of-image marker (truncated file)".into(),
        )),
    }
}

/// Decodes with the header checked against `limits` first.
pub(crate) fn decode_dynamic(bytes: &[u8], limits: &Limits) -> Result<DynamicImage, FormatError> {
    if bytes.is_empty() {
        return Err(FormatError::Header("empty file".into()));
    }
    let reader = ImageReader::new(Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| FormatError::Codec(e.to_string()))?;
    if reader.format().is_none() {
        return Err(FormatError::Header(
            "not a PNG, JPEG or PPM/PGM image".into(),
        ));
    }
    if reader.format() == Some(image::ImageFormat::Jpeg) {
        check_jpeg_complete(bytes)?;
    }
    let mut decoder = reader
        .into_decoder()
        .map_err(|e| FormatError::Codec(e.to_string()))?;
    let (w, h) = decoder.dimensions();
    let bpp = decoder.color_type().bytes_per_pixel() as usize;
    limits.check(w as usize, h as usize, bpp, 1)?;
    let mut il = image::Limits::default();
    il.max_image_width = Some(limits.max_width.min(u32::MAX as usize) as u32);
    il.max_image_height = Some(limits.max_height.min(u32::MAX as usize) as u32);
    il.max_alloc = Some(limits.max_alloc_bytes);
    decoder
        .set_limits(il)
        .map_err(|e| FormatError::Codec(e.to_string()))?;
    DynamicImage::from_decoder(decoder).map_err(|e| FormatError::Codec(e.to_string()))
}

/// Decodes an input image to `[0, 1]` floats, gray or RGB.
pub fn decode_image(bytes: &[u8], limits: &Limits) -> Result<DecodedImage, FormatError> {
    let dynamic = decode_dynamic(bytes, limits)?;
    let (w, h) = (dynamic.width() as usize, dynamic.height() as usize);
    let to_err = |e: crate::image::ImageError| FormatError::Codec(e.to_string());
    let (image, depth) = match dynamic {
        DynamicImage::ImageLuma8(b) => (
            Image::from_vec(w, h, 1, b.into_raw())
                .map_err(to_err)?
                .to_f32(),
            BitDepth::Eight,
        ),
        DynamicImage::ImageLumaA8(_) => (
            Image::from_vec(w, h, 1, dynamic.to_luma8().into_raw())
                .map_err(to_err)?
                .to_f32(),
            BitDepth::Eight,
        ),
        DynamicImage::ImageLuma16(b) => (
            Image::from_vec(w, h, 1, b.into_raw())
                .map_err(to_err)?
                .to_f32(),
            BitDepth::Sixteen,
        ),
        DynamicImage::ImageLumaA16(_) => (
            Image::from_vec(w, h, 1, dynamic.to_luma16().into_raw())
                .map_err(to_err)?
                .to_f32(),
            BitDepth::Sixteen,
        ),
        DynamicImage::ImageRgb16(_) | DynamicImage::ImageRgba16(_) => (
            Image::from_vec(w, h, 3, dynamic.to_rgb16().into_raw())
                .map_err(to_err)?
                .to_f32(),
            BitDepth::Sixteen,
        ),
        other => (
            Image::from_vec(w, h, 3, other.to_rgb8().into_raw())
                .map_err(to_err)?
                .to_f32(),
            BitDepth::Eight,
        ),
    };
    Ok(DecodedImage { image, depth })
}

/// Reads an input image file (PNG, JPEG, PPM/PGM).
pub fn read_image(path: &Path, limits: &Limits) -> Result<DecodedImage, IoError> {
    let bytes = read_bytes(path, limits)?;
    decode_image(&bytes, limits).map_err(|e| IoError::format(path, e))
}

/// Encodes an 8-bit gray (1 channel) or RGB (3 channels) image as baseline JPEG at `quality`
/// (1-100).
pub fn encode_jpeg_u8(img: &Image<u8>, quality: u8) -> Result<Vec<u8>, FormatError> {
    let color = match img.channels() {
        1 => image::ExtendedColorType::L8,
        3 => image::ExtendedColorType::Rgb8,
        c => return Err(FormatError::Unsupported(format!("{c}-channel JPEG"))),
    };
    let mut out = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, quality.clamp(1, 100))
        .encode(
            img.as_slice(),
            img.width() as u32,
            img.height() as u32,
            color,
        )
        .map_err(|e| FormatError::Codec(e.to_string()))?;
    Ok(out)
}

/// Encodes an 8-bit gray (1 channel) or RGB (3 channels) image as PNG.
pub fn encode_png_u8(img: &Image<u8>) -> Result<Vec<u8>, FormatError> {
    let color = match img.channels() {
        1 => image::ExtendedColorType::L8,
        3 => image::ExtendedColorType::Rgb8,
        4 => image::ExtendedColorType::Rgba8,
        c => return Err(FormatError::Unsupported(format!("{c}-channel 8-bit PNG"))),
    };
    encode_png_bytes(img.as_slice(), img.width(), img.height(), color)
}

/// Encodes a 16-bit gray (1 channel) or RGB (3 channels) image as PNG (big-endian samples as the
/// PNG format requires).
pub fn encode_png_u16(img: &Image<u16>) -> Result<Vec<u8>, FormatError> {
    let color = match img.channels() {
        1 => image::ExtendedColorType::L16,
        3 => image::ExtendedColorType::Rgb16,
        c => return Err(FormatError::Unsupported(format!("{c}-channel 16-bit PNG"))),
    };
    // The image crate takes 16-bit samples in native byte order.
    let bytes: Vec<u8> = img
        .as_slice()
        .iter()
        .flat_map(|v| v.to_ne_bytes())
        .collect();
    encode_png_bytes(&bytes, img.width(), img.height(), color)
}

fn encode_png_bytes(
    bytes: &[u8],
    width: usize,
    height: usize,
    color: image::ExtendedColorType,
) -> Result<Vec<u8>, FormatError> {
    use image::ImageEncoder;
    let mut out = Vec::new();
    let (w, h) = (
        u32::try_from(width).map_err(|_| FormatError::Unsupported("width over u32".into()))?,
        u32::try_from(height).map_err(|_| FormatError::Unsupported("height over u32".into()))?,
    );
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(bytes, w, h, color)
        .map_err(|e| FormatError::Codec(e.to_string()))?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn jpeg(w: usize, h: usize) -> Vec<u8> {
        let rgb: Vec<u8> = (0..w * h * 3).map(|i| ((i * 37) % 251) as u8).collect();
        encode_jpeg_u8(&Image::from_vec(w, h, 3, rgb).expect("size"), 90).expect("jpeg")
    }

    #[test]
    fn truncated_jpeg_is_an_error_and_a_complete_one_decodes() {
        let full = jpeg(64, 48);
        let d = decode_image(&full, &Limits::default()).expect("complete JPEG");
        assert_eq!(d.image.size(), (64, 48));
        // Bytes after the end-of-image marker do not make it incomplete.
        let mut padded = full.clone();
        padded.extend_from_slice(b"trailing");
        assert!(decode_image(&padded, &Limits::default()).is_ok());
        for cut in [full.len() / 2, full.len() - 2, full.len() - 1] {
            let err = decode_image(&full[..cut], &Limits::default()).expect_err("truncated");
            assert!(err.to_string().contains("truncated"), "cut {cut}: {err}");
        }
    }

    #[test]
    fn png_round_trip_gray_and_rgb() -> Result<(), Box<dyn std::error::Error>> {
        let g = Image::from_fn(7, 5, 1, |x, y, _| (x * 30 + y) as u8)?;
        let d = decode_image(&encode_png_u8(&g)?, &Limits::default())?;
        assert_eq!(d.image.channels(), 1);
        assert_eq!(d.image.to_gray_u8(), g);
        let c = Image::from_fn(7, 5, 3, |x, y, c| (x * 30 + y + c * 7) as u8)?;
        let d = decode_image(&encode_png_u8(&c)?, &Limits::default())?;
        assert_eq!(d.image.channels(), 3);
        assert_eq!(d.image.map(|v| (v * 255.0).round() as u8), c);
        Ok(())
    }

    #[test]
    fn sixteen_bit_png() -> Result<(), Box<dyn std::error::Error>> {
        let g = Image::from_fn(3, 2, 1, |x, y, _| (x * 20000 + y) as u16)?;
        let d = decode_image(&encode_png_u16(&g)?, &Limits::default())?;
        assert_eq!(d.depth, BitDepth::Sixteen);
        assert!((d.image.get(2, 1, 0) - 40001.0 / 65535.0).abs() < 1e-6);
        Ok(())
    }

    #[test]
    fn limits_apply_to_images() -> Result<(), Box<dyn std::error::Error>> {
        let g = Image::filled(64, 64, 1, 3u8)?;
        let l = Limits {
            max_width: 32,
            ..Limits::default()
        };
        assert!(matches!(
            decode_image(&encode_png_u8(&g)?, &l),
            Err(FormatError::TooLarge { .. })
        ));
        assert!(decode_image(b"not an image at all", &Limits::default()).is_err());
        Ok(())
    }
}
