//! SceneFlowFields (Schuster, Wasenmüller, Kuschk, Bailer, Stricker, WACV 2018): sparse scene
//! flow from FlowFields-style correspondence fields, densified by edge-preserving
//! interpolation and refined with the camera's ego-motion.
//!
//! A scene-flow field is a 4-channel image over the left image at t: `(d1, d2, u, v)` — the
//! disparity at t, the disparity at t+1 of the same point (in the t grid), and the optical flow
//! of the left camera; NaN = no estimate. Our pipeline, stage by stage:
//! 1. **Matching** — four FlowFields++ fields ([`super::flowfields`], each with its
//!    forward-backward check): left t → right t (on the epipolar line: horizontal only),
//!    left t → left t+1, left t → right t+1 (2-D: the point moves), and left t+1 → right t+1
//!    (horizontal). The dense, unchecked fields give the *matching* stage:
//!    `d1 = -A.x`, `(u, v) = B`, `d2 = B.x - C.x`.
//! 2. **Filtering** — a pixel keeps its four values when all three fields from the reference
//!    survived their own checks, the cross field agrees with the flow vertically
//!    (`|B.y - C.y| ≤ τ`), and the loop closes: the stereo field at t+1, read where the flow
//!    lands, gives the same `d2` within `τ` (left t → left t+1 → right t+1 against
//!    left t → right t+1). Disparities below −0.5 px are dropped.
//! 3. **Interpolation** — the survivors, one per `interp_step` block, are interpolated by the
//!    EpicFlow-style geodesic, locally affine interpolation ([`super::interp`]) twice on the
//!    same edge map: `(u, v)`, and `(d1, d2)` as a second 2-component field. (SFF fits a local
//!    plane-induced homography per match; the locally affine fit per component is our
//!    simplification.)
//! 4. **Ego-motion refinement** (with calibration) — the camera's rigid motion from the
//!    filtered matches ([`super::ego_motion`], RANSAC); a pixel whose interpolated scene flow
//!    agrees with the motion's prediction within `static_px` is static, and its `(d2, u, v)`
//!    are replaced by the prediction from its `d1`. Without calibration the stage is skipped.

use std::time::Instant;

use crate::image::Image;
use crate::scene::Calibration;

use super::ego_motion::{estimate_ego_motion, Correspondence, EgoConfig, EgoEstimate};
use super::flow::{flow_to_matches, FeaturePyramid, FlowMatch};
use super::flowfields::{flowfields, FlowFieldsConfig};
use super::interp::{epic_interpolate, gradient_edges, EpicConfig};
use super::MatchError;

/// Parameters of [`scene_flow_fields`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SffConfig {
    /// The correspondence fields (FlowFields++'s defaults; stereo fields search horizontally).
    pub fields: FlowFieldsConfig,
    /// Loop and cross-field agreement threshold in pixels. Default 1.5.
    pub loop_threshold: f32,
    pub epic: EpicConfig,
    /// One interpolation seed per block of this many pixels. Default 3.
    pub interp_step: usize,
    pub ego: EgoConfig,
    /// A pixel is static when its scene flow is within this many pixels (x, y and disparity
    /// at t+1) of the ego-motion prediction. Default 3.
    pub static_px: f64,
}

impl Default for SffConfig {
    fn default() -> Self {
        Self {
            fields: FlowFieldsConfig::default(),
            loop_threshold: 1.5,
            epic: EpicConfig::default(),
            interp_step: 3,
            ego: EgoConfig::default(),
            static_px: 3.0,
        }
    }
}

/// The feature pyramids of the four images.
#[derive(Debug, Clone, Copy)]
pub struct QuadPyramids<'a> {
    pub left: &'a FeaturePyramid,
    pub right: &'a FeaturePyramid,
    pub left_next: &'a FeaturePyramid,
    pub right_next: &'a FeaturePyramid,
}

/// Seconds per stage.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SffSeconds {
    pub matching: f64,
    pub filtering: f64,
    pub interpolation: f64,
    pub ego_motion: f64,
}

