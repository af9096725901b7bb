//! Command-line parsing and the subcommands.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use sdc_engine::descriptor::Descriptor;
use sdc_engine::eval::{self, DescriptorOptions, StereoEvalConfig, StereoMatcher, StereoReport};
use sdc_engine::flow_eval::{self, FlowEvalConfig, FlowMatcher, FlowReport};
use sdc_engine::io::{Limits, MaskEncoding};
use sdc_engine::nn::{InferenceBackend, Precision};
use sdc_engine::report;
use sdc_engine::scene::{self, Scene, ScenePaths, Task};

/// SDC Explorer: learned dense descriptors for stereo, optical flow and scene flow.
///
/// Without a subcommand `sdc` opens the explorer window (on the embedded sample, a scene folder,
/// or --left/--right); `sdc --headless --out DIR` renders the same app offscreen.
#[derive(Debug, Parser)]
#[command(name = "sdc", version, about, long_about = None, args_conflicts_with_subcommands = true)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Option<Command>,
    #[command(flatten)]
    pub gui: GuiArgs,
    /// Memory budget for everything sized by the input (cost volumes, feature maps), e.g.
    /// 1500M or 4G. Default: three quarters of the memory available at start. A request over
    /// it is refused with what would fit (a smaller --max-disp, a downscale).
    #[arg(long, global = true, value_name = "SIZE", value_parser = sdc_engine::budget::parse_size)]
    pub memory_budget: Option<u64>,
}

/// Where a Rerun recording goes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RerunTarget {
    /// Spawn a viewer (the `rerun` binary) and stream to it.
    Spawn,
    /// Save to an `.rrd` file.
    Save(PathBuf),
    /// Stream to a running viewer, e.g. `rerun+http://127.0.0.1:9876/proxy`.
    Connect(String),
}

/// Streaming to the Rerun viewer (needs the `rerun` cargo feature, on by default).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct RerunArgs {
    /// Stream results to a Rerun viewer spawned for it (`rerun` on the PATH: `pip install
    /// rerun-sdk==0.36.3`).
    #[arg(long, conflicts_with_all = ["rerun_save", "rerun_connect"])]
    pub rerun: bool,
    /// Save a Rerun recording (.rrd).
    #[arg(long, value_name = "FILE.rrd", conflicts_with = "rerun_connect")]
    pub rerun_save: Option<PathBuf>,
    /// Stream to a running Rerun viewer, e.g. rerun+http://127.0.0.1:9876/proxy.
    #[arg(long, value_name = "URL")]
    pub rerun_connect: Option<String>,
}

impl RerunArgs {
    /// The chosen target; refuses to replace an existing recording unless `overwrite`.
    pub fn target(&self, overwrite: bool) -> Result<Option<RerunTarget>> {
        let t = if self.rerun {
            Some(RerunTarget::Spawn)
        } else if let Some(p) = &self.rerun_save {
            if p.is_dir() {
                bail!(
                    "{}: is a folder; --rerun-save needs a file such as run.rrd",
                    p.display()
                );
            }
            if p.exists() && !overwrite {
                bail!("{}: exists (pass --overwrite to replace it)", p.display());
            }
            Some(RerunTarget::Save(p.clone()))
        } else {
            self.rerun_connect.clone().map(RerunTarget::Connect)
        };
        if t.is_some() && !cfg!(feature = "rerun") {
            bail!("this sdc was built without the `rerun` feature (cargo build --features rerun)");
        }
        Ok(t)
    }
}

/// Options of the explorer (window or --headless).
#[derive(Debug, Clone, clap::Args)]
pub struct GuiArgs {
    /// A scene folder (layout auto-detected) or scene .toml to open.
    #[arg(value_name = "SCENE_DIR", conflicts_with_all = ["left", "right"])]
    pub scene_dir: Option<PathBuf>,
    /// Left (stereo) or first (flow) image.
    #[arg(long, visible_alias = "first", requires = "right")]
    pub left: Option<PathBuf>,
    /// Right (stereo) or second (flow) image.
    #[arg(long, visible_alias = "second", requires = "left")]
    pub right: Option<PathBuf>,
    /// Ground truth of the pair (optional).
    #[arg(long, requires = "left")]
    pub gt: Option<PathBuf>,
    /// Scale of an 8-bit disparity --gt (`d = value / scale`, e.g. 4 for Middlebury 2003).
    #[arg(long, requires = "gt")]
    pub gt_scale: Option<f32>,
    /// Comma-separated descriptors ticked at start.
    #[arg(long, value_delimiter = ',', default_value = "census,tiny")]
    pub descriptors: Vec<String>,
    /// Comma-separated matchers ticked at start.
    #[arg(long, value_delimiter = ',', default_value = "wta,sgm,elas,cpm")]
    pub matchers: Vec<String>,
    /// Weights of a learned descriptor, `sdc=PATH` or `tiny=PATH`; repeatable.
    #[arg(long)]
    pub weights: Vec<String>,
    /// Arithmetic of sdc / tiny: bf16 (CPU matrix units) or fp32. Default: bf16 where the CPU
    /// has a bf16 unit, else fp32.
    #[arg(long)]
    pub precision: Option<Precision>,
    /// Render offscreen and write screenshots, maps, metrics.json and report.html into --out.
    #[arg(long, requires = "out")]
    pub headless: bool,
    /// Output folder of --headless.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Replace existing files in --out.
    #[arg(long)]
    pub overwrite: bool,
    /// Comma-separated views to screenshot with --headless.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "images,features,costs,matchers,curves"
    )]
    pub views: Vec<String>,
    /// Pixel `X,Y` selected in the cost view (default: the image centre).
    #[arg(long, value_name = "X,Y", value_parser = parse_pixel)]
    pub pixel: Option<(usize, usize)>,
    /// Window / screenshot size `WxH` in points for --headless.
    #[arg(long, default_value = "1400x1000")]
    pub size: String,
    /// Triplets sampled for the curves.
    #[arg(long, default_value_t = 1000)]
    pub curve_triplets: usize,
    /// Give up --headless after this many seconds.
    #[arg(long, default_value_t = 3600)]
    pub timeout: u64,
    #[command(flatten)]
    pub rerun: RerunArgs,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Describe a pair, match it and compare with the ground truth. Without a pair, runs on the
    /// embedded sample scene (Middlebury 2003 cones).
    Eval(EvalArgs),
    /// Evaluate descriptors on triplets sampled from the ground truth: accuracy, ROC (AUC,
    /// FPR at 95 % TPR) and robustness curves (the paper's Table 1 and Figure 5).
    Triplets(TripletsArgs),
    /// Train SDC or Tiny on triplets from scenes with ground truth.
    Train(crate::train_cmd::TrainArgs),
    /// Benchmarks (speed is measured here, not in tests).
    #[command(subcommand)]
    Bench(BenchCommand),
}

