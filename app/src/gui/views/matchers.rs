//! The matcher grid (maps, error maps, metrics) and the fixed / broken difference of two results.

use std::collections::BTreeSet;

use egui::{RichText, Ui};
use sdc_engine::eval::analysis;
use sdc_engine::eval::metrics::ErrorMetrics;
use sdc_engine::image::Image;
use sdc_engine::scene::{Scene, Task};

use super::{ViewCx, ViewUi};
use crate::gui::theme::descriptor_colour;
use crate::gui::widgets::{image_view_ui, table_ui};
use crate::gui::MatchKey;
use crate::table::fmt_opt;

/// The matcher view's own state: the two results compared, and their difference map.
#[derive(Debug, Default)]
pub(crate) struct MatchersView {
    /// ELAS' cell beside its disparity shows its support points instead of the error map.
    show_support: bool,
    diff: (Option<MatchKey>, Option<MatchKey>),
    diff_cache: Option<(MatchKey, MatchKey, Image<u8>, analysis::DifferenceCounts)>,
}

impl ViewUi for MatchersView {
    fn ui(&mut self, ui: &mut Ui, cx: &mut ViewCx<'_>) {
        let scene = cx.scene.clone();
        let matched = cx.state.matched();
        if matched.is_empty() {
            ui.label("No matcher run yet: tick descriptors and matchers and press Compute.");
            return;
        }
        let ctx = ui.ctx().clone();
        if matched.values().any(|r| r.support.is_some()) {
            ui.checkbox(
                &mut self.show_support,
                "ELAS: show its support points (green right, red > 3 px off, yellow no GT) \
                 instead of the error map",
            );
        }
        let show_support = self.show_support;
        let descs: Vec<String> = matched
            .keys()
            .map(|k| k.0.clone())
            .collect::<BTreeSet<_>>()
            .into_iter()
            .collect();
        let ms: Vec<String> = matched
            .keys()
            .map(|k| k.1.clone())
            .collect::<BTreeSet<_>>()
            .into_iter()
            .collect();
        let cell_w = ((ui.available_width() - 120.0) / (ms.len() * 2).max(1) as f32 - 8.0)
            .clamp(64.0, 420.0);
        let size = (scene.width(), scene.height());
        egui::Grid::new("matcher-grid")
            .spacing([8.0, 8.0])
            .show(ui, |ui| {
                ui.label("");
                for m in &ms {
                    let what = if scene.task == Task::Flow {
                        "interpolated flow"
                    } else {
                        "disparity"
                    };
                    ui.strong(format!("{m}: {what}"));
                    let support = show_support
                        && matched
                            .iter()
                            .any(|(k, r)| &k.1 == m && r.support.is_some());
                    ui.strong(if support {
                        format!("{m}: support points")
                    } else {
                        format!("{m}: error")
                    });
                }
                ui.end_row();
                for d in &descs {
                    ui.colored_label(descriptor_colour(d), RichText::new(d).strong());
                    for m in &ms {
                        let key = (d.clone(), m.clone());
                        match matched.get(&key).cloned() {
                            Some(r) => {
                                let t = cx
                                    .textures
                                    .get(&ctx, &format!("disp:{d}:{m}"), || r.colour.clone());
                                ui.vertical(|ui| {
                                    let v = image_view_ui(
                                        ui,
                                        &t,
                                        size,
                                        cell_w,
                                        cx.xform,
                                        &format!(
                                            "{d} {m} {}",
                                            if scene.task == Task::Flow {
                                                "flow"
                                            } else {
                                                "disparity"
                                            }
                                        ),
                                    );
                                    v.response
                                        .on_hover_text(metrics_line(r.regions.all.as_ref()));
                                    ui.label(metrics_line(r.regions.all.as_ref()));
                                    for (stage, reg) in &r.stages {
                                        ui.label(
                                            RichText::new(format!(
                                                "{stage}: {}",
                                                metrics_line(reg.all.as_ref())
                                            ))
                                            .small(),
                                        );
                                    }
                                });
                                // The second cell: ELAS' support points or the error map,
                                // top-aligned like the disparity cell beside it.
                                let second = match (&r.support, &r.error) {
                                    (Some((overlay, counts)), _) if show_support => Some((
                                        "support",
                                        "support points",
                                        overlay,
                                        Some(support_line(counts)),
                                    )),
                                    (_, Some(e)) => Some(("err", "error", e, None)),
                                    (_, None) => None,
                                };
                                match second {
                                    Some((key, what, img, caption)) => {
                                        let t = cx.textures.get(
                                            &ctx,
                                            &format!("{key}:{d}:{m}"),
                                            || img.clone(),
                                        );
                                        ui.vertical(|ui| {
                                            image_view_ui(
                                                ui,
                                                &t,
                                                size,
                                                cell_w,
                                                cx.xform,
                                                &format!("{d} {m} {what}"),
                                            );
                                            if let Some(c) = caption {
                                                ui.label(c);
                                            }
                                        });
                                    }
                                    None => {
                                        ui.label("no GT");
                                    }
                                }
                            }
                            None => {
                                ui.label("…");
                                ui.label("");
                            }
                        }
                    }
                    ui.end_row();
                }
            });
        ui.separator();
        ui.strong("Metrics (3 px threshold)");
        table_ui(ui, "metrics-table", &crate::table::metrics_table(matched));
        if scene.gt.is_some() && matched.len() >= 2 {
            self.difference_ui(ui, cx, &scene);
        }
    }
}

