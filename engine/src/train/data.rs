//! The data path of training: patches cut around triplets (and, in [`super::run`], the
//! sampling of triplets from scenes).

use crate::nn::dense::prepare_input;
use crate::nn::fast::Activation;
use crate::nn::SdcNetConfig;
use crate::scene::Scene;
use crate::triplets::Triplet;

/// The three patches of a triplet, each `3 x rf x rf` (channel-major), normalised.
#[derive(Debug, Clone)]
pub struct PatchTriplet {
    pub reference: Vec<f32>,
    pub positive: Vec<f32>,
    pub negative: Vec<f32>,
}

/// Cuts the `rf x rf` patch centred on `(x, y)` (sub-pixel: bilinear) out of a normalised
/// image padded by at least `rf / 2` (from [`prepare_input`]; `pad` is its padding).
pub fn cut_patch(padded: &Activation, pad: usize, rf: usize, center: (f32, f32)) -> Vec<f32> {
    let half = (rf / 2) as f32;
    let mut out = vec![0f32; 3 * rf * rf];
    let max_x = (padded.width - 1) as f32;
    let max_y = (padded.rows - 1) as f32;
    for py in 0..rf {
        for px in 0..rf {
            let x = (center.0 + px as f32 - half + pad as f32).clamp(0.0, max_x);
            let y = (center.1 + py as f32 - half + pad as f32).clamp(0.0, max_y);
            let (x0, y0) = (x.floor() as usize, y.floor() as usize);
            let (x1, y1) = (
                (x0 + 1).min(padded.width - 1),
                (y0 + 1).min(padded.rows - 1),
            );
            let (fx, fy) = (x - x0 as f32, y - y0 as f32);
            for c in 0..3 {
                let v = (1.0 - fx) * (1.0 - fy) * padded.get(c, x0, y0)
                    + fx * (1.0 - fy) * padded.get(c, x1, y0)
                    + (1.0 - fx) * fy * padded.get(c, x0, y1)
                    + fx * fy * padded.get(c, x1, y1);
                out[(c * rf + py) * rf + px] = v;
            }
        }
    }
    out
}

/// Patches for `triplets` of `scene` under `net`'s normalisation and receptive field.
pub fn scene_patches(scene: &Scene, net: &SdcNetConfig, triplets: &[Triplet]) -> Vec<PatchTriplet> {
    let rf = net.receptive_field();
    let pad = rf / 2 + 1;
    let a = prepare_input(&scene.first, net, pad);
    let b = prepare_input(&scene.second, net, pad);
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
}
