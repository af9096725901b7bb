//! Table 1's strided learned baselines as burn modules: networks that sub-sample (strided
//! convolutions or max pooling), so a dense pass gives a map at `1 / factor` of the image that
//! [`StridedDense`] upsamples bilinearly to every pixel — the paper's reason for Table 1's
//! *Factor* column, and what SDC avoids.
//!
//! Each preset is stated layer by layer with its source below. `Conv(k, n, s, p)` is a `k x k`
//! convolution with `n` outputs, stride `s` and zero padding `p`; `Pool(2)` a 2x2 max pool of
//! stride 2. Inputs are RGB, normalised with the same mean and standard deviation as SDC's, and
//! every network ends in a per-pixel L2 normalisation so that all descriptors of Table 1 train
//! and compare under one loss. Parameter counts include biases and batch-norm scales / shifts.
//!
//! Dense geometry: each layer moves the centre of output pixel 0 by `((k - 1) / 2 - p) * j`
//! input pixels (`j`: the stride so far) and multiplies `j` by its stride, so output `i` is
//! centred at `c0 + factor * i` of the network's input. The image is reflection-padded by half
//! the network's receptive field, and image pixel `x` reads the map at `(x + pad - c0) /
//! factor`, bilinearly (clamped at the map's border), renormalised to unit length.

use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig2d};
use burn::tensor::module::max_pool2d;
use burn::tensor::ops::MaxPoolOptions;
use burn::tensor::{Device, Tensor, TensorData};

use super::dense::reflect;
use super::NnError;
use crate::image::Image;

/// The non-linearity after a layer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Act {
    /// None (the last layer of L2Net).
    Linear,
    Relu,
    /// Leaky ReLU with slope 0.1 (PatchBatch's).
    Leaky,
}

/// One layer: a convolution, optionally batch-normalised, its non-linearity, optionally a 2x2
/// max pool of stride 2 after it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct StridedLayer {
    pub kernel: usize,
    pub channels: usize,
    pub stride: usize,
    pub padding: usize,
    pub batch_norm: bool,
    pub act: Act,
    pub pool: bool,
}

const fn conv(
    kernel: usize,
    channels: usize,
    stride: usize,
    padding: usize,
    act: Act,
) -> StridedLayer {
    StridedLayer {
        kernel,
        channels,
        stride,
        padding,
        batch_norm: false,
        act,
        pool: false,
    }
}

/// A strided network: its layers and the patch side its paper trains it on (Table 1's RF).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StridedNetConfig {
    pub name: String,
    pub layers: Vec<StridedLayer>,
    /// The patch side the network describes (its paper's input size; Table 1's RF column).
    pub patch: usize,
    /// Per-channel input mean and standard deviation (SDC's, see [`super::SdcNetConfig`]).
    pub mean: [f32; 3],
    pub std: [f32; 3],
}

impl StridedNetConfig {
    fn with_layers(name: &str, patch: usize, layers: Vec<StridedLayer>) -> Self {
        let d = super::SdcNetConfig::sdc();
        Self {
            name: name.into(),
            layers,
            patch,
            mean: d.mean,
            std: d.std,
        }
    }

    /// L2Net (Tian et al., CVPR 2017), the paper's variant: a single stream without batch
    /// normalisation, on 32x32 patches: `Conv(3,32,1,1) - Conv(3,32,1,1) - Conv(3,64,2,1) -
    /// Conv(3,64,1,1) - Conv(3,128,2,1) - Conv(3,128,1,1) - Conv(8,128,1,0)`, ReLU after every
    /// layer but the last. 1,335,712 parameters (Table 1: 1.34 M), factor 4 (Table 1: 4), a
    /// 32-px patch (Table 1's RF 32; the padded stack reaches 51 px of a dense image).
    pub fn l2net() -> Self {
        use Act::{Linear, Relu};
        Self::with_layers(
            "l2net",
            32,
            vec![
                conv(3, 32, 1, 1, Relu),
                conv(3, 32, 1, 1, Relu),
                conv(3, 64, 2, 1, Relu),
                conv(3, 64, 1, 1, Relu),
                conv(3, 128, 2, 1, Relu),
                conv(3, 128, 1, 1, Relu),
                conv(8, 128, 1, 0, Linear),
            ],
        )
    }

