//! The image pair and its ground truth, zoomable.

use super::super::*;

impl ExplorerApp {
    pub(in crate::gui) fn images_view(&mut self, ui: &mut Ui) {
        let Some(scene) = self.scene.clone() else {
            return;
        };
        let ctx = ui.ctx().clone();
        let w = (ui.available_width() / 2.0 - 8.0).max(64.0);
        let size = (scene.width(), scene.height());
        let (t1, t2) = self.pair_textures(&ctx, &scene);
        let (a, b) = match scene.task {
            Task::Stereo => ("left", "right"),
            Task::Flow => ("first", "second"),
        };
        ui.horizontal(|ui| {
            ui.vertical(|ui| {
                ui.label(a);
                image_view(ui, &t1, size, w, &mut self.xform, "first image");
            });
            ui.vertical(|ui| {
                ui.label(b);
                image_view(ui, &t2, size, w, &mut self.xform, "second image");
            });
        });
        if let Some(gt_colour) = compute::colorize_ground_truth(&scene) {
            let tex = self.texture(&ctx, "img:gt", || gt_colour);
            ui.label("ground truth");
            image_view(ui, &tex, size, w, &mut self.xform, "ground truth");
        }
        ui.label(
            RichText::new("scroll: zoom · drag: pan · double-click: reset (all views follow)")
                .weak(),
        );
    }
}
