//! End-to-end evaluation of a descriptor + matcher on a scene: describe both images, match,
//! compare with the ground truth. Produces the serde report that `sdc eval --json` prints.

use std::time::Instant;

use crate::descriptor::{Descriptor, FeatureMap};
use crate::eval::metrics::{self, RegionMetrics, DEFAULT_THRESHOLD_PX};
use crate::eval::EvalError;
use crate::image::Image;
use crate::matching::{sgm_stereo, wta_stereo, MatchError, SgmConfig, WtaConfig};
use crate::registry::StereoMatcher;
use crate::scene::{Scene, Task};

/// Disparity search range used when none is given: the scene's own `max_disp` (scene TOML);
/// else, with GT, the largest GT disparity rounded up so that `0 ..= max_disp` holds a multiple
/// of 16 disparities (OpenCV's `numDisparities` rule, and no padding lanes in SGM's volumes);
/// else the dataset's hint (`ndisp`); else 64. Always below the image width.
pub fn default_max_disp(scene: &Scene) -> usize {
    if let Some(n) = scene.max_disp {
        return n.min(scene.width().saturating_sub(1)).max(1);
    }
    if let Some(gt) = &scene.gt {
        // Only values a pixel can have (loaded scenes have the others invalidated already);
        // saturating arithmetic, so no value can wrap the range around.
        let w = scene.width() as f32;
        let max = gt
            .as_slice()
            .iter()
            .copied()
            .filter(|v| v.is_finite() && *v >= 0.0 && *v < w)
            .fold(0.0f32, f32::max);
        if max > 0.0 {
            let n = (max.floor() as usize)
                .saturating_add(1)
                .div_ceil(16)
                .saturating_mul(16)
                - 1;
            return n.min(scene.width().saturating_sub(1)).max(1);
        }
    }
    scene
        .max_disp_hint
        .unwrap_or(64)
        .min(scene.width().saturating_sub(1))
        .max(1)
}

/// Parameters of a stereo evaluation.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StereoEvalConfig {
    /// Largest disparity searched; `None`: [`default_max_disp`].
    pub max_disp: Option<usize>,
    /// Outlier threshold in pixels (default 3).
    pub threshold: f32,
    /// SGM's penalties and ELAS's preset (default: the reference implementations').
    pub matchers: MatcherSettings,
}

impl Default for StereoEvalConfig {
    fn default() -> Self {
        Self {
            max_disp: None,
            threshold: DEFAULT_THRESHOLD_PX,
            matchers: MatcherSettings::default(),
        }
    }
}

/// Wall-clock seconds per stage.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StageSeconds {
    pub describe: f64,
    #[serde(rename = "match")]
    pub matching: f64,
}

/// What `sdc eval --task stereo --json` prints. Top-level metrics are over all GT pixels;
/// `regions` splits them into noc / occ where an occlusion mask exists.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StereoReport {
    pub task: Task,
    pub scene: String,
    pub descriptor: String,
    /// Weights of a learned descriptor (path, or "untrained …").
    #[serde(skip_serializing_if = "Option::is_none")]
    pub weights: Option<String>,
    pub matcher: String,
    pub width: usize,
    pub height: usize,
    pub max_disp: usize,
    pub epe: Option<f64>,
    pub bad3: Option<f64>,
    pub bad3_all: Option<f64>,
    pub density: Option<f64>,
    pub kitti_outliers: Option<f64>,
    pub evaluated_pixels: usize,
    pub threshold: f32,
    pub regions: RegionMetrics,
    pub seconds: StageSeconds,
    /// The metrics per bin of texture, distance to a GT discontinuity and GT magnitude
    /// ([`crate::eval::breakdown`]; `sdc eval --breakdown`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub breakdown: Option<Vec<crate::eval::breakdown::Breakdown>>,
}

/// A stereo run: the report and the disparity map (NaN = no estimate).
#[derive(Debug, Clone)]
pub struct StereoRun {
    pub report: StereoReport,
    pub disparity: Image<f32>,
}

impl StereoRun {
    /// Adds the breakdown of the disparity by `classes` (the scene's:
    /// [`crate::eval::breakdown::PixelClasses::of_scene`]).
    pub fn add_breakdown(
        &mut self,
        scene: &Scene,
        classes: &crate::eval::breakdown::PixelClasses,
    ) -> Result<(), EvalError> {
        self.report.breakdown =
            classes.of_estimate(scene, &self.disparity, self.report.threshold)?;
        Ok(())
    }
}

/// What `matcher` needs of the images besides their features: for ELAS, libelas' texture of
/// the left and right image (its texture tests read the images, whatever the descriptor);
/// `None` for the other matchers.
pub fn stereo_texture(
    matcher: StereoMatcher,
    left: &Image<f32>,
    right: &Image<f32>,
) -> Option<[Image<f32>; 2]> {
    (matcher == StereoMatcher::Elas).then(|| {
        [
            crate::descriptor::sobel::texture(left),
            crate::descriptor::sobel::texture(right),
        ]
    })
}

