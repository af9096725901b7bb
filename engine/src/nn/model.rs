//! The SDC network as burn modules: [`SdcBlock`] (parallel dilated convolutions, concatenated,
//! ELU) and [`SdcNet`] (a stack of blocks, per-pixel L2 normalisation).
//!
//! All convolutions are *valid* (no padding): a block with kernel `k` and largest dilation
//! `d_max` shrinks its input by `(k - 1) * d_max` pixels, and every branch is centre-cropped to
//! that common size before concatenation — exactly the paper's "crop the input patches and
//! intermediate feature representations to the maximum required size". A patch of the receptive
//! field's size therefore yields one descriptor, and a dense image (padded by RF / 2) yields one
//! descriptor per pixel that equals the patch-wise one.

use burn::config::Config;
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::tensor::module::conv2d;
use burn::tensor::ops::ConvOptions;
use burn::tensor::{Device, Tensor};

/// One SDC block: `dilations.len()` parallel `kernel x kernel` convolutions with
/// `branch_channels` outputs each, concatenated along channels, then ELU.
#[derive(Config, Debug, PartialEq)]
pub struct SdcBlockConfig {
    /// Input channels.
    pub in_channels: usize,
    /// Output channels of each parallel convolution; the block outputs
    /// `branch_channels * dilations.len()`.
    pub branch_channels: usize,
    /// Square kernel side (odd).
    pub kernel_size: usize,
    /// One dilation per parallel convolution.
    pub dilations: Vec<usize>,
    /// Share one kernel between all parallel convolutions (the Tiny variant).
    #[config(default = false)]
    pub share_weights: bool,
    /// Apply ELU after concatenation.
    #[config(default = true)]
    pub activation: bool,
}

impl SdcBlockConfig {
    /// Output channels of the block.
    pub fn out_channels(&self) -> usize {
        self.branch_channels * self.dilations.len()
    }

    /// Pixels lost on each side: `(kernel - 1) / 2 * max dilation`.
    pub fn margin(&self) -> usize {
        (self.kernel_size - 1) / 2 * self.dilations.iter().copied().max().unwrap_or(1)
    }

    /// Checks the configuration (odd kernel, at least one dilation, none zero, channels > 0).
    pub fn validate(&self) -> Result<(), String> {
        if self.kernel_size.is_multiple_of(2) || self.kernel_size == 0 {
            return Err(format!("kernel size {} must be odd", self.kernel_size));
        }
        if self.dilations.is_empty() || self.dilations.contains(&0) {
            return Err("dilations must be non-empty and positive".into());
        }
        if self.in_channels == 0 || self.branch_channels == 0 {
            return Err("channel counts must be positive".into());
        }
        Ok(())
    }

    pub fn init(&self, device: &Device) -> SdcBlock {
        let n = if self.share_weights {
            1
        } else {
            self.dilations.len()
        };
        let convs = (0..n)
            .map(|_| {
                Conv2dConfig::new(
                    [self.in_channels, self.branch_channels],
                    [self.kernel_size, self.kernel_size],
                )
                .init(device)
            })
            .collect();
        SdcBlock {
            convs,
            dilations: self.dilations.clone(),
            kernel_size: self.kernel_size,
            activation: self.activation,
        }
    }
}

/// See [`SdcBlockConfig`]. `convs` holds one convolution per dilation, or a single shared one.
#[derive(Module, Debug)]
pub struct SdcBlock {
    pub convs: Vec<Conv2d>,
    #[module(skip)]
    pub dilations: Vec<usize>,
    #[module(skip)]
    pub kernel_size: usize,
    #[module(skip)]
    pub activation: bool,
}

/// ELU's alpha (PyTorch's default, used by the paper's implementation).
pub const ELU_ALPHA: f64 = 1.0;

impl SdcBlock {
    /// Margin lost on each side of the input.
    pub fn margin(&self) -> usize {
        (self.kernel_size - 1) / 2 * self.dilations.iter().copied().max().unwrap_or(1)
    }

