//! Scene-flow evaluation with the KITTI 2015 definitions, stage by stage (the SFF paper's and
//! the SDC paper's Table 5): a D1, D2 or Fl estimate is an outlier when it is off by more than
//! 3 px *and* by more than 5 % of the ground truth's magnitude; a pixel is an SF outlier when
//! any of its three is. Outliers are counted over the pixels that have both an estimate and
//! ground truth; the density says how many of the GT pixels have an estimate. A component
//! without ground truth (KITTI 2012 has no D2) is `null`, not guessed — and so is SF then.

use std::time::Instant;

use crate::descriptor::Descriptor;
use crate::eval::flow::describe_pyramid;
use crate::eval::EvalError;
use crate::image::{Image, Mask};
use crate::matching::ego_motion::RigidMotion;
use crate::matching::sff::{scene_flow_fields, QuadPyramids, SffConfig, SffOutput};
use crate::scene::{Quadruplet, SceneFlowGt};

/// The descriptor SceneFlowFields was published with (SIFTFlow's dense SIFT), which the
/// paper's Table 5 compares SDC against.
pub const SFF_ORIGINAL_DESCRIPTOR: crate::registry::DescriptorKind =
    crate::registry::DescriptorKind::Sift;

/// KITTI's outlier thresholds: absolute (px) and relative.
pub const OUTLIER_PX: f64 = 3.0;
pub const OUTLIER_RELATIVE: f64 = 0.05;

/// Outliers and end-point error of one component.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ComponentMetrics {
    /// % of the evaluated pixels that are outliers.
    pub outliers: f64,
    /// Mean absolute (disparity) or end-point (flow) error in pixels.
    pub epe: f64,
    /// Pixels with an estimate and ground truth.
    pub pixels: usize,
}

/// The metrics of one stage in one region.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StageMetrics {
    pub d1: Option<ComponentMetrics>,
    pub d2: Option<ComponentMetrics>,
    pub fl: Option<ComponentMetrics>,
    /// SF outliers (`epe` is the mean of the three components' errors in pixels).
    pub sf: Option<ComponentMetrics>,
    /// % of the pixels with every available GT component that have a full estimate.
    pub density: Option<f64>,
}

/// One stage: all pixels, and the non-occluded ones where the dataset marks occlusion.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SceneFlowStage {
    #[serde(flatten)]
    pub all: StageMetrics,
    pub noc: Option<StageMetrics>,
}

impl SceneFlowStage {
    /// One line: `D1 1.23 % · D2 … · Fl … · SF … · density 54.4 %` (`–` where null).
    pub fn summary(&self) -> String {
        let pct = |c: Option<ComponentMetrics>| {
            c.map_or_else(|| "–".into(), |c| format!("{:.2} %", c.outliers))
        };
        format!(
            "D1 {} · D2 {} · Fl {} · SF {} · density {}",
            pct(self.all.d1),
            pct(self.all.d2),
            pct(self.all.fl),
            pct(self.all.sf),
            self.all
                .density
                .map_or_else(|| "–".into(), |d| format!("{d:.1} %"))
        )
    }
}

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SceneFlowStages {
    pub matching: SceneFlowStage,
    pub filtered: SceneFlowStage,
    pub interpolated: SceneFlowStage,
    /// `None` when the refinement was skipped (see `ego_skipped`).
    pub ego_refined: Option<SceneFlowStage>,
}

impl SceneFlowStages {
    /// The stages by name, in order (`None`: the refinement was skipped).
    pub fn named(&self) -> [(&'static str, Option<&SceneFlowStage>); 4] {
        [
            ("matching", Some(&self.matching)),
            ("filtered", Some(&self.filtered)),
            ("interpolated", Some(&self.interpolated)),
            ("ego_refined", self.ego_refined.as_ref()),
        ]
    }
}

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SceneFlowSeconds {
    pub describe: f64,
    pub matching: f64,
    pub filtering: f64,
    pub interpolation: f64,
    pub ego_motion: f64,
}

/// The estimated ego-motion, in words a user can check.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EgoReport {
    pub rotation_degrees: f64,
    pub translation: [f64; 3],
    /// Matches agreeing with it, of those offered.
    pub inliers: usize,
    pub correspondences: usize,
    pub motion: RigidMotion,
}

/// What `sdc eval --task sceneflow --json` prints.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SceneFlowReport {
    /// Always `"sceneflow"`.
    pub task: String,
    pub scene: String,
    pub descriptor: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub weights: Option<String>,
    pub matcher: String,
    pub width: usize,
    pub height: usize,
    pub stages: SceneFlowStages,
    pub ego_motion: Option<EgoReport>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ego_skipped: Option<String>,
    /// Matches interpolated.
    pub matches: usize,
    pub seconds: SceneFlowSeconds,
}

