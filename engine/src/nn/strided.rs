//! Table 1's strided learned baselines as burn modules: networks that sub-sample (strided
//! convolutions or max pooling), so a dense pass gives a map at `1 / factor` of the image that
//! [`StridedDense`] upsamples bilinearly to every pixel — the paper's reason for Table 1's
//! *Factor* column, and what SDC avoids.
//!
//! Each preset is stated layer by layer with its source below. `Conv(k, n, s, p)` is a `k x k`
//! convolution with `n` outputs, stride `s` and zero padding `p`; `Pool(2)` a 2x2 max pool of
//! stride 2 (floor mode: on a whole image its ceiling mode would only change the last map
//! column and row, which the dense pass reads beyond the image only). Inputs are RGB, normalised with the same mean and standard deviation as SDC's, and
//! every network ends in a per-pixel L2 normalisation so that all descriptors of Table 1 train
//! and compare under one loss. Parameter counts include biases and batch-norm scales / shifts.
//!
//! Dense geometry: each layer moves the centre of output pixel 0 by `((k - 1) / 2 - p) * j`
//! input pixels (`j`: the stride so far) and multiplies `j` by its stride, so output `i` is
//! centred at `c0 + factor * i` of the network's input. The image is reflection-padded by half
//! the network's receptive field, and image pixel `x` reads the map at `(x + pad - c0) /
//! factor`, bilinearly (clamped at the map's border), renormalised to unit length.
//!
//! Two streams (2Stream's central-surround design): the second stream, with its own weights and
//! the same layers, runs on the image average-pooled 2x2, so it sees the whole patch at half
//! resolution while the first sees its centre at full resolution. Each stream's map is
//! L2-normalised and upsampled to every pixel on its own grid (its factor is twice the first
//! one's); the two are concatenated and scaled to unit length, so centre and surround weigh
//! the same.

use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig2d};
use burn::tensor::module::{avg_pool2d, max_pool2d};
use burn::tensor::ops::{AvgPoolOptions, MaxPoolOptions};
use burn::tensor::{Device, Tensor, TensorData};

use super::dense::{reflect, InferenceBackend};
use super::fast_strided::{FastStream, Map};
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
    /// Hyperbolic tangent (FlowFieldsCNN's).
    Tanh,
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

