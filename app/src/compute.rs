//! The explorer's computations, as plain functions run inside [`crate::jobs::Job`]s: loading a
//! scene, describing it with one descriptor (plus its PCA view), running one matcher on cached
//! feature maps, and the triplet curves. No egui here.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use sdc_engine::descriptor::{read_feature_map, Distance, FeatureMap};
use sdc_engine::eval::analysis::{support_overlay, Pca, SupportCounts};
use sdc_engine::eval::breakdown::{self, Breakdown, BreakdownConfig};
use sdc_engine::eval::descriptors::{
    evaluate_feature_maps, DescriptorEvalConfig, DescriptorReport,
};
use sdc_engine::eval::flow::{self, FlowEvalConfig};
use sdc_engine::eval::metrics::{RegionMetrics, DEFAULT_THRESHOLD_PX};
use sdc_engine::eval::sceneflow::{evaluate_scene_flow, SceneFlowReport};
use sdc_engine::eval::stereo;
use sdc_engine::image::Image;
use sdc_engine::io::Limits;
use sdc_engine::matching::sff::SffConfig;
use sdc_engine::registry::{self, DescriptorOptions, FlowMatcher, StereoMatcher};
use sdc_engine::scene::{Quadruplet, Scene, ScenePaths, Task};
use sdc_engine::viz;

use crate::jobs::Progress;

/// Where a scene comes from.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum SceneSource {
    /// The embedded sample (Middlebury 2003 cones).
    Sample,
    /// A folder with a known layout (its default task), or a scene `.toml`.
    Dir(PathBuf),
    /// The `task` pair of a folder holding several (a KITTI scene with disparity and flow).
    Folder { dir: PathBuf, task: Task },
    /// Explicit files.
    Files {
        first: PathBuf,
        second: PathBuf,
        gt: Option<PathBuf>,
        /// `--gt-scale` of an 8-bit disparity GT (`d = value / scale`).
        #[serde(default)]
        gt_scale: Option<f32>,
    },
}

impl SceneSource {
    /// The scene folder, for a folder source.
    pub fn folder(&self) -> Option<&std::path::Path> {
        match self {
            SceneSource::Dir(p) | SceneSource::Folder { dir: p, .. } => Some(p),
            _ => None,
        }
    }

    /// File and folder names only (job labels in the side panel).
    pub fn short_label(&self) -> String {
        let name = |p: &std::path::Path| {
            p.file_name().map_or_else(
                || p.display().to_string(),
                |n| n.to_string_lossy().into_owned(),
            )
        };
        match self {
            SceneSource::Sample => crate::sample::SAMPLE_NAME.to_string(),
            SceneSource::Dir(p) => name(p),
            SceneSource::Folder { dir, task } => format!("{} ({task})", name(dir)),
            SceneSource::Files { first, second, .. } => {
                format!("{} + {}", name(first), name(second))
            }
        }
    }

    /// Short text for menus.
    pub fn label(&self) -> String {
        match self {
            SceneSource::Sample => crate::sample::SAMPLE_NAME.to_string(),
            SceneSource::Dir(p) => p.display().to_string(),
            SceneSource::Folder { dir, task } => format!("{} ({task})", dir.display()),
            SceneSource::Files { first, second, .. } => {
                format!("{} + {}", first.display(), second.display())
            }
        }
    }
}

/// Loads a scene (runs in a job: large images take a while to decode).
pub fn load(source: &SceneSource) -> Result<Scene, String> {
    let limits = Limits::default();
    let r = match source {
        SceneSource::Sample => crate::sample::sample_scene(),
        SceneSource::Dir(p) if p.is_file() => Scene::from_toml(p, &limits),
        SceneSource::Dir(p) => Scene::from_dir(p, &limits),
        SceneSource::Folder { dir, task } => Scene::from_dir_task(dir, Some(*task), &limits),
        SceneSource::Files {
            first,
            second,
            gt,
            gt_scale,
        } => Scene::from_paths(
            &ScenePaths {
                first: first.clone(),
                second: second.clone(),
                gt: gt.clone(),
                gt_scale: *gt_scale,
                ..ScenePaths::default()
            },
            &limits,
        ),
    };
    r.map_err(|e| e.to_string())
}

