//! A dedicated training step for the SDC-family patch networks on [`crate::matmul`]: forward and
//! backward of the valid dilated convolutions (branch crop and concat, ELU), the L2
//! normalisation and the thresholded hinge loss, as implicit GEMMs in bf16 (AMX or AVX512-BF16)
//! or fp32, with fp32 master weights, fp32 gradient accumulation and fp32 Adam (burn's update
//! rule and defaults: beta 0.9 / 0.999, epsilon 1e-5).
//!
//! Why not custom ops inside burn: burn 0.22's flex backend has no bf16 kernels and its autodiff
//! graph adds a full copy per op; the whole step here is three kinds of GEMM per block (output,
//! input gradient, weight gradient) over buffers reused in place. Weights go in and out as a
//! burn [`SdcNet`] ([`FastTrainer::from_net`], [`FastTrainer::to_net`]), so records, inference
//! and `save_weights` are burn's.
//!
//! Layout (per block, `P` patches of side `S` in, `S' = S - 2m` out; channels per branch padded
//! to 16 and the pixel stride to 32, as in [`super::bf16`]): patch-interleaved, row `(y S + x)
//! P + p` holds pixel `(x, y)` of patch `p`, so a tap shift `(oy, ox)` is a shift by `(oy S +
//! ox) P` rows and each output line is one implicit GEMM of `S' P` rows, every row real.
//! - forward: per output line and branch, the taps summed over shifted views; the first
//!   block's rows hold the 3 channels of 10 horizontal neighbours, so one tap covers the kernel
//!   columns within 9 pixels;
//! - weight gradient: `dW_t = X_t^T dZ` per output line, `X^T` channel-major per input line and
//!   `dZ` packed as GEMM weights (one "tap" per output line); the first block (3 channels)
//!   takes register-blocked AVX-512 outer products on a compact copy of its input instead;
//! - input gradient: the output gradient of each branch placed with `2m` zero pixels left and
//!   right of every line, read at the mirrored shifts; only the kernel rows that reach a real
//!   line and, per task, the kernel columns that reach a real output run.

use rayon::prelude::*;

use super::fast::to_vec;
use super::model::{SdcNet, SdcNetConfig, ELU_ALPHA, NORM_EPS};
use super::NnError;
use crate::matmul::{
    self, conv_gemm_bf16_with, gemm_f32, to_bf16, GemmMode, PackedWeights, Precision, Tier,
};
use crate::train::{PatchTriplet, TrainConfig};

use super::bf16::round_up;
use super::pool::{Pool, Pooled};

/// A point of a [`DenseBatch`]'s feature maps: map `image` at output pixel `(x, y)`; between
/// pixels, the feature is the bilinear mix of its four neighbours (taken before the L2
/// normalisation, so a gathered feature is normalised like any other).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MapPoint {
    pub image: usize,
    pub x: f32,
    pub y: f32,
}

/// A triplet of points on the maps of a [`DenseBatch`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DenseTriplet {
    pub reference: MapPoint,
    pub positive: MapPoint,
    pub negative: MapPoint,
}

/// Crops of one size run densely through the network, and the triplets gathered from their
/// maps: every output pixel of a crop is exactly the descriptor of the receptive-field patch
/// around it (the convolutions are valid), so one pass serves every triplet of the crop.
#[derive(Debug, Clone)]
pub struct DenseBatch {
    /// Output width of every map.
    pub width: usize,
    /// Output height of every map.
    pub height: usize,
    /// Each `3 x (height + rf - 1) x (width + rf - 1)`, channel-major, normalised like a
    /// patch (see [`crate::nn::dense::prepare_input`]).
    pub images: Vec<Vec<f32>>,
    pub triplets: Vec<DenseTriplet>,
}

impl DenseBatch {
    /// Checks the batch for `net`: image sizes, and every triplet's points inside its maps.
    pub fn check(&self, net: &SdcNetConfig) -> Result<(), NnError> {
        let b = self;
        let rf = net.receptive_field();
        let bad = |m: String| Err(NnError::Training(m));
        if b.width == 0 || b.height == 0 {
            return bad(format!("dense batch of {} x {} outputs", b.width, b.height));
        }
        let want = 3 * (b.width + rf - 1) * (b.height + rf - 1);
        if let Some(i) = b.images.iter().position(|im| im.len() != want) {
            return bad(format!(
                "dense batch image {i} has {} values, expected {want} (3 x {} x {})",
                b.images[i].len(),
                b.height + rf - 1,
                b.width + rf - 1
            ));
        }
        let ok = |p: &MapPoint| {
            p.image < b.images.len()
                && p.x.is_finite()
                && p.y.is_finite()
                && p.x >= 0.0
                && p.y >= 0.0
                && p.x <= (b.width - 1) as f32
                && p.y <= (b.height - 1) as f32
        };
        if let Some(t) = b
            .triplets
            .iter()
            .find(|t| !(ok(&t.reference) && ok(&t.positive) && ok(&t.negative)))
        {
            return bad(format!(
                "dense triplet {t:?} lies outside the {} maps of {} x {}",
                b.images.len(),
                b.width,
                b.height
            ));
        }
        Ok(())
    }

    /// Bytes of activations a step over these crops holds at its peak (inputs and outputs of
    /// every block, the backward's gradients and scratch), for the memory budget.
    pub fn peak_bytes(net: &SdcNetConfig, width: usize, height: usize, images: usize) -> u64 {
        let rf = net.receptive_field();
        let geo = geometry(net, width + rf - 1, height + rf - 1);
        let acts: u64 = geo
            .iter()
            .map(|g| (g.w_in * g.h_in * g.cin_s + g.w_out * g.h_out * g.out_s) as u64)
            .sum();
        // Activations kept for the backward, plus about three of the largest block's buffers
        // at once during it (gradient in and out, transposed input or placed gradient).
        let largest = geo
            .iter()
            .map(|g| (g.w_in * g.h_in * g.cin_s).max(g.w_out * g.h_out * g.out_s) as u64)
            .max()
            .unwrap_or(0);
        4 * images as u64 * (acts + 3 * largest)
    }
}

