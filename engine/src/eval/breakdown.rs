//! Where a matcher's outliers are: the GT pixels of a scene split into bins by a property of
//! the pixel, with the error metrics of every bin — the "why" behind a change of `bad3_all`.
//!
//! Four criteria, each read off the scene, never off an estimate, so every descriptor and
//! matcher is binned alike:
//! * [`Criterion::Texture`]: the first image's texture around the pixel, the mean gradient
//!   magnitude (central differences of the grey image, in grey levels of 0–255 per pixel) over
//!   a square window. Learned descriptors are expected to help most where this is low.
//! * [`Criterion::Edges`]: the chessboard distance to the nearest GT discontinuity, a GT pixel
//!   whose GT differs from an 8-neighbour's by more than [`BreakdownConfig::edge_jump`] (both
//!   sides of a jump are marked; only neighbours with GT count, so sparse GT such as KITTI's
//!   finds the jumps it samples). A large receptive field is expected to cost most near them
//!   (foreground fattening).
//! * [`Criterion::Magnitude`]: the GT disparity or flow length.
//! * [`Criterion::Border`]: the distance to the nearest image border, in pixels: the left or
//!   right one for disparity (the rows of a rectified pair are cut alike in both views), any of
//!   the four for flow. A descriptor whose receptive field reaches past the border sees padding
//!   there, and the two views' paddings differ where the match lies closer to the border than
//!   the pixel (SDC: 40 px of its 81-px field, plus the disparity).
//!
//! Bin `i` of a criterion holds the values `edges[i-1] <= v < edges[i]` (the first bin from
//! 0, the last one up to infinity). [`pool`] adds the bins of several scenes by their pixel
//! counts.

use thiserror::Error;

use crate::eval::metrics::{self, ErrorMetrics};
use crate::image::{Image, ImageError, Mask};
use crate::scene::Scene;

/// Errors of a breakdown.
#[derive(Debug, Error)]
pub enum BreakdownError {
    #[error("breakdown: {0}")]
    Config(String),
    #[error("breakdown: {0}")]
    Image(#[from] ImageError),
}

/// What a breakdown bins pixels by.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Criterion {
    Texture,
    Edges,
    Magnitude,
    Border,
}

impl Criterion {
    pub const ALL: [Criterion; 4] = [
        Criterion::Texture,
        Criterion::Edges,
        Criterion::Magnitude,
        Criterion::Border,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Criterion::Texture => "texture",
            Criterion::Edges => "edges",
            Criterion::Magnitude => "magnitude",
            Criterion::Border => "border",
        }
    }

    /// What the bin values are, for table headings.
    pub fn title(self) -> &'static str {
        match self {
            Criterion::Texture => "image texture (mean |gradient|, grey levels / px)",
            Criterion::Edges => "distance to a GT discontinuity (px)",
            Criterion::Magnitude => "GT disparity / flow length (px)",
            Criterion::Border => "distance to the image border (px; left / right for disparity)",
        }
    }
}

/// Parameters of a breakdown. The defaults split the 94 real scenes of the project's data into
/// bins that each hold a sizeable share of their pixels (README, "Where a descriptor helps").
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BreakdownConfig {
    /// Radius of the square window the texture is averaged over. Default 3 (7×7 pixels).
    pub texture_radius: usize,
    /// Upper edges of the texture bins (grey levels / px), increasing. Default `[2, 5, 10]`.
    pub texture_edges: Vec<f32>,
    /// A GT difference between 8-neighbours above this marks a discontinuity (px). Default 2.
    pub edge_jump: f32,
    /// Upper edges of the distance bins (px), increasing. Default `[2, 5, 10]`: at a
    /// discontinuity (0–1 px), 2–4, 5–9 and 10 or more pixels away.
    pub edge_edges: Vec<f32>,
    /// Upper edges of the GT magnitude bins (px), increasing. Default `[10, 25, 50]`.
    pub magnitude_edges: Vec<f32>,
    /// Upper edges of the border-distance bins (px), increasing. Default `[20, 40, 80]`: half
    /// of SDC's receptive field is 40 px.
    #[serde(default = "default_border_edges")]
    pub border_edges: Vec<f32>,
}

