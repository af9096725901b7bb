//! Descriptor curves: ROC and robustness of the ticked descriptors on GT triplets.

use egui::Ui;

use super::{ViewCx, ViewUi};
use crate::gui::theme::descriptor_colour;
use crate::gui::widgets::table_ui;

#[derive(Debug, Default)]
pub(crate) struct CurvesView;

impl ViewUi for CurvesView {
    fn ui(&mut self, ui: &mut Ui, cx: &mut ViewCx<'_>) {
        let Some(curves) = cx.state.curves() else {
            if cx.state.curves_pending() {
                ui.horizontal(|ui| {
                    ui.spinner();
                    ui.label("computing triplet curves…");
                });
            } else {
                ui.label("Press Compute curves to sample triplets from the ground truth and score the ticked descriptors.");
            }
            return;
        };
        table_ui(ui, "curve-table", &crate::table::triplets_table(curves));
        let w = (ui.available_width() / 2.0 - 8.0).max(200.0);
        let roc: Vec<(String, Vec<[f64; 2]>)> = curves
            .iter()
            .map(|(n, r)| (n.clone(), r.roc.iter().map(|(a, b)| [*a, *b]).collect()))
            .collect();
        let robustness: Vec<(String, Vec<[f64; 2]>)> = curves
            .iter()
            .map(|(n, r)| {
                let pts = r
                    .robustness_at
                    .iter()
                    .map(|(a, b)| [*a as f64, *b])
                    .collect();
                (n.clone(), pts)
            })
            .collect();
        ui.horizontal(|ui| {
            curve_plot_ui(
                ui,
                "ROC",
                w,
                ("false positive rate", "true positive rate"),
                &roc,
            );
            curve_plot_ui(
                ui,
                "Robustness (candidates at distance r beaten by the match)",
                w,
                ("r (px)", "%"),
                &robustness,
            );
        });
    }
}

/// A titled line plot with one coloured series per descriptor.
fn curve_plot_ui(
    ui: &mut Ui,
    title: &str,
    width: f32,
    axes: (&str, &str),
    series: &[(String, Vec<[f64; 2]>)],
) {
    use egui_plot::{Legend, Line, Plot, PlotPoints};
    ui.vertical(|ui| {
        ui.strong(title);
        Plot::new(title)
            .legend(Legend::default())
            .width(width)
            .height(300.0)
            .x_axis_label(axes.0)
            .y_axis_label(axes.1)
            .show(ui, |p| {
                for (name, pts) in series {
                    p.line(
                        Line::new(name.clone(), PlotPoints::from(pts.clone()))
                            .color(descriptor_colour(name)),
                    );
                }
            });
    });
}
