//! Semi-global matching (Hirschmüller, PAMI 2008) on the costs of any descriptor, following
//! the reference implementation the paper used (gishi523/semi-global-matching): 8 (or 4)
//! aggregation paths with penalties P1 / P2, winner-takes-all on the summed costs, uniqueness
//! ratio, left-right check, 3x3 median, parabola sub-pixel refinement; invalid pixels are NaN.
//!
//! Costs are `u16`. Hamming distances of binary descriptors are used as they are (the census
//! of the reference has 31 bits, the range P1 = 10 / P2 = 120 were tuned for). Float distances
//! are mapped linearly so that the 95th percentile of a sample of matching costs lands on 31,
//! the same range ([`CostMapping::Auto`]); a fixed scale can be given instead.
//!
//! Memory: bounded by a budget ([`SgmConfig::max_memory_bytes`], by default
//! [`crate::budget::default_bytes`]) and laid out by an [`SgmPlan`], the fastest that fits:
//! the cost volume as `u8` where the descriptor's costs allow (binary descriptors: census,
//! BRIEF) else `u16`, or computed on the fly; one `u16` volume of path sums, which the down
//! pass fills and the up pass completes in place (Hirschmüller's two passes, as OpenCV's
//! MODE_HH, but one sum buffer instead of two), or only a band of it with the down pass
//! recomputed from checkpoints. Every plan gives the same disparities (tested). Census on
//! 1242x375 at 128 disparities (129, padded to 144 lanes): 3 bytes per pixel and lane, 201 MB;
//! 1282x1110 at 256: 1.1 GB. A request no plan fits is refused with an error that says what
//! would (a smaller `max_disp`), never attempted.
//!
//! Speed: the hot loops are plain Rust written so the compiler vectorises them (straight loops
//! along d over padded, guarded rows; saturating `u16` arithmetic; packed minima) and are
//! compiled for AVX2 and AVX-512 besides the baseline, chosen at run time ([`crate::simd`]).

use rayon::prelude::*;

use super::MatchError;
use crate::descriptor::{float_distance, hamming, FeatureMap, Features};
use crate::image::Image;

/// How descriptor distances become integer costs.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CostMapping {
    /// Binary descriptors: the Hamming distance. Float descriptors: scaled so the 95th
    /// percentile of sampled costs is 31 (the census range of the reference).
    Auto,
    /// `cost = round(distance * scale)`.
    Scale(f32),
}

/// Parameters of [`sgm_stereo`]. Defaults are the reference implementation's.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SgmConfig {
    /// Largest disparity searched (inclusive). Default 64.
    pub max_disp: usize,
    /// Penalty for disparity changes of 1 between neighbours. Default 10.
    pub p1: u16,
    /// Penalty for larger changes. Default 120.
    pub p2: u16,
    /// 8 paths (default) or 4 (horizontal and vertical only).
    pub paths: usize,
    /// The best aggregated cost must be below this fraction of the best cost at a disparity
    /// more than 1 away. Default 0.95.
    pub uniqueness_ratio: f32,
    /// Largest left-right disparity difference accepted; `None` disables the check. Default 5.
    pub lr_max_diff: Option<usize>,
    /// Median filter side (0 or 1: none). Default 3.
    pub median: usize,
    /// Parabola sub-pixel refinement. Default on.
    pub subpixel: bool,
    pub cost_mapping: CostMapping,
    /// Memory budget in bytes for the plan: the fastest [`SgmPlan`] within it is used, and a
    /// request no plan fits is refused. Default `None`: the process's budget
    /// ([`crate::budget::default_bytes`]: three quarters of the available memory, or
    /// `--memory-budget`) less what the process already holds.
    pub max_memory_bytes: Option<u64>,
}

impl Default for SgmConfig {
    fn default() -> Self {
        Self {
            max_disp: 64,
            p1: 10,
            p2: 120,
            paths: 8,
            uniqueness_ratio: 0.95,
            lr_max_diff: Some(5),
            median: 3,
            subpixel: true,
            cost_mapping: CostMapping::Auto,
            max_memory_bytes: None,
        }
    }
}

impl SgmConfig {
    /// Rejects invalid parameters instead of silently replacing them.
    pub fn validate(&self, width: usize) -> Result<(), MatchError> {
        let bad =
            |name: &'static str, message: String| MatchError::InvalidParameter { name, message };
        if self.max_disp > usize::from(u16::MAX) {
            return Err(bad(
                "max_disp",
                format!("{} is over the limit of {}", self.max_disp, u16::MAX),
            ));
        }
        if self.max_disp >= width {
            return Err(bad(
                "max_disp",
                format!("{} must be below the image width {width}", self.max_disp),
            ));
        }
        if self.p2 < self.p1 {
            return Err(bad(
                "p2",
                format!("P2 ({}) must be at least P1 ({})", self.p2, self.p1),
            ));
        }
        if self.paths != 4 && self.paths != 8 {
            return Err(bad("paths", format!("{} is not 4 or 8", self.paths)));
        }
        if !(self.uniqueness_ratio > 0.0 && self.uniqueness_ratio <= 1.0) {
            return Err(bad(
                "uniqueness_ratio",
                format!("{} is not in (0, 1]", self.uniqueness_ratio),
            ));
        }
        if let CostMapping::Scale(s) = self.cost_mapping {
            if !(s.is_finite() && s > 0.0) {
                return Err(bad("cost_mapping", format!("scale {s} must be positive")));
            }
        }
        Ok(())
    }
}

