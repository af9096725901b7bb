//! Dense inference in bf16 on the CPU's matrix units (AMX or AVX512-BF16, see
//! [`crate::kernels::matmul`]): the same shifted-view convolutions as [`super::fast`], with bf16
//! activations and weights and fp32 accumulation; bias, ELU and the final L2 normalisation in
//! fp32. The output is fp32.
//!
//! Layout: each block's output is `W - 2m` wide for an input `W` wide (only valid pixels are
//! computed): output pixel `(y, x)` reads input pixels `(y + o + ky d) W + x + o + kx d`, so one
//! output row of a branch is one implicit GEMM over `W - 2m` rows. Channels are stored per
//! branch padded to 16 and the pixel stride to 32 (the tile sizes), with zeros in the padding
//! (zero weights and bias give ELU(0) = 0 there), so Tiny's 56- and 40-channel branches run on
//! the same kernels. Tasks of [`TASK_ROWS`] output rows run in parallel, each walking column
//! strips of [`STRIP`] pixels row by row (a strip's input rows stay in cache); the fp32
//! accumulators never leave the worker, which writes bf16 for the next block directly.
//! Activation buffers come from a [`Pool`] kept across forwards that holds at most one
//! (measured peak for 620x375 SDC: 411 MB, against 535 MB keeping two or more and 459 MB
//! before this layout).

use rayon::prelude::*;

use super::fast::{exp_m1_neg, normalize, Activation};
use super::model::to_vec;
use super::model::{SdcNet, SdcNetConfig, ELU_ALPHA};
use super::pool::Pool;
use crate::kernels::matmul::{conv_gemm_bf16, to_bf16, PackedWeights, Tier, K_ALIGN, N_ALIGN};

/// Output pixels per GEMM: a column strip (a multiple of the kernels' 64-row blocks).
const STRIP: usize = 256;

/// Output rows per parallel task (walked strip by strip).
const TASK_ROWS: usize = 4;

/// Zero pixels after every bf16 buffer (covers the kernels' padded reads of a last partial
/// 64-row block past the block's real rows).
const TAIL: usize = 128;

#[derive(Debug, Clone)]
struct Block {
    kernel: usize,
    dilations: Vec<usize>,
    /// Real channels per branch and the padded count.
    cb: usize,
    cbp: usize,
    /// Pixel stride of the block's output (branches * cbp, rounded up to 32).
    out_stride: usize,
    /// One per convolution (one if the weights are shared).
    weights: Vec<PackedWeights>,
    /// Per padded output channel.
    bias: Vec<f32>,
    activation: bool,
}

impl Block {
    fn margin(&self) -> usize {
        (self.kernel - 1) / 2 * self.dilations.iter().copied().max().unwrap_or(1)
    }
}

/// The bf16 inference network (weights rounded to bf16 from a burn [`SdcNet`]).
#[derive(Debug, Clone)]
pub struct Bf16Sdc {
    blocks: Vec<Block>,
    dim: usize,
    tier: Tier,
    /// Activation buffers kept from one forward to the next.
    pool: Pool,
}

pub(crate) fn round_up(x: usize, a: usize) -> usize {
    x.div_ceil(a) * a
}

/// The real input channel of each of a block's `stride` padded input indices (`None`:
/// padding), given the previous block's `(branches, channels per branch, padded per branch)`
/// (`None`: the network input, 3 channels).
pub(crate) fn padded_channel_map(
    prev: Option<(usize, usize, usize)>,
    stride: usize,
) -> Vec<Option<usize>> {
    match prev {
        None => (0..stride).map(|i| (i < 3).then_some(i)).collect(),
        Some((pnb, pcb, pcbp)) => (0..stride)
            .map(|i| {
                let (j, cc) = (i / pcbp, i % pcbp);
                (j < pnb && cc < pcb).then_some(j * pcb + cc)
            })
            .collect(),
    }
}

