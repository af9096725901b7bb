//! Scene-flow quadruplets: left and right images at t and t+1 of a rectified stereo rig, with
//! optional ground truth — D1 (disparity at t), D2 (disparity at t+1, in the pixel grid of the
//! left image at t), Fl (optical flow of the left camera) — and the calibration the ego-motion
//! refinement needs. Loaded from KITTI folders (2015 scene flow: `image_2`/`image_3`,
//! `disp_occ_0`/`disp_occ_1`/`flow_occ` and their `noc` twins, `calib_cam/`; 2012:
//! `image_0`/`image_1`, `disp_noc`/`disp_occ`, `flow_occ`/`flow_noc`, `calib/`).

use std::path::{Path, PathBuf};

use super::{
    check_size, load_pair, read_ground_truth, single_file, valid_mask, GtFormat, Layout, Scene,
    SceneError, Task, MIN_SIDE,
};
use crate::image::{Image, Mask};
use crate::io::{self, Limits};

/// The metric calibration of a rectified rig (pixels and metres).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Calibration {
    /// Focal length in pixels.
    pub focal: f64,
    /// Principal point.
    pub cx: f64,
    pub cy: f64,
    /// Distance between the two cameras in metres.
    pub baseline: f64,
}

impl Calibration {
    /// Depth (m) of disparity `d` (px).
    pub fn depth(&self, d: f64) -> f64 {
        self.focal * self.baseline / d
    }

    /// The 3-D point (camera frame, metres) of pixel `(x, y)` at disparity `d`.
    pub fn point(&self, x: f64, y: f64, d: f64) -> [f64; 3] {
        let z = self.depth(d);
        [
            (x - self.cx) * z / self.focal,
            (y - self.cy) * z / self.focal,
            z,
        ]
    }

    /// Pixel and disparity of a 3-D point (camera frame).
    pub fn project(&self, p: [f64; 3]) -> (f64, f64, f64) {
        (
            self.cx + self.focal * p[0] / p[2],
            self.cy + self.focal * p[1] / p[2],
            self.focal * self.baseline / p[2],
        )
    }
}

/// Ground truth of a quadruplet; any component may be missing (KITTI 2012 has no D2).
#[derive(Debug, Clone, Default)]
pub struct SceneFlowGt {
    /// Disparity of the left image at t (NaN = none).
    pub d1: Option<Image<f32>>,
    /// Disparity at t+1 of the point seen at each left pixel at t (NaN = none).
    pub d2: Option<Image<f32>>,
    /// Optical flow left t → left t+1 (2 channels, NaN = none).
    pub flow: Option<Image<f32>>,
    /// Per component: `true` = not occluded (where the dataset says; absent otherwise).
    pub d1_noc: Option<Mask>,
    pub d2_noc: Option<Mask>,
    pub flow_noc: Option<Mask>,
}

/// Four images of a rectified rig at t and t+1, all `[0, 1]` floats of one size.
#[derive(Debug, Clone)]
pub struct Quadruplet {
    pub name: String,
    pub left: Image<f32>,
    pub right: Image<f32>,
    pub left_next: Image<f32>,
    pub right_next: Image<f32>,
    /// Paths of left, right, left t+1, right t+1.
    pub paths: [PathBuf; 4],
    pub gt: SceneFlowGt,
    pub calib: Option<Calibration>,
}

impl Quadruplet {
    /// Whether `dir` is a KITTI folder with all four images (left and right at t and t+1).
    pub fn is_kitti_quadruplet(dir: &Path) -> bool {
        [("image_2", "image_3"), ("image_0", "image_1")]
            .iter()
            .any(|(l, r)| {
                single_file(&dir.join(l), "_10.png").is_ok_and(|first| {
                    let f = first.file_name().map(|f| f.to_string_lossy().into_owned());
                    f.is_some_and(|f| {
                        let next = f.replace("_10.png", "_11.png");
                        [
                            dir.join(r).join(&f),
                            dir.join(l).join(&next),
                            dir.join(r).join(&next),
                        ]
                        .iter()
                        .all(|p| p.is_file())
                    })
                })
            })
    }

