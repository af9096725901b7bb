//! Unit tests of `sgm` (a sibling file, so the module reads as its code).

use super::padded;

/// `nd` values per pixel spread to the padded stride, `fill` in the padding.
fn pad(v: &[u16], nd: usize, fill: u16) -> Vec<u16> {
    let stride = padded(nd);
    let mut out = vec![fill; v.len() / nd * stride];
    for (o, i) in out.chunks_mut(stride).zip(v.chunks(nd)) {
        o[..nd].copy_from_slice(i);
    }
    out
}

#[test]
fn every_plan_sums_the_paths_like_one_pass_per_direction() {
    // Disparity counts below, at and past one block of lanes, and over several blocks;
    // one band, bands that divide the height and bands that do not.
    for nd in [1, 2, 9, 16, 17, 40, 64, 70] {
        let (w, h) = (23, 17);
        let mut r = crate::imgproc::Rng::new(3);
        // Some costs at the MAX_COST bound, as left of x = d.
        let c: Vec<u16> = (0..w * h * nd)
            .map(|_| match r.below(10) {
                0 => super::MAX_COST,
                _ => r.below(60) as u16,
            })
            .collect();
        let padded_c = pad(&c, nd, u16::MAX);
        for (eight, dirs) in [
            (
                true,
                vec![
                    (1, 0),
                    (0, 1),
                    (1, 1),
                    (-1, 1),
                    (-1, 0),
                    (0, -1),
                    (-1, -1),
                    (1, -1),
                ],
            ),
            (false, vec![(1, 0), (0, 1), (-1, 0), (0, -1)]),
        ] {
            let mut reference = vec![0u16; w * h * nd];
            for &d in &dirs {
                aggregate(&c, &mut reference, w, h, nd, d, 7, 50);
            }
            let want = pad(&reference, nd, u16::MAX);
            let costs = Costs::U16(padded_c.clone());
            for level in crate::kernels::simd::Level::ALL {
                for band in [h, 100, 1, 4, 5, 16] {
                    let mut got = vec![0u16; want.len()];
                    let mut seen = Vec::new();
                    aggregate_bands(
                        &costs,
                        w,
                        h,
                        padded(nd),
                        eight,
                        (7, 50),
                        band,
                        level,
                        |y0, sums| {
                            got[y0 * w * padded(nd)..][..sums.len()].copy_from_slice(sums);
                            seen.push(y0);
                        },
                    );
                    assert!(
                        got == want,
                        "nd = {nd}, eight = {eight}, band {band}, {level:?}"
                    );
                    let expected: Vec<usize> = (0..h.div_ceil(band.min(h)))
                        .rev()
                        .map(|b| b * band.min(h))
                        .collect();
                    assert_eq!(seen, expected, "bands from the bottom up");
                }
            }
        }
    }
}

#[test]
fn u8_costs_round_trip() {
    let row: Vec<u16> = vec![0, 1, 200, U8_MAX_COST, MAX_COST, u16::MAX, 17];
    let mut bytes = vec![0u8; row.len()];
    encode_u8(&row, &mut bytes);
    for level in crate::kernels::simd::Level::ALL {
        let mut back = vec![0u16; row.len()];
        decode_u8_at(level, &bytes, &mut back);
        assert_eq!(back, row, "{level:?}");
    }
}

#[test]
fn path_step_matches_a_hand_computed_case() {
    // prev = [5, 0, 7, 9], min 0, P1 = 2, P2 = 5:
    // d0 min(5, 5, 0+2) = 2; d1 min(0, 5, 5+2, 7+2) = 0; d2 min(7, 5, 0+2, 9+2) = 2;
    // d3 min(9, 5, 7+2) = 5; out = c + that - 0.
    let mut out = [0u16; 4];
    step(&[1, 2, 3, 4], &[5, 0, 7, 9], &mut out, 2, 5);
    assert_eq!(out, [3, 2, 5, 9]);
    let mut two = [0u16; 2];
    step(&[0, 0], &[4, 1], &mut two, 1, 10);
    assert_eq!(two, [1, 0]);
}

