//! The controls: descriptors (with the weights of the learned ones), the matchers of the
//! scene's task, Compute, the running jobs with their progress, what was computed.

use std::collections::BTreeMap;

use egui::{RichText, Ui};
use sdc_engine::registry::DescriptorKind;
use sdc_engine::scene::Task;

use crate::gui::theme::descriptor_colour;
use crate::gui::{matchers_for, Command, State, View};
use crate::jobs::Progress;

/// The controls' own UI state: the weights fields being edited (sent when they lose focus).
#[derive(Debug, Default)]
pub(crate) struct Controls {
    weights_edit: BTreeMap<String, String>,
}

impl Controls {
    pub(crate) fn controls_ui(&mut self, ui: &mut Ui, state: &State, commands: &mut Vec<Command>) {
        ui.strong("Descriptors");
        for d in DescriptorKind::ALL.map(DescriptorKind::name) {
            // One row per descriptor, the weights field of a ticked learned one beside its
            // name: ticking never moves the rows below under the pointer.
            ui.horizontal(|ui| {
                let mut on = state.is_descriptor_selected(d);
                let label = RichText::new(d).color(descriptor_colour(d));
                if ui.checkbox(&mut on, label).changed() {
                    commands.push(Command::SetDescriptor(d.to_string(), on));
                }
                if DescriptorKind::is_learned_name(d) && on {
                    let text = self
                        .weights_edit
                        .entry(d.to_string())
                        .or_insert_with(|| state.weights_text(d).to_string());
                    let shipped = sdc_engine::nn::shipped::shipped_files(d).is_some();
                    let r = ui
                        .add(
                            egui::TextEdit::singleline(text)
                                .hint_text(if shipped { "shipped" } else { "weights path" })
                                .desired_width(110.0),
                        )
                        .on_hover_text(
                            "Weights: a folder (model.bpk + config.json), .bpk, .pt or \
                             .safetensors; empty for the shipped ones; `untrained` for seeded \
                             random weights",
                        );
                    if r.lost_focus() {
                        commands.push(Command::SetWeights(d.to_string(), text.clone()));
                    }
                }
            });
        }
        for (name, files) in state.feature_files() {
            let mut on = state.is_descriptor_selected(name);
            let label = RichText::new(name).color(descriptor_colour(name));
            let r = ui.checkbox(&mut on, label).on_hover_text(format!(
                "feature files:\n{}\n{}",
                files.first.display(),
                files.second.display()
            ));
            if r.changed() {
                commands.push(Command::SetDescriptor(name.clone(), on));
            }
        }
        if ui
            .add_enabled(
                state.scene().is_some(),
                egui::Button::new("Add feature files…"),
            )
            .on_hover_text(
                "A descriptor computed elsewhere: the two images' feature maps as .npy \
                 (height, width, dim), e.g. from `sdc describe` or np.save",
            )
            .clicked()
        {
            commands.push(Command::PickFeatures);
        }
        ui.separator();
        ui.strong("Matchers to run");
        let task = state.scene().map_or(Task::Stereo, |s| s.task);
        for m in matchers_for(task) {
            let mut on = state.is_matcher_selected(m);
            if ui.checkbox(&mut on, m).changed() {
                commands.push(Command::SetMatcher(m.to_string(), on));
            }
        }
        if task == Task::Flow {
            ui.label(RichText::new("each followed by edge-preserving interpolation").weak());
        } else {
            matcher_settings_ui(ui, state, commands);
        }
        ui.separator();
        ui.horizontal(|ui| {
            let enabled = state.scene().is_some() && state.any_descriptor_selected();
            if ui
                .add_enabled(enabled, egui::Button::new("Compute"))
                .clicked()
            {
                commands.push(Command::Compute);
            }
            if ui
                .add_enabled(enabled, egui::Button::new("Compute curves"))
                .clicked()
            {
                commands.push(Command::ComputeCurves);
                commands.push(Command::ShowView(View::Curves));
            }
        });
        ui.separator();
        ui.strong("Jobs");
        let jobs = state.jobs();
        for j in &jobs {
            match &j.cancel {
                Some(cancel) => {
                    if job_row_ui(ui, j.label, j.progress, j.started) {
                        commands.push(cancel.clone());
                    }
                }
                None => {
                    ui.horizontal(|ui| {
                        ui.spinner();
                        ui.add(egui::Label::new(j.label).truncate())
                            .on_hover_text(j.label);
                    });
                }
            }
        }
        if jobs.is_empty() {
            ui.label(RichText::new("idle").weak());
        }
        ui.separator();
        ui.strong("Computed");
        for (name, d) in state.described() {
            let how = if d.from_files {
                "from files".to_string()
            } else {
                format!("{:.2} s", d.seconds)
            };
            ui.add(egui::Label::new(format!("{name}: {}-d, {how}", d.first.dim())).truncate())
                .on_hover_text(d.weights.clone().unwrap_or_else(|| "hand-crafted".into()));
        }
    }
}

/// One job with a progress bar; returns true when Cancel was pressed.
fn job_row_ui(ui: &mut Ui, label: &str, p: &Progress, started: std::time::Instant) -> bool {
    let (f, stage) = p.get();
    ui.add(egui::Label::new(label).truncate())
        .on_hover_text(label);
    let mut cancel = false;
    ui.horizontal(|ui| {
        ui.add(
            egui::ProgressBar::new(f)
                .desired_width(130.0)
                .text(format!("{stage} {:.0} s", started.elapsed().as_secs_f32()))
                .animate(true),
        );
        cancel = ui.small_button("Cancel").clicked();
    });
    cancel
}

/// SGM's penalties and ELAS' preset (collapsed; `sdc eval --sgm-p1/--sgm-p2/--elas-preset`
/// and the explorer's own options set the same); a change drops the SGM / ELAS results.
fn matcher_settings_ui(ui: &mut Ui, state: &State, commands: &mut Vec<Command>) {
    use sdc_engine::eval::stereo::{ElasPreset, MatcherSettings};
    let current = state.matcher_settings();
    let mut s = current;
    let d = sdc_engine::matching::SgmConfig::default();
    egui::CollapsingHeader::new("Matcher settings").show(ui, |ui| {
        let (mut p1, mut p2) = (s.sgm_p1.unwrap_or(d.p1), s.sgm_p2.unwrap_or(d.p2));
        ui.horizontal(|ui| {
            ui.label("SGM P1");
            ui.add(egui::DragValue::new(&mut p1).range(0..=p2));
            ui.label("P2");
            ui.add(egui::DragValue::new(&mut p2).range(p1.max(1)..=u16::MAX));
        });
        s.sgm_p1 = (p1 != d.p1).then_some(p1);
        s.sgm_p2 = (p2 != d.p2).then_some(p2);
        ui.horizontal(|ui| {
            ui.label("ELAS");
            for preset in [ElasPreset::Middlebury, ElasPreset::Robotics] {
                ui.radio_value(&mut s.elas_preset, preset, preset.name());
            }
        });
        if ui.small_button("Defaults").clicked() {
            s = MatcherSettings::default();
        }
    });
    if s != current {
        commands.push(Command::SetMatcherSettings(s));
    }
}