/// `l` followed by a 2x2 max pool of stride 2.
const fn pooled(mut l: StridedLayer) -> StridedLayer {
    l.pool = true;
    l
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
    /// A second (surround) stream with the same layers and its own weights on the image
    /// average-pooled 2x2; the descriptor concatenates both (module docs). 2Stream's design.
    #[serde(default)]
    pub surround: bool,
    /// Max pools in ceiling mode (a last, partial window), as PatchBatch's and FlowFieldsCNN's
    /// published code pools, so their stacks fit their papers' patch sides. On a whole image
    /// it only adds map columns beyond the padded image, which no pixel reads.
    #[serde(default)]
    pub ceil_pools: bool,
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
            surround: false,
            ceil_pools: false,
        }
    }

    /// With a surround stream ([`Self::surround`]).
    fn with_surround(mut self) -> Self {
        self.surround = true;
        self
    }

    /// With ceiling-mode pools ([`Self::ceil_pools`]).
    fn with_ceil_pools(mut self) -> Self {
        self.ceil_pools = true;
        self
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
        .with_ceil_pools()
    }

    /// 2Stream (Zagoruyko & Komodakis, CVPR 2015), its central-surround siamese variant
    /// (`siam2stream` of their published Torch models) on 64x64 patches, without the decision
    /// network (as SDC's paper uses it: a descriptor). Two streams with their own weights, each
    /// `Conv(4,96,2,0) - Pool(2) - Conv(3,192,1,0) - Conv(3,256,1,0) - Conv(3,256,1,0)`, ReLU
    /// after every layer but the last: the centre stream on the middle 32x32 pixels, the
    /// surround stream on the whole patch average-pooled to 32x32; the descriptor is both
    /// 256-d outputs concatenated (512-d). 2,406,976 parameters with RGB input (Table 1:
    /// 2.41 M; the published models are grey, 2,400,832). A 64-px patch (Table 1's RF; each
    /// stream's stack reaches 30 px of its own input: 30 and 60 px of the image). Factor 4 for
    /// the centre stream and 8 for the surround (Table 1 states 2); [`Self::factor`] reports
    /// the centre's, the finer grid the map is read on.
    pub fn two_stream() -> Self {
        use Act::{Linear, Relu};
        Self::with_layers(
            "2stream",
            64,
            vec![
                pooled(conv(4, 96, 2, 0, Relu)),
                conv(3, 192, 1, 0, Relu),
                conv(3, 256, 1, 0, Relu),
                conv(3, 256, 1, 0, Linear),
            ],
        )
        .with_surround()
    }

    /// FFCNN, the FlowFieldsCNN descriptor (Bailer, Varanasi & Stricker, CVPR 2017: "CNN-based
    /// patch matching for optical flow with thresholded hinge embedding loss", their
    /// architecture table as we read it; no published code was at hand to check it against)
    /// on 56x56 patches: `Conv(7,64,1,0) - Pool(2) - Conv(5,80,1,0) - Conv(5,160,1,0) -
    /// Pool(2) - Conv(5,256,1,0) - Conv(5,512,1,0) - Conv(1,256,1,0)`, tanh after every layer but the
    /// last (our choice: a linear output before the L2 normalisation, as L2Net's). 4,890,608
    /// parameters with RGB input (Table 1: 4.89 M, which checks the widths and kernels to the
    /// digit), factor 4 (Table 1: 4), a 56-px patch
    /// (Table 1's RF; the stack reaches 58 px of a dense image, and fits 56 with its
    /// ceiling-mode pools).
    pub fn ffcnn() -> Self {
        use Act::{Linear, Tanh};
        Self::with_layers(
            "ffcnn",
            56,
            vec![
                pooled(conv(7, 64, 1, 0, Tanh)),
                conv(5, 80, 1, 0, Tanh),
                pooled(conv(5, 160, 1, 0, Tanh)),
                conv(5, 256, 1, 0, Tanh),
                conv(5, 512, 1, 0, Tanh),
                conv(1, 256, 1, 0, Linear),
            ],
        )
        .with_ceil_pools()
    }

    /// The names of the strided presets.
    pub const PRESETS: [&'static str; 4] = ["l2net", "patchbatch", "2stream", "ffcnn"];

    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "l2net" => Some(Self::l2net()),
            "patchbatch" => Some(Self::patchbatch()),
            "2stream" => Some(Self::two_stream()),
            "ffcnn" => Some(Self::ffcnn()),
            _ => None,
        }
    }

    /// The streams: `false` for the full-resolution one, `true` for the surround.
    fn streams(&self) -> Vec<bool> {
        if self.surround {
            vec![false, true]
        } else {
            vec![false]
        }
    }

    /// Descriptor dimension (both streams' outputs where there are two).
    pub fn dim(&self) -> usize {
        self.layers.last().map_or(0, |l| l.channels) * self.streams().len()
    }

    /// Parameters: convolution weights and biases, batch-norm scales and shifts (each stream
    /// its own).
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
        n * self.streams().len()
    }

    /// The sub-sampling factor of the full-resolution stream: the product of its strides and
    /// pools (a surround stream's is twice this).
    pub fn factor(&self) -> usize {
        self.layers
            .iter()
            .map(|l| l.stride * if l.pool { 2 } else { 1 })
            .product()
    }

    /// `(receptive field, c0)` of the full-resolution stream: the side of the input window one
    /// output pixel sees, and the input position (pixel units, may be fractional) output pixel
    /// 0 is centred on.
    pub fn geometry(&self) -> (usize, f64) {
        self.stream_geometry(false)
    }

    /// [`Self::geometry`] of one stream, in image pixels; the surround stream starts with its
    /// 2x2 average pool.
    pub fn stream_geometry(&self, surround: bool) -> (usize, f64) {
        let (mut rf, mut jump, mut c0) = if surround {
            (2usize, 2usize, 0.5f64)
        } else {
            (1, 1, 0.0)
        };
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
        let streams = self
            .streams()
            .into_iter()
            .map(|half| self.init_stream(device, half))
            .collect();
        StridedNet { streams }
    }

    fn init_stream(&self, device: &Device, half: bool) -> StridedStream {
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
        StridedStream {
            convs,
            norms,
            layers: self.layers.clone(),
            half,
            ceil: self.ceil_pools,
        }
    }
}

