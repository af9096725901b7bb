//! Dense inference in bf16 on the CPU's matrix units (AMX or AVX512-BF16, see
//! [`crate::matmul`]): the same shifted-view convolutions as [`super::fast`], with bf16
//! activations and weights and fp32 accumulation; bias, ELU and the final L2 normalisation in
//! fp32. The output is fp32.
//!
//! Layout: every activation keeps the *input tile's* row width `W` from the first block to the
//! last (no compaction between blocks): a block's output pixel `p = y W + x` reads input pixels
//! `p + (o + ky d) W + o + kx d`; columns that lose their support at the right edge hold finite
//! garbage that no valid pixel of a later block reads, and the last block's output is cut to
//! `W - 2M` columns. Channels are stored per branch padded to 16 and the pixel stride to 32 (the
//! tile sizes), with zeros in the padding (zero weights and bias give ELU(0) = 0 there), so
//! Tiny's 56- and 40-channel branches run on the same kernels. Each block's output is computed
//! in chunks of [`CHUNK`] pixels in parallel; a chunk's fp32 accumulators never leave the
//! worker, which writes bf16 for the next block directly.

use rayon::prelude::*;

use super::fast::{exp_m1_neg, normalize, to_vec, Activation};
use super::model::{SdcNet, SdcNetConfig, ELU_ALPHA};
use crate::matmul::{conv_gemm_bf16, to_bf16, PackedWeights, Tier, K_ALIGN, N_ALIGN};

/// Output pixels per parallel task (a multiple of the kernels' 64-row blocks).
pub const CHUNK: usize = 512;

/// Zero pixels after every bf16 buffer beyond the last chunk (covers the reads of the last
/// chunk's taps past the block's real rows: at most `2 m + CHUNK` pixels, `m <= 64`).
const TAIL: usize = CHUNK + 192;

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
}

pub(super) fn round_up(x: usize, a: usize) -> usize {
    x.div_ceil(a) * a
}

/// The real input channel of each of a block's `stride` padded input indices (`None`:
/// padding), given the previous block's `(branches, channels per branch, padded per branch)`
/// (`None`: the network input, 3 channels).
pub(super) fn padded_channel_map(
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
        let mut rows = input.rows;
        // The current bf16 activation: first the input, 3 channels at a stride of 32.
        let act_stride0 = K_ALIGN;
        let mut act = vec![0u16; (input.rows * w + TAIL) * act_stride0];
        act[..input.rows * w * act_stride0]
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
            let rows_out = rows - 2 * m;
            let n = rows_out * w;
            let chunks = n.div_ceil(CHUNK);
            let scratch = || vec![0f32; CHUNK * b.out_stride];
            let task = |chunk: usize, acc: &mut Vec<f32>, emit: &mut dyn FnMut(usize, &[f32])| {
                let p0 = chunk * CHUNK;
                {
                    let k = b.kernel;
                    for (j, &d) in b.dilations.iter().enumerate() {
                        let o = m - (k - 1) / 2 * d;
                        let offsets: Vec<usize> = (0..k * k)
                            .map(|t| (p0 + (o + (t / k) * d) * w + o + (t % k) * d) * act_stride)
                            .collect();
                        let wts = &b.weights[j.min(b.weights.len() - 1)];
                        conv_gemm_bf16(
                            self.tier,
                            CHUNK,
                            &act,
                            act_stride,
                            &offsets,
                            wts,
                            &mut acc[j * b.cbp..],
                            b.out_stride,
                        );
                    }
                }
                bias_elu(acc, &b.bias, b.activation);
                emit(p0, acc);
            };
            if bi == last {
                // fp32 output with the real channels only, then cut to the output width.
                let dim = self.dim;
                let mut wide = vec![0f32; chunks * CHUNK * dim];
                wide.par_chunks_mut(CHUNK * dim).enumerate().for_each_init(
                    scratch,
                    |acc, (chunk, dst)| {
                        task(chunk, acc, &mut |_, acc| {
                            for (dp, sp) in dst
                                .chunks_exact_mut(dim)
                                .zip(acc.chunks_exact(b.out_stride))
                            {
                                for (j, dj) in dp.chunks_exact_mut(b.cb).enumerate() {
                                    dj.copy_from_slice(&sp[j * b.cbp..j * b.cbp + b.cb]);
                                }
                            }
                        });
                    },
                );
                final_out = wide;
            } else {
                let mut next = vec![0u16; (chunks * CHUNK + TAIL) * b.out_stride];
                next[..chunks * CHUNK * b.out_stride]
                    .par_chunks_mut(CHUNK * b.out_stride)
                    .enumerate()
                    .for_each_init(scratch, |acc, (chunk, dst)| {
                        task(chunk, acc, &mut |_, acc| to_bf16_slice(acc, dst));
                    });
                act = next;
                act_stride = b.out_stride;
            }
            rows = rows_out;
        }
        let (wo, dim) = (w - 2 * big_m, self.dim);
        let mut data = Vec::with_capacity(rows * wo * dim);
        for y in 0..rows {
            data.extend_from_slice(&final_out[y * w * dim..(y * w + wo) * dim]);
        }
        let mut out = Activation::new(dim, rows, wo, data);
        normalize(&mut out);
        out
    }
}

crate::simd::multiversion! {
    /// `x + bias` per pixel, then ELU when `activation` (fp32; pixels of `bias.len()` values),
    /// compiled for the widest SIMD the CPU has.
    pub(super) fn bias_elu, bias_elu_at(acc: &mut [f32], bias: &[f32], activation: bool) {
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

crate::simd::multiversion! {
    /// `dst[i] = bf16(src[i])` (round to nearest even), compiled for the widest SIMD the CPU has.
    pub(super) fn to_bf16_slice, to_bf16_slice_at(src: &[f32], dst: &mut [u16]) {
        for (d, &v) in dst.iter_mut().zip(src) {
            *d = to_bf16(v);
        }
    }
}
