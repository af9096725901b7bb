//! Unit tests of `fast_train` (a sibling file, so the module reads as its code).

use super::*;
use crate::nn::SdcBlockConfig;
use crate::train::Trainer;
use burn::tensor::{Tensor, TensorData};

fn rnd(i: usize) -> f32 {
    let mut x = (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0x1234_5678;
    x ^= x >> 31;
    x = x.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x ^= x >> 29;
    (x >> 40) as f32 / (1u64 << 23) as f32 - 1.0
}

/// A small SDC-shaped net: 5x5 and 3x3 kernels, dilations, unpadded and padded widths.
fn net() -> SdcNetConfig {
    SdcNetConfig::new(
        "test".into(),
        vec![
            SdcBlockConfig::new(3, 8, 5, vec![1, 2]),
            SdcBlockConfig::new(16, 10, 3, vec![1, 2, 3]),
            SdcBlockConfig::new(30, 6, 3, vec![1, 2]).with_share_weights(true),
        ],
    )
}

fn batch(config: &SdcNetConfig, n: usize) -> Vec<PatchTriplet> {
    let rf = config.receptive_field();
    let patch = |seed: usize| {
        (0..3 * rf * rf)
            .map(|i| rnd(seed * 100_000 + i))
            .collect::<Vec<f32>>()
    };
    (0..n)
        .map(|i| PatchTriplet {
            reference: patch(3 * i),
            positive: patch(3 * i + 1),
            negative: patch(3 * i + 2),
        })
        .collect()
}

/// burn autodiff's gradients of the same loss, per block and conv.
fn burn_grads(net: &SdcNet, config: &TrainConfig, batch: &[PatchTriplet]) -> (f32, Grads) {
    // One autodiff graph at a time in the process (see `test_util::serial`).
    let _serial = crate::train::test_util::serial();
    let device = crate::nn::default_device().autodiff();
    let rf = config.net.receptive_field();
    let n = batch.len();
    let mut data = Vec::new();
    for part in 0..3 {
        for t in batch {
            data.extend_from_slice(match part {
                0 => &t.reference,
                1 => &t.positive,
                _ => &t.negative,
            });
        }
    }
    let fast = FastTrainer::from_net(net, config.clone(), Precision::Fp32).expect("fp32");
    let net = fast.to_net(&device);
    let x = Tensor::<4>::from_data(TensorData::new(data, [3 * n, 3, rf, rf]), &device);
    let f = net.forward(x).flatten::<2>(1, 3);
    let d = f.dims()[1];
    let r = f.clone().slice([0..n, 0..d]);
    let p = f.clone().slice([n..2 * n, 0..d]);
    let q = f.slice([2 * n..3 * n, 0..d]);
    let dp = (r.clone() - p).powi_scalar(2).sum_dim(1).flatten::<1>(0, 1);
    let dn = (r - q).powi_scalar(2).sum_dim(1).flatten::<1>(0, 1);
    let loss = (burn::tensor::activation::relu(dp.sub_scalar(config.tau))
        + burn::tensor::activation::relu(dn.neg().add_scalar(config.margin + config.tau)))
    .mean();
    let value = to_vec(loss.clone())[0];
    let g = loss.backward();
    let grads =
        net.blocks
            .iter()
            .map(|b| {
                b.convs
                    .iter()
                    .map(|c| ConvParams {
                        weight: to_vec(c.weight.val().grad(&g).expect("weight grad").flatten(0, 3)),
                        bias: c.bias.as_ref().map_or_else(Vec::new, |b| {
                            to_vec(b.val().grad(&g).expect("bias grad"))
                        }),
                    })
                    .collect()
            })
            .collect();
    (value, grads)
}

fn compare(a: &Grads, b: &Grads, check: impl Fn(&str, &[f32], &[f32])) {
    for (bi, (ba, bb)) in a.iter().zip(b).enumerate() {
        for (ci, (ca, cb)) in ba.iter().zip(bb).enumerate() {
            check(
                &format!("block {bi} conv {ci} weight"),
                &ca.weight,
                &cb.weight,
            );
            check(&format!("block {bi} conv {ci} bias"), &ca.bias, &cb.bias);
        }
    }
}

/// Two random crops of `w x h` outputs with `n` integer-point triplets on them, and the
/// same triplets as patches cut out of the crops (`salt` varies the draw).
pub(crate) fn dense_and_patches(
    config: &SdcNetConfig,
    (w, h): (usize, usize),
    n: usize,
    salt: usize,
) -> (DenseBatch, Vec<PatchTriplet>) {
    let rf = config.receptive_field();
    let (wi, hi) = (w + rf - 1, h + rf - 1);
    let images: Vec<Vec<f32>> = (0..2)
        .map(|k| {
            (0..3 * wi * hi)
                .map(|i| rnd((salt * 2 + k) * 10_000_019 + i))
                .collect()
        })
        .collect();
    let patch = |img: usize, x: usize, y: usize| -> Vec<f32> {
        let mut p = Vec::with_capacity(3 * rf * rf);
        for c in 0..3 {
            for yy in 0..rf {
                let row = (c * hi + y + yy) * wi + x;
                p.extend_from_slice(&images[img][row..row + rf]);
            }
        }
        p
    };
    let (mut triplets, mut patches) = (Vec::new(), Vec::new());
    for i in 0..n {
        let draw = |k: usize, m: usize| {
            ((rnd(salt * 7919 + 13 * i + k) + 1.0) * 0.5 * m as f32) as usize % m
        };
        let pt = |image: usize, x: usize, y: usize| MapPoint {
            image,
            x: x as f32,
            y: y as f32,
        };
        let (rx, ry, px, py, qx, qy) = (
            draw(1, w),
            draw(2, h),
            draw(3, w),
            draw(4, h),
            draw(5, w),
            draw(6, h),
        );
        // Negatives in the second crop, every third one in the reference's own.
        let qi = if i % 3 == 2 { 0 } else { 1 };
        triplets.push(DenseTriplet {
            reference: pt(0, rx, ry),
            positive: pt(1, px, py),
            negative: pt(qi, qx, qy),
        });
        patches.push(PatchTriplet {
            reference: patch(0, rx, ry),
            positive: patch(1, px, py),
            negative: patch(qi, qx, qy),
        });
    }
    let batch = DenseBatch {
        width: w,
        height: h,
        images,
        triplets,
        candidates: Vec::new(),
    };
    (batch, patches)
}

pub(crate) fn max_relative_error(g: &[f32], w: &[f32]) -> f32 {
    let scale = w.iter().map(|v| v.abs()).fold(0.0, f32::max).max(1e-12);
    g.iter()
        .zip(w)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f32::max)
        / scale
}