/// Largest cost a pixel may get, so that 8 paths of `cost + P2` fit in `u16`.
const MAX_COST: u16 = 4000;

fn cost_scale(left: &FeatureMap, right: &FeatureMap, nd: usize, mapping: CostMapping) -> f32 {
    match mapping {
        CostMapping::Scale(s) => s,
        CostMapping::Auto => auto_cost_scale(left, right, nd),
    }
}

/// The scale [`CostMapping::Auto`] applies to `left`'s distances to `right` with `nd`
/// disparities: 1 for binary descriptors (Hamming distances are used as they are); for float
/// descriptors, `31 / p95` where `p95` is the 95th percentile of distances sampled on a sparse
/// grid (about 32 × 32 pixels, 8 disparities each), so that they fill the 31 levels of the
/// reference's census, which the default P1 = 10 / P2 = 120 were set for. 1 when that percentile
/// is 0. (On real scenes census's own sampled 95th percentile is lower, 23–26; measured on
/// training scenes, lighter smoothing helps census more than SDC, so this mapping does not
/// handicap a float descriptor against census: `assets/weights/sdc/TRAINING.md`.)
pub fn auto_cost_scale(left: &FeatureMap, right: &FeatureMap, nd: usize) -> f32 {
    if let Features::Binary { .. } = &left.features {
        return 1.0;
    }
    let sample = cost_sample(left, right, nd);
    let p95 = sample.get(sample.len() * 95 / 100).copied().unwrap_or(1.0);
    if p95 > 0.0 {
        31.0 / p95
    } else {
        1.0
    }
}

/// The sample [`auto_cost_scale`] reads, sorted: `left`'s distances to `right` on a sparse grid
/// of pixels (about 32 × 32) and disparities (8 of the `nd`, within the image).
pub fn cost_sample(left: &FeatureMap, right: &FeatureMap, nd: usize) -> Vec<f32> {
    let (w, h) = (left.width(), left.height());
    let mut sample = Vec::new();
    for y in (0..h).step_by((h / 32).max(1)) {
        for x in (0..w).step_by((w / 32).max(1)) {
            for d in (0..nd.min(x + 1)).step_by((nd / 8).max(1)) {
                sample.push(left.distance_to((x, y), right, (x - d, y)));
            }
        }
    }
    sample.sort_by(f32::total_cmp);
    sample
}

/// The volumes' stride per pixel is `nd` rounded up to a multiple of this many `u16` lanes (one
/// 256-bit vector), so the vectorised loops along d rarely end in a scalar remainder.
const LANES: usize = 16;

/// The volumes' stride per pixel for `nd` disparities.
fn padded(nd: usize) -> usize {
    nd.div_ceil(LANES) * LANES
}

/// `costs[(y * w + x) * stride + d]` with `stride = padded(nd)`; `MAX_COST` where `x - d < 0`,
/// `u16::MAX` in the padding `nd <= d < stride` (it saturates every sum, so it never wins).
/// The descriptor kind is matched once per row, not per cost.
fn cost_volume(left: &FeatureMap, right: &FeatureMap, nd: usize, scale: f32) -> Vec<u16> {
    let (w, h, stride) = (left.width(), left.height(), padded(nd));
    // Zeroed pages come lazily from the allocator; each row task writes its own part (and
    // MAX_COST where `x - d < 0`), so nothing walks the whole volume single-threaded first.
    let mut c = vec![0u16; w * h * stride];
    c.par_chunks_mut(w * stride)
        .enumerate()
        .for_each(|(y, row)| cost_row(left, right, y, nd, scale, row));
    c
}

