//! The explorer command (no subcommand): the window, or `--headless` screenshots and reports.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use sdc_engine::nn::Precision;

use crate::args::{apply_precision, parse_pixel};
use crate::compute::SceneSource;
use crate::rerun_out::RerunArgs;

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
    #[arg(long, value_delimiter = ',', default_value = "census,sdc")]
    pub descriptors: Vec<String>,
    /// Comma-separated matchers ticked at start.
    #[arg(long, value_delimiter = ',', default_value = "wta,sgm,elas,cpm")]
    pub matchers: Vec<String>,
    #[command(flatten)]
    pub matcher_settings: crate::args::MatcherSettingsArgs,
    /// Weights of a learned descriptor, `NAME=PATH` (sdc, tiny, dilnet, largenet); repeatable.
    #[arg(long)]
    pub weights: Vec<String>,
    /// A descriptor computed elsewhere, shown and matched beside the others (ticked).
    #[command(flatten)]
    pub features: crate::args::FeatureFileArgs,
    /// Arithmetic of the learned descriptors: bf16 (CPU matrix units) or fp32. Default: bf16 where the CPU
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
    /// Comma-separated views to screenshot with --headless (`sceneflow` only for scene-flow
    /// folders: KITTI left and right images at t and t+1).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "images,features,costs,matchers,breakdown,curves,sceneflow"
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

pub fn run(args: &GuiArgs) -> Result<()> {
    use crate::gui::{AppConfig, View};
    use sdc_engine::registry::{DescriptorKind, Matcher};
    apply_precision(args.precision)?;
    args.features.check(None, false)?;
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
        if DescriptorKind::from_name(d).is_none() {
            bail!(
                "unknown descriptor `{d}` (known: {})",
                DescriptorKind::names()
            );
        }
    }
    // Canonical names (`flowfields` is `ffpp`), as `sdc eval` accepts them.
    let matchers: Vec<String> = args
        .matchers
        .iter()
        .map(|m| Ok(Matcher::from_name(m)?.name().to_string()))
        .collect::<Result<_>>()?;
    let weights = crate::args::parse_named_weights(&args.weights, &args.descriptors)?;
    let pixel = args.pixel;
    let config = AppConfig {
        source,
        descriptors: args.descriptors.clone(),
        matchers,
        matcher_settings: args.matcher_settings.settings()?,
        weights,
        features: args.features.files().into_iter().collect(),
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
    let size = crate::args::parse_window_size(&args.size)?;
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