/// One stream of a [`StridedNet`]: one convolution per layer, one batch norm per normalised
/// layer; `half`: the input is average-pooled 2x2 first (a surround stream).
#[derive(Module, Debug)]
pub struct StridedStream {
    pub convs: Vec<Conv2d>,
    pub norms: Vec<BatchNorm>,
    #[module(skip)]
    pub layers: Vec<StridedLayer>,
    #[module(skip)]
    pub half: bool,
    /// Max pools in ceiling mode ([`StridedNetConfig::ceil_pools`]).
    #[module(skip)]
    pub ceil: bool,
}

impl StridedStream {
    /// `[batch, 3, h, w]` → `[batch, channels, h', w']`, unit length along the channels.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let mut x = if self.half {
            avg_pool2d(x, AvgPoolOptions::new([2, 2]))
        } else {
            x
        };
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
                Act::Tanh => burn::tensor::activation::tanh(x),
            };
            if l.pool {
                x = max_pool2d(x, MaxPoolOptions::new([2, 2]).with_ceil_mode(self.ceil));
            }
        }
        unit_channels(x)
    }
}

/// `x` scaled to unit length along dimension 1 (the channels).
fn unit_channels<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    let norm = x
        .clone()
        .powf_scalar(2.0)
        .sum_dim(1)
        .sqrt()
        .clamp_min(1e-12);
    x / norm
}

/// See [`StridedNetConfig`]: one stream, or a centre and a surround stream.
#[derive(Module, Debug)]
pub struct StridedNet {
    pub streams: Vec<StridedStream>,
}

impl StridedNet {
    /// Patch descriptors: `[batch, 3, p, p]` (p: the config's patch side) → `[batch, dim]`,
    /// unit length. A full-resolution stream of a two-stream net reads the middle `p / 2`
    /// pixels, the surround stream all of them; each stream is L2-normalised, then their
    /// concatenation (as [`StridedDense::describe`] does). A stream's map is averaged over its
    /// positions (one position for every preset on its patch side).
    pub fn forward_patches(&self, x: Tensor<4>) -> Tensor<2> {
        let [_, _, h, w] = x.dims();
        let two = self.streams.len() > 1;
        let parts: Vec<Tensor<2>> = self
            .streams
            .iter()
            .map(|s| {
                let input = if two && !s.half {
                    let b = x.dims()[0];
                    x.clone()
                        .slice([0..b, 0..3, h / 4..h / 4 + h / 2, w / 4..w / 4 + w / 2])
                } else {
                    x.clone()
                };
                let y = s.forward(input);
                let [b, c, _, _] = y.dims();
                y.mean_dim(2).mean_dim(3).reshape([b, c])
            })
            .collect();
        unit_channels(Tensor::cat(parts, 1))
    }
}

/// One stream's map at `1 / factor` of the (padded) image: output `i` is centred at `c0 +
/// factor * i` of the padded image.
#[derive(Debug, Clone)]
pub struct CoarseMap {
    pub map: Image<f32>,
    pub c0: f64,
    pub factor: usize,
}

/// A strided network as a dense descriptor: the map at `1 / factor`, upsampled bilinearly.
#[derive(Debug, Clone)]
pub struct StridedDense {
    pub config: StridedNetConfig,
    pub net: StridedNet,
    pub device: Device,
    /// [`InferenceBackend::Fast`] (the default): the dedicated CPU forward
    /// ([`super::fast_strided`]) on the CPU device; [`InferenceBackend::Burn`]: burn's forward
    /// (always on a non-CPU device).
    pub backend: InferenceBackend,
}