    pub fn width(&self) -> usize {
        self.left.width()
    }

    pub fn height(&self) -> usize {
        self.left.height()
    }

    /// Loads a KITTI scene folder as a quadruplet. A missing image is an error naming it; so
    /// is a calibration file that does not parse.
    pub fn from_kitti_dir(dir: &Path, limits: &Limits) -> Result<Quadruplet, SceneError> {
        let (left_dir, right_dir, cams) = if dir.join("image_2").is_dir() {
            ("image_2", "image_3", ("02", "03"))
        } else if dir.join("image_0").is_dir() {
            ("image_0", "image_1", ("00", "01"))
        } else {
            return Err(SceneError::Layout {
                dir: dir.to_path_buf(),
                message: "no image_2/ or image_0/: not a KITTI scene folder".into(),
            });
        };
        let first = single_file(&dir.join(left_dir), "_10.png")?;
        let file = first
            .file_name()
            .map(|f| f.to_string_lossy().into_owned())
            .unwrap_or_default();
        let next = file.replace("_10.png", "_11.png");
        let paths = [
            first.clone(),
            dir.join(right_dir).join(&file),
            dir.join(left_dir).join(&next),
            dir.join(right_dir).join(&next),
        ];
        for p in &paths {
            if !p.is_file() {
                return Err(SceneError::Layout {
                    dir: dir.to_path_buf(),
                    message: format!(
                        "{}: missing (a scene-flow quadruplet needs left and right at t and t+1)",
                        p.display()
                    ),
                });
            }
        }
        let (left, right) = load_pair(&paths[0], &paths[1], limits)?;
        let (left_next, right_next) = load_pair(&paths[2], &paths[3], limits)?;
        if left_next.size() != left.size() {
            return Err(SceneError::PairSizeMismatch {
                first: paths[0].clone(),
                second: paths[2].clone(),
                first_width: left.width(),
                first_height: left.height(),
                second_width: left_next.width(),
                second_height: left_next.height(),
            });
        }
        let (left, right, left_next, right_next) = if left.channels() == left_next.channels() {
            (left, right, left_next, right_next)
        } else {
            (
                left.to_rgb(),
                right.to_rgb(),
                left_next.to_rgb(),
                right_next.to_rgb(),
            )
        };
        let (w, h) = left.size();
        let find = |names: &[&str]| {
            names
                .iter()
                .map(|d| dir.join(d).join(&file))
                .find(|p| p.is_file())
        };
        let read = |p: &Option<PathBuf>, fmt: GtFormat| -> Result<Option<Image<f32>>, SceneError> {
            match p {
                Some(p) => {
                    let (mut g, _) = read_ground_truth(p, Some(fmt), None, limits)?;
                    check_size(p, &g, w, h)?;
                    if fmt == GtFormat::KittiDisparity {
                        super::invalidate_impossible_disparities(&mut g);
                    }
                    Ok(Some(g))
                }
                None => Ok(None),
            }
        };
        // "all" GT where there is one, the noc GT as its mask; the noc GT alone otherwise.
        let component = |occ: &[&str],
                         noc: &[&str],
                         fmt: GtFormat|
         -> Result<(Option<Image<f32>>, Option<Mask>), SceneError> {
            let (occ, noc) = (find(occ), find(noc));
            match (&occ, &noc) {
                (Some(_), Some(_)) => {
                    let mask = read(&noc, fmt)?.map(|g| valid_mask(&g));
                    Ok((read(&occ, fmt)?, mask))
                }
                (Some(_), None) => Ok((read(&occ, fmt)?, None)),
                (None, Some(_)) => Ok((read(&noc, fmt)?, None)),
                (None, None) => Ok((None, None)),
            }
        };
        let (d1, d1_noc) = component(
            &["disp_occ_0", "disp_occ"],
            &["disp_noc_0", "disp_noc"],
            GtFormat::KittiDisparity,
        )?;
        let (d2, d2_noc) = component(&["disp_occ_1"], &["disp_noc_1"], GtFormat::KittiDisparity)?;
        let (flow, flow_noc) = component(&["flow_occ"], &["flow_noc"], GtFormat::KittiFlow)?;
        let id = file.trim_end_matches("_10.png");
        let calib = ["calib_cam", "calib_cam_to_cam", "calib"]
            .iter()
            .map(|d| dir.join(d).join(format!("{id}.txt")))
            .find(|p| p.is_file())
            .map(|p| read_kitti_calibration(&p, cams, limits))
            .transpose()?;
        Ok(Quadruplet {
            name: dir
                .file_name()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "scene".into()),
            left,
            right,
            left_next,
            right_next,
            paths,
            gt: SceneFlowGt {
                d1,
                d2,
                flow,
                d1_noc,
                d2_noc,
                flow_noc,
            },
            calib,
        })
    }

    /// A quadruplet from images in memory (synthetic data, tests).
    pub fn from_images(
        name: &str,
        images: [Image<f32>; 4],
        gt: SceneFlowGt,
        calib: Option<Calibration>,
    ) -> Result<Quadruplet, SceneError> {
        let [left, right, left_next, right_next] = images;
        let p = |f: &str| PathBuf::from(format!("<{name}>/{f}"));
        for (img, f) in [
            (&right, "right"),
            (&left_next, "left_next"),
            (&right_next, "right_next"),
        ] {
            if img.size() != left.size() || img.channels() != left.channels() {
                return Err(SceneError::PairSizeMismatch {
                    first: p("left"),
                    second: p(f),
                    first_width: left.width(),
                    first_height: left.height(),
                    second_width: img.width(),
                    second_height: img.height(),
                });
            }
        }
        if left.width() < MIN_SIDE || left.height() < MIN_SIDE {
            return Err(SceneError::TooSmall {
                path: p("left"),
                width: left.width(),
                height: left.height(),
            });
        }
        Ok(Quadruplet {
            name: name.to_string(),
            paths: [p("left"), p("right"), p("left_next"), p("right_next")],
            left,
            right,
            left_next,
            right_next,
            gt,
            calib,
        })
    }
}