    /// PatchBatch (Gadot & Wolf, CVPR 2016; its published `model_CENTSD_33conv`) on 51x51
    /// patches: `Conv(3,32,1,0) - Pool(2) - Conv(3,64,1,0) - Pool(2) - Conv(3,128,1,0) -
    /// Pool(2) - Conv(3,256,1,0) - Pool(2) - Conv(2,512,1,0)`, each convolution batch-normalised
    /// and followed by a leaky ReLU (0.1). 915,200 parameters (Table 1: 0.92 M). Its four pools
    /// give a factor of 16 (Table 1 states 8), and a 51-px patch (Table 1's RF; the stack's
    /// receptive field is 62 px, which its published code reaches with ceiling-mode pools).
    pub fn patchbatch() -> Self {
        let bn = |channels: usize, kernel: usize, pool: bool| StridedLayer {
            kernel,
            channels,
            stride: 1,
            padding: 0,
            batch_norm: true,
            act: Act::Leaky,
            pool,
        };
        Self::with_layers(
            "patchbatch",
            51,
            vec![
                bn(32, 3, true),
                bn(64, 3, true),
                bn(128, 3, true),
                bn(256, 3, true),
                bn(512, 2, false),
            ],
        )
    }

    /// The names of the strided presets.
    pub const PRESETS: [&'static str; 2] = ["l2net", "patchbatch"];

    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "l2net" => Some(Self::l2net()),
            "patchbatch" => Some(Self::patchbatch()),
            _ => None,
        }
    }

    /// Descriptor dimension.
    pub fn dim(&self) -> usize {
        self.layers.last().map_or(0, |l| l.channels)
    }

    /// Parameters: convolution weights and biases, batch-norm scales and shifts.
    pub fn num_params(&self) -> usize {
        let mut cin = 3;
        let mut n = 0;
        for l in &self.layers {
            n += l.channels * cin * l.kernel * l.kernel + l.channels;
            if l.batch_norm {
                n += 2 * l.channels;
            }
            cin = l.channels;
        }
        n
    }

    /// The sub-sampling factor: the product of the strides and pools.
    pub fn factor(&self) -> usize {
        self.layers
            .iter()
            .map(|l| l.stride * if l.pool { 2 } else { 1 })
            .product()
    }

    /// `(receptive field, c0)`: the side of the input window one output pixel sees, and the
    /// input position (pixel units, may be fractional) output pixel 0 is centred on.
    pub fn geometry(&self) -> (usize, f64) {
        let (mut rf, mut jump, mut c0) = (1usize, 1usize, 0.0f64);
        for l in &self.layers {
            rf += (l.kernel - 1) * jump;
            c0 += ((l.kernel as f64 - 1.0) / 2.0 - l.padding as f64) * jump as f64;
            jump *= l.stride;
            if l.pool {
                rf += jump;
                c0 += 0.5 * jump as f64;
                jump *= 2;
            }
        }
        (rf, c0)
    }

    /// Seeded random weights (burn's initialisers).
    pub fn init_seeded(&self, device: &Device, seed: u64) -> StridedNet {
        super::model::seeded(device, seed, || self.init(device))
    }

    fn init(&self, device: &Device) -> StridedNet {
        let mut cin = 3;
        let (mut convs, mut norms) = (Vec::new(), Vec::new());
        for l in &self.layers {
            let p = l.padding;
            convs.push(
                Conv2dConfig::new([cin, l.channels], [l.kernel, l.kernel])
                    .with_stride([l.stride, l.stride])
                    .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
                    .init(device),
            );
            if l.batch_norm {
                norms.push(BatchNormConfig::new(l.channels).init(device));
            }
            cin = l.channels;
        }
        StridedNet {
            convs,
            norms,
            layers: self.layers.clone(),
        }
    }
}

