//! The one list of matchers and descriptor kinds by name, and the descriptor factory: the CLI,
//! the explorer, the headless report, Rerun and the evaluation ([`crate::eval`], which sits
//! above this module) use only these, so a name accepted in one place is accepted in all
//! (aliases such as `flowfields` included).

use thiserror::Error;

use crate::descriptor::{
    Brief, Census, Daisy, DenseSift, Descriptor, SdcDescriptor, SobelElas, StridedDescriptor,
};
use crate::nn::{
    self, DenseSdc, InferenceBackend, NnError, SdcNetConfig, StridedDense, StridedNetConfig,
};
use crate::scene::Task;

/// A name that is not in the registry, or a descriptor that cannot be built as asked.
#[derive(Debug, Error)]
pub enum RegistryError {
    #[error(
        "unknown descriptor `{0}` (available: {names})",
        names = DescriptorKind::names()
    )]
    UnknownDescriptor(String),
    #[error("unknown matcher `{0}` for {1} (available: {2})")]
    UnknownMatcher(String, Task, &'static str),
    #[error("unknown matcher `{0}` (stereo: {1}; flow: {2})")]
    UnknownMatcherAny(String, &'static str, &'static str),
    #[error("{0}")]
    Unsupported(String),
    #[error(transparent)]
    Nn(#[from] NnError),
}

/// Stereo matchers by command-line name.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum StereoMatcher {
    /// Winner-takes-all with left-right check ([`crate::matching::wta_stereo`]).
    Wta,
    /// Semi-global matching with the reference implementation's defaults ([`crate::matching::sgm_stereo`]).
    Sgm,
    /// ELAS with libelas' MIDDLEBURY setting ([`crate::matching::elas_stereo`]).
    Elas,
}

impl StereoMatcher {
    pub const NAMES: &'static str = "wta, sgm, elas";

    pub fn from_name(name: &str) -> Result<Self, RegistryError> {
        match name {
            "wta" => Ok(Self::Wta),
            "sgm" => Ok(Self::Sgm),
            "elas" => Ok(Self::Elas),
            other => Err(RegistryError::UnknownMatcher(
                other.to_string(),
                Task::Stereo,
                Self::NAMES,
            )),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Wta => "wta",
            Self::Sgm => "sgm",
            Self::Elas => "elas",
        }
    }
}

/// Optical-flow matchers by command-line name.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum FlowMatcher {
    /// Coarse-to-fine PatchMatch: sparse matches, one per 3×3 block ([`crate::matching::cpm`]).
    Cpm,
    /// FlowFields++: dense field, consistency check, outlier filtering ([`crate::matching::flowfields`]).
    Ffpp,
}

impl FlowMatcher {
    pub const NAMES: &'static str = "cpm, ffpp";

    pub fn from_name(name: &str) -> Result<Self, RegistryError> {
        match name {
            "cpm" => Ok(Self::Cpm),
            "ffpp" | "flowfields" | "ff++" => Ok(Self::Ffpp),
            other => Err(RegistryError::UnknownMatcher(
                other.to_string(),
                Task::Flow,
                Self::NAMES,
            )),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Cpm => "cpm",
            Self::Ffpp => "ffpp",
        }
    }
}

/// How to build a learned descriptor.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DescriptorOptions {
    /// Weights (folder, `.bpk`, `.pt`/`.pth`, `.safetensors`); `None`: the shipped weights of
    /// the preset where they exist, else seeded random weights.
    pub weights: Option<std::path::PathBuf>,
    /// Use seeded random weights even where trained weights ship (ablations).
    pub untrained: bool,
    /// Seed of the random weights used without `weights`.
    pub seed: u64,
    pub backend: InferenceBackend,
    /// Output pixels per tile of dense inference.
    pub tile: usize,
    /// burn device for the `burn` backend: `flex` (CPU) or `wgpu` (with that feature).
    pub device: String,
    /// Arithmetic of the fast backend; `None`: bf16 where the CPU has a bf16 unit (and the
    /// backend is `fast`), fp32 elsewhere ([`nn::Precision::default_for_cpu`]).
    pub precision: Option<nn::Precision>,
}