impl MatchersView {
    fn difference_ui(&mut self, ui: &mut Ui, cx: &mut ViewCx<'_>, scene: &Scene) {
        let matched = cx.state.matched();
        ui.separator();
        ui.strong("Difference: where B fixed (green) or broke (red) pixels of A");
        let keys: Vec<MatchKey> = matched.keys().cloned().collect();
        if self.diff.0.is_none() {
            self.diff.0 = keys.first().cloned();
        }
        if self.diff.1.is_none() {
            self.diff.1 = keys.get(1).cloned();
        }
        ui.horizontal(|ui| {
            for (label, slot) in [("A", &mut self.diff.0), ("B", &mut self.diff.1)] {
                let text = slot
                    .as_ref()
                    .map(|k| format!("{} + {}", k.0, k.1))
                    .unwrap_or_default();
                egui::ComboBox::from_label(label)
                    .selected_text(text)
                    .show_ui(ui, |ui| {
                        for k in &keys {
                            ui.selectable_value(
                                slot,
                                Some(k.clone()),
                                format!("{} + {}", k.0, k.1),
                            );
                        }
                    });
            }
        });
        let (Some(a), Some(b)) = (self.diff.0.clone(), self.diff.1.clone()) else {
            return;
        };
        let (Some(ra), Some(rb), Some(gt)) = (matched.get(&a), matched.get(&b), scene.gt.as_ref())
        else {
            return;
        };
        let fresh = !matches!(&self.diff_cache, Some((ca, cb, _, _)) if *ca == a && *cb == b);
        if fresh {
            let (img, counts) =
                analysis::difference_map(&ra.map, &rb.map, gt, scene.valid.as_ref(), 3.0);
            self.diff_cache = Some((a.clone(), b.clone(), img, counts));
        }
        let Some((_, _, img, counts)) = self.diff_cache.clone() else {
            return;
        };
        ui.label(format!(
            "B fixed {} px, broke {} px; both right {}, both wrong {}",
            counts.fixed, counts.broken, counts.both_good, counts.both_bad
        ));
        let ctx = ui.ctx().clone();
        let version = format!("{}+{} {}+{}", a.0, a.1, b.0, b.1);
        let t = cx.textures.slot(&ctx, "diff", &version, || img);
        let w = (ui.available_width() / 2.0).max(64.0);
        image_view_ui(
            ui,
            &t,
            (scene.width(), scene.height()),
            w,
            cx.xform,
            "difference",
        );
    }
}

fn metrics_line(m: Option<&ErrorMetrics>) -> String {
    match m {
        Some(m) => format!(
            "bad3 {} % · EPE {} · density {:.1} %",
            fmt_opt(Some(m.bad_all), 2),
            fmt_opt(m.epe, 2),
            m.density
        ),
        None => "no ground truth".into(),
    }
}

fn support_line(c: &sdc_engine::eval::analysis::SupportCounts) -> String {
    match c.wrong_percent() {
        Some(p) => format!(
            "{} support points · {p:.1} % of {} with GT > 3 px off",
            c.points, c.with_gt
        ),
        None => format!("{} support points (no GT)", c.points),
    }
}
