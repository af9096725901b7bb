//! ELAS (Geiger, Roser & Urtasun, ACCV 2010; after libelas, step by step): robust support
//! points on a grid (libelas' 4-corner window, texture test, uniqueness and left-right checks,
//! in-place consistency and redundancy filtering, corner points), their Delaunay triangulation
//! as a piecewise-planar disparity prior, dense matching under the generative model
//! (descriptor cost weighted by `beta`, prior `gamma + exp(-(d-mu)²/2σ²)` within the plane
//! radius on planes that are not too slanted, plus the disparities of nearby support points),
//! left-right consistency, speckle removal, gap interpolation with border extrapolation and
//! libelas' median / adaptive-mean filters. Its texture tests read the images' libelas texture
//! ([`crate::descriptor::sobel::texture`]) whatever descriptor gives the costs.
//!
//! Any descriptor works. The ELAS Sobel descriptor's L1 costs are used as they are, as in
//! libelas, whose `beta` is tuned for them; every other descriptor's distances are scaled so
//! that the 95th percentile of costs between random pixel pairs is [`NATIVE_P95`], where the
//! Sobel costs lie (the median of that percentile over 11 KITTI and Middlebury training scenes
//! is 736, range 586–835: `cargo run --release -p sdc-engine --example matcher_sweep`).

use crate::descriptor::FeatureMap;
use crate::image::{Image, Mask};
use crate::imgproc::Rng;

use super::MatchError;

/// ELAS parameters (libelas names; defaults = [`ElasConfig::middlebury`]).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ElasConfig {
    /// Smallest disparity searched.
    pub disp_min: usize,
    /// Largest disparity searched.
    pub disp_max: usize,
    /// A support point's best cost must be below this fraction of its second best.
    pub support_threshold: f32,
    /// Least [`texture`](crate::descriptor::sobel::texture) a support-point candidate needs (in the image it is matched from).
    #[serde(default = "default_support_texture")]
    pub support_texture: f32,
    /// Grid step (pixels) of the support-point candidates.
    pub candidate_stepsize: usize,
    /// Half-size of the window checked for consistent support points.
    pub incon_window_size: usize,
    /// Largest disparity difference of a consistent neighbour.
    pub incon_threshold: f32,
    /// Consistent neighbours a support point needs to be kept.
    pub incon_min_support: usize,
    /// Add support points at the image corners (extrapolated from the nearest one).
    pub add_corners: bool,
    /// Cell size (pixels) of the grid of candidate disparities.
    pub grid_size: usize,
    /// Weight of the descriptor cost in the energy.
    pub beta: f32,
    /// Uniform part of the prior.
    pub gamma: f32,
    /// Width of the Gaussian part of the prior (disparities).
    pub sigma: f32,
    /// Disparities around the plane searched for every pixel.
    pub sradius: f32,
    /// Least [`texture`](crate::descriptor::sobel::texture) a pixel needs to be matched densely (0: every pixel is matched).
    #[serde(default)]
    pub match_texture: f32,
    /// Largest left-right disparity difference kept.
    pub lr_threshold: f32,
    /// Disparity difference within a speckle segment.
    pub speckle_sim_threshold: f32,
    /// Segments smaller than this (pixels) are removed.
    pub speckle_size: usize,
    /// Gaps up to this width are interpolated (row- then column-wise).
    pub ipol_gap_width: usize,
    /// libelas' median filter of the result: 7 taps along rows, then along columns.
    pub filter_median: bool,
    /// Adaptive (edge-preserving) mean filter of the result.
    pub filter_adaptive_mean: bool,
    /// Not in libelas; a research option, 0 (off) in every preset. When positive, dense
    /// matching multiplies a pixel's costs by `min(1, texture / cost_texture_gate)` of its
    /// [`texture`](crate::descriptor::sobel::texture), so that any descriptor's costs fade where
    /// libelas' own Sobel costs are flat and the plane prior decides there
    /// (`engine/examples/elas_gate.rs`).
    #[serde(default)]
    pub cost_texture_gate: f32,
    /// Not in libelas as a parameter; 0 (off) in every preset. libelas matches no pixel, and
    /// takes no match, within its descriptor's window of the left or right border (`window_size`
    /// 2 in dense matching, 3 + the step for support points), where the descriptor would read
    /// past the image. When positive, the same rule with a descriptor's own half support of
    /// `descriptor_margin` pixels (SDC: 40 of its 81-px receptive field): dense matching skips
    /// pixels and matches within it, support candidates need it plus the step, and the gaps are
    /// left to the interpolation (`engine/examples/elas_gate.rs`).
    #[serde(default)]
    pub descriptor_margin: usize,
}

