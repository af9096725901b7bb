//! Dense, tiled inference: every pixel of an image gets the descriptor of the receptive-field
//! patch centred on it.
//!
//! The normalised image is padded by `M = (rf - 1) / 2` pixels with reflection (`dcb|abcd|cba`),
//! then cut into output tiles of at most `tile_pixels` pixels (at most [`MAX_TILE_WIDTH`] wide,
//! split evenly), each read with its `M`-pixel halo. The network uses valid convolutions only,
//! so a tile's output depends on its halo'd input alone: the tiled result is identical to the
//! untiled one and to patch-wise evaluation, while peak memory is bounded by the tile size
//! (SDC's widest activation, 256 channels, needs two buffers of about `4 * 256 * tile_pixels`
//! bytes: about 0.6 GB at the default of 256 K pixels; a 620x375 image is a single tile).
//! The output feature map itself is `4 * dim` bytes per pixel (3 GB for a 6 MP image at 128-d):
//! callers that cannot hold it describe regions (see [`DenseSdc::describe_region`]).

use burn::tensor::{Device, Tensor, TensorData};

use super::bf16::Bf16Sdc;
use super::fast::{Activation, FastSdc};
use super::model::{SdcNet, SdcNetConfig};
use crate::image::Image;
use crate::kernels::matmul::{Precision, Tier};

/// Which implementation runs the network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum InferenceBackend {
    /// The dedicated shifted-GEMM CPU path ([`FastSdc`]). Default.
    Fast,
    /// burn's own forward on the module's device (flex on the CPU; wgpu with that feature).
    Burn,
}

/// Default output pixels per tile.
pub const DEFAULT_TILE: usize = 256 * 1024;

/// Widest tile, in output pixels.
pub const MAX_TILE_WIDTH: usize = 1024;

/// Tile width and height for a `w x h` output and a budget of `tile_pixels`: the width split
/// evenly into pieces of at most [`MAX_TILE_WIDTH`], the height into pieces that keep each tile
/// within the budget.
pub fn tile_shape(w: usize, h: usize, tile_pixels: usize) -> (usize, usize) {
    let budget = tile_pixels.max(1);
    let ntx = w.div_ceil(MAX_TILE_WIDTH.min(budget));
    let tw = w.div_ceil(ntx.max(1)).max(1);
    let th = (budget / tw).clamp(1, h.max(1));
    let nty = h.div_ceil(th);
    (tw, h.div_ceil(nty.max(1)).max(1))
}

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
/// with reflection, returned pixel-major (`(h + 2 pad) x (w + 2 pad) x 3`).
pub fn prepare_input(image: &Image<f32>, config: &SdcNetConfig, pad: usize) -> Activation {
    prepare_input_norm(image, config.mean, config.std, pad)
}

/// [`prepare_input`] with a given per-channel mean and standard deviation.
pub fn prepare_input_norm(
    image: &Image<f32>,
    mean: [f32; 3],
    std: [f32; 3],
    pad: usize,
) -> Activation {
    let rgb = image.to_rgb();
    let (w, h) = rgb.size();
    let (pw, ph) = (w + 2 * pad, h + 2 * pad);
    let mut data = Vec::with_capacity(3 * pw * ph);
    for y in 0..ph {
        let sy = reflect(y as isize - pad as isize, h);
        for x in 0..pw {
            let sx = reflect(x as isize - pad as isize, w);
            let p = rgb.pixel(sx, sy);
            for ((v, mean), std) in p.iter().zip(mean).zip(std) {
                data.push((v - mean) / std);
            }
        }
    }
    Activation::new(3, ph, pw, data)
}