impl Default for DescriptorOptions {
    fn default() -> Self {
        Self {
            weights: None,
            untrained: false,
            seed: 0,
            backend: InferenceBackend::Fast,
            tile: nn::dense::DEFAULT_TILE,
            device: "flex".into(),
            precision: None,
        }
    }
}

impl DescriptorOptions {
    /// The precision a learned descriptor built with these options runs in: the one asked for,
    /// else bf16 on the fast backend where the CPU has a bf16 unit, else fp32.
    pub fn effective_precision(&self) -> nn::Precision {
        self.precision.unwrap_or(match self.backend {
            InferenceBackend::Fast => nn::Precision::default_for_cpu(),
            InferenceBackend::Burn => nn::Precision::Fp32,
        })
    }
}

/// The weights word that means seeded random weights for one network (`--weights
/// NAME=untrained`, the explorer's weights field).
pub const UNTRAINED: &str = "untrained";

/// A learned descriptor's weights as `(path, untrained)` for [`DescriptorOptions`]: the word
/// [`UNTRAINED`] means random weights for that network alone; any other path is loaded; no
/// path leaves the choice to `untrained_flag` (a front end's `--untrained`).
pub fn resolve_weights(
    weights: Option<&std::path::Path>,
    untrained_flag: bool,
) -> (Option<std::path::PathBuf>, bool) {
    match weights {
        Some(p) if p.as_os_str() == UNTRAINED => (None, true),
        Some(p) => (Some(p.to_path_buf()), false),
        None => (None, untrained_flag),
    }
}

/// Descriptors by command-line name. Returns the descriptor and a description of its weights
/// (`None` for hand-made descriptors).
pub fn make_descriptor(
    name: &str,
    options: &DescriptorOptions,
) -> Result<(Box<dyn Descriptor>, Option<String>), RegistryError> {
    match name {
        "census" => Ok((Box::new(Census::default()), None)),
        "brief" => Ok((Box::new(Brief::default()), None)),
        "sift" => Ok((Box::new(DenseSift::default()), None)),
        "daisy" => Ok((Box::new(Daisy::default()), None)),
        "sobel" => Ok((Box::new(SobelElas), None)),
        _ if StridedNetConfig::preset(name).is_some() => strided_descriptor(name, options),
        _ if DescriptorKind::is_learned_name(name) => {
            let preset = SdcNetConfig::preset(name)
                .ok_or_else(|| RegistryError::UnknownDescriptor(name.to_string()))?;
            let device = nn::device_by_name(&options.device)?;
            if options.device != "flex" && options.backend == InferenceBackend::Fast {
                return Err(RegistryError::Unsupported(format!(
                    "the fast path runs on the CPU: use --backend burn with --device {}",
                    options.device
                )));
            }
            let (net, config, weights) = match &options.weights {
                Some(path) => {
                    let (net, config) = nn::load_weights(path, Some(&preset), &device)?;
                    (net, config, path.display().to_string())
                }
                None => match nn::shipped_weights(name, &device).filter(|_| !options.untrained) {
                    Some(shipped) => shipped?,
                    // Random weights stand in for trained ones only when asked for.
                    None if !options.untrained => {
                        return Err(RegistryError::Unsupported(format!(
                            "{name}: no trained weights ship with SDC Explorer: pass --weights \
                             (a run of `sdc train --preset {name}`), or --untrained for random ones"
                        )))
                    }
                    None => (
                        nn::random_weights(&preset, options.seed, &device)?,
                        preset,
                        format!("untrained (random, seed {})", options.seed),
                    ),
                },
            };
            let precision = options.effective_precision();
            let dense = DenseSdc::new(config, net, device)
                .with_backend(options.backend)
                .with_tile(options.tile)
                .with_precision(precision)
                .map_err(RegistryError::Unsupported)?;
            Ok((Box::new(SdcDescriptor::new(dense)), Some(weights)))
        }
        other => Err(RegistryError::UnknownDescriptor(other.to_string())),
    }
}

