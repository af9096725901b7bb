//! End-to-end optical-flow evaluation: describe both images on a pyramid, match with CPM or
//! FlowFields++, interpolate, and measure every stage as the paper's Tables 3 and 4 do
//! (after matching, after filtering with the density of GT pixels covered, after
//! interpolation). Produces the report `sdc eval --task flow --json` prints.

use std::time::Instant;

use crate::descriptor::{Descriptor, FeatureMap};
use crate::eval::breakdown::PixelClasses;
use crate::eval::metrics::{RegionMetrics, DEFAULT_THRESHOLD_PX};
use crate::eval::EvalError;
use crate::image::Image;
use crate::matching::cpm::{CPM_PYRAMID_MIN, CPM_PYRAMID_RATIO};
use crate::matching::flow::{flow_to_matches, matches_to_blocks};
use crate::matching::{
    cpm, epic_interpolate, flowfields, gradient_edges, CpmConfig, EpicConfig, FeaturePyramid,
    FlowFieldsConfig, FlowMatch,
};
use crate::registry::FlowMatcher;
use crate::scene::{Scene, Task};

/// Parameters of a flow evaluation; each part has its own documented defaults.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FlowEvalConfig {
    /// Outlier threshold in pixels (default 3).
    pub threshold: f32,
    pub cpm: CpmConfig,
    pub ffpp: FlowFieldsConfig,
    pub epic: EpicConfig,
    /// FlowFields++'s filtered field is subsampled to one match per `interp_step²` block
    /// before interpolation (as dense as CPM's output). Default 3.
    pub interp_step: usize,
}

impl Default for FlowEvalConfig {
    fn default() -> Self {
        Self {
            threshold: DEFAULT_THRESHOLD_PX,
            cpm: CpmConfig::default(),
            ffpp: FlowFieldsConfig::default(),
            epic: EpicConfig::default(),
            interp_step: 3,
        }
    }
}

/// Metrics of one stage over all GT pixels; `regions` adds noc / occ where masks exist.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StageReport {
    pub epe: Option<f64>,
    /// % of estimated GT pixels over the threshold.
    pub bad3: Option<f64>,
    /// % of GT pixels that are outliers or have no estimate.
    pub bad3_all: Option<f64>,
    /// % of GT pixels with an estimate.
    pub density: Option<f64>,
    pub kitti_outliers: Option<f64>,
    pub evaluated_pixels: usize,
    /// Number of sparse matches where the stage is sparse.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub matches: Option<usize>,
    pub regions: RegionMetrics,
    /// The metrics per bin of texture, distance to a GT discontinuity and GT magnitude
    /// ([`crate::eval::breakdown`]; `sdc eval --breakdown`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub breakdown: Option<Vec<crate::eval::breakdown::Breakdown>>,
}

/// The stages of the paper's Tables 3 / 4.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FlowStages {
    /// CPM: its matches after its own forward-backward check, each covering its 3×3 block.
    /// FlowFields++: the dense forward field.
    pub matching: StageReport,
    /// FlowFields++ after the consistency check and outlier filtering; `null` for CPM (its
    /// check is part of matching).
    pub filtered: Option<StageReport>,
    /// After edge-preserving interpolation.
    pub interpolated: StageReport,
}

/// Wall-clock seconds per stage.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FlowSeconds {
    pub describe: f64,
    #[serde(rename = "match")]
    pub matching: f64,
    pub interpolate: f64,
}

/// What `sdc eval --task flow --json` prints.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FlowReport {
    pub task: Task,
    pub scene: String,
    pub descriptor: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub weights: Option<String>,
    pub matcher: String,
    pub width: usize,
    pub height: usize,
    pub threshold: f32,
    pub stages: FlowStages,
    pub seconds: FlowSeconds,
}

/// The flow images of each stage (2 channels, NaN = no estimate) and the sparse matches.
#[derive(Debug, Clone)]
pub struct FlowOutputs {
    pub matching: Image<f32>,
    pub filtered: Option<Image<f32>>,
    pub interpolated: Image<f32>,
    /// The matches that were interpolated.
    pub matches: Vec<FlowMatch>,
    /// Seconds of matching (incl. filtering) and of interpolation.
    pub seconds: (f64, f64),
}

/// A flow run: the report and the stage images.
#[derive(Debug, Clone)]
pub struct FlowRun {
    pub report: FlowReport,
    pub outputs: FlowOutputs,
}

/// Describes `image` on the pyramid the flow matchers use; `level0` reuses full-resolution
/// features already computed by the same descriptor.
pub fn describe_pyramid(
    descriptor: &dyn Descriptor,
    image: &Image<f32>,
    level0: Option<FeatureMap>,
) -> Result<FeaturePyramid, EvalError> {
    Ok(FeaturePyramid::describe(
        descriptor,
        image,
        CPM_PYRAMID_RATIO,
        CPM_PYRAMID_MIN,
        level0,
    )?)
}