fn default_border_edges() -> Vec<f32> {
    vec![20.0, 40.0, 80.0]
}

impl Default for BreakdownConfig {
    fn default() -> Self {
        Self {
            texture_radius: 3,
            texture_edges: vec![2.0, 5.0, 10.0],
            edge_jump: 2.0,
            edge_edges: vec![2.0, 5.0, 10.0],
            magnitude_edges: vec![10.0, 25.0, 50.0],
            border_edges: default_border_edges(),
        }
    }
}

/// At most this many bins per criterion (they are stored as bytes).
pub const MAX_BINS: usize = 32;

impl BreakdownConfig {
    /// The bin edges of `criterion`.
    pub fn edges(&self, criterion: Criterion) -> &[f32] {
        match criterion {
            Criterion::Texture => &self.texture_edges,
            Criterion::Edges => &self.edge_edges,
            Criterion::Magnitude => &self.magnitude_edges,
            Criterion::Border => &self.border_edges,
        }
    }

    /// Refuses edges that are not positive, finite and increasing, too many bins, a jump that
    /// is not positive and a window radius over 64.
    pub fn validate(&self) -> Result<(), BreakdownError> {
        for c in Criterion::ALL {
            let e = self.edges(c);
            if e.len() + 1 > MAX_BINS {
                return Err(BreakdownError::Config(format!(
                    "{} bins of {}: at most {MAX_BINS}",
                    e.len() + 1,
                    c.name()
                )));
            }
            let increasing = e.windows(2).all(|w| w[0] < w[1]);
            if !increasing || e.iter().any(|v| !v.is_finite() || *v <= 0.0) {
                return Err(BreakdownError::Config(format!(
                    "the {} bin edges {e:?} must be positive, finite and increasing",
                    c.name()
                )));
            }
        }
        if !(self.edge_jump.is_finite() && self.edge_jump > 0.0) {
            return Err(BreakdownError::Config(format!(
                "edge_jump {} must be a positive number of pixels",
                self.edge_jump
            )));
        }
        if self.texture_radius > 64 {
            return Err(BreakdownError::Config(format!(
                "texture_radius {} is over 64",
                self.texture_radius
            )));
        }
        Ok(())
    }
}

/// The label of bin `i` of `edges`: `< 2`, `2–5`, `≥ 10`.
pub fn bin_label(edges: &[f32], i: usize) -> String {
    match (i.checked_sub(1).map(|j| edges[j]), edges.get(i)) {
        (None, Some(hi)) => format!("< {hi}"),
        (Some(lo), Some(hi)) => format!("{lo}–{hi}"),
        (Some(lo), None) => format!("≥ {lo}"),
        (None, None) => "all".to_string(),
    }
}

/// The bin of `v` among `edges` (a NaN falls in the last bin).
fn bin_of(edges: &[f32], v: f32) -> u8 {
    // `MAX_BINS` bounds the count (checked by `validate`).
    edges.iter().take_while(|&&e| v >= e).count() as u8
}

/// One bin's metrics.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BinMetrics {
    /// `< 2`, `2–5`, `≥ 10` (in the criterion's unit).
    pub label: String,
    /// Lower edge (inclusive).
    pub lo: f32,
    /// Upper edge (exclusive); `None` for the last bin.
    pub hi: Option<f32>,
    /// % of the evaluated GT pixels that fall in this bin.
    pub share: f64,
    /// The bin's metrics; `None` when no GT pixel falls in it.
    pub metrics: Option<ErrorMetrics>,
    /// The metrics of its non-occluded pixels, where the scene has an occlusion mask (texture
    /// and discontinuities without the occlusions they border).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noc: Option<ErrorMetrics>,
}

/// One criterion's bins.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Breakdown {
    pub criterion: Criterion,
    pub bins: Vec<BinMetrics>,
}

