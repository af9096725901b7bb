//! `sdc bench`: descriptor, matcher and training-step timings (speed is measured here, never
//! in tests).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use sdc_engine::eval::stereo;
use sdc_engine::io::Limits;
use sdc_engine::nn::Precision;
use sdc_engine::registry::{self, DescriptorOptions, StereoMatcher};

use crate::args::DescriptorArgs;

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
    /// Network: sdc, tiny, dilnet, largenet, or a strided baseline (l2net, patchbatch,
    /// 2stream, ffcnn: patch triplets of its own side, burn only), as `sdc train --preset`.
    #[arg(long, default_value = "tiny")]
    pub preset: String,
    /// Triplets per step.
    #[arg(long, default_value_t = 32)]
    pub batch: usize,
    /// Timed steps (after one warm-up step).
    #[arg(long, default_value_t = 3)]
    pub repeat: usize,
    /// Training implementation: fast (the dedicated bf16/fp32 trainer on the CPU's matrix
    /// units; the default for the SDC family) or burn (burn's autodiff on flex, the reference;
    /// the strided baselines' only one).
    #[arg(long)]
    pub backend: Option<String>,
    /// Arithmetic of the fast trainer (bf16 or fp32; default: bf16 where the CPU has a bf16
    /// unit).
    #[arg(long)]
    pub precision: Option<Precision>,
    /// patch (--batch patch triplets) or dense (--pairs crops of --crop outputs on the sample
    /// pair, every usable reference pixel a triplet), as `sdc train --sampler`.
    #[arg(long, default_value = "patch")]
    pub sampler: sdc_engine::train::Sampler,
    /// Dense: crop pairs per step.
    #[arg(long, default_value_t = 2)]
    pub pairs: usize,
    /// Dense: output size of each crop, WxH (the default is `sdc train`'s stereo crop).
    #[arg(long, default_value = "256x32", value_parser = crate::args::parse_size_wxh)]
    pub crop: (usize, usize),
    /// Dense: candidate negatives per reference, the hardest used (`sdc train
    /// --hard-negatives`; fast trainer only).
    #[arg(long, default_value_t = 1, value_name = "K")]
    pub hard_negatives: usize,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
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