impl ElasConfig {
    /// libelas' MIDDLEBURY setting (the paper's): dense output with interpolation.
    pub fn middlebury() -> Self {
        Self {
            disp_min: 0,
            disp_max: 255,
            support_threshold: 0.95,
            support_texture: 10.0,
            candidate_stepsize: 5,
            incon_window_size: 5,
            incon_threshold: 5.0,
            incon_min_support: 5,
            add_corners: true,
            grid_size: 20,
            beta: 0.02,
            gamma: 5.0,
            sigma: 1.0,
            sradius: 3.0,
            match_texture: 0.0,
            lr_threshold: 2.0,
            speckle_sim_threshold: 1.0,
            speckle_size: 200,
            ipol_gap_width: 5000,
            filter_median: true,
            filter_adaptive_mean: false,
            cost_texture_gate: 0.0,
            descriptor_margin: 0,
        }
    }

    /// libelas' ROBOTICS setting: fewer, safer matches, small gaps only.
    pub fn robotics() -> Self {
        Self {
            support_threshold: 0.85,
            add_corners: false,
            gamma: 3.0,
            sradius: 2.0,
            match_texture: 1.0,
            ipol_gap_width: 3,
            filter_median: false,
            filter_adaptive_mean: true,
            ..Self::middlebury()
        }
    }

    /// Presets by name: `middlebury`, `robotics`.
    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "middlebury" => Some(Self::middlebury()),
            "robotics" => Some(Self::robotics()),
            _ => None,
        }
    }
}

fn default_support_texture() -> f32 {
    ElasConfig::middlebury().support_texture
}

impl Default for ElasConfig {
    fn default() -> Self {
        Self::middlebury()
    }
}

/// A support point: pixel `(x, y)` of the left image with disparity `d`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SupportPoint {
    pub x: f32,
    pub y: f32,
    pub d: f32,
}

/// What ELAS produced, with its intermediate results for inspection.
#[derive(Debug, Clone)]
pub struct ElasOutput {
    /// Left disparity (NaN = none).
    pub disparity: Image<f32>,
    pub support: Vec<SupportPoint>,
    /// Vertex indices into `support`, three per triangle.
    pub triangles: Vec<[usize; 3]>,
    /// Set when the image had too little texture for the support-point prior and ELAS fell
    /// back (no plane prior; support-point and grid candidates only).
    pub fallback: Option<String>,
}

struct Costs<'a> {
    left: &'a FeatureMap,
    right: &'a FeatureMap,
    scale: f32,
    /// [`texture`](crate::descriptor::sobel::texture) of the left and right image, when known.
    texture: Option<[&'a Image<f32>; 2]>,
    /// [`ElasConfig::descriptor_margin`]: no cost within this many pixels of the left or right
    /// border, of the pixel or of its match (0: every pixel).
    margin: usize,
}

impl Costs<'_> {
    /// Whether pixel `(x, y)` of the left (or right) image has at least `least` texture;
    /// always true when the texture is unknown.
    #[inline]
    fn textured(&self, x: usize, y: usize, from_right: bool, least: f32) -> bool {
        self.texture_at(x, y, from_right).is_none_or(|t| t >= least)
    }

    /// The texture of left (or right) `(x, y)`, when known.
    #[inline]
    fn texture_at(&self, x: usize, y: usize, from_right: bool) -> Option<f32> {
        self.texture
            .map(|t| t[usize::from(from_right)].get(x, y, 0))
    }

    /// Cost of left `(x, y)` at disparity `d` (left→right), or of right `(x, y)` (right→left).
    #[inline]
    fn at(&self, x: usize, y: usize, d: usize, from_right: bool) -> Option<f32> {
        if self.margin > 0 {
            let w = self.left.width();
            let inside = |p: usize| p >= self.margin && p.saturating_add(self.margin) < w;
            let other = if from_right {
                x.checked_add(d)
            } else {
                x.checked_sub(d)
            };
            if !inside(x) || !other.is_some_and(inside) {
                return None;
            }
        }
        if from_right {
            let xl = x + d;
            (xl < self.left.width())
                .then(|| self.right.distance_to((x, y), self.left, (xl, y)) * self.scale)
        } else {
            (d <= x).then(|| self.left.distance_to((x, y), self.right, (x - d, y)) * self.scale)
        }
    }
}

/// The 95th percentile of libelas' Sobel costs between random pixel pairs, the range every
/// other descriptor is scaled into.
pub const NATIVE_P95: f32 = 750.0;