#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Time dense description of a synthetic image: median of --repeat runs.
    Descriptor(BenchDescriptorArgs),
    /// Time one triplet training step (forward + backward + Adam) on the embedded sample.
    TrainStep(BenchTrainArgs),
    /// Time a stereo matcher on a synthetic pair (descriptor computed once, not timed).
    Matcher(BenchMatcherArgs),
}

#[derive(Debug, clap::Args)]
pub struct BenchMatcherArgs {
    /// wta, sgm or elas.
    #[arg(long, default_value = "sgm")]
    pub matcher: String,
    /// Descriptor whose costs the matcher uses.
    #[arg(long, default_value = "census")]
    pub descriptor: String,
    /// Width of the synthetic pair (ignored with --left / --right).
    #[arg(long, default_value_t = 1242)]
    pub width: usize,
    /// Height of the synthetic pair (ignored with --left / --right).
    #[arg(long, default_value_t = 375)]
    pub height: usize,
    /// A real left image to time instead of the synthetic pair (needs --right).
    #[arg(long, requires = "right")]
    pub left: Option<PathBuf>,
    /// The right image of --left.
    #[arg(long, requires = "left")]
    pub right: Option<PathBuf>,
    /// Largest disparity searched, inclusive: disparities 0 ..= max_disp, i.e. max_disp + 1 of
    /// them (OpenCV's numDisparities counts them: `bench/opencv_stereo.py --bench WxHxD` uses
    /// the multiple of 16 at or above D + 1).
    #[arg(long, default_value_t = 128)]
    pub max_disp: usize,
    /// Timed runs (after one warm-up run).
    #[arg(long, default_value_t = 3)]
    pub repeat: usize,
    /// Widest SIMD level the matcher's hot loops may use: baseline, avx2 or avx512 (default:
    /// the widest this CPU has).
    #[arg(long)]
    pub simd: Option<String>,
    /// SGM only: force where the costs live, u8, u16 or on_the_fly (default: the fastest plan
    /// within the memory budget).
    #[arg(long)]
    pub sgm_costs: Option<String>,
    /// SGM only: force the band height of the down pass (default: the whole image when it
    /// fits the budget).
    #[arg(long)]
    pub sgm_band: Option<usize>,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, clap::Args)]