#[test]
fn left_to_right_aggregation_by_hand() {
    // 3x1 image, 2 disparities, P1 = 1, P2 = 4; costs per pixel [0,3], [2,0], [1,1].
    // x0: [0, 3]; x1: [2+0, 0+1] = [2, 1]; x2 (min 1): [1+2-1, 1+1-1] = [2, 1].
    let c = [0u16, 3, 2, 0, 1, 1];
    let mut sum = [0u16; 6];
    aggregate(&c, &mut sum, 3, 1, 2, (1, 0), 1, 4);
    assert_eq!(sum, [0, 3, 2, 1, 2, 1]);
    // Right to left adds its own pass: x2 [1, 1]; x1 (min 1): [2+1-1, 0+1-1] = [2, 0];
    // x0 (min 0): [0 + min(2, 0+1), 3 + min(0, 2+1)] = [1, 3].
    aggregate(&c, &mut sum, 3, 1, 2, (-1, 0), 1, 4);
    assert_eq!(sum, [1, 6, 4, 1, 3, 2]);
}

use super::*;
use crate::descriptor::{Census, Descriptor, Distance};

fn texture(x: usize, y: usize) -> f32 {
    crate::imgproc::noise(x, y, 0)
}

/// The definition, pixel by pixel: first argmin, second best more than 1 away, the right
/// image's first argmin along its own diagonal, parabola.
fn wta_reference(srow: &[u16], nd: usize, cfg: &SgmConfig, w: usize) -> Vec<f32> {
    let argmin = |it: &mut dyn Iterator<Item = (usize, u16)>| {
        let mut best = (usize::MAX, u16::MAX);
        for (d, v) in it {
            if best.0 == usize::MAX || v < best.1 {
                best = (d, v);
            }
        }
        best
    };
    (0..w)
        .map(|x| {
            let n = nd.min(x + 1);
            let s = &srow[x * nd..x * nd + n];
            let (bd, bv) = argmin(&mut s.iter().copied().enumerate());
            let second = (0..n).filter(|d| d.abs_diff(bd) > 1).map(|d| s[d]).min();
            if let Some(sec) = second {
                if f32::from(bv) > cfg.uniqueness_ratio * f32::from(sec) {
                    return f32::NAN;
                }
            }
            let xr = x - bd;
            let nr = nd.min(w - xr);
            let (dr, _) = argmin(&mut (0..nr).map(|d| (d, srow[(xr + d) * nd + d])));
            if dr.abs_diff(bd) > cfg.lr_max_diff.unwrap_or(usize::MAX) {
                return f32::NAN;
            }
            let mut v = bd as f32;
            if bd > 0 && bd + 1 < n {
                let (a, b, e) = (f32::from(s[bd - 1]), f32::from(s[bd]), f32::from(s[bd + 1]));
                if a - 2.0 * b + e > 0.0 {
                    v += ((a - e) / (2.0 * (a - 2.0 * b + e))).clamp(-0.5, 0.5);
                }
            }
            v
        })
        .collect()
}

#[test]
fn winner_takes_all_row_matches_the_definition_at_every_simd_level() {
    let (w, nd) = (40, 7);
    let mut r = crate::imgproc::Rng::new(11);
    // Few distinct values: many ties, which the packed minima must break like the definition.
    let down: Vec<u16> = (0..w * nd).map(|_| r.below(6) as u16 * 10).collect();
    let up: Vec<u16> = (0..w * nd).map(|_| r.below(5) as u16 * 7).collect();
    let total: Vec<u16> = down.iter().zip(&up).map(|(a, b)| a + b).collect();
    let padded_total = pad(&total, nd, u16::MAX);
    for cfg in [
        SgmConfig::default(),
        SgmConfig {
            uniqueness_ratio: 1.0,
            lr_max_diff: Some(0),
            ..SgmConfig::default()
        },
    ] {
        let want = wta_reference(&total, nd, &cfg, w);
        let mut kept = 0;
        for level in crate::kernels::simd::Level::ALL {
            let mut got = vec![f32::NAN; w];
            wta_row_at(level, &padded_total, nd, &cfg, &mut got);
            for (x, (g, e)) in got.iter().zip(&want).enumerate() {
                assert!(
                    g.to_bits() == e.to_bits(),
                    "x {x}: {g} vs {e} at {level:?}, {cfg:?}"
                );
            }
            kept = got.iter().filter(|v| v.is_finite()).count();
        }
        assert!(
            kept > 0 && kept < w,
            "the case must keep some and reject some: {kept}"
        );
    }
}