impl Quadruplet {
    /// The stereo pair at t (left → right), with D1 when there is one.
    pub fn stereo_pair(&self) -> Scene {
        let mut s = Scene::from_images(
            &self.name,
            Task::Stereo,
            self.left.clone(),
            self.right.clone(),
            self.gt.d1.clone(),
        );
        s.first_path.clone_from(&self.paths[0]);
        s.second_path.clone_from(&self.paths[1]);
        s.gt_path = None;
        s.noc = self.gt.d1_noc.clone();
        s.layout = Layout::Kitti;
        s
    }

    /// The flow pair (left t → left t+1), with Fl when there is one.
    pub fn flow_pair(&self) -> Scene {
        self.pair_to(2, self.gt.flow.clone(), self.gt.flow_noc.clone())
    }

    /// The scene-flow cross pair (left t → right t+1) when Fl and D2 exist: its GT is
    /// `(u − d2, v)`, pixel `(x, y)` landing at `(x + u − d2, y + v)` — how the paper's
    /// supplement samples scene-flow triplets. Non-occluded where both components are.
    pub fn cross_pair(&self) -> Option<Scene> {
        let (fl, d2) = (self.gt.flow.as_ref()?, self.gt.d2.as_ref()?);
        let (w, h) = self.left.size();
        let cross = Image::from_fn(w, h, 2, |x, y, c| {
            if c == 0 {
                fl.get(x, y, 0) - d2.get(x, y, 0)
            } else {
                fl.get(x, y, 1)
            }
        })
        .expect("size of the GT");
        let noc = match (&self.gt.flow_noc, &self.gt.d2_noc) {
            (Some(a), Some(b)) => Some(
                Image::from_fn(w, h, 1, |x, y, _| a.get(x, y, 0) && b.get(x, y, 0))
                    .expect("size of the masks"),
            ),
            (Some(m), None) | (None, Some(m)) => Some(m.clone()),
            (None, None) => None,
        };
        Some(self.pair_to(3, Some(cross), noc))
    }