/// The bilinear neighbours of `p` on a `w x h` map with their weights, those of weight 0 left
/// out (an integer point is its one pixel, exactly).
pub fn bilinear_taps(p: &MapPoint, w: usize, h: usize) -> Vec<(usize, usize, f32)> {
    let (x0, y0) = (p.x.floor(), p.y.floor());
    let (fx, fy) = (p.x - x0, p.y - y0);
    let (x0, y0) = (x0 as usize, y0 as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    [
        (x0, y0, (1.0 - fx) * (1.0 - fy)),
        (x1, y0, fx * (1.0 - fy)),
        (x0, y1, (1.0 - fx) * fy),
        (x1, y1, fx * fy),
    ]
    .into_iter()
    .filter(|t| t.2 != 0.0)
    .collect()
}

/// Weights of one implicit GEMM in the tier's format.
#[derive(Debug)]
enum Wts {
    Bf16(PackedWeights),
    /// `taps x k x n`, row-major.
    F32 {
        k: usize,
        n: usize,
        data: Vec<f32>,
    },
}

impl Wts {
    fn new(
        pool: &Pool,
        tier: Tier,
        taps: usize,
        k: usize,
        n: usize,
        f: impl Fn(usize, usize, usize) -> f32 + Sync,
    ) -> Self {
        if tier.is_bf16() {
            let need = taps * round_up(k, matmul::K_ALIGN) * round_up(n, matmul::N_ALIGN);
            Wts::Bf16(PackedWeights::new_in(pool.take_any(need), taps, k, n, f))
        } else {
            let mut data = pool.take_any::<f32>(taps * k * n);
            data.resize(taps * k * n, 0.0);
            data.par_chunks_mut(k * n).enumerate().for_each(|(t, d)| {
                for kk in 0..k {
                    for j in 0..n {
                        d[kk * n + j] = f(t, kk, j);
                    }
                }
            });
            data.truncate(taps * k * n);
            Wts::F32 { k, n, data }
        }
    }

    /// Returns the memory to `pool`.
    fn recycle(self, pool: &Pool) {
        match self {
            Wts::Bf16(p) => pool.give(p.into_data()),
            Wts::F32 { data, .. } => pool.give(data),
        }
    }
}

/// The left operand of a GEMM, in the tier's format.
#[derive(Debug, Clone, Copy)]
enum Lhs<'a> {
    Bf16(&'a [u16]),
    F32(&'a [f32]),
}

/// `dst[i * dst_stride + j] (+)= sum_t sum_k a[offsets[t] + i * a_stride + k] * w_{f + t}[k][j]`
/// with `f = mode.first_tap`, adding when `mode.accumulate`.
#[allow(clippy::too_many_arguments)]
fn igemm(
    tier: Tier,
    m: usize,
    a: Lhs<'_>,
    a_stride: usize,
    offsets: &[usize],
    w: &Wts,
    mode: GemmMode,
    dst: &mut [f32],
    dst_stride: usize,
) {
    match (a, w) {
        (Lhs::Bf16(a), Wts::Bf16(w)) => {
            conv_gemm_bf16_with(tier, m, a, a_stride, offsets, w, mode, dst, dst_stride)
        }
        (Lhs::F32(a), Wts::F32 { k, n, data }) => {
            if offsets.is_empty() && !mode.accumulate {
                for r in 0..m {
                    dst[r * dst_stride..r * dst_stride + n].fill(0.0);
                }
            }
            for (t, &o) in offsets.iter().enumerate() {
                let tap = mode.first_tap + t;
                gemm_f32(
                    m,
                    *n,
                    *k,
                    dst,
                    0,
                    dst_stride,
                    mode.accumulate || t > 0,
                    &a[o..],
                    a_stride,
                    &data[tap * k * n..(tap + 1) * k * n],
                );
            }
        }
        _ => unreachable!("operands of one tier"),
    }
}

/// Activation storage in the tier's format.
#[derive(Debug, Clone)]
enum Buf {
    Bf16(Vec<u16>),
    F32(Vec<f32>),
}

impl Buf {
    fn from_f32(pool: &Pool, tier: Tier, v: &[f32]) -> Buf {
        if tier.is_bf16() {
            let mut out = pool.take_stale::<u16>(v.len());
            out.par_chunks_mut(1 << 16)
                .zip(v.par_chunks(1 << 16))
                .for_each(|(d, s)| super::bf16::to_bf16_slice(s, d));
            Buf::Bf16(out)
        } else {
            let mut out = pool.take_stale::<f32>(v.len());
            out.par_chunks_mut(1 << 16)
                .zip(v.par_chunks(1 << 16))
                .for_each(|(d, s)| d.copy_from_slice(s));
            Buf::F32(out)
        }
    }

    /// Returns the memory to `pool`.
    fn recycle(self, pool: &Pool) {
        match self {
            Buf::Bf16(v) => pool.give(v),
            Buf::F32(v) => pool.give(v),
        }
    }

    fn lhs(&self) -> Lhs<'_> {
        match self {
            Buf::Bf16(v) => Lhs::Bf16(v),
            Buf::F32(v) => Lhs::F32(v),
        }
    }
}

/// Static geometry of one block for inputs of `w_in x h_in` pixels (a patch, or a dense crop).
#[derive(Debug, Clone)]
struct Geo {
    k: usize,
    dil: Vec<usize>,
    m: usize,
    /// Input width and height (pixels per line, lines) and the output's (`- 2m` each).
    w_in: usize,
    h_in: usize,
    w_out: usize,
    h_out: usize,
    cb: usize,
    cbp: usize,
    nb: usize,
    cin: usize,
    /// Input pixel stride (32 for the first block's 3 channels: one K block).
    cin_s: usize,
    out_s: usize,
    /// Real input channel of each padded input index (for `span > 1`: of slot `i % cin`).
    in_map: Vec<Option<usize>>,
    /// Pixels per input row: the first block's rows hold the 3 channels of `span` horizontal
    /// neighbours (slot `i * 3 + c` = channel `c` of the pixel `i` to the right), so one GEMM
    /// tap covers every kernel column within `span - 1` pixels; 1 for the other blocks.
    span: usize,
    shared: bool,
    activation: bool,
}

impl Geo {
    /// Shift `(oy, ox)` of tap `t` of branch `j`.
    fn shift(&self, j: usize, t: usize) -> (usize, usize) {
        let d = self.dil[j];
        let o = self.m - (self.k - 1) / 2 * d;
        (o + (t / self.k) * d, o + (t % self.k) * d)
    }

    /// The forward GEMM taps of branch `j`: `(ky, kx0, count)` covers kernel columns `kx0 ..
    /// kx0 + count` of row `ky` (all within `span - 1` pixels of column `kx0`).
    fn fwd_taps(&self, j: usize) -> Vec<(usize, usize, usize)> {
        let per = (self.span - 1) / self.dil[j] + 1;
        (0..self.k)
            .flat_map(|ky| {
                (0..self.k)
                    .step_by(per)
                    .map(move |kx0| (ky, kx0, per.min(self.k - kx0)))
            })
            .collect()
    }

    fn conv_of(&self, j: usize) -> usize {
        if self.shared {
            0
        } else {
            j
        }
    }
}

/// One convolution's fp32 parameters in burn's layout (`[cout][cin][ky][kx]`, `[cout]`).
#[derive(Debug, Clone, PartialEq)]
pub struct ConvParams {
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
}

/// Gradients (or Adam moments) of every convolution, per block.
pub type Grads = Vec<Vec<ConvParams>>;

/// Items per part of [`sum_in_parts`]: fixed, so the summation order (and the result) is
/// the same for any number of threads and any scheduling.
const ITEMS_PER_PART: usize = 16;

/// `add(acc, i)` for every item `i < count` (e.g. a chunk of rows), summed into `len` floats
/// (a small accumulator): contiguous parts of [`ITEMS_PER_PART`] items in parallel, each into its
/// own accumulator, the parts then added in order. Deterministic, unlike a work-stealing fold.
fn sum_in_parts(count: usize, len: usize, add: impl Fn(&mut [f32], usize) + Sync) -> Vec<f32> {
    let parts: Vec<Vec<f32>> = (0..count.div_ceil(ITEMS_PER_PART))
        .into_par_iter()
        .map(|p| {
            let mut acc = vec![0f32; len];
            for i in p * ITEMS_PER_PART..((p + 1) * ITEMS_PER_PART).min(count) {
                add(&mut acc, i);
            }
            acc
        })
        .collect();
    let mut total = vec![0f32; len];
    for part in &parts {
        for (t, v) in total.iter_mut().zip(part) {
            *t += v;
        }
    }
    total
}

/// The dedicated trainer: fp32 master weights, Adam state, the kernel tier.
#[derive(Debug, Clone)]
pub struct FastTrainer {
    pub config: TrainConfig,
    geo: Vec<Geo>,
    params: Grads,
    moment1: Grads,
    moment2: Grads,
    pub step: usize,
    tier: Tier,
    /// Adam's β1, β2, ε (from `config.optimizer`).
    adam: (f32, f32, f32),
    /// Activation and scratch memory, reused across steps.
    pool: Pool,
}

const OPTIM_MAGIC: &[u8; 8] = b"SDCADAM1";

fn all_finite(g: &Grads) -> bool {
    g.iter()
        .flatten()
        .all(|c| c.weight.iter().chain(&c.bias).all(|v| v.is_finite()))
}

fn zeros_like(p: &Grads) -> Grads {
    p.iter()
        .map(|b| {
            b.iter()
                .map(|c| ConvParams {
                    weight: vec![0.0; c.weight.len()],
                    bias: vec![0.0; c.bias.len()],
                })
                .collect()
        })
        .collect()
}

impl FastTrainer {
    /// A trainer starting from `net`'s weights, computing in `precision` (bf16 needs a bf16 unit).
    pub fn from_net(
        net: &SdcNet,
        config: TrainConfig,
        precision: Precision,
    ) -> Result<Self, NnError> {
        config.net.validate().map_err(NnError::InvalidConfig)?;
        let tier = precision.tier().map_err(NnError::InvalidConfig)?;
        let adam = config.adam_parameters().map_err(NnError::InvalidConfig)?;
        let rf = config.net.receptive_field();
        let geo = geometry(&config.net, rf, rf);
        let params: Grads = net
            .blocks
            .iter()
            .map(|b| {
                b.convs
                    .iter()
                    .map(|c| ConvParams {
                        weight: to_vec(c.weight.val().flatten(0, 3)),
                        bias: c.bias.as_ref().map_or_else(Vec::new, |b| to_vec(b.val())),
                    })
                    .collect()
            })
            .collect();
        Ok(Self {
            moment1: zeros_like(&params),
            moment2: zeros_like(&params),
            params,
            geo,
            step: 0,
            tier,
            adam,
            config,
            pool: Pool::default(),
        })
    }

    /// A seeded random network (burn's initialisers, the same draw as [`crate::train::Trainer`]).
    pub fn new(config: TrainConfig, precision: Precision) -> Result<Self, NnError> {
        config.net.validate().map_err(NnError::InvalidConfig)?;
        let device = super::default_device();
        let net = config.net.init_seeded(&device, config.seed);
        Self::from_net(&net, config, precision)
    }

    /// The kernel tier of the convolutions.
    pub fn tier(&self) -> Tier {
        self.tier
    }

    /// The current weights as a burn network on `device`.
    pub fn to_net(&self, device: &burn::tensor::Device) -> SdcNet {
        use burn::module::Param;
        use burn::tensor::{Tensor, TensorData};
        let mut net = self.config.net.init_seeded(device, 0);
        for (b, pb) in net.blocks.iter_mut().zip(&self.params) {
            for (c, pc) in b.convs.iter_mut().zip(pb) {
                let shape = c.weight.val().dims();
                c.weight = Param::from_tensor(Tensor::<4>::from_data(
                    TensorData::new(pc.weight.clone(), shape),
                    device,
                ));
                if let Some(bias) = &mut c.bias {
                    *bias = Param::from_tensor(Tensor::<1>::from_data(
                        TensorData::new(pc.bias.clone(), [pc.bias.len()]),
                        device,
                    ));
                }
            }
        }
        net
    }

    /// Adam's state (step and both moments, every parameter in block / conv / weight, bias
    /// order) as bytes: `SDCADAM1`, step (u64 LE), count (u64 LE), then `count` f32 LE of the
    /// first moment and `count` of the second.
    pub fn optimizer_bytes(&self) -> Vec<u8> {
        let flat = |g: &Grads| -> Vec<f32> {
            g.iter()
                .flatten()
                .flat_map(|c| c.weight.iter().chain(&c.bias).copied())
                .collect()
        };
        let (m1, m2) = (flat(&self.moment1), flat(&self.moment2));
        let mut out = Vec::with_capacity(24 + 8 * m1.len());
        out.extend_from_slice(OPTIM_MAGIC);
        out.extend_from_slice(&(self.step as u64).to_le_bytes());
        out.extend_from_slice(&(m1.len() as u64).to_le_bytes());
        for v in m1.iter().chain(&m2) {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out
    }

    /// Restores [`Self::optimizer_bytes`]; the parameter count must be this network's.
    pub fn load_optimizer_bytes(&mut self, bytes: &[u8]) -> Result<(), String> {
        let expected: usize = self
            .params
            .iter()
            .flatten()
            .map(|c| c.weight.len() + c.bias.len())
            .sum();
        if bytes.len() < 24 || &bytes[..8] != OPTIM_MAGIC {
            return Err("not an SDC optimizer state (bad magic)".into());
        }
        let word = |i: usize| {
            let mut b = [0u8; 8];
            b.copy_from_slice(&bytes[i..i + 8]);
            u64::from_le_bytes(b)
        };
        let (step, count) = (word(8), word(16));
        if count != expected as u64 {
            return Err(format!(
                "optimizer state for {count} parameters, the network has {expected}"
            ));
        }
        if bytes.len() != 24 + 8 * expected {
            return Err(format!(
                "optimizer state is {} bytes, expected {}",
                bytes.len(),
                24 + 8 * expected
            ));
        }
        let mut vals = bytes[24..]
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]));
        for g in [&mut self.moment1, &mut self.moment2] {
            for c in g.iter_mut().flatten() {
                for v in c.weight.iter_mut().chain(c.bias.iter_mut()) {
                    *v = vals.next().unwrap_or(0.0);
                }
            }
        }
        self.step = usize::try_from(step).map_err(|_| "step out of range".to_string())?;
        Ok(())
    }

    /// Mean loss and the gradient of every parameter on `batch` (no update).
    pub fn gradients(&self, batch: &[PatchTriplet]) -> (f32, Grads) {
        let (loss, _, grads) = self.run(batch, true);
        (loss, grads.unwrap_or_default())
    }

    /// Mean loss and triplet accuracy (% with `d_pos < d_neg`) of `batch`, no update.
    pub fn evaluate(&self, batch: &[PatchTriplet]) -> (f32, f64) {
        let (loss, acc, _) = self.run(batch, false);
        (loss, acc)
    }

    /// One Adam step on `batch`; returns the batch's mean loss before the update.
    /// A non-finite gradient skips the update and returns a NaN loss (the caller stops).
    pub fn train_step(&mut self, batch: &[PatchTriplet]) -> f32 {
        let (loss, grads) = self.gradients(batch);
        if !all_finite(&grads) {
            return f32::NAN;
        }
        self.apply(&grads);
        loss
    }

    /// One Adam update with `grads` at the current step's learning rate.
    fn apply(&mut self, grads: &Grads) {
        let lr = self.config.learning_rate_at(self.step) as f32;
        self.step += 1;
        let t = self.step as i32;
        let (beta1, beta2, epsilon) = self.adam;
        let bc2 = (1.0 - beta2.powi(t)).sqrt();
        let factor = bc2 / (1.0 - beta1.powi(t));
        let update = |p: &mut [f32], g: &[f32], m1: &mut [f32], m2: &mut [f32]| {
            for (((p, &g), m1), m2) in p.iter_mut().zip(g).zip(m1.iter_mut()).zip(m2.iter_mut()) {
                *m1 = beta1 * *m1 + (1.0 - beta1) * g;
                *m2 = beta2 * *m2 + (1.0 - beta2) * g * g;
                *p -= lr * *m1 * factor / (m2.sqrt() + epsilon * bc2);
            }
        };
        for (((pb, gb), m1b), m2b) in self
            .params
            .iter_mut()
            .zip(grads)
            .zip(&mut self.moment1)
            .zip(&mut self.moment2)
        {
            for (((pc, gc), m1c), m2c) in pb
                .iter_mut()
                .zip(gb)
                .zip(m1b.iter_mut())
                .zip(m2b.iter_mut())
            {
                update(&mut pc.weight, &gc.weight, &mut m1c.weight, &mut m2c.weight);
                update(&mut pc.bias, &gc.bias, &mut m1c.bias, &mut m2c.bias);
            }
        }
    }

    /// Forward (and, with `backward`, the gradients) of patch triplets: loss, accuracy,
    /// gradients. Each patch is a map of one output pixel.
    fn run(&self, batch: &[PatchTriplet], backward: bool) -> (f32, f64, Option<Grads>) {
        let n = batch.len();
        let images: Vec<&[f32]> = (0..3 * n)
            .map(|i| {
                let t = &batch[i % n];
                match i / n {
                    0 => t.reference.as_slice(),
                    1 => t.positive.as_slice(),
                    _ => t.negative.as_slice(),
                }
            })
            .collect();
        let at = |image: usize| MapPoint {
            image,
            x: 0.0,
            y: 0.0,
        };
        let triplets: Vec<DenseTriplet> = (0..n)
            .map(|i| DenseTriplet {
                reference: at(i),
                positive: at(n + i),
                negative: at(2 * n + i),
            })
            .collect();
        let mut grads = backward.then(|| zeros_like(&self.params));
        let (loss, correct) = self.run_maps(1, 1, &images, &triplets, n, grads.as_mut());
        let loss = (loss / n as f64) as f32;
        let acc = 100.0 * correct as f64 / n.max(1) as f64;
        (loss, acc, grads)
    }

    /// Mean loss, triplet accuracy (%) and, with `backward`, the gradients over every triplet
    /// of `groups` (each group its own crop size).
    fn run_dense(
        &self,
        groups: &[DenseBatch],
        backward: bool,
    ) -> Result<(f32, f64, Option<Grads>), NnError> {
        for b in groups {
            b.check(&self.config.net)?;
        }
        let n: usize = groups.iter().map(|b| b.triplets.len()).sum();
        if n == 0 {
            return Err(NnError::Training(
                "a dense batch without any triplet".into(),
            ));
        }
        let mut grads = backward.then(|| zeros_like(&self.params));
        let (mut loss, mut correct) = (0f64, 0usize);
        for b in groups.iter().filter(|b| !b.triplets.is_empty()) {
            let images: Vec<&[f32]> = b.images.iter().map(Vec::as_slice).collect();
            let (l, c) = self.run_maps(b.width, b.height, &images, &b.triplets, n, grads.as_mut());
            loss += l;
            correct += c;
        }
        Ok((
            (loss / n as f64) as f32,
            100.0 * correct as f64 / n as f64,
            grads,
        ))
    }

    /// Mean loss and the gradient of every parameter over the triplets of dense crops.
    pub fn dense_gradients(&self, groups: &[DenseBatch]) -> Result<(f32, Grads), NnError> {
        let (loss, _, grads) = self.run_dense(groups, true)?;
        Ok((loss, grads.unwrap_or_default()))
    }

    /// Mean loss and triplet accuracy (%) over the triplets of dense crops, no update.
    pub fn dense_evaluate(&self, groups: &[DenseBatch]) -> Result<(f32, f64), NnError> {
        let (loss, acc, _) = self.run_dense(groups, false)?;
        Ok((loss, acc))
    }

    /// One Adam step on the triplets of dense crops; returns their mean loss before the update.
    pub fn train_step_dense(&mut self, groups: &[DenseBatch]) -> Result<f32, NnError> {
        let (loss, grads) = self.dense_gradients(groups)?;
        if !all_finite(&grads) {
            return Ok(f32::NAN);
        }
        self.apply(&grads);
        Ok(loss)
    }

    /// The network over `images` (each `3 x (h + rf - 1) x (w + rf - 1)`, channel-major) as
    /// dense maps of `w x h` outputs, the hinge loss of `triplets` gathered from them
    /// (bilinearly at sub-pixel points, before the L2 normalisation), and with `grads` the
    /// gradients of `sum loss / n_total` added to it. Returns the summed loss and the number
    /// of triplets with `d_pos < d_neg`.
    fn run_maps(
        &self,
        w: usize,
        h: usize,
        images: &[&[f32]],
        triplets: &[DenseTriplet],
        n_total: usize,
        grads: Option<&mut Grads>,
    ) -> (f64, usize) {
        let pc = images.len();
        let rf = self.config.net.receptive_field();
        let (w_in, h_in) = (w + rf - 1, h + rf - 1);
        let geo = geometry(&self.config.net, w_in, h_in);
        let npx = w_in * h_in;
        // Map-interleaved stack: row `pixel * pc + map`, the 3 channels of `span` horizontal
        // neighbours at a stride of 32 (one K block), so the first block runs on shifted views
        // like the others with a few kernel columns per tap.
        let (cs0, span) = (geo[0].cin_s, geo[0].span);
        let pool = &self.pool;
        let mut x0 = pool.take_stale::<f32>((npx * pc + TAIL) * cs0);
        x0[npx * pc * cs0..].fill(0.0);
        x0[..npx * pc * cs0]
            .par_chunks_mut(w_in * pc * cs0)
            .enumerate()
            .for_each(|(yy, line)| {
                for (r, d) in line.chunks_exact_mut(cs0).enumerate() {
                    let (x, i) = (r / pc, r % pc);
                    let (src, px) = (images[i], yy * w_in + x);
                    d.fill(0.0);
                    for (k, d) in d[..3 * span].chunks_exact_mut(3).enumerate() {
                        if x + k < w_in {
                            for (c, v) in d.iter_mut().enumerate() {
                                *v = src[c * npx + px + k];
                            }
                        }
                    }
                }
            });
        // Inputs of every block (fp32, map-interleaved); the last entry is the network output.
        let mut acts: Vec<Vec<f32>> = vec![x0];
        for (bi, g) in geo.iter().enumerate() {
            let y = self.block_forward(bi, g, &acts[bi], pc);
            acts.push(y);
        }
        let last = geo.last().expect("validated: at least one block");
        let out = acts.last().expect("output");
        let dim = self.config.net.dim();
        let (wo, ho) = (last.w_out, last.h_out);
        // Bilinear taps of a point: (row start in the output, weight); a weight of 0 is left
        // out, so an integer point reads its one pixel exactly.
        let taps = |p: &MapPoint| -> Vec<(usize, f32)> {
            bilinear_taps(p, wo, ho)
                .into_iter()
                .map(|(x, y, wt)| (((y * wo + x) * pc + p.image) * last.out_s, wt))
                .collect()
        };
        let gather = |p: &MapPoint| -> (Vec<(usize, f32)>, Vec<f32>) {
            let t = taps(p);
            let mut f = vec![0f32; dim];
            for &(row, wt) in &t {
                for j in 0..last.nb {
                    let src = &out[row + j * last.cbp..row + j * last.cbp + last.cb];
                    for (d, &v) in f[j * last.cb..(j + 1) * last.cb].iter_mut().zip(src) {
                        *d += wt * v;
                    }
                }
            }
            (t, f)
        };
        let (tau, margin) = (self.config.tau, self.config.margin);
        let scale = 1.0 / n_total as f32;
        let backward = grads.is_some();
        // Per triplet: loss, correct, and (with backward) each point's taps and the gradient
        // of its raw (unnormalised) gathered feature.
        type PointGrad = (Vec<(usize, f32)>, Vec<f32>);
        let per: Vec<(f32, bool, Vec<PointGrad>)> = triplets
            .par_iter()
            .map(|t| {
                let pts = [&t.reference, &t.positive, &t.negative].map(&gather);
                let norms = pts
                    .each_ref()
                    .map(|(_, f)| (f.iter().map(|v| v * v).sum::<f32>() + NORM_EPS).sqrt());
                let unit: Vec<Vec<f32>> = pts
                    .iter()
                    .zip(&norms)
                    .map(|((_, f), &nm)| f.iter().map(|v| v / nm).collect())
                    .collect();
                let (r, p, q) = (&unit[0], &unit[1], &unit[2]);
                let dp: f32 = r.iter().zip(p).map(|(a, b)| (a - b) * (a - b)).sum();
                let dn: f32 = r.iter().zip(q).map(|(a, b)| (a - b) * (a - b)).sum();
                // `max` would turn a NaN distance into a zero loss: overflowing features must
                // reach the caller as a non-finite loss (the run stops as diverged).
                let loss = if dp.is_finite() && dn.is_finite() {
                    (dp - tau).max(0.0) + (margin + tau - dn).max(0.0)
                } else {
                    f32::NAN
                };
                if !backward {
                    return (loss, dp < dn, Vec::new());
                }
                let gp = if dp - tau > 0.0 { scale } else { 0.0 };
                let gn = if margin + tau - dn > 0.0 { -scale } else { 0.0 };
                let mut du = vec![vec![0f32; dim]; 3];
                for c in 0..dim {
                    let (a, b, e) = (r[c], p[c], q[c]);
                    du[0][c] += 2.0 * gp * (a - b) + 2.0 * gn * (a - e);
                    du[1][c] -= 2.0 * gp * (a - b);
                    du[2][c] -= 2.0 * gn * (a - e);
                }
                // Through the normalisation: df = (du - u (u . du)) / |f|.
                let grads = pts
                    .into_iter()
                    .zip(du)
                    .zip(unit.iter().zip(&norms))
                    .map(|(((t, _), du), (u, &nm))| {
                        let dot: f32 = u.iter().zip(&du).map(|(a, b)| a * b).sum();
                        let df: Vec<f32> =
                            du.iter().zip(u).map(|(d, u)| (d - u * dot) / nm).collect();
                        (t, df)
                    })
                    .collect();
                (loss, dp < dn, grads)
            })
            .collect();
        let loss: f64 = per.iter().map(|(l, _, _)| f64::from(*l)).sum();
        let correct = per.iter().filter(|(_, c, _)| *c).count();
        let Some(grads) = grads else {
            for a in acts {
                pool.give(a);
            }
            return (loss, correct);
        };
        // Scattered into the output map in triplet order (the same sums for any thread count).
        let mut grad = pool.take::<f32>((ho * wo * pc + TAIL) * last.out_s);
        for (_, _, points) in &per {
            for (t, df) in points {
                for &(row, wt) in t {
                    for j in 0..last.nb {
                        let dst = &mut grad[row + j * last.cbp..row + j * last.cbp + last.cb];
                        for (d, &v) in dst.iter_mut().zip(&df[j * last.cb..(j + 1) * last.cb]) {
                            *d += wt * v;
                        }
                    }
                }
            }
        }
        drop(per);
        for bi in (0..geo.len()).rev() {
            let g = &geo[bi];
            grad = self.block_backward(bi, g, &acts[bi], &acts[bi + 1], grad, pc, &mut grads[bi]);
        }
        pool.give(grad);
        for a in acts {
            pool.give(a);
        }
        (loss, correct)
    }

    /// Forward weights of block `bi`, branch `j`: one `cin_s x cbp` tap per
    /// [`Geo::fwd_taps`] entry.
    fn fwd_weights(&self, bi: usize, j: usize, tier: Tier) -> Wts {
        let g = &self.geo[bi];
        let w = &self.params[bi][g.conv_of(j)].weight;
        let (k, cin, cb, d) = (g.k, g.cin, g.cb, g.dil[j]);
        let taps = g.fwd_taps(j);
        let at = |o: usize, i: usize, t: usize| w[(o * cin + i) * k * k + t];
        Wts::new(&self.pool, tier, taps.len(), g.cin_s, g.cbp, |t, kk, o| {
            let (ky, kx0, count) = taps[t];
            // Slot kk: pixel `px` to the right, padded channel `cp`.
            let (px, cp) = if g.span > 1 {
                (kk / cin, kk % cin)
            } else {
                (0, kk)
            };
            match g.in_map[cp] {
                Some(i) if o < cb && px % d == 0 && px / d < count && px < g.span => {
                    at(o, i, ky * k + kx0 + px / d)
                }
                _ => 0.0,
            }
        })
    }

    /// One block forward: per output image row `yy` and branch, one implicit GEMM over the
    /// `so * pc` rows of that line (every row a real output: no discarded columns).
    fn block_forward(&self, bi: usize, g: &Geo, x: &[f32], pc: usize) -> Vec<f32> {
        let tier = self.tier;
        let (wi, wo, ho, k) = (g.w_in, g.w_out, g.h_out, g.k);
        let weights: Vec<Wts> = (0..g.nb).map(|j| self.fwd_weights(bi, j, tier)).collect();
        let taps: Vec<Vec<(usize, usize, usize)>> = (0..g.nb).map(|j| g.fwd_taps(j)).collect();
        let mut bias = vec![0f32; g.out_s];
        for j in 0..g.nb {
            let b = &self.params[bi][g.conv_of(j)].bias;
            if !b.is_empty() {
                bias[j * g.cbp..j * g.cbp + g.cb].copy_from_slice(b);
            }
        }
        let pool = &self.pool;
        let xb = Buf::from_f32(pool, tier, x);
        let line = wo * pc;
        let mut y = pool.take_stale::<f32>((ho * line + TAIL) * g.out_s);
        y[ho * line * g.out_s..].fill(0.0);
        line_parts(&mut y[..ho * line * g.out_s], line, g.out_s)
            .into_par_iter()
            .for_each(|(yy, r0, dst)| {
                let rows = dst.len() / g.out_s;
                // Channels past the branches' (the pixel stride's padding) are never computed.
                if g.out_s > g.nb * g.cbp {
                    for px in dst.chunks_exact_mut(g.out_s) {
                        px[g.nb * g.cbp..].fill(0.0);
                    }
                }
                for j in 0..g.nb {
                    let offsets: Vec<usize> = taps[j]
                        .iter()
                        .map(|&(ky, kx0, _)| {
                            let (oy, ox) = g.shift(j, ky * k + kx0);
                            (((yy + oy) * wi + ox) * pc + r0) * g.cin_s
                        })
                        .collect();
                    igemm(
                        tier,
                        rows,
                        xb.lhs(),
                        g.cin_s,
                        &offsets,
                        &weights[j],
                        GemmMode::default(),
                        &mut dst[j * g.cbp..],
                        g.out_s,
                    );
                }
                super::bf16::bias_elu(dst, &bias, g.activation);
            });
        xb.recycle(pool);
        for w in weights {
            w.recycle(pool);
        }
        y
    }

    /// Backward through block `bi` given the gradient of its output `y`; adds the parameter
    /// gradients to `grads` and returns the gradient of its input (empty for the first block).
    #[allow(clippy::too_many_arguments)]
    fn block_backward(
        &self,
        bi: usize,
        g: &Geo,
        x: &[f32],
        y: &[f32],
        mut dz: Vec<f32>,
        pc: usize,
        grads: &mut [ConvParams],
    ) -> Vec<f32> {
        let (wi, hi, wo, ho, k, m) = (g.w_in, g.h_in, g.w_out, g.h_out, g.k, g.m);
        let tier = self.tier;
        let pool = &self.pool;
        let line = wo * pc;
        let valid = ho * line * g.out_s;
        // Through ELU: dz = dy * (y > 0 ? 1 : y + alpha).
        if g.activation {
            dz[..valid]
                .par_chunks_mut(1 << 16)
                .zip(y[..valid].par_chunks(1 << 16))
                .for_each(|(d, y)| elu_backward(d, y));
        }
        // Bias gradients: every channel summed over all rows, in fixed parts.
        let rows_out = ho * line;
        let sums = sum_in_parts(rows_out.div_ceil(BIAS_ROWS), g.out_s, |acc, part| {
            let r1 = ((part + 1) * BIAS_ROWS).min(rows_out);
            add_rows(acc, &dz[part * BIAS_ROWS * g.out_s..r1 * g.out_s]);
        });
        for j in 0..g.nb {
            let c = g.conv_of(j);
            for (gb, &v) in grads[c]
                .bias
                .iter_mut()
                .zip(&sums[j * g.cbp..j * g.cbp + g.cb])
            {
                *gb += v;
            }
        }
        let taps = k * k;
        // Weight gradients, per branch and tap: `acc[j][t][cp][jj]`, each part (a fixed range
        // of output lines) into its own accumulators, the parts summed in order (deterministic
        // for any thread count).
        let (rows, acc) = if g.cin <= SMALL_CIN {
            // Few input channels (the first block): a direct register-blocked accumulation beats
            // a GEMM whose M = channels would be padded to 64.
            let cell = g.cin * g.cbp;
            // The input's real channels, compact (a row of SMALL_CIN floats, not a K block):
            // every tap of a kernel row then reads from one shared stretch of an image line
            // that stays in cache, instead of its own cache line per row and tap.
            let cs = SMALL_CIN;
            let mut xc = pool.take_stale::<f32>(x.len() / g.cin_s * cs);
            xc.par_chunks_mut(1 << 14)
                .zip(x.par_chunks(g.cin_s << 12))
                .for_each(|(d, src)| {
                    for (d, px) in d.chunks_exact_mut(cs).zip(src.chunks_exact(g.cin_s)) {
                        d.copy_from_slice(&px[..cs]);
                    }
                });
            let parts: Vec<(usize, usize)> = (0..g.nb)
                .flat_map(|j| (0..ho.div_ceil(DW_LINES)).map(move |p| (j, p)))
                .collect();
            let partial: Vec<Vec<f32>> = parts
                .par_iter()
                .map(|&(j, p)| {
                    let mut acc = vec![0f32; taps * cell];
                    for yy in p * DW_LINES..((p + 1) * DW_LINES).min(ho) {
                        let starts: Vec<usize> = (0..taps)
                            .map(|t| {
                                let (oy, ox) = g.shift(j, t);
                                ((yy + oy) * wi + ox) * pc * cs
                            })
                            .collect();
                        dw_direct(
                            &mut acc,
                            &xc,
                            &dz[(yy * line * g.out_s + j * g.cbp)..],
                            &starts,
                            [line, g.cin, cs, g.out_s, g.cbp],
                        );
                    }
                    acc
                })
                .collect();
            pool.give(xc);
            let mut acc = vec![0f32; g.nb * taps * cell];
            for (&(j, _), part) in parts.iter().zip(&partial) {
                for (a, v) in acc[j * taps * cell..(j + 1) * taps * cell]
                    .iter_mut()
                    .zip(part)
                {
                    *a += v;
                }
            }
            (g.cin, acc)
        } else {
            // X^T per input line `[Y][channel][X pc + p]` (rows padded to 64 for the bf16
            // kernels' blocks; each line row `lr` long, covering every shifted read), and the
            // output gradient of each branch packed as GEMM weights, one "tap" per output line.
            let rows = if tier.is_bf16() {
                round_up(g.cin_s, 64)
            } else {
                g.cin_s
            };
            let lr = round_up(wi * pc, matmul::K_ALIGN) + matmul::K_ALIGN;
            let shape = [g.cin_s, wi * pc, hi, rows, lr];
            let xt = if tier.is_bf16() {
                Buf::Bf16(transpose_lines(pool, x, shape, transpose_line_bf16))
            } else {
                Buf::F32(transpose_lines(pool, x, shape, transpose_line_f32))
            };
            let packs: Vec<Wts> = (0..g.nb)
                .map(|j| {
                    let at = |yy: usize, r: usize| (yy * line + r) * g.out_s + j * g.cbp;
                    if tier.is_bf16() {
                        let need = ho * round_up(line, matmul::K_ALIGN) * g.cbp;
                        let buf = pool.take_any(need);
                        Wts::Bf16(PackedWeights::from_rows_in(buf, ho, line, g.cbp, &dz, at))
                    } else {
                        Wts::new(pool, tier, ho, line, g.cbp, |yy, r, jj| dz[at(yy, r) + jj])
                    }
                })
                .collect();
            let cell = rows * g.cbp;
            let partial: Vec<Vec<f32>> = (0..ho.div_ceil(DW_LINES))
                .into_par_iter()
                .map(|p| {
                    let mut acc = vec![0f32; g.nb * taps * cell];
                    for yy in p * DW_LINES..((p + 1) * DW_LINES).min(ho) {
                        for (j, pack) in packs.iter().enumerate() {
                            for t in 0..taps {
                                let (oy, ox) = g.shift(j, t);
                                let o = [(yy + oy) * rows * lr + ox * pc];
                                let mode = GemmMode {
                                    first_tap: yy,
                                    accumulate: true,
                                };
                                let c = &mut acc[(j * taps + t) * cell..];
                                igemm(tier, rows, xt.lhs(), lr, &o, pack, mode, c, g.cbp);
                            }
                        }
                    }
                    acc
                })
                .collect();
            let mut acc = vec![0f32; g.nb * taps * cell];
            for part in &partial {
                for (a, v) in acc.iter_mut().zip(part) {
                    *a += v;
                }
            }
            xt.recycle(pool);
            for p in packs {
                p.recycle(pool);
            }
            (rows, acc)
        };
        let cell = rows * g.cbp;
        for j in 0..g.nb {
            let gw = &mut grads[g.conv_of(j)].weight;
            for t in 0..taps {
                let c = &acc[(j * taps + t) * cell..(j * taps + t + 1) * cell];
                for (cp, real) in g.in_map.iter().enumerate().take(rows) {
                    let Some(ci) = *real else { continue };
                    for jj in 0..g.cb {
                        gw[(jj * g.cin + ci) * taps + t] += c[cp * g.cbp + jj];
                    }
                }
            }
        }
        if bi == 0 {
            pool.give(dz);
            return Vec::new();
        }
        // Input gradient: per branch, the output gradient placed with 2m zero pixels left and
        // right of every line (channel stride a whole K block, so shifted views are read in
        // place); per input line, only the kernel rows that reach a real output line. Where a
        // branch has at most half a K block of channels (16 of 32), `group` = 2 kernel rows
        // share one K block: its second half holds the gradient one dilation row up, which
        // kernel row `ky + 1` reads where `ky` reads the first.
        let gst = round_up(g.cbp, matmul::K_ALIGN);
        let group = (gst / g.cbp).clamp(1, k);
        let gw_px = wi + 2 * m;
        let kq = k.div_ceil(group);
        let placed = |j: usize| -> Buf {
            let dims = [wo, ho, pc, g.out_s, gw_px, 2 * m, gst, j * g.cbp, g.cb];
            let rows_up = [group, g.dil[j], g.cbp];
            if tier.is_bf16() {
                Buf::Bf16(place_gradient(pool, &dz, dims, rows_up, place_line_bf16))
            } else {
                Buf::F32(place_gradient(pool, &dz, dims, rows_up, place_line_f32))
            }
        };
        let gbufs: Vec<Buf> = (0..g.nb).map(placed).collect();
        let params = &self.params[bi];
        let wts: Vec<Wts> = (0..g.nb)
            .map(|j| {
                let w = &params[g.conv_of(j)].weight;
                Wts::new(pool, tier, kq * k, gst, g.cin_s, |t, kk, cp| {
                    let (q, kx, h, jj) = (t / k, t % k, kk / g.cbp, kk % g.cbp);
                    let ky = q * group + h;
                    match g.in_map[cp] {
                        Some(ci) if jj < g.cb && h < group && ky < k => {
                            w[(jj * g.cin + ci) * taps + ky * k + kx]
                        }
                        _ => 0.0,
                    }
                })
            })
            .collect();
        let in_line = wi * pc;
        let mut dx = pool.take_stale::<f32>((hi * in_line + TAIL) * g.cin_s);
        dx[hi * in_line * g.cin_s..].fill(0.0);
        line_parts(&mut dx[..hi * in_line * g.cin_s], in_line, g.cin_s)
            .into_par_iter()
            .for_each(|(yl, r0, dst)| {
                let rows = dst.len() / g.cin_s;
                // The first GEMM of the task writes its rows, the others add.
                let mut written = false;
                // The task's pixels (its rows are pixel x patches + patch).
                let (x0, x1) = (r0 / pc, (r0 + rows - 1) / pc);
                for j in 0..g.nb {
                    let lines = ho + (group - 1) * g.dil[j];
                    // Taps (kernel row group q, column kx) that reach a real output gradient:
                    // the placed line yl - oy(q group) exists and some pixel of the task's
                    // pixels x0..=x1 has its output column x - ox inside 0..wo (the others
                    // read only zero padding). Consecutive taps run as one GEMM.
                    let live = |t: usize| {
                        let (q, kx) = (t / k, t % k);
                        let (oy, ox) = g.shift(j, q * group * k + kx);
                        yl >= oy && yl - oy < lines && x1 >= ox && x0 < wo + ox
                    };
                    let mut t = 0;
                    while t < kq * k {
                        if !live(t) {
                            t += 1;
                            continue;
                        }
                        let first = t;
                        while t < kq * k && live(t) {
                            t += 1;
                        }
                        let offsets: Vec<usize> = (first..t)
                            .map(|t| {
                                let (oy, ox) = g.shift(j, t / k * group * k + t % k);
                                (((yl - oy) * gw_px + 2 * m - ox) * pc + r0) * gst
                            })
                            .collect();
                        let mode = GemmMode {
                            first_tap: first,
                            accumulate: written,
                        };
                        let a = gbufs[j].lhs();
                        igemm(tier, rows, a, gst, &offsets, &wts[j], mode, dst, g.cin_s);
                        written = true;
                    }
                }
                if !written {
                    dst.fill(0.0);
                }
            });
        for b in gbufs {
            b.recycle(pool);
        }
        for w in wts {
            w.recycle(pool);
        }
        pool.give(dz);
        dx
    }
}