fn cost_scale(left: &FeatureMap, right: &FeatureMap) -> f32 {
    if left.native_elas_costs && right.native_elas_costs {
        return 1.0;
    }
    let mut rng = Rng::new(0xE1A5);
    let (w, h) = (left.width(), left.height());
    let mut v: Vec<f32> = (0..2000)
        .map(|_| {
            left.distance_to(
                (rng.below(w), rng.below(h)),
                right,
                (rng.below(w), rng.below(h)),
            )
        })
        .filter(|c| c.is_finite())
        .collect();
    if v.is_empty() {
        return 1.0;
    }
    v.sort_by(f32::total_cmp);
    let p95 = v[(v.len() - 1) * 95 / 100];
    if p95 > 0.0 {
        NATIVE_P95 / p95
    } else {
        1.0
    }
}

/// libelas' support-point window: the costs of the four pixels at `(±STEP, ±STEP)` are summed.
const SUPPORT_STEP: usize = 2;
/// libelas' margin of a support-point candidate (`window_size + u_step`).
const SUPPORT_BORDER: usize = 3 + SUPPORT_STEP;

/// Best disparity of one support-point candidate if it is unique enough (`best < threshold *
/// second`), as libelas' `computeMatchingDisparity`: the pixel needs `support_texture`, a
/// margin of [`SUPPORT_BORDER`] and at least 10 disparities; the cost of a disparity is the sum
/// of the descriptor costs at the four corners `(±2, ±2)` around it.
fn unique_match(
    c: &Costs<'_>,
    x: usize,
    y: usize,
    cfg: &ElasConfig,
    from_right: bool,
) -> Option<usize> {
    let (w, h) = (c.left.width(), c.left.height());
    // The rows of a rectified pair are cut alike in both views: the descriptor margin widens
    // the left and right borders only.
    let (b, by) = (SUPPORT_BORDER.max(c.margin + SUPPORT_STEP), SUPPORT_BORDER);
    if x < b || y < by || x + b + 1 > w || y + by + 1 > h {
        return None;
    }
    // As libelas: "we require at least some texture".
    if !c.textured(x, y, from_right, cfg.support_texture) {
        return None;
    }
    let room = if from_right { w - x - b - 1 } else { x - b };
    let hi = cfg.disp_max.min(room);
    if hi < cfg.disp_min + 10 {
        return None;
    }
    let s = SUPPORT_STEP;
    let corners = [
        (x - s, y - s),
        (x + s, y - s),
        (x - s, y + s),
        (x + s, y + s),
    ];
    let (mut best, mut second, mut arg) = (f32::INFINITY, f32::INFINITY, None);
    for d in cfg.disp_min..=hi {
        let mut v = 0.0;
        for &(u, t) in &corners {
            v += c.at(u, t, d, from_right)?;
        }
        if v < best {
            second = best;
            best = v;
            arg = Some(d);
        } else if v < second {
            second = v;
        }
    }
    // As libelas: the runner-up is any other disparity (adjacent ones included).
    (best < cfg.support_threshold * second)
        .then_some(arg)
        .flatten()
}

/// Support points: unique matches on the candidate grid that survive the left-right check and
/// have enough consistent neighbours.
pub fn support_points(
    left: &FeatureMap,
    right: &FeatureMap,
    texture: Option<[&Image<f32>; 2]>,
    cfg: &ElasConfig,
) -> Vec<SupportPoint> {
    use rayon::prelude::*;
    let c = Costs {
        left,
        right,
        scale: 1.0,
        texture,
        margin: cfg.descriptor_margin,
    };
    let (w, h) = (left.width(), left.height());
    let step = cfg.candidate_stepsize.max(1);
    let rows: Vec<usize> = (step..h.saturating_sub(step)).step_by(step).collect();
    let grid: Vec<(usize, usize, f32)> = rows
        .par_iter()
        .flat_map_iter(|&y| {
            let c = &c;
            (step..w.saturating_sub(step))
                .step_by(step)
                .filter_map(move |x| {
                    let d = unique_match(c, x, y, cfg, false)?;
                    let back = unique_match(c, x - d, y, cfg, true)?;
                    ((d as f32 - back as f32).abs() <= cfg.lr_threshold).then_some((x, y, d as f32))
                })
        })
        .collect();
    // The candidate grid, as libelas' `D_can` (NaN = no candidate).
    let (gw, gh) = (w / step + 1, h / step + 1);
    let mut cell = vec![f32::NAN; gw * gh];
    for &(x, y, d) in &grid {
        cell[(y / step) * gw + x / step] = d;
    }
    remove_inconsistent(&mut cell, gw, gh, cfg);
    // Support points on straight lines are redundant (libelas: 5 cells, 1 disparity).
    remove_redundant(&mut cell, gw, gh, true);
    remove_redundant(&mut cell, gw, gh, false);
    let mut out = Vec::new();
    for u in 0..gw {
        for v in 0..gh {
            let d = cell[v * gw + u];
            if d.is_finite() {
                out.push(SupportPoint {
                    x: (u * step) as f32,
                    y: (v * step) as f32,
                    d,
                });
            }
        }
    }
    out
}