/// A strided baseline of Table 1 ([`StridedNetConfig`]): fp32, the dedicated CPU forward with
/// the fast backend on the CPU, burn's forward with `--backend burn` or on another device, with the weights of `--weights` (a run of `sdc train --preset NAME`), or seeded
/// random ones with `untrained` (no trained weights ship).
fn strided_descriptor(
    name: &str,
    options: &DescriptorOptions,
) -> Result<(Box<dyn Descriptor>, Option<String>), RegistryError> {
    let config = StridedNetConfig::preset(name)
        .ok_or_else(|| RegistryError::UnknownDescriptor(name.to_string()))?;
    if options.precision == Some(nn::Precision::Bf16) {
        return Err(RegistryError::Unsupported(format!(
            "{name}: runs in fp32 (the bf16 kernels are SDC-family only)"
        )));
    }
    let device = nn::device_by_name(&options.device)?;
    let (net, weights) = match &options.weights {
        Some(path) => (
            nn::load_strided_weights(path, &config, &device)?,
            path.display().to_string(),
        ),
        None if options.untrained => (
            config.init_seeded(&device, options.seed),
            format!("untrained (random, seed {})", options.seed),
        ),
        None => {
            return Err(RegistryError::Unsupported(format!(
                "{name}: no trained weights ship with SDC Explorer: pass --weights {name}=DIR (a \
                 run of `sdc train --preset {name}`), or --untrained for random ones"
            )))
        }
    };
    let dense = StridedDense::new(config, net, device).with_backend(options.backend);
    Ok((Box::new(StridedDescriptor::new(dense)), Some(weights)))
}

/// A matcher of either task.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Matcher {
    Stereo(StereoMatcher),
    Flow(FlowMatcher),
}

impl Matcher {
    /// Every matcher, stereo first, in the order menus show them.
    pub const ALL: [Matcher; 5] = [
        Matcher::Stereo(StereoMatcher::Wta),
        Matcher::Stereo(StereoMatcher::Sgm),
        Matcher::Stereo(StereoMatcher::Elas),
        Matcher::Flow(FlowMatcher::Cpm),
        Matcher::Flow(FlowMatcher::Ffpp),
    ];

    /// The matchers of `task` (stereo for any task that is not flow).
    pub fn for_task(task: Task) -> impl Iterator<Item = Matcher> {
        Self::ALL.into_iter().filter(move |m| {
            m.task()
                == if task == Task::Flow {
                    Task::Flow
                } else {
                    Task::Stereo
                }
        })
    }

    /// By command-line name or alias (`ffpp`, `flowfields`, `ff++`).
    pub fn from_name(name: &str) -> Result<Self, RegistryError> {
        if let Ok(m) = StereoMatcher::from_name(name) {
            return Ok(Self::Stereo(m));
        }
        FlowMatcher::from_name(name).map(Self::Flow).map_err(|_| {
            RegistryError::UnknownMatcherAny(
                name.to_string(),
                StereoMatcher::NAMES,
                FlowMatcher::NAMES,
            )
        })
    }