pub struct BenchTrainArgs {
    /// Network: sdc or tiny.
    #[arg(long, default_value = "tiny")]
    pub preset: String,
    /// Triplets per step.
    #[arg(long, default_value_t = 32)]
    pub batch: usize,
    /// Timed steps (after one warm-up step).
    #[arg(long, default_value_t = 3)]
    pub repeat: usize,
    /// Training implementation: fast (the dedicated bf16/fp32 trainer on the CPU's matrix
    /// units) or burn (burn's autodiff on flex, the reference).
    #[arg(long, default_value = "fast")]
    pub backend: String,
    /// Arithmetic of the fast trainer (bf16 or fp32; default: bf16 where the CPU has a bf16
    /// unit).
    #[arg(long)]
    pub precision: Option<Precision>,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// Options that build a descriptor.
#[derive(Debug, Clone, clap::Args)]
pub struct DescriptorArgs {
    /// Descriptor: census, sdc, tiny.
    #[arg(long, default_value = "census")]
    pub descriptor: String,
    /// Weights of sdc / tiny: a folder (model.bpk + config.json), a .bpk, or a PyTorch
    /// .pt/.pth / .safetensors state_dict. Without it: the shipped weights (tiny), else untrained
    /// random weights (sdc, with a warning).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Seed of the random weights (with --untrained, or for a preset without shipped weights).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Use seeded random weights even where trained weights ship (`tiny` ships trained weights;
    /// `sdc` does not yet).
    #[arg(long, conflicts_with = "weights")]
    pub untrained: bool,
    /// Inference implementation: fast (dedicated CPU path) or burn (burn's forward).
    #[arg(long, default_value = "fast", value_parser = parse_backend)]
    pub backend: InferenceBackend,
    /// burn device for --backend burn: flex (CPU) or wgpu (needs the `wgpu` cargo feature).
    #[arg(long, default_value = "flex")]
    pub device: String,
    /// Arithmetic of sdc / tiny on the fast backend: bf16 (AMX or AVX512-BF16 matrix units,
    /// fp32 accumulation) or fp32. Default: bf16 where the CPU has a bf16 unit, else fp32.
    #[arg(long)]
    pub precision: Option<Precision>,
    /// Output pixels per tile of dense inference (bounds memory; results do not depend on it).
    #[arg(long, default_value_t = sdc_engine::nn::dense::DEFAULT_TILE)]
    pub tile_pixels: usize,
}

impl DescriptorArgs {
    fn build(&self) -> Result<(Box<dyn Descriptor>, Option<String>)> {
        if self.tile_pixels == 0 {
            bail!("--tile-pixels must be positive");
        }
        let (d, weights) = eval::make_descriptor(
            &self.descriptor,
            &DescriptorOptions {
                weights: self.weights.clone(),
                seed: self.seed,
                backend: self.backend,
                tile: self.tile_pixels,
                device: self.device.clone(),
                untrained: self.untrained,
                precision: self.precision,
            },
        )?;
        if let Some(w) = &weights {
            if w.starts_with("untrained") {
                eprintln!(
                    "warning: {} has {w} weights; pass --weights for a trained network",
                    d.name()
                );
            }
        }
        Ok((d, weights))
    }
}

/// Makes `precision` the process-wide default of the learned descriptors (the explorer builds
/// them with default options): fp32 caps the kernel tier; bf16 is checked against the CPU.
pub(crate) fn apply_precision(precision: Option<Precision>) -> Result<()> {
    match precision {
        None => {}
        Some(Precision::Fp32) => sdc_engine::matmul::set_max_tier(sdc_engine::nn::Tier::Fp32),
        Some(p @ Precision::Bf16) => {
            p.tier().map_err(anyhow::Error::msg)?;
        }
    }
    Ok(())
}

fn parse_backend(s: &str) -> Result<InferenceBackend, String> {
    match s {
        "fast" => Ok(InferenceBackend::Fast),
        "burn" => Ok(InferenceBackend::Burn),
        _ => Err(format!("`{s}` is not a backend (fast, burn)")),
    }
}

#[derive(Debug, clap::Args)]
pub struct BenchDescriptorArgs {
    #[command(flatten)]
    pub descriptor: DescriptorArgs,
    #[arg(long, default_value_t = 620)]
    pub width: usize,
    #[arg(long, default_value_t = 375)]
    pub height: usize,
    /// Timed runs (after one warm-up run).
    #[arg(long, default_value_t = 3)]
    pub repeat: usize,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// Where the scene(s) come from; shared by `eval` and `triplets`.
#[derive(Debug, Clone, clap::Args)]
pub struct SceneArgs {
    /// stereo or flow; inferred from the ground truth when left out (.flo / KITTI flow = flow).
    #[arg(long, value_parser = parse_task)]
    pub task: Option<Task>,
    /// Left (stereo) or first (flow) image.
    #[arg(long, visible_alias = "first", requires = "right")]
    pub left: Option<PathBuf>,
    /// Right (stereo) or second (flow) image.
    #[arg(long, visible_alias = "second", requires = "left")]
    pub right: Option<PathBuf>,
    /// Ground truth: .pfm, .flo, KITTI 16-bit PNG, or 8-bit scaled disparity PNG/PGM.
    #[arg(long)]
    pub gt: Option<PathBuf>,
    /// Scale of an 8-bit disparity GT (d = value / scale); guessed for the Middlebury layouts.
    #[arg(long)]
    pub gt_scale: Option<f32>,
    /// Non-occlusion mask (non-zero = not occluded): adds noc / occ metrics.
    #[arg(long, conflicts_with = "occ")]
    pub mask: Option<PathBuf>,
    /// Occlusion mask (non-zero = occluded, as Sintel's `occlusions/`): adds noc / occ metrics.
    #[arg(long)]
    pub occ: Option<PathBuf>,
    /// Invalid-pixel mask (non-zero = exclude, as Sintel's `invalid/`).
    #[arg(long)]
    pub invalid: Option<PathBuf>,
    /// A scene folder (layout auto-detected) or a scene .toml file.
    #[arg(long, conflicts_with_all = ["left", "right", "gt", "data"])]
    pub scene: Option<PathBuf>,
    /// Every scene under this folder (those with ground truth are used).
    #[arg(long, conflicts_with_all = ["left", "right", "gt"])]
    pub data: Option<PathBuf>,
}

#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    #[command(flatten)]
    pub source: SceneArgs,
    /// Largest disparity searched, inclusive (disparities 0 ..= max_disp; OpenCV's
    /// numDisparities is max_disp + 1). Default: from the GT (its maximum rounded up so that
    /// the range holds a multiple of 16 disparities, e.g. 63 for GT up to 55 px), else the
    /// dataset's hint, else 64.
    #[arg(long)]
    pub max_disp: Option<usize>,
    #[command(flatten)]
    pub descriptor: DescriptorArgs,
    /// Matcher: wta, sgm or elas (stereo); cpm or ffpp (optical flow). Default: wta for
    /// stereo, cpm for flow.
    #[arg(long)]
    pub matcher: Option<String>,
    /// With --data: comma-separated matchers for a matcher x descriptor table.
    #[arg(long, value_delimiter = ',', requires = "data")]
    pub matchers: Vec<String>,
    /// With --data: comma-separated descriptors for a matcher x descriptor table.
    #[arg(long, value_delimiter = ',', requires = "data")]
    pub descriptors: Vec<String>,
    /// Outlier threshold in pixels.
    #[arg(long, default_value_t = 3.0)]
    pub threshold: f32,
    /// Flow: nearest matches per affine fit of the interpolation (EpicFlow's k).
    #[arg(long, default_value_t = 100)]
    pub epic_k: usize,
    /// Flow: kernel coefficient `a` of the interpolation weights `exp(-a d)`.
    #[arg(long, default_value_t = 1.0)]
    pub epic_kernel: f32,
    /// Flow: FlowFields++ forward-backward consistency threshold in pixels.
    #[arg(long, default_value_t = 1.5)]
    pub ffpp_consistency: f32,
    /// Flow: CPM forward-backward check threshold in pixels.
    #[arg(long, default_value_t = 3.0)]
    pub cpm_check: f32,
    /// Print exactly one JSON object (a JSON array with --data) on stdout.
    #[arg(long)]
    pub json: bool,
    /// Write disparity (PFM + PNG), error map and report into this folder.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Replace existing files in --out.
    #[arg(long)]
    pub overwrite: bool,
}

#[derive(Debug, clap::Args)]
pub struct TripletsArgs {
    #[command(flatten)]
    pub source: SceneArgs,
    /// Triplets over all scenes.
    #[arg(long, default_value_t = 2000)]
    pub count: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Comma-separated descriptors.
    #[arg(
        long,
        default_value = "census,brief,sift,daisy,sobel",
        value_delimiter = ','
    )]
    pub descriptors: Vec<String>,
    /// Weights for the learned descriptors: `PATH` (when one of sdc/tiny is listed) or
    /// `sdc=PATH` / `tiny=PATH`; repeatable. Without: the shipped weights (tiny), else untrained.
    #[arg(long)]
    pub weights: Vec<String>,
    /// Seeded random weights for sdc / tiny even where trained weights ship.
    #[arg(long)]
    pub untrained: bool,
    /// Inference implementation of sdc / tiny.
    #[arg(long, default_value = "fast", value_parser = parse_backend)]
    pub backend: InferenceBackend,
    /// Arithmetic of sdc / tiny on the fast backend (bf16 or fp32; default: bf16 where the
    /// CPU has a bf16 unit).
    #[arg(long)]
    pub precision: Option<Precision>,
    /// Largest robustness radius in pixels.
    #[arg(long, default_value_t = 100)]
    pub max_radius: usize,
    /// Print exactly one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Write ROC and robustness plots (PNG), their CSV and report.json into this folder.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Replace existing files in --out.
    #[arg(long)]
    pub overwrite: bool,
}

fn parse_task(s: &str) -> Result<Task, String> {
    match s {
        "stereo" => Ok(Task::Stereo),
        "flow" => Ok(Task::Flow),
        _ => Err(format!("`{s}` is not a task (stereo, flow)")),
    }
}

/// `--pixel X,Y` (also `X Y` in one argument).
pub fn parse_pixel(s: &str) -> Result<(usize, usize), String> {
    let parts: Vec<&str> = s
        .split(|c: char| c == ',' || c.is_whitespace())
        .filter(|p| !p.is_empty())
        .collect();
    match parts.as_slice() {
        [x, y] => match (x.parse(), y.parse()) {
            (Ok(x), Ok(y)) => Ok((x, y)),
            _ => Err(format!("`{s}` is not X,Y in whole pixels, e.g. 120,80")),
        },
        _ => Err(format!("`{s}` is not X,Y, e.g. 120,80")),
    }
}