/// libelas' `removeInconsistentSupportPoints`, in place and in its order (columns outer): a
/// candidate needs `incon_min_support` candidates (itself included) within the window whose
/// disparity differs by at most `incon_threshold`.
fn remove_inconsistent(cell: &mut [f32], gw: usize, gh: usize, cfg: &ElasConfig) {
    let r = cfg.incon_window_size;
    for u in 0..gw {
        for v in 0..gh {
            let d = cell[v * gw + u];
            if !d.is_finite() {
                continue;
            }
            let mut n = 0;
            for u2 in u.saturating_sub(r)..(u + r + 1).min(gw) {
                for v2 in v.saturating_sub(r)..(v + r + 1).min(gh) {
                    let e = cell[v2 * gw + u2];
                    if e.is_finite() && (e - d).abs() <= cfg.incon_threshold {
                        n += 1;
                    }
                }
            }
            if n < cfg.incon_min_support {
                cell[v * gw + u] = f32::NAN;
            }
        }
    }
}

/// libelas' `removeRedundantSupportPoints` (5 cells, 1 disparity), in place: a candidate with a
/// candidate of nearly its disparity within 5 cells on both sides (above and below, or left and
/// right) adds nothing to the triangulation and is removed.
fn remove_redundant(cell: &mut [f32], gw: usize, gh: usize, vertical: bool) {
    const MAX_DIST: isize = 5;
    const THRESHOLD: f32 = 1.0;
    for u in 0..gw {
        for v in 0..gh {
            let d = cell[v * gw + u];
            if !d.is_finite() {
                continue;
            }
            let supported = |dir: isize| {
                (1..=MAX_DIST).any(|j| {
                    let (u2, v2) = if vertical {
                        (u as isize, v as isize + dir * j)
                    } else {
                        (u as isize + dir * j, v as isize)
                    };
                    if u2 < 0 || v2 < 0 || u2 as usize >= gw || v2 as usize >= gh {
                        return false;
                    }
                    let e = cell[v2 as usize * gw + u2 as usize];
                    e.is_finite() && (e - d).abs() <= THRESHOLD
                })
            };
            if supported(-1) && supported(1) {
                cell[v * gw + u] = f32::NAN;
            }
        }
    }
}

/// Adds the four image corners with the disparity of the nearest support point, and, as
/// libelas, the two right corners moved right by their disparity, so that the right image's
/// triangulation (at `x - d`) reaches its right border too.
fn add_corners(support: &mut Vec<SupportPoint>, w: usize, h: usize) {
    if support.is_empty() {
        return;
    }
    let corners = [
        (0.0, 0.0),
        ((w - 1) as f32, 0.0),
        (0.0, (h - 1) as f32),
        ((w - 1) as f32, (h - 1) as f32),
    ];
    for (x, y) in corners {
        let near = support
            .iter()
            .min_by(|a, b| {
                let da = (a.x - x).powi(2) + (a.y - y).powi(2);
                let db = (b.x - x).powi(2) + (b.y - y).powi(2);
                da.total_cmp(&db)
            })
            .map_or(0.0, |p| p.d);
        support.push(SupportPoint { x, y, d: near });
    }
    let n = support.len();
    for i in [n - 3, n - 1] {
        let p = support[i];
        support.push(SupportPoint { x: p.x + p.d, ..p });
    }
}

/// Delaunay triangles of the support points (vertex indices).
pub fn triangulate(support: &[SupportPoint]) -> Vec<[usize; 3]> {
    let pts: Vec<delaunator::Point> = support
        .iter()
        .map(|p| delaunator::Point {
            x: f64::from(p.x),
            y: f64::from(p.y),
        })
        .collect();
    let t = delaunator::triangulate(&pts);
    t.triangles
        .chunks_exact(3)
        .map(|c| [c[0], c[1], c[2]])
        .collect()
}

/// The plane `d = a x + b y + c` through a triangle's vertices (`None` if degenerate).
fn plane(p: [SupportPoint; 3]) -> Option<[f32; 3]> {
    let (x1, y1, x2, y2) = (
        p[1].x - p[0].x,
        p[1].y - p[0].y,
        p[2].x - p[0].x,
        p[2].y - p[0].y,
    );
    let det = x1 * y2 - x2 * y1;
    if det.abs() < 1e-6 {
        return None;
    }
    let (d1, d2) = (p[1].d - p[0].d, p[2].d - p[0].d);
    let a = (d1 * y2 - d2 * y1) / det;
    let b = (x1 * d2 - x2 * d1) / det;
    Some([a, b, p[0].d - a * p[0].x - b * p[0].y])
}