#[test]
fn dense_crops_give_the_patch_paths_loss_and_gradients() -> Result<(), NnError> {
    // The same triplets through the patch path (one 1x1 map per patch) and the dense path
    // (two crops of each of two sizes, every triplet gathered from their maps): equal loss
    // and weight gradients in fp32.
    for (config, n) in [
        (net(), 24),
        (SdcNetConfig::tiny(), 16),
        (SdcNetConfig::sdc(), 6),
    ] {
        let mut tc = TrainConfig::for_steps(config.clone(), 100);
        tc.batch = n;
        let (a, mut pa) = dense_and_patches(&config, (11, 5), n / 2, 1);
        let (b, pb) = dense_and_patches(&config, (4, 9), n - n / 2, 2);
        pa.extend(pb);
        let burn_net = config.init_seeded(&crate::nn::default_device(), 3);
        let t = FastTrainer::from_net(&burn_net, tc, Precision::Fp32)?;
        let (want_loss, want) = t.gradients(&pa);
        let (loss, got) = t.dense_gradients(&[a.clone(), b.clone()])?;
        assert!(
            (loss - want_loss).abs() <= 1e-5 * want_loss.abs().max(1e-3),
            "{}: loss {loss} vs {want_loss}",
            config.name
        );
        compare(&got, &want, |name, g, w| {
            let err = max_relative_error(g, w);
            assert!(err <= 1e-4, "{} {name}: relative error {err}", config.name);
        });
        let (_, acc) = t.dense_evaluate(&[a, b])?;
        let (_, want_acc) = t.evaluate(&pa);
        assert_eq!(acc, want_acc, "{}", config.name);
    }
    Ok(())
}

