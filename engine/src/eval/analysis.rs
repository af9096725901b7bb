//! Looking inside descriptors: a shared PCA projection of feature maps to RGB, per-pixel
//! matching-cost curves (stereo) and cost maps (flow), and the difference of two matchers'
//! results against the ground truth (which pixels a descriptor fixed or broke).
//!
//! These are what the explorer app draws; they are plain functions on [`FeatureMap`]s so the
//! command line, reports and tests use the same numbers.

use crate::descriptor::{FeatureMap, Features};
use crate::image::{Image, Mask};
use crate::imgproc::Rng;

/// Writes pixel `(x, y)` of `f` as floats into `out` (binary codes as 0 / 1 per bit).
pub fn vector_into(f: &FeatureMap, x: usize, y: usize, out: &mut Vec<f32>) {
    out.clear();
    match &f.features {
        Features::Float(img) => out.extend_from_slice(img.pixel(x, y)),
        Features::Binary { words, bits } => {
            let w = words.pixel(x, y);
            out.extend((0..*bits).map(|k| ((w[k / 64] >> (k % 64)) & 1) as f32));
        }
    }
}

/// A 3-component PCA projection fitted on one or more feature maps of the same descriptor.
/// Projecting both images of a pair with the same `Pca` makes corresponding pixels look alike.
#[derive(Debug, Clone, PartialEq)]
pub struct Pca {
    pub mean: Vec<f32>,
    /// Unit-length principal directions, largest variance first.
    pub components: Vec<Vec<f32>>,
    /// Variance along each component.
    pub variances: Vec<f32>,
    /// Per-component projection range mapped to 0..=255 (2nd and 98th percentiles).
    pub ranges: Vec<(f32, f32)>,
}

impl Pca {
    /// Fits on `samples` random pixels spread over `maps` (deterministic for `seed`). Returns
    /// `None` when the maps are empty or of different dimensions.
    pub fn fit(maps: &[&FeatureMap], samples: usize, seed: u64) -> Option<Pca> {
        let dim = maps.first()?.dim();
        if dim == 0
            || maps
                .iter()
                .any(|m| m.dim() != dim || m.width() * m.height() == 0)
        {
            return None;
        }
        let mut rng = Rng::new(seed);
        let per = samples.max(3).div_ceil(maps.len());
        let mut data = Vec::with_capacity(per * maps.len() * dim);
        let mut v = Vec::with_capacity(dim);
        for m in maps {
            for _ in 0..per {
                let (x, y) = (rng.below(m.width()), rng.below(m.height()));
                vector_into(m, x, y, &mut v);
                data.extend_from_slice(&v);
            }
        }
        let n = data.len() / dim;
        let mut mean = vec![0f64; dim];
        for row in data.chunks_exact(dim) {
            for (m, x) in mean.iter_mut().zip(row) {
                *m += f64::from(*x);
            }
        }
        mean.iter_mut().for_each(|m| *m /= n as f64);
        let mut cov = vec![0f64; dim * dim];
        let mut centred = vec![0f64; dim];
        for row in data.chunks_exact(dim) {
            for ((c, x), m) in centred.iter_mut().zip(row).zip(&mean) {
                *c = f64::from(*x) - m;
            }
            for i in 0..dim {
                let ci = centred[i];
                if ci == 0.0 {
                    continue;
                }
                for (j, cj) in centred.iter().enumerate().skip(i) {
                    cov[i * dim + j] += ci * cj;
                }
            }
        }
        for i in 0..dim {
            for j in i..dim {
                let v = cov[i * dim + j] / n as f64;
                cov[i * dim + j] = v;
                cov[j * dim + i] = v;
            }
        }
        let mut components = Vec::new();
        let mut variances = Vec::new();
        for k in 0..3.min(dim) {
            let (vec, val) = power_iteration(&cov, dim, &components, seed.wrapping_add(k as u64));
            components.push(vec);
            variances.push(val as f32);
        }
        let mean: Vec<f32> = mean.iter().map(|m| *m as f32).collect();
        let components: Vec<Vec<f32>> = components
            .into_iter()
            .map(|c| c.iter().map(|v| *v as f32).collect())
            .collect();
        let mut pca = Pca {
            mean,
            components,
            variances,
            ranges: Vec::new(),
        };
        for k in 0..pca.components.len() {
            let mut proj: Vec<f32> = data.chunks_exact(dim).map(|r| pca.project(r, k)).collect();
            proj.sort_by(f32::total_cmp);
            let q = |p: f64| proj[((proj.len() - 1) as f64 * p).round() as usize];
            pca.ranges.push((q(0.02), q(0.98)));
        }
        Some(pca)
    }

