//! Unit tests of `elas` (a sibling file, so the module reads as its code).

use super::*;
use crate::descriptor::{Census, Descriptor, SobelElas};

/// A textured slanted plane: d(x, y) = 8 + 0.04 x + 0.02 y; the right image is the left one
/// warped by it.
fn planar_scene(w: usize, h: usize) -> (Image<f32>, Image<f32>, Image<f32>) {
    let tex = |x: f32, y: f32| {
        let n = |u: f32, v: f32| crate::imgproc::noise(u as usize, v as usize, 0);
        // Bilinear white noise at 1/2 scale: texture with some smoothness.
        let (u, v) = (x / 2.0, y / 2.0);
        let (u0, v0) = (u.floor(), v.floor());
        let (fu, fv) = (u - u0, v - v0);
        (n(u0, v0) * (1.0 - fu) + n(u0 + 1.0, v0) * fu) * (1.0 - fv)
            + (n(u0, v0 + 1.0) * (1.0 - fu) + n(u0 + 1.0, v0 + 1.0) * fu) * fv
    };
    let disp = |x: f32, y: f32| 8.0 + 0.04 * x + 0.02 * y;
    let left = Image::from_fn(w, h, 1, |x, y, _| tex(x as f32 + 100.0, y as f32)).expect("size");
    // Right pixel xr sees left x with x - d(x) = xr; solve x = (xr + 8 + 0.02 y) / 0.96.
    let right = Image::from_fn(w, h, 1, |xr, y, _| {
        let x = (xr as f32 + 8.0 + 0.02 * y as f32) / 0.96;
        tex(x + 100.0, y as f32)
    })
    .expect("size");
    let gt = Image::from_fn(w, h, 1, |x, y, _| disp(x as f32, y as f32)).expect("size");
    (left, right, gt)
}

fn epe(est: &Image<f32>, gt: &Image<f32>, margin: usize) -> (f32, f32) {
    let (w, h) = gt.size();
    let (mut s, mut n, mut total) = (0.0f32, 0.0f32, 0.0f32);
    for y in margin..h - margin {
        for x in margin + 20..w - margin {
            total += 1.0;
            let e = est.get(x, y, 0);
            if e.is_finite() {
                s += (e - gt.get(x, y, 0)).abs();
                n += 1.0;
            }
        }
    }
    (s / n.max(1.0), n / total)
}

#[test]
fn support_points_and_plane_prior_recover_a_slanted_plane() {
    let (l, r, gt) = planar_scene(160, 120);
    let c = Census::default();
    let (fl, fr) = (c.describe(&l).expect("l"), c.describe(&r).expect("r"));
    let cfg = ElasConfig {
        disp_max: 32,
        ..ElasConfig::middlebury()
    };
    let s = support_points(&fl, &fr, None, &cfg);
    // One plane: most candidates are redundant (libelas keeps few on a plane).
    assert!(s.len() > 20, "{} support points", s.len());
    let bad = s
        .iter()
        .filter(|p| (p.d - gt.get(p.x as usize, p.y as usize, 0)).abs() > 1.0)
        .count();
    assert!(
        bad * 20 < s.len(),
        "{bad} of {} support points off by > 1 px",
        s.len()
    );
    let tri = triangulate(&s);
    assert!(
        tri.len() > s.len(),
        "{} triangles for {} points",
        tri.len(),
        s.len()
    );
    let mu = plane_prior(&s, &tri, 160, 120, false).disparity;
    let (e, density) = epe(&mu, &gt, 10);
    assert!(e < 0.5 && density > 0.9, "prior EPE {e}, covered {density}");
}