/// ELAS parameter sets of libelas.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ElasPreset {
    /// libelas' MIDDLEBURY setting (the paper's; the default).
    #[default]
    Middlebury,
    /// libelas' ROBOTICS setting (KITTI-like driving scenes).
    Robotics,
}

impl ElasPreset {
    pub const NAMES: &'static str = "middlebury, robotics";

    pub fn from_name(name: &str) -> Result<Self, EvalError> {
        match name {
            "middlebury" => Ok(Self::Middlebury),
            "robotics" => Ok(Self::Robotics),
            other => Err(EvalError::Unsupported(format!(
                "unknown ELAS preset `{other}` ({})",
                Self::NAMES
            ))),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Middlebury => "middlebury",
            Self::Robotics => "robotics",
        }
    }

    /// The libelas parameters of this preset.
    pub fn config(self) -> crate::matching::ElasConfig {
        match self {
            Self::Middlebury => crate::matching::ElasConfig::middlebury(),
            Self::Robotics => crate::matching::ElasConfig::robotics(),
        }
    }
}

/// The stereo matchers' settings a front end may change; the defaults are the reference
/// implementations' (SGM's P1 10 / P2 120 of [`SgmConfig`], ELAS's MIDDLEBURY).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MatcherSettings {
    /// SGM's penalty for disparity steps of 1 (`None`: [`SgmConfig`]'s default).
    pub sgm_p1: Option<u16>,
    /// SGM's penalty for larger steps (`None`: [`SgmConfig`]'s default).
    pub sgm_p2: Option<u16>,
    pub elas_preset: ElasPreset,
}

impl MatcherSettings {
    /// SGM's configuration at `max_disp` with these penalties.
    pub fn sgm(&self, max_disp: usize) -> SgmConfig {
        let d = SgmConfig::default();
        SgmConfig {
            max_disp,
            p1: self.sgm_p1.unwrap_or(d.p1),
            p2: self.sgm_p2.unwrap_or(d.p2),
            ..d
        }
    }

    /// Refuses penalties SGM cannot use: P1 must not exceed P2 (a step of 1 costing more
    /// than a jump would prefer jumps), and P2 must be positive.
    pub fn validate(&self) -> Result<(), EvalError> {
        let c = self.sgm(1);
        if c.p2 == 0 || c.p1 > c.p2 {
            return Err(MatchError::InvalidParameter {
                name: "sgm_p1/sgm_p2",
                message: format!("P1 {} and P2 {}: need 0 <= P1 <= P2 and P2 > 0", c.p1, c.p2),
            }
            .into());
        }
        Ok(())
    }
}

/// Runs `matcher` on two feature maps of the same descriptor (disparities `0 ..= max_disp`).
/// `texture`: [`stereo_texture`] of the two images (without it, ELAS skips its texture tests
/// unless the maps are its own Sobel descriptor).
pub fn match_stereo(
    left: &FeatureMap,
    right: &FeatureMap,
    texture: Option<&[Image<f32>; 2]>,
    matcher: StereoMatcher,
    max_disp: usize,
    settings: &MatcherSettings,
) -> Result<Image<f32>, EvalError> {
    Ok(match_stereo_full(left, right, texture, matcher, max_disp, settings)?.disparity)
}

/// A stereo matcher's result with what it found on the way.
#[derive(Debug, Clone)]
pub struct StereoMatch {
    /// NaN = no estimate.
    pub disparity: Image<f32>,
    /// ELAS: its support points (left-image pixels with their disparity); empty otherwise.
    pub support: Vec<crate::matching::elas::SupportPoint>,
}

