//! Edge-preserving interpolation of sparse matches into a dense flow field, after EpicFlow
//! (Revaud et al., CVPR 2015), in its fast locally-weighted affine form:
//!
//! 1. A geodesic distance on an edge map: moving from a pixel to a neighbour costs
//!    `step length * (eps + mean edge value of the two)`.
//! 2. Every pixel is assigned to its geodesically nearest match (multi-source Dijkstra: a
//!    geodesic Voronoi diagram); neighbouring cells link their matches in a graph whose edge
//!    weight is the shortest geodesic path across the shared boundary.
//! 3. For each match, its `k` nearest matches on that graph (Dijkstra) with distances `d`
//!    give a weighted least-squares affine motion, weights `exp(-kernel * d)`; with fewer
//!    than 3 usable matches or a degenerate fit, the weighted mean flow (Nadaraya-Watson).
//! 4. Every pixel takes the affine model of the match of its cell, evaluated at the pixel.
//!
//! EpicFlow uses structured-forest edges (SED), whose model is not available here. The edge
//! map we compute ([`gradient_edges`]) is the gradient magnitude of the Gaussian-smoothed
//! image (sigma 1.5, max over colour channels), divided by its 99th percentile and clipped to
//! `[0, 1]`. [`epic_interpolate`] takes any edge map, so a better detector can be plugged in.
//! EpicFlow's final variational refinement is not part of this step.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use rayon::prelude::*;

use crate::image::Image;
use crate::imgproc::{gaussian_blur, gradients};

use super::flow::FlowMatch;
use super::MatchError;

/// Parameters of [`epic_interpolate`] (defaults: EpicFlow's Sintel setting where it has one).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpicConfig {
    /// Nearest matches per affine fit. Default 100.
    pub k: usize,
    /// Kernel coefficient `a` of the weights `exp(-a d)`. Default 1.0.
    pub kernel: f32,
    /// Cost of a pixel step where there is no edge (keeps distances Euclidean in flat areas).
    /// Default 0.001.
    pub eps: f32,
    /// Locally-weighted affine fit (true, default) or weighted mean flow (false).
    pub affine: bool,
}

impl Default for EpicConfig {
    fn default() -> Self {
        Self {
            k: 100,
            kernel: 1.0,
            eps: 0.001,
            affine: true,
        }
    }
}

/// Smoothing of [`gradient_edges`].
pub const EDGE_SIGMA: f32 = 1.5;

/// The edge map used in place of SED: normalised gradient magnitude of the smoothed image.
pub fn gradient_edges(image: &Image<f32>) -> Image<f32> {
    let (w, h) = image.size();
    let smooth = gaussian_blur(image, EDGE_SIGMA);
    let mut mag = vec![0f32; w * h];
    for c in 0..image.channels() {
        let ch = Image::from_fn(w, h, 1, |x, y, _| smooth.get(x, y, c)).expect("same size");
        let (dx, dy) = gradients(&ch);
        for (m, (gx, gy)) in mag.iter_mut().zip(dx.as_slice().iter().zip(dy.as_slice())) {
            *m = m.max(gx.hypot(*gy));
        }
    }
    let mut sorted = mag.clone();
    sorted.sort_by(f32::total_cmp);
    let p99 = sorted[(sorted.len() * 99 / 100).min(sorted.len() - 1)].max(1e-6);
    Image::from_vec(
        w,
        h,
        1,
        mag.into_iter().map(|m| (m / p99).min(1.0)).collect(),
    )
    .expect("sized from the image")
}

#[derive(Clone, Copy, PartialEq)]
struct Item(f32, u32);

impl Eq for Item {}

impl Ord for Item {
    fn cmp(&self, o: &Self) -> Ordering {
        // Min-heap on the distance, ties by index for determinism.
        o.0.total_cmp(&self.0).then_with(|| o.1.cmp(&self.1))
    }
}

impl PartialOrd for Item {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}