#[test]
fn the_cost_texture_gate_acts_only_below_its_texture() {
    let (l, r, gt) = planar_scene(160, 120);
    let c = Census::default();
    let (fl, fr) = (c.describe(&l).expect("l"), c.describe(&r).expect("r"));
    let (tl, tr) = (
        crate::descriptor::sobel::texture(&l),
        crate::descriptor::sobel::texture(&r),
    );
    let least = tl
        .as_slice()
        .iter()
        .chain(tr.as_slice())
        .copied()
        .fold(f32::INFINITY, f32::min);
    let run = |gate: f32| {
        let cfg = ElasConfig {
            disp_max: 32,
            cost_texture_gate: gate,
            ..ElasConfig::middlebury()
        };
        elas_stereo_textured(&fl, &fr, Some([&tl, &tr]), &cfg)
            .expect("elas")
            .disparity
    };
    let bits = |d: &Image<f32>| d.as_slice().iter().map(|v| v.to_bits()).collect::<Vec<_>>();
    let off = run(0.0);
    assert!(least > 1.0, "least texture {least}");
    // At or below the least texture the gate is 1 everywhere: libelas' result, bit for bit.
    assert_eq!(bits(&run(least)), bits(&off));
    // Far above it every cost fades: the plane prior (from the unchanged support points)
    // decides, and on a plane it is still right.
    let faded = run(1e6);
    assert_ne!(bits(&faded), bits(&off));
    let (e, density) = epe(&faded, &gt, 6);
    assert!(e < 1.0 && density > 0.8, "EPE {e}, density {density}");
}

#[test]
fn the_descriptor_margin_keeps_support_points_and_matches_off_the_side_borders() {
    let (l, r, gt) = planar_scene(160, 120);
    let c = Census::default();
    let (fl, fr) = (c.describe(&l).expect("l"), c.describe(&r).expect("r"));
    let m = 20;
    let cfg = |margin: usize| ElasConfig {
        disp_max: 32,
        descriptor_margin: margin,
        ..ElasConfig::robotics()
    };
    let support = support_points(&fl, &fr, None, &cfg(m));
    assert!(!support.is_empty());
    for p in &support {
        // The pixel and its match (x - d) keep the margin plus the step of the corners.
        assert!(p.x >= (m + SUPPORT_STEP) as f32, "{p:?}");
        assert!(p.x - p.d >= (m + SUPPORT_STEP) as f32, "{p:?}");
        assert!(p.x < (160 - m - SUPPORT_STEP) as f32, "{p:?}");
    }
    // Rows are not narrowed: the topmost and lowest support points are those found
    // without the margin.
    let rows = |s: &[SupportPoint]| {
        s.iter().fold((f32::INFINITY, 0f32), |(lo, hi), p| {
            (lo.min(p.y), hi.max(p.y))
        })
    };
    assert_eq!(
        rows(&support),
        rows(&support_points(&fl, &fr, None, &cfg(0)))
    );
    // ROBOTICS neither extrapolates to the borders nor fills wide gaps: within the margin of
    // the side borders nothing is matched, while without it the left columns are.
    let valid_left = |d: &Image<f32>| {
        (0..d.height())
            .flat_map(|y| (0..m).map(move |x| (x, y)))
            .filter(|&(x, y)| d.get(x, y, 0).is_finite())
            .count()
    };
    let off = elas_stereo(&fl, &fr, &cfg(0)).expect("elas").disparity;
    let on = elas_stereo(&fl, &fr, &cfg(m)).expect("elas").disparity;
    assert!(valid_left(&off) > 0);
    assert_eq!(valid_left(&on), 0);
    let right_cols = (0..on.height())
        .flat_map(|y| (160 - m..160).map(move |x| (x, y)))
        .filter(|&(x, y)| on.get(x, y, 0).is_finite())
        .count();
    assert_eq!(right_cols, 0);
    // Inside, the plane is still found.
    let (e, density) = epe(&on, &gt, m);
    assert!(e < 1.0 && density > 0.5, "EPE {e}, density {density}");
}