/// A run: the report and the stage fields.
#[derive(Debug, Clone)]
pub struct SceneFlowRun {
    pub report: SceneFlowReport,
    pub output: SffOutput,
}

/// The colour scales for showing a quadruplet's scene flow: the largest disparity and the
/// largest flow of the GT, else of `field` (a `(d1, d2, u, v)` estimate), at least 1.
pub fn colour_scales(q: &Quadruplet, field: &Image<f32>) -> (f32, f32) {
    let max_d = match &q.gt.d1 {
        Some(g) => crate::viz::max_finite(g),
        None => crate::viz::max_finite(&field.select_channels(0, 1)),
    };
    let radius = match &q.gt.flow {
        Some(g) => crate::viz::max_flow_radius(g),
        None => crate::viz::max_flow_radius(&field.select_channels(2, 2)),
    };
    (max_d.max(1.0), radius.max(1.0))
}

/// Describes the four images, runs SceneFlowFields and evaluates every stage.
pub fn evaluate_scene_flow(
    q: &Quadruplet,
    descriptor: &dyn Descriptor,
    config: &SffConfig,
) -> Result<SceneFlowRun, EvalError> {
    let t0 = Instant::now();
    let l = describe_pyramid(descriptor, &q.left, None)?;
    let r = describe_pyramid(descriptor, &q.right, None)?;
    let ln = describe_pyramid(descriptor, &q.left_next, None)?;
    let rn = describe_pyramid(descriptor, &q.right_next, None)?;
    let describe = t0.elapsed().as_secs_f64();
    let out = scene_flow_fields(
        QuadPyramids {
            left: &l,
            right: &r,
            left_next: &ln,
            right_next: &rn,
        },
        &q.left,
        q.calib.as_ref(),
        config,
    )?;
    let noc = noc_region(&q.gt, q.width(), q.height());
    let stage = |f: &Image<f32>| evaluate_stage(f, &q.gt, noc.as_ref());
    let stages = SceneFlowStages {
        matching: stage(&out.matching),
        filtered: stage(&out.filtered),
        interpolated: stage(&out.interpolated),
        ego_refined: out.ego_refined.as_ref().map(stage),
    };
    let ego_motion = out.ego.as_ref().map(|e| EgoReport {
        rotation_degrees: e.motion.angle_degrees(),
        translation: e.motion.translation,
        inliers: e.inliers.iter().filter(|&&i| i).count(),
        correspondences: e.inliers.len(),
        motion: e.motion,
    });
    Ok(SceneFlowRun {
        report: SceneFlowReport {
            task: "sceneflow".into(),
            scene: q.name.clone(),
            descriptor: descriptor.name().to_string(),
            weights: None,
            matcher: "sff".into(),
            width: q.width(),
            height: q.height(),
            stages,
            ego_motion,
            ego_skipped: out.ego_skipped.clone(),
            matches: out.matches,
            seconds: SceneFlowSeconds {
                describe,
                matching: out.seconds.matching,
                filtering: out.seconds.filtering,
                interpolation: out.seconds.interpolation,
                ego_motion: out.seconds.ego_motion,
            },
        },
        output: out,
    })
}

/// The non-occluded region of a quadruplet's GT: the intersection of the masks of the
/// components that have one (`None` without any).
pub fn noc_region(gt: &SceneFlowGt, w: usize, h: usize) -> Option<Mask> {
    let masks: Vec<&Mask> = [&gt.d1_noc, &gt.d2_noc, &gt.flow_noc]
        .into_iter()
        .flatten()
        .collect();
    (!masks.is_empty()).then(|| {
        let data = (0..w * h)
            .map(|i| masks.iter().all(|m| m.as_slice()[i]))
            .collect();
        Image::from_vec(w, h, 1, data).expect("size of the masks")
    })
}

/// A stage's metrics over all pixels and over `noc` ([`noc_region`]) when there is one.
pub fn evaluate_stage(field: &Image<f32>, gt: &SceneFlowGt, noc: Option<&Mask>) -> SceneFlowStage {
    SceneFlowStage {
        all: stage_metrics(field, gt, None),
        noc: noc.map(|m| stage_metrics(field, gt, Some(m))),
    }
}

fn outlier(err: f64, magnitude: f64) -> bool {
    err > OUTLIER_PX && err > OUTLIER_RELATIVE * magnitude
}

