//! The SDC Explorer desktop app (eframe, wgpu renderer). All computation runs in background
//! [`jobs`]; the UI only polls results, so no frame waits on compute. The same [`ExplorerApp`]
//! is rendered offscreen by `--headless` (see [`crate::headless`]).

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
use widgets::{image_view, ViewXform};

/// Widest the controls panel gets (points).
pub const CONTROLS_MAX_WIDTH: f32 = 320.0;

/// The matchers that apply to a task, by name, in menu order (the engine's registry; flow
/// matchers are each followed by the interpolation).
pub fn matchers_for(task: Task) -> Vec<&'static str> {
    Matcher::for_task(task).map(Matcher::name).collect()
}

/// Colours per descriptor, used consistently in plots and markers.
pub fn descriptor_colour(name: &str) -> Color32 {
    match name {
        "sdc" => Color32::from_rgb(230, 60, 60),
        "tiny" => Color32::from_rgb(240, 150, 40),
        "census" => Color32::from_rgb(70, 130, 240),
        "brief" => Color32::from_rgb(150, 90, 230),
        "sift" => Color32::from_rgb(40, 190, 90),
        "daisy" => Color32::from_rgb(30, 190, 200),
        _ => Color32::from_rgb(200, 200, 80),
    }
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

    fn pending_work(&self) -> bool {
        self.scene.is_some()
            && (self
                .want_described
                .iter()
                .any(|d| !self.described.contains_key(d) && !self.failed.contains(d))
                || self.want_matched.iter().any(|k| {
                    self.scene
                        .as_ref()
                        .is_some_and(|s| matchers_for(s.task).contains(&k.1.as_str()))
                        && !self.matched.contains_key(k)
                        && !self.failed.contains(&k.0)
                        && !self.failed.contains(&match_id(k))
                })
                || (self.want_curves && self.curves.is_none() && !self.failed.contains("curves")))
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

    /// Starts loading `source`, dropping everything computed for the previous scene.
    pub fn load(&mut self, source: SceneSource) {
        for j in self.describing.values() {
            j.progress.cancel();
        }
        for j in self.matching.values() {
            j.progress.cancel();
        }
        self.describing.clear();
        self.matching.clear();
        self.described.clear();
        self.matched.clear();
        self.curves = None;
        self.curves_job = None;
        self.failed.clear();
        self.textures.clear();
        self.diff = (None, None);
        self.diff_cache = None;
        self.xform = ViewXform::default();
        self.scene = None;
        self.source = source.clone();
        let wake = self.wake.clone();
        self.loading = Some(Job::spawn(
            format!("loading {}", source.short_label()),
            move || wake(),
            move |_| compute::load(&source),
        ));
    }

    fn options_for(&self, name: &str) -> DescriptorOptions {
        let weights = self
            .weights_text
            .get(name)
            .map(|s| s.trim())
            .filter(|s| !s.is_empty())
            .map(PathBuf::from);
        DescriptorOptions {
            weights,
            ..DescriptorOptions::default()
        }
    }

    /// Asks for every ticked descriptor and every ticked descriptor × matcher that applies to
    /// the scene's task (a stereo matcher ticked for a stereo scene stays ticked, unused, on a
    /// flow scene).
    pub fn request_compute(&mut self) {
        self.failed.clear();
        // Before the scene has loaded everything ticked is wanted; scheduling skips the rest.
        let task = self.scene.as_ref().map(|s| s.task);
        for d in &self.selected_descriptors {
            self.want_described.insert(d.clone());
            for m in &self.selected_matchers {
                if task.is_none_or(|t| matchers_for(t).contains(&m.as_str())) {
                    self.want_matched.insert((d.clone(), m.clone()));
                }
            }
        }
    }

    pub fn request_curves(&mut self) {
        self.failed.remove("curves");
        self.curves = None;
        self.want_curves = true;
        for d in &self.selected_descriptors {
            self.want_described.insert(d.clone());
        }
    }

    fn forget_descriptor(&mut self, name: &str) {
        self.described.remove(name);
        self.matched.retain(|k, _| k.0 != name);
        self.textures
            .retain(|k, _| !k.contains(&format!(":{name}:")));
        self.curves = None;
    }

    /// Collects finished jobs and starts the ones whose inputs are ready.
    pub fn poll(&mut self) {
        if let Some(job) = &self.loading {
            if let Poll::Done(r) = job.poll() {
                self.loading = None;
                match r {
                    Ok(scene) => {
                        if let Some((x, y)) = self.pixel {
                            if x >= scene.width() || y >= scene.height() {
                                self.errors.push(format!(
                                    "--pixel {x},{y} is outside the {}x{} image; using its centre",
                                    scene.width(),
                                    scene.height()
                                ));
                                self.pixel = None;
                            }
                        }
                        if self.pixel.is_none() {
                            self.pixel = Some((scene.width() / 2, scene.height() / 2));
                        }
                        if let Some(r) = &self.rerun {
                            r.scene(&scene);
                        }
                        self.scene = Some(Arc::new(scene));
                        let s = self.source.clone();
                        self.recent.retain(|r| *r != s);
                        self.recent.insert(0, s);
                        self.recent.truncate(8);
                    }
                    Err(e) => self
                        .errors
                        .push(format!("loading {}: {e}", self.source.label())),
                }
            }
        }
        if let Some(job) = &self.picking {
            if let Poll::Done(r) = job.poll() {
                self.picking = None;
                match r {
                    Ok(Some(src)) => self.load(src),
                    Ok(None) => {}
                    Err(e) => self.errors.push(e),
                }
            }
        }
        for (k, r) in take_finished(&mut self.describing) {
            match r {
                Ok(d) => {
                    if let Some(r) = &self.rerun {
                        r.described(&d);
                        self.rerun_pixel = None;
                    }
                    self.described.insert(k, Arc::new(d));
                }
                Err(e) => {
                    self.errors.push(format!("{k}: {e}"));
                    self.failed.insert(k);
                }
            }
        }
        for (k, r) in take_finished(&mut self.matching) {
            match r {
                Ok(m) => {
                    if let Some(r) = &self.rerun {
                        r.matched(&m);
                    }
                    self.matched.insert(k, Arc::new(m));
                }
                Err(e) => {
                    self.errors.push(format!("{} + {}: {e}", k.0, k.1));
                    self.failed.insert(match_id(&k));
                }
            }
        }
        if let Some(job) = &self.curves_job {
            if let Poll::Done(r) = job.poll() {
                self.curves_job = None;
                match r {
                    Ok(c) => self.curves = Some(c),
                    Err(e) => {
                        self.errors.push(format!("curves: {e}"));
                        self.failed.insert("curves".into());
                    }
                }
            }
        }
        self.schedule();
        self.stream_costs();
    }

    /// Streams the selected pixel's cost curves (stereo) when the pixel or the descriptors change.
    fn stream_costs(&mut self) {
        let (Some(r), Some(scene), Some((x, y))) = (&self.rerun, &self.scene, self.pixel) else {
            return;
        };
        if self.rerun_pixel == Some((x, y))
            || scene.task != Task::Stereo
            || self.described.is_empty()
        {
            return;
        }
        let max_disp = eval::default_max_disp(scene);
        for (name, d) in &self.described {
            r.cost_curve(
                name,
                (x, y),
                &analysis::stereo_cost_curve(&d.first, &d.second, x, y, max_disp),
            );
        }
        self.rerun_pixel = Some((x, y));
    }

    /// Writes out what was streamed to Rerun (headless runs end with this).
    pub fn flush_rerun(&self) {
        if let Some(r) = &self.rerun {
            r.flush();
        }
    }

    fn schedule(&mut self) {
        let Some(scene) = self.scene.clone() else {
            return;
        };
        let needed: BTreeSet<String> = self
            .want_described
            .iter()
            .cloned()
            .chain(self.want_matched.iter().map(|k| k.0.clone()))
            .collect();
        for d in needed {
            if self.described.contains_key(&d)
                || self.describing.contains_key(&d)
                || self.failed.contains(&d)
            {
                continue;
            }
            let (s, name, opts, wake) = (
                scene.clone(),
                d.clone(),
                self.options_for(&d),
                self.wake.clone(),
            );
            self.describing.insert(
                d.clone(),
                Job::spawn(
                    format!("describing with {d}"),
                    move || wake(),
                    move |p| compute::describe(&s, &name, &opts, p),
                ),
            );
        }
        let max_disp = eval::default_max_disp(&scene);
        for k in self.want_matched.clone() {
            if self.matched.contains_key(&k)
                || self.matching.contains_key(&k)
                || self.failed.contains(&match_id(&k))
            {
                continue;
            }
            let Some(d) = self.described.get(&k.0).cloned() else {
                continue;
            };
            if !matchers_for(scene.task).contains(&k.1.as_str()) {
                continue;
            }
            let (s, m, wake) = (scene.clone(), k.1.clone(), self.wake.clone());
            let opts = self.options_for(&k.0);
            self.matching.insert(
                k.clone(),
                Job::spawn(
                    format!("{} + {}", k.0, k.1),
                    move || wake(),
                    move |p| compute::run_matcher(&s, &d, &m, max_disp, &opts, p),
                ),
            );
        }
        if self.want_curves
            && self.curves.is_none()
            && self.curves_job.is_none()
            && !self.failed.contains("curves")
        {
            let sel: Vec<Arc<Described>> = self
                .selected_descriptors
                .iter()
                .filter_map(|d| self.described.get(d).cloned())
                .collect();
            let waiting = self
                .selected_descriptors
                .iter()
                .any(|d| !self.described.contains_key(d) && !self.failed.contains(d));
            if !waiting && !sel.is_empty() {
                let (s, wake, n) = (scene.clone(), self.wake.clone(), self.config.curve_triplets);
                self.curves_job = Some(Job::spawn(
                    "curves",
                    move || wake(),
                    move |p| compute::curves(&s, &sel, n, p),
                ));
            }
        }
    }

    // ----- textures -----

    fn texture(
        &mut self,
        ctx: &egui::Context,
        key: &str,
        img: impl FnOnce() -> Image<u8>,
    ) -> TextureHandle {
        if let Some(t) = self.textures.get(key) {
            return t.clone();
        }
        let max = ctx.input(|i| i.max_texture_side).max(256);
        let tex = ctx.load_texture(
            key,
            widgets::color_image(&img(), max),
            TextureOptions::NEAREST,
        );
        self.textures.insert(key.to_string(), tex.clone());
        tex
    }

    /// Textures of the scene's two input images.
    fn pair_textures(
        &mut self,
        ctx: &egui::Context,
        scene: &Scene,
    ) -> (TextureHandle, TextureHandle) {
        (
            self.texture(ctx, "img:first", || widgets::to_u8(&scene.first)),
            self.texture(ctx, "img:second", || widgets::to_u8(&scene.second)),
        )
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

    fn top_bar(&mut self, ui: &mut Ui) {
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

    fn controls(&mut self, ui: &mut Ui) {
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

    fn error_panel(&mut self, ui: &mut Ui) {
        let mut clear = false;
        ui.horizontal(|ui| {
            ui.colored_label(Color32::from_rgb(230, 80, 80), "Errors");
            if ui.small_button("dismiss").clicked() {
                clear = true;
            }
        });
        for e in self.errors.iter().rev().take(4) {
            ui.label(RichText::new(e).color(Color32::from_rgb(230, 120, 120)));
        }
        if clear {
            self.errors.clear();
        }
    }

    fn images_view(&mut self, ui: &mut Ui) {
        let Some(scene) = self.scene.clone() else {
            return;
        };
        let ctx = ui.ctx().clone();
        let w = (ui.available_width() / 2.0 - 8.0).max(64.0);
        let size = (scene.width(), scene.height());
        let (t1, t2) = self.pair_textures(&ctx, &scene);
        let (a, b) = match scene.task {
            Task::Stereo => ("left", "right"),
            Task::Flow => ("first", "second"),
        };
        ui.horizontal(|ui| {
            ui.vertical(|ui| {
                ui.label(a);
                image_view(ui, &t1, size, w, &mut self.xform, "first image");
            });
            ui.vertical(|ui| {
                ui.label(b);
                image_view(ui, &t2, size, w, &mut self.xform, "second image");
            });
        });
        if let Some(gt) = &scene.gt {
            let max_disp = eval::default_max_disp(&scene) as f32;
            let tex = self.texture(&ctx, "img:gt", || match scene.task {
                Task::Stereo => viz::colorize_disparity(
                    gt,
                    viz::Range::Fixed {
                        min: 0.0,
                        max: max_disp,
                    },
                ),
                Task::Flow => viz::colorize_flow(gt, None),
            });
            ui.label("ground truth");
            image_view(ui, &tex, size, w, &mut self.xform, "ground truth");
        }
        ui.label(
            RichText::new("scroll: zoom · drag: pan · double-click: reset (all views follow)")
                .weak(),
        );
    }

    fn features_view(&mut self, ui: &mut Ui) {
        let Some(scene) = self.scene.clone() else {
            return;
        };
        if self.described.is_empty() {
            ui.label("No descriptor computed yet: tick descriptors and press Compute.");
            return;
        }
        ui.label("3 leading principal components as RGB; one projection per descriptor, fitted on both images, so corresponding pixels get the same colour.");
        let ctx = ui.ctx().clone();
        let w = (ui.available_width() / 2.0 - 8.0).max(64.0);
        let size = (scene.width(), scene.height());
        for (name, d) in self.described.clone() {
            ui.label(
                RichText::new(format!("{name} ({}-d)", d.first.dim()))
                    .color(descriptor_colour(&name))
                    .strong(),
            );
            let t1 = self.texture(&ctx, &format!("pca:{name}:0"), || d.pca[0].clone());
            let t2 = self.texture(&ctx, &format!("pca:{name}:1"), || d.pca[1].clone());
            ui.horizontal(|ui| {
                image_view(
                    ui,
                    &t1,
                    size,
                    w,
                    &mut self.xform,
                    &format!("{name} PCA first"),
                );
                image_view(
                    ui,
                    &t2,
                    size,
                    w,
                    &mut self.xform,
                    &format!("{name} PCA second"),
                );
            });
        }
    }

    fn costs_view(&mut self, ui: &mut Ui) {
        let Some(scene) = self.scene.clone() else {
            return;
        };
        let ctx = ui.ctx().clone();
        let w = (ui.available_width() / 2.0 - 8.0).max(64.0);
        let size = (scene.width(), scene.height());
        let (t1, t2) = self.pair_textures(&ctx, &scene);
        ui.label(
            "Hover over the first image for a pixel's matching costs per computed descriptor; click to pin it.",
        );
        let pixel = self.hover.or(self.pixel);
        let gt = pixel.and_then(|(x, y)| compute::gt_at(&scene, x, y));
        let max_disp = eval::default_max_disp(&scene);
        // Best match per descriptor.
        let mut curves: Vec<(String, Vec<f32>)> = Vec::new();
        let mut maps: Vec<(String, Image<f32>)> = Vec::new();
        if let Some((x, y)) = pixel {
            for (name, d) in &self.described {
                match scene.task {
                    Task::Stereo => curves.push((
                        name.clone(),
                        analysis::stereo_cost_curve(&d.first, &d.second, x, y, max_disp),
                    )),
                    Task::Flow => maps.push((
                        name.clone(),
                        analysis::flow_cost_map(&d.first, &d.second, x, y, self.flow_radius),
                    )),
                }
            }
        }
        let best: Vec<(String, f32, f32)> = match scene.task {
            Task::Stereo => curves
                .iter()
                .filter_map(|(n, c)| {
                    let (dx, _) = analysis::argmin(c)?;
                    let (x, y) = pixel?;
                    Some((n.clone(), x as f32 - dx as f32, y as f32))
                })
                .collect(),
            Task::Flow => maps
                .iter()
                .filter_map(|(n, m)| {
                    let (i, _) = analysis::argmin(m.as_slice())?;
                    let (x, y) = pixel?;
                    let r = self.flow_radius as f32;
                    Some((
                        n.clone(),
                        x as f32 + (i % m.width()) as f32 - r,
                        y as f32 + (i / m.width()) as f32 - r,
                    ))
                })
                .collect(),
        };
        ui.horizontal(|ui| {
            ui.vertical(|ui| {
                let v = image_view(ui, &t1, size, w, &mut self.xform, "first image");
                if v.response.clicked() {
                    if let Some(p) = v
                        .response
                        .interact_pointer_pos()
                        .and_then(|p| v.pixel_at(p))
                    {
                        self.pixel = Some(p);
                    }
                }
                let hovered = v.hovered_pixel();
                if hovered != self.hover {
                    self.hover = hovered;
                    ui.ctx().request_repaint();
                }
                if let (Some((x, y)), Some(_)) = (self.pixel, hovered) {
                    v.mark(ui, x as f32, y as f32, Color32::from_gray(150));
                }
                if let Some((x, y)) = pixel {
                    v.mark(ui, x as f32, y as f32, Color32::YELLOW);
                }
            });
            ui.vertical(|ui| {
                let v = image_view(ui, &t2, size, w, &mut self.xform, "second image");
                if let (Some((x, y)), Some(g)) = (pixel, &gt) {
                    let (gx, gy) = match scene.task {
                        Task::Stereo => (x as f32 - g[0], y as f32),
                        Task::Flow => (x as f32 + g[0], y as f32 + g[1.min(g.len() - 1)]),
                    };
                    v.mark(ui, gx, gy, Color32::WHITE);
                }
                for (n, bx, by) in &best {
                    v.mark(ui, *bx, *by, descriptor_colour(n));
                }
            });
        });
        match pixel {
            Some((x, y)) => {
                ui.label(format!(
                    "pixel ({x}, {y}){}",
                    match (&gt, scene.task) {
                        (Some(g), Task::Stereo) =>
                            format!(" · GT disparity {:.2} (white marker)", g[0]),
                        (Some(g), Task::Flow) => format!(
                            " · GT flow ({:.2}, {:.2}) (white marker)",
                            g[0],
                            g[1.min(g.len() - 1)]
                        ),
                        (None, _) => " · no GT here".to_string(),
                    }
                ));
            }
            None => {
                ui.label("no pixel selected");
            }
        }
        if self.described.is_empty() {
            ui.label("No descriptor computed yet: tick descriptors and press Compute.");
            return;
        }
        match scene.task {
            Task::Stereo => {
                use egui_plot::{Legend, Line, Plot, PlotPoints, Points, VLine};
                Plot::new("cost-curves")
                    .legend(Legend::default())
                    .height(260.0)
                    .x_axis_label("disparity")
                    .y_axis_label("cost (normalised per descriptor)")
                    .show(ui, |p| {
                        for (name, c) in &curves {
                            let finite: Vec<f32> =
                                c.iter().copied().filter(|v| v.is_finite()).collect();
                            let lo = finite.iter().copied().fold(f32::INFINITY, f32::min);
                            let hi = finite.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                            let span = (hi - lo).max(1e-9);
                            let pts: Vec<[f64; 2]> = c
                                .iter()
                                .enumerate()
                                .filter(|(_, v)| v.is_finite())
                                .map(|(d, v)| [d as f64, f64::from((v - lo) / span)])
                                .collect();
                            let col = descriptor_colour(name);
                            p.line(Line::new(name.clone(), PlotPoints::from(pts)).color(col));
                            if let Some((d, v)) = analysis::argmin(c) {
                                p.points(
                                    Points::new(
                                        format!("{name} best"),
                                        vec![[d as f64, f64::from((v - lo) / span)]],
                                    )
                                    .radius(5.0)
                                    .color(col),
                                );
                            }
                        }
                        if let Some(g) = &gt {
                            p.vline(
                                VLine::new("ground truth", f64::from(g[0])).color(Color32::WHITE),
                            );
                        }
                    });
            }
            Task::Flow => {
                ui.horizontal(|ui| {
                    ui.label("search radius");
                    ui.add(egui::Slider::new(&mut self.flow_radius, 4..=64));
                });
                ui.horizontal_wrapped(|ui| {
                    for (name, m) in &maps {
                        let img = viz::colorize_disparity(m, viz::Range::Auto);
                        let tex = ctx.load_texture(
                            format!("costmap:{name}"),
                            widgets::color_image(&img, 4096),
                            TextureOptions::NEAREST,
                        );
                        ui.vertical(|ui| {
                            ui.colored_label(descriptor_colour(name), name.as_str());
                            let mut x = ViewXform::default();
                            let v = image_view(
                                ui,
                                &tex,
                                (m.width(), m.height()),
                                160.0,
                                &mut x,
                                &format!("{name} cost map"),
                            );
                            let r = self.flow_radius as f32;
                            if let Some(g) = &gt {
                                v.mark(ui, r + g[0], r + g[1.min(g.len() - 1)], Color32::WHITE);
                            }
                        });
                    }
                });
                ui.label(
                    RichText::new("cost maps over the search window (dark = low cost); white = GT")
                        .weak(),
                );
            }
        }
    }

    fn matchers_view(&mut self, ui: &mut Ui) {
        let Some(scene) = self.scene.clone() else {
            return;
        };
        if self.matched.is_empty() {
            ui.label("No matcher run yet: tick descriptors and matchers and press Compute.");
            return;
        }
        let ctx = ui.ctx().clone();
        let descs: Vec<String> = self
            .matched
            .keys()
            .map(|k| k.0.clone())
            .collect::<BTreeSet<_>>()
            .into_iter()
            .collect();
        let ms: Vec<String> = self
            .matched
            .keys()
            .map(|k| k.1.clone())
            .collect::<BTreeSet<_>>()
            .into_iter()
            .collect();
        let cell_w = ((ui.available_width() - 120.0) / (ms.len() * 2).max(1) as f32 - 8.0)
            .clamp(64.0, 420.0);
        let size = (scene.width(), scene.height());
        egui::Grid::new("matcher-grid")
            .spacing([8.0, 8.0])
            .show(ui, |ui| {
                ui.label("");
                for m in &ms {
                    let what = if scene.task == Task::Flow {
                        "interpolated flow"
                    } else {
                        "disparity"
                    };
                    ui.strong(format!("{m}: {what}"));
                    ui.strong(format!("{m}: error"));
                }
                ui.end_row();
                for d in &descs {
                    ui.colored_label(descriptor_colour(d), RichText::new(d).strong());
                    for m in &ms {
                        let key = (d.clone(), m.clone());
                        match self.matched.get(&key).cloned() {
                            Some(r) => {
                                let t = self
                                    .texture(&ctx, &format!("disp:{d}:{m}"), || r.colour.clone());
                                ui.vertical(|ui| {
                                    let v = image_view(
                                        ui,
                                        &t,
                                        size,
                                        cell_w,
                                        &mut self.xform,
                                        &format!(
                                            "{d} {m} {}",
                                            if scene.task == Task::Flow {
                                                "flow"
                                            } else {
                                                "disparity"
                                            }
                                        ),
                                    );
                                    v.response
                                        .on_hover_text(metrics_line(r.regions.all.as_ref()));
                                    ui.label(metrics_line(r.regions.all.as_ref()));
                                    for (stage, reg) in &r.stages {
                                        ui.label(
                                            RichText::new(format!(
                                                "{stage}: {}",
                                                metrics_line(reg.all.as_ref())
                                            ))
                                            .small(),
                                        );
                                    }
                                });
                                match &r.error {
                                    Some(e) => {
                                        let t = self
                                            .texture(&ctx, &format!("err:{d}:{m}"), || e.clone());
                                        // Top-aligned like the disparity cell beside it.
                                        ui.vertical(|ui| {
                                            image_view(
                                                ui,
                                                &t,
                                                size,
                                                cell_w,
                                                &mut self.xform,
                                                &format!("{d} {m} error"),
                                            );
                                        });
                                    }
                                    None => {
                                        ui.label("no GT");
                                    }
                                }
                            }
                            None => {
                                ui.label("…");
                                ui.label("");
                            }
                        }
                    }
                    ui.end_row();
                }
            });
        ui.separator();
        ui.strong("Metrics (3 px threshold)");
        egui::Grid::new("metrics-table")
            .striped(true)
            .show(ui, |ui| {
                for h in [
                    "descriptor",
                    "matcher",
                    "EPE all",
                    "bad3 all %",
                    "bad3 noc %",
                    "density %",
                    "match s",
                ] {
                    ui.strong(h);
                }
                ui.end_row();
                for ((d, m), r) in &self.matched {
                    let all = r.regions.all.as_ref();
                    ui.colored_label(descriptor_colour(d), d.as_str());
                    ui.label(m.as_str());
                    ui.label(fmt_opt(all.and_then(|a| a.epe), 3));
                    ui.label(fmt_opt(all.map(|a| a.bad_all), 2));
                    ui.label(fmt_opt(r.regions.noc.as_ref().map(|a| a.bad_all), 2));
                    ui.label(fmt_opt(all.map(|a| a.density), 1));
                    ui.label(format!("{:.2}", r.seconds));
                    ui.end_row();
                }
            });
        if scene.gt.is_some() && self.matched.len() >= 2 {
            self.difference_view(ui, &scene);
        }
    }

    fn difference_view(&mut self, ui: &mut Ui, scene: &Scene) {
        ui.separator();
        ui.strong("Difference: where B fixed (green) or broke (red) pixels of A");
        let keys: Vec<MatchKey> = self.matched.keys().cloned().collect();
        if self.diff.0.is_none() {
            self.diff.0 = keys.first().cloned();
        }
        if self.diff.1.is_none() {
            self.diff.1 = keys.get(1).cloned();
        }
        ui.horizontal(|ui| {
            for (label, slot) in [("A", &mut self.diff.0), ("B", &mut self.diff.1)] {
                let text = slot
                    .as_ref()
                    .map(|k| format!("{} + {}", k.0, k.1))
                    .unwrap_or_default();
                egui::ComboBox::from_label(label)
                    .selected_text(text)
                    .show_ui(ui, |ui| {
                        for k in &keys {
                            ui.selectable_value(
                                slot,
                                Some(k.clone()),
                                format!("{} + {}", k.0, k.1),
                            );
                        }
                    });
            }
        });
        let (Some(a), Some(b)) = (self.diff.0.clone(), self.diff.1.clone()) else {
            return;
        };
        let (Some(ra), Some(rb), Some(gt)) = (
            self.matched.get(&a),
            self.matched.get(&b),
            scene.gt.as_ref(),
        ) else {
            return;
        };
        let fresh = !matches!(&self.diff_cache, Some((ca, cb, _, _)) if *ca == a && *cb == b);
        if fresh {
            let (img, counts) =
                analysis::difference_map(&ra.map, &rb.map, gt, scene.valid.as_ref(), 3.0);
            self.textures.remove("diff");
            self.diff_cache = Some((a.clone(), b.clone(), img, counts));
        }
        let Some((_, _, img, counts)) = self.diff_cache.clone() else {
            return;
        };
        ui.label(format!(
            "B fixed {} px, broke {} px; both right {}, both wrong {}",
            counts.fixed, counts.broken, counts.both_good, counts.both_bad
        ));
        let ctx = ui.ctx().clone();
        let t = self.texture(&ctx, "diff", || img);
        let w = (ui.available_width() / 2.0).max(64.0);
        image_view(
            ui,
            &t,
            (scene.width(), scene.height()),
            w,
            &mut self.xform,
            "difference",
        );
    }

    fn curves_view(&mut self, ui: &mut Ui) {
        let Some(curves) = self.curves.clone() else {
            if self.curves_job.is_some() || self.want_curves {
                ui.horizontal(|ui| {
                    ui.spinner();
                    ui.label("computing triplet curves…");
                });
            } else {
                ui.label("Press Compute curves to sample triplets from the ground truth and score the ticked descriptors.");
            }
            return;
        };
        egui::Grid::new("curve-table").striped(true).show(ui, |ui| {
            for h in ["descriptor", "accuracy %", "AUC", "FPR@95", "triplets"] {
                ui.strong(h);
            }
            ui.end_row();
            for (name, r) in &curves {
                ui.colored_label(descriptor_colour(name), name.as_str());
                ui.label(format!("{:.2}", r.accuracy));
                ui.label(format!("{:.4}", r.auc));
                ui.label(format!("{:.4}", r.fpr95));
                ui.label(r.triplets.to_string());
                ui.end_row();
            }
        });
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
            curve_plot(
                ui,
                "ROC",
                w,
                ("false positive rate", "true positive rate"),
                &roc,
            );
            curve_plot(
                ui,
                "Robustness (candidates at distance r beaten by the match)",
                w,
                ("r (px)", "%"),
                &robustness,
            );
        });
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

fn fmt_opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("-".into(), |v| format!("{v:.digits$}"))
}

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