    /// # Shapes
    /// - input: `[batch, in_channels, h, w]`
    /// - output: `[batch, out_channels, h - 2 m, w - 2 m]` with `m` = [`Self::margin`]
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let [_, _, h, w] = x.dims();
        let m = self.margin();
        let k = self.kernel_size;
        let (ho, wo) = (h - 2 * m, w - 2 * m);
        let outs: Vec<Tensor<4>> = self
            .dilations
            .iter()
            .enumerate()
            .map(|(i, &d)| {
                let conv = &self.convs[i.min(self.convs.len() - 1)];
                // Crop the input so this branch's valid output is the common size.
                let o = m - (k - 1) / 2 * d;
                let xi = x
                    .clone()
                    .slice([0..x.dims()[0], 0..x.dims()[1], o..h - o, o..w - o]);
                let y = conv2d(
                    xi,
                    conv.weight.val(),
                    conv.bias.as_ref().map(|b| b.val()),
                    ConvOptions::new([1, 1], [0, 0], [d, d], 1),
                );
                debug_assert_eq!(y.dims()[2..], [ho, wo]);
                y
            })
            .collect();
        let y = Tensor::cat(outs, 1);
        if self.activation {
            elu(y)
        } else {
            y
        }
    }
}

/// ELU as `relu(x) + alpha (exp(min(x, 0)) - 1)`: the same values as burn's `elu`, but the
/// exponential never sees large positive inputs, so it cannot overflow to `inf` and turn the
/// backward pass into NaN (burn's version computes `exp(x)` everywhere and masks afterwards).
fn elu(x: Tensor<4>) -> Tensor<4> {
    let neg = x
        .clone()
        .clamp_max(0.0)
        .exp()
        .sub_scalar(1.0)
        .mul_scalar(ELU_ALPHA);
    burn::tensor::activation::relu(x) + neg
}

/// The whole descriptor network.
#[derive(Config, Debug, PartialEq)]
pub struct SdcNetConfig {
    /// Preset name (`sdc`, `tiny`, or a custom one).
    pub name: String,
    pub blocks: Vec<SdcBlockConfig>,
    /// Per-channel input mean subtracted from RGB in `[0, 1]` (the paper's training-set mean).
    #[config(default = "[0.3534, 0.3448, 0.3295]")]
    pub mean: [f32; 3],
    /// Per-channel input standard deviation (the paper's).
    #[config(default = "[0.2492, 0.2465, 0.2446]")]
    pub std: [f32; 3],
}

impl SdcNetConfig {
    /// The paper's network (section 3.2): 5 blocks of 4 parallel 5x5 convolutions with
    /// dilations 1, 2, 3, 4 and 64, 64, 128, 256, 128 output channels, ELU everywhere, no batch
    /// norm: receptive field 81, 1,951,040 parameters, 128-d output.
    pub fn sdc() -> Self {
        let widths = [64, 64, 128, 256, 128];
        let mut blocks = Vec::new();
        let mut cin = 3;
        for &c in &widths {
            blocks.push(SdcBlockConfig::new(cin, c / 4, 5, vec![1, 2, 3, 4]));
            cin = c;
        }
        Self::new("sdc".into(), blocks)
    }

    /// The paper's *Tiny* network: 4 blocks of 3 parallel 3x3 convolutions with dilations 1, 2, 3
    /// that share their weights, receptive field 25. The paper gives ~0.12 M parameters but no
    /// widths; we use 16, 32, 56, 40 channels per branch (block outputs 48, 96, 168, 120), which
    /// gives 123,264 parameters and a 120-d descriptor.
    pub fn tiny() -> Self {
        let branch = [16, 32, 56, 40];
        let mut blocks = Vec::new();
        let mut cin = 3;
        for &b in &branch {
            blocks.push(SdcBlockConfig::new(cin, b, 3, vec![1, 2, 3]).with_share_weights(true));
            cin = b * 3;
        }
        Self::new("tiny".into(), blocks)
    }