#[test]
fn elas_is_accurate_on_a_planar_scene_with_any_descriptor() {
    let (l, r, gt) = planar_scene(160, 120);
    for d in [&Census::default() as &dyn Descriptor, &SobelElas] {
        let (fl, fr) = (d.describe(&l).expect("l"), d.describe(&r).expect("r"));
        for cfg in [ElasConfig::middlebury(), ElasConfig::robotics()] {
            let out = elas_stereo(
                &fl,
                &fr,
                &ElasConfig {
                    disp_max: 32,
                    ..cfg
                },
            )
            .expect("elas");
            assert!(out.fallback.is_none());
            let (e, density) = epe(&out.disparity, &gt, 6);
            assert!(
                e < 0.5 && density > 0.8,
                "{}: EPE {e}, density {density}",
                d.name()
            );
        }
    }
}

#[test]
fn sobel_costs_stay_native_and_others_are_scaled_into_their_range() {
    let (l, r, _) = planar_scene(96, 64);
    let (sl, sr) = (
        SobelElas.describe(&l).expect("s"),
        SobelElas.describe(&r).expect("s"),
    );
    assert!(sl.native_elas_costs);
    assert_eq!(cost_scale(&sl, &sr), 1.0);
    // The same values marked as another descriptor's: scaled so that the 95th percentile
    // of random-pair costs is NATIVE_P95 (the sample is the one cost_scale draws).
    let (ol, or) = (
        FeatureMap {
            native_elas_costs: false,
            ..sl.clone()
        },
        FeatureMap {
            native_elas_costs: false,
            ..sr.clone()
        },
    );
    let s = cost_scale(&ol, &or);
    assert!(s.is_finite() && s > 0.0 && s != 1.0, "{s}");
    let mut rng = Rng::new(0xE1A5);
    let (w, h) = (ol.width(), ol.height());
    let mut v: Vec<f32> = (0..2000)
        .map(|_| {
            let a = (rng.below(w), rng.below(h));
            ol.distance_to(a, &or, (rng.below(w), rng.below(h))) * s
        })
        .collect();
    v.sort_by(f32::total_cmp);
    assert!((v[(v.len() - 1) * 95 / 100] - NATIVE_P95).abs() < 1e-2 * NATIVE_P95);
}

#[test]
fn a_textureless_pair_falls_back_instead_of_failing() {
    let flat = Image::filled(80, 60, 1, 0.5f32).expect("size");
    let f = SobelElas.describe(&flat).expect("sobel");
    let out = elas_stereo(
        &f,
        &f,
        &ElasConfig {
            disp_max: 16,
            ..ElasConfig::middlebury()
        },
    )
    .expect("no error");
    assert!(out
        .fallback
        .as_deref()
        .is_some_and(|m| m.contains("support point")));
    assert_eq!(out.disparity.size(), (80, 60));
}

#[test]
fn speckles_and_gaps() {
    let mut img = Image::filled(20, 10, 1, 5.0f32).expect("size");
    img.set(3, 3, 0, 40.0); // a 1-pixel speckle
    for x in 8..11 {
        img.set(x, 5, 0, f32::NAN); // a 3-pixel gap
    }
    super::super::remove_speckles(&mut img, 1.0, 4);
    assert!(img.get(3, 3, 0).is_nan());
    interpolate_gaps(&mut img, 5, false);
    assert_eq!(img.get(9, 5, 0), 5.0);
    assert!(img.as_slice().iter().all(|v| v.is_finite()));
}

