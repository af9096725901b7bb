//! The data path of training: patches cut around triplets (and, in [`super::run`], the
//! sampling of triplets from scenes).

use crate::imgproc::Rng;
use crate::nn::dense::prepare_input_norm;
use crate::nn::fast::Activation;
use crate::nn::SdcNetConfig;
use crate::scene::triplets::Triplet;
use crate::scene::{Scene, Task};

/// The three patches of a triplet, each `3 x rf x rf` (channel-major), normalised.
#[derive(Debug, Clone)]
pub struct PatchTriplet {
    pub reference: Vec<f32>,
    pub positive: Vec<f32>,
    pub negative: Vec<f32>,
}

/// A 2×2 linear map of patch offsets, row-major `[a, b, c, d]`: the patch pixel at offset
/// `(dx, dy)` from the centre samples the image at `centre + (a dx + b dy, c dx + d dy)`.
pub type Warp = [f32; 4];

/// The identity [`Warp`]: a plain patch.
pub const IDENTITY: Warp = [1.0, 0.0, 0.0, 1.0];

/// Largest accepted [`random_warp`] gradient: below 0.5 every warp keeps its orientation
/// (determinant at least `1 - 2g > 0`).
pub const MAX_WARP_GRADIENT: f32 = 0.45;

/// A random local deformation for the second view's patches of a triplet: `I + J`, where the
/// "flow gradient" `J` has entries uniform in `[-g, g]`. For stereo only its first row (the
/// disparity gradient of a slanted surface: columns scale and shear, rows stay); for flow (scene
/// flow's triplets are flow triplets) all four: scale, rotation, shear, as moving and turning
/// surfaces give.
pub fn random_warp(rng: &mut Rng, task: Task, g: f32) -> Warp {
    let mut u = || (2.0 * rng.uniform() as f32 - 1.0) * g;
    let (a, b) = (1.0 + u(), u());
    match task {
        Task::Stereo => [a, b, 0.0, 1.0],
        Task::Flow => [a, b, u(), 1.0 + u()],
    }
}

/// Cuts the `rf x rf` patch centred on `(x, y)` (sub-pixel: bilinear) out of a normalised
/// image padded by at least `rf / 2` (from [`crate::nn::dense::prepare_input`]; `pad` is its padding).
pub fn cut_patch(padded: &Activation, pad: usize, rf: usize, center: (f32, f32)) -> Vec<f32> {
    cut_patch_warped(padded, pad, rf, center, IDENTITY)
}

/// [`cut_patch`] with the patch's sampling grid deformed by `warp` around its centre (samples
/// beyond the padding clamp to its edge).
pub fn cut_patch_warped(
    padded: &Activation,
    pad: usize,
    rf: usize,
    center: (f32, f32),
    warp: Warp,
) -> Vec<f32> {
    let half = (rf / 2) as f32;
    let mut out = vec![0f32; 3 * rf * rf];
    let max_x = (padded.width - 1) as f32;
    let max_y = (padded.rows - 1) as f32;
    let [a, b, c, d] = warp;
    for py in 0..rf {
        for px in 0..rf {
            let (dx, dy) = (px as f32 - half, py as f32 - half);
            let x = (center.0 + a * dx + b * dy + pad as f32).clamp(0.0, max_x);
            let y = (center.1 + c * dx + d * dy + pad as f32).clamp(0.0, max_y);
            let (x0, y0) = (x.floor() as usize, y.floor() as usize);
            let (x1, y1) = (
                (x0 + 1).min(padded.width - 1),
                (y0 + 1).min(padded.rows - 1),
            );
            let (fx, fy) = (x - x0 as f32, y - y0 as f32);
            for ch in 0..3 {
                let v = (1.0 - fx) * (1.0 - fy) * padded.get(ch, x0, y0)
                    + fx * (1.0 - fy) * padded.get(ch, x1, y0)
                    + (1.0 - fx) * fy * padded.get(ch, x0, y1)
                    + fx * fy * padded.get(ch, x1, y1);
                out[(ch * rf + py) * rf + px] = v;
            }
        }
    }
    out
}

