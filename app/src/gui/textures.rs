//! The one texture cache: every image the views show is uploaded once under a key and reused
//! until the state's revision changes (a new scene or result) or, for a slot, until what it
//! shows changes (the flow cost maps of the pixel under the pointer).

use std::collections::BTreeMap;

use egui::{TextureHandle, TextureOptions};
use sdc_engine::image::Image;
use sdc_engine::scene::Scene;

use super::widgets;

/// Uploaded textures by key, each with the version of what it shows.
#[derive(Default)]
pub(crate) struct Textures {
    revision: u64,
    map: BTreeMap<String, (String, TextureHandle)>,
}

impl Textures {
    /// Drops every texture when the state's `revision` moved on.
    pub(crate) fn sync(&mut self, revision: u64) {
        if revision != self.revision {
            self.map.clear();
            self.revision = revision;
        }
    }

    /// The texture cached under `key`, made from `img()` (downscaled past the GPU's limit)
    /// the first time.
    pub(crate) fn get(
        &mut self,
        ctx: &egui::Context,
        key: &str,
        img: impl FnOnce() -> Image<u8>,
    ) -> TextureHandle {
        self.slot(ctx, key, "", img)
    }

    /// The texture of slot `key` showing `version`: re-made from `img()` when the slot showed
    /// another version (one texture per slot, however often the version changes).
    pub(crate) fn slot(
        &mut self,
        ctx: &egui::Context,
        key: &str,
        version: &str,
        img: impl FnOnce() -> Image<u8>,
    ) -> TextureHandle {
        if let Some((v, t)) = self.map.get(key) {
            if v == version {
                return t.clone();
            }
        }
        let max = ctx.input(|i| i.max_texture_side).max(256);
        let tex = ctx.load_texture(
            key,
            widgets::color_image(&img(), max),
            TextureOptions::NEAREST,
        );
        self.map
            .insert(key.to_string(), (version.to_string(), tex.clone()));
        tex
    }

    /// Textures of the scene's two input images.
    pub(crate) fn pair(
        &mut self,
        ctx: &egui::Context,
        scene: &Scene,
    ) -> (TextureHandle, TextureHandle) {
        (
            self.get(ctx, "img:first", || widgets::to_u8(&scene.first)),
            self.get(ctx, "img:second", || widgets::to_u8(&scene.second)),
        )
    }
}