#[test]
fn auto_cost_scale_keeps_binary_costs_and_scales_float_ones_inversely(
) -> Result<(), Box<dyn std::error::Error>> {
    let (w, h, nd) = (64, 40, 16);
    let left = Image::from_fn(w, h, 1, |x, y, _| texture(x, y))?;
    let right = Image::from_fn(w, h, 1, |x, y, _| texture(x + 3, y))?;
    let c = Census::default();
    assert_eq!(
        auto_cost_scale(&c.describe(&left)?, &c.describe(&right)?, nd),
        1.0
    );
    let float = |img: &Image<f32>, k: f32| FeatureMap {
        features: Features::Float(img.map(|v| v * k)),
        distance: Distance::L1,
        native_elas_costs: false,
    };
    let s1 = auto_cost_scale(&float(&left, 1.0), &float(&right, 1.0), nd);
    let s4 = auto_cost_scale(&float(&left, 4.0), &float(&right, 4.0), nd);
    assert!(s1.is_finite() && s1 > 0.0, "{s1}");
    // Distances four times as large get a quarter of the scale: the same cost levels.
    assert!((s1 / s4 - 4.0).abs() < 1e-3, "{s1} vs {s4}");
    // Identical, constant maps have no spread: the scale stays 1 (no division by 0).
    let flat = Image::from_fn(w, h, 1, |_, _, _| 0.5f32)?;
    assert_eq!(
        auto_cost_scale(&float(&flat, 1.0), &float(&flat, 1.0), nd),
        1.0
    );
    // A fixed mapping is used as given.
    assert_eq!(
        cost_scale(
            &float(&left, 1.0),
            &float(&right, 1.0),
            nd,
            CostMapping::Scale(0.25)
        ),
        0.25
    );
    Ok(())
}

#[test]
fn cost_rows_agree_at_every_simd_level() -> Result<(), Box<dyn std::error::Error>> {
    let (w, h, nd) = (37, 5, 12);
    let left = Image::from_fn(w, h, 1, |x, y, _| texture(x, y))?;
    let right = Image::from_fn(w, h, 1, |x, y, _| texture(x + 3, y))?;
    let c = Census::default();
    let (fl, fr) = (c.describe(&left)?, c.describe(&right)?);
    for scale in [1.0, 0.7] {
        let mut rows = Vec::new();
        for level in crate::kernels::simd::Level::ALL {
            let mut row = vec![0u16; w * padded(nd)];
            cost_row_at(level, &fl, &fr, 2, nd, scale, &mut row);
            rows.push(row);
        }
        let words = match &fl.features {
            Features::Binary { words, .. } => words.clone(),
            Features::Float(_) => return Err("census is binary".into()),
        };
        let rwords = match &fr.features {
            Features::Binary { words, .. } => words.clone(),
            Features::Float(_) => return Err("census is binary".into()),
        };
        for row in &rows {
            for x in 0..w {
                let pads = &row[x * padded(nd) + nd..(x + 1) * padded(nd)];
                assert!(pads.iter().all(|&v| v == u16::MAX), "padding at x {x}");
            }
        }
        for x in 0..w {
            for d in 0..nd {
                let want = if d > x {
                    MAX_COST
                } else {
                    let bits = (words.get(x, 2, 0) ^ rwords.get(x - d, 2, 0)).count_ones();
                    ((bits as f32 * scale + 0.5) as u16).min(MAX_COST)
                };
                for (row, level) in rows.iter().zip(crate::kernels::simd::Level::ALL) {
                    let got = row[x * padded(nd) + d];
                    assert_eq!(got, want, "x {x} d {d} {level:?} scale {scale}");
                }
            }
        }
    }
    Ok(())
}

