//! Feature PCA: the leading principal components of each descriptor as RGB.

use egui::{RichText, Ui};

use super::{ViewCx, ViewUi};
use crate::gui::theme::descriptor_colour;
use crate::gui::widgets::image_view_ui;

#[derive(Debug, Default)]
pub(crate) struct FeaturesView;

impl ViewUi for FeaturesView {
    fn ui(&mut self, ui: &mut Ui, cx: &mut ViewCx<'_>) {
        let scene = cx.scene.clone();
        if cx.state.described().is_empty() {
            ui.label("No descriptor computed yet: tick descriptors and press Compute.");
            return;
        }
        ui.label("3 leading principal components as RGB; one projection per descriptor, fitted on both images, so corresponding pixels get the same colour.");
        let ctx = ui.ctx().clone();
        let w = (ui.available_width() / 2.0 - 8.0).max(64.0);
        let size = (scene.width(), scene.height());
        for (name, d) in cx.state.described() {
            ui.label(
                RichText::new(format!("{name} ({}-d)", d.first.dim()))
                    .color(descriptor_colour(name))
                    .strong(),
            );
            let t1 = cx
                .textures
                .get(&ctx, &format!("pca:{name}:0"), || d.pca[0].clone());
            let t2 = cx
                .textures
                .get(&ctx, &format!("pca:{name}:1"), || d.pca[1].clone());
            ui.horizontal(|ui| {
                image_view_ui(ui, &t1, size, w, cx.xform, &format!("{name} PCA first"));
                image_view_ui(ui, &t2, size, w, cx.xform, &format!("{name} PCA second"));
            });
        }
    }
}