    /// Coordinate of vector `v` along component `k`.
    pub fn project(&self, v: &[f32], k: usize) -> f32 {
        self.components[k]
            .iter()
            .zip(v)
            .zip(&self.mean)
            .map(|((c, x), m)| c * (x - m))
            .sum()
    }

    /// The map as an RGB image: components 1–3 → R, G, B (fewer components: gray / zero).
    pub fn to_rgb(&self, f: &FeatureMap) -> Image<u8> {
        let (w, h) = (f.width(), f.height());
        let mut out = vec![0u8; w * h * 3];
        let mut v = Vec::with_capacity(f.dim());
        for y in 0..h {
            for x in 0..w {
                vector_into(f, x, y, &mut v);
                let px = &mut out[(y * w + x) * 3..(y * w + x) * 3 + 3];
                for (c, p) in px.iter_mut().enumerate() {
                    let k = c.min(self.components.len().saturating_sub(1));
                    let Some(&(lo, hi)) = self.ranges.get(k) else {
                        continue;
                    };
                    let t = (self.project(&v, k) - lo) / (hi - lo).max(1e-12);
                    *p = (t.clamp(0.0, 1.0) * 255.0).round() as u8;
                }
            }
        }
        Image::from_vec(w, h, 3, out).expect("3 values per pixel")
    }
}

/// Leading eigenvector of the symmetric `cov` orthogonal to `found`, and its eigenvalue.
fn power_iteration(cov: &[f64], dim: usize, found: &[Vec<f64>], seed: u64) -> (Vec<f64>, f64) {
    let mut rng = Rng::new(seed ^ 0x5DC);
    let mut v: Vec<f64> = (0..dim).map(|_| rng.normal()).collect();
    let orthogonalise = |v: &mut Vec<f64>| {
        for f in found {
            let d: f64 = v.iter().zip(f).map(|(a, b)| a * b).sum();
            v.iter_mut().zip(f).for_each(|(a, b)| *a -= d * b);
        }
        let n = v.iter().map(|a| a * a).sum::<f64>().sqrt();
        if n > 0.0 {
            v.iter_mut().for_each(|a| *a /= n);
        }
    };
    orthogonalise(&mut v);
    let mut value = 0.0;
    for _ in 0..300 {
        let mut w: Vec<f64> = (0..dim)
            .map(|i| (0..dim).map(|j| cov[i * dim + j] * v[j]).sum())
            .collect();
        value = w.iter().zip(&v).map(|(a, b)| a * b).sum();
        orthogonalise(&mut w);
        let change: f64 = w.iter().zip(&v).map(|(a, b)| (a - b).abs()).sum();
        v = w;
        if change < 1e-9 {
            break;
        }
    }
    // Deterministic sign: the largest entry is positive.
    let big = v
        .iter()
        .copied()
        .fold(0.0f64, |m, a| if a.abs() > m.abs() { a } else { m });
    if big < 0.0 {
        v.iter_mut().for_each(|a| *a = -*a);
    }
    (v, value.max(0.0))
}

/// Matching cost of left pixel `(x, y)` against right pixel `(x - d, y)` for `d = 0 ..= max_disp`
/// (NaN where `x - d` leaves the image or the pixel is outside the left map).
pub fn stereo_cost_curve(
    left: &FeatureMap,
    right: &FeatureMap,
    x: usize,
    y: usize,
    max_disp: usize,
) -> Vec<f32> {
    (0..=max_disp)
        .map(|d| {
            if x >= left.width() || y >= left.height() || y >= right.height() || d > x {
                return f32::NAN;
            }
            let xr = x - d;
            if xr >= right.width() {
                return f32::NAN;
            }
            left.distance_to((x, y), right, (xr, y))
        })
        .collect()
}

