//! Scenes: a stereo or flow image pair with optional ground truth and masks, loaded from
//! explicit paths, from a folder whose dataset layout is detected, or from a `scene.toml`.
//!
//! Detected layouts (as in `../shared/data/`): Middlebury 2001 (`im2.ppm`/`im6.ppm`/`disp2.pgm`,
//! tsukuba's `scene1.row3.col3.ppm`), Middlebury 2003 (`im2.png`/`im6.png`/`disp2.png`),
//! Middlebury 2014 and ETH3D two-view (`im0.png`/`im1.png`/`disp0*.pfm`), KITTI 2012/2015
//! (`image_0|2/<id>_10.png`, `disp_noc*/`, `disp_occ*/`, `flow_noc*/`, `flow_occ*/`), MPI Sintel
//! (`clean|final/frame_*.png`, `flow/`, `occlusions/`, `invalid/`) and FlyingChairs
//! (`<id>-img0.ppm`, `<id>-img1.ppm`, `<id>-gt.flo`).

use std::path::{Path, PathBuf};

use thiserror::Error;

use crate::image::{Image, Mask};
use crate::io::{self, IoError, Limits, MaskEncoding};

/// Stereo (disparity, `x_right = x_left - d`) or optical flow (`(x + u, y + v)` in frame 2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Task {
    Stereo,
    Flow,
}

impl std::fmt::Display for Task {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Task::Stereo => "stereo",
            Task::Flow => "flow",
        })
    }
}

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

/// Errors loading a scene.
#[derive(Debug, Error)]
pub enum SceneError {
    #[error(transparent)]
    Io(#[from] IoError),
    #[error("{dir}: {message}")]
    Layout { dir: PathBuf, message: String },
    #[error("{path}: {message}")]
    Config { path: PathBuf, message: String },
    #[error("{second}: image size {second_width}x{second_height} differs from {first} ({first_width}x{first_height})")]
    PairSizeMismatch {
        first: PathBuf,
        second: PathBuf,
        first_width: usize,
        first_height: usize,
        second_width: usize,
        second_height: usize,
    },
    #[error("{path}: {message}")]
    GroundTruth { path: PathBuf, message: String },
    #[error("{path}: image {width}x{height} is too small to match (at least {MIN_SIDE}x{MIN_SIDE} pixels)")]
    TooSmall {
        path: PathBuf,
        width: usize,
        height: usize,
    },
}

/// Smallest image side a scene accepts: below it no matcher has a disparity range or a patch
/// to work with.
pub const MIN_SIDE: usize = 4;

/// The dataset layout a scene was loaded from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Layout {
    Explicit,
    SceneToml,
    Middlebury2001,
    Middlebury2003,
    Middlebury2014,
    Kitti,
    Sintel,
    FlyingChairs,
}

/// A loaded pair. Images are `[0, 1]` floats with the same size and channel count.
#[derive(Debug, Clone)]
pub struct Scene {
    pub name: String,
    pub task: Task,
    pub layout: Layout,
    pub first: Image<f32>,
    pub second: Image<f32>,
    pub first_path: PathBuf,
    pub second_path: PathBuf,
    /// Disparity (1 channel) or flow (2 channels) of the first image; NaN = no ground truth.
    pub gt: Option<Image<f32>>,
    pub gt_path: Option<PathBuf>,
    /// `true` = not occluded (and with GT). Absent when the dataset has no occlusion information.
    pub noc: Option<Mask>,
    /// `false` = exclude from every evaluation (e.g. Sintel's `invalid/`).
    pub valid: Option<Mask>,
    /// Disparity range set by whoever described the scene (`max_disp` in a scene TOML).
    pub max_disp: Option<usize>,
    /// The dataset's own disparity range hint (e.g. `ndisp` in `calib.txt`), if any.
    pub max_disp_hint: Option<usize>,
}

