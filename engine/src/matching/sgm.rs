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
//! Memory: the cost volume and the two scans' aggregated volumes (u16 each),
//! `3 * 2 * width * height * (max_disp + 1)` bytes (1242x375 at 128 disparities: 360 MB), plus
//! two rows of path costs per path direction.
//! A request over [`SgmConfig::max_memory_bytes`] is refused with an error, never attempted.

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

/// `costs[(y * w + x) * nd + d]`; `MAX_COST` where `x - d < 0`. The descriptor kind is
/// matched once per row, not per cost.
fn cost_volume(left: &FeatureMap, right: &FeatureMap, nd: usize, scale: f32) -> Vec<u16> {
    let (w, h) = (left.width(), left.height());
    // Zeroed pages come lazily from the allocator; each row task writes its own part (and
    // MAX_COST where `x - d < 0`), so nothing walks the whole volume single-threaded first.
    let mut c = vec![0u16; w * h * nd];
    // Round half up without `f32::round` (a libm call on baseline x86-64); `as` saturates and
    // maps NaN to 0, distances are never negative.
    let quant = |dist: f32| ((dist * scale + 0.5) as u16).min(MAX_COST);
    c.par_chunks_mut(w * nd).enumerate().for_each(|(y, row)| {
        for x in 0..nd.min(w) {
            row[x * nd + x + 1..(x + 1) * nd].fill(MAX_COST);
        }
        match (&left.features, &right.features) {
            (Features::Binary { words: l, .. }, Features::Binary { words: r, .. }) => {
                if l.channels() == 1 {
                    // One 64-bit word (census 9x7): the common case, kept tight.
                    let (lr, rr) = (l.row(y), r.row(y));
                    let unit = scale == 1.0;
                    for x in 0..w {
                        let a = lr[x];
                        for (d, o) in row[x * nd..x * nd + nd.min(x + 1)].iter_mut().enumerate() {
                            let bits = (a ^ rr[x - d]).count_ones();
                            *o = if unit {
                                (bits as u16).min(MAX_COST)
                            } else {
                                quant(bits as f32)
                            };
                        }
                    }
                } else {
                    for x in 0..w {
                        for d in 0..nd.min(x + 1) {
                            row[x * nd + d] = quant(hamming(l.pixel(x, y), r.pixel(x - d, y)));
                        }
                    }
                }
            }
            (Features::Float(l), Features::Float(r)) => {
                for x in 0..w {
                    for d in 0..nd.min(x + 1) {
                        row[x * nd + d] = quant(float_distance(
                            l.pixel(x, y),
                            r.pixel(x - d, y),
                            left.distance,
                        ));
                    }
                }
            }
            _ => row.fill(MAX_COST),
        }
    });
    c
}

/// One path step: `out[d] = c[d] + min(prev[d], prev[d±1] + p1, min(prev) + p2) - min(prev)`.
/// Branch-free over the inner disparities so the compiler vectorises it.
#[inline]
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