    /// The flow-task pair from the left image at t to image `k` of [`Self::paths`].
    fn pair_to(&self, k: usize, gt: Option<Image<f32>>, noc: Option<Mask>) -> Scene {
        let second = if k == 2 {
            &self.left_next
        } else {
            &self.right_next
        };
        let mut s = Scene::from_images(
            &self.name,
            Task::Flow,
            self.left.clone(),
            second.clone(),
            gt,
        );
        s.first_path.clone_from(&self.paths[0]);
        s.second_path.clone_from(&self.paths[k]);
        s.gt_path = None;
        s.noc = noc;
        s.layout = Layout::Kitti;
        s
    }

    /// Every pair of the quadruplet with GT, each a [`Scene`] named like the quadruplet:
    /// stereo at t (D1), flow (Fl) and the scene-flow cross pair (Fl and D2).
    pub fn pairs(&self) -> Vec<Scene> {
        let mut out = Vec::new();
        if self.gt.d1.is_some() {
            out.push(self.stereo_pair());
        }
        if self.gt.flow.is_some() {
            out.push(self.flow_pair());
        }
        out.extend(self.cross_pair());
        out
    }

    /// Loads a scene-flow `scene.toml` (relative paths from its folder):
    ///
    /// ```toml
    /// task = "sceneflow"
    /// left = "l0.png"            # left at t
    /// right = "r0.png"           # right at t
    /// left_next = "l1.png"       # left at t+1
    /// right_next = "r1.png"      # right at t+1
    /// d1 = "disp0.png"           # optional GT (KITTI 16-bit PNG or PFM), D1 at t
    /// d2 = "disp1.png"           # optional, D2 (t+1, in the t grid)
    /// flow = "flow.png"          # optional, KITTI flow PNG or .flo
    /// calib = { focal = 721.5, cx = 609.6, cy = 172.9, baseline = 0.54 }   # optional
    /// ```
    pub fn from_toml(path: &Path, limits: &Limits) -> Result<Quadruplet, SceneError> {
        #[derive(serde::Deserialize)]
        #[serde(deny_unknown_fields)]
        struct QuadToml {
            name: Option<String>,
            #[allow(dead_code)] // checked to be "sceneflow" by the caller's detection
            task: String,
            left: PathBuf,
            right: PathBuf,
            left_next: PathBuf,
            right_next: PathBuf,
            d1: Option<PathBuf>,
            d2: Option<PathBuf>,
            flow: Option<PathBuf>,
            calib: Option<Calibration>,
        }
        let bytes = io::read_bytes(path, limits)?;
        let text = std::str::from_utf8(&bytes).map_err(|_| SceneError::Config {
            path: path.to_path_buf(),
            message: "not UTF-8 text".into(),
        })?;
        let t: QuadToml = super::parse_scene_toml(text).map_err(|message| SceneError::Config {
            path: path.to_path_buf(),
            message,
        })?;
        let base = path.parent().unwrap_or(Path::new("."));
        let rel = |p: &PathBuf| {
            if p.is_absolute() {
                p.clone()
            } else {
                base.join(p)
            }
        };
        let paths = [
            rel(&t.left),
            rel(&t.right),
            rel(&t.left_next),
            rel(&t.right_next),
        ];
        let (left, right) = load_pair(&paths[0], &paths[1], limits)?;
        let (left_next, right_next) = load_pair(&paths[2], &paths[3], limits)?;
        let (w, h) = left.size();
        let read = |p: &Option<PathBuf>| -> Result<Option<Image<f32>>, SceneError> {
            p.as_ref()
                .map(|p| {
                    let p = rel(p);
                    let (g, _) = read_ground_truth(&p, None, None, limits)?;
                    check_size(&p, &g, w, h)?;
                    Ok(g)
                })
                .transpose()
        };
        let gt = SceneFlowGt {
            d1: read(&t.d1)?,
            d2: read(&t.d2)?,
            flow: read(&t.flow)?,
            ..SceneFlowGt::default()
        };
        for (g, key, want) in [(&gt.d1, "d1", 1), (&gt.d2, "d2", 1), (&gt.flow, "flow", 2)] {
            if g.as_ref().is_some_and(|g| g.channels() != want) {
                return Err(SceneError::Config {
                    path: path.to_path_buf(),
                    message: format!(
                        "`{key}` must be {} ground truth",
                        if want == 1 { "disparity" } else { "flow" }
                    ),
                });
            }
        }
        if let Some(c) = &t.calib {
            let ok = |v: f64| v.is_finite() && v > 0.0;
            if !ok(c.focal) || !ok(c.baseline) || !c.cx.is_finite() || !c.cy.is_finite() {
                return Err(SceneError::Config {
                    path: path.to_path_buf(),
                    message: "calib: focal and baseline must be positive, cx and cy finite".into(),
                });
            }
        }
        let mut q = Quadruplet::from_images(
            &t.name.unwrap_or_else(|| {
                base.file_name()
                    .map_or_else(|| "scene".into(), |n| n.to_string_lossy().into_owned())
            }),
            [left, right, left_next, right_next],
            gt,
            t.calib,
        )
        .map_err(|e| match e {
            SceneError::PairSizeMismatch { .. } => SceneError::Config {
                path: path.to_path_buf(),
                message: e.to_string(),
            },
            other => other,
        })?;
        q.paths = paths;
        Ok(q)
    }

