//! Triplet sampling as in the SDC paper's supplement ("Training Data"), shared by descriptor
//! evaluation and training.
//!
//! * **Reference**: a pixel with ground truth whose correspondence lands inside the second image
//!   on a visible pixel (non-occluded where the scene has an occlusion mask, never excluded by
//!   its validity mask).
//! * **Positive**: the GT correspondence — `(x - d, y)` for stereo, `(x + u, y + v)` for flow —
//!   at sub-pixel precision (consumers sample bilinearly or round).
//! * **Negative**: the positive moved by a random offset whose magnitude is uniform in `[2, 10]`
//!   px with probability 3/4 and uniform in `(10, 100]` px with probability 1/4; horizontal
//!   (sign random) for stereo, in a uniformly random direction for flow. When it falls outside
//!   the image, the direction is redrawn (then the reference), never the magnitude, so the
//!   near/far shares stay the paper's near the borders too.
//!
//! Deterministic for a given seed.

use crate::image::{Image, Mask};
use crate::imgproc::Rng;
use crate::scene::{Scene, Task};

/// One triplet: pixel positions, the reference in the first image, the others in the second.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Triplet {
    pub reference: (f32, f32),
    pub positive: (f32, f32),
    pub negative: (f32, f32),
}

/// Parameters of [`sample_triplets`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TripletConfig {
    pub count: usize,
    pub seed: u64,
    /// Probability of a near negative (`[near_min, near_max]`). Default 0.75.
    pub near_probability: f64,
    /// Default 2 px.
    pub near_min: f32,
    /// Default 10 px.
    pub near_max: f32,
    /// Default 100 px.
    pub far_max: f32,
}

impl Default for TripletConfig {
    fn default() -> Self {
        Self {
            count: 2000,
            seed: 0,
            near_probability: 0.75,
            near_min: 2.0,
            near_max: 10.0,
            far_max: 100.0,
        }
    }
}

/// Draws a negative-offset magnitude.
pub fn negative_magnitude(rng: &mut Rng, c: &TripletConfig) -> f32 {
    if rng.uniform() < c.near_probability {
        c.near_min + (c.near_max - c.near_min) * rng.uniform() as f32
    } else {
        // (near_max, far_max]: 1 - U is in (0, 1].
        c.near_max + (c.far_max - c.near_max) * (1.0 - rng.uniform()) as f32
    }
}

/// Where the reference pixel `(x, y)` lands in the second image, if it has GT.
fn correspondence(task: Task, gt: &Image<f32>, x: usize, y: usize) -> Option<(f32, f32)> {
    let p = gt.pixel(x, y);
    if !p.iter().all(|v| v.is_finite()) {
        return None;
    }
    Some(match task {
        Task::Stereo => (x as f32 - p[0], y as f32),
        Task::Flow => (x as f32 + p[0], y as f32 + p[1]),
    })
}

fn inside(p: (f32, f32), w: usize, h: usize) -> bool {
    p.0 >= 0.0 && p.1 >= 0.0 && p.0 <= (w - 1) as f32 && p.1 <= (h - 1) as f32
}

/// The reference pixels a triplet may start from.
pub fn candidate_references(scene: &Scene) -> Vec<(usize, usize)> {
    let Some(gt) = &scene.gt else {
        return Vec::new();
    };
    let (w, h) = gt.size();
    let ok = |m: &Option<Mask>, x: usize, y: usize| m.as_ref().is_none_or(|m| m.get(x, y, 0));
    let mut out = Vec::new();
    for y in 0..h {
        for x in 0..w {
            if !ok(&scene.valid, x, y) || !ok(&scene.noc, x, y) {
                continue;
            }
            if let Some(p) = correspondence(scene.task, gt, x, y) {
                if inside(p, w, h) {
                    out.push((x, y));
                }
            }
        }
    }
    out
}