#[test]
fn hard_negatives_take_the_hardest_candidates_loss_and_gradient() -> Result<(), NnError> {
    // Per triplet alone: the hard batch's loss is the largest of the plain batches' losses
    // with each candidate as the negative, and its gradients are that batch's.
    let config = net();
    let (w, h) = (9, 6);
    let (b, _) = dense_and_patches(&config, (w, h), 6, 4);
    let t = FastTrainer::from_net(
        &config.init_seeded(&crate::nn::default_device(), 5),
        TrainConfig::for_steps(config.clone(), 10),
        Precision::Fp32,
    )?;
    let mut harder = 0;
    for (i, tr) in b.triplets.iter().enumerate() {
        let extra: Vec<MapPoint> = (0..3)
            .map(|k| MapPoint {
                image: 1,
                x: ((i * 5 + k * 3) % w) as f32 * 0.9,
                y: ((i + 2 * k) % h) as f32 * 0.95,
            })
            .collect();
        let plain = |negative: MapPoint| DenseBatch {
            triplets: vec![DenseTriplet { negative, ..*tr }],
            candidates: Vec::new(),
            ..b.clone()
        };
        let mut options = Vec::new();
        for q in std::iter::once(tr.negative).chain(extra.iter().copied()) {
            options.push(t.dense_gradients(&[plain(q)])?);
        }
        let hard = DenseBatch {
            triplets: vec![*tr],
            candidates: vec![extra],
            ..b.clone()
        };
        let (loss, got) = t.dense_gradients(&[hard])?;
        let (best, (want_loss, want)) = options
            .iter()
            .enumerate()
            .fold(
                None,
                |acc: Option<(usize, &(f32, Grads))>, (k, o)| match acc {
                    Some((_, a)) if a.0 >= o.0 => acc,
                    _ => Some((k, o)),
                },
            )
            .ok_or_else(|| NnError::Training("no option".into()))?;
        harder += usize::from(best > 0 && *want_loss > options[0].0);
        assert!(
            (loss - want_loss).abs() <= 1e-6 * want_loss.abs().max(1e-3),
            "triplet {i}: loss {loss} vs hardest {want_loss}"
        );
        compare(&got, want, |name, g, w| {
            let err = max_relative_error(g, w);
            assert!(err <= 1e-5, "triplet {i} {name}: relative error {err}");
        });
    }
    // The candidates mattered somewhere (the test is not of the plain path alone).
    assert!(
        harder > 0,
        "no candidate was harder than a triplet's own negative"
    );
    // Candidates outside the maps, or a list per triplet missing, are refused.
    let mut bad = b.clone();
    bad.candidates = vec![Vec::new(); b.triplets.len() - 1];
    assert!(t.dense_gradients(&[bad.clone()]).is_err());
    bad.candidates = vec![
        vec![MapPoint {
            image: 1,
            x: w as f32,
            y: 0.0
        }];
        b.triplets.len()
    ];
    let e = t.dense_gradients(&[bad]).expect_err("outside");
    assert!(e.to_string().contains("candidate negative"), "{e}");
    Ok(())
}