crate::simd::multiversion! {
    /// Row `y` of [`cost_volume`], compiled for the widest SIMD the CPU has.
    fn cost_row, cost_row_at(
        left: &FeatureMap,
        right: &FeatureMap,
        y: usize,
        nd: usize,
        scale: f32,
        row: &mut [u16],
    ) {
        let (w, stride) = (left.width(), padded(nd));
        // Round half up without `f32::round` (a libm call on baseline x86-64); `as` saturates and
        // maps NaN to 0, distances are never negative.
        let quant = |dist: f32| ((dist * scale + 0.5) as u16).min(MAX_COST);
        for x in 0..w {
            row[x * stride + nd..(x + 1) * stride].fill(u16::MAX);
        }
        for x in 0..nd.min(w) {
            row[x * stride + x + 1..x * stride + nd].fill(MAX_COST);
        }
        match (&left.features, &right.features) {
            (Features::Binary { words: l, .. }, Features::Binary { words: r, .. }) => {
                if l.channels() == 1 {
                    // One 64-bit word (census 9x7): the common case, kept tight.
                    let (lr, rr) = (l.row(y), r.row(y));
                    for x in 0..w {
                        let (a, n) = (lr[x], nd.min(x + 1));
                        // d = 0, 1, … pairs with the right pixels x, x - 1, …
                        let pairs = row[x * stride..x * stride + n]
                            .iter_mut()
                            .zip(rr[x + 1 - n..=x].iter().rev());
                        if scale == 1.0 {
                            for (o, &b) in pairs {
                                *o = ((a ^ b).count_ones() as u16).min(MAX_COST);
                            }
                        } else {
                            for (o, &b) in pairs {
                                *o = quant((a ^ b).count_ones() as f32);
                            }
                        }
                    }
                } else {
                    for x in 0..w {
                        for d in 0..nd.min(x + 1) {
                            row[x * stride + d] = quant(hamming(l.pixel(x, y), r.pixel(x - d, y)));
                        }
                    }
                }
            }
            (Features::Float(l), Features::Float(r)) => {
                for x in 0..w {
                    for d in 0..nd.min(x + 1) {
                        row[x * stride + d] = quant(float_distance(
                            l.pixel(x, y),
                            r.pixel(x - d, y),
                            left.distance,
                        ));
                    }
                }
            }
            _ => {
                for x in 0..w {
                    row[x * stride..x * stride + nd].fill(MAX_COST);
                }
            }
        }
    }
}

/// One path step: `out[d] = c[d] + min(prev[d], prev[d±1] + p1, min(prev) + p2) - min(prev)`.
/// The plain reference for [`fused_step`] (tests).
#[cfg(test)]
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
#[cfg(test)]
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

/// One fused path step for [`sweep`]: `out` = the path costs at this pixel from `prev` (the
/// previous pixel's path costs, whose minimum is `mn`), or the matching costs `c` where the path
/// starts (`prev` = `None`); `out` is added into the scan's sum (`FIRST`: written) in the same
/// loop, and its minimum is returned for the next step. The same recurrence as [`step`].
///
/// `c` and `sum` have the padded stride; `prev` and `out` hold one more `u16::MAX` on each side
/// (`out[d + 1]` is disparity d), so `prev[d - 1]` and `prev[d + 1]` need no edge cases (the
/// saturating `MAX + P1` never wins a minimum) and the loop is one straight zip the compiler
/// vectorises along d. (Fixed blocks of 16 lanes measured no faster with AVX-512 and twice as
/// slow with AVX2, where the blocks were vectorised across blocks instead of along d.)
#[inline(always)]
fn fused_step<const FIRST: bool, const N: usize>(
    c: &[u16],
    prev: Option<(&[u16], u16)>,
    out: &mut [u16],
    sum: &mut [u16],
    p1: u16,
    p2: u16,
) -> u16 {
    // `N` > 0: the stride as a constant, so short rows become straight vector code instead of
    // the compiler's narrow remainder loop (16 disparities ran 4 lanes at a time).
    let stride = if N == 0 { c.len() } else { N };
    let (c, sum) = (&c[..stride], &mut sum[..stride]);
    let out = &mut out[1..stride + 1];
    let mut m = u16::MAX;
    let Some((prev, mn)) = prev else {
        for ((o, s), &v) in out.iter_mut().zip(sum.iter_mut()).zip(c) {
            *o = v;
            *s = if FIRST { v } else { s.saturating_add(v) };
            m = m.min(v);
        }
        return m;
    };
    let jump = mn.saturating_add(p2);
    for (((((o, s), &cc), &l), &mid), &r) in out
        .iter_mut()
        .zip(sum.iter_mut())
        .zip(c)
        .zip(&prev[..stride])
        .zip(&prev[1..stride + 1])
        .zip(&prev[2..stride + 2])
    {
        let best = mid
            .min(jump)
            .min(l.saturating_add(p1))
            .min(r.saturating_add(p1));
        let v = cc.saturating_add(best - mn);
        *o = v;
        *s = if FIRST { v } else { s.saturating_add(v) };
        m = m.min(v);
    }
    m
}

/// Where the matching costs live while the paths are aggregated (see [`SgmPlan`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CostStorage {
    /// One byte per cost: descriptors whose largest cost is at most [`U8_MAX_COST`] (binary
    /// descriptors up to 253 bits at unit scale: census, BRIEF).
    U8,
    /// Two bytes per cost: every descriptor.
    U16,
    /// No volume: each row's costs are computed again whenever a pass reaches it (three times
    /// with bands, twice without). Cheap for binary descriptors, slow for float ones.
    OnTheFly,
}

/// Largest real cost [`CostStorage::U8`] stores; 254 stands for `MAX_COST` (left of `x = d`),
/// 255 for the padding lanes (`u16::MAX`).
pub const U8_MAX_COST: u16 = 253;

