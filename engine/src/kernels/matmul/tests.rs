//! Unit tests of `matmul` (a sibling file, so the module reads as its code).

use super::*;

/// A deterministic pseudo-random value in [-1, 1).
fn rnd(i: usize) -> f32 {
    let mut x = (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0xD1B5_4A32_D192_ED03;
    x ^= x >> 29;
    x = x.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x ^= x >> 32;
    (x >> 40) as f32 / (1u64 << 23) as f32 - 1.0
}

/// The scalar reference on the same bf16-rounded operands, in f64.
#[allow(clippy::too_many_arguments)]
fn reference(
    m: usize,
    k: usize,
    n: usize,
    a: &[u16],
    a_stride: usize,
    offsets: &[usize],
    wv: &dyn Fn(usize, usize, usize) -> f32,
) -> Vec<f64> {
    let mut out = vec![0f64; m * n];
    for i in 0..m {
        for j in 0..n {
            let mut s = 0f64;
            for (t, &o) in offsets.iter().enumerate() {
                for kk in 0..k {
                    let av = from_bf16(a[o + i * a_stride + kk]);
                    let bv = from_bf16(to_bf16(wv(t, kk, j)));
                    s += f64::from(av) * f64::from(bv);
                }
            }
            out[i * n + j] = s;
        }
    }
    out
}

fn check_tier(tier: Tier) {
    // Odd sizes (none a multiple of a tile), a padded stride, several taps.
    for &(m, k, n, a_stride, taps) in &[
        (70usize, 37usize, 23usize, 37usize, 1usize),
        (131, 40, 48, 64, 3),
        (64, 64, 16, 64, 2),
        (5, 3, 5, 3, 4),
        (200, 96, 56, 96, 5),
    ] {
        // Row shifts (as convolution taps) plus a column shift on odd taps.
        let offsets: Vec<usize> = (0..taps)
            .map(|t| (t * 3 + t % 2) * a_stride + t % 2)
            .collect();
        let len = offsets.iter().max().copied().unwrap_or(0) + m * a_stride + 1;
        let a: Vec<u16> = (0..len).map(|i| to_bf16(rnd(i))).collect();
        let wv = |t: usize, kk: usize, j: usize| rnd(1_000_003 + (t * 1000 + kk) * 1000 + j);
        let w = PackedWeights::new(taps, k, n, wv);
        let dst_stride = n + 3;
        let mut dst = vec![f32::NAN; m * dst_stride];
        conv_gemm_bf16(tier, m, &a, a_stride, &offsets, &w, &mut dst, dst_stride);
        let want = reference(m, k, n, &a, a_stride, &offsets, &wv);
        for i in 0..m {
            for j in 0..n {
                let got = f64::from(dst[i * dst_stride + j]);
                let e = want[i * n + j];
                // Products of bf16 values are exact in fp32; only fp32 accumulation errs.
                assert!(
                    (got - e).abs() <= 1e-4 * (1.0 + e.abs()),
                    "{tier} m{m} k{k} n{n} ({i},{j}): {got} vs {e}"
                );
            }
            // Columns past n are untouched.
            for j in n..dst_stride {
                assert!(dst[i * dst_stride + j].is_nan());
            }
        }
        // A sub-range of the taps (the last ones), added to what `dst` holds.
        if taps > 1 {
            let first_tap = taps / 2;
            let mode = GemmMode {
                first_tap,
                accumulate: true,
            };
            let sub = &offsets[first_tap..];
            let before = dst.clone();
            conv_gemm_bf16_with(tier, m, &a, a_stride, sub, &w, mode, &mut dst, dst_stride);
            let shifted = |t: usize, kk: usize, j: usize| wv(t + first_tap, kk, j);
            let want = reference(m, k, n, &a, a_stride, sub, &shifted);
            for i in 0..m {
                for j in 0..n {
                    let got = f64::from(dst[i * dst_stride + j]);
                    let e = want[i * n + j] + f64::from(before[i * dst_stride + j]);
                    assert!(
                        (got - e).abs() <= 1e-4 * (1.0 + e.abs()),
                        "{tier} accumulate m{m} k{k} n{n} ({i},{j}): {got} vs {e}"
                    );
                }
            }
        }
    }
}

#[test]
fn bf16_tiers_match_the_scalar_reference_on_odd_sizes() {
    let d = detected_tier();
    eprintln!("detected kernel tier: {d}");
    if d >= Tier::Avx512Bf16 {
        check_tier(Tier::Avx512Bf16);
    } else {
        eprintln!("SKIP avx512bf16 tier: the CPU lacks AVX512-BF16");
    }
    if d >= Tier::Amx {
        check_tier(Tier::Amx);
    } else {
        eprintln!("SKIP amx tier: no AMX-BF16 or no OS tile permission");
    }
}

#[test]
fn fp32_gemm_matches_the_scalar_reference() {
    let (m, n, k) = (37, 19, 29);
    let a: Vec<f32> = (0..m * (k + 2)).map(rnd).collect();
    let b: Vec<f32> = (0..k * n).map(|i| rnd(i + 77_777)).collect();
    let mut dst = vec![1f32; m * (n + 4)];
    gemm_f32(m, n, k, &mut dst, 2, n + 4, true, &a, k + 2, &b);
    for i in 0..m {
        for j in 0..n {
            let s: f64 = (0..k)
                .map(|kk| f64::from(a[i * (k + 2) + kk]) * f64::from(b[kk * n + j]))
                .sum::<f64>()
                + 1.0;
            let got = f64::from(dst[i * (n + 4) + 2 + j]);
            assert!((got - s).abs() < 1e-4, "({i},{j}) {got} vs {s}");
        }
    }
}

#[test]
fn bf16_rounding_is_to_nearest_even() {
    assert_eq!(to_bf16(1.0), 0x3f80);
    assert_eq!(from_bf16(to_bf16(1.0)), 1.0);
    // 1 + 2^-8 lies halfway between 1 and 1 + 2^-7: ties to even (1.0).
    assert_eq!(to_bf16(1.0 + 1.0 / 256.0), 0x3f80);
    // Just above halfway rounds up.
    assert_eq!(to_bf16(1.0 + 1.0 / 256.0 + 1.0 / 65536.0), 0x3f81);
    assert!(from_bf16(to_bf16(f32::NAN)).is_nan());
    assert_eq!(from_bf16(to_bf16(f32::INFINITY)), f32::INFINITY);
}

#[test]
fn precision_names_and_cpu_default() {
    assert_eq!("bf16".parse::<Precision>(), Ok(Precision::Bf16));
    assert!("fp16".parse::<Precision>().is_err());
    let p = Precision::default_for_cpu();
    assert_eq!(p == Precision::Bf16, detected_tier().is_bf16());
    assert!(Precision::Fp32.tier().is_ok());
    // Without a bf16 unit: one line naming the missing features and the way out.
    let err = Precision::Bf16
        .tier_given(Tier::Fp32, Tier::Fp32)
        .expect_err("no bf16 unit");
    assert!(
        err.contains("AVX512-BF16") && err.contains("AMX-BF16") && err.contains("--precision fp32"),
        "{err}"
    );
    assert!(!err.contains('\n'));
    assert_eq!(
        Precision::Bf16.tier_given(Tier::Avx512Bf16, Tier::Amx),
        Ok(Tier::Avx512Bf16)
    );
}
