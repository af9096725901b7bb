//! CPM — Coarse-to-fine PatchMatch (Hu, Song, Li, CVPR 2016; reference code YinlinHu/CPM).
//!
//! Seeds on a grid (one per `step x step` block) of the first image. On an image pyramid
//! (ratio 0.5 down to about 30 px) the seeds' flows are initialised at random within the
//! maximum displacement on the coarsest level, improved by PatchMatch (propagation between
//! grid neighbours + random search), and handed down level by level: the flow doubles, and
//! each seed's search radius becomes the radius of the smallest circle around its own and its
//! neighbours' flows (clamped to `[1, min(32, max displacement at that level)]`, doubled). The
//! same is run from the second image to the first; a forward-backward check (`|f + b| <= 3 px`
//! at the block the forward match lands in, inside a 5-px border) keeps the reliable seeds.
//! Cost: sum of absolute differences of the descriptors ([`FlowCost::Sad`]).

use crate::image::Image;
use crate::imgproc::Rng;

use super::flow::{FeaturePyramid, FlowCost, FlowMatch, PairCost};
use super::patchmatch::{minimal_circle_radius, patchmatch, Grid, PmParams};
use super::MatchError;

/// Parameters of [`cpm`]; defaults are the reference implementation's.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CpmConfig {
    /// Seed spacing in pixels: one match per `step x step` block. Default 3.
    pub step: usize,
    /// Most PatchMatch iterations per level. Default 8.
    pub max_iters: usize,
    /// Stop a level early when fewer than this fraction of seeds improve. Default 0.05.
    pub stop_ratio: f32,
    /// Largest flow magnitude searched, in pixels. Default 400.
    pub max_displacement: f32,
    /// Forward-backward check threshold in pixels. Default 3.
    pub check_threshold: f32,
    /// Seeds or targets closer than this to the image border are dropped. Default 5.
    pub border: usize,
    /// Search horizontally only (stereo use). Default false.
    pub horizontal_only: bool,
    /// How descriptors are compared. Default SAD.
    pub cost: FlowCost,
    /// Seed of the random initialisation and search. Default 0.
    pub seed: u64,
}

impl Default for CpmConfig {
    fn default() -> Self {
        Self {
            step: 3,
            max_iters: 8,
            stop_ratio: 0.05,
            max_displacement: 400.0,
            check_threshold: 3.0,
            border: 5,
            horizontal_only: false,
            cost: FlowCost::Sad,
            seed: 0,
        }
    }
}

/// Pyramid ratio CPM uses (the pyramids passed to [`cpm`] are built with it).
pub const CPM_PYRAMID_RATIO: f32 = 0.5;
/// Smallest pyramid side CPM uses.
pub const CPM_PYRAMID_MIN: usize = 30;

/// The seed grid: positions in the full-resolution image.
#[derive(Debug, Clone)]
pub struct SeedGrid {
    pub gw: usize,
    pub gh: usize,
    pub step: usize,
    pub xoffset: usize,
    pub yoffset: usize,
}

impl SeedGrid {
    /// The reference's grid: `w / step` seeds across, centred.
    pub fn new(width: usize, height: usize, step: usize) -> Self {
        let gw = (width / step).max(1);
        let gh = (height / step).max(1);
        Self {
            gw,
            gh,
            step,
            xoffset: (width - (gw - 1) * step) / 2,
            yoffset: (height - (gh - 1) * step) / 2,
        }
    }