#[test]
fn recovers_a_planar_scene_better_than_wta() -> Result<(), Box<dyn std::error::Error>> {
    // Two fronto-parallel planes: d = 4 left of x = 40, d = 9 right of it. Noise added to
    // the right image makes WTA err where SGM's smoothness prior does not.
    let (w, h) = (90, 40);
    let d_of = |x: usize| if x < 40 { 4 } else { 9 };
    let right = Image::from_fn(w, h, 1, |x, y, _| texture(x, y))?;
    let left = Image::from_fn(w, h, 1, |x, y, _| {
        let xs = x.saturating_sub(d_of(x));
        (texture(xs, y) + 0.25 * (texture(x + 500, y + 300) - 0.5)).clamp(0.0, 1.0)
    })?;
    let c = Census::default();
    let (fl, fr) = (c.describe(&left)?, c.describe(&right)?);
    let cfg = SgmConfig {
        max_disp: 16,
        ..SgmConfig::default()
    };
    let sgm = sgm_stereo(&fl, &fr, &cfg)?;
    let wta = crate::matching::wta_stereo(
        &fl,
        &fr,
        &crate::matching::WtaConfig::default().with_max_disp(16),
    )?;
    let score = |d: &Image<f32>| {
        let mut ok = 0;
        for y in 4..h - 4 {
            for x in 20..w - 4 {
                if (d.get(x, y, 0) - d_of(x) as f32).abs() <= 1.0 {
                    ok += 1;
                }
            }
        }
        ok
    };
    let (s, t) = (score(&sgm), score(&wta));
    let total = (h - 8) * (w - 24);
    assert!(s * 100 >= total * 85, "SGM correct {s}/{total}");
    assert!(s > t, "SGM {s} vs WTA {t}");
    Ok(())
}

#[test]
fn invalid_parameters_and_budget_are_errors() -> Result<(), Box<dyn std::error::Error>> {
    let img = Image::from_fn(30, 10, 1, |x, y, _| texture(x, y))?;
    let f = Census::default().describe(&img)?;
    let base = SgmConfig {
        max_disp: 8,
        ..SgmConfig::default()
    };
    assert!(sgm_stereo(&f, &f, &base).is_ok());
    for cfg in [
        SgmConfig { p1: 200, ..base },
        SgmConfig { paths: 5, ..base },
        SgmConfig {
            uniqueness_ratio: 0.0,
            ..base
        },
        SgmConfig {
            max_disp: 40,
            ..base
        },
        SgmConfig {
            cost_mapping: CostMapping::Scale(-1.0),
            ..base
        },
    ] {
        assert!(
            matches!(
                sgm_stereo(&f, &f, &cfg),
                Err(MatchError::InvalidParameter { .. })
            ),
            "{cfg:?}"
        );
    }
    let tight = SgmConfig {
        max_disp: 8,
        max_memory_bytes: Some(100),
        ..SgmConfig::default()
    };
    assert!(matches!(
        sgm_stereo(&f, &f, &tight),
        Err(MatchError::InvalidParameter {
            name: "max_disp",
            ..
        })
    ));
    Ok(())
}

/// Asserts that every plan of `costs` x `bands` gives `want` bit for bit.
fn same_for_plans(
    fl: &FeatureMap,
    fr: &FeatureMap,
    cfg: &SgmConfig,
    want: &Image<f32>,
    costs: &[CostStorage],
    bands: &[usize],
    what: &str,
) -> Result<(), MatchError> {
    for &c in costs {
        for &band_rows in bands {
            let p = SgmPlan {
                costs: c,
                band_rows,
            };
            let (got, _) = sgm_stereo_planned(fl, fr, cfg, Some(p))?;
            let same = got
                .as_slice()
                .iter()
                .zip(want.as_slice())
                .all(|(a, b)| a.to_bits() == b.to_bits());
            assert!(same, "{what} {p:?}");
        }
    }
    Ok(())
}

#[test]
fn every_memory_plan_gives_the_same_disparities() -> Result<(), Box<dyn std::error::Error>> {
    let (w, h) = (70, 45);
    let right = Image::from_fn(w, h, 1, |x, y, _| texture(x, y))?;
    let left = Image::from_fn(w, h, 1, |x, y, _| texture(x.saturating_sub(5 + y / 10), y))?;
    let census = Census::default();
    let sobel = crate::descriptor::SobelElas;
    for (desc, stored) in [
        (&census as &dyn Descriptor, CostStorage::OnTheFly),
        (&sobel as &dyn Descriptor, CostStorage::U16),
    ] {
        let (fl, fr) = (desc.describe(&left)?, desc.describe(&right)?);
        for paths in [8, 4] {
            let cfg = SgmConfig {
                max_disp: 20,
                paths,
                ..SgmConfig::default()
            };
            let (want, plan) = sgm_stereo_planned(&fl, &fr, &cfg, None)?;
            assert_eq!(
                plan,
                SgmPlan {
                    costs: stored,
                    band_rows: h
                }
            );
            assert!(want.as_slice().iter().filter(|v| v.is_finite()).count() > w * h / 2);
            let all: &[CostStorage] = if desc.name() == "census" {
                &[CostStorage::U8, CostStorage::U16, CostStorage::OnTheFly]
            } else {
                &[CostStorage::U16, CostStorage::OnTheFly]
            };
            let what = format!("{} paths {paths}", desc.name());
            same_for_plans(&fl, &fr, &cfg, &want, all, &[h, 7, 1], &what)?;
        }
        if stored == CostStorage::U16 {
            let u8_plan = SgmPlan {
                costs: CostStorage::U8,
                band_rows: h,
            };
            let cfg = SgmConfig {
                max_disp: 20,
                ..SgmConfig::default()
            };
            assert!(sgm_stereo_planned(&fl, &fr, &cfg, Some(u8_plan)).is_err());
        }
    }
    Ok(())
}

