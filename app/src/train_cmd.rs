//! `sdc train`: triplet training of SDC / Tiny on folders of scenes with ground truth.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use sdc_engine::io::Limits;
use sdc_engine::nn::{self, SdcNetConfig};
use sdc_engine::scene::{self, Scene};
use sdc_engine::train::{RunConfig, TrainConfig, TrainingRun};

/// Scenes held out for validation when present (never trained on).
pub const DEFAULT_VALIDATION: &[&str] =
    &["middlebury2003/teddy", "kitti2012/000100", "sintel/cave_2"];

#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// Network: sdc or tiny.
    #[arg(long, default_value = "tiny")]
    pub preset: String,
    /// Comma-separated folders; every scene with ground truth under them is used.
    #[arg(long, value_delimiter = ',', required = true)]
    pub data: Vec<PathBuf>,
    /// Training steps (batches).
    #[arg(long)]
    pub steps: usize,
    /// Output folder: weights (model.bpk + config.json), log.csv, train_config.json, checkpoint/.
    #[arg(long)]
    pub out: PathBuf,
    /// Continue the run in --out from its last checkpoint.
    #[arg(long)]
    pub resume: bool,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Triplets per step.
    #[arg(long, default_value_t = 32)]
    pub batch: usize,
    /// Initial learning rate (decays by 0.7 every tenth of --steps).
    #[arg(long, default_value_t = 0.001)]
    pub lr: f64,
    /// Hinge threshold tau on squared distances (default: TrainConfig's).
    #[arg(long)]
    pub tau: Option<f32>,
    /// Hinge margin m on squared distances (default: TrainConfig's).
    #[arg(long)]
    pub margin: Option<f32>,
    /// Validation (and checkpoint) every this many steps.
    #[arg(long, default_value_t = 100)]
    pub val_every: usize,
    /// Comma-separated scene names (relative to their data folder) held out for validation.
    #[arg(long, value_delimiter = ',')]
    pub validation: Vec<String>,
    /// Replace an existing --out (without --resume).
    #[arg(long)]
    pub overwrite: bool,
}

fn load_scenes(dirs: &[PathBuf]) -> Result<Vec<Scene>> {
    let limits = Limits::default();
    let mut out = Vec::new();
    for dir in dirs {
        for p in scene::discover(dir) {
            let mut s = Scene::from_dir(&p, &limits)?;
            if s.gt.is_none() {
                continue;
            }
            s.name = p.strip_prefix(dir).unwrap_or(&p).display().to_string();
            out.push(s);
        }
    }
    Ok(out)
}

pub fn run(args: &TrainArgs) -> Result<()> {
    let Some(net) = SdcNetConfig::preset(&args.preset) else {
        bail!("unknown preset `{}` (sdc, tiny)", args.preset);
    };
    if args.steps == 0 || args.batch == 0 || args.val_every == 0 {
        bail!("--steps, --batch and --val-every must be positive");
    }
    let non_empty = || {
        std::fs::read_dir(&args.out)
            .map(|mut d| d.next().is_some())
            .unwrap_or(true)
    };
    if args.out.exists() && !args.resume && !args.overwrite && non_empty() {
        bail!(
            "{}: exists and is not empty (pass --resume to continue or --overwrite)",
            args.out.display()
        );
    }
    let all = load_scenes(&args.data)?;
    let wanted: Vec<String> = if args.validation.is_empty() {
        DEFAULT_VALIDATION.iter().map(|s| s.to_string()).collect()
    } else {
        args.validation.clone()
    };
    let (mut val, mut train): (Vec<Scene>, Vec<Scene>) =
        all.into_iter().partition(|s| wanted.contains(&s.name));
    if val.is_empty() && train.len() >= 2 {
        val.push(train.pop().expect("two scenes"));
    }
    if train.is_empty() {
        bail!("no training scene with ground truth under {:?}", args.data);
    }
    let mut train_cfg = TrainConfig::new(net.clone(), args.steps);
    train_cfg.batch = args.batch;
    train_cfg.learning_rate = args.lr;
    train_cfg.seed = args.seed;
    if let Some(t) = args.tau {
        train_cfg.tau = t;
    }
    if let Some(m) = args.margin {
        train_cfg.margin = m;
    }
    let config = RunConfig {
        train: train_cfg,
        steps: args.steps,
        triplets_per_image: 100,
        chunk_batches: (3200 / args.batch).max(1),
        val_every: args.val_every,
        val_triplets: 500,
    };
    let names = |v: &[Scene]| v.iter().map(|s| s.name.clone()).collect::<Vec<_>>();
    let (train_names, val_names) = (names(&train), names(&val));
    let mut run = TrainingRun::new(config.clone(), train, &val, &nn::default_device())?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let ckpt = args.out.join("checkpoint");
    if args.resume {
        run.resume(&ckpt)
            .with_context(|| format!("resuming from {}", ckpt.display()))?;
        eprintln!("resumed at step {}", run.state.step);
    } else {
        let info = serde_json::json!({
            "run": config, "data": args.data, "train_scenes": train_names, "validation_scenes": val_names,
            "command": std::env::args().collect::<Vec<_>>(),
        });
        sdc_engine::io::write_atomic(
            &args.out.join("train_config.json"),
            &serde_json::to_vec_pretty(&info)?,
            true,
        )?;
        std::fs::write(
            args.out.join("log.csv"),
            "step,learning_rate,loss,val_loss,val_accuracy,seconds\n",
        )?;
    }
    let mut log = std::fs::OpenOptions::new()
        .append(true)
        .open(args.out.join("log.csv"))?;
    let t0 = std::time::Instant::now();
    let mut recent = Vec::new();
    while run.state.step < args.steps {
        recent.push(run.step());
        let step = run.state.step;
        if step % args.val_every == 0 || step == args.steps {
            let mean = recent.iter().sum::<f32>() / recent.len().max(1) as f32;
            recent.clear();
            let (vl, va) = run.validate().map_or((f32::NAN, f64::NAN), |(l, a)| (l, a));
            let lr = config.train.learning_rate_at(step);
            writeln!(
                log,
                "{step},{lr},{mean},{vl},{va},{:.1}",
                t0.elapsed().as_secs_f64()
            )?;
            eprintln!(
                "step {step}/{}: loss {mean:.4}, validation loss {vl:.4}, accuracy {va:.2} %, {:.0} s",
                args.steps,
                t0.elapsed().as_secs_f64()
            );
            run.checkpoint(&ckpt)?;
        }
    }
    nn::save_weights(&args.out, &run.trainer.inference_net(), &net, true)?;
    write_done(&args.out, &val_names)?;
    Ok(())
}

fn write_done(out: &Path, val: &[String]) -> Result<()> {
    println!(
        "weights in {} (use --weights {}); validation scenes: {}",
        out.display(),
        out.display(),
        if val.is_empty() {
            "none".to_string()
        } else {
            val.join(", ")
        }
    );
    Ok(())
}
