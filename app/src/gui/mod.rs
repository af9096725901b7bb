//! The SDC Explorer desktop app (eframe, wgpu renderer). All computation runs in background
//! [`jobs`]; the UI only polls results, so no frame waits on compute. The same [`ExplorerApp`]
//! is rendered offscreen by `--headless` (see [`crate::headless`]).

mod panels;
mod state;
mod textures;
pub mod theme;
mod views;
pub mod widgets;

use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use std::sync::Arc;

use egui::{Color32, RichText, TextureHandle, TextureOptions, Ui};
use sdc_engine::analysis;
use sdc_engine::descriptor_eval::DescriptorReport;
use sdc_engine::eval::{self, DescriptorOptions};
use sdc_engine::image::Image;
use sdc_engine::metrics::ErrorMetrics;
use sdc_engine::registry::{DescriptorKind, Matcher};
use sdc_engine::scene::{Scene, Task};
use sdc_engine::viz;

use crate::compute::{self, Described, Matched, SceneSource};
use crate::jobs::{self, Job, Poll};
use theme::descriptor_colour;
use widgets::{image_view, ViewXform};

/// Widest the controls panel gets (points).
pub const CONTROLS_MAX_WIDTH: f32 = 320.0;

/// The matchers that apply to a task, by name, in menu order (the engine's registry; flow
/// matchers are each followed by the interpolation).
pub fn matchers_for(task: Task) -> Vec<&'static str> {
    Matcher::for_task(task).map(Matcher::name).collect()
}

/// The main views.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum View {
    Images,
    Features,
    Costs,
    Matchers,
    Curves,
}

impl View {
    pub const ALL: [View; 5] = [
        View::Images,
        View::Features,
        View::Costs,
        View::Matchers,
        View::Curves,
    ];

    pub fn name(self) -> &'static str {
        match self {
            View::Images => "images",
            View::Features => "features",
            View::Costs => "costs",
            View::Matchers => "matchers",
            View::Curves => "curves",
        }
    }

    fn title(self) -> &'static str {
        match self {
            View::Images => "Images",
            View::Features => "Feature PCA",
            View::Costs => "Match costs",
            View::Matchers => "Matchers",
            View::Curves => "Curves",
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
    /// Weights per learned descriptor (`sdc`, `tiny`).
    pub weights: BTreeMap<String, PathBuf>,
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
            descriptors: vec!["census".into(), "tiny".into()],
            matchers: vec!["wta".into(), "sgm".into(), "elas".into(), "cpm".into()],
            weights: BTreeMap::new(),
            compute_on_start: false,
            pixel: None,
            curve_triplets: 1000,
            rerun: None,
        }
    }
}

type MatchKey = (String, String);

/// One cached flow cost map: what it was computed for (pixel, radius, the feature maps'
/// address), the map and its texture.
struct FlowCost {
    key: (usize, usize, usize, usize),
    map: Image<f32>,
    texture: TextureHandle,
}
type Curves = Vec<(String, DescriptorReport)>;

/// The explorer's state.
pub struct ExplorerApp {
    pub config: AppConfig,
    pub view: View,
    wake: Arc<dyn Fn() + Send + Sync>,
    source: SceneSource,
    scene: Option<Arc<Scene>>,
    loading: Option<Job<Scene>>,
    picking: Option<Job<Option<SceneSource>>>,
    selected_descriptors: BTreeSet<String>,
    selected_matchers: BTreeSet<String>,
    weights_text: BTreeMap<String, String>,
    described: BTreeMap<String, Arc<Described>>,
    describing: BTreeMap<String, Job<Described>>,
    matched: BTreeMap<MatchKey, Arc<Matched>>,
    matching: BTreeMap<MatchKey, Job<Matched>>,
    want_described: BTreeSet<String>,
    want_matched: BTreeSet<MatchKey>,
    want_curves: bool,
    curves: Option<Curves>,
    curves_job: Option<Job<Curves>>,
    failed: BTreeSet<String>,
    pub errors: Vec<String>,
    /// Width of the central view in the last frame (tests check the views get the room).
    central_width: f32,
    /// Selected pixel of the first image (cost view).
    pub pixel: Option<(usize, usize)>,
    /// Pixel under the pointer in the cost view's first image (shown live; a click pins it).
    hover: Option<(usize, usize)>,
    xform: ViewXform,
    textures: BTreeMap<String, TextureHandle>,
    /// Flow cost maps per descriptor for the last pixel / radius / feature map: computed and
    /// uploaded once, not every frame.
    flow_costs: BTreeMap<String, FlowCost>,
    recent: Vec<SceneSource>,
    diff: (Option<MatchKey>, Option<MatchKey>),
    diff_cache: Option<(MatchKey, MatchKey, Image<u8>, analysis::DifferenceCounts)>,
    flow_radius: usize,
    rerun: Option<crate::rerun_out::RerunLog>,
    /// Pixel whose cost curves were last streamed to Rerun.
    rerun_pixel: Option<(usize, usize)>,
}