/// Zero rows after every buffer (covers the kernels' padded reads past the last row).
const TAIL: usize = 512;

/// Blocks with at most this many input channels take the direct weight-gradient loop.
const SMALL_CIN: usize = 4;

/// Output lines per part of the weight-gradient sums (fixed: the summation order does not
/// depend on the thread count).
const DW_LINES: usize = 4;

/// Rows per part of the bias-gradient sums.
const BIAS_ROWS: usize = 1024;

/// Rows per task of the forward and input-gradient GEMMs (a multiple of the kernels' 64-row
/// blocks).
const PART_ROWS: usize = 512;

/// Splits `buf` (lines of `line` rows of `stride` elements) into tasks of at most
/// [`PART_ROWS`] rows inside one line: `(line index, first row in the line, rows)`.
fn line_parts(buf: &mut [f32], line: usize, stride: usize) -> Vec<(usize, usize, &mut [f32])> {
    let mut tasks = Vec::new();
    for (li, l) in buf.chunks_mut(line * stride).enumerate() {
        let mut rest = l;
        let mut r0 = 0;
        while !rest.is_empty() {
            let take = PART_ROWS.min(rest.len() / stride);
            let (head, tail) = rest.split_at_mut(take * stride);
            tasks.push((li, r0, head));
            r0 += take;
            rest = tail;
        }
    }
    tasks
}

