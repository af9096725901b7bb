//! The dense sampler (`sdc train --sampler dense`): a crop of the first view and the window of
//! the second view that holds the crop's GT matches, both run densely through the network, and
//! one triplet per usable reference pixel of the crop gathered from the two maps.
//!
//! Why: a patch triplet costs three full receptive-field forwards for one output vector each
//! (≈ 1.45 GFLOP per 81×81 SDC patch); a dense map costs ≈ 3.9 MFLOP per output pixel, and
//! every output pixel is exactly the descriptor of the patch around it (the convolutions are
//! valid). So one pass over a crop pair serves thousands of triplets.
//!
//! Per crop (all drawn from the run's RNG, so a resumed run draws the same crops):
//! - the first view's crop: `crop` outputs at a uniformly random place of the image (the
//!   images are reflection-padded by [`crate::nn::dense::prepare_input`], as for inference, so
//!   references near the borders see the padding they see at inference);
//! - the second view's window: the same size, shifted by the median GT motion of the crop's
//!   usable references (clamped to the image), so it holds their matches;
//! - references: every pixel of the crop with GT, visible (`noc`, `valid`), whose match lies
//!   inside the image and the window; optionally a random subset of `triplets_per_crop`;
//! - positives: the GT match (sub-pixel: gathered bilinearly from the map);
//! - negatives: the paper's offsets from the positive (2–10 px for 75 %, 10–100 px otherwise;
//!   along the line for stereo with a random sign, in a random direction for flow). A negative
//!   must lie inside the window: the direction is redrawn (the sign flipped, or up to 16
//!   directions), never the magnitude; a reference with no room for it is skipped and the
//!   magnitude passes to the next reference, so the near / far shares stay the paper's (as
//!   in [`crate::scene::triplets::sample_triplets`]).
//!
//! - hard negatives (optional, `hard_negatives > 1`): `hard_negatives - 1` more candidates
//!   per reference, each with a magnitude of its own at the paper's offsets and a direction
//!   drawn as above; the step takes whichever candidate lies nearest the reference in
//!   descriptor space with the current weights (see [`DenseBatch::candidates`]).
//!
//! Occluded references and matches outside the image are excluded, as for patch triplets.

use crate::imgproc::Rng;
use crate::nn::fast::Activation;
use crate::nn::SdcNetConfig;
use crate::scene::triplets::{negative_magnitude, TripletConfig};
use crate::scene::{Scene, Task};
use crate::train::fast::{DenseBatch, DenseTriplet, MapPoint};

/// How training triplets reach the network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Sampler {
    /// The paper's: `batch` patch triplets per step, each patch its own forward.
    #[default]
    Patch,
    /// Dense crops ([`DenseConfig`]): every usable reference pixel of a crop is a triplet.
    Dense,
}

impl std::str::FromStr for Sampler {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "patch" => Ok(Sampler::Patch),
            "dense" => Ok(Sampler::Dense),
            other => Err(format!("unknown sampler `{other}` (patch or dense)")),
        }
    }
}

impl std::fmt::Display for Sampler {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Sampler::Patch => "patch",
            Sampler::Dense => "dense",
        })
    }
}

/// The dense sampler's crops.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DenseConfig {
    /// Image pairs (one crop each) per step. Default 2.
    pub pairs_per_step: usize,
    /// Output size `(w, h)` of a stereo crop. Default 256 × 32: wide, because the negatives
    /// lie along the line up to 100 px from the positive on either side.
    pub stereo_crop: (usize, usize),
    /// Output size of a flow crop. Default 128 × 128: negatives lie in every direction.
    pub flow_crop: (usize, usize),
    /// At most this many triplets per crop, a random subset (0, the default: every usable
    /// reference pixel).
    pub triplets_per_crop: usize,
    /// Candidate negatives per reference, the hardest used (module docs); 1, the default:
    /// the paper's one negative. At most [`MAX_HARD_NEGATIVES`].
    #[serde(default = "one")]
    pub hard_negatives: usize,
}

fn one() -> usize {
    1
}

/// The most candidate negatives per reference `hard_negatives` allows.
pub const MAX_HARD_NEGATIVES: usize = 64;