/// See [`StridedNetConfig`]: one convolution per layer, one batch norm per normalised layer.
#[derive(Module, Debug)]
pub struct StridedNet {
    pub convs: Vec<Conv2d>,
    pub norms: Vec<BatchNorm>,
    #[module(skip)]
    pub layers: Vec<StridedLayer>,
}

impl StridedNet {
    /// `[batch, 3, h, w]` → `[batch, dim, h', w']`, unit length along the channels.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let mut x = x;
        let mut norms = self.norms.iter();
        for (l, c) in self.layers.iter().zip(&self.convs) {
            x = c.forward(x);
            if l.batch_norm {
                if let Some(n) = norms.next() {
                    x = n.forward(x);
                }
            }
            x = match l.act {
                Act::Linear => x,
                Act::Relu => burn::tensor::activation::relu(x),
                Act::Leaky => burn::tensor::activation::leaky_relu(x, 0.1),
            };
            if l.pool {
                x = max_pool2d(x, MaxPoolOptions::new([2, 2]));
            }
        }
        let norm = x
            .clone()
            .powf_scalar(2.0)
            .sum_dim(1)
            .sqrt()
            .clamp_min(1e-12);
        x / norm
    }
}

/// A strided network as a dense descriptor: the map at `1 / factor`, upsampled bilinearly.
#[derive(Debug, Clone)]
pub struct StridedDense {
    pub config: StridedNetConfig,
    pub net: StridedNet,
    pub device: Device,
}

impl StridedDense {
    /// Bytes per image pixel of a dense pass: the widest activation (first layers, at full
    /// resolution before the first sub-sampling) counted twice (a layer's input and output),
    /// plus the output map.
    pub fn peak_bytes_per_pixel(&self) -> usize {
        let (mut scale, mut widest) = (1usize, 0usize);
        for l in &self.config.layers {
            widest = widest.max(l.channels * 4 / (scale * scale).max(1));
            scale *= l.stride * if l.pool { 2 } else { 1 };
        }
        2 * widest + 4 * self.config.dim() + 64
    }

    /// The `1 / factor` map of `image` (pixel-major) with its geometry: `(map, pad, c0)`.
    pub fn coarse(&self, image: &Image<f32>) -> Result<(Image<f32>, usize, f64), NnError> {
        let rgb = image.to_rgb();
        let (w, h) = rgb.size();
        let (rf, c0) = self.config.geometry();
        let f = self.config.factor();
        let pad = rf / 2;
        // Extra padding on the far sides so the last output centre lies past the last pixel.
        let (pw, ph) = (w + 2 * pad + f, h + 2 * pad + f);
        let mut data = vec![0.0f32; 3 * pw * ph];
        for c in 0..3 {
            for y in 0..ph {
                let sy = reflect(y as isize - pad as isize, h);
                for x in 0..pw {
                    let sx = reflect(x as isize - pad as isize, w);
                    let v = rgb.pixel(sx, sy)[c];
                    data[(c * ph + y) * pw + x] = (v - self.config.mean[c]) / self.config.std[c];
                }
            }
        }
        let input = Tensor::<4>::from_data(TensorData::new(data, [1, 3, ph, pw]), &self.device);
        let out = self.net.forward(input).permute([0, 2, 3, 1]);
        let [_, mh, mw, dim] = out.dims();
        if mh == 0 || mw == 0 {
            return Err(NnError::InvalidConfig(format!(
                "{}: the image ({w}x{h}) is smaller than the network's window",
                self.config.name
            )));
        }
        let values = out
            .into_data()
            .convert::<f32>()
            .try_to_vec::<f32>()
            .map_err(|e| NnError::InvalidConfig(format!("{}: {e:?}", self.config.name)))?;
        let map = Image::from_vec(mw, mh, dim, values)
            .map_err(|e| NnError::InvalidConfig(format!("{}: {e}", self.config.name)))?;
        Ok((map, pad, c0))
    }