/// Places one line of [`place_gradient`]: `(dz, out line, line index, dims, rows_up)`.
type PlaceLine<T> = fn(&[f32], &mut [T], usize, [usize; 9], [usize; 3]);

/// `out[((l gw + xx + lead) pc + p) gst + h cbp + c] = conv(dz[(((l - h d) wo + xx) pc + p)
/// stride + c0 + c])` for `c < cb` and `h < group` where `0 <= l - h d < ho`, zero elsewhere,
/// over `ho + (group - 1) d` lines; `dims` = `[wo, ho, pc, stride, gw, lead, gst, c0, cb]`,
/// `rows_up` = `[group, d, cbp]`.
fn place_gradient<T: Pooled>(
    pool: &Pool,
    dz: &[f32],
    dims: [usize; 9],
    rows_up: [usize; 3],
    line: PlaceLine<T>,
) -> Vec<T> {
    let [_, ho, pc, _, gw, _, gst, _, _] = dims;
    let [group, d, _] = rows_up;
    let lines = ho + (group - 1) * d;
    let mut v = pool.take_stale::<T>((lines * gw * pc + TAIL) * gst);
    v[lines * gw * pc * gst..].fill(T::default());
    v[..lines * gw * pc * gst]
        .par_chunks_mut(gw * pc * gst)
        .enumerate()
        .for_each(|(l, out)| line(dz, out, l, dims, rows_up));
    v
}