/// Matching costs of first-frame pixel `(x, y)` against every second-frame pixel of the
/// `(2r+1)²` window around it: pixel `(i, j)` of the result is displacement `(i - r, j - r)`;
/// NaN outside the image.
pub fn flow_cost_map(
    first: &FeatureMap,
    second: &FeatureMap,
    x: usize,
    y: usize,
    radius: usize,
) -> Image<f32> {
    let n = 2 * radius + 1;
    let inside = x < first.width() && y < first.height();
    Image::from_fn(n, n, 1, |i, j, _| {
        let (u, v) = (
            x as isize + i as isize - radius as isize,
            y as isize + j as isize - radius as isize,
        );
        if !inside
            || u < 0
            || v < 0
            || u as usize >= second.width()
            || v as usize >= second.height()
        {
            f32::NAN
        } else {
            first.distance_to((x, y), second, (u as usize, v as usize))
        }
    })
    .expect("a (2r+1)² window is a valid size")
}

/// Index and value of the smallest finite cost.
pub fn argmin(costs: &[f32]) -> Option<(usize, f32)> {
    costs
        .iter()
        .copied()
        .enumerate()
        .filter(|(_, c)| c.is_finite())
        .min_by(|a, b| a.1.total_cmp(&b.1))
}

/// Per-pixel comparison of two estimates (`a`, then `b`) against the ground truth.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub struct DifferenceCounts {
    /// Both within the threshold.
    pub both_good: usize,
    /// `a` good, `b` an outlier: `b` broke these pixels.
    pub broken: usize,
    /// `a` an outlier, `b` good: `b` fixed these pixels.
    pub fixed: usize,
    /// Both outliers (or missing).
    pub both_bad: usize,
}

/// Colours each GT pixel by how `b` compares with `a`: gray both good, green `b` fixed it,
/// red `b` broke it, dark blue both wrong; black without GT (or outside `mask`). A missing
/// estimate counts as wrong. Works for disparities (1 channel) and flow (2 channels).
pub fn difference_map(
    a: &Image<f32>,
    b: &Image<f32>,
    gt: &Image<f32>,
    mask: Option<&Mask>,
    threshold: f32,
) -> (Image<u8>, DifferenceCounts) {
    let c = gt.channels();
    let good = |e: &[f32], g: &[f32]| {
        e.iter().all(|v| v.is_finite())
            && e.iter()
                .zip(g)
                .map(|(p, q)| (p - q) * (p - q))
                .sum::<f32>()
                .sqrt()
                <= threshold
    };
    let mut counts = DifferenceCounts::default();
    let mut out = Vec::with_capacity(gt.len_pixels() * 3);
    for i in 0..gt.len_pixels() {
        let g = &gt.as_slice()[i * c..(i + 1) * c];
        let inside = mask.is_none_or(|m| m.as_slice().get(i).copied().unwrap_or(false));
        if !inside || !g.iter().all(|v| v.is_finite()) {
            out.extend_from_slice(&[0, 0, 0]);
            continue;
        }
        let ea = a.as_slice().get(i * c..(i + 1) * c).unwrap_or(&[]);
        let eb = b.as_slice().get(i * c..(i + 1) * c).unwrap_or(&[]);
        let (ga, gb) = (ea.len() == c && good(ea, g), eb.len() == c && good(eb, g));
        let col = match (ga, gb) {
            (true, true) => {
                counts.both_good += 1;
                [150, 150, 150]
            }
            (true, false) => {
                counts.broken += 1;
                [230, 40, 40]
            }
            (false, true) => {
                counts.fixed += 1;
                [40, 200, 60]
            }
            (false, false) => {
                counts.both_bad += 1;
                [30, 30, 90]
            }
        };
        out.extend_from_slice(&col);
    }
    (
        Image::from_vec(gt.width(), gt.height(), 3, out).expect("3 values per pixel"),
        counts,
    )
}

/// How many of ELAS' support points are right.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub struct SupportCounts {
    /// All support points (the added image corners included).
    pub points: usize,
    /// Those on a pixel with GT.
    pub with_gt: usize,
    /// Those more than the threshold off the GT.
    pub wrong: usize,
}

impl SupportCounts {
    /// Wrong support points in % of those with GT (`None` without any).
    pub fn wrong_percent(&self) -> Option<f64> {
        (self.with_gt > 0).then(|| 100.0 * self.wrong as f64 / self.with_gt as f64)
    }
}

