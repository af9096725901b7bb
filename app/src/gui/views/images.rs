//! The image pair and its ground truth, zoomable.

use egui::{RichText, Ui};
use sdc_engine::scene::Task;

use super::{ViewCx, ViewUi};
use crate::compute;
use crate::gui::widgets::image_view_ui;

#[derive(Debug, Default)]
pub(crate) struct ImagesView;

impl ViewUi for ImagesView {
    fn ui(&mut self, ui: &mut Ui, cx: &mut ViewCx<'_>) {
        let scene = cx.scene.clone();
        let ctx = ui.ctx().clone();
        let w = (ui.available_width() / 2.0 - 8.0).max(64.0);
        let size = (scene.width(), scene.height());
        let (t1, t2) = cx.textures.pair(&ctx, &scene);
        let (a, b) = match scene.task {
            Task::Stereo => ("left", "right"),
            Task::Flow => ("first", "second"),
        };
        ui.horizontal(|ui| {
            ui.vertical(|ui| {
                ui.label(a);
                image_view_ui(ui, &t1, size, w, cx.xform, "first image");
            });
            ui.vertical(|ui| {
                ui.label(b);
                image_view_ui(ui, &t2, size, w, cx.xform, "second image");
            });
        });
        if let Some(gt_colour) = compute::colorize_ground_truth(&scene) {
            let tex = cx.textures.get(&ctx, "img:gt", || gt_colour);
            ui.label("ground truth");
            image_view_ui(ui, &tex, size, w, cx.xform, "ground truth");
        }
        ui.label(
            RichText::new("scroll: zoom · drag: pan · double-click: reset (all views follow)")
                .weak(),
        );
    }
}