impl std::fmt::Debug for ExplorerApp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ExplorerApp")
            .field("view", &self.view)
            .field("source", &self.source)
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
        app.recent = recent;
        app
    }

    /// The app with a custom repaint hook (tests).
    pub fn with_wake(config: AppConfig, wake: Arc<dyn Fn() + Send + Sync>) -> Self {
        let mut app = Self {
            view: View::Images,
            wake,
            source: config.source.clone(),
            scene: None,
            loading: None,
            picking: None,
            selected_descriptors: config.descriptors.iter().cloned().collect(),
            selected_matchers: config.matchers.iter().cloned().collect(),
            weights_text: config
                .weights
                .iter()
                .map(|(k, v)| (k.clone(), v.display().to_string()))
                .collect(),
            described: BTreeMap::new(),
            describing: BTreeMap::new(),
            matched: BTreeMap::new(),
            matching: BTreeMap::new(),
            want_described: BTreeSet::new(),
            want_matched: BTreeSet::new(),
            want_curves: false,
            curves: None,
            curves_job: None,
            failed: BTreeSet::new(),
            errors: Vec::new(),
            central_width: 0.0,
            pixel: config.pixel,
            hover: None,
            xform: ViewXform::default(),
            textures: BTreeMap::new(),
            flow_costs: BTreeMap::new(),
            recent: Vec::new(),
            diff: (None, None),
            diff_cache: None,
            flow_radius: 24,
            rerun: None,
            rerun_pixel: None,
            config,
        };
        if let Some(target) = &app.config.rerun {
            match crate::rerun_out::RerunLog::open("sdc_explorer", target) {
                Ok(r) => app.rerun = Some(r),
                Err(e) => app.errors.push(format!("Rerun: {}", crate::error_text(&e))),
            }
        }
        app.load(app.source.clone());
        if app.config.compute_on_start {
            app.request_compute();
            app.want_curves = true;
        }
        app
    }

    // ----- state -----

    pub fn scene(&self) -> Option<&Scene> {
        self.scene.as_deref()
    }

    /// Any job running (or anything requested and not yet done)?
    /// Width of the central view (images, maps, plots) in the last frame drawn.
    pub fn central_width(&self) -> f32 {
        self.central_width
    }

    pub fn busy(&self) -> bool {
        self.loading.is_some()
            || !self.describing.is_empty()
            || !self.matching.is_empty()
            || self.curves_job.is_some()
            || self.pending_work()
    }

    pub fn described(&self) -> &BTreeMap<String, Arc<Described>> {
        &self.described
    }

    pub fn matched(&self) -> &BTreeMap<MatchKey, Arc<Matched>> {
        &self.matched
    }

    pub fn curves(&self) -> Option<&Curves> {
        self.curves.as_ref()
    }

    // ----- UI -----

    /// The whole UI (called by eframe each frame, and by the headless harness).
    pub fn show(&mut self, ui: &mut Ui) {
        self.poll();
        self.handle_drops(ui.ctx());
        egui::Panel::top("top").show(ui, |ui| self.top_bar(ui));
        // The controls never take the views' room: a fixed range (resizable within it), and
        // every label in them truncates instead of widening the panel (a long file path in a
        // job label used to push it past half the window, and egui keeps a panel's width).
        egui::Panel::left("controls")
            .resizable(true)
            .default_size(230.0)
            .size_range(180.0..=CONTROLS_MAX_WIDTH)
            .show(ui, |ui| {
                egui::ScrollArea::vertical().show(ui, |ui| self.controls(ui));
            });
        if !self.errors.is_empty() {
            egui::Panel::bottom("errors").show(ui, |ui| self.error_panel(ui));
        }
        egui::CentralPanel::default().show(ui, |ui| {
            self.central_width = ui.max_rect().width();
            if self.scene.is_none() {
                ui.centered_and_justified(|ui| {
                    if self.loading.is_some() {
                        ui.spinner();
                    } else {
                        ui.label("Open a stereo or flow pair (buttons above, or drop files here).");
                    }
                });
                return;
            }
            egui::ScrollArea::both()
                .auto_shrink(false)
                .show(ui, |ui| match self.view {
                    View::Images => self.images_view(ui),
                    View::Features => self.features_view(ui),
                    View::Costs => self.costs_view(ui),
                    View::Matchers => self.matchers_view(ui),
                    View::Curves => self.curves_view(ui),
                });
        });
        if self.busy() {
            ui.ctx()
                .request_repaint_after(std::time::Duration::from_millis(100));
        }
    }

    fn handle_drops(&mut self, ctx: &egui::Context) {
        let dropped: Vec<PathBuf> = ctx.input(|i| {
            i.raw
                .dropped_files
                .iter()
                .map(|f| f.path().to_path_buf())
                .filter(|p| !p.as_os_str().is_empty())
                .collect()
        });
        if let Some(src) = source_from_paths(dropped) {
            self.load(src);
        }
    }

    fn pick(&mut self, folder: bool) {
        if self.picking.is_some() {
            return;
        }
        let wake = self.wake.clone();
        self.picking = Some(Job::spawn(
            "file dialog",
            move || wake(),
            move |_| {
                Ok(if folder {
                    rfd::FileDialog::new().pick_folder().map(SceneSource::Dir)
                } else {
                    rfd::FileDialog::new()
                        .set_title("Pick the two images (and optionally the ground truth)")
                        .add_filter(
                            "images and ground truth",
                            &["png", "ppm", "pgm", "jpg", "jpeg", "pfm", "flo"],
                        )
                        .pick_files()
                        .and_then(source_from_paths)
                })
            },
        ));
    }

    /// Ticks `names` (descriptors) — used by tests and the headless mode.
    pub fn select_descriptors(&mut self, names: &[&str]) {
        self.selected_descriptors = names.iter().map(|s| s.to_string()).collect();
    }
}