/// Runs `matcher` and the interpolation on two pyramids; `first` is the first image (for
/// the edge map).
pub fn match_flow(
    p1: &FeaturePyramid,
    p2: &FeaturePyramid,
    first: &Image<f32>,
    matcher: FlowMatcher,
    config: &FlowEvalConfig,
) -> Result<FlowOutputs, EvalError> {
    let (w, h) = first.size();
    let t0 = Instant::now();
    let (matching, filtered, matches) = match matcher {
        FlowMatcher::Cpm => {
            let out = cpm(p1, p2, &config.cpm)?;
            let blocks = matches_to_blocks(&out.matches, w, h, config.cpm.step)?;
            (blocks, None, out.matches)
        }
        FlowMatcher::Ffpp => {
            let out = flowfields(p1, p2, &config.ffpp)?;
            let matches = flow_to_matches(&out.filtered, config.interp_step);
            (out.forward, Some(out.filtered), matches)
        }
    };
    let t_match = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let edges = gradient_edges(first);
    let interpolated = epic_interpolate(&matches, &edges, &config.epic)?;
    Ok(FlowOutputs {
        matching,
        filtered,
        interpolated,
        matches,
        seconds: (t_match, t1.elapsed().as_secs_f64()),
    })
}

fn stage(
    scene: &Scene,
    flow: &Image<f32>,
    threshold: f32,
    matches: Option<usize>,
) -> Result<StageReport, EvalError> {
    let regions = crate::eval::stereo::gt_regions(scene, flow, threshold)?;
    let all = regions.all;
    Ok(StageReport {
        epe: all.and_then(|m| m.epe),
        bad3: all.and_then(|m| m.bad),
        bad3_all: all.map(|m| m.bad_all),
        density: all.map(|m| m.density),
        kitti_outliers: all.and_then(|m| m.kitti_outliers),
        evaluated_pixels: all.map_or(0, |m| m.evaluated_pixels),
        matches,
        regions,
        breakdown: None,
    })
}

impl FlowRun {
    /// Adds every stage's breakdown by `classes` (the scene's: [`PixelClasses::of_scene`]).
    pub fn add_breakdown(
        &mut self,
        scene: &Scene,
        classes: &PixelClasses,
    ) -> Result<(), EvalError> {
        let t = self.report.threshold;
        let o = &self.outputs;
        let st = &mut self.report.stages;
        st.matching.breakdown = classes.of_estimate(scene, &o.matching, t)?;
        if let (Some(r), Some(f)) = (st.filtered.as_mut(), o.filtered.as_ref()) {
            r.breakdown = classes.of_estimate(scene, f, t)?;
        }
        st.interpolated.breakdown = classes.of_estimate(scene, &o.interpolated, t)?;
        Ok(())
    }
}

/// Describes, matches, interpolates and evaluates a flow scene.
pub fn evaluate_flow(
    scene: &Scene,
    descriptor: &dyn Descriptor,
    matcher: FlowMatcher,
    config: &FlowEvalConfig,
) -> Result<FlowRun, EvalError> {
    if scene.task != Task::Flow {
        return Err(EvalError::Unsupported(format!(
            "scene `{}` is a {} scene, not optical flow",
            scene.name, scene.task
        )));
    }
    let t0 = Instant::now();
    let p1 = describe_pyramid(descriptor, &scene.first, None)?;
    let p2 = describe_pyramid(descriptor, &scene.second, None)?;
    let describe = t0.elapsed().as_secs_f64();
    let outputs = match_flow(&p1, &p2, &scene.first, matcher, config)?;
    let sparse = (matcher == FlowMatcher::Cpm).then_some(outputs.matches.len());
    let stages = FlowStages {
        matching: stage(scene, &outputs.matching, config.threshold, sparse)?,
        filtered: match &outputs.filtered {
            Some(f) => Some(stage(scene, f, config.threshold, None)?),
            None => None,
        },
        interpolated: stage(scene, &outputs.interpolated, config.threshold, None)?,
    };
    Ok(FlowRun {
        report: FlowReport {
            task: Task::Flow,
            scene: scene.name.clone(),
            descriptor: descriptor.name().to_string(),
            weights: None,
            matcher: matcher.name().to_string(),
            width: scene.width(),
            height: scene.height(),
            threshold: config.threshold,
            stages,
            seconds: FlowSeconds {
                describe,
                matching: outputs.seconds.0,
                interpolate: outputs.seconds.1,
            },
        },
        outputs,
    })
}
