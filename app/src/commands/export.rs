//! `sdc export`: learned weights (the shipped ones, or `--weights`) as one `.safetensors`
//! file that PyTorch loads (`bench/sdc_torch.py`'s module, `load_state_dict`) and `--weights`
//! reads back.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use sdc_engine::nn::{self, SdcNetConfig};

#[derive(Debug, clap::Args)]
pub struct ExportArgs {
    /// The network: sdc or tiny.
    #[arg(long, default_value = "sdc")]
    pub descriptor: String,
    /// Weights to export (a folder, .bpk, .pt / .pth or .safetensors, as --weights
    /// elsewhere). Default: the shipped weights of --descriptor.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// The `.safetensors` file to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Replace an existing --out.
    #[arg(long)]
    pub overwrite: bool,
}

pub fn run(args: &ExportArgs) -> Result<()> {
    let preset = SdcNetConfig::preset(&args.descriptor).with_context(|| {
        format!(
            "--descriptor {}: only the learned networks (sdc, tiny, dilnet, largenet) have weights",
            args.descriptor
        )
    })?;
    let is_safetensors = args
        .out
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("safetensors"));
    if !is_safetensors {
        bail!(
            "--out {}: the file must end in .safetensors",
            args.out.display()
        );
    }
    if args.out.exists() && !args.overwrite {
        bail!(
            "{}: exists (pass --overwrite to replace it)",
            args.out.display()
        );
    }
    let device = nn::default_device();
    let (net, config, label) = match &args.weights {
        Some(p) => {
            let (net, config) = nn::load_weights(p, Some(&preset), &device)?;
            (net, config, p.display().to_string())
        }
        None => nn::shipped_weights(&args.descriptor, &device)
            .with_context(|| format!("no trained weights ship for `{}`", args.descriptor))??,
    };
    nn::save_safetensors(&args.out, &net, &config, args.overwrite)?;
    eprintln!(
        "wrote {}: `{}` ({} parameters, {label}); PyTorch: SDCNet(\"{}\").load_state_dict(safetensors.torch.load_file(...))",
        args.out.display(),
        config.name,
        config.num_params(),
        config.name
    );
    Ok(())
}