/// A descriptor computed elsewhere: `.npy` feature maps of a pair's two images (`sdc
/// describe`, `np.save`), shown and matched under `name`.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureFiles {
    pub name: String,
    pub first: PathBuf,
    pub second: PathBuf,
    /// How the vectors are compared; `None`: l2 for float arrays, Hamming for uint8 ones.
    pub distance: Option<Distance>,
}

impl FeatureFiles {
    /// Named by the first file's stem ([`files_name`]).
    pub fn new(first: PathBuf, second: PathBuf, distance: Option<Distance>) -> Self {
        Self {
            name: files_name(first.file_stem()),
            first,
            second,
            distance,
        }
    }

    /// Reads both maps, checked against `scene`'s size and against each other; errors name
    /// the file.
    pub fn read(&self, scene: &Scene) -> Result<[FeatureMap; 2], String> {
        let (w, h) = scene.first.size();
        let read = |path: &std::path::Path| {
            let map = read_feature_map(path, &Limits::default(), self.distance)
                .map_err(|e| e.to_string())?;
            if (map.width(), map.height()) != (w, h) {
                return Err(format!(
                    "{}: a feature map of {}x{} for images of {w}x{h}",
                    path.display(),
                    map.width(),
                    map.height()
                ));
            }
            Ok(map)
        };
        let (first, second) = (read(&self.first)?, read(&self.second)?);
        first.check_same_kind(&second).map_err(|e| {
            format!(
                "{} and {}: {e}",
                self.first.display(),
                self.second.display()
            )
        })?;
        Ok([first, second])
    }
}

/// The files of one pair in a feature folder (`sdc describe --data`'s layout).
pub const PAIR_FILES: [&str; 2] = ["first.npy", "second.npy"];

/// A folder of feature files, one pair per scene at `<dir>/<scene>[/<task>]/first.npy` and
/// `second.npy` (`--features-dir`), reported under the folder's name.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureDir {
    pub name: String,
    pub dir: PathBuf,
    pub distance: Option<Distance>,
}

impl FeatureDir {
    /// The folder, refused when it is not one or when its name is among `listed` (the
    /// descriptors of the same table).
    pub fn open(
        dir: &std::path::Path,
        distance: Option<Distance>,
        listed: &[String],
    ) -> Result<Self, String> {
        if !dir.is_dir() {
            return Err(format!("--features-dir {}: not a folder", dir.display()));
        }
        let name = files_name(dir.file_name());
        if listed.contains(&name) {
            return Err(format!(
                "--features-dir {}: its name `{name}` is also in --descriptors; rename the folder",
                dir.display()
            ));
        }
        Ok(Self {
            name,
            dir: dir.to_path_buf(),
            distance,
        })
    }

    /// The feature files of the pair `found`.
    pub fn files(&self, found: &sdc_engine::scene::FoundScene) -> FeatureFiles {
        let pair = found.out_dir(&self.dir);
        let [first, second] = PAIR_FILES.map(|n| pair.join(n));
        FeatureFiles {
            name: self.name.clone(),
            first,
            second,
            distance: self.distance,
        }
    }
}

/// The name feature files are shown and reported under: `raw` (a file stem or folder name),
/// with `-files` appended when it is a built-in descriptor's name (their results would be
/// mixed up), `features` when empty.
pub fn files_name(raw: Option<&std::ffi::OsStr>) -> String {
    let name = raw
        .map(|s| s.to_string_lossy().into_owned())
        .filter(|s| !s.is_empty())
        .unwrap_or_else(|| "features".into());
    if sdc_engine::registry::DescriptorKind::from_name(&name).is_some() {
        format!("{name}-files")
    } else {
        name
    }
}