/// Patches for `triplets` of `scene` under `net`'s normalisation and receptive field.
pub fn scene_patches(scene: &Scene, net: &SdcNetConfig, triplets: &[Triplet]) -> Vec<PatchTriplet> {
    scene_patches_sized(scene, net.mean, net.std, net.receptive_field(), triplets)
}

/// [`scene_patches`] of `rf x rf` pixels, normalised with `mean` and `std` (a strided
/// network's patch side).
pub fn scene_patches_sized(
    scene: &Scene,
    mean: [f32; 3],
    std: [f32; 3],
    rf: usize,
    triplets: &[Triplet],
) -> Vec<PatchTriplet> {
    let pad = rf / 2 + 1;
    let a = prepare_input_norm(&scene.first, mean, std, pad);
    let b = prepare_input_norm(&scene.second, mean, std, pad);
    triplets
        .iter()
        .map(|t| PatchTriplet {
            reference: cut_patch(&a, pad, rf, t.reference),
            positive: cut_patch(&b, pad, rf, t.positive),
            negative: cut_patch(&b, pad, rf, t.negative),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::dense::prepare_input;
    use crate::train::test_util::scene;

    #[test]
    fn patches_are_centred_and_bilinear() {
        let s = scene();
        let cfg = SdcNetConfig::tiny();
        let rf = cfg.receptive_field();
        let pad = rf / 2 + 1;
        let a = prepare_input(&s.first, &cfg, pad);
        let p = cut_patch(&a, pad, rf, (10.0, 12.0));
        // The patch centre is the (normalised) pixel itself.
        let c = rf / 2;
        let want = (s.first.get(10, 12, 1) - cfg.mean[1]) / cfg.std[1];
        assert!((p[(rf + c) * rf + c] - want).abs() < 1e-6);
        // Half-way between two pixels: their mean.
        let h = cut_patch(&a, pad, rf, (10.5, 12.0));
        let next = (s.first.get(11, 12, 1) - cfg.mean[1]) / cfg.std[1];
        assert!((h[(rf + c) * rf + c] - (want + next) / 2.0).abs() < 1e-5);
    }

    #[test]
    fn warped_patches_sample_the_deformed_grid() {
        let s = scene();
        let cfg = SdcNetConfig::tiny();
        let rf = cfg.receptive_field();
        let pad = rf / 2 + 1;
        let a = prepare_input(&s.first, &cfg, pad);
        let centre = (20.0, 18.0);
        assert_eq!(
            cut_patch_warped(&a, pad, rf, centre, IDENTITY),
            cut_patch(&a, pad, rf, centre)
        );
        // Columns scaled by 2 and rows sheared: the patch pixel at offset (dx, dy) is the
        // plain patch's pixel at (2 dx, dy + dx) where that lies inside it.
        let w = cut_patch_warped(&a, pad, rf, centre, [2.0, 0.0, 1.0, 1.0]);
        let plain = cut_patch(&a, pad, rf, centre);
        let h = (rf / 2) as isize;
        let at = |p: &[f32], dx: isize, dy: isize| {
            p[(rf as isize + h + dy) as usize * rf + (h + dx) as usize]
        };
        for (dx, dy) in [(0isize, 0isize), (1, 0), (-2, 1), (3, -4), (-3, 2)] {
            assert_eq!(at(&w, dx, dy), at(&plain, 2 * dx, dy + dx), "({dx}, {dy})");
        }
        assert_ne!(w, plain);
    }

    #[test]
    fn random_warps_stay_in_range_and_keep_stereo_rows() {
        let mut rng = Rng::new(3);
        let mut moved = false;
        for _ in 0..200 {
            let [a, b, c, d] = random_warp(&mut rng, Task::Stereo, 0.3);
            assert!((a - 1.0).abs() <= 0.3 && b.abs() <= 0.3);
            assert_eq!((c, d), (0.0, 1.0));
            let [a, b, c, d] = random_warp(&mut rng, Task::Flow, 0.3);
            assert!([a - 1.0, b, c, d - 1.0].iter().all(|v| v.abs() <= 0.3));
            assert!(a * d - b * c > 0.0);
            moved |= c != 0.0;
        }
        assert!(moved);
        assert_eq!(random_warp(&mut Rng::new(1), Task::Flow, 0.0), IDENTITY);
    }
}