impl Breakdown {
    /// The bins of `metrics` (one per bin of `edges`) and of their non-occluded pixels.
    fn new(
        criterion: Criterion,
        edges: &[f32],
        metrics: Vec<Option<ErrorMetrics>>,
        noc: Option<Vec<Option<ErrorMetrics>>>,
    ) -> Self {
        let total: usize = metrics.iter().flatten().map(|m| m.gt_pixels).sum();
        let mut noc = noc.map(Vec::into_iter);
        let bins = metrics
            .into_iter()
            .enumerate()
            .map(|(i, m)| BinMetrics {
                noc: noc.as_mut().and_then(Iterator::next).flatten(),
                label: bin_label(edges, i),
                lo: i.checked_sub(1).map_or(0.0, |j| edges[j]),
                hi: edges.get(i).copied(),
                share: match (&m, total) {
                    (Some(m), t) if t > 0 => 100.0 * m.gt_pixels as f64 / t as f64,
                    _ => 0.0,
                },
                metrics: m,
            })
            .collect();
        Self { criterion, bins }
    }
}

/// The bins of a scene's pixels under every criterion (computed once per scene, used for every
/// estimate of it).
#[derive(Debug, Clone)]
pub struct PixelClasses {
    width: usize,
    height: usize,
    edges: Vec<(Criterion, Vec<f32>)>,
    /// Per criterion, each pixel's bin.
    class: Vec<Vec<u8>>,
}

impl PixelClasses {
    /// Bins the pixels of `image` (the reference view, any channel count) and its ground truth
    /// `gt` (1 channel: disparity, 2: flow; NaN = none).
    pub fn new(
        image: &Image<f32>,
        gt: &Image<f32>,
        config: &BreakdownConfig,
    ) -> Result<Self, BreakdownError> {
        config.validate()?;
        image.check_same_size(gt)?;
        let texture = texture(image, config.texture_radius);
        let distance = edge_distance(gt, config.edge_jump);
        let magnitude: Vec<f32> = gt
            .as_slice()
            .chunks_exact(gt.channels())
            .map(|g| g.iter().map(|v| f64::from(*v).powi(2)).sum::<f64>().sqrt() as f32)
            .collect();
        let mut class = Vec::new();
        let mut edges = Vec::new();
        for c in Criterion::ALL {
            let e = config.edges(c);
            let bins: Vec<u8> = match c {
                Criterion::Texture => texture.as_slice().iter().map(|&v| bin_of(e, v)).collect(),
                Criterion::Edges => distance.iter().map(|&d| bin_of(e, d as f32)).collect(),
                Criterion::Magnitude => magnitude.iter().map(|&v| bin_of(e, v)).collect(),
                Criterion::Border => border_distance(gt.width(), gt.height(), gt.channels() == 1)
                    .map(|d| bin_of(e, d as f32))
                    .collect(),
            };
            class.push(bins);
            edges.push((c, e.to_vec()));
        }
        Ok(Self {
            width: gt.width(),
            height: gt.height(),
            edges,
            class,
        })
    }

    /// The classes of a scene's first image and ground truth; `None` without ground truth.
    pub fn of_scene(
        scene: &Scene,
        config: &BreakdownConfig,
    ) -> Result<Option<Self>, BreakdownError> {
        scene
            .gt
            .as_ref()
            .map(|gt| Self::new(&scene.first, gt, config))
            .transpose()
    }

    /// Width of the image the classes were made from.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Each pixel's bin under `criterion` (row-major).
    pub fn bins(&self, criterion: Criterion) -> Option<&[u8]> {
        let i = self.edges.iter().position(|(c, _)| *c == criterion)?;
        Some(&self.class[i])
    }