    /// DilNet, the paper's first learned baseline of Table 1 (supplement): one 7x7 convolution
    /// per layer, stride 1, dilations rising and falling again, ELU after every layer and
    /// L2-normalised, as SDC (the paper states the layers, not the activations):
    ///
    /// `Conv(7,64,1,1) - Conv(7,64,1,2) - Conv(7,128,1,3) - Conv(7,128,1,4) - Conv(7,128,1,3) -
    /// Conv(7,256,1,2) - Conv(7,128,1,1)`, `Conv(k, n, s, d)` = kernel, channels, stride,
    /// dilation.
    ///
    /// 5,429,312 parameters (Table 1: 5.43 M); receptive field `1 + 6 (1+2+3+4+3+2+1)` = 97
    /// px (Table 1 says 96: it counts `6 x 16` without the centre pixel); factor 1, so its map
    /// is dense and exact like SDC's.
    pub fn dilnet() -> Self {
        let layers = [
            (64, 1),
            (64, 2),
            (128, 3),
            (128, 4),
            (128, 3),
            (256, 2),
            (128, 1),
        ];
        Self::single_branch("dilnet", 7, &layers)
    }

    /// LargeNet, Table 1's largest learned baseline: SDC's widths and receptive field without
    /// dilation, i.e. five plain 17x17 convolutions `Conv(17,64,1,1) - Conv(17,64,1,1) -
    /// Conv(17,128,1,1) - Conv(17,256,1,1) - Conv(17,128,1,1)`, ELU, L2-normalised.
    /// 22,547,264 parameters (Table 1: 22.5 M), receptive field 81, factor 1.
    pub fn largenet() -> Self {
        let layers = [(64, 1), (64, 1), (128, 1), (256, 1), (128, 1)];
        Self::single_branch("largenet", 17, &layers)
    }

    /// A chain of single convolutions `k x k` with `(channels, dilation)` per layer, as blocks
    /// of one branch each (so every path that runs SDC runs it).
    fn single_branch(name: &str, k: usize, layers: &[(usize, usize)]) -> Self {
        let mut blocks = Vec::new();
        let mut cin = 3;
        for &(c, d) in layers {
            blocks.push(SdcBlockConfig::new(cin, c, k, vec![d]));
            cin = c;
        }
        Self::new(name.into(), blocks)
    }

    /// The names of the built-in architectures, in the order menus list them.
    pub const PRESETS: [&'static str; 4] = ["sdc", "tiny", "dilnet", "largenet"];

    /// A preset by name.
    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "sdc" => Some(Self::sdc()),
            "tiny" => Some(Self::tiny()),
            "dilnet" => Some(Self::dilnet()),
            "largenet" => Some(Self::largenet()),
            _ => None,
        }
    }

    /// Receptive field side in pixels (`1 + 2 * sum of margins`).
    pub fn receptive_field(&self) -> usize {
        1 + 2 * self
            .blocks
            .iter()
            .map(SdcBlockConfig::margin)
            .sum::<usize>()
    }

    /// Descriptor dimension (output channels of the last block).
    pub fn dim(&self) -> usize {
        self.blocks.last().map_or(0, SdcBlockConfig::out_channels)
    }

    /// Parameter count computed from the configuration.
    pub fn num_params(&self) -> usize {
        self.blocks
            .iter()
            .map(|b| {
                let per_conv = b.branch_channels * b.in_channels * b.kernel_size * b.kernel_size
                    + b.branch_channels;
                per_conv
                    * if b.share_weights {
                        1
                    } else {
                        b.dilations.len()
                    }
            })
            .sum()
    }

    /// Multiply-accumulates per output pixel (each weight is used once per pixel and branch).
    pub fn macs_per_pixel(&self) -> usize {
        self.blocks
            .iter()
            .map(|b| {
                b.branch_channels
                    * b.in_channels
                    * b.kernel_size
                    * b.kernel_size
                    * b.dilations.len()
            })
            .sum()
    }

    /// Checks every block and that each block's input matches the previous block's output.
    pub fn validate(&self) -> Result<(), String> {
        if self.blocks.is_empty() {
            return Err("a network needs at least one block".into());
        }
        let mut cin = 3;
        for (i, b) in self.blocks.iter().enumerate() {
            b.validate().map_err(|e| format!("block {i}: {e}"))?;
            if b.in_channels != cin {
                return Err(format!(
                    "block {i} takes {} channels but receives {cin}",
                    b.in_channels
                ));
            }
            cin = b.out_channels();
        }
        if self.std.iter().any(|&s| !(s.is_finite() && s > 0.0)) {
            return Err("std must be positive".into());
        }
        Ok(())
    }

    /// A network with burn's default initialisers (drawn from burn's global RNG).
    pub fn init(&self, device: &Device) -> SdcNet {
        let _guard = INIT_LOCK
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        self.init_unlocked(device)
    }

    /// The same, from a fixed seed: the seeding and the draws happen under one lock, so
    /// concurrent initialisations (parallel tests, a UI and a worker) cannot interleave with
    /// them and the result depends on `seed` alone.
    pub fn init_seeded(&self, device: &Device, seed: u64) -> SdcNet {
        seeded(device, seed, || self.init_unlocked(device))
    }

    fn init_unlocked(&self, device: &Device) -> SdcNet {
        SdcNet {
            blocks: self.blocks.iter().map(|b| b.init(device)).collect(),
        }
    }
}