    /// One unit vector per image pixel: the coarse map read bilinearly at `(x + pad - c0) /
    /// factor`, clamped to the map, renormalised.
    pub fn describe(&self, image: &Image<f32>) -> Result<Image<f32>, NnError> {
        let (w, h) = image.size();
        let (map, pad, c0) = self.coarse(image)?;
        let f = self.config.factor() as f64;
        let dim = map.channels();
        let (mw, mh) = (map.width(), map.height());
        let at = |p: usize, n: usize| {
            let u = ((p + pad) as f64 - c0) / f;
            let u = u.clamp(0.0, (n - 1) as f64);
            let i = (u.floor() as usize).min(n.saturating_sub(2));
            (i, (u - i as f64) as f32, (i + 1).min(n - 1))
        };
        let cols: Vec<_> = (0..w).map(|x| at(x, mw)).collect();
        let mut out = vec![0.0f32; w * h * dim];
        for y in 0..h {
            let (y0, fy, y1) = at(y, mh);
            for (x, &(x0, fx, x1)) in cols.iter().enumerate() {
                let o = &mut out[(y * w + x) * dim..(y * w + x + 1) * dim];
                let taps = [
                    (x0, y0, (1.0 - fx) * (1.0 - fy)),
                    (x1, y0, fx * (1.0 - fy)),
                    (x0, y1, (1.0 - fx) * fy),
                    (x1, y1, fx * fy),
                ];
                for (tx, ty, wt) in taps {
                    for (o, v) in o.iter_mut().zip(map.pixel(tx, ty)) {
                        *o += wt * v;
                    }
                }
                let n = o.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-12);
                o.iter_mut().for_each(|v| *v /= n);
            }
        }
        Image::from_vec(w, h, dim, out)
            .map_err(|e| NnError::InvalidConfig(format!("{}: {e}", self.config.name)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_1_columns_of_the_strided_baselines() {
        let l2 = StridedNetConfig::l2net();
        assert_eq!(l2.num_params(), 1_335_712);
        assert_eq!((l2.factor(), l2.patch, l2.dim()), (4, 32, 128));
        // The padded stack: 51 px, output 0 centred 14 px into the input.
        assert_eq!(l2.geometry(), (51, 14.0));
        let pb = StridedNetConfig::patchbatch();
        assert_eq!(pb.num_params(), 915_200);
        assert_eq!((pb.factor(), pb.patch, pb.dim()), (16, 51, 512));
        assert_eq!(pb.geometry(), (62, 30.5));
    }

    #[test]
    fn dense_maps_are_unit_vectors_at_every_pixel_and_follow_the_coarse_grid() {
        let device = crate::nn::default_device();
        let config = StridedNetConfig::l2net();
        let net = config.init_seeded(&device, 5);
        let dense = StridedDense {
            config,
            net,
            device,
        };
        let (w, h) = (41, 23);
        let data: Vec<f32> = (0..w * h * 3)
            .map(|i| ((i * 37 % 101) as f32) / 100.0)
            .collect();
        let image = Image::from_vec(w, h, 3, data).expect("size");
        let (coarse, pad, c0) = dense.coarse(&image).expect("coarse");
        let map = dense.describe(&image).expect("dense");
        assert_eq!((map.width(), map.height(), map.channels()), (w, h, 128));
        for v in map.as_slice().chunks(128) {
            let n: f32 = v.iter().map(|x| x * x).sum();
            assert!((n - 1.0).abs() < 1e-4, "{n}");
        }
        // A pixel on the coarse grid reads exactly that grid vector.
        let f = dense.config.factor() as f64;
        let first = ((pad as f64 - c0) / f).ceil() as usize; // the first grid index inside
        let px = |i: usize| (c0 + f * i as f64) as usize - pad;
        let (x, y) = (px(first), px(first + 1));
        for (a, b) in map.pixel(x, y).iter().zip(coarse.pixel(first, first + 1)) {
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }
        // Deterministic.
        assert_eq!(map, dense.describe(&image).expect("again"));
    }
}