/// How [`sgm_stereo`] lays out its memory. Every plan computes exactly the same disparities
/// (the 8 or 4 paths of the reference, summed in `u16` with saturation, which is order-free);
/// they differ in memory and time only:
/// - the cost volume is stored as `u8` or `u16`, or not stored at all;
/// - the sums of the paths from above (the down pass) are kept for `band_rows` rows at a
///   time. With one band (`band_rows >= height`) the down pass fills the band and the up pass
///   adds into it. With several, a first down pass keeps only the path costs of the row
///   before each band (a checkpoint), and for each band from the bottom the down pass is
///   recomputed from its checkpoint before the up pass goes through it: one more down pass
///   (≈ 1.5x the aggregation time) for memory that no longer grows with `height * range`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct SgmPlan {
    pub costs: CostStorage,
    pub band_rows: usize,
}

impl SgmPlan {
    /// The fastest plan for this request that fits `budget` bytes: one band before bands, and
    /// stored costs before costs on the fly, except for one-word binary descriptors (census),
    /// which are fastest on the fly. Refused with what would fit.
    pub fn choose(
        left: &FeatureMap,
        nd: usize,
        scale: f32,
        eight: bool,
        budget: u64,
    ) -> Result<Self, crate::budget::OverBudget> {
        let (w, h) = (left.width(), left.height());
        // Measured (`sdc bench matcher --sgm-costs`, 1242x375 at 144 disparities): census
        // (one 64-bit word) is faster with costs on the fly than from a u8 volume (0.13 s vs
        // 0.16 s), a popcount being cheaper than the memory traffic; BRIEF (4 words) and float
        // descriptors are faster stored (BRIEF 0.30 s vs 0.35–0.38 s, ELAS-Sobel 0.41 vs 0.56).
        let one_word =
            matches!(&left.features, Features::Binary { words, .. } if words.channels() == 1);
        let stored = if one_word {
            CostStorage::OnTheFly
        } else if fits_u8(left, scale) {
            CostStorage::U8
        } else {
            CostStorage::U16
        };
        let candidates = |nd: usize| {
            let bands = std::iter::successors(Some(h.max(1)), |&b| (b > 16).then(|| b.div_ceil(2)));
            let bands: Vec<usize> = bands.collect();
            let storages = if stored == CostStorage::OnTheFly {
                vec![CostStorage::OnTheFly]
            } else {
                vec![stored, CostStorage::OnTheFly]
            };
            storages
                .into_iter()
                .flat_map(move |costs| {
                    bands
                        .clone()
                        .into_iter()
                        .map(move |band_rows| SgmPlan { costs, band_rows })
                })
                .map(move |p| (p, p.bytes(w, h, nd, eight)))
        };
        if let Some((plan, _)) = candidates(nd).find(|&(_, b)| b <= budget) {
            return Ok(plan);
        }
        let least = candidates(nd).map(|(_, b)| b).min().unwrap_or(u64::MAX);
        // The largest range any plan fits, for the message.
        let fits = |n: usize| candidates(n).any(|(_, b)| b <= budget);
        let hint = if fits(1) {
            let (mut lo, mut hi) = (1, nd);
            while hi - lo > 1 {
                let mid = lo + (hi - lo) / 2;
                if fits(mid) {
                    lo = mid
                } else {
                    hi = mid
                }
            }
            format!(
                "--max-disp {} would fit; or downscale the images, or raise --memory-budget",
                lo - 1
            )
        } else {
            "downscale the images or raise --memory-budget".to_owned()
        };
        Err(crate::budget::OverBudget {
            what: format!("SGM of {w}x{h} at {nd} disparities (lowest-memory mode)"),
            needed: least,
            budget,
            in_use: 0,
            hint,
        })
    }

    /// Bytes this plan allocates for a `w x h` pair at `nd` disparities (cost volume, band of
    /// sums, checkpoints, the passes' path rows and row buffers, the disparity maps).
    pub fn bytes(&self, w: usize, h: usize, nd: usize, eight: bool) -> u64 {
        use crate::budget::bytes_of;
        let (stride, slot) = (padded(nd), padded(nd) + 2);
        let costs = match self.costs {
            CostStorage::U8 => bytes_of(&[w, h, stride]),
            CostStorage::U16 => bytes_of(&[w, h, stride, 2]),
            CostStorage::OnTheFly => 0,
        };
        let band = self.band_rows.clamp(1, h.max(1));
        let bands = h.div_ceil(band);
        let rows = if eight { 3 } else { 1 };
        // Path costs and minima of one pass's row paths for one row.
        let state = bytes_of(&[rows, w, slot + 1, 2]);
        let checkpoints = if bands > 1 {
            state.saturating_mul(bands as u64)
        } else {
            0
        };
        let sums = bytes_of(&[band, w, stride, 2]);
        // Two passes' previous and current rows, the diagonals' row of sums, a cost row.
        let live = state
            .saturating_mul(4)
            .saturating_add(bytes_of(&[2, w, stride, 2]));
        // The disparity map, its median-filtered copy.
        let out = bytes_of(&[2, w, h, 4]);
        [costs, checkpoints, sums, live, out]
            .iter()
            .fold(0u64, |a, &b| a.saturating_add(b))
    }