/// Cuts `rows x cols` pixels starting at `(x0, y0)` out of an activation.
fn crop(a: &Activation, x0: usize, y0: usize, cols: usize, rows: usize) -> Activation {
    let mut data = Vec::with_capacity(a.channels * rows * cols);
    for y in y0..y0 + rows {
        for x in x0..x0 + cols {
            data.extend_from_slice(a.pixel(x, y));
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
    // NCHW -> pixel-major.
    let out = net.forward(input).permute([0, 2, 3, 1]);
    let [_, h, w, c] = out.dims();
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
    /// The bf16 network, when [`Self::with_precision`] chose bf16.
    bf16: Option<Bf16Sdc>,
    pub backend: InferenceBackend,
    /// Output pixels per tile.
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
            bf16: None,
            backend: InferenceBackend::Fast,
            tile: DEFAULT_TILE,
        }
    }

    pub fn with_backend(mut self, backend: InferenceBackend) -> Self {
        self.backend = backend;
        self
    }

    /// Arithmetic of the fast backend: fp32 (the default of [`Self::new`]: exact against burn)
    /// or bf16 on the best bf16 tier of this CPU ([`crate::kernels::matmul::best_tier`]). Errors name the
    /// missing CPU feature, or the burn backend, which computes in fp32 only.
    pub fn with_precision(mut self, precision: Precision) -> Result<Self, String> {
        self.bf16 = match precision {
            Precision::Fp32 => None,
            Precision::Bf16 => {
                if self.backend == InferenceBackend::Burn {
                    return Err(
                        "--precision bf16 needs the fast backend (burn computes in fp32)".into(),
                    );
                }
                Some(Bf16Sdc::from_net(
                    &self.net,
                    &self.config,
                    precision.tier()?,
                ))
            }
        };
        Ok(self)
    }

    /// The precision the network runs in.
    pub fn precision(&self) -> Precision {
        if self.bf16.is_some() {
            Precision::Bf16
        } else {
            Precision::Fp32
        }
    }

    /// The kernel tier the network's convolutions run on (`fp32` for the burn backend too).
    pub fn kernel(&self) -> Tier {
        self.bf16.as_ref().map_or(Tier::Fp32, Bf16Sdc::tier)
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
            InferenceBackend::Fast => match &self.bf16 {
                Some(b) => b.forward(input),
                None => self.fast.forward(input.clone()),
            },
            InferenceBackend::Burn => burn_forward(&self.net, &self.device, input),
        }
    }

    /// The descriptor of every pixel: a `width x height x dim` image (pixel-contiguous).
    pub fn describe(&self, image: &Image<f32>) -> Image<f32> {
        self.describe_region(image, 0, 0, image.width(), image.height())
    }

    /// The descriptors of the `w x h` region at `(x0, y0)` of `image` (each pixel still sees its
    /// full receptive field, reflected at the image border): identical to the same pixels of
    /// [`Self::describe`], for callers that process big images piece by piece.
    pub fn describe_region(
        &self,
        image: &Image<f32>,
        x0: usize,
        y0: usize,
        w: usize,
        h: usize,
    ) -> Image<f32> {
        let m = self.margin();
        let padded = prepare_input(image, &self.config, m);
        let w = w.min(image.width().saturating_sub(x0));
        let h = h.min(image.height().saturating_sub(y0));
        let dim = self.config.dim();
        let mut out = vec![0f32; w * h * dim];
        let (tw0, th0) = tile_shape(w, h, self.tile);
        for ty in (0..h).step_by(th0) {
            for tx in (0..w).step_by(tw0) {
                let (tw, th) = (tw0.min(w - tx), th0.min(h - ty));
                let tile = crop(&padded, x0 + tx, y0 + ty, tw + 2 * m, th + 2 * m);
                let y = self.forward_activation(&tile);
                debug_assert_eq!((y.width, y.rows, y.channels), (tw, th, dim));
                for yy in 0..th {
                    let o = ((ty + yy) * w + tx) * dim;
                    for xx in 0..tw {
                        out[o + xx * dim..o + (xx + 1) * dim].copy_from_slice(y.pixel(xx, yy));
                    }
                }
            }
        }
        Image::from_vec(w, h, dim, out).expect("sized from the region")
    }

    /// The descriptor of one `rf x rf` patch centred on `(x, y)` of the padded image — the
    /// patch-wise evaluation that [`Self::describe`] must equal.
    pub fn describe_patch(&self, image: &Image<f32>, x: usize, y: usize) -> Vec<f32> {
        let m = self.margin();
        let padded = prepare_input(image, &self.config, m);
        let rf = 2 * m + 1;
        let patch = crop(&padded, x, y, rf, rf);
        self.forward_activation(&patch).pixel(0, 0).to_vec()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tile_shapes_stay_within_budget() {
        assert_eq!(tile_shape(620, 375, DEFAULT_TILE), (620, 375));
        assert_eq!(tile_shape(1242, 375, DEFAULT_TILE), (621, 375));
        let (tw, th) = tile_shape(2964, 1988, DEFAULT_TILE);
        assert!(tw <= MAX_TILE_WIDTH && tw * th <= DEFAULT_TILE, "{tw}x{th}");
        assert_eq!(tile_shape(37, 29, 64), (37, 1));
        assert_eq!(tile_shape(10, 10, 1), (1, 1));
    }

    #[test]
    fn reflection_indices() {
        let r: Vec<usize> = (-3..7).map(|i| reflect(i, 4)).collect();
        assert_eq!(r, vec![3, 2, 1, 0, 1, 2, 3, 2, 1, 0]);
        assert_eq!(reflect(-5, 1), 0);
        // Far outside a small image still lands inside.
        assert!(reflect(40, 3) < 3 && reflect(-40, 3) < 3);
    }
}
