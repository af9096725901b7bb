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
//! compiled for AVX2 and AVX-512 besides the baseline, chosen at run time ([`crate::kernels::simd`]).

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

crate::kernels::simd::multiversion! {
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

crate::kernels::simd::multiversion! {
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
    level: crate::kernels::simd::Level,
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

crate::kernels::simd::multiversion! {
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
    level: crate::kernels::simd::Level,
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
        crate::kernels::simd::level(),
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

crate::kernels::simd::multiversion! {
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
mod tests;
