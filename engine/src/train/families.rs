//! Where training pairs come from: the dataset families and the paper's sampling weight of
//! each, the default validation split (one held-out scene per family, never trained on), and
//! the photometric jitter applied at load time. Synthetic pairs are in [`super::synthetic`].

use crate::scene::Scene;

/// Scenes held out for validation when present (never trained on): at least one of each
/// family of `../shared/data` (all tasks of a held-out folder are held out). FlyingThings3D
/// has one scene there, so that family is validation only. ETH3D's `playground_1s/2s/3s` are
/// other camera pairs of the held-out `playground` site, so they are held out with it (the
/// other 13 ETH3D scenes, added 2026-12-22, train).
pub const DEFAULT_VALIDATION: &[&str] = &[
    "middlebury2003/teddy",
    "kitti2012/000100",
    "kitti2015/000007",
    "sintel/cave_2",
    "middlebury_flow/RubberWhale",
    "eth3d/playground",
    "eth3d/playground_1s",
    "eth3d/playground_2s",
    "eth3d/playground_3s",
    "flyingchairs/0000004",
    "flyingthings3d/A-0032-0006",
];

/// The paper's sampling probabilities per dataset family (supplement, "Training Data"): KITTI
/// 0.5, Sintel 0.175, Middlebury flow 0.025, Middlebury stereo 0.05, HD1K 0.175, ETH3D 0.075.
/// Families the paper did not use (FlyingChairs, FlyingThings3D, synthetic pairs) weigh 0.05,
/// any other dataset 0.1. Normalised over the families present (HD1K is not in the data).
pub const FAMILY_WEIGHTS: &[(&str, f64)] = &[
    ("kitti", 0.5),
    ("sintel", 0.175),
    ("middlebury_flow", 0.025),
    ("middlebury_stereo", 0.05),
    ("hd1k", 0.175),
    ("eth3d", 0.075),
    ("flyingchairs", 0.05),
    ("flyingthings3d", 0.05),
    ("synthetic", 0.05),
];

/// Weight of a dataset family not in [`FAMILY_WEIGHTS`].
pub const OTHER_FAMILY_WEIGHT: f64 = 0.1;

/// The dataset family of a scene, by the first component of its name: `kitti2012/000000` →
/// `kitti`, `middlebury2003/cones` → `middlebury_stereo`; other names keep that component
/// (`synthetic/0001` → `synthetic`).
pub fn family_of(name: &str) -> &str {
    let first = name.split('/').next().unwrap_or(name);
    match first {
        f if f.starts_with("kitti") => "kitti",
        "middlebury2001" | "middlebury2003" | "middlebury2005" | "middlebury2006"
        | "middlebury2014" => "middlebury_stereo",
        f => f,
    }
}

/// Random gain, bias and gamma on the second image of a pair (seeded), once at load time.
pub fn photometric(scene: &mut Scene, seed: u64) {
    let mut rng = crate::imgproc::Rng::new(seed ^ 0xF0_70);
    let gain = 0.8 + 0.4 * rng.uniform() as f32;
    let bias = (rng.uniform() as f32 - 0.5) * 0.1;
    let gamma = 0.8 + 0.4 * rng.uniform() as f32;
    scene.second = scene
        .second
        .map(|v| ((v * gain + bias).clamp(0.0, 1.0)).powf(gamma));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn families_group_datasets_and_every_paper_family_has_a_weight() {
        assert_eq!(family_of("kitti2012/000000"), "kitti");
        assert_eq!(family_of("kitti2015_stereo/000046"), "kitti");
        assert_eq!(family_of("middlebury2005/art"), "middlebury_stereo");
        assert_eq!(family_of("middlebury_flow/Venus"), "middlebury_flow");
        assert_eq!(family_of("synthetic/0003"), "synthetic");
        assert_eq!(family_of("mine"), "mine");
        let paper: f64 = [
            "kitti",
            "sintel",
            "middlebury_flow",
            "middlebury_stereo",
            "hd1k",
            "eth3d",
        ]
        .iter()
        .map(|f| {
            FAMILY_WEIGHTS
                .iter()
                .find(|(n, _)| n == f)
                .expect("listed")
                .1
        })
        .sum();
        assert!(
            (paper - 1.0).abs() < 1e-12,
            "the paper's weights sum to {paper}"
        );
        // Every default validation scene's family is a known one.
        for v in DEFAULT_VALIDATION {
            assert!(
                FAMILY_WEIGHTS.iter().any(|(n, _)| *n == family_of(v)),
                "{v}"
            );
        }
    }
}
