//! Argument pieces shared by the commands: scene arguments and loading, descriptor
//! arguments and construction, the small value parsers.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use sdc_engine::descriptor::{Descriptor, Distance, FeatureMap};
use sdc_engine::io::{Limits, MaskEncoding};
use sdc_engine::nn::{InferenceBackend, Precision};
use sdc_engine::registry::{self, DescriptorOptions};
use sdc_engine::scene::{Scene, ScenePaths, Task};

/// Where the scene(s) come from; shared by `eval` and `triplets`.
#[derive(Debug, Clone, clap::Args)]
pub struct SceneArgs {
    /// stereo, flow or sceneflow (`eval` only: a quadruplet, left/right at t and t+1);
    /// inferred from the ground truth when left out (.flo / KITTI flow = flow).
    #[arg(long, value_parser = parse_task)]
    pub task: Option<TaskArg>,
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

/// `--task`: a pair's task, or scene flow (quadruplets).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TaskArg {
    Pair(Task),
    SceneFlow,
}

impl SceneArgs {
    /// The pair task asked for (`None` also for scene flow).
    pub fn pair_task(&self) -> Option<Task> {
        match self.task {
            Some(TaskArg::Pair(t)) => Some(t),
            _ => None,
        }
    }

    pub fn is_scene_flow(&self) -> bool {
        self.task == Some(TaskArg::SceneFlow)
    }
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
            Scene::from_dir_task(s, args.pair_task(), limits)?
        }
    } else if let (Some(l), Some(r)) = (&args.left, &args.right) {
        Scene::from_paths(
            &ScenePaths {
                task: args.pair_task(),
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
    if args.is_scene_flow() {
        bail!("--task sceneflow takes a quadruplet: `sdc eval --task sceneflow --scene DIR` or `--data DIR`");
    }
    if let Some(t) = args.pair_task() {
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

/// Feature maps computed elsewhere (`.npy`, e.g. from `sdc describe` or `np.save`) for the
/// pair of one scene; shared by `eval` and `triplets`.
#[derive(Debug, Clone, clap::Args)]
pub struct FeatureFileArgs {
    /// The first (left) image's feature map as a .npy array of shape (height, width, dim):
    /// float32 / float64, or uint8 (packed bits, Hamming). Needs --features-right.
    #[arg(long, requires = "features_right")]
    pub features_left: Option<PathBuf>,
    /// The second (right) image's feature map (as --features-left).
    #[arg(long, requires = "features_left")]
    pub features_right: Option<PathBuf>,
    /// How the vectors of --features-left / --features-right are compared: l2 or l1 (float
    /// arrays; l2 by default), hamming (uint8 arrays of packed bits, their default; l1 or l2
    /// reads uint8 values as numbers).
    #[arg(long, value_parser = parse_distance)]
    pub feature_distance: Option<Distance>,
}

impl FeatureFileArgs {
    /// The files given, named by the first one's stem; `None` without --features-left.
    pub fn files(&self) -> Option<crate::compute::FeatureFiles> {
        let (left, right) = (self.features_left.clone()?, self.features_right.clone()?);
        Some(crate::compute::FeatureFiles::new(
            left,
            right,
            self.feature_distance,
        ))
    }

    /// The two maps, checked against `scene`, and the name they are reported under;
    /// `None` without --features-left.
    pub fn load(&self, scene: &Scene) -> Result<Option<(String, [FeatureMap; 2])>> {
        let Some(files) = self.files() else {
            return Ok(None);
        };
        let maps = files.read(scene).map_err(anyhow::Error::msg)?;
        Ok(Some((files.name, maps)))
    }

    /// Refuses the files with --data (they belong to one pair; `sdc eval` has
    /// --features-dir for that), and --feature-distance without any feature files
    /// (`features_dir`: whether the command was given a folder of them).
    pub fn check(&self, data: Option<&Path>, features_dir: bool) -> Result<()> {
        if let (Some(f), Some(d)) = (&self.features_left, data) {
            bail!(
                "--features-left {}: feature files belong to one pair, not to every scene of --data {}",
                f.display(),
                d.display()
            );
        }
        if self.feature_distance.is_some() && self.features_left.is_none() && !features_dir {
            bail!(
                "--feature-distance: no feature files given (--features-left / --features-right)"
            );
        }
        Ok(())
    }
}

/// Options that build a descriptor.
#[derive(Debug, Clone, clap::Args)]
pub struct DescriptorArgs {
    /// Descriptor: census, brief, sift, daisy, sobel (hand-made), sdc, tiny, dilnet, largenet, l2net, patchbatch, 2stream, ffcnn (learned; Table 1's baselines dilnet, largenet, l2net, patchbatch, 2stream and ffcnn ship no weights: give --weights (a run of `sdc train --preset NAME`) or --untrained).
    /// Default: census.
    #[arg(long)]
    pub descriptor: Option<String>,
    /// Weights of a learned descriptor: a folder (model.bpk + config.json), a .bpk, a PyTorch
    /// .pt/.pth / .safetensors state_dict, or `untrained` (seeded random weights). Without it: the shipped trained weights
    /// (`assets/weights/sdc`, `assets/weights/tiny`, embedded in the binary).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Seed of the random weights (with --untrained).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Use seeded random weights instead of the shipped trained ones (ablations).
    #[arg(long, conflicts_with = "weights")]
    pub untrained: bool,
    /// Inference implementation: fast (dedicated CPU path) or burn (burn's forward).
    #[arg(long, default_value = "fast", value_parser = parse_backend)]
    pub backend: InferenceBackend,
    /// burn device for --backend burn: flex (CPU) or wgpu (needs the `wgpu` cargo feature).
    #[arg(long, default_value = "flex")]
    pub device: String,
    /// Arithmetic of the learned descriptors on the fast backend: bf16 (AMX or AVX512-BF16 matrix units,
    /// fp32 accumulation) or fp32. Default: bf16 where the CPU has a bf16 unit, else fp32.
    #[arg(long)]
    pub precision: Option<Precision>,
    /// Output pixels per tile of dense inference (bounds memory; results do not depend on it).
    #[arg(long, default_value_t = sdc_engine::nn::dense::DEFAULT_TILE)]
    pub tile_pixels: usize,
}

impl DescriptorArgs {
    /// The descriptor asked for, census by default.
    pub fn name(&self) -> &str {
        self.descriptor.as_deref().unwrap_or("census")
    }

    pub fn build(&self) -> Result<(Box<dyn Descriptor>, Option<String>)> {
        if self.tile_pixels == 0 {
            bail!("--tile-pixels must be positive");
        }
        if let Some(w) = &self.weights {
            if !sdc_engine::registry::DescriptorKind::is_learned_name(self.name()) {
                bail!(
                    "--weights {}: `{}` takes no weights (only the learned ones do: {})",
                    w.display(),
                    self.name(),
                    learned_names()
                );
            }
        }
        let (path, untrained) = weights_choice(self.weights.as_ref(), self.untrained);
        let (d, weights) = registry::make_descriptor(
            self.name(),
            &DescriptorOptions {
                weights: path,
                seed: self.seed,
                backend: self.backend,
                tile: self.tile_pixels,
                device: self.device.clone(),
                untrained,
                precision: self.precision,
            },
        )?;
        crate::compute::warn_if_untrained(d.name(), weights.as_deref());
        Ok((d, weights))
    }
}

/// Makes `precision` the process-wide default of the learned descriptors (the explorer builds
/// them with default options): fp32 caps the kernel tier; bf16 is checked against the CPU.
pub(crate) fn apply_precision(precision: Option<Precision>) -> Result<()> {
    match precision {
        None => {}
        Some(Precision::Fp32) => {
            sdc_engine::kernels::matmul::set_max_tier(sdc_engine::nn::Tier::Fp32)
        }
        Some(p @ Precision::Bf16) => {
            p.tier().map_err(anyhow::Error::msg)?;
        }
    }
    Ok(())
}

pub(crate) fn parse_distance(s: &str) -> Result<Distance, String> {
    match s {
        "l1" => Ok(Distance::L1),
        "l2" => Ok(Distance::L2),
        "hamming" => Ok(Distance::Hamming),
        _ => Err(format!("`{s}` is not a distance (l1, l2, hamming)")),
    }
}

pub(crate) fn parse_backend(s: &str) -> Result<InferenceBackend, String> {
    match s {
        "fast" => Ok(InferenceBackend::Fast),
        "burn" => Ok(InferenceBackend::Burn),
        _ => Err(format!("`{s}` is not a backend (fast, burn)")),
    }
}

pub(crate) fn parse_task(s: &str) -> Result<TaskArg, String> {
    match s {
        "stereo" => Ok(TaskArg::Pair(Task::Stereo)),
        "flow" => Ok(TaskArg::Pair(Task::Flow)),
        "sceneflow" | "scene-flow" | "scene_flow" => Ok(TaskArg::SceneFlow),
        _ => Err(format!("`{s}` is not a task (stereo, flow, sceneflow)")),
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

/// A crop size `WxH` in pixels, each side 1 to 4096 (`--stereo-crop`, `--flow-crop`).
pub fn parse_size_wxh(s: &str) -> Result<(usize, usize), String> {
    s.split_once(['x', 'X'])
        .and_then(|(w, h)| Some((w.trim().parse::<usize>().ok()?, h.trim().parse().ok()?)))
        .filter(|&(w, h)| (1..=4096).contains(&w) && (1..=4096).contains(&h))
        .ok_or_else(|| format!("`{s}` is not WxH in pixels, each side 1 to 4096, e.g. 256x32"))
}

/// `--size WxH` of the headless window, each side 200 to 8192 points.
pub fn parse_window_size(s: &str) -> Result<(f32, f32)> {
    s.split_once('x')
        .and_then(|(w, h)| Some((w.parse::<f32>().ok()?, h.parse::<f32>().ok()?)))
        .filter(|(w, h)| (200.0..=8192.0).contains(w) && (200.0..=8192.0).contains(h))
        .with_context(|| format!("--size {s}: expected WxH between 200 and 8192"))
}

/// `--dataset-weights NAME=W,...`: a sampling weight (finite, at least 0) per dataset.
pub fn parse_dataset_weights(list: &[String]) -> Result<std::collections::BTreeMap<String, f64>> {
    let mut out = std::collections::BTreeMap::new();
    for w in list {
        let parsed = w
            .split_once('=')
            .and_then(|(k, v)| Some((k.to_string(), v.parse::<f64>().ok()?)))
            .filter(|(k, v)| !k.is_empty() && v.is_finite() && *v >= 0.0);
        let Some((k, v)) = parsed else {
            bail!("--dataset-weights {w}: expected NAME=WEIGHT with a weight >= 0");
        };
        out.insert(k, v);
    }
    Ok(out)
}

/// `--weights` of the learned descriptors: `sdc=PATH` / `tiny=PATH`, or a bare `PATH` when
/// exactly one learned descriptor is among `listed` (the one parser of every command).
pub fn parse_named_weights(
    list: &[String],
    listed: &[String],
) -> Result<std::collections::BTreeMap<String, PathBuf>> {
    use sdc_engine::registry::DescriptorKind;
    let learned: Vec<&String> = listed
        .iter()
        .filter(|d| DescriptorKind::is_learned_name(d))
        .collect();
    let mut out = std::collections::BTreeMap::new();
    for w in list {
        match w.split_once('=') {
            Some((name, path)) if DescriptorKind::is_learned_name(name) => {
                out.insert(name.to_string(), PathBuf::from(path));
            }
            Some((name, _)) if DescriptorKind::from_name(name).is_some() => {
                bail!(
                    "--weights {w}: only the learned descriptors ({}) take weights",
                    learned_names()
                )
            }
            _ if learned.len() == 1 => {
                out.insert(learned[0].clone(), PathBuf::from(w));
            }
            _ => bail!(
                "--weights {w}: say which network it is for (NAME=PATH, e.g. sdc=PATH) when not exactly one learned descriptor is listed"
            ),
        }
    }
    Ok(out)
}

/// The learned descriptors' names, comma-separated (for messages).
pub fn learned_names() -> String {
    use sdc_engine::registry::DescriptorKind;
    DescriptorKind::ALL
        .into_iter()
        .filter(|d| d.is_learned())
        .map(DescriptorKind::name)
        .collect::<Vec<_>>()
        .join(", ")
}

/// A learned descriptor's weights as `(path, untrained)`
/// ([`sdc_engine::registry::resolve_weights`]: `NAME=untrained` means random weights for that
/// network alone; without an entry, the command's `--untrained` flag decides).
pub fn weights_choice(weights: Option<&PathBuf>, untrained_flag: bool) -> (Option<PathBuf>, bool) {
    sdc_engine::registry::resolve_weights(weights.map(PathBuf::as_path), untrained_flag)
}

/// SGM's penalties and ELAS' preset, for `sdc eval` and the explorer.
#[derive(Debug, Clone, clap::Args)]
pub struct MatcherSettingsArgs {
    /// SGM's penalty P1 for disparity steps of 1 between neighbours (default: the reference
    /// implementation's 10, in the matcher's cost units).
    #[arg(long)]
    pub sgm_p1: Option<u16>,
    /// SGM's penalty P2 for larger steps (default 120); at least P1.
    #[arg(long)]
    pub sgm_p2: Option<u16>,
    /// ELAS parameter set: middlebury (libelas' MIDDLEBURY, the paper's) or robotics
    /// (libelas' ROBOTICS, for driving scenes such as KITTI).
    #[arg(long, default_value = "middlebury")]
    pub elas_preset: String,
}

impl MatcherSettingsArgs {
    /// The settings, checked (P1 <= P2, P2 > 0, a known preset).
    pub fn settings(&self) -> Result<sdc_engine::eval::stereo::MatcherSettings> {
        let settings = sdc_engine::eval::stereo::MatcherSettings {
            sgm_p1: self.sgm_p1,
            sgm_p2: self.sgm_p2,
            elas_preset: sdc_engine::eval::stereo::ElasPreset::from_name(&self.elas_preset)
                .map_err(|e| anyhow::anyhow!("--elas-preset: {e}"))?,
        };
        settings
            .validate()
            .map_err(|e| anyhow::anyhow!("--sgm-p1 / --sgm-p2: {e}"))?;
        Ok(settings)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_small_parsers_accept_what_the_help_says_and_nothing_else() {
        assert_eq!(parse_pixel("3,4"), Ok((3, 4)));
        assert!(parse_pixel("3;4").is_err());
        assert_eq!(parse_window_size("1400x1000").ok(), Some((1400.0, 1000.0)));
        assert_eq!(parse_size_wxh("256x32"), Ok((256, 32)));
        for bad in ["256", "0x32", "x", "256x-1", "5000x10"] {
            assert!(parse_size_wxh(bad).is_err(), "{bad}");
        }
        for bad in ["1400", "100x1000", "1400x9000", "axb", "1400x"] {
            assert!(parse_window_size(bad).is_err(), "{bad}");
        }
        let dw =
            parse_dataset_weights(&["kitti2012=2".into(), "sintel=0.5".into()]).expect("valid");
        assert_eq!(dw.get("kitti2012"), Some(&2.0));
        assert_eq!(dw.get("sintel"), Some(&0.5));
        for bad in ["kitti", "kitti=-1", "kitti=nan", "=1", "kitti=x"] {
            assert!(parse_dataset_weights(&[bad.into()]).is_err(), "{bad}");
        }
        let s = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>();
        let w = parse_named_weights(&s(&["sdc=a/b"]), &s(&["census", "sdc"])).expect("named");
        assert_eq!(w.get("sdc"), Some(&PathBuf::from("a/b")));
        let w = parse_named_weights(&s(&["a/b"]), &s(&["tiny", "census"])).expect("bare");
        assert_eq!(w.get("tiny"), Some(&PathBuf::from("a/b")));
        assert!(parse_named_weights(&s(&["a/b"]), &s(&["tiny", "sdc"])).is_err());
        assert!(parse_named_weights(&s(&["census=a"]), &s(&["census"])).is_err());
        let w = parse_named_weights(&s(&["ffcnn=untrained"]), &s(&["sdc", "ffcnn"])).expect("u");
        assert_eq!(weights_choice(w.get("ffcnn"), false), (None, true));
        assert_eq!(weights_choice(w.get("sdc"), false), (None, false));
        assert_eq!(weights_choice(w.get("sdc"), true), (None, true));
        let p = PathBuf::from("a/b");
        assert_eq!(weights_choice(Some(&p), true), (Some(p.clone()), false));
        assert_eq!(parse_task("flow"), Ok(TaskArg::Pair(Task::Flow)));
        assert_eq!(parse_task("sceneflow"), Ok(TaskArg::SceneFlow));
        assert!(parse_task("depth").is_err());
    }
}
