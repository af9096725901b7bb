//! `sdc eval`'s options (shared with `sdc eval --task sceneflow`, which runs on them) and
//! their checks into the engine's stereo and flow configurations.

use std::path::PathBuf;

use anyhow::{bail, Result};
use sdc_engine::eval::flow::FlowEvalConfig;
use sdc_engine::eval::stereo::StereoEvalConfig;

use crate::args::{DescriptorArgs, FeatureFileArgs, SceneArgs};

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
    /// Stereo: match a descriptor computed elsewhere (`.npy` files) instead of --descriptor.
    #[command(flatten)]
    pub features: FeatureFileArgs,
    /// With --data: one more column, a descriptor computed elsewhere: each pair's `.npy`
    /// maps in `DIR/<scene>[/<task>]/first.npy` and `second.npy` (as `sdc describe --data`
    /// writes them), named after DIR; stereo matchers only.
    #[arg(long, requires = "data")]
    pub features_dir: Option<PathBuf>,
    #[command(flatten)]
    pub matcher_settings: crate::args::MatcherSettingsArgs,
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
    /// Split each run's GT pixels into bins of image texture, distance to a GT discontinuity
    /// and GT disparity / flow length, and report each bin's metrics (`breakdown` in the
    /// JSON; with --data, tables pooled over the scenes). Needs ground truth.
    #[arg(long)]
    pub breakdown: bool,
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

pub(crate) fn eval_config(args: &EvalArgs) -> Result<StereoEvalConfig> {
    if !(args.threshold.is_finite() && args.threshold > 0.0) {
        bail!("--threshold must be a positive number of pixels");
    }
    let matchers = args.matcher_settings.settings()?;
    Ok(StereoEvalConfig {
        max_disp: args.max_disp,
        threshold: args.threshold,
        matchers,
    })
}

pub(crate) fn flow_config(args: &EvalArgs) -> Result<FlowEvalConfig> {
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