/// Runs a parsed command line.
pub fn run(cli: Cli) -> Result<()> {
    if let Some(bytes) = cli.memory_budget {
        sdc_engine::budget::set_default(bytes);
    }
    match cli.command {
        Some(Command::Eval(args)) => eval_cmd(&args),
        Some(Command::Triplets(args)) => crate::triplets_cmd::run(&args),
        Some(Command::Train(args)) => crate::train_cmd::run(&args),
        Some(Command::Bench(BenchCommand::Descriptor(args))) => bench_descriptor(&args),
        Some(Command::Bench(BenchCommand::TrainStep(args))) => bench_train_step(&args),
        Some(Command::Bench(BenchCommand::Matcher(args))) => bench_matcher(&args),
        None => gui_cmd(&cli.gui),
    }
}

fn gui_cmd(args: &GuiArgs) -> Result<()> {
    use crate::gui::{
        compute::SceneSource, AppConfig, View, DESCRIPTORS, FLOW_MATCHERS, STEREO_MATCHERS,
    };
    apply_precision(args.precision)?;
    let source = match (&args.scene_dir, &args.left, &args.right) {
        (Some(d), _, _) => SceneSource::Dir(d.clone()),
        (None, Some(l), Some(r)) => SceneSource::Files {
            first: l.clone(),
            second: r.clone(),
            gt: args.gt.clone(),
            gt_scale: args.gt_scale,
        },
        _ => SceneSource::Sample,
    };
    for d in &args.descriptors {
        if !DESCRIPTORS.contains(&d.as_str()) {
            bail!(
                "unknown descriptor `{d}` (known: {})",
                DESCRIPTORS.join(", ")
            );
        }
    }
    for m in &args.matchers {
        if !STEREO_MATCHERS.contains(&m.as_str()) && !FLOW_MATCHERS.contains(&m.as_str()) {
            bail!(
                "unknown matcher `{m}` (stereo: {}; flow: {})",
                STEREO_MATCHERS.join(", "),
                FLOW_MATCHERS.join(", ")
            );
        }
    }
    let mut weights = std::collections::BTreeMap::new();
    for w in &args.weights {
        let Some((k, v)) = w.split_once('=') else {
            bail!("--weights {w}: expected sdc=PATH or tiny=PATH");
        };
        if k != "sdc" && k != "tiny" {
            bail!("--weights {w}: only sdc and tiny take weights");
        }
        weights.insert(k.to_string(), PathBuf::from(v));
    }
    let pixel = args.pixel;
    let config = AppConfig {
        source,
        descriptors: args.descriptors.clone(),
        matchers: args.matchers.clone(),
        weights,
        compute_on_start: false,
        pixel,
        curve_triplets: args.curve_triplets.max(10),
        rerun: args.rerun.target(args.overwrite)?,
    };
    if !args.headless {
        return crate::gui::run_native(config);
    }
    let mut views = Vec::new();
    for v in &args.views {
        views.push(View::from_name(v).with_context(|| {
            format!(
                "unknown view `{v}` (known: {})",
                View::ALL.map(|v| v.name()).join(", ")
            )
        })?);
    }
    let size = args
        .size
        .split_once('x')
        .and_then(|(w, h)| Some((w.parse::<f32>().ok()?, h.parse::<f32>().ok()?)))
        .filter(|(w, h)| (200.0..=8192.0).contains(w) && (200.0..=8192.0).contains(h))
        .with_context(|| format!("--size {}: expected WxH between 200 and 8192", args.size))?;
    let out = args.out.clone().context("--headless needs --out")?;
    let written = crate::headless::run(&crate::headless::HeadlessConfig {
        app: config,
        views,
        out: out.clone(),
        size,
        overwrite: args.overwrite,
        timeout: std::time::Duration::from_secs(args.timeout),
    })?;
    println!(
        "wrote {} screenshots, {} maps, metrics.json and report.html to {}",
        written.screenshots.len(),
        written.maps.len(),
        out.display()
    );
    Ok(())
}

pub(crate) fn load_scene(
    args: &SceneArgs,
    max_disp: Option<usize>,
    limits: &Limits,
) -> Result<Scene> {
    let scene = if let Some(s) = &args.scene {
        if s.is_file() {
            Scene::from_toml(s, limits)?
        } else {
            Scene::from_dir(s, limits)?
        }
    } else if let (Some(l), Some(r)) = (&args.left, &args.right) {
        Scene::from_paths(
            &ScenePaths {
                task: args.task,
                first: l.clone(),
                second: r.clone(),
                gt: args.gt.clone(),
                gt_scale: args.gt_scale,
                noc_mask: args.mask.clone().or_else(|| args.occ.clone()),
                noc_encoding: args.occ.as_ref().map(|_| MaskEncoding::Zero),
                valid_mask: args.invalid.clone(),
                valid_encoding: args.invalid.as_ref().map(|_| MaskEncoding::Zero),
                max_disp,
                ..ScenePaths::default()
            },
            limits,
        )?
    } else {
        if args.gt.is_some() || args.mask.is_some() || args.occ.is_some() || args.invalid.is_some()
        {
            bail!("--gt, --mask, --occ and --invalid need --left and --right");
        }
        crate::sample::sample_scene().context("embedded sample")?
    };
    if let Some(t) = args.task {
        if t != scene.task {
            bail!(
                "scene `{}` is a {} scene but --task {t} was given",
                scene.name,
                scene.task
            );
        }
    }
    Ok(scene)
}

fn eval_config(args: &EvalArgs) -> Result<StereoEvalConfig> {
    if !(args.threshold.is_finite() && args.threshold > 0.0) {
        bail!("--threshold must be a positive number of pixels");
    }
    Ok(StereoEvalConfig {
        max_disp: args.max_disp,
        threshold: args.threshold,
    })
}

/// A matcher for either task, by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum AnyMatcher {
    Stereo(StereoMatcher),
    Flow(FlowMatcher),
}

impl AnyMatcher {
    fn from_name(name: &str) -> Result<Self> {
        if let Ok(m) = StereoMatcher::from_name(name) {
            return Ok(Self::Stereo(m));
        }
        if let Ok(m) = FlowMatcher::from_name(name) {
            return Ok(Self::Flow(m));
        }
        bail!(
            "unknown matcher `{name}` (stereo: {}; flow: {})",
            StereoMatcher::NAMES,
            FlowMatcher::NAMES
        )
    }

    fn name(self) -> &'static str {
        match self {
            Self::Stereo(m) => m.name(),
            Self::Flow(m) => m.name(),
        }
    }

    fn task(self) -> Task {
        match self {
            Self::Stereo(_) => Task::Stereo,
            Self::Flow(_) => Task::Flow,
        }
    }

    fn default_for(task: Task) -> Self {
        match task {
            Task::Flow => Self::Flow(FlowMatcher::Cpm),
            _ => Self::Stereo(StereoMatcher::Wta),
        }
    }
}