/// All path directions of one scan at once: top to bottom with x rising (`down`) or bottom to
/// top with x falling. Every direction `(dx, dy)` must point along the scan (`dy` = 1 when
/// `down`, -1 otherwise; or `dy` = 0 with `dx` along x). Returns the sum of their path costs:
/// the cost volume is read once and the sum written once per scan, instead of once per path.
#[allow(clippy::too_many_arguments)] // volume, its three sizes, directions, scan and penalties
fn sweep(
    c: &[u16],
    w: usize,
    h: usize,
    nd: usize,
    dirs: &[(isize, isize)],
    down: bool,
    p1: u16,
    p2: u16,
) -> Vec<u16> {
    let mut sum = vec![0u16; w * h * nd];
    let k = dirs.len();
    let mut prev: Vec<Vec<u16>> = vec![vec![0u16; w * nd]; k];
    let mut cur: Vec<Vec<u16>> = vec![vec![0u16; w * nd]; k];
    let xs: Vec<usize> = if down {
        (0..w).collect()
    } else {
        (0..w).rev().collect()
    };
    for i in 0..h {
        let y = if down { i } else { h - 1 - i };
        for &x in &xs {
            let base = (y * w + x) * nd;
            let cc = &c[base..base + nd];
            let srow = &mut sum[base..base + nd];
            for (j, &(dx, dy)) in dirs.iter().enumerate() {
                let px = x as isize - dx;
                let inside = px >= 0 && px < w as isize && (dy == 0 || i > 0);
                if !inside {
                    cur[j][x * nd..(x + 1) * nd].copy_from_slice(cc);
                } else if dy == 0 {
                    // The previous pixel of this row, in the same buffer.
                    let px = px as usize;
                    let (lo, hi) = cur[j].split_at_mut(x.max(px) * nd);
                    let (src, dst) = if px < x {
                        (&lo[px * nd..(px + 1) * nd], &mut hi[..nd])
                    } else {
                        (&hi[..nd], &mut lo[x * nd..(x + 1) * nd])
                    };
                    step(cc, src, dst, p1, p2);
                } else {
                    let px = px as usize;
                    step(
                        cc,
                        &prev[j][px * nd..(px + 1) * nd],
                        &mut cur[j][x * nd..(x + 1) * nd],
                        p1,
                        p2,
                    );
                }
                let out = &cur[j][x * nd..(x + 1) * nd];
                if j == 0 {
                    srow.copy_from_slice(out);
                } else {
                    for (s, &v) in srow.iter_mut().zip(out) {
                        *s = s.saturating_add(v);
                    }
                }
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
    let nd = config.max_disp + 1;
    // Cost volume and the two scans' sums.
    let bytes = (w * h * nd) as u64 * (2 + 2 + 2);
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
    // the right; then their sums are added.
    type Dirs = &'static [(isize, isize)];
    let (down, up): (Dirs, Dirs) = if config.paths == 8 {
        (
            &[(1, 0), (0, 1), (1, 1), (-1, 1)],
            &[(-1, 0), (0, -1), (-1, -1), (1, -1)],
        )
    } else {
        (&[(1, 0), (0, 1)], &[(-1, 0), (0, -1)])
    };
    let (p1, p2) = (config.p1, config.p2);
    let (sum_down, sum_up) = rayon::join(
        || sweep(&c, w, h, nd, down, true, p1, p2),
        || sweep(&c, w, h, nd, up, false, p1, p2),
    );
    drop(c);
    // Winner-takes-all with uniqueness, left and right; rows in parallel, each read in order.
    let mut disp = vec![f32::NAN; w * h];
    disp.par_chunks_mut(w).enumerate().for_each(|(y, drow)| {
        // This row of the total: the two scans' sums added here, never stored as a volume.
        let row = y * w * nd..(y + 1) * w * nd;
        let srow: Vec<u16> = sum_down[row.clone()]
            .iter()
            .zip(&sum_up[row])
            .map(|(a, b)| a.saturating_add(*b))
            .collect();
        // Right-image disparities: for each right pixel the smallest d of least cost (x rises,
        // so d = x - xr rises for a fixed xr and strict `<` keeps the smallest).
        let mut right = vec![(u32::MAX, usize::MAX); w];
        for x in 0..w {
            for (d, &v) in srow[x * nd..x * nd + nd.min(x + 1)].iter().enumerate() {
                let r = &mut right[x - d];
                if u32::from(v) < r.0 {
                    *r = (u32::from(v), d);
                }
            }
        }
        for x in 0..w {
            let n = nd.min(x + 1);
            let s = &srow[x * nd..x * nd + n];
            let (mut bd, mut bv) = (0, u32::MAX);
            for (d, &v) in s.iter().enumerate() {
                let v = u32::from(v);
                if v < bv {
                    bv = v;
                    bd = d;
                }
            }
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
                let dr = right[x - bd].1;
                if dr == usize::MAX || dr.abs_diff(bd) > maxd {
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
    });
    let out =
        Image::from_vec(w, h, 1, disp).map_err(|e| MatchError::Incompatible(e.to_string()))?;
    Ok(if config.median >= 3 {
        super::median3(&out)
    } else {
        out
    })
}

#[cfg(test)]
mod tests {
    use super::{aggregate, step, sweep};

    #[test]
    fn fused_scans_equal_one_pass_per_direction() {
        let (w, h, nd) = (23, 17, 9);
        let mut r = crate::imgproc::Rng::new(3);
        let c: Vec<u16> = (0..w * h * nd).map(|_| r.below(60) as u16).collect();
        for (down, dirs) in [
            (true, vec![(1, 0), (0, 1), (1, 1), (-1, 1)]),
            (false, vec![(-1, 0), (0, -1), (-1, -1), (1, -1)]),
        ] {
            let mut reference = vec![0u16; w * h * nd];
            for &d in &dirs {
                aggregate(&c, &mut reference, w, h, nd, d, 7, 50);
            }
            assert_eq!(
                sweep(&c, w, h, nd, &dirs, down, 7, 50),
                reference,
                "down = {down}"
            );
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