pub fn matcher(args: &BenchMatcherArgs) -> Result<()> {
    use sdc_engine::matching::{sgm_stereo_planned, CostStorage, SgmConfig, SgmPlan};
    if args.repeat == 0 {
        bail!("--repeat must be positive");
    }
    let matcher = StereoMatcher::from_name(&args.matcher)?;
    if let Some(name) = &args.simd {
        let level = sdc_engine::kernels::simd::Level::from_name(name)
            .with_context(|| format!("--simd {name}: not baseline, avx2 or avx512"))?;
        sdc_engine::kernels::simd::set_max_level(level);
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
    let (descriptor, _) =
        registry::make_descriptor(&args.descriptor, &DescriptorOptions::default())?;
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
    let texture = stereo::stereo_texture(matcher, &left, &right);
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
            std::hint::black_box(stereo::match_stereo(
                &fl,
                &fr,
                texture.as_ref(),
                matcher,
                args.max_disp,
                &stereo::MatcherSettings::default(),
            )?);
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
        "simd": sdc_engine::kernels::simd::level().name(),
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
            sdc_engine::kernels::simd::level().name(),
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

pub fn descriptor(args: &BenchDescriptorArgs) -> Result<()> {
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
    let macs =
        sdc_engine::nn::SdcNetConfig::preset(args.descriptor.name()).map(|c| c.macs_per_pixel());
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

pub fn train_step(args: &BenchTrainArgs) -> Result<()> {
    use sdc_engine::nn::{SdcNetConfig, StridedNetConfig};
    use sdc_engine::scene::triplets::{sample_triplets, TripletConfig};
    use sdc_engine::train::{
        dense, scene_patches_sized, DenseConfig, Sampler, StridedTrainer, TrainConfig, Trainer,
    };
    let strided = StridedNetConfig::preset(&args.preset);
    let (net, mut config) = match (SdcNetConfig::preset(&args.preset), &strided) {
        (Some(net), _) => (net.clone(), TrainConfig::for_steps(net, 1000)),
        (None, Some(s)) => {
            let c = TrainConfig::strided_for_steps(s.clone(), 1000);
            (c.net.clone(), c)
        }
        (None, None) => bail!(
            "unknown preset `{}` ({}, {})",
            args.preset,
            SdcNetConfig::PRESETS.join(", "),
            StridedNetConfig::PRESETS.join(", ")
        ),
    };
    let backend = args
        .backend
        .clone()
        .unwrap_or_else(|| if strided.is_some() { "burn" } else { "fast" }.to_string());
    if let (Some(s), Sampler::Dense) = (&strided, args.sampler) {
        bail!(
            "{}: strided networks train on patch triplets (--sampler patch)",
            s.name
        );
    }
    let side = config.patch_side();
    if args.batch == 0 || args.repeat == 0 || args.pairs == 0 {
        bail!("--batch, --pairs and --repeat must be positive");
    }
    let scene = crate::sample::sample_scene()?;
    config.batch = args.batch;
    // The step's input: patch triplets, or dense crops of the sample pair.
    let (patches, groups) = match args.sampler {
        Sampler::Patch => {
            let triplets = sample_triplets(
                &scene,
                &TripletConfig {
                    count: args.batch,
                    ..TripletConfig::default()
                },
            );
            let (mean, std) = strided
                .as_ref()
                .map_or((net.mean, net.std), |s| (s.mean, s.std));
            let patches = scene_patches_sized(&scene, mean, std, side, &triplets);
            (patches, Vec::new())
        }
        Sampler::Dense => {
            let (w, h) = args.crop;
            let dc = DenseConfig {
                pairs_per_step: args.pairs,
                stereo_crop: args.crop,
                flow_crop: args.crop,
                triplets_per_crop: 0,
                hard_negatives: args.hard_negatives,
            };
            dc.validate().map_err(anyhow::Error::msg)?;
            dc.check_memory(&net)?;
            let rf = net.receptive_field();
            let pad = rf / 2 + 1;
            let a = sdc_engine::nn::dense::prepare_input(&scene.first, &net, pad);
            let b = sdc_engine::nn::dense::prepare_input(&scene.second, &net, pad);
            let mut rng = sdc_engine::imgproc::Rng::new(7);
            let mut magnitude = None;
            let views = (&a, &b);
            let crops = (0..args.pairs)
                .map(|_| {
                    dense::draw_crop(&scene, views, pad, rf, &dc, 16, &mut rng, &mut magnitude)
                })
                .collect::<Option<Vec<_>>>()
                .with_context(|| {
                    format!("the sample pair has no usable triplet in crops of {w}x{h}")
                })?;
            (Vec::new(), dense::group_crops(crops))
        }
    };
    let triplets = match args.sampler {
        Sampler::Patch => patches.len(),
        Sampler::Dense => groups.iter().map(|g| g.triplets.len()).sum(),
    };
    let sampler = args.sampler;
    type Step = Box<dyn FnMut() -> Result<f32>>;
    let (backend, precision, kernel, mut step): (&str, &str, &str, Step) = match backend.as_str() {
        "burn" | "fast" if strided.is_some() => {
            if backend == "fast" {
                bail!(
                    "{}: the fast trainer runs the SDC-family networks only (--backend burn)",
                    args.preset
                );
            }
            if args.precision == Some(Precision::Bf16) {
                bail!("--precision bf16 needs --backend fast (burn trains in fp32)");
            }
            let mut trainer = StridedTrainer::new(config, &sdc_engine::nn::default_device())?;
            (
                "burn-flex-autodiff",
                "fp32",
                "fp32",
                Box::new(move || Ok(trainer.train_step(&patches))),
            )
        }
        "burn" => {
            if args.precision == Some(Precision::Bf16) {
                bail!("--precision bf16 needs --backend fast (burn trains in fp32)");
            }
            let mut trainer = Trainer::new(config, &sdc_engine::nn::default_device())?;
            (
                "burn-flex-autodiff",
                "fp32",
                "fp32",
                Box::new(move || match sampler {
                    Sampler::Patch => Ok(trainer.train_step(&patches)),
                    Sampler::Dense => Ok(trainer.train_step_dense(&groups)?),
                }),
            )
        }
        "fast" => {
            let precision = args.precision.unwrap_or_else(Precision::default_for_cpu);
            let mut trainer = sdc_engine::train::fast::FastTrainer::new(config, precision)?;
            let kernel = trainer.tier().name();
            (
                "fast",
                precision.name(),
                kernel,
                Box::new(move || match sampler {
                    Sampler::Patch => Ok(trainer.train_step(&patches)),
                    Sampler::Dense => Ok(trainer.train_step_dense(&groups)?),
                }),
            )
        }
        other => bail!("unknown --backend `{other}` (fast, burn)"),
    };
    step()?;
    let times = time_runs(args.repeat, || {
        std::hint::black_box(step()?);
        Ok(())
    })?;
    let median = median(&times);
    let crop = match args.sampler {
        Sampler::Patch => serde_json::Value::Null,
        Sampler::Dense => serde_json::json!([args.crop.0, args.crop.1]),
    };
    let report = serde_json::json!({
        "preset": args.preset, "sampler": args.sampler.to_string(), "batch": args.batch,
        "pairs": args.pairs, "crop": crop, "hard_negatives": args.hard_negatives, "triplets": triplets, "backend": backend,
        "precision": precision, "kernel": kernel,
        "threads": std::thread::available_parallelism().map_or(1, |n| n.get()),
        "patch": side, "seconds": median, "all_seconds": times,
        "triplets_per_second": triplets as f64 / median, "peak_rss_mb": peak_rss_mb(),
    });
    if args.json {
        println!("{report}");
    } else {
        let what = match args.sampler {
            Sampler::Patch => format!("batch {} ({side}x{side} patches)", args.batch),
            Sampler::Dense => format!(
                "{} crop pairs of {}x{} outputs, {triplets} triplets",
                args.pairs, args.crop.0, args.crop.1
            ),
        };
        println!(
            "{} training step ({backend}, {kernel}), {what}: {median:.3} s median of {}, {:.0} triplets/s, peak RSS {} MB",
            args.preset,
            args.repeat,
            triplets as f64 / median,
            peak_rss_mb().map_or("?".to_owned(), |m| m.to_string()),
        );
    }
    Ok(())
}
