//! The panels around the views: the top bar (sources, views), the controls (descriptors,
//! matchers, jobs) and the errors. Each reads the state and returns commands.

mod controls;
mod errors;
mod top_bar;

pub(crate) use controls::Controls;
pub(crate) use errors::errors_ui;
pub(crate) use top_bar::top_bar_ui;