    /// Short name for reports: `u8`, `u16` or `on_the_fly` costs, and `banded` when the down
    /// pass is recomputed.
    pub fn describe(&self, h: usize) -> String {
        let costs = match self.costs {
            CostStorage::U8 => "u8 costs",
            CostStorage::U16 => "u16 costs",
            CostStorage::OnTheFly => "costs on the fly",
        };
        if self.band_rows >= h {
            format!("{costs}, one band")
        } else {
            format!("{costs}, bands of {} rows", self.band_rows)
        }
    }
}

/// Whether every cost of this request fits [`CostStorage::U8`].
fn fits_u8(left: &FeatureMap, scale: f32) -> bool {
    match &left.features {
        Features::Binary { bits, .. } => {
            (*bits as f32 * scale + 0.5) < f32::from(U8_MAX_COST) + 1.0
        }
        Features::Float(_) => false,
    }
}

/// The matching costs of every row, as [`CostStorage`] says.
enum Costs<'a> {
    U8(Vec<u8>),
    U16(Vec<u16>),
    OnTheFly {
        left: &'a FeatureMap,
        right: &'a FeatureMap,
        nd: usize,
        scale: f32,
    },
}

impl<'a> Costs<'a> {
    fn new(
        left: &'a FeatureMap,
        right: &'a FeatureMap,
        nd: usize,
        scale: f32,
        storage: CostStorage,
    ) -> Self {
        match storage {
            CostStorage::U16 => Costs::U16(cost_volume(left, right, nd, scale)),
            CostStorage::U8 => {
                let (w, h, stride) = (left.width(), left.height(), padded(nd));
                let mut c = vec![0u8; w * h * stride];
                c.par_chunks_mut(w * stride).enumerate().for_each_init(
                    || vec![0u16; w * stride],
                    |row, (y, out)| {
                        cost_row(left, right, y, nd, scale, row);
                        encode_u8(row, out);
                    },
                );
                Costs::U8(c)
            }
            CostStorage::OnTheFly => Costs::OnTheFly {
                left,
                right,
                nd,
                scale,
            },
        }
    }

    /// Row `y` (`row_len` values), from the volume or decoded / computed into `buf`.
    fn row<'b>(&'b self, y: usize, row_len: usize, buf: &'b mut [u16]) -> &'b [u16] {
        match self {
            Costs::U16(v) => &v[y * row_len..(y + 1) * row_len],
            Costs::U8(v) => {
                decode_u8(&v[y * row_len..(y + 1) * row_len], buf);
                buf
            }
            Costs::OnTheFly {
                left,
                right,
                nd,
                scale,
            } => {
                cost_row(left, right, y, *nd, *scale, buf);
                buf
            }
        }
    }
}

/// `u16` costs (at most [`U8_MAX_COST`], `MAX_COST` or `u16::MAX`) as bytes.
fn encode_u8(row: &[u16], out: &mut [u8]) {
    for (o, &v) in out.iter_mut().zip(row) {
        *o = match v {
            u16::MAX => 255,
            MAX_COST => 254,
            v => v.min(U8_MAX_COST) as u8,
        };
    }
}

crate::simd::multiversion! {
    /// The inverse of [`encode_u8`], compiled for the widest SIMD the CPU has.
    fn decode_u8, decode_u8_at(row: &[u8], out: &mut [u16]) {
        for (o, &b) in out.iter_mut().zip(row) {
            let v = u16::from(b);
            *o = if b == 255 {
                u16::MAX
            } else if b == 254 {
                MAX_COST
            } else {
                v
            };
        }
    }
}

/// One pass's sizes and direction: `stride` values per pixel, `down` (top to bottom with x
/// rising: the paths `(1, 0), (0, 1)` and with 8 paths also `(1, 1), (-1, 1)`) or up (the
/// opposite directions), and the penalties. The number of row paths is the state's.
#[derive(Debug, Clone, Copy)]
struct Scan {
    w: usize,
    stride: usize,
    down: bool,
    p1: u16,
    p2: u16,
    /// Widest SIMD the hot loops use (the tests run every level).
    level: crate::simd::Level,
}

/// Path costs of one row for one direction (`slot` values per pixel: the disparities between
/// two `u16::MAX` guards) and their minima per pixel.
#[derive(Debug, Clone)]
struct PathRow {
    costs: Vec<u16>,
    mins: Vec<u16>,
}

impl PathRow {
    fn new(w: usize, slot: usize) -> Self {
        Self {
            costs: vec![u16::MAX; w * slot],
            mins: vec![0; w],
        }
    }
}

/// What a pass carries from one row to the next: the previous row's path costs of the row
/// paths (vertical, then with eight paths the diagonal from `x - s` and the one from `x + s`,
/// `s` the pass's x direction), and whether there was a previous row. The checkpoints of a
/// banded plan are copies of it.
#[derive(Debug, Clone)]
struct PassState {
    prev: Vec<PathRow>,
    started: bool,
}