fn flow_config(args: &EvalArgs) -> Result<FlowEvalConfig> {
    let threshold = eval_config(args)?.threshold;
    // Checked before anything is computed.
    if args.epic_k == 0 {
        bail!("--epic-k must be at least 1");
    }
    if !(args.epic_kernel.is_finite() && args.epic_kernel > 0.0) {
        bail!(
            "--epic-kernel {} must be a positive number",
            args.epic_kernel
        );
    }
    if !(args.ffpp_consistency.is_finite() && args.ffpp_consistency >= 0.0) {
        bail!(
            "--ffpp-consistency {} must be a number of pixels, 0 or more",
            args.ffpp_consistency
        );
    }
    if !(args.cpm_check.is_finite() && args.cpm_check >= 0.0) {
        bail!(
            "--cpm-check {} must be a number of pixels, 0 or more",
            args.cpm_check
        );
    }
    let mut c = FlowEvalConfig {
        threshold,
        ..FlowEvalConfig::default()
    };
    c.epic.k = args.epic_k;
    c.epic.kernel = args.epic_kernel;
    c.ffpp.consistency = args.ffpp_consistency;
    c.cpm.check_threshold = args.cpm_check;
    c.ffpp.init.check_threshold = args.cpm_check;
    Ok(c)
}

fn eval_cmd(args: &EvalArgs) -> Result<()> {
    if let Some(dir) = &args.source.data {
        return eval_data(args, dir);
    }
    let limits = Limits::default();
    let scene = load_scene(&args.source, args.max_disp, &limits)?;
    let matcher = match &args.matcher {
        Some(m) => AnyMatcher::from_name(m)?,
        None => AnyMatcher::default_for(scene.task),
    };
    if matcher.task() != scene.task {
        bail!(
            "scene `{}` is a {} scene but matcher `{}` is for {} (stereo: {}; flow: {})",
            scene.name,
            scene.task,
            matcher.name(),
            matcher.task(),
            StereoMatcher::NAMES,
            FlowMatcher::NAMES
        );
    }
    // Everything that can be refused is refused before computing: the output folder, the
    // options.
    if let Some(out) = &args.out {
        match matcher {
            AnyMatcher::Stereo(_) => {
                report::check_outputs(out, &report::STEREO_OUTPUTS, args.overwrite)?
            }
            AnyMatcher::Flow(_) => {
                report::check_outputs(out, &report::flow_output_names(), args.overwrite)?
            }
        }
    }
    if let AnyMatcher::Flow(_) = matcher {
        flow_config(args)?;
    }
    let learned = |name: &str| sdc_engine::nn::SdcNetConfig::preset(name).is_some();
    if let Some(w) = &args.descriptor.weights {
        if !learned(&args.descriptor.descriptor) {
            bail!(
                "--weights {}: `{}` takes no weights (only sdc and tiny do)",
                w.display(),
                args.descriptor.descriptor
            );
        }
    }
    let (descriptor, weights) = args.descriptor.build()?;
    match matcher {
        AnyMatcher::Stereo(m) => {
            let config = eval_config(args)?;
            let mut run = eval::evaluate_stereo(&scene, descriptor.as_ref(), m, &config)?;
            run.report.weights = weights;
            if let Some(out) = &args.out {
                report::write_stereo_outputs(out, &scene, &run, args.overwrite)?;
            }
            if args.json {
                println!("{}", serde_json::to_string(&run.report)?);
            } else {
                print_human(&run.report, args.out.as_deref());
            }
        }
        AnyMatcher::Flow(m) => {
            let config = flow_config(args)?;
            let mut run = flow_eval::evaluate_flow(&scene, descriptor.as_ref(), m, &config)?;
            run.report.weights = weights;
            if let Some(out) = &args.out {
                report::write_flow_outputs(out, &scene, &run, args.overwrite)?;
            }
            if args.json {
                println!("{}", serde_json::to_string(&run.report)?);
            } else {
                print_flow_human(&run.report, args.out.as_deref());
            }
        }
    }
    Ok(())
}

fn print_flow_human(r: &FlowReport, out: Option<&Path>) {
    println!(
        "{}: {} + {}, {}x{} (optical flow)",
        r.scene, r.descriptor, r.matcher, r.width, r.height
    );
    let stages = [
        ("matching", Some(&r.stages.matching)),
        ("filtered", r.stages.filtered.as_ref()),
        ("interpolated", Some(&r.stages.interpolated)),
    ];
    for (name, st) in stages {
        let Some(st) = st else { continue };
        let noc = st.regions.noc.map_or_else(String::new, |n| {
            format!(", noc bad{} {} %", r.threshold, fmt_opt(n.bad, 2))
        });
        let matches = st
            .matches
            .map_or_else(String::new, |n| format!(", {n} matches"));
        println!(
            "  {name:<12} EPE {} px, bad{} {} %, density {} %{noc}{matches}",
            fmt_opt(st.epe, 3),
            r.threshold,
            fmt_opt(st.bad3, 2),
            fmt_opt(st.density, 1),
        );
    }
    println!(
        "  time: describe {:.3} s, match {:.3} s, interpolate {:.3} s",
        r.seconds.describe, r.seconds.matching, r.seconds.interpolate
    );
    if let Some(o) = out {
        println!("  outputs in {}", o.display());
    }
}

fn fmt_opt(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "-".into(), |x| format!("{x:.digits$}"))
}

fn print_human(r: &StereoReport, out: Option<&Path>) {
    println!(
        "{}: {} + {}, {}x{}, disparities 0..={}",
        r.scene, r.descriptor, r.matcher, r.width, r.height, r.max_disp
    );
    println!(
        "  all: EPE {} px, bad{} {} %, bad{}_all {} %, density {} %  ({} px evaluated)",
        fmt_opt(r.epe, 3),
        r.threshold,
        fmt_opt(r.bad3, 2),
        r.threshold,
        fmt_opt(r.bad3_all, 2),
        fmt_opt(r.density, 1),
        r.evaluated_pixels
    );
    if let Some(n) = r.regions.noc {
        println!(
            "  noc: EPE {} px, bad{} {} %, bad{}_all {:.2} %, density {:.1} %",
            fmt_opt(n.epe, 3),
            r.threshold,
            fmt_opt(n.bad, 2),
            r.threshold,
            n.bad_all,
            n.density
        );
    }
    println!(
        "  time: describe {:.3} s, match {:.3} s",
        r.seconds.describe, r.seconds.matching
    );
    if let Some(o) = out {
        println!("  outputs in {}", o.display());
    }
}