/// The plane prior of every pixel: its triangle's plane.
#[derive(Debug, Clone)]
pub struct PlanePrior {
    /// The plane's disparity (NaN outside every triangle).
    pub disparity: Image<f32>,
    /// Whether the plane is flat enough for its Gaussian prior: libelas' `|a| < 0.7` for the
    /// x-slope in this view and in the other one. Pixels of steeper planes still search around
    /// the plane, with the cost alone.
    pub flat: Mask,
}

/// libelas' slope limit of a plane that gets the Gaussian prior.
const MAX_PLANE_SLOPE: f32 = 0.7;

/// Per-pixel plane prior of the left image (or, `from_right`, of the right one, whose support
/// points and triangles are given in right-image coordinates).
pub fn plane_prior(
    support: &[SupportPoint],
    triangles: &[[usize; 3]],
    w: usize,
    h: usize,
    from_right: bool,
) -> PlanePrior {
    let mut mu = vec![f32::NAN; w * h];
    let mut flat = vec![false; w * h];
    for t in triangles {
        let p = [support[t[0]], support[t[1]], support[t[2]]];
        let Some([a, b, c]) = plane(p) else { continue };
        // The x-slope of the same plane in the other view: x_r = x - d (left) or x = x_r + d.
        let other = if from_right {
            a / (1.0 + a)
        } else {
            a / (1.0 - a)
        };
        let is_flat = a.abs() < MAX_PLANE_SLOPE && other.abs() < MAX_PLANE_SLOPE;
        let (x0, x1) = (
            p.iter().map(|q| q.x).fold(f32::INFINITY, f32::min),
            p.iter().map(|q| q.x).fold(f32::NEG_INFINITY, f32::max),
        );
        let (y0, y1) = (
            p.iter().map(|q| q.y).fold(f32::INFINITY, f32::min),
            p.iter().map(|q| q.y).fold(f32::NEG_INFINITY, f32::max),
        );
        let edge = |a: SupportPoint, b: SupportPoint, x: f32, y: f32| {
            (b.x - a.x) * (y - a.y) - (b.y - a.y) * (x - a.x)
        };
        let area = edge(p[0], p[1], p[2].x, p[2].y);
        for y in (y0.max(0.0).ceil() as usize)..=(y1.min((h - 1) as f32).floor() as usize) {
            for x in (x0.max(0.0).ceil() as usize)..=(x1.min((w - 1) as f32).floor() as usize) {
                let (xf, yf) = (x as f32, y as f32);
                let e = [
                    edge(p[0], p[1], xf, yf),
                    edge(p[1], p[2], xf, yf),
                    edge(p[2], p[0], xf, yf),
                ];
                let inside = e.iter().all(|v| v * area >= -1e-3 * area.abs());
                if inside {
                    mu[y * w + x] = a * xf + b * yf + c;
                    flat[y * w + x] = is_flat;
                }
            }
        }
    }
    PlanePrior {
        disparity: Image::from_vec(w, h, 1, mu).expect("w * h values"),
        flat: Image::from_vec(w, h, 1, flat).expect("w * h values"),
    }
}

/// Candidate disparities per grid cell: support-point disparities (±1) in the cell and its
/// 8 neighbours.
fn candidate_grid(
    support: &[SupportPoint],
    w: usize,
    h: usize,
    cfg: &ElasConfig,
) -> (usize, Vec<Vec<usize>>) {
    let g = cfg.grid_size.max(1);
    let (gw, gh) = (w.div_ceil(g), h.div_ceil(g));
    let mut sets = vec![std::collections::BTreeSet::new(); gw * gh];
    for p in support {
        // As libelas: a point outside the image (the right image's extra corners) adds nothing.
        let (cx, cy) = ((p.x / g as f32).floor(), (p.y / g as f32).floor());
        if cx < 0.0 || cy < 0.0 || cx >= gw as f32 || cy >= gh as f32 {
            continue;
        }
        let (cx, cy) = (cx as isize, cy as isize);
        for dy in -1..=1 {
            for dx in -1..=1 {
                let (u, v) = (cx + dx, cy + dy);
                if u < 0 || v < 0 || u as usize >= gw || v as usize >= gh {
                    continue;
                }
                let d = p.d.round() as isize;
                for dd in d - 1..=d + 1 {
                    if dd >= cfg.disp_min as isize && dd <= cfg.disp_max as isize {
                        sets[v as usize * gw + u as usize].insert(dd as usize);
                    }
                }
            }
        }
    }
    (
        gw,
        sets.into_iter().map(|s| s.into_iter().collect()).collect(),
    )
}