#[test]
fn dense_batches_outside_their_maps_are_refused() -> Result<(), NnError> {
    let config = net();
    let t = FastTrainer::new(TrainConfig::for_steps(config.clone(), 10), Precision::Fp32)?;
    let (mut b, _) = dense_and_patches(&config, (6, 4), 3, 1);
    b.triplets[1].positive.x = 5.5;
    let e = t.dense_gradients(&[b.clone()]).expect_err("x past the map");
    assert!(e.to_string().contains("outside"), "{e}");
    b.triplets[1].positive.x = f32::NAN;
    assert!(t.dense_gradients(&[b.clone()]).is_err());
    b.triplets[1].positive.x = 1.0;
    b.images[0].pop();
    let e = t.dense_gradients(&[b.clone()]).expect_err("short image");
    assert!(e.to_string().contains("values"), "{e}");
    b.images[0].push(0.0);
    b.triplets.clear();
    let e = t.dense_gradients(&[b]).expect_err("no triplet");
    assert!(e.to_string().contains("without any triplet"), "{e}");
    Ok(())
}

#[test]
fn forward_taps_cover_every_kernel_tap_once_within_the_span() {
    for config in [SdcNetConfig::sdc(), SdcNetConfig::tiny(), net()] {
        let rf = config.receptive_field();
        for (bi, g) in geometry(&config, rf, rf).iter().enumerate() {
            assert_eq!(
                g.span,
                if bi == 0 { 10 } else { 1 },
                "{} block {bi}",
                config.name
            );
            for j in 0..g.nb {
                let mut seen = vec![0usize; g.k * g.k];
                for (ky, kx0, count) in g.fwd_taps(j) {
                    assert!(count >= 1 && (count - 1) * g.dil[j] < g.span);
                    for kx in kx0..kx0 + count {
                        seen[ky * g.k + kx] += 1;
                    }
                }
                assert!(
                    seen.iter().all(|&c| c == 1),
                    "block {bi} branch {j}: {seen:?}"
                );
            }
        }
    }
}

#[test]
fn gradients_do_not_depend_on_the_thread_count() -> Result<(), Box<dyn std::error::Error>> {
    // Work-stealing reductions sum in a schedule-dependent order; the trainer's must not,
    // or a resumed run would drift from an uninterrupted one.
    let config = net();
    let mut tc = TrainConfig::for_steps(config.clone(), 100);
    tc.batch = 13;
    let device = crate::nn::default_device();
    let data = batch(&config, 13);
    let burn_net = config.init_seeded(&device, 5);
    for precision in [Precision::Fp32, Precision::default_for_cpu()] {
        let t = FastTrainer::from_net(&burn_net, tc.clone(), precision)?;
        let flat = |threads: usize| -> Result<Vec<u32>, Box<dyn std::error::Error>> {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()?;
            let (loss, g) = pool.install(|| t.gradients(&data));
            let mut v = vec![loss.to_bits()];
            for c in g.iter().flatten() {
                v.extend(c.weight.iter().chain(&c.bias).map(|x| x.to_bits()));
            }
            Ok(v)
        };
        let one = flat(1)?;
        assert!(one == flat(3)?, "{precision:?}: 1 vs 3 threads");
        assert!(one == flat(2)?, "{precision:?}: 1 vs 2 threads");
    }
    Ok(())
}