#[test]
fn border_gaps_are_extrapolated_only_when_asked() {
    let row = [
        f32::NAN,
        f32::NAN,
        5.0,
        f32::NAN,
        7.0,
        f32::NAN,
        f32::NAN,
        f32::NAN,
    ];
    let make = || Image::from_vec(8, 1, 1, row.to_vec()).expect("size");
    let mut plain = make();
    interpolate_gaps(&mut plain, 2, false);
    assert!(plain.get(0, 0, 0).is_nan() && plain.get(7, 0, 0).is_nan());
    assert_eq!(plain.get(3, 0, 0), 6.0, "mean of ends within 3 px");
    let mut full = make();
    interpolate_gaps(&mut full, 2, true);
    // Up to 2 px towards each border: x = 0, 1 from x = 2; x = 5, 6 from x = 4; x = 7 stays.
    assert_eq!(full.get(0, 0, 0), 5.0);
    assert_eq!(full.get(1, 0, 0), 5.0);
    assert_eq!(full.get(6, 0, 0), 7.0);
    assert!(full.get(7, 0, 0).is_nan());
}

#[test]
fn steep_planes_get_no_gaussian_prior() {
    let pts = |a: f32| {
        [(10.0, 10.0), (60.0, 10.0), (10.0, 60.0)].map(|(x, y)| SupportPoint {
            x,
            y,
            d: 5.0 + a * x,
        })
    };
    for (a, flat) in [(0.1, true), (0.5, false), (-0.8, false)] {
        // a = 0.5 is under 0.7 here but a / (1 - a) = 1 in the right view.
        let p = plane_prior(&pts(a), &[[0, 1, 2]], 70, 70, false);
        assert!(p.disparity.get(20, 20, 0).is_finite());
        assert_eq!(p.flat.get(20, 20, 0), flat, "slope {a}");
        assert!(!p.flat.get(65, 65, 0), "outside the triangle");
    }
}

#[test]
fn no_support_point_where_the_image_has_no_texture() {
    let (l, r, _) = planar_scene(160, 120);
    let c = Census::default();
    let (fl, fr) = (c.describe(&l).expect("l"), c.describe(&r).expect("r"));
    let cfg = ElasConfig {
        disp_max: 32,
        ..ElasConfig::middlebury()
    };
    // A texture map that says the left half of both images is flat.
    let half =
        Image::from_fn(160, 120, 1, |x, _, _| if x < 80 { 0.0 } else { 100.0 }).expect("size");
    let all = support_points(&fl, &fr, None, &cfg);
    let some = support_points(&fl, &fr, Some([&half, &half]), &cfg);
    assert!(
        all.iter().any(|p| p.x < 70.0),
        "census alone matches the left half"
    );
    assert!(!some.is_empty() && some.iter().all(|p| p.x >= 80.0));
}

#[test]
fn sobel_maps_carry_their_own_texture() {
    let (l, r, _) = planar_scene(120, 90);
    let (fl, fr) = (
        SobelElas.describe(&l).expect("l"),
        SobelElas.describe(&r).expect("r"),
    );
    let (tl, tr) = (
        crate::descriptor::sobel::texture(&l),
        crate::descriptor::sobel::texture(&r),
    );
    assert_eq!(
        native_texture(&fl).expect("native").as_slice(),
        tl.as_slice()
    );
    // A threshold at the median texture removes about half of the candidates.
    let mut sorted = tl.as_slice().to_vec();
    sorted.sort_by(f32::total_cmp);
    let cfg = ElasConfig {
        disp_max: 24,
        support_texture: sorted[sorted.len() / 2],
        ..ElasConfig::middlebury()
    };
    let own = elas_stereo(&fl, &fr, &cfg).expect("own");
    let given = elas_stereo_textured(&fl, &fr, Some([&tl, &tr]), &cfg).expect("given");
    let none = elas_stereo_textured(&fl, &fr, None, &cfg).expect("none");
    assert_eq!(own.support, given.support);
    // Every support point but the added corners has the texture; without the test, some
    // do not.
    let textured = |p: &SupportPoint| {
        let (x, y) = (p.x as usize, p.y as usize);
        x >= tl.width() || y >= tl.height() || tl.get(x, y, 0) >= cfg.support_texture
    };
    let inner = |out: &ElasOutput| out.support.len() - 6;
    assert!(own.support[..inner(&own)].iter().all(textured));
    assert!(!none.support[..inner(&none)].iter().all(textured));
    let small = Image::filled(10, 10, 1, 1.0f32).expect("size");
    assert!(matches!(
        elas_stereo_textured(&fl, &fr, Some([&small, &small]), &cfg),
        Err(MatchError::InvalidParameter {
            name: "texture",
            ..
        })
    ));
}