/// Serialises network initialisation, which draws from burn's global RNG.
static INIT_LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Runs `init` with `device` seeded by `seed`, under the lock every seeded initialisation takes
/// (burn's seed is per device, so two threads seeding at once would mix their draws).
pub(crate) fn seeded<T: burn::module::Module>(
    device: &Device,
    seed: u64,
    init: impl FnOnce() -> T,
) -> T {
    /// Touches every float parameter: burn initialises parameters lazily, at their first
    /// use, so without this the draws would happen after the lock is released, from whatever
    /// state other threads left the device's generator in.
    struct Materialise;
    impl burn::module::ModuleVisitor for Materialise {
        fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<Tensor<D>>) {
            let _ = param.val();
        }
    }
    let _guard = INIT_LOCK
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    device.seed(seed);
    let net = init();
    net.visit(&mut Materialise);
    net
}

/// See [`SdcNetConfig`].
#[derive(Module, Debug)]
pub struct SdcNet {
    pub blocks: Vec<SdcBlock>,
}

/// Added to the squared norm before the square root of the L2 normalisation.
pub const NORM_EPS: f32 = 1e-12;

impl SdcNet {
    /// # Shapes
    /// - input: `[batch, 3, h, w]`, already normalised with the config's mean / std
    /// - output: `[batch, dim, h - rf + 1, w - rf + 1]`, each pixel's vector of unit L2 norm
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let y = self.features(x);
        let norm = y
            .clone()
            .powi_scalar(2)
            .sum_dim(1)
            .add_scalar(NORM_EPS)
            .sqrt();
        y.div(norm)
    }

    /// The last block's output before the L2 normalisation: `[batch, dim, h - rf + 1, w - rf +
    /// 1]` (what a dense training step gathers from between pixels).
    pub fn features(&self, x: Tensor<4>) -> Tensor<4> {
        let mut y = x;
        for b in &self.blocks {
            y = b.forward(y);
        }
        y
    }

    /// Every parameter as one list: block by block, convolution by convolution, the weight
    /// (`[cout][cin][ky][kx]`) then the bias. Two networks of one architecture list theirs in
    /// the same order.
    pub fn parameters(&self) -> Vec<f32> {
        let flat = to_vec;
        self.blocks
            .iter()
            .flat_map(|b| &b.convs)
            .flat_map(|c| {
                let mut p = flat(c.weight.val().flatten(0, 3));
                p.extend(c.bias.as_ref().map_or_else(Vec::new, |b| flat(b.val())));
                p
            })
            .collect()
    }
}

/// A 1-D float tensor's values.
pub(crate) fn to_vec(t: burn::tensor::Tensor<1>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .expect("f32 tensor data")
}