impl Scene {
    /// A scene from images already in memory (no masks; paths shown as `<name>/first|second`).
    pub fn from_images(
        name: &str,
        task: Task,
        first: Image<f32>,
        second: Image<f32>,
        gt: Option<Image<f32>>,
    ) -> Scene {
        Scene {
            name: name.to_string(),
            task,
            layout: Layout::Explicit,
            first,
            second,
            first_path: PathBuf::from(format!("<{name}>/first")),
            second_path: PathBuf::from(format!("<{name}>/second")),
            gt_path: gt.as_ref().map(|_| PathBuf::from(format!("<{name}>/gt"))),
            gt,
            noc: None,
            valid: None,
            max_disp: None,
            max_disp_hint: None,
        }
    }

    pub fn width(&self) -> usize {
        self.first.width()
    }

    pub fn height(&self) -> usize {
        self.first.height()
    }

    /// GT pixels to evaluate: finite GT and not excluded by `valid`.
    pub fn gt_valid_mask(&self) -> Option<Mask> {
        let gt = self.gt.as_ref()?;
        let c = gt.channels();
        let data = gt
            .as_slice()
            .chunks_exact(c)
            .enumerate()
            .map(|(i, px)| {
                px.iter().all(|v| v.is_finite())
                    && self.valid.as_ref().is_none_or(|m| m.as_slice()[i])
            })
            .collect();
        Image::from_vec(gt.width(), gt.height(), 1, data).ok()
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

/// Explicit paths for a scene; everything but the two images is optional.
#[derive(Debug, Clone, Default)]
pub struct ScenePaths {
    pub task: Option<Task>,
    pub first: PathBuf,
    pub second: PathBuf,
    pub gt: Option<PathBuf>,
    pub gt_format: Option<GtFormat>,
    /// Scale of an 8-bit scaled disparity GT (`d = value / scale`).
    pub gt_scale: Option<f32>,
    /// Non-occlusion mask: non-zero = not occluded.
    pub noc_mask: Option<PathBuf>,
    pub noc_encoding: Option<MaskEncoding>,
    /// Validity mask: non-zero = valid.
    pub valid_mask: Option<PathBuf>,
    pub valid_encoding: Option<MaskEncoding>,
    pub max_disp: Option<usize>,
}

fn load_image(path: &Path, limits: &Limits) -> Result<Image<f32>, SceneError> {
    Ok(io::read_image(path, limits)?.image)
}

/// Loads the two images, checks their sizes and gives them the same channel count.
fn load_pair(
    first: &Path,
    second: &Path,
    limits: &Limits,
) -> Result<(Image<f32>, Image<f32>), SceneError> {
    let a = load_image(first, limits)?;
    if a.width() < MIN_SIDE || a.height() < MIN_SIDE {
        return Err(SceneError::TooSmall {
            path: first.to_path_buf(),
            width: a.width(),
            height: a.height(),
        });
    }
    let b = load_image(second, limits)?;
    if a.size() != b.size() {
        return Err(SceneError::PairSizeMismatch {
            first: first.to_path_buf(),
            second: second.to_path_buf(),
            first_width: a.width(),
            first_height: a.height(),
            second_width: b.width(),
            second_height: b.height(),
        });
    }
    if a.channels() != b.channels() {
        return Ok((a.to_rgb(), b.to_rgb()));
    }
    Ok((a, b))
}

fn check_size<T: Copy>(path: &Path, img: &Image<T>, w: usize, h: usize) -> Result<(), IoError> {
    if img.size() != (w, h) {
        return Err(IoError::SizeMismatch {
            path: path.to_path_buf(),
            expected_width: w,
            expected_height: h,
            actual_width: img.width(),
            actual_height: img.height(),
        });
    }
    Ok(())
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
fn detect_gt_format_in(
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

impl Scene {
    /// Loads a scene from explicit paths.
    pub fn from_paths(p: &ScenePaths, limits: &Limits) -> Result<Scene, SceneError> {
        let (first, second) = load_pair(&p.first, &p.second, limits)?;
        let (w, h) = first.size();
        let mut task = p.task;
        let mut gt = None;
        if let Some(path) = &p.gt {
            let (img, format) = read_ground_truth(path, p.gt_format, p.gt_scale, limits)?;
            check_size(path, &img, w, h)?;
            let gt_task = format.task();
            if let Some(t) = task {
                if t != gt_task {
                    return Err(SceneError::GroundTruth {
                        path: path.clone(),
                        message: format!("this is {gt_task} ground truth but the task is {t}"),
                    });
                }
            }
            task = Some(gt_task);
            gt = Some(img);
        }
        let read_mask = |path: &Option<PathBuf>, enc: Option<MaskEncoding>| {
            path.as_ref()
                .map(|path| -> Result<Mask, SceneError> {
                    let m = io::read_mask(path, enc.unwrap_or(MaskEncoding::NonZero), limits)?;
                    check_size(path, &m, w, h)?;
                    Ok(m)
                })
                .transpose()
        };
        let noc = read_mask(&p.noc_mask, p.noc_encoding)?;
        let valid = read_mask(&p.valid_mask, p.valid_encoding)?;
        let task = task.unwrap_or(Task::Stereo);
        if task == Task::Stereo {
            if let Some(g) = &mut gt {
                invalidate_impossible_disparities(g);
            }
        }
        Ok(Scene {
            name: p
                .first
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "scene".into()),
            task,
            layout: Layout::Explicit,
            first,
            second,
            first_path: p.first.clone(),
            second_path: p.second.clone(),
            gt,
            gt_path: p.gt.clone(),
            noc,
            valid,
            max_disp: p.max_disp,
            max_disp_hint: None,
        })
    }

    /// Loads a scene from a folder: `scene.toml` if present, else a detected dataset layout.
    pub fn from_dir(dir: &Path, limits: &Limits) -> Result<Scene, SceneError> {
        let toml = dir.join("scene.toml");
        if toml.is_file() {
            return Scene::from_toml(&toml, limits);
        }
        if !dir.exists() {
            return Err(SceneError::Layout {
                dir: dir.to_path_buf(),
                message: "no such file or folder".into(),
            });
        }
        if !dir.is_dir() {
            return Err(SceneError::Layout {
                dir: dir.to_path_buf(),
                message: "not a folder (a scene is a folder or a scene .toml)".into(),
            });
        }
        let name = dir
            .file_name()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "scene".into());
        let has = |f: &str| dir.join(f).is_file();
        let Some(found) = detect_layout(dir) else {
            return Err(SceneError::Layout {
                dir: dir.to_path_buf(),
                message: "no known dataset layout (Middlebury 2001/2003/2014, ETH3D, KITTI, Sintel, FlyingChairs) and no scene.toml".into(),
            });
        };
        let mut scene = match found {
            Detected::SceneToml => return Scene::from_toml(&toml, limits),
            Detected::Middlebury2001 => middlebury_2001(dir, limits)?,
            Detected::Tsukuba => {
                let mut s = Scene::from_paths(
                    &ScenePaths {
                        task: Some(Task::Stereo),
                        first: dir.join("scene1.row3.col3.ppm"),
                        second: dir.join("scene1.row3.col4.ppm"),
                        gt: has("truedisp.row3.col3.pgm")
                            .then(|| dir.join("truedisp.row3.col3.pgm")),
                        gt_format: Some(GtFormat::Scaled(16.0)),
                        ..ScenePaths::default()
                    },
                    limits,
                )?;
                s.layout = Layout::Middlebury2001;
                s
            }
            Detected::Middlebury2003 => middlebury_2003(dir, limits)?,
            Detected::Middlebury2014 => middlebury_2014(dir, limits)?,
            Detected::Kitti => kitti(dir, limits)?,
            Detected::Sintel => sintel(dir, limits)?,
            Detected::FlyingChairs => match flying_chairs(dir, limits)? {
                Some(s) => s,
                None => {
                    return Err(SceneError::Layout {
                        dir: dir.to_path_buf(),
                        message: "FlyingChairs files incomplete".into(),
                    })
                }
            },
        };
        scene.name = name;
        Ok(scene)
    }

    /// Loads a scene described by a TOML file; relative paths are relative to its folder.
    ///
    /// ```toml
    /// task = "stereo"            # or "flow"; inferred from the GT when left out
    /// first = "left.png"         # also `left`
    /// second = "right.png"       # also `right`
    /// gt = "disp.pfm"            # optional
    /// gt_scale = 4.0             # for 8-bit scaled disparity PNG/PGM
    /// noc_mask = "nonocc.png"    # optional, non-zero = not occluded
    /// valid_mask = "valid.png"   # optional, non-zero = valid
    /// max_disp = 64              # optional
    /// ```
    pub fn from_toml(path: &Path, limits: &Limits) -> Result<Scene, SceneError> {
        #[derive(serde::Deserialize)]
        #[serde(deny_unknown_fields)]
        struct SceneToml {
            name: Option<String>,
            task: Option<Task>,
            #[serde(alias = "left")]
            first: PathBuf,
            #[serde(alias = "right")]
            second: PathBuf,
            gt: Option<PathBuf>,
            gt_scale: Option<f32>,
            noc_mask: Option<PathBuf>,
            valid_mask: Option<PathBuf>,
            max_disp: Option<usize>,
        }
        let bytes = io::read_bytes(path, limits)?;
        let text = std::str::from_utf8(&bytes).map_err(|_| SceneError::Config {
            path: path.to_path_buf(),
            message: "not UTF-8 text".into(),
        })?;
        let t = parse_scene_toml::<SceneToml>(text).map_err(|message| SceneError::Config {
            path: path.to_path_buf(),
            // In the user's words: stereo scenes say left / right.
            message: message
                .replace("missing field `first`", "missing key `left` (or `first`)")
                .replace(
                    "missing field `second`",
                    "missing key `right` (or `second`)",
                ),
        })?;
        let base = path.parent().unwrap_or(Path::new("."));
        let rel = |p: PathBuf| if p.is_absolute() { p } else { base.join(p) };
        let mut s = Scene::from_paths(
            &ScenePaths {
                task: t.task,
                first: rel(t.first),
                second: rel(t.second),
                gt: t.gt.map(rel),
                gt_format: None,
                gt_scale: t.gt_scale,
                noc_mask: t.noc_mask.map(rel),
                noc_encoding: None,
                valid_mask: t.valid_mask.map(rel),
                valid_encoding: None,
                max_disp: t.max_disp,
            },
            limits,
        )?;
        s.layout = Layout::SceneToml;
        if let Some(n) = t.name {
            s.name = n;
        } else if let Some(n) = base.file_name() {
            s.name = n.to_string_lossy().into_owned();
        }
        Ok(s)
    }
}

/// In-memory encoded files of a scene (for a sample embedded in a binary).
#[derive(Debug, Clone, Copy)]
pub struct EncodedScene<'a> {
    pub name: &'a str,
    pub first: &'a [u8],
    pub second: &'a [u8],
    pub gt: Option<(&'a [u8], GtFormat)>,
    pub noc: Option<(&'a [u8], MaskEncoding)>,
}

impl Scene {
    /// Decodes a stereo or flow scene from encoded bytes (paths are reported as `<name>/…`).
    pub fn from_encoded(e: &EncodedScene<'_>, limits: &Limits) -> Result<Scene, SceneError> {
        let p = |f: &str| PathBuf::from(format!("<{}>/{f}", e.name));
        let fmt = |f: &str, err| SceneError::from(IoError::format(&p(f), err));
        let first = io::decode_image(e.first, limits)
            .map_err(|x| fmt("first", x))?
            .image;
        let second = io::decode_image(e.second, limits)
            .map_err(|x| fmt("second", x))?
            .image;
        if first.size() != second.size() {
            return Err(SceneError::PairSizeMismatch {
                first: p("first"),
                second: p("second"),
                first_width: first.width(),
                first_height: first.height(),
                second_width: second.width(),
                second_height: second.height(),
            });
        }
        let (w, h) = first.size();
        let (first, second) = if first.channels() == second.channels() {
            (first, second)
        } else {
            (first.to_rgb(), second.to_rgb())
        };
        let mut task = Task::Stereo;
        let gt = match e.gt {
            Some((bytes, format)) => {
                task = format.task();
                let img = decode_ground_truth(bytes, format, limits).map_err(|x| fmt("gt", x))?;
                check_size(&p("gt"), &img, w, h)?;
                Some(img)
            }
            None => None,
        };
        let noc = match e.noc {
            Some((bytes, enc)) => {
                let m = io::decode_mask(bytes, enc, limits).map_err(|x| fmt("noc", x))?;
                check_size(&p("noc"), &m, w, h)?;
                Some(m)
            }
            None => None,
        };
        let mut scene = Scene::from_images(e.name, task, first, second, gt);
        scene.noc = noc;
        Ok(scene)
    }
}

/// Parses scene TOML text (exposed for fuzzing).
pub fn parse_scene_toml<T: serde::de::DeserializeOwned>(text: &str) -> Result<T, String> {
    toml::from_str(text).map_err(|e| {
        let msg = e.message().trim().replace('\n', "; ");
        match e.span() {
            Some(span) => {
                let line = text[..span.start.min(text.len())].matches('\n').count() + 1;
                format!("line {line}: {msg}")
            }
            None => msg,
        }
    })
}

fn middlebury_2001(dir: &Path, limits: &Limits) -> Result<Scene, SceneError> {
    stereo_with_right_gt(
        dir,
        "im2.ppm",
        "im6.ppm",
        "disp2.pgm",
        "disp6.pgm",
        8.0,
        limits,
    )
    .map(|mut s| {
        s.layout = Layout::Middlebury2001;
        s
    })
}

fn middlebury_2003(dir: &Path, limits: &Limits) -> Result<Scene, SceneError> {
    let mut s = stereo_with_right_gt(
        dir,
        "im2.png",
        "im6.png",
        "disp2.png",
        "disp6.png",
        4.0,
        limits,
    )?;
    s.layout = Layout::Middlebury2003;
    let pandora = dir.join("occlusion_pandora.png");
    if pandora.is_file() {
        let m = io::read_mask(&pandora, MaskEncoding::NonZero, limits)?;
        check_size(&pandora, &m, s.width(), s.height())?;
        s.noc = Some(m);
    }
    Ok(s)
}

/// Left/right images with left GT; when the right GT exists too, the non-occlusion mask is
/// derived by a left-right check (tolerance 1 px).
fn stereo_with_right_gt(
    dir: &Path,
    left: &str,
    right: &str,
    gt_left: &str,
    gt_right: &str,
    scale: f32,
    limits: &Limits,
) -> Result<Scene, SceneError> {
    let gt = dir.join(gt_left);
    let mut s = Scene::from_paths(
        &ScenePaths {
            task: Some(Task::Stereo),
            first: dir.join(left),
            second: dir.join(right),
            gt: gt.is_file().then_some(gt),
            gt_format: Some(GtFormat::Scaled(scale)),
            ..ScenePaths::default()
        },
        limits,
    )?;
    let gr = dir.join(gt_right);
    if let (Some(gl), true) = (&s.gt, gr.is_file()) {
        let r = io::read_scaled_disparity(&gr, scale, limits)?;
        check_size(&gr, &r, s.width(), s.height())?;
        s.noc = Some(noc_from_left_right(gl, &r, 1.0));
    }
    Ok(s)
}

/// `ndisp` from a Middlebury 2014 / ETH3D `calib.txt`.
fn calib_ndisp(path: &Path) -> Option<usize> {
    let text = std::fs::read_to_string(path).ok()?;
    text.lines()
        .find_map(|l| l.trim().strip_prefix("ndisp="))
        .and_then(|v| v.trim().parse().ok())
}

fn middlebury_2014(dir: &Path, limits: &Limits) -> Result<Scene, SceneError> {
    let gt = ["disp0GT.pfm", "disp0.pfm"]
        .iter()
        .map(|f| dir.join(f))
        .find(|p| p.is_file());
    let noc = dir.join("mask0nocc.png");
    let mut s = Scene::from_paths(
        &ScenePaths {
            task: Some(Task::Stereo),
            first: dir.join("im0.png"),
            second: dir.join("im1.png"),
            gt,
            gt_format: Some(GtFormat::Pfm),
            noc_mask: noc.is_file().then_some(noc),
            // Middlebury 2014 / ETH3D: 255 = visible, 128 = occluded, 0 = no GT.
            noc_encoding: Some(MaskEncoding::Equals(255)),
            ..ScenePaths::default()
        },
        limits,
    )?;
    s.layout = Layout::Middlebury2014;
    // ETH3D writes ndisp = image width, which says nothing: keep only a real range.
    s.max_disp_hint = calib_ndisp(&dir.join("calib.txt")).filter(|&n| n < s.width());
    Ok(s)
}

/// The only file in `dir` whose name ends with `suffix`.
fn single_file(dir: &Path, suffix: &str) -> Result<PathBuf, SceneError> {
    let mut found: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|source| IoError::Read {
            path: dir.to_path_buf(),
            source,
        })?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && p.to_string_lossy().ends_with(suffix))
        .collect();
    found.sort();
    match found.len() {
        1 => Ok(found.remove(0)),
        0 => Err(SceneError::Layout {
            dir: dir.to_path_buf(),
            message: format!("no `*{suffix}` file"),
        }),
        n => Err(SceneError::Layout {
            dir: dir.to_path_buf(),
            message: format!(
                "{n} `*{suffix}` files: point at a folder holding one scene or use a scene.toml"
            ),
        }),
    }
}

fn kitti(dir: &Path, limits: &Limits) -> Result<Scene, SceneError> {
    let left_dir = ["image_0", "image_2"]
        .iter()
        .map(|d| dir.join(d))
        .find(|p| p.is_dir())
        .ok_or_else(|| SceneError::Layout {
            dir: dir.to_path_buf(),
            message: "no image_0/ or image_2/".into(),
        })?;
    let right_dir = dir.join(if left_dir.ends_with("image_0") {
        "image_1"
    } else {
        "image_3"
    });
    let first = single_file(&left_dir, "_10.png")?;
    let file = first.file_name().map(PathBuf::from).unwrap_or_default();
    let find_gt = |names: &[&str]| {
        names
            .iter()
            .map(|d| dir.join(d).join(&file))
            .find(|p| p.is_file())
    };
    let disp_occ = find_gt(&["disp_occ", "disp_occ_0"]);
    let disp_noc = find_gt(&["disp_noc", "disp_noc_0"]);
    let flow_occ = find_gt(&["flow_occ"]);
    let flow_noc = find_gt(&["flow_noc"]);
    let stereo = disp_occ.is_some() || disp_noc.is_some() || right_dir.is_dir();
    let (paths, noc_gt) = if stereo
        && (disp_occ.is_some() || disp_noc.is_some() || flow_occ.is_none() && flow_noc.is_none())
    {
        (
            ScenePaths {
                task: Some(Task::Stereo),
                first: first.clone(),
                second: right_dir.join(&file),
                gt: disp_occ.clone().or(disp_noc.clone()),
                gt_format: Some(GtFormat::KittiDisparity),
                ..ScenePaths::default()
            },
            disp_occ
                .and(disp_noc)
                .map(|p| (p, GtFormat::KittiDisparity)),
        )
    } else {
        let second = first.with_file_name(file.to_string_lossy().replace("_10.png", "_11.png"));
        (
            ScenePaths {
                task: Some(Task::Flow),
                first: first.clone(),
                second,
                gt: flow_occ.clone().or(flow_noc.clone()),
                gt_format: Some(GtFormat::KittiFlow),
                ..ScenePaths::default()
            },
            flow_occ.and(flow_noc).map(|p| (p, GtFormat::KittiFlow)),
        )
    };
    let mut s = Scene::from_paths(&paths, limits)?;
    s.layout = Layout::Kitti;
    // With both occ (all) and noc GT, the noc mask is where the noc GT is valid.
    if let Some((p, fmt)) = noc_gt {
        let (g, _) = read_ground_truth(&p, Some(fmt), None, limits)?;
        check_size(&p, &g, s.width(), s.height())?;
        let c = g.channels();
        let data = g
            .as_slice()
            .chunks_exact(c)
            .map(|px| px.iter().all(|v| v.is_finite()))
            .collect();
        s.noc = Image::from_vec(g.width(), g.height(), 1, data).ok();
    }
    Ok(s)
}

fn sintel(dir: &Path, limits: &Limits) -> Result<Scene, SceneError> {
    let pass = ["clean", "final"]
        .iter()
        .map(|d| dir.join(d))
        .find(|p| p.is_dir())
        .ok_or_else(|| SceneError::Layout {
            dir: dir.to_path_buf(),
            message: "no clean/ or final/".into(),
        })?;
    let flo = single_file(&dir.join("flow"), ".flo").ok();
    // The frame: the GT's frame if there is one, else the first two frames of the pass.
    let stem = match &flo {
        Some(f) => f
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default(),
        None => {
            let mut frames: Vec<_> = std::fs::read_dir(&pass)
                .map_err(|source| IoError::Read {
                    path: pass.clone(),
                    source,
                })?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| io::extension(p) == "png")
                .collect();
            frames.sort();
            frames
                .first()
                .and_then(|f| f.file_stem())
                .map(|s| s.to_string_lossy().into_owned())
                .ok_or_else(|| SceneError::Layout {
                    dir: pass.clone(),
                    message: "no frame_*.png".into(),
                })?
        }
    };
    let number: usize = stem
        .strip_prefix("frame_")
        .and_then(|n| n.parse().ok())
        .ok_or_else(|| SceneError::Layout {
            dir: dir.to_path_buf(),
            message: format!("`{stem}` is not a frame_NNNN name"),
        })?;
    let next = format!("frame_{:04}.png", number + 1);
    let occ = dir.join("occlusions").join(format!("{stem}.png"));
    let inv = dir.join("invalid").join(format!("{stem}.png"));
    let mut s = Scene::from_paths(
        &ScenePaths {
            task: Some(Task::Flow),
            first: pass.join(format!("{stem}.png")),
            second: pass.join(next),
            gt: flo,
            gt_format: Some(GtFormat::Flo),
            // Sintel: 255 = occluded / invalid, so "selected" is zero.
            noc_mask: occ.is_file().then_some(occ),
            noc_encoding: Some(MaskEncoding::Zero),
            valid_mask: inv.is_file().then_some(inv),
            valid_encoding: Some(MaskEncoding::Zero),
            ..ScenePaths::default()
        },
        limits,
    )?;
    s.layout = Layout::Sintel;
    Ok(s)
}

