//! Match costs: per-pixel cost curves (stereo) or cost maps (flow) of each descriptor.

use std::collections::BTreeMap;
use std::sync::Arc;

use egui::{Color32, RichText, TextureHandle, Ui};
use sdc_engine::eval::analysis;
use sdc_engine::eval::stereo;
use sdc_engine::image::Image;
use sdc_engine::scene::Task;
use sdc_engine::viz;

use super::{ViewCx, ViewUi};
use crate::compute;
use crate::gui::theme::descriptor_colour;
use crate::gui::widgets::{image_view_ui, ViewXform};
use crate::gui::Command;

/// What a flow cost map was computed for: pixel, search radius, the feature maps' address.
type FlowCostKey = (usize, usize, usize, usize);

/// The cost view's own state.
#[derive(Debug)]
pub(crate) struct CostsView {
    /// Pixel under the pointer in the first image (shown live; a click pins it).
    hover: Option<(usize, usize)>,
    /// Search radius of the flow cost maps.
    flow_radius: usize,
    /// Flow cost map per descriptor with what it was computed for (pixel, radius, the
    /// feature maps' address): computed once, not every frame.
    flow_costs: BTreeMap<String, (FlowCostKey, Image<f32>)>,
}

impl Default for CostsView {
    fn default() -> Self {
        Self {
            hover: None,
            flow_radius: 24,
            flow_costs: BTreeMap::new(),
        }
    }
}