/// Removes the finished jobs of `jobs` and returns their results.
fn take_finished<K: Ord + Clone, T: Send + 'static>(
    jobs: &mut BTreeMap<K, Job<T>>,
) -> Vec<(K, Result<T, String>)> {
    let done: Vec<(K, Result<T, String>)> = jobs
        .iter()
        .filter_map(|(k, j)| match j.poll() {
            Poll::Done(r) => Some((k.clone(), r)),
            Poll::Running => None,
        })
        .collect();
    for (k, _) in &done {
        jobs.remove(k);
    }
    done
}

/// A titled line plot with one coloured series per descriptor.
fn curve_plot(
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

fn match_id(k: &MatchKey) -> String {
    format!("{}+{}", k.0, k.1)
}

use crate::compute::fmt_opt;

fn metrics_line(m: Option<&ErrorMetrics>) -> String {
    match m {
        Some(m) => format!(
            "bad3 {} % · EPE {} · density {:.1} %",
            fmt_opt(Some(m.bad_all), 2),
            fmt_opt(m.epe, 2),
            m.density
        ),
        None => "no ground truth".into(),
    }
}

/// One job with a progress bar; returns true when Cancel was pressed.
fn job_row(ui: &mut Ui, label: &str, p: &jobs::Progress, started: std::time::Instant) -> bool {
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
        if let Ok(s) = serde_json::to_string(&self.recent) {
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
    }
}
