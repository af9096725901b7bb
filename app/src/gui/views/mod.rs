//! The main views, one file each: a struct owning the view's own UI state behind [`ViewUi`].
//! A view reads the state through [`ViewCx`] and asks for changes with commands.

mod breakdown;
mod costs;
mod curves;
mod features;
mod images;
mod matchers;
mod sceneflow;

use std::sync::Arc;

use egui::Ui;
use sdc_engine::scene::Scene;

use super::textures::Textures;
use super::widgets::ViewXform;
use super::{Command, State, View};

/// What a view draws from and writes to.
pub(crate) struct ViewCx<'a> {
    pub state: &'a State,
    /// The loaded scene (views are drawn only with one).
    pub scene: &'a Arc<Scene>,
    pub textures: &'a mut Textures,
    /// Zoom and pan shared by every image view.
    pub xform: &'a mut ViewXform,
    /// Run after the frame is drawn.
    pub commands: &'a mut Vec<Command>,
}

/// One main view.
pub(crate) trait ViewUi {
    fn ui(&mut self, ui: &mut Ui, cx: &mut ViewCx<'_>);
}

/// Every view with its state; a new scene starts them afresh.
#[derive(Default)]
pub(crate) struct Views {
    images: images::ImagesView,
    features: features::FeaturesView,
    costs: costs::CostsView,
    matchers: matchers::MatchersView,
    breakdown: breakdown::BreakdownView,
    curves: curves::CurvesView,
    scene_flow: sceneflow::SceneFlowView,
}

impl Views {
    pub(crate) fn get(&mut self, view: View) -> &mut dyn ViewUi {
        match view {
            View::Images => &mut self.images,
            View::Features => &mut self.features,
            View::Costs => &mut self.costs,
            View::Matchers => &mut self.matchers,
            View::Breakdown => &mut self.breakdown,
            View::Curves => &mut self.curves,
            View::SceneFlow => &mut self.scene_flow,
        }
    }
}