#[test]
fn inconsistent_and_redundant_candidates_are_removed_as_libelas() {
    let cfg = ElasConfig::middlebury();
    // A 12 x 12 candidate grid at disparity 10 with one outlier at 40.
    let (gw, gh) = (12, 12);
    let mut cell = vec![10.0f32; gw * gh];
    cell[5 * gw + 5] = 40.0;
    remove_inconsistent(&mut cell, gw, gh, &cfg);
    assert!(cell[5 * gw + 5].is_nan(), "no consistent neighbour");
    assert_eq!(cell.iter().filter(|v| v.is_finite()).count(), gw * gh - 1);
    // Along one column: equal disparities with candidates on both sides are redundant.
    let mut col = vec![f32::NAN; gw * gh];
    for v in 0..gh {
        col[v * gw + 3] = 10.0;
    }
    col[6 * gw + 3] = 20.0; // a step: kept, and so are its neighbours
    remove_redundant(&mut col, gw, gh, true);
    let kept: Vec<usize> = (0..gh).filter(|&v| col[v * gw + 3].is_finite()).collect();
    assert!(
        kept.contains(&0) && kept.contains(&(gh - 1)),
        "{kept:?}: the ends"
    );
    assert!(kept.contains(&6), "{kept:?}: the step");
    assert!(kept.len() < gh / 2, "{kept:?}");
}

#[test]
fn separable_median_removes_thin_spikes_and_keeps_borders_and_gaps() {
    let mut img = Image::filled(16, 12, 1, 10.0f32).expect("size");
    img.set(8, 6, 0, 50.0); // a spike
    for y in 0..12 {
        img.set(4, y, 0, 30.0); // a one-pixel-wide vertical line: gone after the row pass
    }
    img.set(11, 5, 0, f32::NAN); // a gap stays a gap
    img.set(0, 0, 0, 99.0); // within 3 px of the border: untouched
    let out = separable_median(&img);
    assert_eq!(out.get(8, 6, 0), 10.0);
    assert_eq!(out.get(4, 6, 0), 10.0);
    assert!(out.get(11, 5, 0).is_nan());
    assert_eq!(out.get(0, 0, 0), 99.0);
    assert_eq!(out.get(4, 1, 0), 30.0, "border rows keep the line");
    // A step edge stays where it is.
    let step = Image::from_fn(16, 12, 1, |x, _, _| if x < 8 { 5.0 } else { 20.0 }).expect("size");
    assert_eq!(separable_median(&step).as_slice(), step.as_slice());
}

#[test]
fn adaptive_mean_smooths_within_a_surface_not_across_edges() {
    // Noise of ±1 on two surfaces 20 apart.
    let img = Image::from_fn(24, 16, 1, |x, y, _| {
        let base = if x < 12 { 10.0 } else { 30.0 };
        base + if (x + y) % 2 == 0 { 1.0 } else { -1.0 }
    })
    .expect("size");
    let out = adaptive_mean(&img);
    for (x, y) in [(6, 8), (18, 8)] {
        let base = if x < 12 { 10.0 } else { 30.0 };
        assert!((out.get(x, y, 0) - base).abs() < 0.5, "({x}, {y}) smoothed");
    }
    // Next to the edge the other surface has no weight.
    assert!((out.get(11, 8, 0) - 10.0).abs() < 1.01);
    assert!((out.get(12, 8, 0) - 30.0).abs() < 1.01);
    assert_eq!(out.get(1, 1, 0), img.get(1, 1, 0), "border untouched");
}