#[test]
fn a_tight_budget_picks_bands_then_refuses_with_what_fits() -> Result<(), Box<dyn std::error::Error>>
{
    let (w, h) = (200, 120);
    let img = Image::from_fn(w, h, 1, |x, y, _| texture(x, y))?;
    let f = crate::descriptor::SobelElas.describe(&img)?;
    let nd = 101;
    let full = SgmPlan {
        costs: CostStorage::U16,
        band_rows: h,
    };
    let full_bytes = full.bytes(w, h, nd, true);
    // Stored u16 costs over one band: about 4 bytes per pixel and disparity.
    let volume = (w * h * padded(nd)) as u64;
    assert!(
        full_bytes >= 4 * volume && full_bytes < 5 * volume,
        "{full_bytes}"
    );
    assert_eq!(SgmPlan::choose(&f, nd, 1.0, true, full_bytes)?, full);
    let banded = SgmPlan::choose(&f, nd, 1.0, true, full_bytes - 1)?;
    assert_eq!(banded.costs, CostStorage::U16);
    assert!(banded.band_rows < h);
    assert!(banded.bytes(w, h, nd, true) < full_bytes);
    let on_the_fly = SgmPlan::choose(&f, nd, 1.0, true, volume)?;
    assert_eq!(on_the_fly.costs, CostStorage::OnTheFly);
    // Census goes straight to costs on the fly (its fastest).
    let census = Census::default().describe(&img)?;
    let plan = SgmPlan::choose(&census, nd, 1.0, true, u64::MAX)?;
    assert_eq!(plan.costs, CostStorage::OnTheFly);
    let e = SgmPlan::choose(&f, nd, 1.0, true, volume / 3).expect_err("over budget");
    let text = e.to_string();
    println!("{text}");
    assert!(
        text.starts_with("SGM of 200x120 at 101 disparities (lowest-memory mode) needs "),
        "{text}"
    );
    assert!(text.contains("over the memory budget of"), "{text}");
    // The suggested range fits, one more does not.
    let suggested: usize = text
        .split("--max-disp ")
        .nth(1)
        .and_then(|t| t.split(' ').next())
        .ok_or("no --max-disp suggestion")?
        .parse()?;
    assert!(suggested < nd - 1);
    assert!(SgmPlan::choose(&f, suggested + 1, 1.0, true, volume / 3).is_ok());
    assert!(SgmPlan::choose(&f, suggested + 2, 1.0, true, volume / 3).is_err());
    Ok(())
}

#[test]
fn memory_plans_agree_on_a_real_pair() -> Result<(), Box<dyn std::error::Error>> {
    // Middlebury 2003 cones (assets/), census and ELAS-Sobel, the default range of its GT.
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../assets/cones/");
    let limits = crate::io::Limits::default();
    let read = |f: &str| -> Result<Image<f32>, Box<dyn std::error::Error>> {
        Ok(crate::io::read_image(std::path::Path::new(&format!("{dir}{f}")), &limits)?.image)
    };
    let (left, right) = (read("im2.png")?, read("im6.png")?);
    let cfg = SgmConfig {
        max_disp: 63,
        ..SgmConfig::default()
    };
    let h = left.height();
    let sobel = crate::descriptor::SobelElas;
    for desc in [&Census::default() as &dyn Descriptor, &sobel] {
        let (fl, fr) = (desc.describe(&left)?, desc.describe(&right)?);
        let (want, _) = sgm_stereo_planned(&fl, &fr, &cfg, None)?;
        let all = [CostStorage::U16, CostStorage::OnTheFly];
        same_for_plans(&fl, &fr, &cfg, &want, &all, &[h, 50], desc.name())?;
    }
    Ok(())
}

