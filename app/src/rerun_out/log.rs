//! [`RerunLog`] on the rerun SDK (feature `rerun`).

use anyhow::{Context, Result};
use sdc_engine::image::Image;
use sdc_engine::scene::Scene;

use super::RerunTarget;
use crate::compute::{Described, Matched};

/// A recording stream with our entity layout.
#[derive(Debug, Clone)]
pub struct RerunLog {
    rec: rerun::RecordingStream,
}

fn entity(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

fn rerun_image(img: &Image<u8>) -> rerun::Image {
    let res = [img.width() as u32, img.height() as u32];
    match img.channels() {
        1 => rerun::Image::from_l8(img.as_slice().to_vec(), res),
        _ => rerun::Image::from_rgb24(
            img.as_slice()
                .chunks_exact(img.channels())
                .flat_map(|p| [p[0], p[1.min(p.len() - 1)], p[2.min(p.len() - 1)]])
                .collect::<Vec<u8>>(),
            res,
        ),
    }
}

impl RerunLog {
    /// Opens a recording named `app_id` going to `target`.
    pub fn open(app_id: &'static str, target: &RerunTarget) -> Result<Self> {
        let b = rerun::RecordingStreamBuilder::new(app_id);
        let rec = match target {
            RerunTarget::Spawn => b.spawn().context(
                "spawning the Rerun viewer (is `rerun` on the PATH? pip install rerun-sdk==0.36.3)",
            )?,
            RerunTarget::Save(p) => b
                .save(p)
                .with_context(|| format!("{}: cannot create the recording", p.display()))?,
            RerunTarget::Connect(url) => b
                .connect_grpc_opts(url.clone())
                .with_context(|| format!("connecting to the Rerun viewer at {url}"))?,
        };
        Ok(Self { rec })
    }

    /// Writes out everything logged so far.
    pub fn flush(&self) {
        let _ = self.rec.flush_blocking();
    }

    fn log(&self, path: &str, what: &impl rerun::AsComponents) {
        // Logging never stops the explorer; a broken sink is reported by rerun itself.
        let _ = self.rec.log(path, what);
    }

    /// The input pair and its ground truth.
    pub fn scene(&self, scene: &Scene) {
        let to_u8 = |i: &Image<f32>| i.map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8);
        self.log("scene/first", &rerun_image(&to_u8(&scene.first)));
        self.log("scene/second", &rerun_image(&to_u8(&scene.second)));
        if let Some(img) = crate::compute::colorize_ground_truth(scene) {
            self.log("scene/ground_truth", &rerun_image(&img));
        }
        self.log(
            "scene/info",
            &rerun::TextDocument::from_markdown(format!(
                "**{}** — {}, {}×{}",
                scene.name,
                scene.task,
                scene.width(),
                scene.height()
            )),
        );
    }

    /// A descriptor's PCA views and its describe time.
    pub fn described(&self, d: &Described) {
        let n = entity(&d.name);
        self.log(&format!("features/{n}/first_pca"), &rerun_image(&d.pca[0]));
        self.log(&format!("features/{n}/second_pca"), &rerun_image(&d.pca[1]));
        self.log(
            &format!("metrics/{n}/describe_seconds"),
            &rerun::Scalars::single(d.seconds),
        );
    }

    /// A matcher's maps and metrics.
    pub fn matched(&self, m: &Matched) {
        let base = format!("matchers/{}/{}", entity(&m.descriptor), entity(&m.matcher));
        self.log(&format!("{base}/disparity"), &rerun_image(&m.colour));
        if let Some(e) = &m.error {
            self.log(&format!("{base}/error"), &rerun_image(e));
        }
        if let Some((overlay, counts)) = &m.support {
            self.log(&format!("{base}/support"), &rerun_image(overlay));
            if let Some(p) = counts.wrong_percent() {
                self.log(
                    &format!("{base}/support_wrong_percent"),
                    &rerun::Scalars::single(p),
                );
            }
        }
        if let Some(all) = &m.regions.all {
            self.log(
                &format!("{base}/bad3_all"),
                &rerun::Scalars::single(all.bad_all),
            );
            if let Some(epe) = all.epe {
                self.log(&format!("{base}/epe"), &rerun::Scalars::single(epe));
            }
            self.log(
                &format!("{base}/density"),
                &rerun::Scalars::single(all.density),
            );
        }
        // bad3 % per bin of each breakdown criterion (bins without pixels as 0).
        for b in m.breakdown.iter().flatten() {
            let values: Vec<f64> = b
                .bins
                .iter()
                .map(|bin| bin.metrics.map_or(0.0, |m| m.bad_all))
                .collect();
            self.log(
                &format!("{base}/breakdown/{}", b.criterion.name()),
                &rerun::BarChart::new(values),
            );
        }
    }

    /// The last stage of a SceneFlowFields run: D1, D2 and flow with their error maps, and the
    /// SF outliers of every stage.
    pub fn scene_flow(&self, sf: &crate::compute::SceneFlowResult) {
        let base = format!("sceneflow/{}", entity(&sf.descriptor));
        if let Some(last) = sf.stages.last() {
            for (i, c) in crate::compute::SCENE_FLOW_COMPONENTS.iter().enumerate() {
                self.log(&format!("{base}/{c}"), &rerun_image(&last.colour[i]));
                if let Some(e) = &last.error[i] {
                    self.log(&format!("{base}/{c}_error"), &rerun_image(e));
                }
            }
        }
        let st = &sf.report.stages;
        for (name, stage) in st.named() {
            if let Some(o) = stage.and_then(|s| s.all.sf) {
                self.log(
                    &format!("{base}/{name}/sf_outliers"),
                    &rerun::Scalars::single(o.outliers),
                );
            }
        }
    }

    /// The cost curve of one pixel for one descriptor (bar chart over disparities).
    pub fn cost_curve(&self, descriptor: &str, pixel: (usize, usize), costs: &[f32]) {
        let values: Vec<f32> = costs
            .iter()
            .map(|c| if c.is_finite() { *c } else { 0.0 })
            .collect();
        self.log(
            &format!("costs/{}", entity(descriptor)),
            &rerun::BarChart::new(values),
        );
        self.log(
            "costs/pixel",
            &rerun::TextDocument::new(format!("pixel ({}, {})", pixel.0, pixel.1)),
        );
    }

    /// A training step's scalars on the `step` timeline.
    pub fn train_step(&self, step: usize, values: &[(&str, f64)]) {
        self.rec.set_time_sequence("step", step as i64);
        for (k, v) in values {
            if v.is_finite() {
                self.log(&format!("train/{}", entity(k)), &rerun::Scalars::single(*v));
            }
        }
    }
}