/// Samples `config.count` triplets from a scene with ground truth (fewer only if the scene has
/// no usable reference pixel at all: then none).
pub fn sample_triplets(scene: &Scene, config: &TripletConfig) -> Vec<Triplet> {
    let refs = candidate_references(scene);
    let Some(gt) = &scene.gt else {
        return Vec::new();
    };
    if refs.is_empty() {
        return Vec::new();
    }
    let (w, h) = gt.size();
    let mut rng = Rng::new(config.seed);
    let mut out = Vec::with_capacity(config.count);
    // Bounded: a reference whose every negative falls outside the image is drawn again, but a
    // scene where that holds for (nearly) all of them must end, with fewer triplets.
    let max_draws = config.count.saturating_mul(20).saturating_add(1000);
    let mut draws = 0usize;
    // The magnitude is drawn once per triplet and kept: only the direction is redrawn when the
    // negative falls outside the image, then the reference. Redrawing the magnitude too (as
    // this sampler once did) rejects far offsets more often than near ones near the borders, so
    // far negatives ended up under-represented (see `far_negatives_keep_their_share`).
    let mut magnitude = None;
    while out.len() < config.count && draws < max_draws {
        draws += 1;
        let r = *magnitude.get_or_insert_with(|| negative_magnitude(&mut rng, config));
        let (x, y) = refs[rng.below(refs.len())];
        let pos = correspondence(scene.task, gt, x, y).expect("candidates have GT");
        let mut neg = None;
        match scene.task {
            Task::Stereo => {
                let s = if rng.uniform() < 0.5 { -1.0 } else { 1.0 };
                neg = [s, -s]
                    .into_iter()
                    .map(|s| (pos.0 + s * r, pos.1))
                    .find(|&n| inside(n, w, h));
            }
            Task::Flow => {
                for _ in 0..16 {
                    let a = rng.uniform() as f32 * std::f32::consts::TAU;
                    let n = (pos.0 + r * a.cos(), pos.1 + r * a.sin());
                    if inside(n, w, h) {
                        neg = Some(n);
                        break;
                    }
                }
            }
        }
        if let Some(negative) = neg {
            magnitude = None;
            out.push(Triplet {
                reference: (x as f32, y as f32),
                positive: pos,
                negative,
            });
        } else if draws.is_multiple_of(64) {
            // No reference found room for this magnitude in 64 tries: the scene is too small
            // for it; draw another rather than looping to the bound.
            magnitude = None;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scene(task: Task, w: usize, h: usize) -> Scene {
        let c = if task == Task::Flow { 2 } else { 1 };
        let gt = Image::from_fn(w, h, c, |x, _, ch| {
            if x < 3 {
                f32::NAN
            } else if ch == 0 {
                2.5
            } else {
                -1.0
            }
        })
        .expect("size");
        let img = Image::filled(w, h, 1, 0.5f32).expect("size");
        // Occlude the right half of the rows 0..5.
        let noc = Image::from_fn(w, h, 1, |x, y, _| !(y < 5 && x > w / 2)).expect("size");
        let mut s = Scene::from_images("synthetic", task, img.clone(), img, Some(gt));
        s.noc = Some(noc);
        s
    }

    #[test]
    fn offsets_follow_the_papers_distribution() {
        let c = TripletConfig::default();
        let mut rng = Rng::new(9);
        let n = 40_000;
        let mags: Vec<f32> = (0..n).map(|_| negative_magnitude(&mut rng, &c)).collect();
        assert!(mags.iter().all(|&m| (2.0..=100.0).contains(&m)));
        let near = mags.iter().filter(|&&m| m <= 10.0).count() as f64 / n as f64;
        assert!((near - 0.75).abs() < 0.01, "near share {near}");
        // Uniform within each range: the near ones average 6, the far ones 55.
        let near_mean = mags.iter().filter(|&&m| m <= 10.0).sum::<f32>()
            / mags.iter().filter(|&&m| m <= 10.0).count() as f32;
        let far: Vec<f32> = mags.iter().copied().filter(|&m| m > 10.0).collect();
        let far_mean = far.iter().sum::<f32>() / far.len() as f32;
        assert!((near_mean - 6.0).abs() < 0.1, "{near_mean}");
        assert!((far_mean - 55.0).abs() < 1.0, "{far_mean}");
    }

    #[test]
    fn stereo_triplets_respect_visibility_and_are_horizontal() {
        let s = scene(Task::Stereo, 200, 20);
        let t = sample_triplets(
            &s,
            &TripletConfig {
                count: 500,
                seed: 3,
                ..TripletConfig::default()
            },
        );
        assert_eq!(t.len(), 500);
        let noc = s.noc.as_ref().expect("mask");
        for tr in &t {
            let (x, y) = (tr.reference.0 as usize, tr.reference.1 as usize);
            assert!(x >= 3, "reference has GT");
            assert!(noc.get(x, y, 0), "reference is visible");
            assert_eq!(tr.positive, (tr.reference.0 - 2.5, tr.reference.1));
            assert_eq!(
                tr.negative.1, tr.positive.1,
                "stereo negatives are horizontal"
            );
            let off = (tr.negative.0 - tr.positive.0).abs();
            assert!((2.0..=100.0).contains(&off), "{off}");
            assert!(tr.negative.0 >= 0.0 && tr.negative.0 <= 199.0);
        }
        // Deterministic.
        let again = sample_triplets(
            &s,
            &TripletConfig {
                count: 500,
                seed: 3,
                ..TripletConfig::default()
            },
        );
        assert_eq!(t, again);
        let other = sample_triplets(
            &s,
            &TripletConfig {
                count: 500,
                seed: 4,
                ..TripletConfig::default()
            },
        );
        assert_ne!(t, other);
    }

    #[test]
    fn flow_triplets_are_circular() {
        let s = scene(Task::Flow, 150, 150);
        let t = sample_triplets(
            &s,
            &TripletConfig {
                count: 2000,
                seed: 1,
                ..TripletConfig::default()
            },
        );
        let mut vertical = 0;
        for tr in &t {
            assert_eq!(tr.positive, (tr.reference.0 + 2.5, tr.reference.1 - 1.0));
            let (dx, dy) = (tr.negative.0 - tr.positive.0, tr.negative.1 - tr.positive.1);
            let r = dx.hypot(dy);
            assert!((1.999..=100.001).contains(&r), "{r}");
            if dy.abs() > dx.abs() {
                vertical += 1;
            }
        }
        assert!(vertical > 600, "directions cover the circle: {vertical}");
    }

    #[test]
    fn far_negatives_keep_their_share() {
        // A narrow stereo scene (120 px): offsets of up to 100 px fit only in one direction
        // from most references, and not at all from the middle. The share of far negatives must
        // still be the paper's 1/4 (redrawing the magnitude gave 0.15 for stereo here).
        for task in [Task::Stereo, Task::Flow] {
            let s = scene(task, 120, 40);
            let t = sample_triplets(
                &s,
                &TripletConfig {
                    count: 4000,
                    seed: 3,
                    ..Default::default()
                },
            );
            assert_eq!(t.len(), 4000);
            let far = t
                .iter()
                .filter(|t| {
                    let d = (t.negative.0 - t.positive.0).hypot(t.negative.1 - t.positive.1);
                    d > 10.0
                })
                .count() as f64
                / t.len() as f64;
            assert!((far - 0.25).abs() < 0.025, "{task}: far share {far}");
        }
    }
}