impl PassState {
    fn new(w: usize, stride: usize, eight: bool) -> Self {
        let rows = if eight { 3 } else { 1 };
        Self {
            prev: (0..rows).map(|_| PathRow::new(w, stride + 2)).collect(),
            started: false,
        }
    }
}

/// Scratch of one pass: the current row's path rows, the horizontal path's two pixels, a row
/// of costs (decoded or computed).
struct PassScratch {
    cur: Vec<PathRow>,
    h_prev: Vec<u16>,
    h_cur: Vec<u16>,
    costs: Vec<u16>,
}

impl PassScratch {
    fn new(w: usize, stride: usize, eight: bool) -> Self {
        let rows = if eight { 3 } else { 1 };
        Self {
            cur: (0..rows).map(|_| PathRow::new(w, stride + 2)).collect(),
            h_prev: vec![u16::MAX; stride + 2],
            h_cur: vec![u16::MAX; stride + 2],
            costs: vec![0; w * stride],
        }
    }
}

/// One pass over the rows `rows` (in the pass's direction) from `state`: all its paths at
/// once per pixel, the cost row read once and the sum row written once. `sums` holds those
/// rows from `rows.start`; the pass's path costs are written into it (`write`: its first
/// contribution) or added.
#[allow(clippy::too_many_arguments)] // costs, state, scratch, rows, sums, pass, write
fn pass_rows(
    costs: &Costs<'_>,
    state: &mut PassState,
    scratch: &mut PassScratch,
    rows: std::ops::Range<usize>,
    sums: &mut [u16],
    s: Scan,
    write: bool,
) {
    let row_len = s.w * s.stride;
    let PassScratch {
        cur,
        h_prev,
        h_cur,
        costs: buf,
    } = scratch;
    let (y0, n) = (rows.start, rows.len());
    for i in 0..n {
        let y = if s.down { y0 + i } else { y0 + n - 1 - i };
        let c = costs.row(y, row_len, buf);
        let srow = &mut sums[(y - y0) * row_len..(y - y0 + 1) * row_len];
        sweep_row_at(s.level, c, state, cur, h_prev, h_cur, srow, s, write);
        std::mem::swap(&mut state.prev, cur);
        state.started = true;
    }
}

crate::simd::multiversion! {
    /// One row of a pass (see [`pass_rows`]), compiled for the widest SIMD the CPU has.
    #[allow(dead_code)] // called through `_at` with the pass's level
    fn sweep_row, sweep_row_at(
        c: &[u16],
        state: &PassState,
        cur: &mut [PathRow],
        h_prev: &mut Vec<u16>,
        h_cur: &mut Vec<u16>,
        srow: &mut [u16],
        s: Scan,
        write: bool,
    ) {
        // Short rows get the stride as a constant (see [`fused_step`]). Direct calls, so that
        // each is inlined into this function's SIMD variants.
        match (s.stride, write) {
            (16, true) => row_of::<16, true>(c, state, cur, h_prev, h_cur, srow, s),
            (32, true) => row_of::<32, true>(c, state, cur, h_prev, h_cur, srow, s),
            (48, true) => row_of::<48, true>(c, state, cur, h_prev, h_cur, srow, s),
            (64, true) => row_of::<64, true>(c, state, cur, h_prev, h_cur, srow, s),
            (_, true) => row_of::<0, true>(c, state, cur, h_prev, h_cur, srow, s),
            (16, false) => row_of::<16, false>(c, state, cur, h_prev, h_cur, srow, s),
            (32, false) => row_of::<32, false>(c, state, cur, h_prev, h_cur, srow, s),
            (48, false) => row_of::<48, false>(c, state, cur, h_prev, h_cur, srow, s),
            (64, false) => row_of::<64, false>(c, state, cur, h_prev, h_cur, srow, s),
            (_, false) => row_of::<0, false>(c, state, cur, h_prev, h_cur, srow, s),
        }
    }
}

/// The body of [`sweep_row`]; `N` > 0 is the stride as a constant, `WRITE` whether the
/// horizontal path writes the sum row (the pass's first contribution) or adds to it.
#[inline(always)]
fn row_of<const N: usize, const WRITE: bool>(
    c: &[u16],
    state: &PassState,
    cur: &mut [PathRow],
    h_prev: &mut Vec<u16>,
    h_cur: &mut Vec<u16>,
    srow: &mut [u16],
    s: Scan,
) {
    let (w, stride, slot) = (s.w, s.stride, s.stride + 2);
    let mut h_min = 0;
    for step_x in 0..w {
        let x = if s.down { step_x } else { w - 1 - step_x };
        // The row paths' previous pixels: x, x - s, x + s (None outside the image).
        let behind = if s.down {
            x.checked_sub(1)
        } else {
            (x + 1 < w).then_some(x + 1)
        };
        let ahead = if s.down {
            (x + 1 < w).then_some(x + 1)
        } else {
            x.checked_sub(1)
        };
        let base = x * stride;
        let cc = &c[base..base + stride];
        let sum = &mut srow[base..base + stride];
        let from = (step_x > 0).then_some((h_prev.as_slice(), h_min));
        h_min = fused_step::<WRITE, N>(cc, from, h_cur, sum, s.p1, s.p2);
        std::mem::swap(h_prev, h_cur);
        let sources = [Some(x), behind, ahead];
        for ((p, q), src_x) in state.prev.iter().zip(cur.iter_mut()).zip(sources) {
            let from = src_x
                .filter(|_| state.started)
                .map(|px| (&p.costs[px * slot..(px + 1) * slot], p.mins[px]));
            let out = &mut q.costs[x * slot..(x + 1) * slot];
            q.mins[x] = fused_step::<false, N>(cc, from, out, sum, s.p1, s.p2);
        }
    }
}

