//! `sdc average`: the element-wise mean of several weights of one architecture (checkpoints of
//! one run: stochastic weight averaging), written as a weights folder.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use sdc_engine::nn::{self, SdcNetConfig};

#[derive(Debug, clap::Args)]
pub struct AverageArgs {
    /// Weights to average (folders with model.bpk + config.json, or files as --weights
    /// elsewhere), at least two, all of one architecture.
    #[arg(required = true, num_args = 2..)]
    pub weights: Vec<PathBuf>,
    /// Output weights folder (model.bpk + config.json).
    #[arg(long)]
    pub out: PathBuf,
    /// Architecture of weight files without a config.json beside them: sdc or tiny.
    #[arg(long)]
    pub preset: Option<String>,
    /// Replace existing files in --out.
    #[arg(long)]
    pub overwrite: bool,
}

pub fn run(args: &AverageArgs) -> Result<()> {
    let preset = match &args.preset {
        Some(name) => Some(
            SdcNetConfig::preset(name)
                .with_context(|| format!("unknown --preset `{name}` (sdc or tiny)"))?,
        ),
        None => None,
    };
    let device = nn::default_device();
    let mut nets = Vec::with_capacity(args.weights.len());
    let mut config: Option<SdcNetConfig> = None;
    for path in &args.weights {
        let config_path = if path.is_dir() {
            path.join("config.json")
        } else {
            path.with_file_name("config.json")
        };
        if preset.is_none() && path.exists() && !config_path.is_file() {
            bail!(
                "{}: no config.json beside the weights: name their architecture with --preset sdc|tiny|dilnet|largenet",
                path.display()
            );
        }
        let (net, c) = nn::load_weights(path, preset.as_ref(), &device)?;
        match &config {
            None => config = Some(c),
            Some(first) if *first != c => bail!(
                "{}: another architecture (`{}`) than {} (`{}`)",
                path.display(),
                c.name,
                args.weights[0].display(),
                first.name
            ),
            Some(_) => {}
        }
        nets.push(net);
    }
    let config = config.context("no weights given")?;
    let mean = nn::average_weights(&nets)?;
    nn::save_weights(&args.out, &mean, &config, args.overwrite)?;
    eprintln!(
        "averaged {} weights of `{}` into {}",
        nets.len(),
        config.name,
        args.out.display()
    );
    Ok(())
}