fn eval_data(args: &EvalArgs, dir: &Path) -> Result<()> {
    let limits = Limits::default();
    let scenes = scene::discover(dir);
    if scenes.is_empty() {
        bail!("{}: no scenes found", dir.display());
    }
    // The grid: --matchers x --descriptors when given, else the single --matcher/--descriptor,
    // else the default matcher of --task (stereo when no task is given).
    let matchers: Vec<AnyMatcher> = if !args.matchers.is_empty() {
        args.matchers
            .iter()
            .map(|m| AnyMatcher::from_name(m))
            .collect::<Result<_>>()?
    } else if let Some(m) = &args.matcher {
        vec![AnyMatcher::from_name(m)?]
    } else {
        vec![AnyMatcher::default_for(
            args.source.task.unwrap_or(Task::Stereo),
        )]
    };
    if let Some(t) = args.source.task {
        if let Some(m) = matchers.iter().find(|m| m.task() != t) {
            bail!("--task {t} but matcher `{}` is for {}", m.name(), m.task());
        }
    }
    let names = if args.descriptors.is_empty() {
        vec![args.descriptor.descriptor.clone()]
    } else {
        args.descriptors.clone()
    };
    let learned = |name: &str| sdc_engine::nn::SdcNetConfig::preset(name).is_some();
    if let Some(w) = &args.descriptor.weights {
        if !names.iter().any(|n| learned(n)) {
            bail!(
                "--weights {}: none of {} takes weights (only sdc and tiny do)",
                w.display(),
                names.join(", ")
            );
        }
    }
    let mut descriptors = Vec::new();
    for n in &names {
        let d = DescriptorArgs {
            descriptor: n.clone(),
            // Weights go to the learned descriptors only.
            weights: args.descriptor.weights.clone().filter(|_| learned(n)),
            ..args.descriptor.clone()
        };
        descriptors.push(d.build()?);
    }
    let grid = matchers.len() * descriptors.len() > 1;
    let stereo_config = eval_config(args)?;
    let flow_cfg = flow_config(args)?;
    let mut stereo_reports = Vec::new();
    let mut flow_reports = Vec::new();
    // A scene that fails is reported (stderr, and an error entry in the JSON) and the batch
    // goes on; the exit status says that some failed.
    let mut failures: Vec<(String, String)> = Vec::new();
    for path in scenes {
        let rel = path.strip_prefix(dir).unwrap_or(&path);
        let mut one_scene = || -> Result<()> {
            let scene = Scene::from_dir(&path, &limits)?;
            if scene.gt.is_none() {
                return Ok(());
            }
            for &matcher in matchers.iter().filter(|m| m.task() == scene.task) {
                for (descriptor, weights) in &descriptors {
                    let sub = args.out.as_ref().map(|out| {
                        if grid {
                            out.join(rel)
                                .join(format!("{}-{}", matcher.name(), descriptor.name()))
                        } else {
                            out.join(rel)
                        }
                    });
                    match matcher {
                        AnyMatcher::Stereo(m) => {
                            let mut run = eval::evaluate_stereo(
                                &scene,
                                descriptor.as_ref(),
                                m,
                                &stereo_config,
                            )?;
                            run.report.scene = rel.display().to_string();
                            run.report.weights.clone_from(weights);
                            if let Some(sub) = &sub {
                                report::write_stereo_outputs(sub, &scene, &run, args.overwrite)?;
                            }
                            if !args.json && !grid {
                                print_human(&run.report, None);
                            }
                            stereo_reports.push(run.report);
                        }
                        AnyMatcher::Flow(m) => {
                            let mut run = flow_eval::evaluate_flow(
                                &scene,
                                descriptor.as_ref(),
                                m,
                                &flow_cfg,
                            )?;
                            run.report.scene = rel.display().to_string();
                            run.report.weights.clone_from(weights);
                            if let Some(sub) = &sub {
                                report::write_flow_outputs(sub, &scene, &run, args.overwrite)?;
                            }
                            if !args.json && !grid {
                                print_flow_human(&run.report, None);
                            }
                            flow_reports.push(run.report);
                        }
                    }
                }
            }
            Ok(())
        };
        if let Err(e) = one_scene() {
            let text = crate::error_text(&e);
            eprintln!("error: {}: {text}", rel.display());
            failures.push((rel.display().to_string(), text));
        }
    }
    if args.json {
        let mut all: Vec<serde_json::Value> = Vec::new();
        for r in &stereo_reports {
            all.push(serde_json::to_value(r)?);
        }
        for r in &flow_reports {
            all.push(serde_json::to_value(r)?);
        }
        for (scene, error) in &failures {
            all.push(serde_json::json!({ "scene": scene, "error": error }));
        }
        println!("{}", serde_json::to_string(&all)?);
    } else if grid {
        if !stereo_reports.is_empty() {
            print_table(&stereo_reports);
        }
        if !flow_reports.is_empty() {
            print_flow_table(&flow_reports);
        }
    }
    if !failures.is_empty() {
        let names: Vec<&str> = failures.iter().map(|(s, _)| s.as_str()).collect();
        bail!(
            "{} scene(s) of {} failed: {}",
            failures.len(),
            dir.display(),
            names.join(", ")
        );
    }
    Ok(())
}

/// The paper's Tables 3 / 4 layout: per scene and matcher x descriptor, EPE and bad-3 % after
/// matching, after filtering (with the density of GT pixels covered) and after interpolation.
/// CPM's matches are already checked, so its "filtered" column repeats them.
fn print_flow_table(reports: &[FlowReport]) {
    println!(
        "{:<22} {:<14} {:>15} {:>22} {:>15}",
        "scene", "matcher+desc", "match EPE/bad3", "filtered EPE/bad3/dens", "interp EPE/bad3"
    );
    let st = |s: &flow_eval::StageReport| format!("{}/{}", fmt_opt(s.epe, 2), fmt_opt(s.bad3, 1));
    for r in reports {
        let matching = &r.stages.matching;
        let filt = r.stages.filtered.as_ref().unwrap_or(matching);
        println!(
            "{:<22} {:<14} {:>15} {:>22} {:>15}",
            r.scene,
            format!("{}+{}", r.matcher, r.descriptor),
            st(matching),
            format!("{}/{}", st(filt), fmt_opt(filt.density, 1)),
            st(&r.stages.interpolated)
        );
    }
}