/// One path step: `out[d] = c[d] + min(prev[d], prev[d±1] + p1, min(prev) + p2) - min(prev)`.
/// The plain reference for [`fused_step`] (tests).
fn step(c: &[u16], prev: &[u16], out: &mut [u16], p1: u16, p2: u16) {
    let nd = c.len();
    let mn = prev.iter().copied().fold(u16::MAX, u16::min);
    let jump = mn.saturating_add(p2);
    if nd < 3 {
        for d in 0..nd {
            let mut v = prev[d].min(jump);
            if d > 0 {
                v = v.min(prev[d - 1].saturating_add(p1));
            }
            if d + 1 < nd {
                v = v.min(prev[d + 1].saturating_add(p1));
            }
            out[d] = c[d].saturating_add(v - mn);
        }
        return;
    }
    out[0] = c[0].saturating_add(prev[0].min(jump).min(prev[1].saturating_add(p1)) - mn);
    out[nd - 1] =
        c[nd - 1].saturating_add(prev[nd - 1].min(jump).min(prev[nd - 2].saturating_add(p1)) - mn);
    for ((((o, &cc), &l), &m), &r) in out[1..nd - 1]
        .iter_mut()
        .zip(&c[1..nd - 1])
        .zip(&prev[..nd - 2])
        .zip(&prev[1..nd - 1])
        .zip(&prev[2..])
    {
        let v = m
            .min(jump)
            .min(l.saturating_add(p1))
            .min(r.saturating_add(p1));
        *o = cc.saturating_add(v - mn);
    }
}

/// Aggregates along direction `(dx, dy)` and adds the path costs into `sum`. A path cost is at
/// most `MAX_COST + P2`, so 8 of them fit in `u16` (saturating adds keep that true anyway).
#[allow(clippy::too_many_arguments)] // volume, its three sizes, a direction and two penalties
fn aggregate(
    c: &[u16],
    sum: &mut [u16],
    w: usize,
    h: usize,
    nd: usize,
    dir: (isize, isize),
    p1: u16,
    p2: u16,
) {
    let (dx, dy) = dir;
    // Scan order so that p - dir is processed before p.
    let ys: Vec<usize> = if dy >= 0 {
        (0..h).collect()
    } else {
        (0..h).rev().collect()
    };
    let xs: Vec<usize> = if dx >= 0 {
        (0..w).collect()
    } else {
        (0..w).rev().collect()
    };
    if dy == 0 {
        // Rows are independent: in parallel.
        sum.par_chunks_mut(w * nd)
            .enumerate()
            .for_each(|(y, srow)| {
                let mut prev = vec![0u16; nd];
                let mut cur = vec![0u16; nd];
                for (i, &x) in xs.iter().enumerate() {
                    let cc = &c[(y * w + x) * nd..(y * w + x + 1) * nd];
                    if i == 0 {
                        cur.copy_from_slice(cc);
                    } else {
                        step(cc, &prev, &mut cur, p1, p2);
                    }
                    for (s, &v) in srow[x * nd..(x + 1) * nd].iter_mut().zip(&cur) {
                        *s = s.saturating_add(v);
                    }
                    std::mem::swap(&mut prev, &mut cur);
                }
            });
        return;
    }
    // Vertical / diagonal: the previous row's path costs, then the current row's.
    let mut prev_row = vec![0u16; w * nd];
    let mut cur_row = vec![0u16; w * nd];
    for (i, &y) in ys.iter().enumerate() {
        // Blocks of pixels per task: one pixel is far too little work for a rayon task.
        const BLOCK: usize = 64;
        cur_row
            .par_chunks_mut(nd * BLOCK)
            .enumerate()
            .for_each(|(b, block)| {
                for (k, cur) in block.chunks_mut(nd).enumerate() {
                    let x = b * BLOCK + k;
                    let cc = &c[(y * w + x) * nd..(y * w + x + 1) * nd];
                    let px = x as isize - dx;
                    if i == 0 || px < 0 || px >= w as isize {
                        cur.copy_from_slice(cc);
                    } else {
                        let px = px as usize;
                        step(cc, &prev_row[px * nd..(px + 1) * nd], cur, p1, p2);
                    }
                }
            });
        for (s, &v) in sum[y * w * nd..(y + 1) * w * nd].iter_mut().zip(&cur_row) {
            *s = s.saturating_add(v);
        }
        std::mem::swap(&mut prev_row, &mut cur_row);
    }
}
