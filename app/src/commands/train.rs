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
    /// Synthetic pairs (half stereo, half flow) warped from the training images and the
    /// scenes without ground truth, added to the training set.
    #[arg(long, default_value_t = 0)]
    pub synthetic: usize,
    /// Sampling weight per dataset, `NAME=W` comma-separated (dataset = first folder of a scene
    /// name, `synthetic` for synthetic pairs); each dataset is drawn with probability
    /// proportional to its weight, its scenes uniformly. Unlisted datasets weigh 1.
    #[arg(long, value_delimiter = ',')]
    pub dataset_weights: Vec<String>,
    /// Photometric augmentation (random gain / bias / gamma of each second image). Off by
    /// default: the paper found it hurt.
    #[arg(long)]
    pub photometric: bool,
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
    /// Training implementation: fast (default: the dedicated trainer on the CPU's matrix units,
    /// bf16 or fp32, see --precision), burn (burn's autodiff on flex, the CPU reference; `flex`
    /// is an alias) or wgpu (burn on a GPU; needs a build with `--features wgpu`). burn-ndarray
    /// is not built: its backward pass is ≈ 70× slower.
    #[arg(long, default_value = "fast")]
    pub backend: String,
    /// Start from these weights (a weights folder or file, as --weights elsewhere) with a fresh
    /// optimizer state, e.g. the best weights committed by an earlier run (--backend fast only;
    /// not with --resume).
    #[arg(long, conflicts_with = "resume")]
    pub init: Option<PathBuf>,
    /// Arithmetic of --backend fast: bf16 (AMX / AVX512-BF16, fp32 master weights and Adam) or
    /// fp32. Default: bf16 where the CPU has a bf16 unit, else fp32.
    #[arg(long)]
    pub precision: Option<sdc_engine::nn::Precision>,
    /// Stream the loss and validation accuracy to Rerun.
    #[command(flatten)]
    pub rerun: crate::rerun_out::RerunArgs,
}

/// Scenes under `dirs`: those with ground truth, and the others (image sources for synthetic
/// pairs).
fn load_scenes(dirs: &[PathBuf]) -> Result<(Vec<Scene>, Vec<Scene>)> {
    let limits = Limits::default();
    let (mut with, mut without) = (Vec::new(), Vec::new());
    for dir in dirs {
        for (_, scene) in scene::load_all(dir, None, &limits) {
            let s = scene?;
            if s.gt.is_none() {
                without.push(s);
            } else {
                with.push(s);
            }
        }
    }
    Ok((with, without))
}

/// The dataset a scene belongs to: the first component of its name (`kitti2012/000000` →
/// `kitti2012`; synthetic pairs → `synthetic`).
fn dataset_of(name: &str) -> &str {
    name.split('/').next().unwrap_or(name)
}

/// `n` synthetic pairs (alternating stereo / flow) warped from `sources`' images.
fn synthetic_scenes(sources: &[&sdc_engine::Image<f32>], n: usize, seed: u64) -> Vec<Scene> {
    use sdc_engine::scene::Task;
    use sdc_engine::synthetic::{synthetic_scene, SyntheticConfig};
    if sources.is_empty() {
        return Vec::new();
    }
    (0..n)
        .map(|i| {
            let img = sources[i % sources.len()];
            let fg = sources[(i * 7 + 3) % sources.len()];
            let task = if i % 2 == 0 { Task::Stereo } else { Task::Flow };
            synthetic_scene(
                &format!("synthetic/{i:04}"),
                task,
                img,
                Some(fg),
                &SyntheticConfig::default(),
                seed.wrapping_mul(1_000_003).wrapping_add(i as u64),
            )
        })
        .collect()
}