    /// The canonical name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Stereo(m) => m.name(),
            Self::Flow(m) => m.name(),
        }
    }

    pub fn task(self) -> Task {
        match self {
            Self::Stereo(_) => Task::Stereo,
            Self::Flow(_) => Task::Flow,
        }
    }

    /// The descriptor the matcher was published with, which the paper's Tables 2–4 compare SDC
    /// against ("Original"): the 9×7 symmetric census of the SGM implementation the paper uses
    /// (also WTA's), libelas' Sobel descriptor for ELAS, SIFT for CPM and FlowFields++.
    pub fn original_descriptor(self) -> DescriptorKind {
        match self {
            Self::Stereo(StereoMatcher::Wta | StereoMatcher::Sgm) => DescriptorKind::Census,
            Self::Stereo(StereoMatcher::Elas) => DescriptorKind::Sobel,
            Self::Flow(FlowMatcher::Cpm | FlowMatcher::Ffpp) => DescriptorKind::Sift,
        }
    }

    /// What `sdc eval` runs when no matcher is named: WTA for stereo, CPM for flow.
    pub fn default_for(task: Task) -> Self {
        match task {
            Task::Flow => Self::Flow(FlowMatcher::Cpm),
            _ => Self::Stereo(StereoMatcher::Wta),
        }
    }
}

/// The size of a learned descriptor (Table 1's RF, Size and Factor columns).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Architecture {
    pub receptive_field: usize,
    pub parameters: usize,
    pub factor: usize,
}

/// The descriptors by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum DescriptorKind {
    Sdc,
    Tiny,
    /// Table 1's DilNet ([`crate::nn::SdcNetConfig::dilnet`]).
    DilNet,
    /// Table 1's LargeNet ([`crate::nn::SdcNetConfig::largenet`]).
    LargeNet,
    /// Table 1's L2Net ([`crate::nn::StridedNetConfig::l2net`]): strided, factor 4.
    L2Net,
    /// Table 1's PatchBatch ([`crate::nn::StridedNetConfig::patchbatch`]): pooled, factor 16.
    PatchBatch,
    /// Table 1's 2Stream ([`crate::nn::StridedNetConfig::two_stream`]): central-surround,
    /// factor 4 (its surround stream 8).
    TwoStream,
    /// Table 1's FFCNN ([`crate::nn::StridedNetConfig::ffcnn`]): FlowFieldsCNN, factor 4.
    Ffcnn,
    Census,
    Brief,
    Sift,
    Daisy,
    Sobel,
}

