//! The SDC Explorer desktop app (eframe, wgpu renderer). All computation runs in background
//! jobs owned by the [`State`] (no egui in it); the UI only polls results, so no frame waits on
//! compute. Panels and views read the state and return [`Command`]s, run after the frame is
//! drawn. The same [`ExplorerApp`] is rendered offscreen by `--headless` (see
//! `headless.rs`, which depends on this module, not the other way).

mod panels;
mod state;
mod textures;
pub mod theme;
mod views;
pub mod widgets;

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;

use egui::Ui;
use sdc_engine::scene::Scene;

use crate::compute::{Described, Matched, SceneSource};
pub use state::{matchers_for, Command, Curves, MatchKey, State};
use textures::Textures;
use views::{ViewCx, Views};
use widgets::ViewXform;

/// Widest the controls panel gets (points).
pub const CONTROLS_MAX_WIDTH: f32 = 320.0;

/// The main views.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum View {
    Images,
    Features,
    Costs,
    Matchers,
    Breakdown,
    Curves,
    SceneFlow,
}

impl View {
    pub const ALL: [View; 7] = [
        View::Images,
        View::Features,
        View::Costs,
        View::Matchers,
        View::Breakdown,
        View::Curves,
        View::SceneFlow,
    ];

    pub fn name(self) -> &'static str {
        match self {
            View::Images => "images",
            View::Features => "features",
            View::Costs => "costs",
            View::Matchers => "matchers",
            View::Breakdown => "breakdown",
            View::Curves => "curves",
            View::SceneFlow => "sceneflow",
        }
    }

    pub fn title(self) -> &'static str {
        match self {
            View::Images => "Images",
            View::Features => "Feature PCA",
            View::Costs => "Match costs",
            View::Matchers => "Matchers",
            View::Breakdown => "Breakdown",
            View::Curves => "Curves",
            View::SceneFlow => "Scene flow",
        }
    }

    pub fn from_name(s: &str) -> Option<View> {
        View::ALL.into_iter().find(|v| v.name() == s)
    }
}

/// How the app starts.
#[derive(Debug, Clone)]
pub struct AppConfig {
    pub source: SceneSource,
    /// Descriptors ticked at start.
    pub descriptors: Vec<String>,
    /// Matchers ticked at start.
    pub matchers: Vec<String>,
    /// SGM's penalties and ELAS' preset at start (default: the reference implementations').
    pub matcher_settings: sdc_engine::eval::stereo::MatcherSettings,
    /// Weights per learned descriptor (`sdc`, `tiny`).
    pub weights: BTreeMap<String, PathBuf>,
    /// Descriptors computed elsewhere for the scene loaded at start (ticked at start).
    pub features: Vec<crate::compute::FeatureFiles>,
    /// Start computing the ticked descriptors × matchers (and curves) right away.
    pub compute_on_start: bool,
    /// Pixel selected in the cost view at start.
    pub pixel: Option<(usize, usize)>,
    /// Triplets for the curves.
    pub curve_triplets: usize,
    /// Stream results to Rerun.
    pub rerun: Option<crate::rerun_out::RerunTarget>,
}

impl Default for AppConfig {
    fn default() -> Self {
        Self {
            source: SceneSource::Sample,
            descriptors: vec!["census".into(), "sdc".into()],
            matchers: vec!["wta".into(), "sgm".into(), "elas".into(), "cpm".into()],
            matcher_settings: Default::default(),
            weights: BTreeMap::new(),
            features: Vec::new(),
            compute_on_start: false,
            pixel: None,
            curve_triplets: 1000,
            rerun: None,
        }
    }
}

/// The explorer: its [`State`], the views and panels with their own UI state, and the texture
/// cache.
pub struct ExplorerApp {
    state: State,
    pub view: View,
    views: Views,
    controls: panels::Controls,
    textures: Textures,
    /// Zoom and pan, shared by every image view (they follow each other).
    xform: ViewXform,
    /// The scene the views' caches belong to (its address).
    views_scene: usize,
    /// Width of the central view in the last frame (tests check the views get the room).
    central_width: f32,
}

impl std::fmt::Debug for ExplorerApp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ExplorerApp")
            .field("view", &self.view)
            .field("state", &self.state)
            .finish_non_exhaustive()
    }
}

const RECENT_KEY: &str = "sdc-explorer/recent";

impl ExplorerApp {
    /// The app for eframe (or the kittest harness).
    pub fn new(cc: &eframe::CreationContext<'_>, config: AppConfig) -> Self {
        let ctx = cc.egui_ctx.clone();
        let recent = cc
            .storage
            .and_then(|s| s.get_string(RECENT_KEY))
            .and_then(|s| serde_json::from_str(&s).ok())
            .unwrap_or_default();
        let mut app = Self::with_wake(config, Arc::new(move || ctx.request_repaint()));
        app.state.set_recent(recent);
        app
    }