    /// The breakdown of `est` against `gt` (the ground truth these classes were made from),
    /// leaving out pixels `valid` excludes; with `noc` (`true` = not occluded), each bin's
    /// non-occluded pixels too.
    pub fn breakdown(
        &self,
        est: &Image<f32>,
        gt: &Image<f32>,
        valid: Option<&Mask>,
        noc: Option<&Mask>,
        threshold: f32,
    ) -> Result<Vec<Breakdown>, BreakdownError> {
        if gt.size() != (self.width, self.height) {
            return Err(BreakdownError::Config(format!(
                "ground truth of {}x{} for classes of {}x{}",
                gt.width(),
                gt.height(),
                self.width,
                self.height
            )));
        }
        // The non-occluded pixels that `valid` keeps.
        let visible = match noc {
            Some(n) => {
                n.check_same_size(gt)?;
                Some(Image::from_fn(gt.width(), gt.height(), 1, |x, y, _| {
                    n.get(x, y, 0) && valid.is_none_or(|v| v.get(x, y, 0))
                })?)
            }
            None => None,
        };
        self.edges
            .iter()
            .zip(&self.class)
            .map(|((c, e), class)| {
                let n = e.len() + 1;
                let m = metrics::evaluate_classes(est, gt, valid, class, n, threshold)?;
                let noc = visible
                    .as_ref()
                    .map(|v| metrics::evaluate_classes(est, gt, Some(v), class, n, threshold))
                    .transpose()?;
                Ok(Breakdown::new(*c, e, m, noc))
            })
            .collect()
    }

    /// [`Self::breakdown`] with the scene's ground truth and valid mask; `None` without GT.
    pub fn of_estimate(
        &self,
        scene: &Scene,
        est: &Image<f32>,
        threshold: f32,
    ) -> Result<Option<Vec<Breakdown>>, BreakdownError> {
        scene
            .gt
            .as_ref()
            .map(|gt| {
                let (valid, noc) = (scene.valid.as_ref(), scene.noc.as_ref());
                self.breakdown(est, gt, valid, noc, threshold)
            })
            .transpose()
    }
}

/// The breakdown of `est` on `scene` with `config` (`None` without ground truth); for one
/// estimate. Several estimates of one scene share a [`PixelClasses`].
pub fn of_scene(
    scene: &Scene,
    est: &Image<f32>,
    config: &BreakdownConfig,
    threshold: f32,
) -> Result<Option<Vec<Breakdown>>, BreakdownError> {
    match PixelClasses::of_scene(scene, config)? {
        Some(c) => c.of_estimate(scene, est, threshold),
        None => Ok(None),
    }
}

/// The bins of several breakdowns (e.g. one per scene, same criteria and edges) added up by
/// their pixel counts. Breakdowns with other criteria or bin labels than the first are
/// refused.
pub fn pool<'a>(
    parts: impl IntoIterator<Item = &'a [Breakdown]>,
) -> Result<Vec<Breakdown>, BreakdownError> {
    let parts: Vec<&[Breakdown]> = parts.into_iter().collect();
    let Some(first) = parts.first() else {
        return Ok(Vec::new());
    };
    let mut out = Vec::new();
    for (k, b) in first.iter().enumerate() {
        let mut per_bin: Vec<Vec<&ErrorMetrics>> = vec![Vec::new(); b.bins.len()];
        let mut per_bin_noc: Vec<Vec<&ErrorMetrics>> = vec![Vec::new(); b.bins.len()];
        for p in &parts {
            let other = p.get(k).filter(|o| {
                o.criterion == b.criterion
                    && o.bins.len() == b.bins.len()
                    && o.bins.iter().zip(&b.bins).all(|(x, y)| x.label == y.label)
            });
            let Some(other) = other else {
                return Err(BreakdownError::Config(format!(
                    "breakdowns with other {} bins cannot be pooled",
                    b.criterion.name()
                )));
            };
            for ((slot, noc), bin) in per_bin.iter_mut().zip(&mut per_bin_noc).zip(&other.bins) {
                slot.extend(bin.metrics.as_ref());
                noc.extend(bin.noc.as_ref());
            }
        }
        // Non-occluded metrics only where every scene has them (an occlusion mask).
        let every_noc = parts
            .iter()
            .all(|p| p[k].bins.iter().any(|b| b.noc.is_some()));
        let metrics: Vec<Option<ErrorMetrics>> = per_bin
            .iter()
            .map(|ms| metrics::pool(ms.iter().copied()))
            .collect();
        let total: usize = metrics.iter().flatten().map(|m| m.gt_pixels).sum();
        let bins = b
            .bins
            .iter()
            .zip(metrics)
            .zip(&per_bin_noc)
            .map(|((bin, m), noc)| BinMetrics {
                noc: every_noc
                    .then(|| metrics::pool(noc.iter().copied()))
                    .flatten(),
                share: match (&m, total) {
                    (Some(m), t) if t > 0 => 100.0 * m.gt_pixels as f64 / t as f64,
                    _ => 0.0,
                },
                metrics: m,
                ..bin.clone()
            })
            .collect();
        out.push(Breakdown {
            criterion: b.criterion,
            bins,
        });
    }
    Ok(out)
}