impl StridedDense {
    /// `net` (built from `config`) on `device`, with the fast backend.
    pub fn new(config: StridedNetConfig, net: StridedNet, device: Device) -> Self {
        Self {
            config,
            net,
            device,
            backend: InferenceBackend::Fast,
        }
    }

    /// The same with another backend.
    pub fn with_backend(mut self, backend: InferenceBackend) -> Self {
        self.backend = backend;
        self
    }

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

    /// The padding of the image (half the widest receptive field), and the padded network
    /// input, normalised, pixel-major (`ph x pw x 3`).
    fn padded_input(&self, image: &Image<f32>) -> (usize, Map) {
        let rgb = image.to_rgb();
        let (w, h) = rgb.size();
        let pad = self
            .config
            .streams()
            .into_iter()
            .map(|s| self.config.stream_geometry(s).0)
            .max()
            .unwrap_or(1)
            / 2;
        // Extra padding on the far sides so the last output centre of the coarsest stream lies
        // past the last pixel.
        let f = self.config.factor() * if self.config.surround { 2 } else { 1 };
        let (pw, ph) = (w + 2 * pad + f, h + 2 * pad + f);
        let mut data = vec![0.0f32; 3 * pw * ph];
        for y in 0..ph {
            let sy = reflect(y as isize - pad as isize, h);
            for x in 0..pw {
                let sx = reflect(x as isize - pad as isize, w);
                let v = rgb.pixel(sx, sy);
                for c in 0..3 {
                    data[(y * pw + x) * 3 + c] = (v[c] - self.config.mean[c]) / self.config.std[c];
                }
            }
        }
        (pad, Map::new(pw, ph, 3, data))
    }

    /// Whether [`Self::coarse`] runs the dedicated CPU forward ([`super::fast_strided`]): with
    /// the fast backend on the CPU device; otherwise burn's forward.
    pub fn uses_fast_forward(&self) -> bool {
        self.backend == InferenceBackend::Fast && self.device == super::default_device()
    }

    /// `stream`'s map of the padded input with burn's forward (the reference, and the GPU path).
    fn burn_stream_map(&self, stream: &StridedStream, input: &Map) -> Result<Map, NnError> {
        let mut planar = vec![0.0f32; input.data.len()];
        let n = input.width * input.height;
        for (i, px) in input.data.chunks_exact(3).enumerate() {
            for c in 0..3 {
                planar[c * n + i] = px[c];
            }
        }
        let x = Tensor::<4>::from_data(
            TensorData::new(planar, [1, 3, input.height, input.width]),
            &self.device,
        );
        let out = stream.forward(x).permute([0, 2, 3, 1]);
        let [_, mh, mw, dim] = out.dims();
        let values = out
            .into_data()
            .convert::<f32>()
            .try_to_vec::<f32>()
            .map_err(|e| NnError::InvalidConfig(format!("{}: {e:?}", self.config.name)))?;
        Ok(Map::new(mw, mh, dim, values))
    }

    /// Each stream's `1 / factor` map of `image` (pixel-major), and the image's padding.
    pub fn coarse(&self, image: &Image<f32>) -> Result<(Vec<CoarseMap>, usize), NnError> {
        self.coarse_with(image, self.uses_fast_forward())
    }

    /// [`Self::coarse`] with the dedicated CPU forward (`fast`) or burn's.
    pub fn coarse_with(
        &self,
        image: &Image<f32>,
        fast: bool,
    ) -> Result<(Vec<CoarseMap>, usize), NnError> {
        let (w, h) = image.size();
        let (pad, input) = self.padded_input(image);
        let name = &self.config.name;
        let mut maps = Vec::new();
        for stream in &self.net.streams {
            let out = if fast {
                FastStream::from_stream(stream).forward(&input)
            } else {
                self.burn_stream_map(stream, &input)?
            };
            if out.width == 0 || out.height == 0 {
                return Err(NnError::InvalidConfig(format!(
                    "{name}: the image ({w}x{h}) is smaller than the network's window"
                )));
            }
            let map = Image::from_vec(out.width, out.height, out.channels, out.data)
                .map_err(|e| NnError::InvalidConfig(format!("{name}: {e}")))?;
            let (_, c0) = self.config.stream_geometry(stream.half);
            let factor = self.config.factor() * if stream.half { 2 } else { 1 };
            maps.push(CoarseMap { map, c0, factor });
        }
        Ok((maps, pad))
    }