/// One placed line `l` of [`place_gradient`] (every element written), converting with `conv`.
#[inline(always)]
fn place_line<T: Copy + Default>(
    dz: &[f32],
    out: &mut [T],
    l: usize,
    [wo, ho, pc, stride, _, lead, gst, c0, cb]: [usize; 9],
    [group, d, cbp]: [usize; 3],
    conv: impl Fn(f32) -> T,
) {
    // Zeros where no gradient lands: the lead and trail pixels, and the channels of each
    // placed pixel past `cb` or past the lines that exist.
    out[..lead * pc * gst].fill(T::default());
    out[(lead + wo) * pc * gst..].fill(T::default());
    for px in out[lead * pc * gst..(lead + wo) * pc * gst].chunks_exact_mut(gst) {
        for h in 0..gst.div_ceil(cbp) {
            let live = h < group && l >= h * d && l - h * d < ho;
            let first = if live { h * cbp + cb } else { h * cbp };
            px[first.min(gst)..((h + 1) * cbp).min(gst)].fill(T::default());
        }
    }
    for h in 0..group {
        if l < h * d || l - h * d >= ho {
            continue;
        }
        let yy = l - h * d;
        for xx in 0..wo {
            for p in 0..pc {
                let src = ((yy * wo + xx) * pc + p) * stride + c0;
                let dst = ((xx + lead) * pc + p) * gst + h * cbp;
                for (o, &s) in out[dst..dst + cb].iter_mut().zip(&dz[src..src + cb]) {
                    *o = conv(s);
                }
            }
        }
    }
}