/// Metrics of a `(d1, d2, u, v)` field against `gt` over `region` (all pixels when `None`).
pub fn stage_metrics(field: &Image<f32>, gt: &SceneFlowGt, region: Option<&Mask>) -> StageMetrics {
    let (w, h) = field.size();
    #[derive(Default, Clone, Copy)]
    struct Acc {
        n: usize,
        bad: usize,
        err: f64,
    }
    impl Acc {
        fn add(&mut self, err: f64, bad: bool) {
            self.n += 1;
            self.bad += usize::from(bad);
            self.err += err;
        }
        fn done(self) -> ComponentMetrics {
            let n = self.n.max(1) as f64;
            ComponentMetrics {
                outliers: 100.0 * self.bad as f64 / n,
                epe: self.err / n,
                pixels: self.n,
            }
        }
    }
    let (mut d1, mut d2, mut fl, mut sf) = (
        Acc::default(),
        Acc::default(),
        Acc::default(),
        Acc::default(),
    );
    let (mut base, mut covered) = (0usize, 0usize);
    let has_gt = gt.d1.is_some() || gt.d2.is_some() || gt.flow.is_some();
    for y in 0..h {
        for x in 0..w {
            if region.is_some_and(|m| !m.get(x, y, 0)) {
                continue;
            }
            let f = field.pixel(x, y);
            let est = f.iter().all(|v| v.is_finite());
            let g1 = gt
                .d1
                .as_ref()
                .map(|g| g.get(x, y, 0))
                .filter(|v| v.is_finite());
            let g2 = gt
                .d2
                .as_ref()
                .map(|g| g.get(x, y, 0))
                .filter(|v| v.is_finite());
            let gf = gt
                .flow
                .as_ref()
                .map(|g| [g.get(x, y, 0), g.get(x, y, 1)])
                .filter(|v| v[0].is_finite() && v[1].is_finite());
            // Every available component has GT here: the base of density and SF.
            let complete = has_gt
                && (gt.d1.is_none() || g1.is_some())
                && (gt.d2.is_none() || g2.is_some())
                && (gt.flow.is_none() || gf.is_some());
            if complete {
                base += 1;
                covered += usize::from(est);
            }
            if !est {
                continue;
            }
            let e1 = g1.map(|g| {
                let e = f64::from((f[0] - g).abs());
                (e, outlier(e, f64::from(g.abs())))
            });
            let e2 = g2.map(|g| {
                let e = f64::from((f[1] - g).abs());
                (e, outlier(e, f64::from(g.abs())))
            });
            let ef = gf.map(|g| {
                let e = f64::from((f[2] - g[0]).hypot(f[3] - g[1]));
                (e, outlier(e, f64::from(g[0].hypot(g[1]))))
            });
            if let Some((e, b)) = e1 {
                d1.add(e, b);
            }
            if let Some((e, b)) = e2 {
                d2.add(e, b);
            }
            if let Some((e, b)) = ef {
                fl.add(e, b);
            }
            if let (Some(a), Some(b), Some(c)) = (e1, e2, ef) {
                sf.add((a.0 + b.0 + c.0) / 3.0, a.1 || b.1 || c.1);
            }
        }
    }
    let comp = |a: Acc, present: bool| present.then(|| a.done());
    StageMetrics {
        d1: comp(d1, gt.d1.is_some()),
        d2: comp(d2, gt.d2.is_some()),
        fl: comp(fl, gt.flow.is_some()),
        sf: comp(sf, gt.d1.is_some() && gt.d2.is_some() && gt.flow.is_some()),
        density: (base > 0).then(|| 100.0 * covered as f64 / base as f64),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kitti_outliers_need_both_thresholds_and_missing_gt_is_null(
    ) -> Result<(), crate::image::ImageError> {
        // GT: d1 = 50, flow (100, 0); no D2.
        let gt = SceneFlowGt {
            d1: Some(Image::filled(4, 1, 1, 50.0f32)?),
            flow: Some(Image::from_fn(
                4,
                1,
                2,
                |_, _, c| if c == 0 { 100.0 } else { 0.0 },
            )?),
            ..SceneFlowGt::default()
        };
        // Pixel 0: d1 off by 2 (inlier), flow off by 4 px = 4 % (inlier: > 3 px but < 5 %).
        // Pixel 1: d1 off by 4 = 8 % (outlier), flow exact. Pixel 2: flow off by 6 (outlier).
        // Pixel 3: no estimate.
        let rows = [
            [52.0, 0.0, 104.0, 0.0],
            [54.0, 0.0, 100.0, 0.0],
            [50.0, 0.0, 106.0, 0.0],
            [f32::NAN; 4],
        ];
        let field = Image::from_fn(4, 1, 4, |x, _, c| rows[x][c])?;
        let m = stage_metrics(&field, &gt, None);
        let d1 = m.d1.expect("d1");
        assert_eq!(d1.pixels, 3);
        assert!((d1.outliers - 100.0 / 3.0).abs() < 1e-9);
        assert!((d1.epe - 2.0).abs() < 1e-9);
        let fl = m.fl.expect("fl");
        assert!((fl.outliers - 100.0 / 3.0).abs() < 1e-9);
        assert!(
            m.d2.is_none() && m.sf.is_none(),
            "no D2 GT: D2 and SF are null"
        );
        assert_eq!(m.density, Some(75.0));
        Ok(())
    }
}