    pub fn len(&self) -> usize {
        self.gw * self.gh
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Full-resolution position of seed `i`.
    pub fn position(&self, i: usize) -> (usize, usize) {
        (
            (i % self.gw) * self.step + self.xoffset,
            (i / self.gw) * self.step + self.yoffset,
        )
    }

    /// The seed whose block contains pixel `(x, y)` (the nearest seed).
    pub fn seed_at(&self, x: usize, y: usize) -> usize {
        let g = |p: usize, off: usize, n: usize| {
            (((p as f32 - off as f32) / self.step as f32)
                .round()
                .max(0.0) as usize)
                .min(n - 1)
        };
        g(y, self.yoffset, self.gh) * self.gw + g(x, self.xoffset, self.gw)
    }
}

/// Result of [`cpm`].
#[derive(Debug, Clone)]
pub struct CpmOutput {
    pub grid: SeedGrid,
    /// Per-seed flow first → second (full-resolution pixels), before the check.
    pub forward: Vec<[f32; 2]>,
    /// Per-seed flow second → first, before the check.
    pub backward: Vec<[f32; 2]>,
    /// Seeds that passed the check, as matches.
    pub matches: Vec<FlowMatch>,
    /// PatchMatch iterations run per level (coarsest first), forward pass.
    pub iterations: Vec<usize>,
}

fn check_config(c: &CpmConfig) -> Result<(), MatchError> {
    let bad = |name, message: &str| {
        Err(MatchError::InvalidParameter {
            name,
            message: message.to_string(),
        })
    };
    if c.step == 0 {
        return bad("step", "must be at least 1");
    }
    if c.max_iters == 0 {
        return bad("max_iters", "must be at least 1");
    }
    if !(c.max_displacement.is_finite() && c.max_displacement >= 1.0) {
        return bad("max_displacement", "must be a finite number >= 1");
    }
    if !(c.check_threshold.is_finite() && c.check_threshold >= 0.0) {
        return bad("check_threshold", "must be a finite number >= 0");
    }
    if !(0.0..=1.0).contains(&c.stop_ratio) {
        return bad("stop_ratio", "must be in [0, 1]");
    }
    Ok(())
}

fn check_pyramids(p1: &FeaturePyramid, p2: &FeaturePyramid) -> Result<(), MatchError> {
    if p1.levels.is_empty() || p1.levels.len() != p2.levels.len() {
        return Err(MatchError::Incompatible(format!(
            "pyramids have {} and {} levels",
            p1.levels.len(),
            p2.levels.len()
        )));
    }
    for (a, b) in p1.levels.iter().zip(&p2.levels) {
        if (a.width(), a.height()) != (b.width(), b.height()) {
            return Err(MatchError::Incompatible(format!(
                "pyramid levels of {}x{} and {}x{}",
                a.width(),
                a.height(),
                b.width(),
                b.height()
            )));
        }
    }
    if !(p1.ratio > 0.0 && p1.ratio < 1.0) {
        return Err(MatchError::InvalidParameter {
            name: "ratio",
            message: format!("pyramid ratio {} is not in (0, 1)", p1.ratio),
        });
    }
    Ok(())
}

/// One coarse-to-fine pass from `p1` to `p2`: per-seed flows at full resolution.
fn one_pass(
    p1: &FeaturePyramid,
    p2: &FeaturePyramid,
    grid: &SeedGrid,
    config: &CpmConfig,
    rng: &mut Rng,
) -> Result<(Vec<[f32; 2]>, Vec<usize>), MatchError> {
    let levels = p1.levels.len();
    let ratio = p1.ratio;
    let n = grid.len();
    let g = Grid {
        gw: grid.gw,
        gh: grid.gh,
    };
    let init_r = (config.max_displacement * ratio.powi(levels as i32 - 1) + 0.5).floor();
    let span = (2.0 * init_r) as usize + 1;
    let mut flows: Vec<[f32; 2]> = (0..n)
        .map(|_| {
            let u = rng.below(span) as f32 - init_r;
            let v = if config.horizontal_only {
                0.0
            } else {
                rng.below(span) as f32 - init_r
            };
            [u, v]
        })
        .collect();
    let mut radius = vec![init_r; n];
    let mut best = vec![0f32; n];
    let mut iterations = Vec::with_capacity(levels);
    let params = PmParams {
        max_iters: config.max_iters,
        stop_ratio: config.stop_ratio,
        horizontal_only: config.horizontal_only,
    };
    for l in (0..levels).rev() {
        let f1 = &p1.levels[l];
        let f2 = &p2.levels[l];
        let scale = ratio.powi(l as i32);
        let (w, h) = (f1.width(), f1.height());
        let seeds: Vec<(usize, usize)> = (0..n)
            .map(|i| {
                let (x, y) = grid.position(i);
                (
                    ((x as f32 * scale) as usize).min(w - 1),
                    ((y as f32 * scale) as usize).min(h - 1),
                )
            })
            .collect();
        let pair = PairCost::new(f1, f2, config.cost)?;
        let cost = |i: usize, f: [f32; 2]| {
            let (x, y) = seeds[i];
            pair.at(
                x,
                y,
                x as i64 + f[0].round() as i64,
                y as i64 + f[1].round() as i64,
            )
        };
        iterations.push(patchmatch(
            g, &mut flows, &mut best, &radius, &cost, params, rng,
        ));
        if l > 0 {
            let max_r = 32f32.min((config.max_displacement * scale + 0.5).floor());
            let mut pts = Vec::with_capacity(9);
            for (i, r) in radius.iter_mut().enumerate() {
                pts.clear();
                pts.push(flows[i]);
                pts.extend(g.neighbours(i).map(|j| flows[j]));
                *r = minimal_circle_radius(&pts).min(max_r).max(1.0) / ratio;
            }
            for f in &mut flows {
                f[0] /= ratio;
                f[1] /= ratio;
            }
        }
    }
    Ok((flows, iterations))
}

/// Runs CPM on two feature pyramids (built with [`FeaturePyramid::describe`], ratio
/// [`CPM_PYRAMID_RATIO`], min size [`CPM_PYRAMID_MIN`]).
pub fn cpm(
    p1: &FeaturePyramid,
    p2: &FeaturePyramid,
    config: &CpmConfig,
) -> Result<CpmOutput, MatchError> {
    check_config(config)?;
    check_pyramids(p1, p2)?;
    let (w, h) = (p1.levels[0].width(), p1.levels[0].height());
    let grid = SeedGrid::new(w, h, config.step);
    let mut rng = Rng::new(config.seed);
    let (forward, iterations) = one_pass(p1, p2, &grid, config, &mut rng)?;
    let (backward, _) = one_pass(p2, p1, &grid, config, &mut rng)?;
    let b = config.border as i64;
    let inside = |x: i64, y: i64| x >= b && y >= b && x < w as i64 - b && y < h as i64 - b;
    let mut matches = Vec::new();
    for (i, f) in forward.iter().enumerate() {
        let (x, y) = grid.position(i);
        let (x2, y2) = (x as i64 + f[0] as i64, y as i64 + f[1] as i64);
        if !inside(x as i64, y as i64)
            || !inside(x2, y2)
            || f[0].hypot(f[1]) > config.max_displacement
        {
            continue;
        }
        let bw = backward[grid.seed_at(x2 as usize, y2 as usize)];
        if (f[0] + bw[0]).hypot(f[1] + bw[1]) > config.check_threshold {
            continue;
        }
        matches.push(FlowMatch {
            x1: x as f32,
            y1: y as f32,
            x2: x as f32 + f[0],
            y2: y as f32 + f[1],
        });
    }
    Ok(CpmOutput {
        grid,
        forward,
        backward,
        matches,
        iterations,
    })
}

/// Per-seed flows painted into their blocks (NaN where no seed block reaches), e.g. to show the
/// forward field before the check.
pub fn seed_flow_image(
    grid: &SeedGrid,
    flows: &[[f32; 2]],
    width: usize,
    height: usize,
) -> Image<f32> {
    Image::from_fn(width, height, 2, |x, y, c| flows[grid.seed_at(x, y)][c])
        .expect("sized from width and height")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::descriptor::{Census, DenseSift, Descriptor};
    use crate::imgproc::octave_texture as textured;

    fn shifted(img: &Image<f32>, dx: f32, dy: f32) -> Image<f32> {
        // second(x, y) = first(x - dx, y - dy): the flow of the first image is (dx, dy).
        let (w, h) = img.size();
        Image::from_fn(w, h, 1, |x, y, _| {
            let sx = (x as f32 - dx).clamp(0.0, (w - 1) as f32) as usize;
            let sy = (y as f32 - dy).clamp(0.0, (h - 1) as f32) as usize;
            img.get(sx, sy, 0)
        })
        .expect("same size")
    }

    #[test]
    fn recovers_a_translation() -> Result<(), Box<dyn std::error::Error>> {
        let a = textured(160, 120, 3);
        let b = shifted(&a, 17.0, -9.0);
        let d = DenseSift::default();
        let p1 = FeaturePyramid::describe(&d, &a, CPM_PYRAMID_RATIO, CPM_PYRAMID_MIN, None)?;
        let p2 = FeaturePyramid::describe(&d, &b, CPM_PYRAMID_RATIO, CPM_PYRAMID_MIN, None)?;
        assert!(p1.levels.len() >= 2);
        let out = cpm(&p1, &p2, &CpmConfig::default())?;
        assert!(
            out.matches.len() > out.grid.len() / 2,
            "{} matches",
            out.matches.len()
        );
        let good = out
            .matches
            .iter()
            .filter(|m| (m.flow()[0] - 17.0).abs() <= 1.0 && (m.flow()[1] + 9.0).abs() <= 1.0)
            .count();
        assert!(
            good as f32 >= 0.95 * out.matches.len() as f32,
            "{good} of {} within 1 px",
            out.matches.len()
        );
        Ok(())
    }

    #[test]
    fn check_drops_seeds_that_do_not_agree() -> Result<(), Box<dyn std::error::Error>> {
        // Second image unrelated noise: few seeds survive the forward-backward check.
        let a = textured(96, 96, 5);
        let b = textured(96, 96, 77);
        let d = Census::default();
        let p1 = FeaturePyramid::describe(&d, &a, 0.5, 30, None)?;
        let p2 = FeaturePyramid::describe(&d, &b, 0.5, 30, None)?;
        let out = cpm(&p1, &p2, &CpmConfig::default())?;
        assert!(
            (out.matches.len() as f32) < 0.2 * out.grid.len() as f32,
            "{} of {} survived on unrelated images",
            out.matches.len(),
            out.grid.len()
        );
        Ok(())
    }

    #[test]
    fn rejects_bad_parameters_and_pyramids() -> Result<(), Box<dyn std::error::Error>> {
        let a = textured(64, 64, 1);
        let d = Census::default();
        let p1 = FeaturePyramid::describe(&d, &a, 0.5, 30, None)?;
        let p2 = FeaturePyramid::describe(&d, &a, 0.5, 10, None)?;
        assert!(matches!(
            cpm(&p1, &p2, &CpmConfig::default()),
            Err(MatchError::Incompatible(_))
        ));
        for c in [
            CpmConfig {
                step: 0,
                ..CpmConfig::default()
            },
            CpmConfig {
                max_displacement: f32::NAN,
                ..CpmConfig::default()
            },
        ] {
            assert!(matches!(
                cpm(&p1, &p1, &c),
                Err(MatchError::InvalidParameter { .. })
            ));
        }
        let _ = d.dim();
        Ok(())
    }
}