#[test]
fn gradients_match_burn_autodiff() -> Result<(), NnError> {
    let config = net();
    let mut tc = TrainConfig::for_steps(config.clone(), 100);
    tc.batch = 5;
    let device = crate::nn::default_device();
    let burn_net = config.init_seeded(&device, 11);
    let data = batch(&config, 5);
    let (want_loss, want) = burn_grads(&burn_net, &tc, &data);
    let fp32 = FastTrainer::from_net(&burn_net, tc.clone(), Precision::Fp32)?;
    let (loss, got) = fp32.gradients(&data);
    assert!(
        (loss - want_loss).abs() <= 1e-5 * (1.0 + want_loss.abs()),
        "loss {loss} vs {want_loss}"
    );
    compare(&got, &want, |name, g, w| {
        let scale = w.iter().map(|v| v.abs()).fold(0.0, f32::max).max(1e-12);
        let err = g
            .iter()
            .zip(w)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max)
            / scale;
        assert!(err <= 1e-4, "fp32 {name}: relative error {err}");
    });
    if let Ok(tier) = Precision::Bf16.tier() {
        let bf16 = FastTrainer::from_net(&burn_net, tc, Precision::Bf16)?;
        assert_eq!(bf16.tier(), tier);
        let (_, got) = bf16.gradients(&data);
        compare(&got, &want, |name, g, w| {
            let dot: f64 = g
                .iter()
                .zip(w)
                .map(|(a, b)| f64::from(*a) * f64::from(*b))
                .sum();
            let na: f64 = g.iter().map(|a| f64::from(*a).powi(2)).sum::<f64>().sqrt();
            let nb: f64 = w.iter().map(|a| f64::from(*a).powi(2)).sum::<f64>().sqrt();
            let cos = dot / (na * nb).max(1e-30);
            assert!(cos >= 0.999, "bf16 ({tier}) {name}: cosine {cos}");
        });
    } else {
        eprintln!("SKIP bf16 gradients: no bf16 unit on this CPU");
    }
    Ok(())
}

#[test]
fn tiny_trains_like_burn_over_200_steps() -> Result<(), NnError> {
    let _serial = crate::train::test_util::serial();
    // Same seed, same data: both lower the loss and end close to each other.
    let config = SdcNetConfig::tiny();
    let mut tc = TrainConfig::for_steps(config.clone(), 200);
    tc.batch = 8;
    tc.seed = 5;
    // Positives: the reference with noise; negatives: half the reference, half another
    // patch (an untrained net maps them close, so the margin term is active).
    let batches: Vec<Vec<PatchTriplet>> = (0..4)
        .map(|b| {
            let mut v = batch(&config, 8);
            for (i, t) in v.iter_mut().enumerate() {
                let noise = |k: usize, salt: usize| rnd(b * 7919 + i * 131 + k * 3 + salt);
                t.positive = t
                    .reference
                    .iter()
                    .enumerate()
                    .map(|(k, &x)| x + 0.3 * noise(k, 1))
                    .collect();
                t.negative = t
                    .reference
                    .iter()
                    .zip(&t.negative)
                    .map(|(&x, &o)| 0.6 * x + 0.6 * o)
                    .collect();
            }
            v
        })
        .collect();
    let mut burn = Trainer::new(tc.clone(), &crate::nn::default_device())?;
    let precision = Precision::default_for_cpu();
    let mut fast = FastTrainer::from_net(&burn.inference_net(), tc, precision)?;
    let (mut first_b, mut first_f, mut last_b, mut last_f) = (0.0, 0.0, 0.0, 0.0);
    let steps = 200;
    for s in 0..steps {
        let b = &batches[s % batches.len()];
        let (lb, lf) = (burn.train_step(b), fast.train_step(b));
        if s < 4 {
            first_b += lb / 4.0;
            first_f += lf / 4.0;
        }
        if s >= steps - 4 {
            last_b += lb / 4.0;
            last_f += lf / 4.0;
        }
    }
    eprintln!(
        "200 Tiny steps: burn {first_b:.4} -> {last_b:.4}, fast ({}) {first_f:.4} -> {last_f:.4}",
        fast.tier()
    );
    assert!(
        (first_b - first_f).abs() < 1e-3,
        "same start: {first_b} vs {first_f}"
    );
    assert!(
        last_b < 0.5 * first_b && last_f < 0.5 * first_f,
        "both learn"
    );
    assert!(
        (last_b - last_f).abs() <= 0.05 + 0.25 * last_b.max(last_f),
        "end: burn {last_b} fast {last_f}"
    );
    Ok(())
}
