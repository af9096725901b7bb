//! Ground-truth files: their encodings (PFM, scaled 8-bit, KITTI disparity and flow PNG,
//! `.flo`), detection of the encoding, decoding, and the checks applied to stereo GT.

use std::path::Path;

use super::{SceneError, Task};
use crate::image::{Image, Mask};
use crate::io::{self, IoError, Limits};

/// How a ground-truth file is encoded.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GtFormat {
    /// PFM disparity, `inf` = invalid.
    Pfm,
    /// 8-bit disparity PNG/PGM with `d = value / scale`, 0 = unknown.
    Scaled(f32),
    /// KITTI 16-bit disparity PNG.
    KittiDisparity,
    /// KITTI 16-bit RGB flow PNG.
    KittiFlow,
    /// Middlebury `.flo`.
    Flo,
}

impl GtFormat {
    /// The task this ground truth belongs to.
    pub fn task(self) -> Task {
        match self {
            GtFormat::KittiFlow | GtFormat::Flo => Task::Flow,
            _ => Task::Stereo,
        }
    }
}

/// Marks stereo GT values that no pixel of the image can have — negative, at least the image
/// width, or non-finite — as "no ground truth" (NaN); returns how many were marked. Such values
/// come from broken or mis-scaled files; evaluating against them would only count impossible
/// errors.
pub fn invalidate_impossible_disparities(gt: &mut Image<f32>) -> usize {
    let w = gt.width() as f32;
    let mut n = 0;
    for v in gt.as_mut_slice() {
        let possible = v.is_finite() && *v >= 0.0 && *v < w;
        if !v.is_nan() && !possible {
            *v = f32::NAN;
            n += 1;
        }
    }
    n
}

/// The scale of an 8-bit Middlebury disparity file, from the known dataset layouts:
/// tsukuba's `truedisp*` 16, Middlebury 2001 `disp*.pgm` 8, Middlebury 2003 `disp*.png` 4.
pub fn guess_disparity_scale(path: &Path) -> Option<f32> {
    let name = path.file_name()?.to_string_lossy().to_ascii_lowercase();
    if name.starts_with("truedisp") {
        return Some(16.0);
    }
    if name.starts_with("disp2") || name.starts_with("disp6") {
        return match io::extension(path).as_str() {
            "pgm" => Some(8.0),
            "png" => Some(4.0),
            _ => None,
        };
    }
    None
}

/// Detects the encoding of a GT file from its extension and, for PNG, its pixel type.
pub fn detect_gt_format(
    path: &Path,
    scale: Option<f32>,
    limits: &Limits,
) -> Result<GtFormat, SceneError> {
    let bytes = io::read_bytes(path, limits)?;
    detect_gt_format_in(path, &bytes, scale)
}

/// [`detect_gt_format`] on bytes already read (`path` names the file and gives its extension).
pub(super) fn detect_gt_format_in(
    path: &Path,
    bytes: &[u8],
    scale: Option<f32>,
) -> Result<GtFormat, SceneError> {
    let ext = io::extension(path);
    match ext.as_str() {
        "pfm" => return Ok(GtFormat::Pfm),
        "flo" => return Ok(GtFormat::Flo),
        "png" | "pgm" | "ppm" => {}
        _ => {
            return Err(SceneError::GroundTruth {
                path: path.to_path_buf(),
                message: format!(
                    "unknown ground-truth extension `.{ext}` (expected .pfm, .flo, .png or .pgm)"
                ),
            })
        }
    }
    if bytes.is_empty() {
        return Err(SceneError::GroundTruth {
            path: path.to_path_buf(),
            message: "empty file".into(),
        });
    }
    let reader = image::ImageReader::new(std::io::Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| IoError::format(path, io::FormatError::Codec(e.to_string())))?;
    let decoder = reader
        .into_decoder()
        .map_err(|e| IoError::format(path, io::FormatError::Codec(e.to_string())))?;
    use image::ImageDecoder;
    match decoder.color_type() {
        image::ColorType::L16 => Ok(GtFormat::KittiDisparity),
        image::ColorType::Rgb16 | image::ColorType::Rgba16 => Ok(GtFormat::KittiFlow),
        _ => match scale.or_else(|| guess_disparity_scale(path)) {
            Some(s) => Ok(GtFormat::Scaled(s)),
            None => Err(SceneError::GroundTruth {
                path: path.to_path_buf(),
                message: "8-bit disparity ground truth needs its scale (d = value / scale): pass --gt-scale".into(),
            }),
        },
    }
}