fn flying_chairs(dir: &Path, limits: &Limits) -> Result<Option<Scene>, SceneError> {
    let Ok(img0) = single_file(dir, "-img0.ppm") else {
        return Ok(None);
    };
    let name = img0.to_string_lossy().replace("-img0.ppm", "");
    let gt = PathBuf::from(format!("{name}-gt.flo"));
    let mut s = Scene::from_paths(
        &ScenePaths {
            task: Some(Task::Flow),
            first: img0,
            second: PathBuf::from(format!("{name}-img1.ppm")),
            gt: gt.is_file().then_some(gt),
            gt_format: Some(GtFormat::Flo),
            ..ScenePaths::default()
        },
        limits,
    )?;
    s.layout = Layout::FlyingChairs;
    Ok(Some(s))
}

/// The layouts a folder can have, by the files that mark them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Detected {
    SceneToml,
    Middlebury2001,
    Tsukuba,
    Middlebury2003,
    Middlebury2014,
    Kitti,
    Sintel,
    FlyingChairs,
}

/// The one layout detector, used by [`Scene::from_dir`] and by [`discover`] alike (they used
/// to differ: discovery alone required Sintel's `flow/`).
fn detect_layout(d: &Path) -> Option<Detected> {
    let has = |f: &str| d.join(f).is_file();
    Some(if has("scene.toml") {
        Detected::SceneToml
    } else if has("im2.ppm") && has("im6.ppm") {
        Detected::Middlebury2001
    } else if has("scene1.row3.col3.ppm") && has("scene1.row3.col4.ppm") {
        Detected::Tsukuba
    } else if has("im2.png") && has("im6.png") {
        Detected::Middlebury2003
    } else if has("im0.png") && has("im1.png") {
        Detected::Middlebury2014
    } else if d.join("image_0").is_dir() || d.join("image_2").is_dir() {
        Detected::Kitti
    } else if d.join("clean").is_dir() || d.join("final").is_dir() {
        Detected::Sintel
    } else if single_file(d, "-img0.ppm").is_ok() {
        Detected::FlyingChairs
    } else {
        return None;
    })
}