impl Default for DenseConfig {
    fn default() -> Self {
        Self {
            pairs_per_step: 2,
            stereo_crop: (256, 32),
            flow_crop: (128, 128),
            triplets_per_crop: 0,
            hard_negatives: 1,
        }
    }
}

impl DenseConfig {
    /// Checks the sizes (positive, not absurd).
    pub fn validate(&self) -> Result<(), String> {
        if self.pairs_per_step == 0 {
            return Err("the dense sampler needs at least one pair per step".into());
        }
        if !(1..=MAX_HARD_NEGATIVES).contains(&self.hard_negatives) {
            return Err(format!(
                "{} hard-negative candidates per reference (1 to {MAX_HARD_NEGATIVES})",
                self.hard_negatives
            ));
        }
        for (name, (w, h)) in [("stereo", self.stereo_crop), ("flow", self.flow_crop)] {
            if w == 0 || h == 0 || w > 4096 || h > 4096 {
                return Err(format!(
                    "{name} crop of {w} x {h} outputs (each side 1 to 4096)"
                ));
            }
        }
        Ok(())
    }

    /// Checks the largest step these crops allow (every pair with the larger crop) against
    /// the memory budget; the error says how many pairs per step would fit.
    pub fn check_memory(&self, net: &SdcNetConfig) -> Result<(), crate::budget::OverBudget> {
        let (w, h) =
            if self.stereo_crop.0 * self.stereo_crop.1 >= self.flow_crop.0 * self.flow_crop.1 {
                self.stereo_crop
            } else {
                self.flow_crop
            };
        let need = |pairs: usize| DenseBatch::peak_bytes(net, w, h, 2 * pairs);
        let fits = (1..self.pairs_per_step)
            .rev()
            .find(|&p| crate::budget::check("", need(p), None, "").is_ok())
            .map_or_else(
                || "a smaller crop would fit".to_string(),
                |p| format!("{p} pairs per step would fit"),
            );
        crate::budget::check(
            &format!(
                "a dense step of {} crop pairs of {w} x {h} outputs",
                self.pairs_per_step
            ),
            need(self.pairs_per_step),
            None,
            &fits,
        )
    }

    /// The configured crop size for `task`.
    pub fn crop(&self, task: Task) -> (usize, usize) {
        match task {
            Task::Stereo => self.stereo_crop,
            Task::Flow => self.flow_crop,
        }
    }

    /// The crop size for `task`, at most the image's.
    pub fn crop_for(&self, task: Task, image: (usize, usize)) -> (usize, usize) {
        let (w, h) = self.crop(task);
        (w.min(image.0), h.min(image.1))
    }
}

/// The longest negative offset (px from the positive) that a second-view window of `(w, h)`
/// outputs holds at all: its width along the line for stereo, its diagonal for flow. Below
/// the paper's 100 px ([`TripletConfig::far_max`]) the far negatives are cut to it.
pub fn window_reach(task: Task, (w, h): (usize, usize)) -> f32 {
    let (w, h) = (w.saturating_sub(1), h.saturating_sub(1));
    match task {
        Task::Stereo => w as f32,
        Task::Flow => ((w * w + h * h) as f32).sqrt(),
    }
}

/// The crop of the first view and window of the second, in image pixels (top-left corners),
/// and the triplets on them (points in map coordinates).
#[derive(Debug, Clone, PartialEq)]
pub struct CropTriplets {
    pub size: (usize, usize),
    pub first: (usize, usize),
    pub second: (usize, usize),
    pub triplets: Vec<DenseTriplet>,
    /// Further candidate negatives per triplet (empty without hard negatives).
    pub candidates: Vec<Vec<MapPoint>>,
}

/// Where the reference pixel `(x, y)` lands in the second image (None without GT).
fn correspondence(task: Task, p: &[f32], x: usize, y: usize) -> Option<(f32, f32)> {
    if !p.iter().all(|v| v.is_finite()) {
        return None;
    }
    Some(match task {
        Task::Stereo => (x as f32 - p[0], y as f32),
        Task::Flow => (x as f32 + p[0], y as f32 + p[1]),
    })
}