/// All paths over the image by `plan`; `sink(y0, sums)` gets each band's total sums
/// (`rows * w * stride`, rows from `y0`), bands from the bottom up.
///
/// Within a band the two passes run at once on disjoint halves: first the down pass over the
/// top half and the up pass over the bottom half (each writing), then the down pass over the
/// bottom half and the up pass over the top half (each adding). With several bands a first
/// down pass (one thread) records the checkpoints.
#[allow(clippy::too_many_arguments)] // costs, sizes, paths, penalties, plan, level, sink
fn aggregate_bands(
    costs: &Costs<'_>,
    w: usize,
    h: usize,
    stride: usize,
    eight: bool,
    (p1, p2): (u16, u16),
    band_rows: usize,
    level: crate::simd::Level,
    mut sink: impl FnMut(usize, &[u16]),
) {
    let row_len = w * stride;
    let band = band_rows.clamp(1, h.max(1));
    let bands = h.div_ceil(band);
    let scan = |down| Scan {
        w,
        stride,
        down,
        p1,
        p2,
        level,
    };
    let mut down_scratch = PassScratch::new(w, stride, eight);
    let mut up_scratch = PassScratch::new(w, stride, eight);
    // The down pass's state before each band; only the first one without a first pass.
    let mut checkpoints = vec![PassState::new(w, stride, eight)];
    if bands > 1 {
        let mut state = checkpoints[0].clone();
        let mut discard = vec![0u16; row_len];
        for b in 0..bands - 1 {
            for y in b * band..(b + 1) * band {
                pass_rows(
                    costs,
                    &mut state,
                    &mut down_scratch,
                    y..y + 1,
                    &mut discard,
                    scan(true),
                    true,
                );
            }
            checkpoints.push(state.clone());
        }
    }
    let mut up = PassState::new(w, stride, eight);
    let mut sums = vec![0u16; band.min(h) * row_len];
    for b in (0..bands).rev() {
        let (y0, y1) = (b * band, ((b + 1) * band).min(h));
        let mid = y0 + (y1 - y0) / 2;
        let mut down = checkpoints
            .pop()
            .unwrap_or_else(|| PassState::new(w, stride, eight));
        let (top, bottom) = sums[..(y1 - y0) * row_len].split_at_mut((mid - y0) * row_len);
        let (ds, us) = (&mut down_scratch, &mut up_scratch);
        rayon::join(
            || pass_rows(costs, &mut down, ds, y0..mid, top, scan(true), true),
            || pass_rows(costs, &mut up, us, mid..y1, bottom, scan(false), true),
        );
        let (ds, us) = (&mut down_scratch, &mut up_scratch);
        rayon::join(
            || pass_rows(costs, &mut down, ds, mid..y1, bottom, scan(true), false),
            || pass_rows(costs, &mut up, us, y0..mid, top, scan(false), false),
        );
        sink(y0, &sums[..(y1 - y0) * row_len]);
    }
}

/// Semi-global matching of the left image (`x_right = x_left - d`); NaN = no estimate. The
/// memory plan is the fastest that fits [`SgmConfig::max_memory_bytes`] (see [`SgmPlan`]).
pub fn sgm_stereo(
    left: &FeatureMap,
    right: &FeatureMap,
    config: &SgmConfig,
) -> Result<Image<f32>, MatchError> {
    Ok(sgm_stereo_planned(left, right, config, None)?.0)
}