impl Bf16Sdc {
    /// Packs the weights of `net` (built from `config`) for `tier` (a bf16 tier this CPU has).
    pub fn from_net(net: &SdcNet, config: &SdcNetConfig, tier: Tier) -> Self {
        assert!(tier.is_bf16(), "Bf16Sdc needs a bf16 tier");
        let mut blocks = Vec::new();
        // (branches, real per branch, padded per branch) of the previous block's output.
        let mut prev: Option<(usize, usize, usize)> = None;
        // The 3 input channels are stored with a stride of 32 (one K block): the first block
        // runs on shifted views like every other (10x the multiply-adds of its 3 real channels,
        // about 2 % of SDC's total, instead of a per-pixel gather that cost more than that).
        let mut in_stride = K_ALIGN;
        for (b, c) in net.blocks.iter().zip(&config.blocks) {
            let k = c.kernel_size;
            let (cb, ci) = (c.branch_channels, c.in_channels);
            let cbp = round_up(cb, N_ALIGN);
            let nb = c.dilations.len();
            let out_stride = round_up(nb * cbp, K_ALIGN);
            let in_map = padded_channel_map(prev, in_stride);
            let weights = b
                .convs
                .iter()
                .map(|conv| {
                    // burn's [cout][cin][ky][kx].
                    let w = to_vec(conv.weight.val().flatten(0, 3));
                    let at = |o: usize, i: usize, t: usize| w[(o * ci + i) * k * k + t];
                    PackedWeights::new(k * k, in_stride, cbp, |t, kk, o| match in_map[kk] {
                        Some(i) if o < cb => at(o, i, t),
                        _ => 0.0,
                    })
                })
                .collect();
            let mut bias = vec![0f32; out_stride];
            for (j, conv) in (0..nb).map(|j| (j, &b.convs[j.min(b.convs.len() - 1)])) {
                let v = match &conv.bias {
                    Some(bias) => to_vec(bias.val()),
                    None => vec![0.0; cb],
                };
                bias[j * cbp..j * cbp + cb].copy_from_slice(&v[..cb]);
            }
            blocks.push(Block {
                kernel: k,
                dilations: c.dilations.clone(),
                cb,
                cbp,
                out_stride,
                weights,
                bias,
                activation: c.activation,
            });
            prev = Some((nb, cb, cbp));
            in_stride = out_stride;
        }
        Self {
            blocks,
            dim: config.dim(),
            tier,
            pool: Pool::keeping(1),
        }
    }

    /// The kernel tier it runs on.
    pub fn tier(&self) -> Tier {
        self.tier
    }

    /// Total margin lost on each side.
    pub fn margin(&self) -> usize {
        self.blocks.iter().map(Block::margin).sum()
    }

