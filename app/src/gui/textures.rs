//! The one texture cache: every image the views show is uploaded once under a key and reused
//! (the flow cost maps keep their own per-pixel entries in `ExplorerApp::flow_costs`).

use super::*;

impl ExplorerApp {
    /// The texture cached under `key`, made from `img()` (downscaled past the GPU's limit)
    /// the first time.
    pub(in crate::gui) fn texture(
        &mut self,
        ctx: &egui::Context,
        key: &str,
        img: impl FnOnce() -> Image<u8>,
    ) -> TextureHandle {
        if let Some(t) = self.textures.get(key) {
            return t.clone();
        }
        let max = ctx.input(|i| i.max_texture_side).max(256);
        let tex = ctx.load_texture(
            key,
            widgets::color_image(&img(), max),
            TextureOptions::NEAREST,
        );
        self.textures.insert(key.to_string(), tex.clone());
        tex
    }

    /// Textures of the scene's two input images.
    pub(in crate::gui) fn pair_textures(
        &mut self,
        ctx: &egui::Context,
        scene: &Scene,
    ) -> (TextureHandle, TextureHandle) {
        (
            self.texture(ctx, "img:first", || widgets::to_u8(&scene.first)),
            self.texture(ctx, "img:second", || widgets::to_u8(&scene.second)),
        )
    }
}