/// Geodesic Voronoi diagram: per pixel, the nearest source and the distance to it.
fn geodesic_voronoi(
    edges: &Image<f32>,
    sources: &[(usize, usize)],
    eps: f32,
) -> (Vec<u32>, Vec<f32>) {
    let (w, h) = edges.size();
    let e = edges.as_slice();
    let mut dist = vec![f32::INFINITY; w * h];
    let mut label = vec![u32::MAX; w * h];
    let mut heap = BinaryHeap::new();
    for (k, &(x, y)) in sources.iter().enumerate() {
        let i = y * w + x;
        if dist[i] > 0.0 {
            dist[i] = 0.0;
            label[i] = k as u32;
            heap.push(Item(0.0, i as u32));
        }
    }
    const NB: [(isize, isize, f32); 8] = [
        (1, 0, 1.0),
        (-1, 0, 1.0),
        (0, 1, 1.0),
        (0, -1, 1.0),
        (1, 1, std::f32::consts::SQRT_2),
        (-1, 1, std::f32::consts::SQRT_2),
        (1, -1, std::f32::consts::SQRT_2),
        (-1, -1, std::f32::consts::SQRT_2),
    ];
    while let Some(Item(d, i)) = heap.pop() {
        let i = i as usize;
        if d > dist[i] {
            continue;
        }
        let (x, y) = ((i % w) as isize, (i / w) as isize);
        for &(dx, dy, len) in &NB {
            let (nx, ny) = (x + dx, y + dy);
            if nx < 0 || ny < 0 || nx >= w as isize || ny >= h as isize {
                continue;
            }
            let j = ny as usize * w + nx as usize;
            let nd = d + len * (eps + 0.5 * (e[i] + e[j]));
            if nd < dist[j] {
                dist[j] = nd;
                label[j] = label[i];
                heap.push(Item(nd, j as u32));
            }
        }
    }
    (label, dist)
}

/// Interpolates `matches` (positions in the first image) into a dense `width x height` flow
/// field, following `edges` (same size; values in `[0, 1]`, e.g. [`gradient_edges`]).
pub fn epic_interpolate(
    matches: &[FlowMatch],
    edges: &Image<f32>,
    config: &EpicConfig,
) -> Result<Image<f32>, MatchError> {
    let (w, h) = edges.size();
    if config.k == 0 || !(config.kernel.is_finite() && config.kernel >= 0.0) {
        return Err(MatchError::InvalidParameter {
            name: "k / kernel",
            message: "k must be at least 1 and the kernel a finite number >= 0".into(),
        });
    }
    let inside: Vec<&FlowMatch> = matches
        .iter()
        .filter(|m| {
            m.x1.is_finite()
                && m.y1.is_finite()
                && m.x2.is_finite()
                && m.y2.is_finite()
                && m.x1 >= 0.0
                && m.y1 >= 0.0
                && m.x1.round() < w as f32
                && m.y1.round() < h as f32
        })
        .collect();
    if inside.is_empty() {
        return Err(MatchError::InvalidParameter {
            name: "matches",
            message: "no match inside the image to interpolate from".into(),
        });
    }
    let sources: Vec<(usize, usize)> = inside
        .iter()
        .map(|m| (m.x1.round() as usize, m.y1.round() as usize))
        .collect();
    let (label, dist) = geodesic_voronoi(edges, &sources, config.eps);
    // Graph of neighbouring cells: the cheapest boundary crossing per pair.
    let e = edges.as_slice();
    let mut links: Vec<(u32, u32, f32)> = Vec::new();
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            for (nx, ny, len) in [
                (x + 1, y, 1.0),
                (x, y + 1, 1.0),
                (x + 1, y + 1, std::f32::consts::SQRT_2),
            ] {
                if nx >= w || ny >= h {
                    continue;
                }
                let j = ny * w + nx;
                let (a, b) = (label[i], label[j]);
                if a != b && a != u32::MAX && b != u32::MAX {
                    let d = dist[i] + dist[j] + len * (config.eps + 0.5 * (e[i] + e[j]));
                    links.push((a.min(b), a.max(b), d));
                }
            }
        }
    }
    links.sort_by(|p, q| (p.0, p.1).cmp(&(q.0, q.1)).then(p.2.total_cmp(&q.2)));
    links.dedup_by(|p, q| p.0 == q.0 && p.1 == q.1);
    let n = inside.len();
    let mut degree = vec![0usize; n + 1];
    for &(a, b, _) in &links {
        degree[a as usize + 1] += 1;
        degree[b as usize + 1] += 1;
    }
    for i in 0..n {
        degree[i + 1] += degree[i];
    }
    let offsets = degree;
    let mut fill = offsets.clone();
    let mut adj = vec![(0u32, 0f32); offsets[n]];
    for &(a, b, d) in &links {
        adj[fill[a as usize]] = (b, d);
        fill[a as usize] += 1;
        adj[fill[b as usize]] = (a, d);
        fill[b as usize] += 1;
    }
    // One model per match: [a_x, a_y, a_1] for u and for v.
    let models: Vec<[[f64; 3]; 2]> = (0..n)
        .into_par_iter()
        .map_init(
            || (vec![f32::INFINITY; n], Vec::<u32>::new(), BinaryHeap::new()),
            |(best, touched, heap), s| {
                let mut found: Vec<(u32, f32)> = Vec::with_capacity(config.k);
                heap.clear();
                best[s] = 0.0;
                touched.push(s as u32);
                heap.push(Item(0.0, s as u32));
                while let Some(Item(d, i)) = heap.pop() {
                    if d > best[i as usize] {
                        continue;
                    }
                    found.push((i, d));
                    if found.len() >= config.k {
                        break;
                    }
                    for &(j, wd) in &adj[offsets[i as usize]..offsets[i as usize + 1]] {
                        let nd = d + wd;
                        if nd < best[j as usize] {
                            if best[j as usize].is_infinite() {
                                touched.push(j);
                            }
                            best[j as usize] = nd;
                            heap.push(Item(nd, j));
                        }
                    }
                }
                for &t in touched.iter() {
                    best[t as usize] = f32::INFINITY;
                }
                touched.clear();
                fit(&found, &inside, config)
            },
        )
        .collect();
    let mut out = vec![f32::NAN; w * h * 2];
    out.par_chunks_mut(w * 2).enumerate().for_each(|(y, row)| {
        for x in 0..w {
            let l = label[y * w + x];
            if l == u32::MAX {
                continue;
            }
            let m = &models[l as usize];
            let (xf, yf) = (x as f64, y as f64);
            row[2 * x] = (m[0][0] * xf + m[0][1] * yf + m[0][2]) as f32;
            row[2 * x + 1] = (m[1][0] * xf + m[1][1] * yf + m[1][2]) as f32;
        }
    });
    Image::from_vec(w, h, 2, out).map_err(|e| MatchError::Incompatible(e.to_string()))
}

