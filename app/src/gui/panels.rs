//! The panels around the views: top bar (sources, views), controls (descriptors, matchers, jobs), errors.

use super::*;

impl ExplorerApp {
    pub(in crate::gui) fn top_bar(&mut self, ui: &mut Ui) {
        ui.horizontal(|ui| {
            ui.heading("SDC Explorer");
            ui.separator();
            if ui
                .button("Open pair…")
                .on_hover_text("Pick two images (and optionally the ground truth)")
                .clicked()
            {
                self.pick(false);
            }
            if ui.button("Open scene folder…").clicked() {
                self.pick(true);
            }
            if ui.button("Sample").clicked() {
                self.load(SceneSource::Sample);
            }
            ui.menu_button("Recent", |ui| {
                if self.recent.is_empty() {
                    ui.label("nothing yet");
                }
                for r in self.recent.clone() {
                    if ui.button(r.label()).clicked() {
                        self.load(r);
                        ui.close();
                    }
                }
            });
            ui.separator();
            for v in View::ALL {
                ui.selectable_value(&mut self.view, v, v.title());
            }
        });
        ui.horizontal(|ui| match &self.scene {
            Some(s) => {
                ui.label(RichText::new(&s.name).strong());
                ui.label(format!(
                    "{} · {}×{} · {}",
                    s.task,
                    s.width(),
                    s.height(),
                    if s.gt.is_some() {
                        "ground truth"
                    } else {
                        "no ground truth"
                    }
                ));
                if s.task == Task::Stereo {
                    ui.label(format!("max disparity {}", eval::default_max_disp(s)));
                }
            }
            None => {
                ui.label(if self.loading.is_some() {
                    "loading…"
                } else {
                    "no scene"
                });
            }
        });
    }

    pub(in crate::gui) fn controls(&mut self, ui: &mut Ui) {
        ui.strong("Descriptors");
        for d in DescriptorKind::ALL.map(DescriptorKind::name).iter() {
            let mut on = self.selected_descriptors.contains(*d);
            let label = RichText::new(*d).color(descriptor_colour(d));
            if ui.checkbox(&mut on, label).changed() {
                if on {
                    self.selected_descriptors.insert(d.to_string());
                } else {
                    self.selected_descriptors.remove(*d);
                }
            }
            if DescriptorKind::is_learned_name(d) && on {
                ui.horizontal(|ui| {
                    ui.label("weights");
                    let text = self.weights_text.entry(d.to_string()).or_default();
                    let r = ui.add(
                        egui::TextEdit::singleline(text)
                            .hint_text(if *d == "tiny" { "shipped" } else { "untrained" })
                            .desired_width(120.0),
                    );
                    if r.lost_focus() {
                        self.forget_descriptor(d);
                    }
                });
            }
        }
        ui.separator();
        ui.strong("Matchers to run");
        let task = self.scene.as_ref().map_or(Task::Stereo, |s| s.task);
        for m in matchers_for(task) {
            let mut on = self.selected_matchers.contains(m);
            if ui.checkbox(&mut on, m).changed() {
                if on {
                    self.selected_matchers.insert(m.to_string());
                } else {
                    self.selected_matchers.remove(m);
                }
            }
        }
        if task == Task::Flow {
            ui.label(RichText::new("each followed by edge-preserving interpolation").weak());
        }
        ui.separator();
        ui.horizontal(|ui| {
            let enabled = self.scene.is_some() && !self.selected_descriptors.is_empty();
            if ui
                .add_enabled(enabled, egui::Button::new("Compute"))
                .clicked()
            {
                self.request_compute();
            }
            if ui
                .add_enabled(enabled, egui::Button::new("Compute curves"))
                .clicked()
            {
                self.request_curves();
                self.view = View::Curves;
            }
        });
        ui.separator();
        ui.strong("Jobs");
        let mut any = false;
        let mut cancel: Vec<String> = Vec::new();
        for (k, j) in &self.describing {
            any = true;
            if job_row(ui, &j.label, &j.progress, j.started) {
                cancel.push(k.clone());
            }
        }
        let mut cancel_m: Vec<MatchKey> = Vec::new();
        for (k, j) in &self.matching {
            any = true;
            if job_row(ui, &j.label, &j.progress, j.started) {
                cancel_m.push(k.clone());
            }
        }
        if let Some(j) = &self.curves_job {
            any = true;
            if job_row(ui, &j.label, &j.progress, j.started) {
                j.progress.cancel();
                self.curves_job = None;
                self.want_curves = false;
            }
        }
        if let Some(j) = &self.loading {
            any = true;
            ui.horizontal(|ui| {
                ui.spinner();
                ui.add(egui::Label::new(&j.label).truncate())
                    .on_hover_text(&j.label);
            });
        }
        for k in cancel {
            if let Some(j) = self.describing.remove(&k) {
                j.progress.cancel();
            }
            self.want_described.remove(&k);
            self.want_matched.retain(|m| m.0 != k);
        }
        for k in cancel_m {
            if let Some(j) = self.matching.remove(&k) {
                j.progress.cancel();
            }
            self.want_matched.remove(&k);
        }
        if !any {
            ui.label(RichText::new("idle").weak());
        }
        ui.separator();
        ui.strong("Computed");
        for (name, d) in &self.described {
            ui.add(
                egui::Label::new(format!("{name}: {}-d, {:.2} s", d.first.dim(), d.seconds))
                    .truncate(),
            )
            .on_hover_text(d.weights.clone().unwrap_or_else(|| "hand-crafted".into()));
        }
    }

    pub(in crate::gui) fn error_panel(&mut self, ui: &mut Ui) {
        let mut clear = false;
        ui.horizontal(|ui| {
            ui.colored_label(theme::ERROR_HEADING, "Errors");
            if ui.small_button("dismiss").clicked() {
                clear = true;
            }
        });
        for e in self.errors.iter().rev().take(4) {
            ui.label(RichText::new(e).color(theme::ERROR_TEXT));
        }
        if clear {
            self.errors.clear();
        }
    }
}
