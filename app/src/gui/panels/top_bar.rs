//! The top bar: open a pair, a folder, the sample or a recent scene; pick the view; what the
//! scene is.

use egui::{RichText, Ui};
use sdc_engine::eval::stereo;
use sdc_engine::scene::Task;

use crate::compute::SceneSource;
use crate::gui::{Command, State, View};

pub(crate) fn top_bar_ui(ui: &mut Ui, state: &State, view: View, commands: &mut Vec<Command>) {
    ui.horizontal(|ui| {
        ui.heading("SDC Explorer");
        ui.separator();
        if ui
            .button("Open pair…")
            .on_hover_text("Pick two images (and optionally the ground truth)")
            .clicked()
        {
            commands.push(Command::Pick { folder: false });
        }
        if ui.button("Open scene folder…").clicked() {
            commands.push(Command::Pick { folder: true });
        }
        if ui.button("Sample").clicked() {
            commands.push(Command::Load(SceneSource::Sample));
        }
        ui.menu_button("Recent", |ui| {
            if state.recent().is_empty() {
                ui.label("nothing yet");
            }
            for r in state.recent() {
                if ui.button(r.label()).clicked() {
                    commands.push(Command::Load(r.clone()));
                    ui.close();
                }
            }
        });
        ui.separator();
        for v in View::ALL {
            if ui.selectable_label(view == v, v.title()).clicked() {
                commands.push(Command::ShowView(v));
            }
        }
    });
    ui.horizontal(|ui| match state.scene() {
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
                ui.label(format!("max disparity {}", stereo::default_max_disp(s)));
            }
            // A folder with pairs of several tasks (KITTI disparity + flow): switch between them.
            if let (true, Some(dir)) = (state.folder_tasks().len() > 1, state.source().folder()) {
                ui.separator();
                for &t in state.folder_tasks() {
                    if ui.selectable_label(s.task == t, t.to_string()).clicked() && s.task != t {
                        commands.push(Command::Load(SceneSource::Folder {
                            dir: dir.to_path_buf(),
                            task: t,
                        }));
                    }
                }
            }
        }
        None => {
            ui.label(if state.is_loading() {
                "loading…"
            } else {
                "no scene"
            });
        }
    });
}