/// [`match_stereo`] that also returns ELAS' support points.
pub fn match_stereo_full(
    left: &FeatureMap,
    right: &FeatureMap,
    texture: Option<&[Image<f32>; 2]>,
    matcher: StereoMatcher,
    max_disp: usize,
    settings: &MatcherSettings,
) -> Result<StereoMatch, EvalError> {
    settings.validate()?;
    // One range rule for every matcher, checked before any of them allocates.
    let w = left.width();
    if max_disp >= w {
        return Err(MatchError::InvalidParameter {
            name: "max_disp",
            message: format!("{max_disp} must be below the image width {w}"),
        }
        .into());
    }
    // WTA and ELAS hold a few maps of the image's size (and WTA a row of costs per thread);
    // SGM checks its own plan. Measured for ELAS: 270 MB peak on 1282x1110 (190 B/px).
    let per_pixel = match matcher {
        StereoMatcher::Wta => Some(16),
        StereoMatcher::Elas => Some(256),
        StereoMatcher::Sgm => None,
    };
    if let Some(per_pixel) = per_pixel {
        let h = left.height();
        let rows = crate::budget::bytes_of(&[rayon::current_num_threads(), w, max_disp + 1, 4]);
        let needed = crate::budget::bytes_of(&[w, h, per_pixel]).saturating_add(rows);
        crate::budget::check(
            &format!(
                "{} on {w}x{h} at {} disparities",
                matcher.name(),
                max_disp + 1
            ),
            needed,
            None,
            "downscale the images or raise --memory-budget",
        )
        .map_err(|e| MatchError::InvalidParameter {
            name: "max_disp",
            message: e.to_string(),
        })?;
    }
    let only = |disparity| StereoMatch {
        disparity,
        support: Vec::new(),
    };
    Ok(match matcher {
        StereoMatcher::Wta => only(wta_stereo(
            left,
            right,
            &WtaConfig::default().with_max_disp(max_disp),
        )?),
        StereoMatcher::Sgm => only(sgm_stereo(left, right, &settings.sgm(max_disp))?),
        StereoMatcher::Elas => {
            let out = crate::matching::elas_stereo_textured(
                left,
                right,
                texture.map(|[l, r]| [l, r]),
                &crate::matching::ElasConfig {
                    disp_max: max_disp,
                    ..settings.elas_preset.config()
                },
            )?;
            StereoMatch {
                disparity: out.disparity,
                support: out.support,
            }
        }
    })
}

/// Metrics of a disparity map or flow field against the scene's ground truth (all / noc /
/// occ, Sintel-style invalid pixels excluded); empty without ground truth.
pub fn gt_regions(
    scene: &Scene,
    disparity: &Image<f32>,
    threshold: f32,
) -> Result<RegionMetrics, EvalError> {
    Ok(match &scene.gt {
        Some(gt) => metrics::evaluate(
            disparity,
            gt,
            scene.valid.as_ref(),
            scene.noc.as_ref(),
            threshold,
        )?,
        None => RegionMetrics {
            all: None,
            noc: None,
            occ: None,
        },
    })
}

fn check_stereo(scene: &Scene) -> Result<(), EvalError> {
    if scene.task != Task::Stereo {
        return Err(EvalError::Unsupported(format!(
            "scene `{}` is a {} scene, not stereo",
            scene.name, scene.task
        )));
    }
    Ok(())
}

/// Describes both images, matches and evaluates.
pub fn evaluate_stereo(
    scene: &Scene,
    descriptor: &dyn Descriptor,
    matcher: StereoMatcher,
    config: &StereoEvalConfig,
) -> Result<StereoRun, EvalError> {
    check_stereo(scene)?;
    let t0 = Instant::now();
    let fl = descriptor.describe(&scene.first)?;
    let fr = descriptor.describe(&scene.second)?;
    let describe = t0.elapsed().as_secs_f64();
    evaluate_stereo_features(
        scene,
        descriptor.name(),
        [&fl, &fr],
        describe,
        matcher,
        config,
    )
}

/// [`evaluate_stereo`] on feature maps computed already (e.g. read with
/// [`crate::descriptor::read_feature_map`]), reported under `descriptor`; `describe`: the
/// seconds they took, if known. The maps must have the scene's size.
pub fn evaluate_stereo_features(
    scene: &Scene,
    descriptor: &str,
    [fl, fr]: [&FeatureMap; 2],
    describe: f64,
    matcher: StereoMatcher,
    config: &StereoEvalConfig,
) -> Result<StereoRun, EvalError> {
    check_stereo(scene)?;
    let (w, h) = scene.first.size();
    if (fl.width(), fl.height()) != (w, h) {
        return Err(EvalError::Unsupported(format!(
            "feature maps of {}x{} for images of {w}x{h}",
            fl.width(),
            fl.height()
        )));
    }
    let max_disp = config.max_disp.unwrap_or_else(|| default_max_disp(scene));
    let t1 = Instant::now();
    let texture = stereo_texture(matcher, &scene.first, &scene.second);
    let disparity = match_stereo(
        fl,
        fr,
        texture.as_ref(),
        matcher,
        max_disp,
        &config.matchers,
    )?;
    let matching = t1.elapsed().as_secs_f64();
    let regions = gt_regions(scene, &disparity, config.threshold)?;
    let all = regions.all;
    Ok(StereoRun {
        report: StereoReport {
            task: Task::Stereo,
            scene: scene.name.clone(),
            descriptor: descriptor.to_string(),
            weights: None,
            matcher: matcher.name().to_string(),
            width: scene.width(),
            height: scene.height(),
            max_disp,
            epe: all.and_then(|m| m.epe),
            bad3: all.and_then(|m| m.bad),
            bad3_all: all.map(|m| m.bad_all),
            density: all.map(|m| m.density),
            kitti_outliers: all.and_then(|m| m.kitti_outliers),
            evaluated_pixels: all.map_or(0, |m| m.evaluated_pixels),
            threshold: config.threshold,
            regions,
            seconds: StageSeconds { describe, matching },
            breakdown: None,
        },
        disparity,
    })
}