/// One descriptor computed on both images of a scene.
#[derive(Debug)]
pub struct Described {
    pub name: String,
    /// Weights of a learned descriptor (path, "shipped …", "untrained …"); for feature files,
    /// their paths.
    pub weights: Option<String>,
    /// Read from feature files (no descriptor to run on other images, e.g. a pyramid).
    pub from_files: bool,
    pub first: Arc<FeatureMap>,
    pub second: Arc<FeatureMap>,
    /// Both images projected with one PCA fitted on both (RGB).
    pub pca: [Image<u8>; 2],
    pub seconds: f64,
}

/// Describes both images with descriptor `name`, then fits the shared PCA.
pub fn describe(
    scene: &Scene,
    name: &str,
    options: &DescriptorOptions,
    p: &Progress,
) -> Result<Described, String> {
    p.set(0.0, "building descriptor");
    let (d, weights) = registry::make_descriptor(name, options).map_err(|e| e.to_string())?;
    p.check()?;
    let t0 = Instant::now();
    p.set(0.05, "describing first image");
    let first = d.describe(&scene.first).map_err(|e| e.to_string())?;
    p.check()?;
    p.set(0.5, "describing second image");
    let second = d.describe(&scene.second).map_err(|e| e.to_string())?;
    let seconds = t0.elapsed().as_secs_f64();
    p.check()?;
    described(name, weights, false, [first, second], seconds, p)
}

/// The [`Described`] of two maps, with their shared PCA.
fn described(
    name: &str,
    weights: Option<String>,
    from_files: bool,
    [first, second]: [FeatureMap; 2],
    seconds: f64,
    p: &Progress,
) -> Result<Described, String> {
    p.set(0.95, "PCA");
    let pca = Pca::fit(&[&first, &second], 4000, 0)
        .ok_or_else(|| format!("{name}: empty feature map"))?;
    let pca = [pca.to_rgb(&first), pca.to_rgb(&second)];
    p.set(1.0, "done");
    Ok(Described {
        name: name.to_string(),
        weights,
        from_files,
        first: Arc::new(first),
        second: Arc::new(second),
        pca,
        seconds,
    })
}

/// Reads feature files as a [`Described`] (runs in a job: large maps take a while).
pub fn load_features(
    scene: &Scene,
    files: &FeatureFiles,
    p: &Progress,
) -> Result<Described, String> {
    p.set(0.1, "reading feature files");
    let maps = files.read(scene)?;
    p.check()?;
    // As `sdc eval` names them in its reports.
    let paths = format!(
        "files: {} + {}",
        files.first.display(),
        files.second.display()
    );
    described(&files.name, Some(paths), true, maps, 0.0, p)
}

/// One matcher's result on one descriptor.
#[derive(Debug)]
pub struct Matched {
    pub descriptor: String,
    pub matcher: String,
    /// Disparity (1 channel) or the interpolated flow (2 channels); NaN = no estimate.
    pub map: Arc<Image<f32>>,
    pub colour: Image<u8>,
    /// KITTI error map (with GT).
    pub error: Option<Image<u8>>,
    /// Metrics of `map`.
    pub regions: RegionMetrics,
    /// ELAS: its support points over the first image (green right, red wrong, yellow no GT)
    /// and how many are right.
    pub support: Option<(Image<u8>, SupportCounts)>,
    /// Flow: the metrics of every stage (matching, filtered, interpolated); empty for stereo.
    pub stages: Vec<(String, RegionMetrics)>,
    /// The metrics of `map` per bin of texture, distance to a GT discontinuity and GT
    /// magnitude (with GT).
    pub breakdown: Option<Vec<Breakdown>>,
    pub max_disp: usize,
    pub seconds: f64,
}

/// Why feature files do not go into the flow matchers (and SceneFlowFields).
pub const FEATURE_FILES_NO_PYRAMID: &str = "feature files hold one map per image: the flow \
     matchers describe an image pyramid (and SceneFlowFields four images), so they take \
     descriptors, not files";