/// Each pixel's distance (row-major) to the nearest image border of a `w x h` image: to the
/// left or right one when `horizontal_only` (disparity), to any of the four otherwise (flow).
pub fn border_distance(w: usize, h: usize, horizontal_only: bool) -> impl Iterator<Item = usize> {
    (0..h).flat_map(move |y| {
        (0..w).map(move |x| {
            let across = x.min(w - 1 - x);
            if horizontal_only {
                across
            } else {
                across.min(y.min(h - 1 - y))
            }
        })
    })
}

/// The mean gradient magnitude of `image`'s grey version (0–255 scale) over the
/// `(2r+1)²` window around each pixel, clipped at the borders (an integral image).
pub fn texture(image: &Image<f32>, r: usize) -> Image<f32> {
    let gray = image.to_gray();
    let (w, h) = gray.size();
    let (dx, dy) = crate::imgproc::gradients(&gray);
    let mag: Vec<f64> = dx
        .as_slice()
        .iter()
        .zip(dy.as_slice())
        .map(|(a, b)| f64::from(a.hypot(*b)) * 255.0)
        .collect();
    // integral[(y + 1) * (w + 1) + x + 1] = sum of mag over [0, x] x [0, y].
    let mut integral = vec![0f64; (w + 1) * (h + 1)];
    for y in 0..h {
        let mut row = 0.0;
        for x in 0..w {
            row += mag[y * w + x];
            integral[(y + 1) * (w + 1) + x + 1] = integral[y * (w + 1) + x + 1] + row;
        }
    }
    Image::from_fn(w, h, 1, |x, y, _| {
        let (x0, y0) = (x.saturating_sub(r), y.saturating_sub(r));
        let (x1, y1) = ((x + r + 1).min(w), (y + r + 1).min(h));
        let at = |x: usize, y: usize| integral[y * (w + 1) + x];
        let sum = at(x1, y1) - at(x0, y1) - at(x1, y0) + at(x0, y0);
        (sum / ((x1 - x0) * (y1 - y0)) as f64) as f32
    })
    .expect("the image's size")
}

/// Per pixel, the chessboard distance to the nearest GT discontinuity (`u32::MAX` when the GT
/// has none): a GT pixel whose value differs from an 8-neighbour's with GT by more than
/// `jump` (the Euclidean norm of the difference for flow).
pub fn edge_distance(gt: &Image<f32>, jump: f32) -> Vec<u32> {
    let (w, h, c) = (gt.width(), gt.height(), gt.channels());
    let g = gt.as_slice();
    let px = |i: usize| &g[i * c..(i + 1) * c];
    let has = |i: usize| px(i).iter().all(|v| v.is_finite());
    let jump2 = f64::from(jump) * f64::from(jump);
    const FAR: u32 = u32::MAX;
    let mut dist = vec![FAR; w * h];
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if !has(i) {
                continue;
            }
            // The four neighbours ahead (right, and the row below): each pair once, both ends
            // marked.
            for (ox, oy) in [(1isize, 0isize), (-1, 1), (0, 1), (1, 1)] {
                let (nx, ny) = (x as isize + ox, y as isize + oy);
                if nx < 0 || nx >= w as isize || ny >= h as isize {
                    continue;
                }
                let j = ny as usize * w + nx as usize;
                if !has(j) {
                    continue;
                }
                let d2: f64 = px(i)
                    .iter()
                    .zip(px(j))
                    .map(|(a, b)| (f64::from(*a) - f64::from(*b)).powi(2))
                    .sum();
                if d2 > jump2 {
                    dist[i] = 0;
                    dist[j] = 0;
                }
            }
        }
    }
    // Two passes of the chessboard distance transform.
    let step = |d: u32| d.saturating_add(1);
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let mut d = dist[i];
            if x > 0 {
                d = d.min(step(dist[i - 1]));
            }
            if y > 0 {
                let up = i - w;
                d = d.min(step(dist[up]));
                if x > 0 {
                    d = d.min(step(dist[up - 1]));
                }
                if x + 1 < w {
                    d = d.min(step(dist[up + 1]));
                }
            }
            dist[i] = d;
        }
    }
    for y in (0..h).rev() {
        for x in (0..w).rev() {
            let i = y * w + x;
            let mut d = dist[i];
            if x + 1 < w {
                d = d.min(step(dist[i + 1]));
            }
            if y + 1 < h {
                let down = i + w;
                d = d.min(step(dist[down]));
                if x + 1 < w {
                    d = d.min(step(dist[down + 1]));
                }
                if x > 0 {
                    d = d.min(step(dist[down - 1]));
                }
            }
            dist[i] = d;
        }
    }
    dist
}