/// Decodes ground truth in `format`: a disparity map (1 channel) or a flow field (2).
pub fn decode_ground_truth(
    bytes: &[u8],
    format: GtFormat,
    limits: &Limits,
) -> Result<Image<f32>, io::FormatError> {
    match format {
        GtFormat::Pfm => {
            let img = io::decode_pfm(bytes, limits)?;
            if img.channels() != 1 {
                return Err(io::FormatError::Unsupported(
                    "a disparity PFM must have one channel (Pf), this one has three".into(),
                ));
            }
            Ok(img)
        }
        GtFormat::Scaled(s) => io::decode_scaled_disparity(bytes, s, limits),
        GtFormat::KittiDisparity => io::decode_kitti_disparity(bytes, limits),
        GtFormat::KittiFlow => io::decode_kitti_flow(bytes, limits),
        GtFormat::Flo => io::decode_flo(bytes, limits),
    }
}

/// Reads ground truth in the given (or detected) format; the file is read once.
pub fn read_ground_truth(
    path: &Path,
    format: Option<GtFormat>,
    scale: Option<f32>,
    limits: &Limits,
) -> Result<(Image<f32>, GtFormat), SceneError> {
    let bytes = io::read_bytes(path, limits)?;
    let format = match format {
        Some(GtFormat::Scaled(s)) => GtFormat::Scaled(scale.unwrap_or(s)),
        Some(f) => f,
        None => detect_gt_format_in(path, &bytes, scale)?,
    };
    // An explicit scale that the format does not use would be silently dropped: refuse it.
    if let (Some(s), false) = (scale, matches!(format, GtFormat::Scaled(_))) {
        return Err(SceneError::GroundTruth {
            path: path.to_path_buf(),
            message: format!(
                "a ground-truth scale ({s}, --gt-scale / gt_scale) applies to 8-bit scaled \
                 disparity files only; this file is {} and carries its own scale",
                match format {
                    GtFormat::Pfm => "a float PFM",
                    GtFormat::Flo => "a .flo flow field",
                    GtFormat::KittiDisparity => "a 16-bit KITTI disparity PNG (value / 256)",
                    GtFormat::KittiFlow => "a 16-bit KITTI flow PNG",
                    GtFormat::Scaled(_) => "scaled",
                }
            ),
        });
    }
    let img = decode_ground_truth(&bytes, format, limits).map_err(|e| IoError::format(path, e))?;
    Ok((img, format))
}

/// Non-occlusion mask from left and right disparity GT by a left-right check: left pixel
/// `(x, y)` is visible if the right GT at `x - d` agrees within `tolerance`.
pub fn noc_from_left_right(left: &Image<f32>, right: &Image<f32>, tolerance: f32) -> Mask {
    let (w, h) = left.size();
    let data = (0..h)
        .flat_map(|y| (0..w).map(move |x| (x, y)))
        .map(|(x, y)| {
            let d = left.get(x, y, 0);
            if !d.is_finite() {
                return false;
            }
            let xr = (x as f32 - d).round();
            if xr < 0.0 || xr >= w as f32 || y >= right.height() {
                return false;
            }
            let dr = right.get(xr as usize, y, 0);
            dr.is_finite() && (d - dr).abs() <= tolerance
        })
        .collect();
    Image::from_vec(w, h, 1, data).expect("size matches the source image")
}