/// ELAS' support points over the (dimmed, grey) first image, each a 3×3 dot: green within
/// `threshold` of the GT disparity, red beyond it, yellow where the GT has no value (all yellow
/// without GT). Shows where a descriptor's matches seed ELAS' plane prior, and where they
/// mislead it.
pub fn support_overlay(
    image: &Image<f32>,
    support: &[crate::matching::elas::SupportPoint],
    gt: Option<&Image<f32>>,
    threshold: f32,
) -> (Image<u8>, SupportCounts) {
    let (w, h) = image.size();
    let grey = image.to_gray_u8();
    let mut out = Vec::with_capacity(w * h * 3);
    for &g in grey.as_slice() {
        let v = (u16::from(g) * 5 / 8) as u8;
        out.extend_from_slice(&[v, v, v]);
    }
    let mut counts = SupportCounts {
        points: support.len(),
        ..SupportCounts::default()
    };
    for p in support {
        if !(p.x.is_finite() && p.y.is_finite() && p.x >= 0.0 && p.y >= 0.0) {
            continue;
        }
        let (x0, y0) = (p.x.round() as usize, p.y.round() as usize);
        if x0 >= w || y0 >= h {
            continue;
        }
        let g = gt
            .filter(|g| g.size() == (w, h))
            .map(|g| g.get(x0, y0, 0))
            .filter(|v| v.is_finite());
        let colour = match g {
            Some(g) => {
                counts.with_gt += 1;
                if (g - p.d).abs() > threshold {
                    counts.wrong += 1;
                    [235, 40, 40]
                } else {
                    [40, 220, 60]
                }
            }
            None => [230, 210, 40],
        };
        for y in y0.saturating_sub(1)..(y0 + 2).min(h) {
            for x in x0.saturating_sub(1)..(x0 + 2).min(w) {
                out[(y * w + x) * 3..][..3].copy_from_slice(&colour);
            }
        }
    }
    (
        Image::from_vec(w, h, 3, out).expect("3 values per pixel"),
        counts,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::descriptor::{Census, Descriptor, Distance};

    fn float_map(
        w: usize,
        h: usize,
        dim: usize,
        f: impl Fn(usize, usize, usize) -> f32,
    ) -> FeatureMap {
        FeatureMap {
            features: Features::Float(Image::from_fn(w, h, dim, f).expect("size")),
            distance: Distance::L2,
            native_elas_costs: false,
        }
    }

    fn texture(w: usize, h: usize) -> Image<f32> {
        Image::from_fn(w, h, 1, |x, y, _| crate::imgproc::noise(x, y, 0)).expect("size")
    }

    #[test]
    fn pca_finds_the_dominant_direction_and_shares_it() {
        // Variance mostly along (1, 1, 0, 0) / sqrt 2, then along channel 2, then 3.
        let m = float_map(40, 30, 4, |x, y, c| match c {
            0 | 1 => x as f32 * 0.5,
            2 => y as f32 * 0.3,
            _ => ((x * 7 + y * 3) % 5) as f32 * 0.1,
        });
        let pca = Pca::fit(&[&m, &m], 2000, 1).expect("fit");
        let c0 = &pca.components[0];
        let s = std::f32::consts::FRAC_1_SQRT_2;
        assert!(
            (c0[0] - s).abs() < 1e-3 && (c0[1] - s).abs() < 1e-3,
            "{c0:?}"
        );
        assert!(pca.components[1][2].abs() > 0.99, "{:?}", pca.components[1]);
        assert!(pca.variances[0] > pca.variances[1] && pca.variances[1] > pca.variances[2]);
        let rgb = pca.to_rgb(&m);
        // Red rises with x, green with y.
        assert!(rgb.get(35, 15, 0) > rgb.get(5, 15, 0) + 100);
        assert!(rgb.get(20, 25, 1) > rgb.get(20, 3, 1) + 100);
    }

    #[test]
    fn pca_works_on_binary_codes() {
        let img = texture(48, 32);
        let f = Census::default().describe(&img).expect("census");
        let pca = Pca::fit(&[&f], 1500, 0).expect("fit");
        assert_eq!(pca.components.len(), 3);
        let rgb = pca.to_rgb(&f);
        let distinct: std::collections::HashSet<_> = rgb
            .as_slice()
            .chunks_exact(3)
            .map(|p| [p[0], p[1], p[2]])
            .collect();
        assert!(distinct.len() > 50, "{} colours", distinct.len());
    }

    #[test]
    fn stereo_cost_curve_has_its_minimum_at_the_true_shift() {
        let img = texture(80, 20);
        let shift = 7;
        let right =
            Image::from_fn(80, 20, 1, |x, y, _| img.get((x + shift).min(79), y, 0)).expect("size");
        let c = Census::default();
        let (fl, fr) = (c.describe(&img).expect("l"), c.describe(&right).expect("r"));
        let curve = stereo_cost_curve(&fl, &fr, 40, 10, 16);
        assert_eq!(curve.len(), 17);
        assert_eq!(argmin(&curve).map(|m| m.0), Some(shift));
        assert!(stereo_cost_curve(&fl, &fr, 3, 10, 16)[4..]
            .iter()
            .all(|v| v.is_nan()));
    }

    #[test]
    fn flow_cost_map_minimum_is_the_motion() {
        let img = texture(60, 50);
        let (du, dv) = (3isize, -2isize);
        let second = Image::from_fn(60, 50, 1, |x, y, _| {
            let sx = (x as isize - du).clamp(0, 59) as usize;
            let sy = (y as isize - dv).clamp(0, 49) as usize;
            img.get(sx, sy, 0)
        })
        .expect("size");
        let c = Census::default();
        let (f1, f2) = (
            c.describe(&img).expect("1"),
            c.describe(&second).expect("2"),
        );
        let r = 5;
        let map = flow_cost_map(&f1, &f2, 30, 25, r);
        let (best, _) = argmin(map.as_slice()).expect("finite");
        let (i, j) = (best % map.width(), best / map.width());
        assert_eq!((i as isize - r as isize, j as isize - r as isize), (du, dv));
        let corner = flow_cost_map(&f1, &f2, 0, 0, 2);
        assert!(corner.get(0, 0, 0).is_nan() && corner.get(2, 2, 0).is_finite());
    }

    #[test]
    fn difference_map_counts_fixed_and_broken() {
        let gt = Image::from_vec(4, 1, 1, vec![1.0, 2.0, 3.0, f32::NAN]).expect("gt");
        let a = Image::from_vec(4, 1, 1, vec![1.0, 9.0, 3.0, 1.0]).expect("a");
        let b = Image::from_vec(4, 1, 1, vec![9.0, 2.0, 3.0, 1.0]).expect("b");
        let (img, c) = difference_map(&a, &b, &gt, None, 3.0);
        assert_eq!(
            c,
            DifferenceCounts {
                both_good: 1,
                broken: 1,
                fixed: 1,
                both_bad: 0
            }
        );
        assert_eq!(img.pixel(0, 0), &[230, 40, 40]);
        assert_eq!(img.pixel(1, 0), &[40, 200, 60]);
        assert_eq!(img.pixel(3, 0), &[0, 0, 0]);
    }

    #[test]
    fn support_overlay_colours_and_counts_support_points() {
        use crate::matching::elas::SupportPoint;
        let img = Image::filled(20, 10, 1, 0.5f32).expect("size");
        let mut gt = Image::filled(20, 10, 1, 4.0f32).expect("size");
        gt.set(15, 5, 0, f32::NAN);
        let pts = [
            SupportPoint {
                x: 3.0,
                y: 3.0,
                d: 5.0,
            }, // within 3 px
            SupportPoint {
                x: 8.0,
                y: 6.0,
                d: 9.5,
            }, // 5.5 px off
            SupportPoint {
                x: 15.0,
                y: 5.0,
                d: 1.0,
            }, // no GT there
            SupportPoint {
                x: 40.0,
                y: 5.0,
                d: 1.0,
            }, // outside the image
        ];
        let (o, c) = support_overlay(&img, &pts, Some(&gt), 3.0);
        assert_eq!((c.points, c.with_gt, c.wrong), (4, 2, 1));
        assert_eq!(c.wrong_percent(), Some(50.0));
        assert_eq!(o.pixel(3, 3), &[40, 220, 60]);
        assert_eq!(o.pixel(9, 7), &[235, 40, 40], "the dot is 3x3");
        assert_eq!(o.pixel(15, 5), &[230, 210, 40]);
        let bg = o.pixel(0, 9)[0];
        assert!(
            bg > 0 && bg < 128 && o.pixel(0, 9).iter().all(|&v| v == bg),
            "dim grey"
        );
        let (_, none) = support_overlay(&img, &pts, None, 3.0);
        assert_eq!((none.with_gt, none.wrong_percent()), (0, None));
    }
}