#[cfg(test)]
mod tests {
    use super::*;

    fn img(w: usize, h: usize, c: usize, v: Vec<f32>) -> Image<f32> {
        Image::from_vec(w, h, c, v).expect("test sizes are right")
    }

    #[test]
    fn labels_and_bins_follow_the_edges() {
        let e = [2.0, 5.0, 10.0];
        assert_eq!(bin_label(&e, 0), "< 2");
        assert_eq!(bin_label(&e, 1), "2–5");
        assert_eq!(bin_label(&e, 3), "≥ 10");
        assert_eq!(bin_of(&e, 0.0), 0);
        assert_eq!(bin_of(&e, 1.99), 0);
        assert_eq!(bin_of(&e, 2.0), 1);
        assert_eq!(bin_of(&e, 9.0), 2);
        assert_eq!(bin_of(&e, 10.0), 3);
        assert_eq!(bin_of(&e, f32::INFINITY), 3);
    }

    #[test]
    fn bad_configs_are_refused() {
        let mut c = BreakdownConfig {
            texture_edges: vec![5.0, 2.0],
            ..BreakdownConfig::default()
        };
        assert!(c.validate().is_err());
        c.texture_edges = vec![f32::NAN];
        assert!(c.validate().is_err());
        c.texture_edges = vec![1.0; 0];
        assert!(c.validate().is_ok());
        c.edge_jump = 0.0;
        assert!(c.validate().is_err());
        c.edge_jump = 1.0;
        c.magnitude_edges = (1..=40).map(|v| v as f32).collect();
        assert!(c.validate().is_err());
    }

    #[test]
    fn edge_distance_of_a_step() {
        // Disparity 10 on the left 4 columns, 20 on the right 4: the jump is between x = 3
        // and x = 4; the chessboard distance grows by one per column away from it.
        let (w, h) = (8, 3);
        let gt = Image::from_fn(w, h, 1, |x, _, _| if x < 4 { 10.0 } else { 20.0 }).expect("size");
        let d = edge_distance(&gt, 2.0);
        for y in 0..h {
            let row: Vec<u32> = d[y * w..(y + 1) * w].to_vec();
            assert_eq!(row, vec![3, 2, 1, 0, 0, 1, 2, 3]);
        }
        // A smooth ramp (1 px per column) under the jump threshold has no discontinuity.
        let ramp = Image::from_fn(w, h, 1, |x, _, _| x as f32).expect("size");
        assert!(edge_distance(&ramp, 2.0).iter().all(|&v| v == u32::MAX));
    }

    #[test]
    fn edge_distance_skips_pixels_without_gt_and_reads_flow_norms() {
        // Flow: (0, 0) then (0, 3) — a jump of 3 px in v only; a NaN column between does not
        // count as a neighbour.
        let gt = img(3, 1, 2, vec![0.0, 0.0, f32::NAN, f32::NAN, 0.0, 3.0]);
        assert!(edge_distance(&gt, 2.0).iter().all(|&v| v == u32::MAX));
        let gt = img(2, 1, 2, vec![0.0, 0.0, 0.0, 3.0]);
        assert_eq!(edge_distance(&gt, 2.0), vec![0, 0]);
        assert_eq!(edge_distance(&gt, 3.5), vec![u32::MAX, u32::MAX]);
    }