/// Dense matching of one image under the prior (`from_right`: the right image's disparities),
/// as libelas' `findMatch`: the grid's candidate disparities with their cost alone, and those
/// within the plane radius (`max(ceil(sigma * sradius), 2)`) of the plane's (truncated)
/// disparity with the prior `(ln gamma - ln(gamma + exp(-delta² / 2 sigma²))) / beta` added to the
/// cost, on flat enough planes. Pixels outside every triangle stay unmatched unless
/// `match_outside` (the fallback without a plane prior).
fn dense(
    c: &Costs<'_>,
    prior: &PlanePrior,
    grid: &(usize, Vec<Vec<usize>>),
    cfg: &ElasConfig,
    from_right: bool,
    match_outside: bool,
) -> Image<f32> {
    use rayon::prelude::*;
    let mu = &prior.disparity;
    let (w, h) = mu.size();
    let g = cfg.grid_size.max(1);
    let radius = (cfg.sigma * cfg.sradius).ceil().max(2.0) as usize;
    let two_s2 = 2.0 * cfg.sigma * cfg.sigma;
    let (gamma, beta) = (cfg.gamma.max(1e-6), cfg.beta.max(1e-9));
    let bonus: Vec<f32> = (0..=radius)
        .map(|delta| {
            let d2 = (delta * delta) as f32;
            (gamma.ln() - (gamma + (-d2 / two_s2).exp()).ln()) / beta
        })
        .collect();
    let mut out = vec![f32::NAN; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        for (x, o) in row.iter_mut().enumerate() {
            if cfg.match_texture > 0.0 && !c.textured(x, y, from_right, cfg.match_texture) {
                continue;
            }
            let m = mu.get(x, y, 0);
            if !m.is_finite() && !match_outside {
                continue;
            }
            // The plane's disparity range (empty without a plane).
            let (lo, hi) = if m.is_finite() {
                let dp = m.max(0.0) as usize;
                (
                    dp.saturating_sub(radius).max(cfg.disp_min),
                    (dp + radius).min(cfg.disp_max),
                )
            } else {
                (1, 0)
            };
            let mut best = (f32::INFINITY, f32::NAN);
            let gate = match c.texture_at(x, y, from_right) {
                Some(t) if cfg.cost_texture_gate > 0.0 => (t / cfg.cost_texture_gate).min(1.0),
                _ => 1.0,
            };
            let mut consider = |d: usize, extra: f32| {
                if let Some(cost) = c.at(x, y, d, from_right) {
                    let e = cost * gate + extra;
                    if e < best.0 {
                        best = (e, d as f32);
                    }
                }
            };
            for &d in &grid.1[(y / g) * grid.0 + x / g] {
                if d < lo || d > hi {
                    consider(d, 0.0);
                }
            }
            let flat = prior.flat.get(x, y, 0);
            for d in lo..=hi {
                let delta = d.abs_diff(m.max(0.0) as usize);
                consider(d, if flat { bonus[delta.min(radius)] } else { 0.0 });
            }
            *o = best.1;
        }
    });
    Image::from_vec(w, h, 1, out).expect("w * h values")
}

fn left_right(left: &mut Image<f32>, right: &Image<f32>, threshold: f32) {
    let w = left.width();
    for y in 0..left.height() {
        for x in 0..w {
            let d = left.get(x, y, 0);
            if !d.is_finite() {
                continue;
            }
            let xr = x as f32 - d;
            let ok = xr >= 0.0 && {
                // As libelas: the right pixel is the truncated `x - d`.
                let r = right.get((xr as usize).min(w - 1), y, 0);
                r.is_finite() && (r - d).abs() <= threshold
            };
            if !ok {
                left.set(x, y, 0, f32::NAN);
            }
        }
    }
}