/// Every stage's field (4 channels: d1, d2, u, v; NaN = none).
#[derive(Debug, Clone)]
pub struct SffOutput {
    pub matching: Image<f32>,
    pub filtered: Image<f32>,
    pub interpolated: Image<f32>,
    /// `None` without calibration (or when no motion could be estimated).
    pub ego_refined: Option<Image<f32>>,
    pub ego: Option<EgoEstimate>,
    /// Why the refinement did not run, when it did not.
    pub ego_skipped: Option<String>,
    /// Matches interpolated.
    pub matches: usize,
    pub seconds: SffSeconds,
}

/// Runs SceneFlowFields on the four pyramids (level 0 = full resolution); `left` is the left
/// image at t (its edges guide the interpolation).
pub fn scene_flow_fields(
    p: QuadPyramids<'_>,
    left: &Image<f32>,
    calib: Option<&Calibration>,
    config: &SffConfig,
) -> Result<SffOutput, MatchError> {
    let t0 = Instant::now();
    let mut stereo_cfg = config.fields;
    stereo_cfg.init.horizontal_only = true;
    let mut flow_cfg = config.fields;
    flow_cfg.init.horizontal_only = false;
    let a = flowfields(p.left, p.right, &stereo_cfg)?;
    let b = flowfields(p.left, p.left_next, &flow_cfg)?;
    let c = flowfields(p.left, p.right_next, &flow_cfg)?;
    let d = flowfields(p.left_next, p.right_next, &stereo_cfg)?;
    let (w, h) = left.size();
    let matching = compose(&a.forward, &b.forward, &c.forward)?;
    let t_match = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let filtered = loop_check(
        &compose(&a.filtered, &b.filtered, &c.filtered)?,
        &d.filtered,
        config.loop_threshold,
    );
    let t_filter = t1.elapsed().as_secs_f64();
    let t2 = Instant::now();
    let (interpolated, matches) = interpolate(&filtered, left, config)?;
    let t_interp = t2.elapsed().as_secs_f64();
    let t3 = Instant::now();
    let (ego_refined, ego, ego_skipped) = match calib {
        None => (None, None, Some("no calibration".to_string())),
        Some(cal) => {
            let corr = correspondences(&filtered, config.interp_step);
            match estimate_ego_motion(&corr, cal, &config.ego) {
                None => (
                    None,
                    None,
                    Some(format!(
                        "no ego-motion: {} usable matches did not agree on one",
                        corr.len()
                    )),
                ),
                Some(e) => (
                    Some(refine(&interpolated, &e, cal, config.static_px)),
                    Some(e),
                    None,
                ),
            }
        }
    };
    debug_assert_eq!(matching.size(), (w, h));
    Ok(SffOutput {
        matching,
        filtered,
        interpolated,
        ego_refined,
        ego,
        ego_skipped,
        matches,
        seconds: SffSeconds {
            matching: t_match,
            filtering: t_filter,
            interpolation: t_interp,
            ego_motion: t3.elapsed().as_secs_f64(),
        },
    })
}

/// `(d1, d2, u, v)` from the stereo field A (left t → right t), the flow B and the cross field
/// C (left t → right t+1); NaN where any is missing or a disparity is below −0.5.
pub fn compose(a: &Image<f32>, b: &Image<f32>, c: &Image<f32>) -> Result<Image<f32>, MatchError> {
    let (w, h) = a.size();
    for f in [b, c] {
        if f.size() != (w, h) {
            return Err(MatchError::Incompatible(format!(
                "correspondence fields of {}x{} and {}x{}",
                w,
                h,
                f.width(),
                f.height()
            )));
        }
    }
    let mut out =
        Image::filled(w, h, 4, f32::NAN).map_err(|e| MatchError::Incompatible(e.to_string()))?;
    for y in 0..h {
        for x in 0..w {
            let (fa, fb, fc) = (a.pixel(x, y), b.pixel(x, y), c.pixel(x, y));
            let d1 = -fa[0];
            let d2 = fb[0] - fc[0];
            let vals = [d1, d2, fb[0], fb[1]];
            if vals.iter().all(|v| v.is_finite()) && fc[1].is_finite() && d1 >= -0.5 && d2 >= -0.5 {
                out.pixel_mut(x, y).copy_from_slice(&vals);
            }
        }
    }
    Ok(out)
}

