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
//! Memory: the cost volume and the two scans' aggregated volumes (u16 each, the disparities
//! padded to a multiple of 16 lanes), `3 * 2 * width * height * padded(max_disp + 1)` bytes
//! (1242x375 with max_disp 128, i.e. 129 disparities padded to 144: 402 MB), plus two rows of
//! path costs per path direction. A request over [`SgmConfig::max_memory_bytes`] is refused
//! with an error, never attempted.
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
    /// Refuse requests whose volumes exceed this. Default 2 GiB.
    pub max_memory_bytes: u64,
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
            max_memory_bytes: 2 << 30,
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
    match (mapping, &left.features) {
        (CostMapping::Scale(s), _) => s,
        (CostMapping::Auto, Features::Binary { .. }) => 1.0,
        (CostMapping::Auto, Features::Float(_)) => {
            // Sample costs on a sparse grid of pixels and disparities.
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
            let p95 = sample.get(sample.len() * 95 / 100).copied().unwrap_or(1.0);
            if p95 > 0.0 {
                31.0 / p95
            } else {
                1.0
            }
        }
    }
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

crate::simd::multiversion! {
    /// All path directions of one scan at once over the padded cost volume (`stride` per
    /// pixel, see [`cost_volume`]). `down`: top to bottom with x rising, the paths
    /// `(1, 0), (0, 1)` and with `eight` also `(1, 1), (-1, 1)`; else bottom to top with x
    /// falling and the opposite directions. Returns the sum of their path costs: the cost
    /// volume is read once and the sum written once per scan, instead of once per path.
    /// Compiled for the widest SIMD the CPU has.
    fn sweep, sweep_at(c: &[u16], s: Scan) -> Vec<u16> {
        // Short rows get the stride as a constant (see [`fused_step`]). Direct calls, so that
        // each is inlined into this function's SIMD variants.
        match s.stride {
            16 => scan::<16>(c, s),
            32 => scan::<32>(c, s),
            48 => scan::<48>(c, s),
            64 => scan::<64>(c, s),
            _ => scan::<0>(c, s),
        }
    }
}

/// What one [`sweep`] scans: the volume's sizes (`stride` values per pixel), the paths
/// (`eight` or 4), the direction (`down`) and the penalties.
#[derive(Debug, Clone, Copy)]
struct Scan {
    w: usize,
    h: usize,
    stride: usize,
    eight: bool,
    down: bool,
    p1: u16,
    p2: u16,
}

/// Path costs of one row for one direction (`slot` values per pixel: the disparities between
/// two `u16::MAX` guards) and their minima per pixel.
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

/// The body of [`sweep`]; `N` > 0 is the stride as a constant.
#[inline(always)]
fn scan<const N: usize>(c: &[u16], s: Scan) -> Vec<u16> {
    let Scan {
        w,
        h,
        stride,
        eight,
        down,
        p1,
        p2,
    } = s;
    let mut sum = vec![0u16; w * h * stride];
    let slot = stride + 2;
    // The row paths: vertical, then (eight) the diagonal from x - s and the one from x + s,
    // where s = 1 is the scan's x direction (-1 going up).
    let rows = if eight { 3 } else { 1 };
    let mut prev: Vec<PathRow> = (0..rows).map(|_| PathRow::new(w, slot)).collect();
    let mut cur: Vec<PathRow> = (0..rows).map(|_| PathRow::new(w, slot)).collect();
    // The horizontal path only needs the previous pixel of the row.
    let (mut h_prev, mut h_cur) = (vec![u16::MAX; slot], vec![u16::MAX; slot]);
    let mut h_min = 0;
    for i in 0..h {
        let y = if down { i } else { h - 1 - i };
        for step_x in 0..w {
            let x = if down { step_x } else { w - 1 - step_x };
            // The row paths' previous pixels: x, x - s, x + s (None outside the image).
            let behind = if down {
                x.checked_sub(1)
            } else {
                (x + 1 < w).then_some(x + 1)
            };
            let ahead = if down {
                (x + 1 < w).then_some(x + 1)
            } else {
                x.checked_sub(1)
            };
            let base = (y * w + x) * stride;
            let cc = &c[base..base + stride];
            let srow = &mut sum[base..base + stride];
            let from = (step_x > 0).then_some((h_prev.as_slice(), h_min));
            h_min = fused_step::<true, N>(cc, from, &mut h_cur, srow, p1, p2);
            std::mem::swap(&mut h_prev, &mut h_cur);
            let sources = [Some(x), behind, ahead];
            for ((p, q), src_x) in prev.iter().zip(cur.iter_mut()).zip(sources) {
                let from = src_x
                    .filter(|_| i > 0)
                    .map(|px| (&p.costs[px * slot..(px + 1) * slot], p.mins[px]));
                let out = &mut q.costs[x * slot..(x + 1) * slot];
                q.mins[x] = fused_step::<false, N>(cc, from, out, srow, p1, p2);
            }
        }
        std::mem::swap(&mut prev, &mut cur);
    }
    sum
}