    /// The app with a custom repaint hook (tests).
    pub fn with_wake(config: AppConfig, wake: Arc<dyn Fn() + Send + Sync>) -> Self {
        Self {
            state: State::new(config, wake),
            view: View::Images,
            views: Views::default(),
            controls: panels::Controls::default(),
            textures: Textures::default(),
            xform: ViewXform::default(),
            views_scene: 0,
            central_width: 0.0,
        }
    }

    // ----- state -----

    pub fn state(&self) -> &State {
        &self.state
    }

    pub fn state_mut(&mut self) -> &mut State {
        &mut self.state
    }

    pub fn config(&self) -> &AppConfig {
        &self.state.config
    }

    pub fn scene(&self) -> Option<&Scene> {
        self.state.scene().map(|s| &**s)
    }

    /// Any job running (or anything requested and not yet done)?
    pub fn busy(&self) -> bool {
        self.state.busy()
    }

    pub fn described(&self) -> &BTreeMap<String, Arc<Described>> {
        self.state.described()
    }

    pub fn matched(&self) -> &BTreeMap<MatchKey, Arc<Matched>> {
        self.state.matched()
    }

    pub fn curves(&self) -> Option<&Curves> {
        self.state.curves()
    }

    pub fn errors(&self) -> &[String] {
        self.state.errors()
    }

    /// The selected pixel of the cost view.
    pub fn pixel(&self) -> Option<(usize, usize)> {
        self.state.pixel()
    }

    /// Width of the central view (images, maps, plots) in the last frame drawn.
    pub fn central_width(&self) -> f32 {
        self.central_width
    }

    /// Writes out what was streamed to Rerun (headless runs end with this).
    pub fn flush_rerun(&self) {
        self.state.flush_rerun();
    }

    /// Runs commands: the view switch here, the rest by the state.
    pub fn execute(&mut self, commands: Vec<Command>) {
        for c in commands {
            match c {
                Command::ShowView(v) => self.view = v,
                other => self.state.apply(other),
            }
        }
    }

    // ----- UI -----

    /// The whole UI (called by eframe each frame, and by the headless harness).
    pub fn show(&mut self, ui: &mut Ui) {
        self.state.poll();
        // A new scene: the views' caches and the zoom belong to the old one.
        let scene_id = self.state.scene().map_or(0, |s| Arc::as_ptr(s) as usize);
        if scene_id != self.views_scene {
            self.views = Views::default();
            self.xform = ViewXform::default();
            self.views_scene = scene_id;
        }
        self.textures.sync(self.state.revision());
        let mut commands = dropped_files(ui.ctx());
        egui::Panel::top("top").show(ui, |ui| {
            panels::top_bar_ui(ui, &self.state, self.view, &mut commands);
        });
        // The controls never take the views' room: a fixed range (resizable within it), and
        // every label in them truncates instead of widening the panel (a long file path in a
        // job label used to push it past half the window, and egui keeps a panel's width).
        egui::Panel::left("controls")
            .resizable(true)
            .default_size(230.0)
            .size_range(180.0..=CONTROLS_MAX_WIDTH)
            .show(ui, |ui| {
                egui::ScrollArea::vertical().show(ui, |ui| {
                    self.controls.controls_ui(ui, &self.state, &mut commands);
                });
            });
        if !self.state.errors().is_empty() {
            egui::Panel::bottom("errors").show(ui, |ui| {
                panels::errors_ui(ui, self.state.errors(), &mut commands);
            });
        }
        egui::CentralPanel::default().show(ui, |ui| {
            self.central_width = ui.max_rect().width();
            let Some(scene) = self.state.scene().cloned() else {
                ui.centered_and_justified(|ui| {
                    if self.state.is_loading() {
                        ui.spinner();
                    } else {
                        ui.label("Open a stereo or flow pair (buttons above, or drop files here).");
                    }
                });
                return;
            };
            let mut cx = ViewCx {
                state: &self.state,
                scene: &scene,
                textures: &mut self.textures,
                xform: &mut self.xform,
                commands: &mut commands,
            };
            let view = self.views.get(self.view);
            egui::ScrollArea::both()
                .auto_shrink(false)
                .show(ui, |ui| view.ui(ui, &mut cx));
        });
        self.execute(commands);
        if self.state.busy() {
            ui.ctx()
                .request_repaint_after(std::time::Duration::from_millis(100));
        }
    }
}