/// Keeps the values of `field` (from [`compose`] on checked fields) where the cross field
/// agreed vertically — carried in `field` only as valid/NaN, so this re-checks `d2` — and the
/// loop through the stereo field at t+1 (`stereo_next`, left t+1 → right t+1) closes: its
/// disparity where the flow lands equals `d2` within `threshold`.
pub fn loop_check(field: &Image<f32>, stereo_next: &Image<f32>, threshold: f32) -> Image<f32> {
    let (w, h) = field.size();
    let mut out = field.clone();
    for y in 0..h {
        for x in 0..w {
            let f = field.pixel(x, y);
            if !f[0].is_finite() {
                continue;
            }
            let (tx, ty) = (
                (x as f32 + f[2]).round() as i64,
                (y as f32 + f[3]).round() as i64,
            );
            let closes = tx >= 0 && ty >= 0 && (tx as usize) < w && (ty as usize) < h && {
                let s = stereo_next.pixel(tx as usize, ty as usize);
                s[0].is_finite() && (-s[0] - f[1]).abs() <= threshold
            };
            if !closes {
                out.pixel_mut(x, y).fill(f32::NAN);
            }
        }
    }
    out
}

/// Dense `(d1, d2, u, v)` from the sparse field: one seed per block, interpolated as two
/// 2-component fields on the same edges. Returns the field and the number of seeds.
fn interpolate(
    sparse: &Image<f32>,
    left: &Image<f32>,
    config: &SffConfig,
) -> Result<(Image<f32>, usize), MatchError> {
    let (w, h) = sparse.size();
    let (disp, flow) = (sparse.select_channels(0, 2), sparse.select_channels(2, 2));
    let seeds: Vec<FlowMatch> = flow_to_matches(&flow, config.interp_step);
    let disp_seeds: Vec<FlowMatch> = seeds
        .iter()
        .map(|m| {
            let (x, y) = (m.x1 as usize, m.y1 as usize);
            let d = disp.pixel(x, y);
            FlowMatch {
                x1: m.x1,
                y1: m.y1,
                x2: m.x1 + d[0],
                y2: m.y1 + d[1],
            }
        })
        .collect();
    if seeds.is_empty() {
        // No match survived the checks: nothing to interpolate from (reported as 0 matches
        // and no estimate, not as a failure of the run).
        let none = Image::filled(w, h, 4, f32::NAN)
            .map_err(|e| MatchError::Incompatible(e.to_string()))?;
        return Ok((none, 0));
    }
    let edges = gradient_edges(left);
    let fi = epic_interpolate(&seeds, &edges, &config.epic)?;
    let di = epic_interpolate(&disp_seeds, &edges, &config.epic)?;
    let out = Image::from_fn(w, h, 4, |x, y, c| match c {
        0 | 1 => di.get(x, y, c),
        _ => fi.get(x, y, c - 2),
    })
    .map_err(|e| MatchError::Incompatible(e.to_string()))?;
    Ok((out, seeds.len()))
}

/// The filtered field's values as ego-motion correspondences, one per `step` block.
fn correspondences(field: &Image<f32>, step: usize) -> Vec<Correspondence> {
    let (w, h) = field.size();
    let step = step.max(1);
    let mut out = Vec::new();
    for y in (step / 2..h).step_by(step) {
        for x in (step / 2..w).step_by(step) {
            let f = field.pixel(x, y);
            if f[0].is_finite() {
                out.push(Correspondence {
                    x: x as f64,
                    y: y as f64,
                    d1: f64::from(f[0]),
                    x_next: x as f64 + f64::from(f[2]),
                    y_next: y as f64 + f64::from(f[3]),
                    d2: f64::from(f[1]),
                });
            }
        }
    }
    out
}