impl ViewUi for CostsView {
    fn ui(&mut self, ui: &mut Ui, cx: &mut ViewCx<'_>) {
        let scene = cx.scene.clone();
        let ctx = ui.ctx().clone();
        let w = (ui.available_width() / 2.0 - 8.0).max(64.0);
        let size = (scene.width(), scene.height());
        let (t1, t2) = cx.textures.pair(&ctx, &scene);
        ui.label(
            "Hover over the first image for a pixel's matching costs per computed descriptor; click to pin it.",
        );
        let pixel = self.hover.or(cx.state.pixel());
        let gt = pixel.and_then(|(x, y)| compute::gt_at(&scene, x, y));
        let max_disp = stereo::default_max_disp(&scene);
        // Best match per descriptor.
        let mut curves: Vec<(String, Vec<f32>)> = Vec::new();
        let mut maps: Vec<(String, Image<f32>, TextureHandle)> = Vec::new();
        if let Some((x, y)) = pixel {
            for (name, d) in cx.state.described() {
                match scene.task {
                    Task::Stereo => curves.push((
                        name.clone(),
                        analysis::stereo_cost_curve(&d.first, &d.second, x, y, max_disp),
                    )),
                    Task::Flow => {
                        // Computed and uploaded when the pixel, radius or features change.
                        let key = (x, y, self.flow_radius, Arc::as_ptr(d) as usize);
                        let fresh = self.flow_costs.get(name).is_some_and(|c| c.0 == key);
                        if !fresh {
                            let map = analysis::flow_cost_map(
                                &d.first,
                                &d.second,
                                x,
                                y,
                                self.flow_radius,
                            );
                            self.flow_costs.insert(name.clone(), (key, map));
                        }
                        if let Some((key, map)) = self.flow_costs.get(name) {
                            // One texture slot per descriptor, re-made only when the map is.
                            let texture = cx.textures.slot(
                                &ctx,
                                &format!("costmap:{name}"),
                                &format!("{key:?}"),
                                || viz::colorize_disparity(map, viz::Range::Auto),
                            );
                            maps.push((name.clone(), map.clone(), texture));
                        }
                    }
                }
            }
        }
        let best: Vec<(String, f32, f32)> = match scene.task {
            Task::Stereo => curves
                .iter()
                .filter_map(|(n, c)| {
                    let (dx, _) = analysis::argmin(c)?;
                    let (x, y) = pixel?;
                    Some((n.clone(), x as f32 - dx as f32, y as f32))
                })
                .collect(),
            Task::Flow => maps
                .iter()
                .filter_map(|(n, m, _)| {
                    let (i, _) = analysis::argmin(m.as_slice())?;
                    let (x, y) = pixel?;
                    let r = self.flow_radius as f32;
                    Some((
                        n.clone(),
                        x as f32 + (i % m.width()) as f32 - r,
                        y as f32 + (i / m.width()) as f32 - r,
                    ))
                })
                .collect(),
        };
        ui.horizontal(|ui| {
            ui.vertical(|ui| {
                let v = image_view_ui(ui, &t1, size, w, cx.xform, "first image");
                if v.response.clicked() {
                    if let Some(p) = v
                        .response
                        .interact_pointer_pos()
                        .and_then(|p| v.pixel_at(p))
                    {
                        cx.commands.push(Command::SetPixel(p));
                    }
                }
                let hovered = v.hovered_pixel();
                if hovered != self.hover {
                    self.hover = hovered;
                    ui.ctx().request_repaint();
                }
                if let (Some((x, y)), Some(_)) = (cx.state.pixel(), hovered) {
                    v.mark(ui, x as f32, y as f32, Color32::from_gray(150));
                }
                if let Some((x, y)) = pixel {
                    v.mark(ui, x as f32, y as f32, Color32::YELLOW);
                }
            });
            ui.vertical(|ui| {
                let v = image_view_ui(ui, &t2, size, w, cx.xform, "second image");
                if let (Some((x, y)), Some(g)) = (pixel, &gt) {
                    let (gx, gy) = match scene.task {
                        Task::Stereo => (x as f32 - g[0], y as f32),
                        Task::Flow => (x as f32 + g[0], y as f32 + g[1.min(g.len() - 1)]),
                    };
                    v.mark(ui, gx, gy, Color32::WHITE);
                }
                for (n, bx, by) in &best {
                    v.mark(ui, *bx, *by, descriptor_colour(n));
                }
            });
        });
        match pixel {
            Some((x, y)) => {
                ui.label(format!(
                    "pixel ({x}, {y}){}",
                    match (&gt, scene.task) {
                        (Some(g), Task::Stereo) =>
                            format!(" · GT disparity {:.2} (white marker)", g[0]),
                        (Some(g), Task::Flow) => format!(
                            " · GT flow ({:.2}, {:.2}) (white marker)",
                            g[0],
                            g[1.min(g.len() - 1)]
                        ),
                        (None, _) => " · no GT here".to_string(),
                    }
                ));
            }
            None => {
                ui.label("no pixel selected");
            }
        }
        if cx.state.described().is_empty() {
            ui.label("No descriptor computed yet: tick descriptors and press Compute.");
            return;
        }
        match scene.task {
            Task::Stereo => {
                use egui_plot::{Legend, Line, Plot, PlotPoints, Points, VLine};
                Plot::new("cost-curves")
                    .legend(Legend::default())
                    .height(260.0)
                    .x_axis_label("disparity")
                    .y_axis_label("cost (normalised per descriptor)")
                    .show(ui, |p| {
                        for (name, c) in &curves {
                            let finite: Vec<f32> =
                                c.iter().copied().filter(|v| v.is_finite()).collect();
                            let lo = finite.iter().copied().fold(f32::INFINITY, f32::min);
                            let hi = finite.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                            let span = (hi - lo).max(1e-9);
                            let pts: Vec<[f64; 2]> = c
                                .iter()
                                .enumerate()
                                .filter(|(_, v)| v.is_finite())
                                .map(|(d, v)| [d as f64, f64::from((v - lo) / span)])
                                .collect();
                            let col = descriptor_colour(name);
                            p.line(Line::new(name.clone(), PlotPoints::from(pts)).color(col));
                            if let Some((d, v)) = analysis::argmin(c) {
                                p.points(
                                    Points::new(
                                        format!("{name} best"),
                                        vec![[d as f64, f64::from((v - lo) / span)]],
                                    )
                                    .radius(5.0)
                                    .color(col),
                                );
                            }
                        }
                        if let Some(g) = &gt {
                            p.vline(
                                VLine::new("ground truth", f64::from(g[0])).color(Color32::WHITE),
                            );
                        }
                    });
            }
            Task::Flow => {
                ui.horizontal(|ui| {
                    ui.label("search radius");
                    ui.add(egui::Slider::new(&mut self.flow_radius, 4..=64));
                });
                ui.horizontal_wrapped(|ui| {
                    for (name, m, tex) in &maps {
                        ui.vertical(|ui| {
                            ui.colored_label(descriptor_colour(name), name.as_str());
                            let mut x = ViewXform::default();
                            let v = image_view_ui(
                                ui,
                                tex,
                                (m.width(), m.height()),
                                160.0,
                                &mut x,
                                &format!("{name} cost map"),
                            );
                            let r = self.flow_radius as f32;
                            if let Some(g) = &gt {
                                v.mark(ui, r + g[0], r + g[1.min(g.len() - 1)], Color32::WHITE);
                            }
                        });
                    }
                });
                ui.label(
                    RichText::new("cost maps over the search window (dark = low cost); white = GT")
                        .weak(),
                );
            }
        }
    }
}