impl DescriptorKind {
    /// Every descriptor, the learned ones first, in the order menus show them.
    pub const ALL: [DescriptorKind; 13] = [
        Self::Sdc,
        Self::Tiny,
        Self::DilNet,
        Self::LargeNet,
        Self::L2Net,
        Self::PatchBatch,
        Self::TwoStream,
        Self::Ffcnn,
        Self::Census,
        Self::Brief,
        Self::Sift,
        Self::Daisy,
        Self::Sobel,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Self::Sdc => "sdc",
            Self::Tiny => "tiny",
            Self::DilNet => "dilnet",
            Self::LargeNet => "largenet",
            Self::L2Net => "l2net",
            Self::PatchBatch => "patchbatch",
            Self::TwoStream => "2stream",
            Self::Ffcnn => "ffcnn",
            Self::Census => "census",
            Self::Brief => "brief",
            Self::Sift => "sift",
            Self::Daisy => "daisy",
            Self::Sobel => "sobel",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|d| d.name() == name)
    }

    /// Networks with weights (`--weights`, `--precision` apply to these only).
    pub fn is_learned(self) -> bool {
        matches!(
            self,
            Self::Sdc
                | Self::Tiny
                | Self::DilNet
                | Self::LargeNet
                | Self::L2Net
                | Self::PatchBatch
                | Self::TwoStream
                | Self::Ffcnn
        )
    }

    /// Table 1's architecture columns of a learned descriptor: receptive field (px), parameter
    /// count and sub-sampling factor (1: a dense map, exact at every pixel). `None` for the
    /// hand-made ones.
    pub fn architecture(self) -> Option<Architecture> {
        if let Some(s) = crate::nn::StridedNetConfig::preset(self.name()) {
            return Some(Architecture {
                receptive_field: s.patch,
                parameters: s.num_params(),
                factor: s.factor(),
            });
        }
        let config = crate::nn::SdcNetConfig::preset(self.name())?;
        Some(Architecture {
            receptive_field: config.receptive_field(),
            parameters: config.num_params(),
            factor: 1,
        })
    }

    /// Whether `name` is a learned descriptor.
    pub fn is_learned_name(name: &str) -> bool {
        Self::from_name(name).is_some_and(Self::is_learned)
    }

    /// All names, comma-separated (for messages).
    pub fn names() -> String {
        Self::ALL.map(Self::name).join(", ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_aliases_resolve() {
        for m in Matcher::ALL {
            assert_eq!(Matcher::from_name(m.name()).ok(), Some(m));
        }
        assert_eq!(
            Matcher::from_name("flowfields").ok(),
            Some(Matcher::Flow(FlowMatcher::Ffpp))
        );
        let e = Matcher::from_name("nope").expect_err("unknown");
        assert!(e.to_string().contains("wta, sgm, elas"), "{e}");
        assert_eq!(Matcher::for_task(Task::Flow).count(), 2);
        assert_eq!(Matcher::for_task(Task::Stereo).count(), 3);
        let original = |m: &str| Matcher::from_name(m).expect(m).original_descriptor();
        assert_eq!(original("sgm"), DescriptorKind::Census);
        assert_eq!(original("elas"), DescriptorKind::Sobel);
        assert_eq!(original("ff++"), DescriptorKind::Sift);
        assert_eq!(original("cpm"), DescriptorKind::Sift);
        for d in DescriptorKind::ALL {
            assert_eq!(DescriptorKind::from_name(d.name()), Some(d));
        }
        assert!(DescriptorKind::is_learned_name("tiny"));
        for d in DescriptorKind::ALL {
            assert_eq!(d.architecture().is_some(), d.is_learned(), "{}", d.name());
        }
        let sdc = DescriptorKind::Sdc.architecture().expect("learned");
        assert_eq!(
            (sdc.receptive_field, sdc.parameters, sdc.factor),
            (81, 1_951_040, 1)
        );
        assert!(!DescriptorKind::is_learned_name("census"));
        assert!(!DescriptorKind::is_learned_name("nope"));
        // The factory builds every listed descriptor (the learned ones as random weights) and
        // nothing else: the registry is the one list of names.
        let options = crate::registry::DescriptorOptions {
            untrained: true,
            ..Default::default()
        };
        for d in DescriptorKind::ALL {
            let built = crate::registry::make_descriptor(d.name(), &options);
            assert!(built.is_ok(), "{}: {:?}", d.name(), built.err());
        }
        let err = crate::registry::make_descriptor("nope", &options)
            .err()
            .expect("unknown");
        assert!(err.to_string().contains(&DescriptorKind::names()), "{err}");
        // Table 1's columns of the strided baselines; they need --untrained (nothing ships).
        let l2 = DescriptorKind::L2Net.architecture().expect("learned");
        assert_eq!(
            (l2.receptive_field, l2.parameters, l2.factor),
            (32, 1_335_712, 4)
        );
        let pb = DescriptorKind::PatchBatch.architecture().expect("learned");
        assert_eq!(
            (pb.receptive_field, pb.parameters, pb.factor),
            (51, 915_200, 16)
        );
        let ts = DescriptorKind::TwoStream.architecture().expect("learned");
        assert_eq!(
            (ts.receptive_field, ts.parameters, ts.factor),
            (64, 2_406_976, 4)
        );
        let ff = DescriptorKind::Ffcnn.architecture().expect("learned");
        assert_eq!(
            (ff.receptive_field, ff.parameters, ff.factor),
            (56, 4_890_608, 4)
        );
        let trained = crate::registry::DescriptorOptions::default();
        let err = crate::registry::make_descriptor("l2net", &trained)
            .err()
            .expect("no weights");
        assert!(err.to_string().contains("--untrained"), "{err}");
    }
}