/// Replaces the scene flow of static pixels (within `static_px` of the ego-motion's
/// prediction from their `d1`) by that prediction.
fn refine(
    field: &Image<f32>,
    ego: &EgoEstimate,
    calib: &Calibration,
    static_px: f64,
) -> Image<f32> {
    let (w, h) = field.size();
    let mut out = field.clone();
    for y in 0..h {
        for x in 0..w {
            let f = field.pixel(x, y);
            if !f.iter().all(|v| v.is_finite()) || f[0] <= 0.0 {
                continue;
            }
            let p = ego
                .motion
                .apply(calib.point(x as f64, y as f64, f64::from(f[0])));
            if p[2] <= 1e-6 {
                continue;
            }
            let (px, py, pd) = calib.project(p);
            let (ex, ey) = (px - x as f64, py - y as f64);
            let err = ((ex - f64::from(f[2])).powi(2)
                + (ey - f64::from(f[3])).powi(2)
                + (pd - f64::from(f[1])).powi(2))
            .sqrt();
            if err <= static_px {
                out.pixel_mut(x, y)
                    .copy_from_slice(&[f[0], pd as f32, ex as f32, ey as f32]);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_loop_check_removes_planted_inconsistent_matches_exactly(
    ) -> Result<(), crate::image::ImageError> {
        // A scene moving by (2, 1) with d1 = 5, d2 = 6 everywhere; the stereo field at t+1
        // says -6 everywhere. Planted: d2 values that disagree with it by 3 px.
        let (w, h) = (30, 20);
        let mut field = Image::from_fn(w, h, 4, |_, _, c| [5.0, 6.0, 2.0, 1.0][c])?;
        let stereo_next = Image::from_fn(w, h, 2, |_, _, c| if c == 0 { -6.0 } else { 0.0 })?;
        let planted = [(3, 3), (10, 7), (20, 12), (25, 2)];
        for &(x, y) in &planted {
            field.pixel_mut(x, y)[1] = 9.0;
        }
        let out = loop_check(&field, &stereo_next, 1.5);
        for y in 0..h {
            for x in 0..w {
                // Pixels whose flow leaves the image cannot close the loop either.
                let lands = x + 2 < w && y + 1 < h;
                let keep = lands && !planted.contains(&(x, y));
                assert_eq!(out.pixel(x, y)[0].is_finite(), keep, "({x}, {y})");
            }
        }
        Ok(())
    }

    #[test]
    fn compose_reads_the_three_fields() -> Result<(), Box<dyn std::error::Error>> {
        let a = Image::from_fn(4, 4, 2, |_, _, c| if c == 0 { -7.0 } else { 0.0 })?;
        let b = Image::from_fn(4, 4, 2, |_, _, c| if c == 0 { 3.0 } else { 1.0 })?;
        let c = Image::from_fn(4, 4, 2, |_, _, c| if c == 0 { -5.0 } else { 1.0 })?;
        let f = compose(&a, &b, &c)?;
        assert_eq!(f.pixel(1, 2), &[7.0, 8.0, 3.0, 1.0]);
        // A negative disparity (a match on the wrong side) is no estimate.
        let a = Image::from_fn(4, 4, 2, |_, _, c| if c == 0 { 2.0 } else { 0.0 })?;
        assert!(compose(&a, &b, &c)?.pixel(0, 0)[0].is_nan());
        Ok(())
    }

    #[test]
    fn interpolation_reproduces_a_planar_field() -> Result<(), Box<dyn std::error::Error>> {
        // Every channel affine in x and y (a slanted plane moving rigidly), a fifth of the
        // pixels known: the interpolation gives it back everywhere.
        let (w, h) = (60, 40);
        let truth = |x: usize, y: usize, c: usize| {
            let (x, y) = (x as f32, y as f32);
            match c {
                0 => 10.0 + 0.05 * x + 0.02 * y,
                1 => 11.0 + 0.05 * x + 0.03 * y,
                2 => 2.0 + 0.01 * x,
                _ => -1.0 + 0.02 * y,
            }
        };
        let sparse = Image::from_fn(w, h, 4, |x, y, c| {
            if (x * 7 + y * 3) % 5 == 0 {
                truth(x, y, c)
            } else {
                f32::NAN
            }
        })?;
        let left = crate::imgproc::octave_texture(w, h, 3);
        let (dense, n) = interpolate(&sparse, &left, &SffConfig::default())?;
        assert!(n > 200, "{n} seeds");
        let mut worst = 0.0f32;
        for y in 0..h {
            for x in 0..w {
                for c in 0..4 {
                    worst = worst.max((dense.get(x, y, c) - truth(x, y, c)).abs());
                }
            }
        }
        assert!(worst < 0.05, "largest error {worst}");
        Ok(())
    }
}