/// Fills gaps up to `max_gap` along rows, then columns: with the mean of both ends when they
/// agree within 3 px, else with the smaller (background) one, as libelas. With `extrapolate`
/// (libelas does it with `add_corners`, for a full-size map), each row's first and last valid
/// disparity are also copied up to `max_gap` pixels towards the image border.
pub fn interpolate_gaps(img: &mut Image<f32>, max_gap: usize, extrapolate: bool) {
    let (w, h) = img.size();
    let fill = |line: &mut [f32]| {
        let n = line.len();
        let mut i = 0;
        while i < n {
            if line[i].is_finite() {
                i += 1;
                continue;
            }
            let start = i;
            while i < n && !line[i].is_finite() {
                i += 1;
            }
            if start == 0 || i == n || i - start > max_gap {
                continue;
            }
            let (a, b) = (line[start - 1], line[i]);
            let v = if (a - b).abs() < 3.0 {
                (a + b) / 2.0
            } else {
                a.min(b)
            };
            line[start..i].iter_mut().for_each(|p| *p = v);
        }
    };
    for y in 0..h {
        let row = &mut img.as_mut_slice()[y * w..(y + 1) * w];
        fill(row);
        if extrapolate {
            if let Some(first) = row.iter().position(|v| v.is_finite()) {
                let v = row[first];
                row[first.saturating_sub(max_gap)..first].fill(v);
            }
            if let Some(last) = row.iter().rposition(|v| v.is_finite()) {
                let v = row[last];
                let end = (last + max_gap).min(w - 1);
                row[last..=end].fill(v);
            }
        }
    }
    let mut col = vec![0f32; h];
    for x in 0..w {
        for (y, c) in col.iter_mut().enumerate() {
            *c = img.get(x, y, 0);
        }
        fill(&mut col);
        for (y, c) in col.iter().enumerate() {
            img.set(x, y, 0, *c);
        }
    }
}

/// libelas' `median`: on every valid pixel at least 3 px from the border, the median of 7 along
/// its row, then of 7 along its column of that result. Invalid neighbours take part as the
/// lowest values (libelas' -10). Unlike libelas, whose intermediate map is zero within 3 px of
/// the border, the column pass there reads the unfiltered disparities.
pub fn separable_median(img: &Image<f32>) -> Image<f32> {
    const R: usize = 3;
    let (w, h) = img.size();
    if w <= 2 * R || h <= 2 * R {
        return img.clone();
    }
    let key = |v: f32| if v.is_finite() { v } else { f32::NEG_INFINITY };
    let median = |vals: &mut [f32; 2 * R + 1]| {
        vals.sort_unstable_by(f32::total_cmp);
        let m = vals[R];
        if m.is_finite() {
            m
        } else {
            f32::NAN
        }
    };
    let mut rows = img.clone();
    let mut vals = [0f32; 2 * R + 1];
    for y in R..h - R {
        for x in R..w - R {
            if img.get(x, y, 0).is_finite() {
                for (i, v) in vals.iter_mut().enumerate() {
                    *v = key(img.get(x + i - R, y, 0));
                }
                rows.set(x, y, 0, median(&mut vals));
            }
        }
    }
    let mut out = img.clone();
    for y in R..h - R {
        for x in R..w - R {
            if img.get(x, y, 0).is_finite() {
                for (i, v) in vals.iter_mut().enumerate() {
                    *v = key(rows.get(x, y + i - R, 0));
                }
                out.set(x, y, 0, median(&mut vals));
            }
        }
    }
    out
}

/// libelas' `adaptiveMean` (full resolution), an approximate bilateral filter: along rows, then
/// along columns of that result, each valid pixel becomes the mean of the 8 values at offsets
/// -4..=3 weighted by `max(0, 4 - |d - d_centre|)` (invalid ones weigh nothing); rows and
/// columns within 3 px of the border are left as they are (libelas leaves them unset).
pub fn adaptive_mean(img: &Image<f32>) -> Image<f32> {
    const BORDER: usize = 3;
    let (w, h) = img.size();
    if w < 8 || h < 8 {
        return img.clone();
    }
    let pass = |src: &Image<f32>, along_rows: bool| {
        let mut out = src.clone();
        let (n, m) = if along_rows { (w, h) } else { (h, w) };
        // `i` runs along the filtered direction, `j` across it.
        for j in BORDER..m - BORDER {
            for i in 4..n - BORDER {
                let at = |k: usize| {
                    if along_rows {
                        src.get(k, j, 0)
                    } else {
                        src.get(j, k, 0)
                    }
                };
                let c = at(i);
                if !c.is_finite() {
                    continue;
                }
                let (mut sum, mut weight) = (0.0f32, 0.0f32);
                for k in i - 4..i + 4 {
                    let v = at(k);
                    if v.is_finite() {
                        let wt = (4.0 - (v - c).abs()).max(0.0);
                        sum += v * wt;
                        weight += wt;
                    }
                }
                if weight > 0.0 {
                    let (x, y) = if along_rows { (i, j) } else { (j, i) };
                    out.set(x, y, 0, sum / weight);
                }
            }
        }
        out
    };
    pass(&pass(img, true), false)
}

/// libelas' [`texture`](crate::descriptor::sobel::texture), read off a map of the ELAS Sobel descriptor itself.
fn native_texture(map: &FeatureMap) -> Option<Image<f32>> {
    let crate::descriptor::Features::Float(f) = &map.features else {
        return None;
    };
    if !map.native_elas_costs {
        return None;
    }
    Some(
        Image::from_fn(f.width(), f.height(), 1, |x, y, _| {
            f.pixel(x, y).iter().map(|b| (b - 128.0).abs()).sum()
        })
        .expect("same size"),
    )
}

