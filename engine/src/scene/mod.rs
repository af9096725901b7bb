//! Scenes: a stereo or flow image pair with optional ground truth and masks, loaded from
//! explicit paths, from a folder whose dataset layout is detected ([`layouts`], found by
//! [`discover`]), or from a `scene.toml` ([`toml`]). Ground-truth encodings are in
//! [`ground_truth`].

mod discover;
mod ground_truth;
mod layouts;
mod quadruplet;
mod toml;
pub mod triplets;

pub use discover::{
    discover, discover_quadruplets, discover_scenes, folder_tasks, load_all, FoundScene,
};
pub use ground_truth::{
    decode_ground_truth, detect_gt_format, guess_disparity_scale,
    invalidate_impossible_disparities, noc_from_left_right, read_ground_truth, GtFormat,
};
pub use quadruplet::{
    parse_kitti_calibration, read_kitti_calibration, Calibration, Quadruplet, SceneFlowGt,
};
pub use toml::parse_scene_toml;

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
    Middlebury2005,
    Middlebury2014,
    Kitti,
    Sintel,
    FlyingChairs,
    FlyingThings3D,
    MiddleburyFlow,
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

pub(super) fn check_size<T: Copy>(
    path: &Path,
    img: &Image<T>,
    w: usize,
    h: usize,
) -> Result<(), IoError> {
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
        Scene::from_dir_task(dir, None, limits)
    }

    /// Loads the `task` pair of a folder (`None`: its first task — stereo where a folder holds
    /// both, like a KITTI scene with disparity and flow GT). A task the folder has no pair for
    /// is an error naming the tasks it has.
    pub fn from_dir_task(
        dir: &Path,
        task: Option<Task>,
        limits: &Limits,
    ) -> Result<Scene, SceneError> {
        let toml = dir.join("scene.toml");
        if !toml.is_file() {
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
        }
        let Some(found) = Layout::detect(dir) else {
            return Err(SceneError::Layout {
                dir: dir.to_path_buf(),
                message: format!(
                    "no known dataset layout ({}) and no scene.toml",
                    layouts::KNOWN_LAYOUTS
                ),
            });
        };
        if found == Layout::SceneToml {
            let s = Scene::from_toml(&toml, limits)?;
            if let Some(t) = task.filter(|&t| t != s.task) {
                return Err(SceneError::Layout {
                    dir: dir.to_path_buf(),
                    message: format!("no {t} pair here (its scene.toml describes {})", s.task),
                });
            }
            return Ok(s);
        }
        let tasks = found.tasks(dir);
        let task = match task {
            None => tasks[0],
            Some(t) if tasks.contains(&t) => t,
            Some(t) => {
                let has: Vec<String> = tasks.iter().map(Task::to_string).collect();
                return Err(SceneError::Layout {
                    dir: dir.to_path_buf(),
                    message: format!("no {t} pair here (this folder has: {})", has.join(", ")),
                });
            }
        };
        let mut scene = found.load(dir, task, limits)?;
        scene.name = dir
            .file_name()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "scene".into());
        Ok(scene)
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

/// Where a GT image has a value in every channel.
fn valid_mask(g: &Image<f32>) -> Mask {
    let c = g.channels();
    let data = g
        .as_slice()
        .chunks_exact(c)
        .map(|px| px.iter().all(|v| v.is_finite()))
        .collect();
    Image::from_vec(g.width(), g.height(), 1, data).expect("size of the source image")
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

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
