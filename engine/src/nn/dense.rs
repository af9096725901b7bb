//! Dense, tiled inference: every pixel of an image gets the descriptor of the receptive-field
//! patch centred on it.
//!
//! The normalised image is padded by `M = (rf - 1) / 2` pixels with reflection (`dcb|abcd|cba`),
//! then cut into output tiles of `tile x tile` pixels, each read with its `M`-pixel halo. The
//! network uses valid convolutions only, so a tile's output depends on its halo'd input alone:
//! the tiled result is identical to the untiled one and to patch-wise evaluation, while peak
//! memory is bounded by the tile size (about `4 * 256 * (tile + 2M)^2` bytes for SDC's widest
//! activation: 0.35 GB at the default tile of 512).

use burn::tensor::{Device, Tensor, TensorData};

use super::fast::{Activation, FastSdc};
use super::model::{SdcNet, SdcNetConfig};
use crate::image::Image;

/// Which implementation runs the network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum InferenceBackend {
    /// The dedicated shifted-GEMM CPU path ([`FastSdc`]). Default.
    Fast,
    /// burn's own forward on the module's device (flex on the CPU; wgpu with that feature).
    Burn,
}

/// Default output tile side in pixels.
pub const DEFAULT_TILE: usize = 512;

/// Mirror index for reflection padding (period `2n - 2`, the edge pixel not repeated).
pub fn reflect(i: isize, n: usize) -> usize {
    if n == 1 {
        return 0;
    }
    let period = 2 * (n as isize - 1);
    let mut i = i.rem_euclid(period);
    if i >= n as isize {
        i = period - i;
    }
    i as usize
}

/// Normalises an image (gray replicated to RGB) with `mean` / `std` and pads it by `pad` pixels
/// with reflection, returned channel-major (`3 x (h + 2 pad) x (w + 2 pad)`).
pub fn prepare_input(image: &Image<f32>, config: &SdcNetConfig, pad: usize) -> Activation {
    let rgb = image.to_rgb();
    let (w, h) = rgb.size();
    let (pw, ph) = (w + 2 * pad, h + 2 * pad);
    let mut data = vec![0f32; 3 * pw * ph];
    for c in 0..3 {
        let (mean, std) = (config.mean[c], config.std[c]);
        for y in 0..ph {
            let sy = reflect(y as isize - pad as isize, h);
            let row = &mut data[(c * ph + y) * pw..(c * ph + y + 1) * pw];
            for (x, v) in row.iter_mut().enumerate() {
                let sx = reflect(x as isize - pad as isize, w);
                *v = (rgb.get(sx, sy, c) - mean) / std;
            }
        }
    }
    Activation::new(3, ph, pw, data)
}

/// Cuts `rows x cols` starting at `(x0, y0)` out of a channel-major activation.
fn crop(a: &Activation, x0: usize, y0: usize, cols: usize, rows: usize) -> Activation {
    let mut data = Vec::with_capacity(a.channels * rows * cols);
    for c in 0..a.channels {
        for y in y0..y0 + rows {
            for x in x0..x0 + cols {
                data.push(a.get(c, x, y));
            }
        }
    }
    Activation::new(a.channels, rows, cols, data)
}

/// Runs the network on one halo'd input tile with burn.
fn burn_forward(net: &SdcNet, device: &Device, tile: &Activation) -> Activation {
    let mut data = Vec::with_capacity(tile.channels * tile.rows * tile.width);
    for c in 0..tile.channels {
        for y in 0..tile.rows {
            for x in 0..tile.width {
                data.push(tile.get(c, x, y));
            }
        }
    }
    let input = Tensor::<4>::from_data(
        TensorData::new(data, [1, tile.channels, tile.rows, tile.width]),
        device,
    );
    let out = net.forward(input);
    let [_, c, h, w] = out.dims();
    let values = out
        .into_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .expect("f32 output");
    Activation::new(c, h, w, values)
}

/// A network ready for dense inference.
#[derive(Debug, Clone)]
pub struct DenseSdc {
    pub config: SdcNetConfig,
    pub net: SdcNet,
    pub device: Device,
    fast: FastSdc,
    pub backend: InferenceBackend,
    /// Output tile side in pixels.
    pub tile: usize,
}

impl DenseSdc {
    pub fn new(config: SdcNetConfig, net: SdcNet, device: Device) -> Self {
        let fast = FastSdc::from_net(&net, &config);
        Self {
            config,
            net,
            device,
            fast,
            backend: InferenceBackend::Fast,
            tile: DEFAULT_TILE,
        }
    }

    pub fn with_backend(mut self, backend: InferenceBackend) -> Self {
        self.backend = backend;
        self
    }

    pub fn with_tile(mut self, tile: usize) -> Self {
        self.tile = tile.max(1);
        self
    }

    /// Margin `M = (rf - 1) / 2`.
    pub fn margin(&self) -> usize {
        (self.config.receptive_field() - 1) / 2
    }

    /// Runs one halo'd channel-major input (normalised) through the selected backend.
    pub fn forward_activation(&self, input: &Activation) -> Activation {
        match self.backend {
            InferenceBackend::Fast => self.fast.forward(input.clone()),
            InferenceBackend::Burn => burn_forward(&self.net, &self.device, input),
        }
    }

    /// The descriptor of every pixel: a `width x height x dim` image (pixel-contiguous).
    pub fn describe(&self, image: &Image<f32>) -> Image<f32> {
        let m = self.margin();
        let padded = prepare_input(image, &self.config, m);
        let (w, h) = image.size();
        let dim = self.config.dim();
        let mut out = vec![0f32; w * h * dim];
        let t = self.tile;
        for ty in (0..h).step_by(t) {
            for tx in (0..w).step_by(t) {
                let (tw, th) = (t.min(w - tx), t.min(h - ty));
                let tile = crop(&padded, tx, ty, tw + 2 * m, th + 2 * m);
                let y = self.forward_activation(&tile);
                debug_assert_eq!((y.width, y.rows, y.channels), (tw, th, dim));
                for yy in 0..th {
                    for xx in 0..tw {
                        let o = ((ty + yy) * w + tx + xx) * dim;
                        for (c, v) in out[o..o + dim].iter_mut().enumerate() {
                            *v = y.get(c, xx, yy);
                        }
                    }
                }
            }
        }
        Image::from_vec(w, h, dim, out).expect("sized from the image")
    }

    /// The descriptor of one `rf x rf` patch centred on `(x, y)` of the padded image — the
    /// patch-wise evaluation that [`Self::describe`] must equal.
    pub fn describe_patch(&self, image: &Image<f32>, x: usize, y: usize) -> Vec<f32> {
        let m = self.margin();
        let padded = prepare_input(image, &self.config, m);
        let rf = 2 * m + 1;
        let patch = crop(&padded, x, y, rf, rf);
        let out = self.forward_activation(&patch);
        (0..out.channels).map(|c| out.get(c, 0, 0)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reflection_indices() {
        let r: Vec<usize> = (-3..7).map(|i| reflect(i, 4)).collect();
        assert_eq!(r, vec![3, 2, 1, 0, 1, 2, 3, 2, 1, 0]);
        assert_eq!(reflect(-5, 1), 0);
        // Far outside a small image still lands inside.
        assert!(reflect(40, 3) < 3 && reflect(-40, 3) < 3);
    }
}