/// Runs a matcher on cached feature maps: a stereo matcher, or a flow matcher plus the
/// interpolation (the coarser pyramid levels it needs are described here with `options`).
pub fn run_matcher(
    scene: &Scene,
    d: &Described,
    matcher: &str,
    max_disp: usize,
    options: &DescriptorOptions,
    settings: &stereo::MatcherSettings,
    p: &Progress,
) -> Result<Matched, String> {
    if scene.task == Task::Flow {
        return run_flow_matcher(scene, d, matcher, options, p);
    }
    let m = StereoMatcher::from_name(matcher).map_err(|e| e.to_string())?;
    p.set(0.1, "matching");
    let t0 = Instant::now();
    let texture = stereo::stereo_texture(m, &scene.first, &scene.second);
    let out =
        stereo::match_stereo_full(&d.first, &d.second, texture.as_ref(), m, max_disp, settings)
            .map_err(|e| e.to_string())?;
    let seconds = t0.elapsed().as_secs_f64();
    let support = (m == StereoMatcher::Elas).then(|| {
        support_overlay(
            &scene.first,
            &out.support,
            scene.gt.as_ref(),
            DEFAULT_THRESHOLD_PX,
        )
    });
    let map = out.disparity;
    p.check()?;
    let regions =
        stereo::gt_regions(scene, &map, DEFAULT_THRESHOLD_PX).map_err(|e| e.to_string())?;
    let breakdown = breakdown_of(scene, &map)?;
    let colour = viz::colorize_disparity(
        &map,
        viz::Range::Fixed {
            min: 0.0,
            max: max_disp as f32,
        },
    );
    let error = scene
        .gt
        .as_ref()
        .map(|gt| viz::kitti_error_map(&map, gt, scene.noc.as_ref()));
    p.set(1.0, "done");
    Ok(Matched {
        descriptor: d.name.clone(),
        matcher: matcher.to_string(),
        map: Arc::new(map),
        colour,
        error,
        regions,
        support,
        stages: Vec::new(),
        breakdown,
        max_disp,
        seconds,
    })
}

/// The breakdown of a matcher's result (`None` without GT) with the default bins.
fn breakdown_of(scene: &Scene, map: &Image<f32>) -> Result<Option<Vec<Breakdown>>, String> {
    breakdown::of_scene(
        scene,
        map,
        &BreakdownConfig::default(),
        DEFAULT_THRESHOLD_PX,
    )
    .map_err(|e| e.to_string())
}

fn run_flow_matcher(
    scene: &Scene,
    d: &Described,
    matcher: &str,
    options: &DescriptorOptions,
    p: &Progress,
) -> Result<Matched, String> {
    let m = FlowMatcher::from_name(matcher).map_err(|e| e.to_string())?;
    if d.from_files {
        return Err(FEATURE_FILES_NO_PYRAMID.into());
    }
    let err = |e: sdc_engine::eval::EvalError| e.to_string();
    p.set(0.05, "describing the pyramid levels");
    let (desc, _) = registry::make_descriptor(&d.name, options).map_err(|e| e.to_string())?;
    let t0 = Instant::now();
    let p1 = flow::describe_pyramid(desc.as_ref(), &scene.first, Some((*d.first).clone()))
        .map_err(err)?;
    p.check()?;
    let p2 = flow::describe_pyramid(desc.as_ref(), &scene.second, Some((*d.second).clone()))
        .map_err(err)?;
    p.check()?;
    p.set(0.3, "matching and interpolating");
    let out =
        flow::match_flow(&p1, &p2, &scene.first, m, &FlowEvalConfig::default()).map_err(err)?;
    let seconds = t0.elapsed().as_secs_f64();
    p.check()?;
    let regions = |f: &Image<f32>| {
        stereo::gt_regions(scene, f, DEFAULT_THRESHOLD_PX).map_err(|e| e.to_string())
    };
    let mut stages = vec![("matching".to_string(), regions(&out.matching)?)];
    if let Some(f) = &out.filtered {
        stages.push(("filtered".to_string(), regions(f)?));
    }
    let final_regions = regions(&out.interpolated)?;
    let breakdown = breakdown_of(scene, &out.interpolated)?;
    stages.push(("interpolated".to_string(), final_regions));
    let radius = scene
        .gt
        .as_ref()
        .map(|gt| viz::max_flow_radius(gt).max(1.0));
    let colour = viz::colorize_flow(&out.interpolated, radius);
    let error = scene
        .gt
        .as_ref()
        .map(|gt| viz::kitti_error_map(&out.interpolated, gt, scene.noc.as_ref()));
    p.set(1.0, "done");
    Ok(Matched {
        descriptor: d.name.clone(),
        matcher: matcher.to_string(),
        map: Arc::new(out.interpolated),
        colour,
        error,
        regions: final_regions,
        support: None,
        stages,
        breakdown,
        max_disp: 0,
        seconds,
    })
}