/// Every folder under `root` (itself included, up to 4 levels deep) that holds a scene of a
/// known layout, sorted. Folders that fail to load are skipped by the caller's choice.
pub fn discover(root: &Path) -> Vec<PathBuf> {
    fn walk(d: &Path, depth: usize, out: &mut Vec<PathBuf>) {
        if detect_layout(d).is_some() {
            out.push(d.to_path_buf());
            return;
        }
        if depth == 0 {
            return;
        }
        let Ok(entries) = std::fs::read_dir(d) else {
            return;
        };
        let mut dirs: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_dir())
            .collect();
        dirs.sort();
        for sub in dirs {
            walk(&sub, depth - 1, out);
        }
    }
    let mut out = Vec::new();
    walk(root, 4, &mut out);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn discovery_and_loading_agree_on_a_sintel_folder_without_flow(
    ) -> Result<(), Box<dyn std::error::Error>> {
        // clean/ frames only (no GT): discovery used to require flow/, loading did not.
        let dir = tempfile::tempdir()?;
        let scene = dir.path().join("cave_9");
        std::fs::create_dir_all(scene.join("clean"))?;
        let img = crate::image::Image::from_fn(16, 12, 1, |x, y, _| ((x * 7 + y * 3) % 255) as u8)?;
        let png = crate::io::image_io::encode_png_u8(&img)?;
        for f in ["frame_0001.png", "frame_0002.png"] {
            std::fs::write(scene.join("clean").join(f), &png)?;
        }
        assert_eq!(discover(dir.path()), vec![scene.clone()]);
        let s = Scene::from_dir(&scene, &crate::io::Limits::default())?;
        assert_eq!((s.task, s.layout), (Task::Flow, Layout::Sintel));
        assert!(s.gt.is_none());
        Ok(())
    }

    #[test]
    fn scale_guesses() {
        assert_eq!(
            guess_disparity_scale(Path::new("a/truedisp.row3.col3.pgm")),
            Some(16.0)
        );
        assert_eq!(
            guess_disparity_scale(Path::new("venus/disp2.pgm")),
            Some(8.0)
        );
        assert_eq!(
            guess_disparity_scale(Path::new("cones/disp2.png")),
            Some(4.0)
        );
        assert_eq!(guess_disparity_scale(Path::new("x/gt.png")), None);
    }

    #[test]
    fn left_right_check_marks_occlusions() -> Result<(), crate::image::ImageError> {
        // Foreground (d = 2) on columns 4..6 of an 8-px row, background d = 0.
        let left = Image::from_fn(
            8,
            1,
            1,
            |x, _, _| if (4..6).contains(&x) { 2.0 } else { 0.0 },
        )?;
        let right = Image::from_fn(
            8,
            1,
            1,
            |x, _, _| if (2..4).contains(&x) { 2.0 } else { 0.0 },
        )?;
        let noc = noc_from_left_right(&left, &right, 0.5);
        // Background pixels 2 and 3 of the left image are hidden behind the foreground in the
        // right view (their right pixels carry d = 2).
        let visible: Vec<bool> = noc.as_slice().to_vec();
        assert_eq!(
            visible,
            vec![true, true, false, false, true, true, true, true]
        );
        Ok(())
    }

    #[test]
    fn toml_rejects_unknown_keys() {
        #[derive(serde::Deserialize, Debug)]
        #[serde(deny_unknown_fields)]
        #[allow(dead_code)] // only deserialised
        struct T {
            first: String,
        }
        assert!(parse_scene_toml::<T>("first = \"a\"\nfoo = 1").is_err());
        assert!(parse_scene_toml::<T>("first = \"a\"").is_ok());
    }
}