/// Semi-global matching of the left image (`x_right = x_left - d`); NaN = no estimate.
pub fn sgm_stereo(
    left: &FeatureMap,
    right: &FeatureMap,
    config: &SgmConfig,
) -> Result<Image<f32>, MatchError> {
    if left.width() != right.width() || left.height() != right.height() {
        return Err(MatchError::Incompatible("image sizes".into()));
    }
    let (w, h) = (left.width(), left.height());
    config.validate(w)?;
    let (nd, stride) = (config.max_disp + 1, padded(config.max_disp + 1));
    // Cost volume and the two scans' sums.
    // In u64, so a huge request cannot wrap around before it is compared with the budget.
    let bytes = [w, h, stride, 2 + 2 + 2]
        .iter()
        .fold(1u64, |b, &n| b.saturating_mul(n as u64));
    if bytes > config.max_memory_bytes {
        return Err(MatchError::InvalidParameter {
            name: "max_disp",
            message: format!(
                "{w}x{h} at {nd} disparities needs {} MB, over the budget of {} MB",
                bytes >> 20,
                config.max_memory_bytes >> 20
            ),
        });
    }
    let scale = cost_scale(left, right, nd, config.cost_mapping);
    let c = cost_volume(left, right, nd, scale);
    // Two scans in parallel: the paths coming from above / the left, and those from below /
    // the right; their sums are added in the winner-takes-all.
    let (p1, p2, eight) = (config.p1, config.p2, config.paths == 8);
    let scan = |down| Scan {
        w,
        h,
        stride,
        eight,
        down,
        p1,
        p2,
    };
    let (sum_down, sum_up) = rayon::join(|| sweep(&c, scan(true)), || sweep(&c, scan(false)));
    drop(c);
    // Winner-takes-all with uniqueness, left and right; rows in parallel, each read in order.
    let mut disp = vec![f32::NAN; w * h];
    let row = w * stride;
    disp.par_chunks_mut(w)
        .zip(sum_down.par_chunks(row).zip(sum_up.par_chunks(row)))
        .for_each(|(drow, (down, up))| wta_row(down, up, nd, config, drow));
    let out =
        Image::from_vec(w, h, 1, disp).map_err(|e| MatchError::Incompatible(e.to_string()))?;
    Ok(if config.median >= 3 {
        super::median3(&out)
    } else {
        out
    })
}

crate::simd::multiversion! {
    /// Winner-takes-all with uniqueness and the left-right check on one row of the two scans'
    /// sums (`w * padded(nd)` each) into `drow` (NaN stays where no disparity passes).
    /// Compiled for the widest SIMD the CPU has.
    fn wta_row, wta_row_at(
        down: &[u16],
        up: &[u16],
        nd: usize,
        config: &SgmConfig,
        drow: &mut [f32],
    ) {
        let (w, stride) = (drow.len(), padded(nd));
        // This row of the total: the two scans' sums added here, never stored as a volume.
        let srow: Vec<u16> = down
            .iter()
            .zip(up)
            .map(|(a, b)| a.saturating_add(*b))
            .collect();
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
    use super::{aggregate, padded, step, sweep_at};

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
    fn fused_scans_equal_one_pass_per_direction() {
        // Disparity counts below, at and past one block of lanes, and over several blocks.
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
            for (eight, down, dirs) in [
                (true, true, vec![(1, 0), (0, 1), (1, 1), (-1, 1)]),
                (true, false, vec![(-1, 0), (0, -1), (-1, -1), (1, -1)]),
                (false, true, vec![(1, 0), (0, 1)]),
                (false, false, vec![(-1, 0), (0, -1)]),
            ] {
                let mut reference = vec![0u16; w * h * nd];
                for &d in &dirs {
                    aggregate(&c, &mut reference, w, h, nd, d, 7, 50);
                }
                let want = pad(&reference, nd, u16::MAX);
                for level in crate::simd::Level::ALL {
                    let scan = super::Scan {
                        w,
                        h,
                        stride: padded(nd),
                        eight,
                        down,
                        p1: 7,
                        p2: 50,
                    };
                    let got = sweep_at(level, &padded_c, scan);
                    assert!(
                        got == want,
                        "nd = {nd}, eight = {eight}, down = {down}, {level:?}"
                    );
                }
            }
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
    use crate::descriptor::{Census, Descriptor};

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
        let (down, up) = (pad(&down, nd, u16::MAX), pad(&up, nd, u16::MAX));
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
                wta_row_at(level, &down, &up, nd, &cfg, &mut got);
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
            max_memory_bytes: 100,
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
}