crate::simd::multiversion! {
    /// [`place_line`] to bf16, compiled for the widest SIMD the CPU has.
    fn place_line_bf16, place_line_bf16_at(dz: &[f32], out: &mut [u16], l: usize, dims: [usize; 9], rows_up: [usize; 3]) {
        place_line(dz, out, l, dims, rows_up, to_bf16);
    }
}

fn place_line_f32(dz: &[f32], out: &mut [f32], l: usize, dims: [usize; 9], rows_up: [usize; 3]) {
    place_line(dz, out, l, dims, rows_up, |v| v);
}

/// Transposes one line of [`transpose_lines`]: `(src line, cs, out line, lr)`.
type TransposeLine<T> = fn(&[f32], usize, &mut [T], usize);

/// Per input line `Y`, `[channel][col]` with `col = X pc + p`: `v[(Y rows + c) lr + col] =
/// conv(x[(Y cols + col) cs + c])`; `shape` = `[cs, cols per line, lines, rows >= cs, lr]`,
/// plus a zero tail.
fn transpose_lines<T: Pooled>(
    pool: &Pool,
    x: &[f32],
    shape: [usize; 5],
    line: TransposeLine<T>,
) -> Vec<T> {
    let [cs, cols, lines, rows, lr] = shape;
    let mut v = pool.take_stale::<T>(lines * rows * lr + TAIL);
    v[lines * rows * lr..].fill(T::default());
    v[..lines * rows * lr]
        .par_chunks_mut(rows * lr)
        .enumerate()
        .for_each(|(yl, d)| line(&x[yl * cols * cs..(yl + 1) * cols * cs], cs, d, lr));
    v
}