/// Draws one crop of `scene` and its triplets (`magnitude`: a negative offset carried over from
/// an earlier reference that had no room for it). Empty triplets when the crop has no usable
/// reference.
pub fn sample_crop(
    scene: &Scene,
    config: &DenseConfig,
    rng: &mut Rng,
    magnitude: &mut Option<f32>,
) -> CropTriplets {
    let (w_img, h_img) = scene.first.size();
    let (cw, ch) = config.crop_for(scene.task, (w_img, h_img));
    let first = (rng.below(w_img - cw + 1), rng.below(h_img - ch + 1));
    let empty = |second| CropTriplets {
        size: (cw, ch),
        first,
        second,
        triplets: Vec::new(),
        candidates: Vec::new(),
    };
    let Some(gt) = &scene.gt else {
        return empty(first);
    };
    let ok = |m: &Option<crate::image::Mask>, x: usize, y: usize| {
        m.as_ref().is_none_or(|m| m.get(x, y, 0))
    };
    let inside_image = |p: (f32, f32)| {
        p.0 >= 0.0 && p.1 >= 0.0 && p.0 <= (w_img - 1) as f32 && p.1 <= (h_img - 1) as f32
    };
    // The crop's usable references and their matches.
    let mut refs: Vec<((usize, usize), (f32, f32))> = Vec::new();
    for y in first.1..first.1 + ch {
        for x in first.0..first.0 + cw {
            if !ok(&scene.valid, x, y) || !ok(&scene.noc, x, y) {
                continue;
            }
            if let Some(p) = correspondence(scene.task, gt.pixel(x, y), x, y) {
                if inside_image(p) {
                    refs.push(((x, y), p));
                }
            }
        }
    }
    if refs.is_empty() {
        return empty(first);
    }
    // The window: shifted by the median motion, inside the image.
    let median = |mut v: Vec<f32>| {
        v.sort_by(f32::total_cmp);
        v[v.len() / 2]
    };
    let mx = median(refs.iter().map(|(r, p)| p.0 - r.0 as f32).collect());
    let my = median(refs.iter().map(|(r, p)| p.1 - r.1 as f32).collect());
    let place = |start: usize, shift: f32, size: usize, image: usize| {
        let s = (start as f32 + shift).round().max(0.0) as usize;
        s.min(image - size)
    };
    let second = (place(first.0, mx, cw, w_img), place(first.1, my, ch, h_img));
    let in_window = |p: (f32, f32)| {
        let (x, y) = (p.0 - second.0 as f32, p.1 - second.1 as f32);
        x >= 0.0 && y >= 0.0 && x <= (cw - 1) as f32 && y <= (ch - 1) as f32
    };
    refs.retain(|(_, p)| in_window(*p));
    // A random subset, in random order (the magnitude carry-over then follows no raster).
    for k in (1..refs.len()).rev() {
        refs.swap(k, rng.below(k + 1));
    }
    if config.triplets_per_crop > 0 {
        refs.truncate(config.triplets_per_crop);
    }
    let offsets = TripletConfig::default();
    let to_map = |p: (f32, f32), o: (usize, usize), image: usize| MapPoint {
        image,
        x: p.0 - o.0 as f32,
        y: p.1 - o.1 as f32,
    };
    let mut triplets = Vec::with_capacity(refs.len());
    let mut candidates = Vec::new();
    // A negative `r` px from `pos` inside the window: the line's two signs in random order
    // (stereo), or up to 16 random directions (flow).
    let place = |rng: &mut Rng, pos: (f32, f32), r: f32| match scene.task {
        Task::Stereo => {
            let s = if rng.uniform() < 0.5 { -1.0 } else { 1.0 };
            [s, -s]
                .into_iter()
                .map(|s| (pos.0 + s * r, pos.1))
                .find(|&n| in_window(n))
        }
        Task::Flow => (0..16).find_map(|_| {
            let a = rng.uniform() as f32 * std::f32::consts::TAU;
            let n = (pos.0 + r * a.cos(), pos.1 + r * a.sin());
            in_window(n).then_some(n)
        }),
    };
    // The longest offset the window holds at all: a magnitude past it is drawn again at once
    // (a crop narrower than the paper's 100 px cuts the far range, not the near / far shares).
    let reach = window_reach(scene.task, (cw, ch));
    if reach < offsets.near_min {
        return empty(second);
    }
    // References in a row that found no room for the carried magnitude: after 64 it is given
    // up for another (as the patch sampler does for its images).
    let mut fails = 0usize;
    for ((x, y), pos) in refs {
        let r = loop {
            let r = *magnitude.get_or_insert_with(|| negative_magnitude(rng, &offsets));
            if r <= reach {
                break r;
            }
            *magnitude = None;
        };
        let Some(neg) = place(rng, pos, r) else {
            fails += 1;
            if fails == 64 {
                fails = 0;
                *magnitude = None;
            }
            continue;
        };
        fails = 0;
        *magnitude = None;
        triplets.push(DenseTriplet {
            reference: to_map((x as f32, y as f32), first, 0),
            positive: to_map(pos, second, 1),
            negative: to_map(neg, second, 1),
        });
        if config.hard_negatives > 1 {
            // Each further candidate: its own magnitude (up to 8 draws until one fits).
            let extra = (1..config.hard_negatives)
                .filter_map(|_| {
                    (0..8).find_map(|_| {
                        let r = negative_magnitude(rng, &offsets);
                        (r <= reach).then(|| place(rng, pos, r)).flatten()
                    })
                })
                .map(|n| to_map(n, second, 1))
                .collect();
            candidates.push(extra);
        }
    }
    CropTriplets {
        size: (cw, ch),
        first,
        second,
        triplets,
        candidates,
    }
}