/// [`sgm_stereo`] with a given memory plan (`None`: chosen from the budget); also returns the
/// plan used.
pub fn sgm_stereo_planned(
    left: &FeatureMap,
    right: &FeatureMap,
    config: &SgmConfig,
    plan: Option<SgmPlan>,
) -> Result<(Image<f32>, SgmPlan), MatchError> {
    left.check_compatible(right)?;
    let (w, h) = (left.width(), left.height());
    config.validate(w)?;
    let (nd, stride) = (config.max_disp + 1, padded(config.max_disp + 1));
    let eight = config.paths == 8;
    let scale = cost_scale(left, right, nd, config.cost_mapping);
    // An explicit budget bounds the plan; the default one the process (less what it holds).
    let (budget, in_use) = crate::budget::available(config.max_memory_bytes);
    let plan = match plan {
        Some(p) if p.costs == CostStorage::U8 && !fits_u8(left, scale) => {
            return Err(MatchError::InvalidParameter {
                name: "plan",
                message: "u8 costs need a binary descriptor of at most 253 bits".into(),
            })
        }
        Some(p) => p,
        None => SgmPlan::choose(left, nd, scale, eight, budget).map_err(|e| {
            let e = crate::budget::OverBudget {
                budget: config
                    .max_memory_bytes
                    .unwrap_or_else(crate::budget::default_bytes),
                in_use,
                ..e
            };
            MatchError::InvalidParameter {
                name: "max_disp",
                message: e.to_string(),
            }
        })?,
    };
    let costs = Costs::new(left, right, nd, scale, plan.costs);
    let mut disp = vec![f32::NAN; w * h];
    let row = w * stride;
    aggregate_bands(
        &costs,
        w,
        h,
        stride,
        eight,
        (config.p1, config.p2),
        plan.band_rows,
        crate::simd::level(),
        |y0, sums| {
            // Winner-takes-all with uniqueness, left and right; rows in parallel.
            let rows = sums.len() / row;
            disp[y0 * w..(y0 + rows) * w]
                .par_chunks_mut(w)
                .zip(sums.par_chunks(row))
                .for_each(|(drow, srow)| wta_row(srow, nd, config, drow));
        },
    );
    drop(costs);
    let out =
        Image::from_vec(w, h, 1, disp).map_err(|e| MatchError::Incompatible(e.to_string()))?;
    let out = if config.median >= 3 {
        super::median3(&out)
    } else {
        out
    };
    Ok((out, plan))
}

crate::simd::multiversion! {
    /// Winner-takes-all with uniqueness and the left-right check on one row of the summed
    /// path costs (`w * padded(nd)`) into `drow` (NaN stays where no disparity passes).
    /// Compiled for the widest SIMD the CPU has.
    fn wta_row, wta_row_at(
        srow: &[u16],
        nd: usize,
        config: &SgmConfig,
        drow: &mut [f32],
    ) {
        let (w, stride) = (drow.len(), padded(nd));
        // Cost and disparity packed as `cost << 16 | d`: the minimum is the least cost, ties
        // going to the smallest d, and the loops below are plain vectorisable minima.
        let pack = |v: u16, d: usize| u32::from(v) << 16 | d as u32;
        // Right-image disparities: for each right pixel xr the least cost over d at x = xr + d,
        // kept at `right[w - 1 - xr]` so that for one x the entries of d = 0, 1, … are contiguous
        // and ascending (a forward loop the compiler vectorises).
        let mut right = vec![u32::MAX; w];
        for x in 0..w {
            let n = nd.min(x + 1);
            let rs = &mut right[w - 1 - x..w - 1 - x + n];
            for (d, (r, &v)) in rs
                .iter_mut()
                .zip(&srow[x * stride..x * stride + n])
                .enumerate()
            {
                *r = (*r).min(pack(v, d));
            }
        }
        for x in 0..w {
            let n = nd.min(x + 1);
            let s = &srow[x * stride..x * stride + n];
            let best = s
                .iter()
                .enumerate()
                .map(|(d, &v)| pack(v, d))
                .min()
                .unwrap_or(u32::MAX);
            let (bv, bd) = (best >> 16, (best & 0xffff) as usize);
            // Best cost more than one disparity away: the minima left and right of bd ± 1.
            let second = s[..bd.saturating_sub(1)]
                .iter()
                .chain(&s[(bd + 2).min(n)..])
                .copied()
                .min()
                .map_or(u32::MAX, u32::from);
            if second != u32::MAX && bv as f32 > config.uniqueness_ratio * second as f32 {
                continue;
            }
            if let Some(maxd) = config.lr_max_diff {
                let dr = (right[w - 1 - (x - bd)] & 0xffff) as usize;
                if dr.abs_diff(bd) > maxd {
                    continue;
                }
            }
            let mut v = bd as f32;
            if config.subpixel && bd > 0 && bd + 1 < n {
                let (a, b, e) = (f32::from(s[bd - 1]), f32::from(s[bd]), f32::from(s[bd + 1]));
                let denom = a - 2.0 * b + e;
                if denom > 0.0 {
                    v += ((a - e) / (2.0 * denom)).clamp(-0.5, 0.5);
                }
            }
            drow[x] = v;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::{aggregate, padded, step};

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
                for level in crate::simd::Level::ALL {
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
        for level in crate::simd::Level::ALL {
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
            for level in crate::simd::Level::ALL {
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
            for level in crate::simd::Level::ALL {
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
                    for (row, level) in rows.iter().zip(crate::simd::Level::ALL) {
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
    fn a_tight_budget_picks_bands_then_refuses_with_what_fits(
    ) -> Result<(), Box<dyn std::error::Error>> {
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
}
