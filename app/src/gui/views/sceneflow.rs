//! Scene flow: SceneFlowFields per descriptor on a quadruplet — D1, D2 and the flow of a
//! chosen stage with their KITTI error maps, and the outliers of every stage.

use egui::{RichText, Ui};

use super::{ViewCx, ViewUi};
use crate::compute::SCENE_FLOW_COMPONENTS;
use crate::gui::theme::descriptor_colour;
use crate::gui::widgets::image_view_ui;
use crate::gui::Command;

/// The scene-flow view's own state: the stage shown.
#[derive(Debug, Default)]
pub(crate) struct SceneFlowView {
    stage: Option<String>,
}

impl ViewUi for SceneFlowView {
    fn ui(&mut self, ui: &mut Ui, cx: &mut ViewCx<'_>) {
        let Some(q) = cx.state.quadruplet() else {
            ui.label("Scene flow needs a quadruplet: open a KITTI scene folder with left and right images at t and t+1 (image_2/3 or image_0/1, frames _10 and _11).");
            return;
        };
        ui.horizontal(|ui| {
            let running = cx.state.scene_flow_pending();
            if ui
                .add_enabled(
                    !running && cx.state.any_descriptor_selected(),
                    egui::Button::new("Run SceneFlowFields"),
                )
                .on_hover_text("with every ticked descriptor: four FlowFields++ fields, loop check, interpolation, ego-motion refinement")
                .clicked()
            {
                cx.commands.push(Command::ComputeSceneFlow);
            }
            if running {
                ui.spinner();
            }
            ui.label(format!(
                "{} · calibration {}",
                q.name,
                if q.calib.is_some() { "yes" } else { "none (no ego-motion refinement)" }
            ));
        });
        let results = cx.state.scene_flow();
        if results.is_empty() {
            ui.label("No scene flow computed yet.");
            return;
        }
        let stages: Vec<String> = results
            .values()
            .next()
            .map(|r| r.stages.iter().map(|s| s.stage.clone()).collect())
            .unwrap_or_default();
        let shown = self
            .stage
            .clone()
            .filter(|s| stages.contains(s))
            .or_else(|| stages.last().cloned())
            .unwrap_or_default();
        ui.horizontal(|ui| {
            ui.label("stage");
            for s in &stages {
                if ui.selectable_label(*s == shown, s.as_str()).clicked() {
                    self.stage = Some(s.clone());
                }
            }
        });
        let ctx = ui.ctx().clone();
        let size = (q.width(), q.height());
        let cell = ((ui.available_width() - 100.0) / 3.0 - 8.0).clamp(64.0, 480.0);
        egui::Grid::new("sceneflow-grid")
            .spacing([8.0, 6.0])
            .show(ui, |ui| {
                ui.label("");
                for c in ["D1 (disparity t)", "D2 (disparity t+1)", "Fl (flow)"] {
                    ui.strong(c);
                }
                ui.end_row();
                for (d, r) in results {
                    let Some(maps) = r.stages.iter().find(|s| s.stage == shown) else {
                        continue;
                    };
                    ui.colored_label(descriptor_colour(d), RichText::new(d).strong());
                    for (i, c) in SCENE_FLOW_COMPONENTS.iter().enumerate() {
                        ui.vertical(|ui| {
                            let t = cx.textures.get(&ctx, &format!("sf:{d}:{shown}:{c}"), || {
                                maps.colour[i].clone()
                            });
                            image_view_ui(
                                ui,
                                &t,
                                size,
                                cell,
                                cx.xform,
                                &format!("{d} {shown} {c}"),
                            );
                            if let Some(e) = &maps.error[i] {
                                let t = cx.textures.get(
                                    &ctx,
                                    &format!("sferr:{d}:{shown}:{c}"),
                                    || e.clone(),
                                );
                                image_view_ui(
                                    ui,
                                    &t,
                                    size,
                                    cell,
                                    cx.xform,
                                    &format!("{d} {shown} {c} error"),
                                );
                            }
                        });
                    }
                    ui.end_row();
                }
            });
        ui.separator();
        ui.strong("KITTI outliers (> 3 px and > 5 %) per stage");
        for (d, r) in results {
            let st = &r.report.stages;
            ui.colored_label(descriptor_colour(d), RichText::new(d).strong());
            for (name, s) in st.named() {
                let line = match s {
                    Some(s) => s.summary(),
                    None => format!(
                        "skipped: {}",
                        r.report.ego_skipped.as_deref().unwrap_or("no ego-motion")
                    ),
                };
                ui.label(format!("{name}: {line}"));
            }
            if let Some(e) = &r.report.ego_motion {
                ui.label(
                    RichText::new(format!(
                        "ego-motion {:.2}°, ({:.2}, {:.2}, {:.2}) m; {} of {} matches agree",
                        e.rotation_degrees,
                        e.translation[0],
                        e.translation[1],
                        e.translation[2],
                        e.inliers,
                        e.correspondences
                    ))
                    .weak(),
                );
            }
        }
    }
}