/// Random gain, bias and gamma on the second image of a pair (seeded), once at load time.
fn photometric(scene: &mut Scene, seed: u64) {
    let mut rng = sdc_engine::imgproc::Rng::new(seed ^ 0xF0_70);
    let gain = 0.8 + 0.4 * rng.uniform() as f32;
    let bias = (rng.uniform() as f32 - 0.5) * 0.1;
    let gamma = 0.8 + 0.4 * rng.uniform() as f32;
    scene.second = scene
        .second
        .map(|v| ((v * gain + bias).clamp(0.0, 1.0)).powf(gamma));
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
    let (all, no_gt) = load_scenes(&args.data)?;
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
    if args.synthetic > 0 {
        let mut sources: Vec<&sdc_engine::Image<f32>> = train.iter().map(|s| &s.first).collect();
        sources.extend(no_gt.iter().flat_map(|s| [&s.first, &s.second]));
        let syn = synthetic_scenes(&sources, args.synthetic, args.seed);
        train.extend(syn);
    }
    if args.photometric {
        for (i, s) in train.iter_mut().enumerate() {
            photometric(s, args.seed.wrapping_add(i as u64));
        }
    }
    let dataset_weight = crate::args::parse_dataset_weights(&args.dataset_weights)?;
    let mut per_dataset = std::collections::BTreeMap::new();
    for s in &train {
        *per_dataset
            .entry(dataset_of(&s.name).to_string())
            .or_insert(0usize) += 1;
    }
    for k in dataset_weight.keys() {
        if !per_dataset.contains_key(k) {
            bail!(
                "--dataset-weights: no training dataset `{k}` (have: {})",
                per_dataset.keys().cloned().collect::<Vec<_>>().join(", ")
            );
        }
    }
    let scene_weights: Vec<f64> = train
        .iter()
        .map(|s| {
            let d = dataset_of(&s.name);
            dataset_weight.get(d).copied().unwrap_or(1.0) / per_dataset[d] as f64
        })
        .collect();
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
        scene_weights,
    };
    let names = |v: &[Scene]| v.iter().map(|s| s.name.clone()).collect::<Vec<_>>();
    let (train_names, val_names) = (names(&train), names(&val));
    if args.backend == "ndarray" {
        bail!("--backend ndarray is not built: its backward pass is about 70x slower than flex; use flex (CPU) or wgpu (GPU)");
    }
    let fast = args.backend == "fast";
    if !fast && args.precision == Some(nn::Precision::Bf16) {
        bail!("--precision bf16 needs --backend fast (burn trains in fp32)");
    }
    let device = nn::device_by_name(match args.backend.as_str() {
        "fast" | "burn" => "flex",
        other => other,
    })?;
    let mut run = TrainingRun::new(config.clone(), train, &val, &device)?;
    if fast {
        run.use_fast_trainer(
            args.precision
                .unwrap_or_else(nn::Precision::default_for_cpu),
        )?;
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let ckpt = args.out.join("checkpoint");
    if args.resume {
        run.resume(&ckpt)
            .with_context(|| format!("resuming from {}", ckpt.display()))?;
        eprintln!("resumed at step {}", run.state.step);
    } else {
        let info = serde_json::json!({
            "run": config, "backend": run.trainer.describe(), "data": args.data, "train_scenes": train_names, "validation_scenes": val_names,
            "synthetic": args.synthetic, "photometric": args.photometric, "dataset_weights": args.dataset_weights,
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
    let rerun_target = args.rerun.target(args.overwrite)?;
    let rerun = rerun_target
        .as_ref()
        .map(|t| crate::rerun_out::RerunLog::open("sdc_train", t))
        .transpose()?;
    let t0 = std::time::Instant::now();
    let mut recent = Vec::new();
    while run.state.step < args.steps {
        let loss = run.step();
        recent.push(loss);
        let step = run.state.step;
        if let Some(r) = &rerun {
            r.train_step(step, &[("loss", f64::from(loss))]);
        }
        if step % args.val_every == 0 || step == args.steps {
            let mean = recent.iter().sum::<f32>() / recent.len().max(1) as f32;
            recent.clear();
            let (vl, va) = run.validate().map_or((f32::NAN, f64::NAN), |(l, a)| (l, a));
            let lr = config.train.learning_rate_at(step);
            if let Some(r) = &rerun {
                r.train_step(
                    step,
                    &[
                        ("val_loss", f64::from(vl)),
                        ("val_accuracy", va),
                        ("learning_rate", lr),
                    ],
                );
            }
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
    if let Some(r) = &rerun {
        r.flush();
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