    #[test]
    fn texture_is_zero_on_flat_and_positive_on_a_ramp() {
        let flat = img(6, 6, 1, vec![0.5; 36]);
        assert!(texture(&flat, 2).as_slice().iter().all(|&v| v == 0.0));
        // A horizontal ramp of 1/255 per pixel: gradient magnitude 1 grey level per pixel
        // inside (one-sided halves at the borders).
        let ramp = Image::from_fn(9, 5, 1, |x, _, _| x as f32 / 255.0).expect("size");
        let t = texture(&ramp, 1);
        assert!((t.get(4, 2, 0) - 1.0).abs() < 1e-4, "{}", t.get(4, 2, 0));
    }

    #[test]
    fn border_distance_counts_to_the_nearest_side() -> Result<(), BreakdownError> {
        // 7x5: disparity looks at the left and right borders only, flow at all four.
        let d: Vec<usize> = border_distance(7, 5, true).collect();
        assert_eq!(&d[..7], &[0, 1, 2, 3, 2, 1, 0]);
        assert_eq!(&d[14..21], &[0, 1, 2, 3, 2, 1, 0], "rows alike");
        let f: Vec<usize> = border_distance(7, 5, false).collect();
        assert_eq!(&f[..7], &[0; 7], "the top row");
        assert_eq!(
            &f[14..21],
            &[0, 1, 2, 2, 2, 1, 0],
            "the middle row: 2 from top and bottom"
        );
        // Binned with edges [2]: a disparity GT puts columns 2–4 in the second bin; a flow GT
        // only the middle row's columns 2–4.
        let config = BreakdownConfig {
            border_edges: vec![2.0],
            ..BreakdownConfig::default()
        };
        let image = img(7, 5, 1, vec![0.5; 35]);
        let disparity = PixelClasses::new(&image, &img(7, 5, 1, vec![1.0; 35]), &config)?;
        let bins = disparity.bins(Criterion::Border).expect("border");
        assert_eq!(bins.iter().filter(|&&b| b == 1).count(), 3 * 5);
        let flow = PixelClasses::new(&image, &img(7, 5, 2, vec![1.0; 70]), &config)?;
        let bins = flow.bins(Criterion::Border).expect("border");
        assert_eq!(bins.iter().filter(|&&b| b == 1).count(), 3);
        assert_eq!(&bins[14..21], &[0, 0, 1, 1, 1, 0, 0]);
        Ok(())
    }