    /// Whether `dir` holds a scene-flow `scene.toml` (`task = "sceneflow"`).
    pub fn is_scene_flow_toml(dir: &Path) -> bool {
        std::fs::read_to_string(dir.join("scene.toml")).is_ok_and(|t| {
            t.lines().any(|l| {
                let l: String = l.chars().filter(|c| !c.is_whitespace()).collect();
                l.starts_with("task=\"sceneflow\"") || l.starts_with("task='sceneflow'")
            })
        })
    }

    /// Loads a quadruplet folder: a scene-flow `scene.toml`, else a KITTI layout.
    pub fn from_dir(dir: &Path, limits: &Limits) -> Result<Quadruplet, SceneError> {
        if Self::is_scene_flow_toml(dir) {
            Self::from_toml(&dir.join("scene.toml"), limits)
        } else if dir.join("scene.toml").is_file()
            && !dir.join("image_2").is_dir()
            && !dir.join("image_0").is_dir()
        {
            Err(SceneError::Layout {
                dir: dir.to_path_buf(),
                message: "its scene.toml describes no scene-flow quadruplet (task = \"sceneflow\", with left / right at t and t+1): scene flow needs one, or a KITTI scene folder".into(),
            })
        } else {
            Self::from_kitti_dir(dir, limits)
        }
    }
}

/// Reads a KITTI calibration file: `calib_cam_to_cam` (`P_rect_02:` … 12 numbers) or the
/// KITTI 2012 odometry form (`P0:` …), for the camera pair `cams` (`("02", "03")`). The
/// baseline comes from the two projection matrices: `(P_l[0][3] - P_r[0][3]) / f`.
pub fn read_kitti_calibration(
    path: &Path,
    cams: (&str, &str),
    limits: &Limits,
) -> Result<Calibration, SceneError> {
    let bytes = io::read_bytes(path, limits)?;
    let text = std::str::from_utf8(&bytes).map_err(|_| SceneError::Config {
        path: path.to_path_buf(),
        message: "not UTF-8 text".into(),
    })?;
    parse_kitti_calibration(text, cams).map_err(|message| SceneError::Config {
        path: path.to_path_buf(),
        message,
    })
}