/// The paper's Table 2 layout: one row per scene, per matcher x descriptor the bad-3 % over
/// non-occluded / all GT pixels (pixels without an estimate count as outliers) and the EPE.
fn print_table(reports: &[StereoReport]) {
    let mut cols: Vec<(String, String)> = Vec::new();
    for r in reports {
        let c = (r.matcher.clone(), r.descriptor.clone());
        if !cols.contains(&c) {
            cols.push(c);
        }
    }
    print!("{:<26}", "scene (bad3_all noc/all %, EPE)");
    for (m, d) in &cols {
        print!(" {:>22}", format!("{m}+{d}"));
    }
    println!();
    let mut scenes: Vec<&str> = Vec::new();
    for r in reports {
        if !scenes.contains(&r.scene.as_str()) {
            scenes.push(&r.scene);
        }
    }
    for s in scenes {
        print!("{s:<26}");
        for (m, d) in &cols {
            let cell = reports
                .iter()
                .find(|r| r.scene == s && &r.matcher == m && &r.descriptor == d)
                .map(|r| {
                    let noc = r
                        .regions
                        .noc
                        .map_or_else(|| "-".to_string(), |n| format!("{:.1}", n.bad_all));
                    format!("{noc}/{} {}", fmt_opt(r.bad3_all, 1), fmt_opt(r.epe, 2))
                })
                .unwrap_or_default();
            print!(" {cell:>22}");
        }
        println!();
    }
}

/// What `sdc bench descriptor --json` prints.
#[derive(Debug, serde::Serialize)]
struct BenchReport {
    descriptor: String,
    backend: String,
    /// Arithmetic of a learned descriptor (`bf16` / `fp32`; `null` for hand-made ones).
    precision: Option<&'static str>,
    /// Kernel tier of a learned descriptor: `amx`, `avx512bf16` or `fp32`.
    kernel: Option<&'static str>,
    width: usize,
    height: usize,
    threads: usize,
    /// Median over the timed runs.
    seconds: f64,
    all_seconds: Vec<f64>,
    /// Work per image: 2 x multiply-accumulates x pixels (learned descriptors only).
    gflop: Option<f64>,
    /// Rate: `gflop / seconds`.
    gflops: Option<f64>,
}

fn bench_matcher(args: &BenchMatcherArgs) -> Result<()> {
    use sdc_engine::matching::{sgm_stereo_planned, CostStorage, SgmConfig, SgmPlan};
    if args.repeat == 0 {
        bail!("--repeat must be positive");
    }
    let matcher = StereoMatcher::from_name(&args.matcher)?;
    if let Some(name) = &args.simd {
        let level = sdc_engine::simd::Level::from_name(name)
            .with_context(|| format!("--simd {name}: not baseline, avx2 or avx512"))?;
        sdc_engine::simd::set_max_level(level);
    }
    let forced_costs = match args.sgm_costs.as_deref() {
        None => None,
        Some("u8") => Some(CostStorage::U8),
        Some("u16") => Some(CostStorage::U16),
        Some("on_the_fly") => Some(CostStorage::OnTheFly),
        Some(other) => bail!("--sgm-costs {other}: not u8, u16 or on_the_fly"),
    };
    if (forced_costs.is_some() || args.sgm_band.is_some()) && matcher != StereoMatcher::Sgm {
        bail!("--sgm-costs and --sgm-band apply to --matcher sgm only");
    }
    let (descriptor, _) = eval::make_descriptor(&args.descriptor, &DescriptorOptions::default())?;
    let (left, right, source) = match (&args.left, &args.right) {
        (Some(l), Some(r)) => {
            let limits = Limits::default();
            let read = |p: &Path| -> Result<sdc_engine::Image<f32>> {
                Ok(sdc_engine::io::read_image(p, &limits)
                    .with_context(|| p.display().to_string())?
                    .image)
            };
            let (a, b) = (read(l)?, read(r)?);
            if a.size() != b.size() {
                bail!(
                    "{}: {}x{} differs from {} ({}x{})",
                    r.display(),
                    b.width(),
                    b.height(),
                    l.display(),
                    a.width(),
                    a.height()
                );
            }
            (a, b, l.display().to_string())
        }
        _ => {
            if args.width < 2 || args.height == 0 {
                bail!("--width and --height must be positive");
            }
            // The two images are allocated here: checked first like every input-sized buffer.
            let bytes = sdc_engine::budget::bytes_of(&[args.width, args.height, 4, 2]);
            sdc_engine::budget::check(
                &format!("a {}x{} synthetic pair", args.width, args.height),
                bytes,
                None,
                "",
            )?;
            // A textured pair with a constant shift of max_disp / 3.
            let shift = args.max_disp / 3;
            let tex = |x: usize, y: usize| (((x * 37 + y * 91) ^ (x * y)) % 251) as f32 / 250.0;
            let left = sdc_engine::Image::from_fn(args.width, args.height, 1, |x, y, _| tex(x, y))?;
            let right = sdc_engine::Image::from_fn(args.width, args.height, 1, |x, y, _| {
                tex(x + shift, y)
            })?;
            (left, right, "synthetic".to_owned())
        }
    };
    let (w, h) = left.size();
    if args.max_disp >= w {
        bail!(
            "--max-disp {} must be below the image width {w}",
            args.max_disp
        );
    }
    let (fl, fr) = (descriptor.describe(&left)?, descriptor.describe(&right)?);
    drop((left, right));
    let sgm_config = SgmConfig {
        max_disp: args.max_disp,
        ..SgmConfig::default()
    };
    // The plan SGM picks within the budget, or the forced one.
    let mut plan: Option<SgmPlan> = None;
    let run = |plan: &mut Option<SgmPlan>| -> Result<()> {
        if matcher == StereoMatcher::Sgm {
            let forced = match (forced_costs, args.sgm_band) {
                (None, None) => None,
                (c, b) => Some(SgmPlan {
                    costs: c.unwrap_or(CostStorage::U16),
                    band_rows: b.unwrap_or(h),
                }),
            };
            let (d, p) = sgm_stereo_planned(&fl, &fr, &sgm_config, forced)?;
            std::hint::black_box(d);
            *plan = Some(p);
        } else {
            std::hint::black_box(eval::match_stereo(&fl, &fr, matcher, args.max_disp)?);
        }
        Ok(())
    };
    run(&mut plan)?;
    let times = time_runs(args.repeat, || run(&mut plan))?;
    let median = median(&times);
    let plan_text = plan.map(|p| p.describe(h));
    let report = serde_json::json!({
        "matcher": matcher.name(), "descriptor": descriptor.name(), "source": source,
        "width": w, "height": h, "max_disp": args.max_disp, "disparities": args.max_disp + 1,
        "threads": std::thread::available_parallelism().map_or(1, |n| n.get()),
        "simd": sdc_engine::simd::level().name(),
        "sgm_plan": plan, "sgm_plan_text": plan_text,
        "sgm_plan_mb": plan.map(|p| sdc_engine::budget::mb(p.bytes(w, h, args.max_disp + 1, true))),
        "peak_rss_mb": peak_rss_mb(),
        "seconds": median, "all_seconds": times,
    });
    if args.json {
        println!("{report}");
    } else {
        println!(
            "{} + {} {w}x{h} ({source}) at disparities 0..={} ({}{}): {median:.3} s median of {}, peak RSS {} MB",
            matcher.name(),
            descriptor.name(),
            args.max_disp,
            sdc_engine::simd::level().name(),
            plan_text.map(|t| format!(", {t}")).unwrap_or_default(),
            args.repeat,
            peak_rss_mb().map_or("?".to_owned(), |m| m.to_string()),
        );
    }
    Ok(())
}