/// A load command for files dropped on the window.
fn dropped_files(ctx: &egui::Context) -> Vec<Command> {
    let dropped: Vec<PathBuf> = ctx.input(|i| {
        i.raw
            .dropped_files
            .iter()
            .map(|f| f.path().to_path_buf())
            .filter(|p| !p.as_os_str().is_empty())
            .collect()
    });
    if let Some(files) = features_from_paths(&dropped) {
        return vec![Command::AddFeatures(files)];
    }
    source_from_paths(dropped)
        .map(Command::Load)
        .into_iter()
        .collect()
}

/// Feature files of the loaded pair from two dropped `.npy` files: first and second sorted
/// by name (`im2… < im6…`, `first < second`, `left < right`).
pub fn features_from_paths(paths: &[PathBuf]) -> Option<crate::compute::FeatureFiles> {
    let npy = |p: &PathBuf| p.extension().is_some_and(|e| e.eq_ignore_ascii_case("npy"));
    if paths.len() != 2 || !paths.iter().all(npy) {
        return None;
    }
    let mut sorted = paths.to_vec();
    sorted.sort();
    let [first, second]: [PathBuf; 2] = sorted.try_into().ok()?;
    Some(crate::compute::FeatureFiles::new(first, second, None))
}

/// A scene from dropped / picked paths: one folder (or `.toml`) → that scene; two or three
/// files → first, second (sorted by name) and ground truth (a `.pfm`/`.flo` or a name with
/// "disp"/"flow"/"gt").
pub fn source_from_paths(mut paths: Vec<PathBuf>) -> Option<SceneSource> {
    if paths.len() == 1 {
        return Some(SceneSource::Dir(paths.remove(0)));
    }
    if paths.len() < 2 {
        return None;
    }
    let is_gt = |p: &PathBuf| {
        let n = p
            .file_name()
            .map(|n| n.to_string_lossy().to_lowercase())
            .unwrap_or_default();
        n.ends_with(".pfm")
            || n.ends_with(".flo")
            || n.contains("disp")
            || n.contains("flow")
            || n.contains("gt")
    };
    let (mut gt, mut imgs): (Vec<PathBuf>, Vec<PathBuf>) = paths.into_iter().partition(is_gt);
    imgs.sort();
    if imgs.len() < 2 {
        return None;
    }
    Some(SceneSource::Files {
        first: imgs.remove(0),
        second: imgs.remove(0),
        gt: gt.pop(),
        gt_scale: None,
    })
}

impl eframe::App for ExplorerApp {
    fn ui(&mut self, ui: &mut Ui, _frame: &mut eframe::Frame) {
        self.show(ui);
    }

    fn save(&mut self, storage: &mut dyn eframe::Storage) {
        if let Ok(s) = serde_json::to_string(self.state.recent()) {
            storage.set_string(RECENT_KEY, s);
        }
    }
}

/// Opens the desktop window.
pub fn run_native(config: AppConfig) -> anyhow::Result<()> {
    let options = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default()
            .with_inner_size([1400.0, 900.0])
            .with_drag_and_drop(true)
            .with_title("SDC Explorer"),
        renderer: eframe::Renderer::Wgpu,
        ..Default::default()
    };
    eframe::run_native(
        "SDC Explorer",
        options,
        Box::new(move |cc| Ok(Box::new(ExplorerApp::new(cc, config)))),
    )
    .map_err(|e| {
        let text = e.to_string();
        if text.contains("DISPLAY") {
            anyhow::anyhow!(
                "could not open the window: no display (neither DISPLAY nor WAYLAND_DISPLAY is set); render offscreen with --headless --out DIR"
            )
        } else {
            anyhow::anyhow!("could not open the window: {text}")
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dropped_paths_become_scenes() {
        let p = |s: &str| PathBuf::from(s);
        assert_eq!(
            source_from_paths(vec![p("/d/scene")]),
            Some(SceneSource::Dir(p("/d/scene")))
        );
        assert_eq!(
            source_from_paths(vec![p("b.png"), p("disp0.pfm"), p("a.png")]),
            Some(SceneSource::Files {
                first: p("a.png"),
                second: p("b.png"),
                gt: Some(p("disp0.pfm")),
                gt_scale: None,
            })
        );
        assert_eq!(source_from_paths(vec![p("a.png"), p("gt.pfm")]), None);
        assert_eq!(source_from_paths(vec![]), None);
        // Two .npy files are feature files of the loaded pair, first by name.
        let f = features_from_paths(&[p("/f/im6.mine.npy"), p("/f/im2.mine.npy")]).expect("npy");
        assert_eq!(
            (f.name.as_str(), f.first),
            ("im2.mine", p("/f/im2.mine.npy"))
        );
        assert!(features_from_paths(&[p("a.npy"), p("b.png")]).is_none());
        assert!(features_from_paths(&[p("a.npy")]).is_none());
    }
}