/// [`read_kitti_calibration`] on text (exposed for fuzzing).
pub fn parse_kitti_calibration(text: &str, cams: (&str, &str)) -> Result<Calibration, String> {
    let matrix = |cam: &str| -> Result<[f64; 12], String> {
        // `P_rect_02:` (calib_cam_to_cam) or `P2:` (KITTI 2012 calib/).
        let n = cam.trim_start_matches('0');
        let short = format!("P{}:", if n.is_empty() { "0" } else { n });
        let keys = [format!("P_rect_{cam}:"), short];
        let line = text
            .lines()
            .find_map(|l| {
                let l = l.trim();
                keys.iter()
                    .find_map(|k| l.strip_prefix(k.as_str()).map(str::to_string))
            })
            .ok_or_else(|| format!("no `{}` line", keys[0]))?;
        let v: Vec<f64> = line
            .split_whitespace()
            .map(str::parse::<f64>)
            .collect::<Result<_, _>>()
            .map_err(|e| format!("`{}`: {e}", keys[0]))?;
        <[f64; 12]>::try_from(v.as_slice())
            .map_err(|_| format!("`{}` has {} numbers, not 12", keys[0], v.len()))
    };
    let (l, r) = (matrix(cams.0)?, matrix(cams.1)?);
    let focal = l[0];
    let baseline = (l[3] - r[3]) / focal;
    let ok = |v: f64| v.is_finite() && v > 0.0;
    if !ok(focal) || !ok(baseline) || !l[2].is_finite() || !l[6].is_finite() {
        return Err(format!(
            "focal length {focal} and baseline {baseline} must be positive (left camera P_rect_{}, right P_rect_{})",
            cams.0, cams.1
        ));
    }
    Ok(Calibration {
        focal,
        cx: l[2],
        cy: l[6],
        baseline,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kitti_calibration_parses_and_bad_files_are_refused() {
        let text = "calib_time: 09-Jan-2012\n\
            P_rect_02: 7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 1.728540e+02 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03\n\
            P_rect_03: 7.215377e+02 0.000000e+00 6.095593e+02 -3.395242e+02 0.000000e+00 7.215377e+02 1.728540e+02 2.199936e+00 0.000000e+00 0.000000e+00 1.000000e+00 2.729905e-03\n";
        let c = parse_kitti_calibration(text, ("02", "03")).expect("parses");
        assert!((c.focal - 721.5377).abs() < 1e-9);
        assert!((c.cx - 609.5593).abs() < 1e-9 && (c.cy - 172.854).abs() < 1e-9);
        assert!((c.baseline - 0.5327).abs() < 1e-3, "{}", c.baseline);
        // A point goes to its pixel and back.
        let p = c.point(700.0, 200.0, 40.0);
        let (x, y, d) = c.project(p);
        assert!((x - 700.0).abs() < 1e-9 && (y - 200.0).abs() < 1e-9 && (d - 40.0).abs() < 1e-9);
        // The KITTI 2012 form.
        let odo = "P0: 7.0e2 0 6.0e2 0 0 7.0e2 1.8e2 0 0 0 1 0\nP1: 7.0e2 0 6.0e2 -3.8e2 0 7.0e2 1.8e2 0 0 0 1 0\n";
        let c = parse_kitti_calibration(odo, ("00", "01")).expect("P0/P1");
        assert!((c.baseline - 380.0 / 700.0).abs() < 1e-12);
        for bad in [
            "",
            "P_rect_02: 1 2 3\nP_rect_03: 1 2 3",
            "P_rect_02: a b c d e f g h i j k l\n",
            "P_rect_02: 7e2 0 6e2 -4e1 0 7e2 1e2 0 0 0 1 0\nP_rect_03: 7e2 0 6e2 4e1 0 7e2 1e2 0 0 0 1 0",
        ] {
            assert!(parse_kitti_calibration(bad, ("02", "03")).is_err(), "{bad:?}");
        }
    }
}
