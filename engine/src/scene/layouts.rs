//! Loaders for the dataset layouts [`super::discover`] detects.

use std::path::{Path, PathBuf};

use super::{
    check_size, noc_from_left_right, read_ground_truth, single_file, GtFormat, Layout, Scene,
    SceneError, ScenePaths, Task,
};
use crate::io::{self, IoError, Limits, MaskEncoding};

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

fn kitti(dir: &Path, task: Task, limits: &Limits) -> Result<Scene, SceneError> {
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
    let (paths, noc_gt) = if task == Task::Stereo {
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
        s.noc = Some(super::valid_mask(&g));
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

fn flying_chairs(dir: &Path, limits: &Limits) -> Result<Scene, SceneError> {
    let img0 = single_file(dir, "-img0.ppm")?;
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
    Ok(s)
}

fn tsukuba(dir: &Path, limits: &Limits) -> Result<Scene, SceneError> {
    let gt = dir.join("truedisp.row3.col3.pgm");
    let mut s = Scene::from_paths(
        &ScenePaths {
            task: Some(Task::Stereo),
            first: dir.join("scene1.row3.col3.ppm"),
            second: dir.join("scene1.row3.col4.ppm"),
            gt: gt.is_file().then_some(gt),
            gt_format: Some(GtFormat::Scaled(16.0)),
            ..ScenePaths::default()
        },
        limits,
    )?;
    s.layout = Layout::Middlebury2001;
    Ok(s)
}

/// Middlebury 2005/2006 (`view1.png`/`view5.png`, `disp1.png`/`disp5.png`). The packages
/// store the disparities of the full-size images (so `d = value / 3` at third size, `/ 2` at
/// half size), but copies exist whose values were rescaled to their own size (`d = value`):
/// the scale is the one of 1, 2 and 3 at which the right view, warped by the GT, best matches
/// the left ([`warp_scale`]). A `scene.toml` with `gt_scale` decides instead where present.
fn middlebury_2005(dir: &Path, limits: &Limits) -> Result<Scene, SceneError> {
    let load = |scale: f32| {
        stereo_with_right_gt(
            dir,
            "view1.png",
            "view5.png",
            "disp1.png",
            "disp5.png",
            scale,
            limits,
        )
    };
    let mut s = load(1.0)?;
    let scale = warp_scale(&s, &[1.0, 2.0, 3.0]);
    if scale != 1.0 {
        s = load(scale)?;
    }
    s.layout = Layout::Middlebury2005;
    Ok(s)
}

/// Of `scales`, the one at which the stereo GT of `s` read at scale 1 (`d = value`), divided
/// by it, warps the second view onto the first with the least mean absolute gray difference
/// (every second pixel and row; a match outside the image counts as the image's whole gray
/// range). 1 without GT.
pub(super) fn warp_scale(s: &Scene, scales: &[f32]) -> f32 {
    let Some(gt) = &s.gt else {
        return 1.0;
    };
    let (l, r) = (s.first.to_gray(), s.second.to_gray());
    let (w, h) = l.size();
    let (lo, hi) = l
        .as_slice()
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    let penalty = f64::from((hi - lo).max(0.0));
    let mut best = (f64::INFINITY, 1.0);
    for &scale in scales {
        let (mut err, mut n) = (0f64, 0usize);
        for y in (0..h).step_by(2) {
            for x in (0..w).step_by(2) {
                let d = gt.get(x, y, 0);
                if !d.is_finite() {
                    continue;
                }
                n += 1;
                let xr = x as f32 - d / scale;
                if xr < 0.0 || xr > (w - 1) as f32 {
                    err += penalty;
                    continue;
                }
                let x0 = xr.floor() as usize;
                let (x1, f) = ((x0 + 1).min(w - 1), xr - x0 as f32);
                let v = r.get(x0, y, 0) * (1.0 - f) + r.get(x1, y, 0) * f;
                err += f64::from((l.get(x, y, 0) - v).abs());
            }
        }
        let mean = err / n.max(1) as f64;
        if mean < best.0 {
            best = (mean, scale);
        }
    }
    best.1
}

/// FlyingThings3D (Freiburg scene-flow datasets): `RGB_cleanpass|RGB_finalpass/{left,right}/`,
/// `disparity/left/*.pfm` (positive, `xR = xL - d`), `occlusion/left/*.png` (1 = occluded).
fn flying_things(dir: &Path, limits: &Limits) -> Result<Scene, SceneError> {
    let pass = ["RGB_cleanpass", "RGB_finalpass"]
        .iter()
        .map(|d| dir.join(d))
        .find(|p| p.join("left").is_dir())
        .ok_or_else(|| SceneError::Layout {
            dir: dir.to_path_buf(),
            message: "no RGB_cleanpass/left/ or RGB_finalpass/left/".into(),
        })?;
    let first = single_file(&pass.join("left"), ".png")?;
    let file = first.file_name().map(PathBuf::from).unwrap_or_default();
    let stem = first
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let gt = dir
        .join("disparity")
        .join("left")
        .join(format!("{stem}.pfm"));
    let occ = dir.join("occlusion").join("left").join(&file);
    let mut s = Scene::from_paths(
        &ScenePaths {
            task: Some(Task::Stereo),
            second: pass.join("right").join(&file),
            first,
            gt: gt.is_file().then_some(gt),
            gt_format: Some(GtFormat::Pfm),
            noc_mask: occ.is_file().then_some(occ),
            // 1 = occluded in the other view, so "not occluded" is zero.
            noc_encoding: Some(MaskEncoding::Zero),
            ..ScenePaths::default()
        },
        limits,
    )?;
    s.layout = Layout::FlyingThings3D;
    Ok(s)
}

/// Middlebury optical flow (`frame10.png` → `frame11.png`, GT `flow10.flo`).
fn middlebury_flow(dir: &Path, limits: &Limits) -> Result<Scene, SceneError> {
    let gt = dir.join("flow10.flo");
    let mut s = Scene::from_paths(
        &ScenePaths {
            task: Some(Task::Flow),
            first: dir.join("frame10.png"),
            second: dir.join("frame11.png"),
            gt: gt.is_file().then_some(gt),
            gt_format: Some(GtFormat::Flo),
            ..ScenePaths::default()
        },
        limits,
    )?;
    s.layout = Layout::MiddleburyFlow;
    Ok(s)
}

/// The layouts [`Layout::detect`] names in its error.
pub(super) const KNOWN_LAYOUTS: &str = "Middlebury 2001/2003/2005/2014, ETH3D, KITTI 2012/2015, \
     Sintel, FlyingChairs, FlyingThings3D, Middlebury flow";

impl Layout {
    /// The one layout detector, used by [`Scene::from_dir`] and by discovery alike (they used
    /// to differ: discovery alone required Sintel's `flow/`).
    pub(super) fn detect(d: &Path) -> Option<Layout> {
        let has = |f: &str| d.join(f).is_file();
        let has_dir = |f: &str| d.join(f).is_dir();
        Some(if has("scene.toml") {
            Layout::SceneToml
        } else if has("im2.ppm") && has("im6.ppm")
            || has("scene1.row3.col3.ppm") && has("scene1.row3.col4.ppm")
        {
            // (tsukuba has its own file names)
            Layout::Middlebury2001
        } else if has("im2.png") && has("im6.png") {
            Layout::Middlebury2003
        } else if has("view1.png") && has("view5.png") {
            Layout::Middlebury2005
        } else if has("im0.png") && has("im1.png") {
            Layout::Middlebury2014
        } else if has_dir("image_0") || has_dir("image_2") {
            Layout::Kitti
        } else if has_dir("clean") || has_dir("final") {
            Layout::Sintel
        } else if has_dir("RGB_cleanpass/left") || has_dir("RGB_finalpass/left") {
            Layout::FlyingThings3D
        } else if has("frame10.png") && has("frame11.png") {
            Layout::MiddleburyFlow
        } else if single_file(d, "-img0.ppm").is_ok() {
            Layout::FlyingChairs
        } else {
            return None;
        })
    }

    /// The tasks the folder holds a pair for, first the one loaded by default: those with
    /// ground truth, or, without any, the layout's natural task. Only KITTI folders hold two
    /// (disparity and flow GT of the same left image; KITTI 2015 scene-flow scenes and
    /// KITTI 2012's `000008`). Not meaningful for a scene TOML (it declares its own).
    pub(super) fn tasks(self, dir: &Path) -> Vec<Task> {
        match self {
            Layout::Kitti => {
                let any = |names: &[&str]| {
                    names.iter().any(|n| {
                        std::fs::read_dir(dir.join(n)).is_ok_and(|mut e| e.next().is_some())
                    })
                };
                let stereo = any(&["disp_occ", "disp_noc", "disp_occ_0", "disp_noc_0"]);
                let flow = any(&["flow_occ", "flow_noc"]);
                let mut tasks = Vec::new();
                if stereo {
                    tasks.push(Task::Stereo);
                }
                if flow {
                    tasks.push(Task::Flow);
                }
                if tasks.is_empty() {
                    // No GT: a stereo pair when the right camera is there, else frames t, t+1.
                    let right = dir.join("image_1").is_dir() || dir.join("image_3").is_dir();
                    tasks.push(if right { Task::Stereo } else { Task::Flow });
                }
                tasks
            }
            Layout::Sintel | Layout::FlyingChairs | Layout::MiddleburyFlow => {
                vec![Task::Flow]
            }
            _ => vec![Task::Stereo],
        }
    }

    /// Loads the folder's `task` pair (one of [`Layout::tasks`]).
    pub(super) fn load(self, dir: &Path, task: Task, limits: &Limits) -> Result<Scene, SceneError> {
        match self {
            Layout::SceneToml => Scene::from_toml(&dir.join("scene.toml"), limits),
            Layout::Middlebury2001 if dir.join("im2.ppm").is_file() => middlebury_2001(dir, limits),
            Layout::Middlebury2001 => tsukuba(dir, limits),
            Layout::Explicit => Err(SceneError::Layout {
                dir: dir.to_path_buf(),
                message: "explicit scenes are not loaded from a folder".into(),
            }),
            Layout::Middlebury2003 => middlebury_2003(dir, limits),
            Layout::Middlebury2005 => middlebury_2005(dir, limits),
            Layout::Middlebury2014 => middlebury_2014(dir, limits),
            Layout::Kitti => kitti(dir, task, limits),
            Layout::Sintel => sintel(dir, limits),
            Layout::FlyingChairs => flying_chairs(dir, limits),
            Layout::FlyingThings3D => flying_things(dir, limits),
            Layout::MiddleburyFlow => middlebury_flow(dir, limits),
        }
    }
}