    /// One unit vector per image pixel: each stream's coarse map read bilinearly at
    /// `(x + pad - c0) / factor`, clamped to the map, renormalised; the streams concatenated
    /// and scaled to unit length.
    pub fn describe(&self, image: &Image<f32>) -> Result<Image<f32>, NnError> {
        let (w, h) = image.size();
        let (maps, pad) = self.coarse(image)?;
        let dim: usize = maps.iter().map(|m| m.map.channels()).sum();
        let mut out = vec![0.0f32; w * h * dim];
        let mut offset = 0;
        for m in &maps {
            let (map, f) = (&m.map, m.factor as f64);
            let c = map.channels();
            let (mw, mh) = (map.width(), map.height());
            let at = |p: usize, n: usize| {
                let u = ((p + pad) as f64 - m.c0) / f;
                let u = u.clamp(0.0, (n - 1) as f64);
                let i = (u.floor() as usize).min(n.saturating_sub(2));
                (i, (u - i as f64) as f32, (i + 1).min(n - 1))
            };
            let cols: Vec<_> = (0..w).map(|x| at(x, mw)).collect();
            for y in 0..h {
                let (y0, fy, y1) = at(y, mh);
                for (x, &(x0, fx, x1)) in cols.iter().enumerate() {
                    let o = &mut out[(y * w + x) * dim + offset..][..c];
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
            offset += c;
        }
        if maps.len() > 1 {
            let s = 1.0 / (maps.len() as f32).sqrt();
            out.iter_mut().for_each(|v| *v *= s);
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
        // 2Stream: two streams of 1,203,488 parameters each (Table 1: 2.41 M in all); the
        // centre stream's stack sees 30 px, the surround's 60 (of a 64-px patch).
        let ts = StridedNetConfig::two_stream();
        assert_eq!(ts.num_params(), 2 * 1_203_488);
        assert_eq!((ts.factor(), ts.patch, ts.dim()), (4, 64, 512));
        assert_eq!(ts.stream_geometry(false), (30, 14.5));
        assert_eq!(ts.stream_geometry(true), (60, 29.5));
        let ff = StridedNetConfig::ffcnn();
        assert_eq!(ff.num_params(), 4_890_608);
        assert_eq!((ff.factor(), ff.patch, ff.dim()), (4, 56, 256));
        assert_eq!(ff.geometry(), (58, 28.5));
        for name in StridedNetConfig::PRESETS {
            let c = StridedNetConfig::preset(name).expect(name);
            assert_eq!(c.name, name);
        }
    }

    #[test]
    fn every_preset_describes_its_papers_patch_side_with_one_unit_vector() {
        let device = crate::nn::default_device();
        for name in StridedNetConfig::PRESETS {
            let config = StridedNetConfig::preset(name).expect(name);
            let net = config.init_seeded(&device, 3);
            let p = config.patch;
            let data: Vec<f32> = (0..2 * 3 * p * p)
                .map(|i| ((i * 31 % 97) as f32) / 50.0 - 1.0)
                .collect();
            let x = Tensor::<4>::from_data(TensorData::new(data, [2, 3, p, p]), &device);
            // One output position per stream on the paper's patch side (no averaging).
            for s in &net.streams {
                let input = if config.surround && !s.half {
                    x.clone()
                        .slice([0..2, 0..3, p / 4..p / 4 + p / 2, p / 4..p / 4 + p / 2])
                } else {
                    x.clone()
                };
                let [_, _, oh, ow] = s.forward(input).dims();
                assert_eq!((oh, ow), (1, 1), "{name}");
            }
            let y = net.forward_patches(x);
            assert_eq!(y.dims(), [2, config.dim()], "{name}");
            let v = y
                .into_data()
                .convert::<f32>()
                .try_to_vec::<f32>()
                .expect("f32");
            for d in v.chunks(config.dim()) {
                let n: f32 = d.iter().map(|x| x * x).sum();
                assert!((n - 1.0).abs() < 1e-4, "{name}: {n}");
            }
        }
    }

    #[test]
    fn dense_maps_are_unit_vectors_at_every_pixel_and_follow_the_coarse_grid() {
        let device = crate::nn::default_device();
        let (w, h) = (41, 23);
        let data: Vec<f32> = (0..w * h * 3)
            .map(|i| ((i * 37 % 101) as f32) / 100.0)
            .collect();
        let image = Image::from_vec(w, h, 3, data).expect("size");
        for name in StridedNetConfig::PRESETS {
            let config = StridedNetConfig::preset(name).expect(name);
            let net = config.init_seeded(&device, 5);
            let dense = StridedDense::new(config, net, device.clone());
            let dim = dense.config.dim();
            let map = dense.describe(&image).expect("dense");
            assert_eq!((map.width(), map.height(), map.channels()), (w, h, dim));
            for v in map.as_slice().chunks(dim) {
                let n: f32 = v.iter().map(|x| x * x).sum();
                assert!((n - 1.0).abs() < 1e-4, "{name}: {n}");
            }
            // Deterministic.
            assert_eq!(map, dense.describe(&image).expect("again"), "{name}");
            // The dedicated CPU forward and burn's give the same descriptors.
            assert!(dense.uses_fast_forward(), "{name}");
            let burn = dense.clone().with_backend(InferenceBackend::Burn);
            assert!(!burn.uses_fast_forward(), "{name}");
            let reference = burn.describe(&image).expect("burn");
            let d = map
                .as_slice()
                .iter()
                .zip(reference.as_slice())
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max);
            assert!(d < 1e-4, "{name}: fast and burn differ by {d}");
            let (coarse, pad) = dense.coarse(&image).expect("coarse");
            assert_eq!(coarse.len(), if dense.config.surround { 2 } else { 1 });
            if name != "l2net" {
                continue;
            }
            // A pixel on the coarse grid reads exactly that grid vector (L2Net's grid lies on
            // whole pixels: c0 = 14).
            let (coarse, c0) = (&coarse[0].map, coarse[0].c0);
            let f = dense.config.factor() as f64;
            let first = ((pad as f64 - c0) / f).ceil() as usize; // the first grid index inside
            let px = |i: usize| (c0 + f * i as f64) as usize - pad;
            let (x, y) = (px(first), px(first + 1));
            for (a, b) in map.pixel(x, y).iter().zip(coarse.pixel(first, first + 1)) {
                assert!((a - b).abs() < 1e-5, "{a} vs {b}");
            }
        }
    }

    #[test]
    fn a_surround_stream_sees_what_the_centre_stream_cannot() {
        // 2Stream's surround stream reaches 30 px from a pixel, its centre stream 15: a change
        // 20 px away moves the surround half of the descriptor only.
        let device = crate::nn::default_device();
        let config = StridedNetConfig::two_stream();
        let net = config.init_seeded(&device, 9);
        let dense = StridedDense::new(config, net, device);
        let (w, h) = (96, 96);
        let base: Vec<f32> = (0..w * h * 3)
            .map(|i| ((i * 53 % 89) as f32) / 88.0)
            .collect();
        let mut changed = base.clone();
        for y in 40..56 {
            for x in 68..72 {
                for c in 0..3 {
                    changed[(y * w + x) * 3 + c] = 1.0 - changed[(y * w + x) * 3 + c];
                }
            }
        }
        let a = dense
            .describe(&Image::from_vec(w, h, 3, base).expect("size"))
            .expect("a");
        let b = dense
            .describe(&Image::from_vec(w, h, 3, changed).expect("size"))
            .expect("b");
        let (pa, pb) = (a.pixel(48, 48), b.pixel(48, 48));
        let diff =
            |r: std::ops::Range<usize>| -> f32 { r.map(|i| (pa[i] - pb[i]).abs()).sum::<f32>() };
        assert!(diff(0..256) < 1e-6, "centre moved: {}", diff(0..256));
        assert!(
            diff(256..512) > 1e-3,
            "surround did not: {}",
            diff(256..512)
        );
    }
}
