//! A dedicated training step for the SDC-family patch networks on [`crate::kernels::matmul`]: forward and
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
//! to 16 and the pixel stride to 32, as in [`crate::nn::bf16`]): patch-interleaved, row `(y S + x)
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

use crate::kernels::matmul::{
    self, conv_gemm_bf16_with, gemm_f32, to_bf16, GemmMode, PackedWeights, Precision, Tier,
};
use crate::nn::model::{to_vec, SdcNet, SdcNetConfig, ELU_ALPHA, NORM_EPS};
use crate::nn::NnError;
use crate::train::{PatchTriplet, TrainConfig};

use crate::nn::bf16::round_up;
use crate::nn::pool::{Pool, Pooled};

mod blocks;
use blocks::*;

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
    /// Hard negatives (`sdc train --hard-negatives K`): per triplet, further candidate
    /// negatives; the step uses whichever of the triplet's negative and these lies nearest
    /// the reference in descriptor space (the hardest, with the current weights), and its
    /// gradient flows through that one alone. Empty (the default): the triplets' negatives.
    pub candidates: Vec<Vec<MapPoint>>,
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
        if !b.candidates.is_empty() && b.candidates.len() != b.triplets.len() {
            return bad(format!(
                "{} candidate lists for {} dense triplets",
                b.candidates.len(),
                b.triplets.len()
            ));
        }
        if let Some(p) = b.candidates.iter().flatten().find(|p| !ok(p)) {
            return bad(format!(
                "candidate negative {p:?} lies outside the {} maps of {} x {}",
                b.images.len(),
                b.width,
                b.height
            ));
        }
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
        let device = crate::nn::default_device();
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
        let (loss, correct) = self.run_maps(1, 1, &images, &triplets, &[], n, grads.as_mut());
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
            let (l, c) = self.run_maps(
                b.width,
                b.height,
                &images,
                &b.triplets,
                &b.candidates,
                n,
                grads.as_mut(),
            );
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
    /// of triplets with `d_pos < d_neg`. With `candidates` (one list per triplet), each
    /// triplet's negative is the hardest of its own and its candidates ([`DenseBatch`]).
    #[allow(clippy::too_many_arguments)]
    fn run_maps(
        &self,
        w: usize,
        h: usize,
        images: &[&[f32]],
        triplets: &[DenseTriplet],
        candidates: &[Vec<MapPoint>],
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
        let unit_of = |f: &[f32]| -> Vec<f32> {
            let nm = (f.iter().map(|v| v * v).sum::<f32>() + NORM_EPS).sqrt();
            f.iter().map(|v| v / nm).collect()
        };
        // The candidate nearest the reference (the first on ties; a NaN distance never wins).
        let hardest = |t: &DenseTriplet, extra: &[MapPoint]| -> MapPoint {
            let r = unit_of(&gather(&t.reference).1);
            let mut best = (t.negative, f32::INFINITY);
            for q in std::iter::once(&t.negative).chain(extra) {
                let u = unit_of(&gather(q).1);
                let d: f32 = r.iter().zip(&u).map(|(a, b)| (a - b) * (a - b)).sum();
                if d < best.1 {
                    best = (*q, d);
                }
            }
            best.0
        };
        let per: Vec<(f32, bool, Vec<PointGrad>)> = triplets
            .par_iter()
            .enumerate()
            .map(|(i, t)| {
                let negative = match candidates.get(i).filter(|c| !c.is_empty()) {
                    Some(extra) => hardest(t, extra),
                    None => t.negative,
                };
                let pts = [&t.reference, &t.positive, &negative].map(&gather);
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
}

#[cfg(test)]
pub(crate) mod tests;
