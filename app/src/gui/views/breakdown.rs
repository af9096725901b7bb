//! Where each result's outliers are: bad3 % per bin of image texture, distance to a GT
//! discontinuity, GT magnitude and distance to the image border ([`sdc_engine::eval::breakdown`]),
//! one bar chart per criterion and
//! matcher (bars coloured by descriptor) and a table with the change against the matcher's
//! original descriptor.

use std::collections::BTreeSet;

use egui::{RichText, Ui};
use sdc_engine::eval::breakdown::{Breakdown, Criterion};
use sdc_engine::eval::metrics::ErrorMetrics;

use super::{ViewCx, ViewUi};
use crate::breakdown_text::{bin_cell, Results};
use crate::gui::theme::descriptor_colour;

#[derive(Debug, Default)]
pub(crate) struct BreakdownView;

impl ViewUi for BreakdownView {
    fn ui(&mut self, ui: &mut Ui, cx: &mut ViewCx<'_>) {
        let matched = cx.state.matched();
        if cx.scene.gt.is_none() {
            ui.label("The breakdown needs ground truth: this scene has none.");
            return;
        }
        // (descriptor, matcher, breakdown) of every result with one.
        let results: Vec<(&str, &str, &[Breakdown])> = matched
            .iter()
            .filter_map(|((d, m), r)| Some((d.as_str(), m.as_str(), r.breakdown.as_deref()?)))
            .collect();
        if results.is_empty() {
            ui.label("No matcher run yet: tick descriptors and matchers and press Compute.");
            return;
        }
        ui.label(
            "bad3 % (GT pixels off by more than 3 px or without an estimate) in bins of the \
             first image's texture, the distance to a GT discontinuity, the GT magnitude and \
             the distance to the image border: \
             where a descriptor helps a matcher, and where it hurts. Bins with under \
             0.1 % of the pixels are not drawn (the tables have them).",
        );
        let matchers: Vec<&str> = results
            .iter()
            .map(|r| r.1)
            .collect::<BTreeSet<_>>()
            .into_iter()
            .collect();
        let plot_w =
            ((ui.available_width() - 24.0) / matchers.len() as f32 - 12.0).clamp(200.0, 520.0);
        for (k, criterion) in Criterion::ALL.into_iter().enumerate() {
            ui.separator();
            ui.strong(criterion.title());
            ui.horizontal(|ui| {
                for &m in &matchers {
                    let series: Vec<(&str, &Breakdown)> = results
                        .iter()
                        .filter(|r| r.1 == m)
                        .filter_map(|r| Some((r.0, r.2.get(k)?)))
                        .collect();
                    bar_plot_ui(ui, criterion, m, plot_w, &series);
                }
            });
            table_ui(ui, criterion, k, &results);
        }
    }
}

/// One matcher's bars: per bin, one bar per descriptor.
fn bar_plot_ui(
    ui: &mut Ui,
    criterion: Criterion,
    matcher: &str,
    width: f32,
    series: &[(&str, &Breakdown)],
) {
    use egui_plot::{Bar, BarChart, Legend, Plot};
    let Some((_, first)) = series.first() else {
        return;
    };
    let labels: Vec<String> = first.bins.iter().map(|b| b.label.clone()).collect();
    let n = series.len().max(1) as f64;
    let bar_w = 0.8 / n;
    // Room above the highest bar for the legend.
    let top = series
        .iter()
        .flat_map(|(_, b)| drawn(b).map(|(_, _, m)| m.bad_all))
        .fold(0.0, f64::max);
    ui.vertical(|ui| {
        ui.label(RichText::new(matcher).strong());
        Plot::new(format!("breakdown-{}-{matcher}", criterion.name()))
            .legend(Legend::default())
            .width(width)
            .height(180.0)
            .allow_zoom(false)
            .allow_drag(false)
            .include_y(0.0)
            .include_y(top * 1.6)
            .y_axis_label("bad3 %")
            .x_axis_formatter(move |mark, _| {
                let i = mark.value.round();
                if (mark.value - i).abs() < 1e-6 && i >= 0.0 {
                    labels.get(i as usize).cloned().unwrap_or_default()
                } else {
                    String::new()
                }
            })
            .show(ui, |p| {
                for (j, (d, b)) in series.iter().enumerate() {
                    let bars = drawn(b)
                        .map(|(i, bin, m)| {
                            let x = i as f64 - 0.4 + bar_w * (j as f64 + 0.5);
                            Bar::new(x, m.bad_all)
                                .width(bar_w * 0.9)
                                .name(format!("{} {}", bin.label, d))
                        })
                        .collect();
                    p.bar_chart(BarChart::new(d.to_string(), bars).color(descriptor_colour(d)));
                }
            });
    });
}

/// The bins of `b` drawn as bars (those with at least 0.1 % of the pixels): index, bin,
/// metrics.
fn drawn(
    b: &Breakdown,
) -> impl Iterator<
    Item = (
        usize,
        &sdc_engine::eval::breakdown::BinMetrics,
        ErrorMetrics,
    ),
> {
    b.bins
        .iter()
        .enumerate()
        .filter(|(_, bin)| bin.share >= 0.1)
        .filter_map(|(i, bin)| Some((i, bin, bin.metrics?)))
}

/// The numbers behind the bars: per bin its share of the GT pixels and every result's bad3 %
/// with its change against the same matcher's original descriptor.
fn table_ui(ui: &mut Ui, criterion: Criterion, k: usize, results: &Results<'_>) {
    let Some(first) = results.first().and_then(|r| r.2.get(k)) else {
        return;
    };
    egui::Grid::new(format!("breakdown-table-{}", criterion.name()))
        .striped(true)
        .show(ui, |ui| {
            ui.strong("bin");
            ui.strong("pixels %");
            for (d, m, _) in results {
                ui.colored_label(descriptor_colour(d), format!("{d} + {m}"));
            }
            ui.end_row();
            for (i, bin) in first.bins.iter().enumerate() {
                ui.label(&bin.label);
                ui.label(format!("{:.1}", bin.share));
                for &(d, m, _) in results {
                    ui.label(bin_cell(results, k, i, d, m));
                }
                ui.end_row();
            }
        });
}