/// Loads a source (runs in a job) with its scene-flow quadruplet when the folder is one (a
/// KITTI folder with left and right images at t and t+1, or a scene-flow `scene.toml`, whose
/// stereo pair at t is then the scene: its images are decoded once).
pub fn load_with_quadruplet(source: &SceneSource) -> Result<(Scene, Option<Quadruplet>), String> {
    let limits = Limits::default();
    match source.folder().filter(|d| d.is_dir()) {
        Some(dir) if Quadruplet::is_scene_flow_toml(dir) => {
            let q = Quadruplet::from_toml(&dir.join("scene.toml"), &limits)
                .map_err(|e| e.to_string())?;
            Ok((q.stereo_pair(), Some(q)))
        }
        Some(dir) if Quadruplet::is_kitti_quadruplet(dir) => {
            let scene = load(source)?;
            let q = Quadruplet::from_kitti_dir(dir, &limits).map_err(|e| e.to_string())?;
            Ok((scene, Some(q)))
        }
        _ => Ok((load(source)?, None)),
    }
}

/// The maps of one scene-flow stage: D1, D2 (Turbo), flow (colour wheel), and their KITTI
/// error maps where GT exists.
#[derive(Debug)]
pub struct SceneFlowMaps {
    pub stage: String,
    pub colour: [Image<u8>; 3],
    pub error: [Option<Image<u8>>; 3],
}

/// SceneFlowFields with one descriptor on a quadruplet.
#[derive(Debug)]
pub struct SceneFlowResult {
    pub descriptor: String,
    pub report: SceneFlowReport,
    /// Every stage that ran, in order.
    pub stages: Vec<SceneFlowMaps>,
}

/// The component names of [`SceneFlowMaps`], in order.
pub const SCENE_FLOW_COMPONENTS: [&str; 3] = ["d1", "d2", "flow"];