/// Weighted affine (or mean) motion of the matches `found` (index, geodesic distance).
fn fit(found: &[(u32, f32)], matches: &[&FlowMatch], config: &EpicConfig) -> [[f64; 3]; 2] {
    let weight = |d: f32| f64::from((-config.kernel * d).exp()).max(1e-12);
    let (mut sw, mut su, mut sv) = (0f64, 0f64, 0f64);
    for &(i, d) in found {
        let m = matches[i as usize];
        let wgt = weight(d);
        let f = m.flow();
        sw += wgt;
        su += wgt * f64::from(f[0]);
        sv += wgt * f64::from(f[1]);
    }
    let mean = [[0.0, 0.0, su / sw], [0.0, 0.0, sv / sw]];
    if !config.affine || found.len() < 3 {
        return mean;
    }
    // Normal equations of sum w (a·[x y 1] - u)², centred for conditioning.
    let (mut cx, mut cy) = (0f64, 0f64);
    for &(i, d) in found {
        let m = matches[i as usize];
        let wgt = weight(d);
        cx += wgt * f64::from(m.x1);
        cy += wgt * f64::from(m.y1);
    }
    cx /= sw;
    cy /= sw;
    let mut a = [[0f64; 3]; 3];
    let mut bu = [0f64; 3];
    let mut bv = [0f64; 3];
    for &(i, d) in found {
        let m = matches[i as usize];
        let wgt = weight(d);
        let p = [f64::from(m.x1) - cx, f64::from(m.y1) - cy, 1.0];
        let f = m.flow();
        for r in 0..3 {
            for c in 0..3 {
                a[r][c] += wgt * p[r] * p[c];
            }
            bu[r] += wgt * p[r] * f64::from(f[0]);
            bv[r] += wgt * p[r] * f64::from(f[1]);
        }
    }
    let (Some(pu), Some(pv)) = (solve3(a, bu), solve3(a, bv)) else {
        return mean;
    };
    // Back from centred coordinates: u = px (x - cx) + py (y - cy) + p1.
    let un = |p: [f64; 3]| [p[0], p[1], p[2] - p[0] * cx - p[1] * cy];
    let model = [un(pu), un(pv)];
    if model.iter().flatten().all(|v| v.is_finite()) {
        model
    } else {
        mean
    }
}