/// Up to `tries` crops of `scene` (its views padded by `pad` in `first` / `second`) until one
/// holds a usable triplet: that crop with the network inputs of its two windows.
#[allow(clippy::too_many_arguments)]
pub fn draw_crop(
    scene: &Scene,
    (first, second): (&Activation, &Activation),
    pad: usize,
    rf: usize,
    config: &DenseConfig,
    tries: usize,
    rng: &mut Rng,
    magnitude: &mut Option<f32>,
) -> Option<(CropTriplets, Vec<f32>, Vec<f32>)> {
    let c = (0..tries)
        .map(|_| sample_crop(scene, config, rng, magnitude))
        .find(|c| !c.triplets.is_empty())?;
    let a = crop_input(first, pad, rf, c.first, c.size);
    let b = crop_input(second, pad, rf, c.second, c.size);
    Some((c, a, b))
}

/// The network input of an output window at `(x0, y0)` of `w x h` outputs: `3 x (h + rf - 1) x
/// (w + rf - 1)` channel-major, cut from an image padded by `pad >= rf / 2` pixels.
pub fn crop_input(
    padded: &Activation,
    pad: usize,
    rf: usize,
    (x0, y0): (usize, usize),
    (w, h): (usize, usize),
) -> Vec<f32> {
    let (wi, hi) = (w + rf - 1, h + rf - 1);
    let (sx, sy) = (x0 + pad - rf / 2, y0 + pad - rf / 2);
    let mut out = vec![0f32; 3 * wi * hi];
    for y in 0..hi {
        for x in 0..wi {
            let px = padded.pixel(sx + x, sy + y);
            for (c, &v) in px.iter().take(3).enumerate() {
                out[(c * hi + y) * wi + x] = v;
            }
        }
    }
    out
}