    #[test]
    fn bins_partition_the_gt_pixels_and_pool_back() -> Result<(), BreakdownError> {
        // A 16x4 image: flat left half, white noise on the right half; GT a step at x = 8
        // (disparity 4 left, 30 right); the estimate is right on the left, 5 px off on the
        // right, and missing on one pixel.
        let (w, h) = (16, 4);
        let image = Image::from_fn(w, h, 1, |x, y, _| {
            if x < 8 {
                0.5
            } else {
                crate::imgproc::noise(x, y, 0)
            }
        })
        .expect("size");
        let gt = Image::from_fn(w, h, 1, |x, _, _| if x < 8 { 4.0 } else { 30.0 }).expect("size");
        let mut est =
            Image::from_fn(w, h, 1, |x, _, _| if x < 8 { 4.0 } else { 35.0 }).expect("size");
        est.as_mut_slice()[0] = f32::NAN;
        let config = BreakdownConfig {
            texture_radius: 1,
            ..BreakdownConfig::default()
        };
        let classes = PixelClasses::new(&image, &gt, &config)?;
        // The right quarter is occluded.
        let noc = Image::from_fn(w, h, 1, |x, _, _| x < 12).expect("size");
        let b = classes.breakdown(&est, &gt, None, Some(&noc), 3.0)?;
        let regions = metrics::evaluate(&est, &gt, None, Some(&noc), 3.0)?;
        let all = regions.all.expect("GT");
        let visible = regions.noc.expect("noc pixels");
        assert_eq!(b.len(), Criterion::ALL.len());
        for crit in &b {
            let pixels: usize = crit
                .bins
                .iter()
                .flatten_metrics()
                .map(|m| m.gt_pixels)
                .sum();
            assert_eq!(pixels, all.gt_pixels, "{:?}", crit.criterion);
            let share: f64 = crit.bins.iter().map(|b| b.share).sum();
            assert!((share - 100.0).abs() < 1e-9);
            let pooled = metrics::pool(crit.bins.iter().flatten_metrics()).expect("has pixels");
            assert!((pooled.bad_all - all.bad_all).abs() < 1e-9);
            assert!((pooled.epe.expect("est") - all.epe.expect("est")).abs() < 1e-9);
            let noc =
                metrics::pool(crit.bins.iter().filter_map(|b| b.noc.as_ref())).expect("noc pixels");
            assert_eq!(noc.gt_pixels, visible.gt_pixels);
            assert!((noc.bad_all - visible.bad_all).abs() < 1e-9);
        }
        // Magnitude: disparity 4 in "< 10" (right except the missing pixel), 30 in "25–50"
        // (all 5 px off).
        let mag = &b[2].bins;
        let low = mag[0].metrics.expect("pixels");
        assert_eq!(low.gt_pixels, 32);
        assert!((low.bad_all - 100.0 / 32.0).abs() < 1e-9);
        assert_eq!(mag[1].metrics, None);
        assert_eq!(mag[2].metrics.expect("pixels").bad_all, 100.0);
        // Texture: the flat half is in the lowest bin away from the step.
        let tex = classes.bins(Criterion::Texture).expect("texture");
        assert_eq!(tex[w + 2], 0);
        assert_eq!(tex[w + 12], 3);
        // Edges: columns 7 and 8 are at the step.
        let edges = classes.bins(Criterion::Edges).expect("edges");
        assert_eq!(edges[w + 7], 0);
        assert_eq!(edges[w + 8], 0);
        assert_eq!(edges[w + 15], 2, "7 px away: 5–10");
        // Pooling a breakdown with itself doubles the counts and keeps the rates.
        let twice = pool([b.as_slice(), b.as_slice()])?;
        for (p, o) in twice.iter().zip(&b) {
            for (pb, ob) in p.bins.iter().zip(&o.bins) {
                assert_eq!(
                    pb.metrics.map(|m| m.gt_pixels),
                    ob.metrics.map(|m| 2 * m.gt_pixels)
                );
                assert_eq!(pb.metrics.map(|m| m.bad_all), ob.metrics.map(|m| m.bad_all));
            }
        }
        Ok(())
    }

    #[test]
    fn mismatched_inputs_are_errors() -> Result<(), BreakdownError> {
        let gt = img(4, 4, 1, vec![1.0; 16]);
        let image = img(4, 4, 1, vec![0.5; 16]);
        let classes = PixelClasses::new(&image, &gt, &BreakdownConfig::default())?;
        let small = img(3, 4, 1, vec![1.0; 12]);
        assert!(classes.breakdown(&small, &small, None, None, 3.0).is_err());
        let small_mask = Image::from_vec(3, 4, 1, vec![true; 12])?;
        assert!(classes
            .breakdown(&gt, &gt, None, Some(&small_mask), 3.0)
            .is_err());
        assert!(PixelClasses::new(&small, &gt, &BreakdownConfig::default()).is_err());
        let other = Breakdown {
            criterion: Criterion::Texture,
            bins: Vec::new(),
        };
        let b = classes.breakdown(&gt, &gt, None, None, 3.0)?;
        assert!(pool([b.as_slice(), std::slice::from_ref(&other)]).is_err());
        Ok(())
    }

    /// The metrics of the bins that have pixels.
    trait FlattenMetrics<'a> {
        fn flatten_metrics(self) -> impl Iterator<Item = &'a ErrorMetrics>;
    }

    impl<'a, I: Iterator<Item = &'a BinMetrics>> FlattenMetrics<'a> for I {
        fn flatten_metrics(self) -> impl Iterator<Item = &'a ErrorMetrics> {
            self.filter_map(|b| b.metrics.as_ref())
        }
    }
}