/// Solves a symmetric 3×3 system by Cramer's rule; `None` when (nearly) singular.
fn solve3(a: [[f64; 3]; 3], b: [f64; 3]) -> Option<[f64; 3]> {
    let det = |m: [[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(a);
    let scale = a[0][0] * a[1][1] * a[2][2];
    if d.is_nan() || d.abs() <= 1e-9 * scale.abs().max(1e-12) {
        return None;
    }
    let mut x = [0f64; 3];
    for (k, xk) in x.iter_mut().enumerate() {
        let mut m = a;
        for r in 0..3 {
            m[r][k] = b[r];
        }
        *xk = det(m) / d;
    }
    Some(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reproduces_a_piecewise_affine_field() -> Result<(), Box<dyn std::error::Error>> {
        // Two regions split by a strong edge at x = 60; a different affine motion in each.
        let (w, h) = (120, 90);
        let image = Image::from_fn(w, h, 1, |x, _, _| if x < 60 { 0.2 } else { 0.8 })?;
        let motion = |x: f32, y: f32| -> [f32; 2] {
            if x < 60.0 {
                [1.0 + 0.02 * x - 0.01 * y, -2.0 + 0.015 * y]
            } else {
                [-4.0 + 0.01 * y, 3.0 - 0.02 * x]
            }
        };
        let mut matches = Vec::new();
        for y in (1..h).step_by(4) {
            for x in (1..w).step_by(4) {
                if (56..=63).contains(&x) {
                    continue; // no matches on the edge itself
                }
                let f = motion(x as f32, y as f32);
                matches.push(FlowMatch {
                    x1: x as f32,
                    y1: y as f32,
                    x2: x as f32 + f[0],
                    y2: y as f32 + f[1],
                });
            }
        }
        let edges = gradient_edges(&image);
        let dense = epic_interpolate(&matches, &edges, &EpicConfig::default())?;
        let mut worst = 0f32;
        for y in 0..h {
            for x in 0..w {
                if (57..=62).contains(&x) {
                    continue;
                }
                let g = motion(x as f32, y as f32);
                let f = dense.pixel(x, y);
                worst = worst.max((f[0] - g[0]).hypot(f[1] - g[1]));
            }
        }
        assert!(worst < 0.05, "largest error {worst} px away from the edge");
        // Without edges the two motions blend across the boundary: the edge map matters.
        let flat = Image::filled(w, h, 1, 0.0f32)?;
        let blurred = epic_interpolate(&matches, &flat, &EpicConfig::default())?;
        let g = motion(54.0, 45.0);
        let f = blurred.pixel(54, 45);
        assert!((f[0] - g[0]).hypot(f[1] - g[1]) > 0.05);
        Ok(())
    }

    #[test]
    fn no_matches_is_an_error() -> Result<(), crate::image::ImageError> {
        let edges = Image::filled(8, 8, 1, 0.0f32)?;
        assert!(epic_interpolate(&[], &edges, &EpicConfig::default()).is_err());
        let outside = [FlowMatch {
            x1: 50.0,
            y1: 1.0,
            x2: 0.0,
            y2: 0.0,
        }];
        assert!(epic_interpolate(&outside, &edges, &EpicConfig::default()).is_err());
        Ok(())
    }

    #[test]
    fn one_match_gives_its_flow_everywhere() -> Result<(), Box<dyn std::error::Error>> {
        let edges = Image::filled(10, 6, 1, 0.3f32)?;
        let m = [FlowMatch {
            x1: 2.0,
            y1: 3.0,
            x2: 5.0,
            y2: 1.0,
        }];
        let d = epic_interpolate(&m, &edges, &EpicConfig::default())?;
        assert!(d
            .as_slice()
            .chunks_exact(2)
            .all(|p| (p[0] - 3.0).abs() < 1e-5 && (p[1] + 2.0).abs() < 1e-5));
        Ok(())
    }
}