/// The dense batches of one step: crops grouped by size (one [`DenseBatch`] per size, its
/// images the crops' first and second views in order).
pub fn group_crops(crops: Vec<(CropTriplets, Vec<f32>, Vec<f32>)>) -> Vec<DenseBatch> {
    let mut groups: Vec<DenseBatch> = Vec::new();
    for (c, a, b) in crops {
        let (w, h) = c.size;
        let g = match groups.iter().position(|g| (g.width, g.height) == (w, h)) {
            Some(i) => &mut groups[i],
            None => {
                groups.push(DenseBatch {
                    width: w,
                    height: h,
                    images: Vec::new(),
                    triplets: Vec::new(),
                    candidates: Vec::new(),
                });
                groups.last_mut().expect("just pushed")
            }
        };
        let base = g.images.len();
        g.images.push(a);
        g.images.push(b);
        // Candidate lists stay parallel to the triplets: a crop without them adds empty
        // lists once any crop of the group has some.
        let had = g.triplets.len();
        if !c.candidates.is_empty() || !g.candidates.is_empty() {
            g.candidates.resize(had, Vec::new());
            let mut lists = c.candidates;
            lists.resize(c.triplets.len(), Vec::new());
            g.candidates.extend(lists.into_iter().map(|l| {
                l.into_iter()
                    .map(|mut p| {
                        p.image += base;
                        p
                    })
                    .collect()
            }));
        }
        g.triplets.extend(c.triplets.into_iter().map(|mut t| {
            t.reference.image += base;
            t.positive.image += base;
            t.negative.image += base;
            t
        }));
    }
    groups
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::test_util::scene;

    /// A stereo pair of `w x h` with constant disparity 3 over random texture.
    fn wide_scene(w: usize, h: usize) -> Scene {
        use crate::image::Image;
        let tex = crate::train::test_util::texture;
        let right = Image::from_fn(w, h, 3, |x, y, c| tex(x / 2, y / 2, c)).expect("size");
        let left = Image::from_fn(w, h, 3, |x, y, c| tex(x.saturating_sub(3) / 2, y / 2, c))
            .expect("size");
        let gt = Image::filled(w, h, 1, 3.0f32).expect("size");
        Scene::from_images("wide", Task::Stereo, left, right, Some(gt))
    }

    #[test]
    fn the_window_reach_is_the_width_for_stereo_and_the_diagonal_for_flow() {
        assert_eq!(window_reach(Task::Stereo, (32, 16)), 31.0);
        assert_eq!(window_reach(Task::Stereo, (256, 32)), 255.0);
        assert!((window_reach(Task::Flow, (32, 32)) - 31.0 * 2f32.sqrt()).abs() < 1e-4);
        assert_eq!(window_reach(Task::Flow, (1, 1)), 0.0);
        // The defaults hold the paper's far offsets; small crops do not.
        let d = DenseConfig::default();
        let far = TripletConfig::default().far_max;
        assert!(window_reach(Task::Stereo, d.stereo_crop) >= far);
        assert!(window_reach(Task::Flow, d.flow_crop) >= far);
    }

    #[test]
    fn a_window_too_small_for_a_magnitude_draws_another() {
        // 48 px crops cannot hold offsets past 47: those are redrawn at once, and the crop
        // still yields a triplet for most of its references.
        let s = scene();
        let config = DenseConfig {
            stereo_crop: (48, 16),
            ..DenseConfig::default()
        };
        let mut rng = Rng::new(5);
        let mut magnitude = None;
        let c = sample_crop(&s, &config, &mut rng, &mut magnitude);
        assert!(
            c.triplets.len() > 48 * 16 / 2,
            "{} triplets",
            c.triplets.len()
        );
    }

    #[test]
    fn crops_hold_their_triplets_at_the_gt_matches() {
        let s = wide_scene(300, 40);
        let gt = s.gt.clone().expect("gt");
        let config = DenseConfig {
            stereo_crop: (256, 12),
            ..DenseConfig::default()
        };
        let mut rng = Rng::new(3);
        let mut magnitude = None;
        let mut total = 0;
        let mut far = 0;
        for _ in 0..20 {
            let c = sample_crop(&s, &config, &mut rng, &mut magnitude);
            let (cw, ch) = c.size;
            for t in &c.triplets {
                for p in [t.reference, t.positive, t.negative] {
                    assert!(p.x >= 0.0 && p.y >= 0.0);
                    assert!(p.x <= (cw - 1) as f32 && p.y <= (ch - 1) as f32);
                }
                assert_eq!((t.reference.image, t.positive.image), (0, 1));
                // The positive is the GT match of the reference.
                let (rx, ry) = (
                    t.reference.x as usize + c.first.0,
                    t.reference.y as usize + c.first.1,
                );
                let want = correspondence(s.task, gt.pixel(rx, ry), rx, ry).expect("gt");
                let got = (
                    t.positive.x + c.second.0 as f32,
                    t.positive.y + c.second.1 as f32,
                );
                assert!((got.0 - want.0).abs() < 1e-3 && (got.1 - want.1).abs() < 1e-3);
                let off = ((t.negative.x - t.positive.x).powi(2)
                    + (t.negative.y - t.positive.y).powi(2))
                .sqrt();
                assert!((2.0..=100.01).contains(&off), "offset {off}");
                if s.task == Task::Stereo {
                    assert_eq!(t.negative.y, t.positive.y);
                }
                far += usize::from(off > 10.0);
                total += 1;
            }
        }
        assert!(total > 20 * 256 * 12 / 2, "{total} triplets");
        // Far negatives keep the paper's share (a 256 px window holds every offset from one
        // side or the other).
        let share = far as f64 / total as f64;
        assert!((share - 0.25).abs() < 0.02, "far share {share}");
    }

    #[test]
    fn hard_negative_candidates_lie_at_the_papers_offsets_and_follow_their_triplets() {
        let s = wide_scene(300, 40);
        let config = DenseConfig {
            stereo_crop: (256, 8),
            hard_negatives: 4,
            ..DenseConfig::default()
        };
        let mut rng = Rng::new(11);
        let mut magnitude = None;
        let c = sample_crop(&s, &config, &mut rng, &mut magnitude);
        assert_eq!(c.candidates.len(), c.triplets.len());
        let (mut n, mut far) = (0usize, 0usize);
        for (t, extra) in c.triplets.iter().zip(&c.candidates) {
            assert!(extra.len() <= 3);
            for q in extra {
                assert_eq!((q.image, q.y), (1, t.positive.y), "along the line");
                assert!(q.x >= 0.0 && q.x <= 255.0);
                let off = (q.x - t.positive.x).abs();
                assert!((2.0..=100.01).contains(&off), "offset {off}");
                far += usize::from(off > 10.0);
                n += 1;
            }
        }
        // A 256 px window holds almost every candidate, with the paper's near / far shares.
        assert!(n > c.triplets.len() * 3 * 9 / 10, "{n} candidates");
        let share = far as f64 / n as f64;
        assert!((share - 0.25).abs() < 0.03, "far share {share}");
        // Grouped with a crop without candidates, the lists stay parallel to the triplets
        // and point at their crop's second map.
        let plain = sample_crop(
            &s,
            &DenseConfig {
                hard_negatives: 1,
                ..config.clone()
            },
            &mut rng,
            &mut magnitude,
        );
        assert!(plain.candidates.is_empty());
        let (np, nh) = (plain.triplets.len(), c.triplets.len());
        let groups = group_crops(vec![
            (plain, Vec::new(), Vec::new()),
            (c, Vec::new(), Vec::new()),
        ]);
        assert_eq!(groups.len(), 1);
        let g = &groups[0];
        assert_eq!(g.candidates.len(), np + nh);
        assert!(g.candidates[..np].iter().all(Vec::is_empty));
        assert!(g.candidates[np..].iter().flatten().all(|q| q.image == 3));
        // Out of range is refused.
        assert!(DenseConfig {
            hard_negatives: 0,
            ..config.clone()
        }
        .validate()
        .is_err());
        assert!(DenseConfig {
            hard_negatives: MAX_HARD_NEGATIVES + 1,
            ..config
        }
        .validate()
        .is_err());
    }

    #[test]
    fn crop_inputs_are_the_padded_images_around_the_outputs() {
        let s = scene();
        let net = crate::nn::SdcNetConfig::tiny();
        let rf = net.receptive_field();
        let pad = rf / 2 + 1;
        let a = crate::nn::dense::prepare_input(&s.first, &net, pad);
        let v = crop_input(&a, pad, rf, (3, 2), (5, 4));
        let (wi, hi) = (5 + rf - 1, 4 + rf - 1);
        assert_eq!(v.len(), 3 * wi * hi);
        // Input pixel (rf/2, rf/2) of the crop is image pixel (3, 2): padded (3 + pad, 2 + pad).
        for c in 0..3 {
            let got = v[(c * hi + rf / 2) * wi + rf / 2];
            assert_eq!(got, a.pixel(3 + pad, 2 + pad)[c]);
        }
    }
}
