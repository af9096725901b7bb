//! FlowFields++ (Schuster et al. 2018, after Bailer et al.'s FlowFields, ICCV 2015): dense
//! correspondence fields by PatchMatch-style propagation with random search at full
//! resolution, forward and backward, then a consistency check with outlier filtering.
//!
//! Our pipeline, stage by stage:
//! 1. **Initialisation** — FlowFields finds initial matches with a kd-tree over patch features
//!    and refines them on a hierarchy of sparser grids. We take the hierarchy from CPM instead:
//!    its coarse-to-fine seeds (one per 3×3 block, before CPM's own check) give every pixel the
//!    flow of its block. This replaces the kd-tree and the sparse levels; everything after is
//!    per pixel on the full-resolution descriptors.
//! 2. **Dense flow field** — PatchMatch over all pixels (8-neighbour propagation in alternating
//!    scan order, random search halving from `radius`), in independent bands of rows run in
//!    parallel; then parabola sub-pixel refinement along x and y. Forward and backward.
//! 3. **Consistency check** — a forward flow survives when the backward flow where it lands
//!    brings it back within `consistency` pixels (and it lands inside the image).
//! 4. **Outlier filtering** — surviving pixels are grouped into 4-connected regions of similar
//!    flow (neighbours differ by at most `region_tolerance`); regions smaller than `min_region`
//!    pixels are removed, as FlowFields removes small inconsistent segments.
//!
//! The filtered field is what the interpolation ([`super::interp`]) densifies.

use rayon::prelude::*;

use crate::image::Image;
use crate::imgproc::Rng;

use super::cpm::{cpm, CpmConfig, CpmOutput};
use super::flow::{FeaturePyramid, PairCost};
use super::patchmatch::{patchmatch, Grid, PmParams};
use super::MatchError;

/// Parameters of [`flowfields`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FlowFieldsConfig {
    /// The coarse-to-fine initialisation (CPM's defaults).
    pub init: CpmConfig,
    /// PatchMatch iterations of the full-resolution field. Default 4.
    pub iters: usize,
    /// Random-search radius of the full-resolution field in pixels. Default 4.
    pub radius: f32,
    /// Parabola sub-pixel refinement of each flow component. Default true.
    pub subpixel: bool,
    /// Forward-backward threshold in pixels. Default 1.5.
    pub consistency: f32,
    /// Largest flow difference (px) between 4-neighbours of one region. Default 1.
    pub region_tolerance: f32,
    /// Regions with fewer pixels are removed as outliers. Default 50.
    pub min_region: usize,
    /// Rows per independently propagated band. Default 64.
    pub band_rows: usize,
}

impl Default for FlowFieldsConfig {
    fn default() -> Self {
        Self {
            init: CpmConfig::default(),
            iters: 4,
            radius: 4.0,
            subpixel: true,
            consistency: 1.5,
            region_tolerance: 1.0,
            min_region: 50,
            band_rows: 64,
        }
    }
}

/// The stages of [`flowfields`] (flows as 2-channel images, NaN = no estimate).
#[derive(Debug, Clone)]
pub struct FlowFieldsOutput {
    /// Dense forward field (first → second) before any check.
    pub forward: Image<f32>,
    /// Dense backward field (second → first).
    pub backward: Image<f32>,
    /// After the consistency check only.
    pub consistent: Image<f32>,
    /// After the consistency check and outlier filtering.
    pub filtered: Image<f32>,
    /// The CPM initialisation it started from.
    pub init: CpmOutput,
}

