//! Feature PCA: the leading principal components of each descriptor as RGB.

use super::super::*;

impl ExplorerApp {
    pub(in crate::gui) fn features_view(&mut self, ui: &mut Ui) {
        let Some(scene) = self.scene.clone() else {
            return;
        };
        if self.described.is_empty() {
            ui.label("No descriptor computed yet: tick descriptors and press Compute.");
            return;
        }
        ui.label("3 leading principal components as RGB; one projection per descriptor, fitted on both images, so corresponding pixels get the same colour.");
        let ctx = ui.ctx().clone();
        let w = (ui.available_width() / 2.0 - 8.0).max(64.0);
        let size = (scene.width(), scene.height());
        for (name, d) in self.described.clone() {
            ui.label(
                RichText::new(format!("{name} ({}-d)", d.first.dim()))
                    .color(descriptor_colour(&name))
                    .strong(),
            );
            let t1 = self.texture(&ctx, &format!("pca:{name}:0"), || d.pca[0].clone());
            let t2 = self.texture(&ctx, &format!("pca:{name}:1"), || d.pca[1].clone());
            ui.horizontal(|ui| {
                image_view(
                    ui,
                    &t1,
                    size,
                    w,
                    &mut self.xform,
                    &format!("{name} PCA first"),
                );
                image_view(
                    ui,
                    &t2,
                    size,
                    w,
                    &mut self.xform,
                    &format!("{name} PCA second"),
                );
            });
        }
    }
}