/// Runs SceneFlowFields with descriptor `name` on `q` and colours every stage.
pub fn run_scene_flow(
    q: &Quadruplet,
    name: &str,
    options: &DescriptorOptions,
    p: &Progress,
) -> Result<SceneFlowResult, String> {
    let err = |e: sdc_engine::eval::EvalError| e.to_string();
    let (d, weights) = registry::make_descriptor(name, options).map_err(|e| e.to_string())?;
    p.check()?;
    p.set(0.1, "describing four images, matching four fields");
    let mut run = evaluate_scene_flow(q, d.as_ref(), &SffConfig::default()).map_err(err)?;
    run.report.weights = weights;
    p.check()?;
    p.set(0.9, "colouring");
    let pick = |f: &Image<f32>, c0: usize, n: usize| f.select_channels(c0, n);
    let (max_d, radius) = sdc_engine::eval::sceneflow::colour_scales(q, &run.output.interpolated);
    let o = &run.output;
    let mut fields: Vec<(&str, &Image<f32>)> = vec![
        ("matching", &o.matching),
        ("filtered", &o.filtered),
        ("interpolated", &o.interpolated),
    ];
    if let Some(e) = &o.ego_refined {
        fields.push(("ego_refined", e));
    }
    let range = viz::Range::Fixed {
        min: 0.0,
        max: max_d,
    };
    let stages = fields
        .into_iter()
        .map(|(stage, f)| {
            let (d1, d2, fl) = (pick(f, 0, 1), pick(f, 1, 1), pick(f, 2, 2));
            let error = |est: &Image<f32>,
                         gt: &Option<Image<f32>>,
                         noc: &Option<sdc_engine::image::Mask>| {
                gt.as_ref()
                    .map(|g| viz::kitti_error_map(est, g, noc.as_ref()))
            };
            SceneFlowMaps {
                stage: stage.to_string(),
                error: [
                    error(&d1, &q.gt.d1, &q.gt.d1_noc),
                    error(&d2, &q.gt.d2, &q.gt.d2_noc),
                    error(&fl, &q.gt.flow, &q.gt.flow_noc),
                ],
                colour: [
                    viz::colorize_disparity(&d1, range),
                    viz::colorize_disparity(&d2, range),
                    viz::colorize_flow(&fl, Some(radius)),
                ],
            }
        })
        .collect();
    p.set(1.0, "done");
    Ok(SceneFlowResult {
        descriptor: name.to_string(),
        report: run.report,
        stages,
    })
}

/// Triplet accuracy, ROC and robustness of every given descriptor on this scene.
pub fn curves(
    scene: &Scene,
    described: &[Arc<Described>],
    count: usize,
    p: &Progress,
) -> Result<Vec<(String, DescriptorReport)>, String> {
    if scene.gt.is_none() {
        return Err(format!(
            "`{}` has no ground truth: curves need it",
            scene.name
        ));
    }
    p.set(0.1, "sampling triplets and scoring");
    let maps: Vec<(&str, &FeatureMap, &FeatureMap)> = described
        .iter()
        .map(|d| (d.name.as_str(), d.first.as_ref(), d.second.as_ref()))
        .collect();
    let mut config = DescriptorEvalConfig::default();
    config.triplets.count = count;
    let out = evaluate_feature_maps(scene, &maps, &config);
    p.set(1.0, "done");
    Ok(out)
}

/// The GT correspondence of first-image pixel `(x, y)`: disparity (stereo) or flow.
pub fn gt_at(scene: &Scene, x: usize, y: usize) -> Option<Vec<f32>> {
    let gt = scene.gt.as_ref()?;
    if x >= gt.width() || y >= gt.height() {
        return None;
    }
    let v = gt.pixel(x, y).to_vec();
    v.iter().all(|a| a.is_finite()).then_some(v)
}

/// The scene's ground truth in colour, the same in the window, the headless report and Rerun:
/// Turbo over the scene's disparity range (stereo) or the flow colour wheel.
pub fn colorize_ground_truth(scene: &Scene) -> Option<Image<u8>> {
    let gt = scene.gt.as_ref()?;
    Some(match scene.task {
        sdc_engine::scene::Task::Flow => viz::colorize_flow(gt, None),
        _ => viz::colorize_disparity(
            gt,
            viz::Range::Fixed {
                min: 0.0,
                max: sdc_engine::eval::stereo::default_max_disp(scene) as f32,
            },
        ),
    })
}

/// The warning for a learned descriptor running untrained weights (`weights` as the engine
/// describes them), printed once per descriptor.
pub fn warn_if_untrained(name: &str, weights: Option<&str>) {
    if let Some(w) = weights.filter(|w| w.starts_with("untrained")) {
        eprintln!(
            "warning: {name} has {w} weights; pass --weights for a trained network (`sdc train \
             --preset {name}` writes them)"
        );
    }
}
