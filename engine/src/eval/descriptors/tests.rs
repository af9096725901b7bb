//! Unit tests of `eval::descriptors` (a sibling file, so the module reads as its code).

use super::*;
use crate::image::Image;

#[test]
fn roc_ends_on_non_finite_distances() {
    // NaN never equals itself: a tie loop on `==` never advanced (a hang).
    let r = roc(&[0.1, f32::NAN, 0.3], &[f32::NAN, 0.6, f32::INFINITY], 100);
    assert_eq!(r.points.last(), Some(&(1.0, 1.0)));
    assert!(r.auc.is_finite());
}

#[test]
fn roc_of_separable_and_identical_sets() {
    let r = roc(&[0.1, 0.2, 0.3], &[0.5, 0.6, 0.7], 100);
    assert!((r.auc - 1.0).abs() < 1e-12);
    assert_eq!(r.fpr95, 0.0);
    // Identical distributions: AUC 0.5 (ties counted half), FPR95 = 1.
    let r = roc(&[1.0, 1.0], &[1.0, 1.0], 100);
    assert!((r.auc - 0.5).abs() < 1e-12);
    assert_eq!(r.fpr95, 1.0);
    // Reversed: AUC 0.
    let r = roc(&[0.9, 0.8], &[0.1, 0.2], 100);
    assert!(r.auc.abs() < 1e-12);
    assert_eq!(r.points.last(), Some(&(1.0, 1.0)));
}

/// Maps computed elsewhere are measured on the triplets the descriptors get: the same
/// numbers as the descriptor that made them; maps of another size are refused.
#[test]
fn feature_maps_are_measured_on_the_descriptors_triplets() {
    use crate::descriptor::{Census, Descriptor};
    let image = crate::imgproc::octave_texture(96, 64, 3);
    let config = crate::train::synthetic::SyntheticConfig::default();
    let scenes: Vec<_> = [crate::scene::Task::Stereo, crate::scene::Task::Flow]
        .into_iter()
        .map(|t| crate::train::synthetic::synthetic_scene("s", t, &image, None, &config, 3))
        .collect();
    let census = Census::default();
    let maps: Vec<[FeatureMap; 2]> = scenes
        .iter()
        .map(|s| [&s.first, &s.second].map(|i| census.describe(i).expect("census")))
        .collect();
    let refs: Vec<[&FeatureMap; 2]> = maps.iter().map(|[a, b]| [a, b]).collect();
    let config = DescriptorEvalConfig {
        triplets: crate::scene::triplets::TripletConfig {
            count: 300,
            ..Default::default()
        },
        max_radius: 20,
        ..Default::default()
    };
    let sources = [
        Source::Descriptor(&census),
        Source::Maps {
            name: "files",
            maps: &refs,
        },
    ];
    let load = |i: usize| Ok(maps[i].clone());
    let sources = [
        sources[0],
        sources[1],
        Source::Load {
            name: "loaded",
            load: &load,
        },
    ];
    let out = evaluate_sources(&scenes, &sources, &config).expect("evaluates");
    let (a, b) = (&out[0].1, &out[1].1);
    assert_eq!(out[1].0, "files");
    assert_eq!((out[2].1.accuracy, out[2].1.auc), (a.accuracy, a.auc));
    assert!(a.triplets > 100, "{}", a.triplets);
    assert_eq!(
        (a.accuracy, a.auc, a.triplets, &a.robustness_at),
        (b.accuracy, b.auc, b.triplets, &b.robustness_at)
    );
    let small = census.describe(&image.subsample(2)).expect("census");
    let wrong = [[&small, &small], refs[1]];
    let e = evaluate_sources(
        &scenes,
        &[Source::Maps {
            name: "files",
            maps: &wrong,
        }],
        &config,
    )
    .expect_err("wrong size");
    assert!(e.to_string().contains("48x32"), "{e}");
}

#[test]
fn roc_known_partial_case() {
    // pos {1, 3}, neg {2, 4}: P(neg > pos) = 3/4.
    let r = roc(&[1.0, 3.0], &[2.0, 4.0], 100);
    assert!((r.auc - 0.75).abs() < 1e-12, "{}", r.auc);
    // 95 % TPR needs threshold 3: one of two negatives is below -> 0.5.
    assert_eq!(r.fpr95, 0.5);
}

#[test]
fn accuracy_counts_strict_wins() {
    let d = PairDistances {
        positive: vec![1.0, 2.0, 3.0, 1.0],
        negative: vec![2.0, 2.0, 1.0, 5.0],
    };
    assert_eq!(d.accuracy(), 50.0);
}

#[test]
fn robustness_on_a_hand_made_map() {
    // 1-D float "descriptor" equal to x: along a row, the correct match is unique, so every
    // reference is robust at every radius; with a periodic descriptor (period 4) the
    // candidate 4 px away ties, so robustness drops to 0 from r = 4.
    let ramp = Image::from_fn(64, 3, 1, |x, _, _| x as f32).expect("size");
    let periodic = Image::from_fn(64, 3, 1, |x, _, _| (x % 4) as f32).expect("size");
    let fm = |img: Image<f32>| FeatureMap {
        features: Features::Float(img),
        distance: Distance::L2,
        native_elas_costs: false,
    };
    let t: Vec<Triplet> = (20..40)
        .map(|x| Triplet {
            reference: (x as f32, 1.0),
            positive: (x as f32, 1.0),
            negative: (x as f32 + 5.0, 1.0),
        })
        .collect();
    let a = fm(ramp);
    let c = robustness(&a, &a, &t, Task::Stereo, 10);
    assert_eq!(c.total, 20);
    assert!(c.robust.iter().all(|&n| n == 20));
    let p = fm(periodic);
    let c = robustness(&p, &p, &t, Task::Stereo, 10);
    assert_eq!(&c.robust[..3], &[20, 20, 20]);
    assert!(c.robust[3..].iter().all(|&n| n == 0));
    // At distance r only multiples of 4 tie.
    for (i, &n) in c.robust_at.iter().enumerate() {
        assert_eq!(n, if (i + 1) % 4 == 0 { 0 } else { 20 }, "r = {}", i + 1);
    }
    let curve = c.curve();
    assert_eq!(curve[0], (1, 100.0));
    assert_eq!(curve[9], (10, 0.0));
}

#[test]
fn flow_rings_partition_the_disc() {
    let n: usize = (1..=10).map(|r| ring(Task::Flow, r).len()).sum();
    let disc = (-10isize..=10)
        .flat_map(|y| (-10isize..=10).map(move |x| (x, y)))
        .filter(|&(x, y)| x * x + y * y <= 100 && (x, y) != (0, 0))
        .count();
    assert_eq!(n, disc);
}