/// Dense PatchMatch at full resolution from per-pixel initial flows.
fn dense_field(
    f1: &crate::descriptor::FeatureMap,
    f2: &crate::descriptor::FeatureMap,
    init: impl Fn(usize, usize) -> [f32; 2] + Sync,
    config: &FlowFieldsConfig,
    seed: u64,
) -> Result<Image<f32>, MatchError> {
    let (w, h) = (f1.width(), f1.height());
    let pair = PairCost::new(f1, f2, config.init.cost)?;
    let band = config.band_rows.max(1);
    let params = PmParams {
        max_iters: config.iters.max(1),
        stop_ratio: 0.0,
        horizontal_only: config.init.horizontal_only,
    };
    let bands: Vec<Vec<[f32; 2]>> = (0..h.div_ceil(band))
        .into_par_iter()
        .map(|b| {
            let y0 = b * band;
            let rows = band.min(h - y0);
            let grid = Grid { gw: w, gh: rows };
            let mut flows: Vec<[f32; 2]> = (0..w * rows).map(|i| init(i % w, y0 + i / w)).collect();
            let mut best = vec![0f32; w * rows];
            let radius = vec![config.radius; w * rows];
            let cost = |i: usize, f: [f32; 2]| {
                let (x, y) = (i % w, y0 + i / w);
                pair.at(
                    x,
                    y,
                    x as i64 + f[0].round() as i64,
                    y as i64 + f[1].round() as i64,
                )
            };
            let mut rng = Rng::new(seed ^ (b as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
            patchmatch(
                grid, &mut flows, &mut best, &radius, &cost, params, &mut rng,
            );
            if config.subpixel {
                for (i, f) in flows.iter_mut().enumerate() {
                    let (x, y) = (i % w, y0 + i / w);
                    let (tx, ty) = (
                        x as i64 + f[0].round() as i64,
                        y as i64 + f[1].round() as i64,
                    );
                    let c0 = best[i];
                    let refine = |cm: f32, cp: f32| {
                        let den = cm - 2.0 * c0 + cp;
                        if den > 1e-6 {
                            (0.5 * (cm - cp) / den).clamp(-0.5, 0.5)
                        } else {
                            0.0
                        }
                    };
                    let dx = refine(pair.at(x, y, tx - 1, ty), pair.at(x, y, tx + 1, ty));
                    let dy = if config.init.horizontal_only {
                        0.0
                    } else {
                        refine(pair.at(x, y, tx, ty - 1), pair.at(x, y, tx, ty + 1))
                    };
                    *f = [f[0].round() + dx, f[1].round() + dy];
                }
            }
            flows
        })
        .collect();
    let data: Vec<f32> = bands.into_iter().flatten().flatten().collect();
    Image::from_vec(w, h, 2, data).map_err(|e| MatchError::Incompatible(e.to_string()))
}

/// Forward flow kept where the backward flow at its (rounded) target brings it back within
/// `threshold` pixels; NaN elsewhere (also where it leaves the image).
pub fn consistency_check(
    forward: &Image<f32>,
    backward: &Image<f32>,
    threshold: f32,
) -> Image<f32> {
    let (w, h) = forward.size();
    let (w2, h2) = backward.size();
    Image::from_fn(w, h, 2, |x, y, c| {
        let f = forward.pixel(x, y);
        if !(f[0].is_finite() && f[1].is_finite()) {
            return f32::NAN;
        }
        let (tx, ty) = (
            (x as f32 + f[0]).round() as i64,
            (y as f32 + f[1]).round() as i64,
        );
        if tx < 0 || ty < 0 || tx >= w2 as i64 || ty >= h2 as i64 {
            return f32::NAN;
        }
        let b = backward.pixel(tx as usize, ty as usize);
        if (f[0] + b[0]).hypot(f[1] + b[1]) <= threshold {
            f[c]
        } else {
            f32::NAN
        }
    })
    .expect("same size")
}

/// Removes 4-connected regions of similar flow (neighbours within `tolerance` px) smaller
/// than `min_region` pixels ([`super::remove_speckles`] on a copy).
pub fn remove_small_regions(flow: &Image<f32>, tolerance: f32, min_region: usize) -> Image<f32> {
    let mut out = flow.clone();
    super::remove_speckles(&mut out, tolerance, min_region);
    out
}

/// Runs FlowFields++ on two feature pyramids (level 0 = full resolution; the coarser levels
/// feed the CPM initialisation).
pub fn flowfields(
    p1: &FeaturePyramid,
    p2: &FeaturePyramid,
    config: &FlowFieldsConfig,
) -> Result<FlowFieldsOutput, MatchError> {
    for (name, v) in [
        ("radius", config.radius),
        ("consistency", config.consistency),
        ("region_tolerance", config.region_tolerance),
    ] {
        if !(v.is_finite() && v >= 0.0) {
            return Err(MatchError::InvalidParameter {
                name,
                message: "must be a finite number >= 0".into(),
            });
        }
    }
    let init = cpm(p1, p2, &config.init)?;
    let grid = &init.grid;
    let (f1, f2) = (&p1.levels[0], &p2.levels[0]);
    let forward = dense_field(
        f1,
        f2,
        |x, y| init.forward[grid.seed_at(x, y)],
        config,
        config.init.seed.wrapping_add(1),
    )?;
    let backward = dense_field(
        f2,
        f1,
        |x, y| init.backward[grid.seed_at(x, y)],
        config,
        config.init.seed.wrapping_add(2),
    )?;
    let consistent = consistency_check(&forward, &backward, config.consistency);
    let filtered = remove_small_regions(&consistent, config.region_tolerance, config.min_region);
    Ok(FlowFieldsOutput {
        forward,
        backward,
        consistent,
        filtered,
        init,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::descriptor::DenseSift;
    use crate::imgproc::octave_texture;
    use crate::matching::flow::resize_bilinear;

    /// second(x, y) = first(A⁻¹ (x, y)): the first image's flow is `A p - p`.
    fn warp_affine(img: &Image<f32>, a: [[f32; 3]; 2]) -> Image<f32> {
        let (w, h) = img.size();
        let det = a[0][0] * a[1][1] - a[0][1] * a[1][0];
        Image::from_fn(w, h, 1, |x, y, _| {
            let (u, v) = (x as f32 - a[0][2], y as f32 - a[1][2]);
            let sx = (a[1][1] * u - a[0][1] * v) / det;
            let sy = (-a[1][0] * u + a[0][0] * v) / det;
            // bilinear sample with clamping
            let sx = sx.clamp(0.0, (w - 1) as f32);
            let sy = sy.clamp(0.0, (h - 1) as f32);
            let (x0, y0) = (sx.floor() as usize, sy.floor() as usize);
            let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
            let (tx, ty) = (sx - x0 as f32, sy - y0 as f32);
            let t = img.get(x0, y0, 0) * (1.0 - tx) + img.get(x1, y0, 0) * tx;
            let b = img.get(x0, y1, 0) * (1.0 - tx) + img.get(x1, y1, 0) * tx;
            t * (1.0 - ty) + b * ty
        })
        .expect("same size")
    }

    #[test]
    fn recovers_an_affine_motion_densely() -> Result<(), Box<dyn std::error::Error>> {
        // Rendered at 2x and downsampled so the warp has no aliasing.
        let big = octave_texture(320, 240, 9);
        let a = resize_bilinear(&big, 160, 120);
        let m = [[1.04, 0.02, 6.0], [-0.03, 0.98, 4.0]];
        let b = warp_affine(&a, m);
        let d = DenseSift::default();
        let p1 = FeaturePyramid::describe(&d, &a, 0.5, 30, None)?;
        let p2 = FeaturePyramid::describe(&d, &b, 0.5, 30, None)?;
        let out = flowfields(&p1, &p2, &FlowFieldsConfig::default())?;
        let (mut n, mut good, mut sum) = (0, 0, 0.0f32);
        for y in 12..108 {
            for x in 12..148 {
                let gt = [
                    m[0][0] * x as f32 + m[0][1] * y as f32 + m[0][2] - x as f32,
                    m[1][0] * x as f32 + m[1][1] * y as f32 + m[1][2] - y as f32,
                ];
                let f = out.filtered.pixel(x, y);
                if f[0].is_finite() {
                    let e = (f[0] - gt[0]).hypot(f[1] - gt[1]);
                    sum += e;
                    good += usize::from(e <= 1.0);
                }
                n += 1;
            }
        }
        let kept = out
            .filtered
            .as_slice()
            .chunks_exact(2)
            .filter(|p| p[0].is_finite())
            .count();
        assert!(kept * 10 >= 160 * 120 * 6, "only {kept} pixels kept");
        assert!(
            good * 100 >= n * 85,
            "{good} of {n} inner pixels within 1 px"
        );
        assert!(sum / (good.max(1) as f32) < 1.0);
        Ok(())
    }

    #[test]
    fn consistency_check_removes_planted_outliers() -> Result<(), crate::image::ImageError> {
        // A constant flow (3, 1) with planted wrong vectors: exactly those are removed.
        let (w, h) = (40, 30);
        let mut fwd = Image::from_fn(w, h, 2, |_, _, c| if c == 0 { 3.0 } else { 1.0 })?;
        let bwd = Image::from_fn(w, h, 2, |_, _, c| if c == 0 { -3.0 } else { -1.0 })?;
        let planted = [(5, 5), (20, 10), (30, 25), (10, 20)];
        for &(x, y) in &planted {
            fwd.pixel_mut(x, y).copy_from_slice(&[-7.0, 4.0]);
        }
        let c = consistency_check(&fwd, &bwd, 1.5);
        for y in 0..h {
            for x in 0..w {
                let lands = x + 3 < w && y + 1 < h;
                let expect = lands && !planted.contains(&(x, y));
                assert_eq!(c.pixel(x, y)[0].is_finite(), expect, "pixel ({x}, {y})");
            }
        }
        // A small island of a different (self-consistent) flow goes in the region filter.
        let mut f = Image::from_fn(w, h, 2, |_, _, _| 1.0)?;
        for y in 10..13 {
            for x in 10..13 {
                f.pixel_mut(x, y).copy_from_slice(&[9.0, 9.0]);
            }
        }
        let r = remove_small_regions(&f, 1.0, 20);
        assert!(r.pixel(11, 11)[0].is_nan());
        assert!(r.pixel(0, 0)[0].is_finite());
        Ok(())
    }
}