/// One line of [`transpose_lines`]: `d[c lr + col] = conv(src[col cs + c])`, in blocks of 64
/// columns.
#[inline(always)]
fn transpose_line<T: Copy + Default>(
    src: &[f32],
    cs: usize,
    d: &mut [T],
    lr: usize,
    conv: impl Fn(f32) -> T,
) {
    let cols = src.len() / cs;
    // Zeros past each channel's columns and in the rows past `cs` (every element is written).
    for c in 0..cs {
        d[c * lr + cols..(c + 1) * lr].fill(T::default());
    }
    d[cs * lr..].fill(T::default());
    for c0 in (0..cols).step_by(64) {
        let c1 = (c0 + 64).min(cols);
        for c in 0..cs {
            let row = &mut d[c * lr..];
            for col in c0..c1 {
                row[col] = conv(src[col * cs + c]);
            }
        }
    }
}

crate::simd::multiversion! {
    /// [`transpose_line`] to bf16, compiled for the widest SIMD the CPU has.
    fn transpose_line_bf16, transpose_line_bf16_at(src: &[f32], cs: usize, d: &mut [u16], lr: usize) {
        transpose_line(src, cs, d, lr, to_bf16);
    }
}

fn transpose_line_f32(src: &[f32], cs: usize, d: &mut [f32], lr: usize) {
    transpose_line(src, cs, d, lr, |v| v);
}