/// Wall-clock seconds of `repeat` runs of `f`.
fn time_runs(repeat: usize, mut f: impl FnMut() -> Result<()>) -> Result<Vec<f64>> {
    let mut times = Vec::with_capacity(repeat);
    for _ in 0..repeat {
        let t = std::time::Instant::now();
        f()?;
        times.push(t.elapsed().as_secs_f64());
    }
    Ok(times)
}

/// The median of some timings (the upper one of an even count).
fn median(times: &[f64]) -> f64 {
    let mut sorted = times.to_vec();
    sorted.sort_by(f64::total_cmp);
    sorted.get(sorted.len() / 2).copied().unwrap_or(f64::NAN)
}

/// This process's peak resident memory (`VmHWM` in `/proc/self/status`), where Linux says it.
fn peak_rss_mb() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let kib: u64 = status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))?
        .split_whitespace()
        .next()?
        .parse()
        .ok()?;
    Some(kib.div_ceil(1024))
}

fn bench_descriptor(args: &BenchDescriptorArgs) -> Result<()> {
    if args.width == 0 || args.height == 0 || args.repeat == 0 {
        bail!("--width, --height and --repeat must be positive");
    }
    let (descriptor, _) = args.descriptor.build()?;
    // The RGB image is allocated here: checked first like every input-sized buffer (the
    // descriptor checks its own output).
    sdc_engine::budget::check(
        &format!("a {}x{} RGB image", args.width, args.height),
        sdc_engine::budget::bytes_of(&[args.width, args.height, 3, 4]),
        None,
        "",
    )?;
    // A deterministic textured RGB image.
    let img = sdc_engine::Image::from_fn(args.width, args.height, 3, |x, y, c| {
        (((x * 37 + y * 91 + c * 17) ^ (x * y)) % 251) as f32 / 250.0
    })?;
    descriptor.describe(&img)?;
    let times = time_runs(args.repeat, || {
        std::hint::black_box(descriptor.describe(&img)?);
        Ok(())
    })?;
    let median = median(&times);
    let macs = sdc_engine::nn::SdcNetConfig::preset(&args.descriptor.descriptor)
        .map(|c| c.macs_per_pixel());
    let gflop = macs.map(|m| 2.0 * m as f64 * (args.width * args.height) as f64 / 1e9);
    let learned = macs.is_some();
    // The same default as the descriptor just built.
    let precision = DescriptorOptions {
        backend: args.descriptor.backend,
        precision: args.descriptor.precision,
        ..DescriptorOptions::default()
    }
    .effective_precision();
    let report = BenchReport {
        descriptor: descriptor.name().to_string(),
        backend: format!("{:?}", args.descriptor.backend).to_lowercase(),
        precision: learned.then(|| precision.name()),
        kernel: learned.then(|| precision.tier().map_or("fp32", |t| t.name())),
        width: args.width,
        height: args.height,
        threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
        seconds: median,
        all_seconds: times,
        gflop,
        gflops: gflop.map(|g| g / median),
    };
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        println!(
            "{} ({}{}) {}x{}: {:.3} s median of {}{}",
            report.descriptor,
            report.backend,
            report.kernel.map_or(String::new(), |k| format!(", {k}")),
            report.width,
            report.height,
            report.seconds,
            args.repeat,
            report
                .gflops
                .map_or(String::new(), |g| format!(", {g:.1} GFLOP/s"))
        );
    }
    Ok(())
}

fn bench_train_step(args: &BenchTrainArgs) -> Result<()> {
    use sdc_engine::train::{scene_patches, TrainConfig, Trainer};
    use sdc_engine::triplets::{sample_triplets, TripletConfig};
    let Some(net) = sdc_engine::nn::SdcNetConfig::preset(&args.preset) else {
        bail!("unknown preset `{}` (sdc, tiny)", args.preset);
    };
    if args.batch == 0 || args.repeat == 0 {
        bail!("--batch and --repeat must be positive");
    }
    let scene = crate::sample::sample_scene()?;
    let triplets = sample_triplets(
        &scene,
        &TripletConfig {
            count: args.batch,
            ..TripletConfig::default()
        },
    );
    let patches = scene_patches(&scene, &net, &triplets);
    let mut config = TrainConfig::new(net.clone(), 1000);
    config.batch = args.batch;
    let (backend, precision, kernel, mut step): (&str, &str, &str, Box<dyn FnMut() -> f32>) =
        match args.backend.as_str() {
            "burn" => {
                if args.precision == Some(Precision::Bf16) {
                    bail!("--precision bf16 needs --backend fast (burn trains in fp32)");
                }
                let mut trainer = Trainer::new(config, &sdc_engine::nn::default_device())?;
                let patches = patches.clone();
                (
                    "burn-flex-autodiff",
                    "fp32",
                    "fp32",
                    Box::new(move || trainer.train_step(&patches)),
                )
            }
            "fast" => {
                let precision = args.precision.unwrap_or_else(Precision::default_for_cpu);
                let mut trainer = sdc_engine::nn::fast_train::FastTrainer::new(config, precision)?;
                let kernel = trainer.tier().name();
                let patches = patches.clone();
                (
                    "fast",
                    precision.name(),
                    kernel,
                    Box::new(move || trainer.train_step(&patches)),
                )
            }
            other => bail!("unknown --backend `{other}` (fast, burn)"),
        };
    step();
    let times = time_runs(args.repeat, || {
        std::hint::black_box(step());
        Ok(())
    })?;
    let median = median(&times);
    let report = serde_json::json!({
        "preset": args.preset, "batch": args.batch, "backend": backend, "precision": precision,
        "kernel": kernel, "threads": std::thread::available_parallelism().map_or(1, |n| n.get()),
        "patch": net.receptive_field(), "seconds": median, "all_seconds": times,
    });
    if args.json {
        println!("{report}");
    } else {
        println!(
            "{} training step ({backend}, {kernel}), batch {} ({}x{} patches): {median:.3} s median of {}",
            args.preset,
            args.batch,
            net.receptive_field(),
            net.receptive_field(),
            args.repeat
        );
    }
    Ok(())
}
