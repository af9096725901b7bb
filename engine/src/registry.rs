//! The one list of matchers and descriptor kinds by name: the CLI, the explorer, the headless
//! report and Rerun use only these, so a name accepted in one place is accepted in all
//! (aliases such as `flowfields` included).

use crate::eval::{EvalError, StereoMatcher};
use crate::flow_eval::FlowMatcher;
use crate::scene::Task;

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
    pub fn from_name(name: &str) -> Result<Self, EvalError> {
        if let Ok(m) = StereoMatcher::from_name(name) {
            return Ok(Self::Stereo(m));
        }
        FlowMatcher::from_name(name).map(Self::Flow).map_err(|_| {
            EvalError::UnknownMatcherAny(name.to_string(), StereoMatcher::NAMES, FlowMatcher::NAMES)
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
    Census,
    Brief,
    Sift,
    Daisy,
    Sobel,
}

impl DescriptorKind {
    /// Every descriptor, the learned ones first, in the order menus show them.
    pub const ALL: [DescriptorKind; 9] = [
        Self::Sdc,
        Self::Tiny,
        Self::DilNet,
        Self::LargeNet,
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
        matches!(self, Self::Sdc | Self::Tiny | Self::DilNet | Self::LargeNet)
    }

    /// Table 1's architecture columns of a learned descriptor: receptive field (px), parameter
    /// count and sub-sampling factor (1: a dense map, exact at every pixel). `None` for the
    /// hand-made ones.
    pub fn architecture(self) -> Option<Architecture> {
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
        let options = crate::eval::DescriptorOptions {
            untrained: true,
            ..Default::default()
        };
        for d in DescriptorKind::ALL {
            let built = crate::eval::make_descriptor(d.name(), &options);
            assert!(built.is_ok(), "{}: {:?}", d.name(), built.err());
        }
        let err = crate::eval::make_descriptor("nope", &options)
            .err()
            .expect("unknown");
        assert!(err.to_string().contains(&DescriptorKind::names()), "{err}");
    }
}