    /// Runs the network on a normalised `3 x rows x width` input (pixel-major); returns the
    /// `dim x (rows - 2M) x (width - 2M)` fp32 output, each pixel L2-normalised.
    pub fn forward(&self, input: &Activation) -> Activation {
        let w = input.width;
        let big_m = self.margin();
        assert!(
            input.channels == 3 && input.rows > 2 * big_m && w > 2 * big_m,
            "input too small"
        );
        assert!(
            self.blocks.iter().all(|b| b.margin() <= 64),
            "margins above 64 px per block"
        );
        let pool = &self.pool;
        let (mut rows, mut w) = (input.rows, w);
        // The current bf16 activation: first the input, 3 channels at a stride of 32.
        let act_stride0 = K_ALIGN;
        let mut act = pool.take::<u16>((rows * w + TAIL) * act_stride0);
        act[..rows * w * act_stride0]
            .par_chunks_mut(w * act_stride0)
            .enumerate()
            .for_each(|(y, row)| {
                for (x, px) in row.chunks_exact_mut(act_stride0).enumerate() {
                    for (c, v) in input.pixel(x, y).iter().enumerate() {
                        px[c] = to_bf16(*v);
                    }
                }
            });
        let mut act_stride = act_stride0;
        let mut final_out: Vec<f32> = Vec::new();
        let last = self.blocks.len() - 1;
        for (bi, b) in self.blocks.iter().enumerate() {
            let m = b.margin();
            let (rows_out, w_out) = (rows - 2 * m, w - 2 * m);
            let scratch = || vec![0f32; STRIP * b.out_stride];
            // Output rows `y0 ..` (as many as `dst` holds, `row_len` elements each), strip by
            // strip of STRIP columns: a strip's input rows stay in L2 from one output row to
            // the next. Per row and branch one implicit GEMM over the strip's pixels; `emit`
            // gets the strip's fp32 results (bias and ELU applied).
            let task = |y0: usize,
                        dst_rows: usize,
                        acc: &mut Vec<f32>,
                        emit: &mut dyn FnMut(usize, usize, &[f32])| {
                let k = b.kernel;
                for x0 in (0..w_out).step_by(STRIP) {
                    let px = STRIP.min(w_out - x0);
                    for y in y0..y0 + dst_rows {
                        for (j, &d) in b.dilations.iter().enumerate() {
                            let o = m - (k - 1) / 2 * d;
                            let offsets: Vec<usize> = (0..k * k)
                                .map(|t| {
                                    ((y + o + (t / k) * d) * w + x0 + o + (t % k) * d) * act_stride
                                })
                                .collect();
                            let wts = &b.weights[j.min(b.weights.len() - 1)];
                            conv_gemm_bf16(
                                self.tier,
                                px,
                                &act,
                                act_stride,
                                &offsets,
                                wts,
                                &mut acc[j * b.cbp..],
                                b.out_stride,
                            );
                        }
                        let acc = &mut acc[..px * b.out_stride];
                        bias_elu(acc, &b.bias, b.activation);
                        emit(y - y0, x0, acc);
                    }
                }
            };
            if bi == last {
                // fp32 output with the real channels only.
                let dim = self.dim;
                let mut out = vec![0f32; rows_out * w_out * dim];
                out.par_chunks_mut(TASK_ROWS * w_out * dim)
                    .enumerate()
                    .for_each_init(scratch, |acc, (ti, dst)| {
                        let n = dst.len() / (w_out * dim);
                        task(ti * TASK_ROWS, n, acc, &mut |r, x0, acc| {
                            let row = &mut dst[(r * w_out + x0) * dim..];
                            for (dp, sp) in row
                                .chunks_exact_mut(dim)
                                .zip(acc.chunks_exact(b.out_stride))
                            {
                                for (j, dj) in dp.chunks_exact_mut(b.cb).enumerate() {
                                    dj.copy_from_slice(&sp[j * b.cbp..j * b.cbp + b.cb]);
                                }
                            }
                        });
                    });
                final_out = out;
            } else {
                let len = rows_out * w_out * b.out_stride;
                let mut next = pool.take_stale::<u16>(len + TAIL * b.out_stride);
                // Every row is written below; the zero tail past the last row is read by the
                // next block's padded reads.
                next[len..].fill(0);
                next[..len]
                    .par_chunks_mut(TASK_ROWS * w_out * b.out_stride)
                    .enumerate()
                    .for_each_init(scratch, |acc, (ti, dst)| {
                        let n = dst.len() / (w_out * b.out_stride);
                        task(ti * TASK_ROWS, n, acc, &mut |r, x0, acc| {
                            let at = (r * w_out + x0) * b.out_stride;
                            to_bf16_slice(acc, &mut dst[at..at + acc.len()]);
                        });
                    });
                pool.give(std::mem::replace(&mut act, next));
                act_stride = b.out_stride;
            }
            rows = rows_out;
            w = w_out;
        }
        pool.give(act);
        let (wo, dim) = (w, self.dim);
        let data = final_out;
        let mut out = Activation::new(dim, rows, wo, data);
        normalize(&mut out);
        out
    }
}

crate::kernels::simd::multiversion! {
    /// `x + bias` per pixel, then ELU when `activation` (fp32; pixels of `bias.len()` values),
    /// compiled for the widest SIMD the CPU has.
    pub(crate) fn bias_elu, bias_elu_at(acc: &mut [f32], bias: &[f32], activation: bool) {
        let alpha = ELU_ALPHA as f32;
        for px in acc.chunks_exact_mut(bias.len()) {
            if activation {
                for (v, &bb) in px.iter_mut().zip(bias) {
                    let x = *v + bb;
                    let neg = alpha * exp_m1_neg(x);
                    *v = if x <= 0.0 { neg } else { x };
                }
            } else {
                for (v, &bb) in px.iter_mut().zip(bias) {
                    *v += bb;
                }
            }
        }
    }
}

crate::kernels::simd::multiversion! {
    /// `dst[i] = bf16(src[i])` (round to nearest even), compiled for the widest SIMD the CPU has.
    pub(crate) fn to_bf16_slice, to_bf16_slice_at(src: &[f32], dst: &mut [u16]) {
        for (d, &v) in dst.iter_mut().zip(src) {
            *d = to_bf16(v);
        }
    }
}