/// ELAS on two feature maps of the same descriptor (`x_right = x_left - d`). The texture tests
/// use the maps' own texture when they are ELAS Sobel maps; for any other descriptor they are
/// skipped: give the images' [`texture`](crate::descriptor::sobel::texture) to [`elas_stereo_textured`] to keep them.
pub fn elas_stereo(
    left: &FeatureMap,
    right: &FeatureMap,
    config: &ElasConfig,
) -> Result<ElasOutput, MatchError> {
    let own = native_texture(left).zip(native_texture(right));
    let texture = own.as_ref().map(|(l, r)| [l, r]);
    elas_stereo_textured(left, right, texture, config)
}

/// ELAS with the [`texture`](crate::descriptor::sobel::texture) of the left and right image for its texture tests (`None`: no
/// test), as libelas, whose tests read the ELAS Sobel descriptor of the images.
pub fn elas_stereo_textured(
    left: &FeatureMap,
    right: &FeatureMap,
    texture: Option<[&Image<f32>; 2]>,
    config: &ElasConfig,
) -> Result<ElasOutput, MatchError> {
    left.check_compatible(right)?;
    if let Some(t) = texture {
        if t.iter().any(|t| t.size() != (left.width(), left.height())) {
            return Err(MatchError::InvalidParameter {
                name: "texture",
                message: format!(
                    "texture maps of {:?} and {:?} for {}x{} feature maps",
                    t[0].size(),
                    t[1].size(),
                    left.width(),
                    left.height()
                ),
            });
        }
    }
    let (w, h) = (left.width(), left.height());
    if config.disp_max >= w {
        // The same rule as WTA and SGM: no silent clamping, the range asked for is the range run.
        return Err(MatchError::InvalidParameter {
            name: "max_disp",
            message: format!("{} must be below the image width {w}", config.disp_max),
        });
    }
    if config.disp_max < config.disp_min || w < 2 || h < 2 {
        return Err(MatchError::InvalidParameter {
            name: "disp_max",
            message: format!(
                "range {}..={} on a {w}x{h} image",
                config.disp_min, config.disp_max
            ),
        });
    }
    let cfg = *config;
    let c = Costs {
        left,
        right,
        scale: cost_scale(left, right),
        texture,
        margin: cfg.descriptor_margin,
    };
    let mut support = support_points(left, right, texture, &cfg);
    let mut fallback = None;
    if support.len() < 3 {
        fallback = Some(format!(
            "only {} support point(s): too little texture for the plane prior; matched with the uniform prior over the full range",
            support.len()
        ));
    }
    if cfg.add_corners {
        add_corners(&mut support, w, h);
    }
    let triangles = if support.len() >= 3 && fallback.is_none() {
        triangulate(&support)
    } else {
        Vec::new()
    };
    let mu_l = plane_prior(&support, &triangles, w, h, false);
    // The right image's prior: the same support points seen from the right (x - d).
    let support_r: Vec<SupportPoint> = support
        .iter()
        .map(|p| SupportPoint { x: p.x - p.d, ..*p })
        .collect();
    let tri_r = if triangles.is_empty() {
        Vec::new()
    } else {
        triangulate(&support_r)
    };
    let mu_r = plane_prior(&support_r, &tri_r, w, h, true);
    let full: Vec<usize> = (cfg.disp_min..=cfg.disp_max).collect();
    let (grid_l, grid_r) = if fallback.is_some() {
        let g = cfg.grid_size.max(1);
        let n = w.div_ceil(g) * h.div_ceil(g);
        (
            (w.div_ceil(g), vec![full.clone(); n]),
            (w.div_ceil(g), vec![full; n]),
        )
    } else {
        (
            candidate_grid(&support, w, h, &cfg),
            candidate_grid(&support_r, w, h, &cfg),
        )
    };
    let outside = fallback.is_some();
    let mut dl = dense(&c, &mu_l, &grid_l, &cfg, false, outside);
    let dr = dense(&c, &mu_r, &grid_r, &cfg, true, outside);
    left_right(&mut dl, &dr, cfg.lr_threshold);
    super::remove_speckles(&mut dl, cfg.speckle_sim_threshold, cfg.speckle_size);
    interpolate_gaps(&mut dl, cfg.ipol_gap_width, cfg.add_corners);
    if cfg.filter_adaptive_mean {
        dl = adaptive_mean(&dl);
    }
    if cfg.filter_median {
        dl = separable_median(&dl);
    }
    Ok(ElasOutput {
        disparity: dl,
        support,
        triangles,
        fallback,
    })
}

#[cfg(test)]
mod tests;