crate::simd::multiversion! {
    /// `d *= y > 0 ? 1 : y + alpha` (ELU's derivative from its output).
    fn elu_backward, elu_backward_at(d: &mut [f32], y: &[f32]) {
        let alpha = ELU_ALPHA as f32;
        for (d, &v) in d.iter_mut().zip(y) {
            if v <= 0.0 {
                *d *= v + alpha;
            }
        }
    }
}

crate::simd::multiversion! {
    /// `acc[c] += rows[r * acc.len() + c]` over every row.
    fn add_rows, add_rows_at(acc: &mut [f32], rows: &[f32]) {
        for px in rows.chunks_exact(acc.len()) {
            for (a, &v) in acc.iter_mut().zip(px) {
                *a += v;
            }
        }
    }
}

/// Lanes of one accumulator of [`dw_direct`].
const LANES: usize = 16;
/// Taps accumulated together by [`dw_direct`] (15 accumulators of 16 lanes for 3 channels).
const TAP_GROUP: usize = 5;

crate::simd::multiversion! {
    /// One output line's weight gradient of a block with few input channels: `acc[(t cin + c)
    /// cbp + j] += x[starts[t] + r cs + c] * dz[r dz_stride + j]` for `r < rows`, with `dims`
    /// = `[rows, cin, cs, dz_stride, cbp]` (`cbp` a multiple of 16). Taps in groups of
    /// [`TAP_GROUP`], 16 output channels at a time, the sums in registers.
    fn dw_direct, dw_direct_at(acc: &mut [f32], x: &[f32], dz: &[f32], starts: &[usize], dims: [usize; 5]) {
        let [rows, cin, cs, dz_stride, cbp] = dims;
        if cin == 3 && matmul::outer_sum_3(acc, x, dz, starts, [rows, cs, dz_stride, cbp]) {
            return;
        }
        match dims[1] {
            3 => dw_direct_body::<3>(acc, x, dz, starts, dims),
            1 => dw_direct_body::<1>(acc, x, dz, starts, dims),
            2 => dw_direct_body::<2>(acc, x, dz, starts, dims),
            _ => dw_direct_body::<4>(acc, x, dz, starts, dims),
        }
    }
}

/// [`dw_direct`] for `C` input channels (at most `C`: channels past `dims[1]` are skipped).
#[inline(always)]
fn dw_direct_body<const C: usize>(
    acc: &mut [f32],
    x: &[f32],
    dz: &[f32],
    starts: &[usize],
    dims: [usize; 5],
) {
    let [rows, cin, cs, dz_stride, cbp] = dims;
    for (gi, group) in starts.chunks(TAP_GROUP).enumerate() {
        // A short last group repeats its first tap; the repeats are not added.
        let mut b = [group[0]; TAP_GROUP];
        b[..group.len()].copy_from_slice(group);
        for l0 in (0..cbp).step_by(LANES) {
            let mut sum = [[[0f32; LANES]; C]; TAP_GROUP];
            for r in 0..rows {
                let d: &[f32; LANES] = dz[r * dz_stride + l0..][..LANES]
                    .try_into()
                    .expect("16 lanes");
                for (st, &bt) in sum.iter_mut().zip(&b) {
                    let xp: &[f32; C] = x[bt + r * cs..][..C].try_into().expect("C channels");
                    for (sc, &xv) in st.iter_mut().zip(xp) {
                        for (s, &dv) in sc.iter_mut().zip(d) {
                            *s += xv * dv;
                        }
                    }
                }
            }
            for (ti, st) in sum.iter().enumerate().take(group.len()) {
                let t = gi * TAP_GROUP + ti;
                for (c, sc) in st.iter().enumerate().take(cin) {
                    let a = &mut acc[(t * cin + c) * cbp + l0..][..LANES];
                    for (av, &s) in a.iter_mut().zip(sc) {
                        *av += s;
                    }
                }
            }
        }
    }
}

/// The blocks' geometry for inputs of `w x h` pixels (the network's receptive field for one
/// patch; larger for a dense crop, whose output is `w - rf + 1` by `h - rf + 1`).
fn geometry(net: &SdcNetConfig, w: usize, h: usize) -> Vec<Geo> {
    let (mut w, mut h) = (w, h);
    let mut prev: Option<(usize, usize, usize)> = None;
    let mut cin_s = matmul::K_ALIGN;
    net.blocks
        .iter()
        .map(|c| {
            let (k, cb) = (c.kernel_size, c.branch_channels);
            let m = c.margin();
            let cbp = round_up(cb, matmul::N_ALIGN);
            let nb = c.dilations.len();
            let out_s = round_up(nb * cbp, matmul::K_ALIGN);
            let in_map = super::bf16::padded_channel_map(prev, cin_s);
            let span = if prev.is_none() { cin_s / 3 } else { 1 };
            let g = Geo {
                k,
                dil: c.dilations.clone(),
                m,
                w_in: w,
                h_in: h,
                w_out: w - 2 * m,
                h_out: h - 2 * m,
                cb,
                cbp,
                nb,
                cin: c.in_channels,
                cin_s,
                out_s,
                in_map,
                span,
                shared: c.share_weights,
                activation: c.activation,
            };
            w -= 2 * m;
            h -= 2 * m;
            prev = Some((nb, cb, cbp));
            cin_s = out_s;
            g
        })
        .collect()
}

#[cfg(test)]
pub(crate) mod tests;
