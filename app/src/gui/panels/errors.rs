//! The error panel: the last few errors, newest first, and a dismiss button.

use egui::{RichText, Ui};

use crate::gui::{theme, Command};

pub(crate) fn errors_ui(ui: &mut Ui, errors: &[String], commands: &mut Vec<Command>) {
    ui.horizontal(|ui| {
        ui.colored_label(theme::ERROR_HEADING, "Errors");
        if ui.small_button("dismiss").clicked() {
            commands.push(Command::DismissErrors);
        }
    });
    for e in errors.iter().rev().take(4) {
        ui.label(RichText::new(e).color(theme::ERROR_TEXT));
    }
}
