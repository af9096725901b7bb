//! A dedicated CPU inference path for [`SdcNet`](super::SdcNet): each dilated convolution is a
//! sum over its `k x k` taps of GEMMs on shifted views of the input, with no im2col buffer.
//!
//! Activations are pixel-major (`[row][col][channel]`, as the final feature map). For a tap
//! `(ky, kx)` of a branch with dilation `d`, the input shifted by `(o + ky d) * width + o + kx d`
//! pixels is, read as a `(rows_out * width) x in_channels` matrix, exactly the tap's input for
//! every output pixel — plus `2m` garbage pixels per row (reads that wrap into the next row),
//! which are dropped when the block's output is compacted. The output is cut into chunks of
//! [`CHUNK`] pixels processed in parallel (rayon); per chunk, every branch and tap is one
//! `CHUNK x in_channels x branch_channels` GEMM (the `gemm` crate, single-threaded) accumulated
//! into the chunk's slice of the output, which stays in cache. Then bias + ELU + compaction.
//!
//! It reads the weights of a burn [`SdcNet`](super::SdcNet) and is tested against burn's forward.

use rayon::prelude::*;

use super::model::{to_vec, SdcNet, SdcNetConfig, ELU_ALPHA, NORM_EPS};
use crate::kernels::matmul::gemm_f32;

/// Extra zeroed pixels after every activation buffer, covering the wrap-around reads of the
/// last row (at most `2 * margin` pixels).
const TAIL_PIXELS: usize = 64;

/// Blocks whose `k * k * in_channels` is at most this use one gathered (im2col) GEMM per branch.
const IM2COL_MAX_K: usize = 256;

/// Output pixels per GEMM (one rayon task each). Measured on 2 cores at 620x375 (SDC, median
/// of single runs): 128 px 5.36 s, 256 px 5.24 s, 512 px 5.09 s, 1024 px 5.12 s, 4096 px 6.24 s.
pub const CHUNK: usize = 512;

#[derive(Debug, Clone)]
struct FastBlock {
    in_channels: usize,
    branch_channels: usize,
    kernel: usize,
    dilations: Vec<usize>,
    /// Per convolution (one if shared), per tap `ky * k + kx`, the `in_channels x
    /// branch_channels` matrix (row-major) of that tap.
    weights: Vec<Vec<Vec<f32>>>,
    /// The same per convolution stacked over taps: a `(k k in_channels) x branch_channels`
    /// matrix, row `(ky k + kx) in_channels + ci` (for the im2col path).
    stacked: Vec<Vec<f32>>,
    biases: Vec<Vec<f32>>,
    activation: bool,
}

impl FastBlock {
    fn margin(&self) -> usize {
        (self.kernel - 1) / 2 * self.dilations.iter().copied().max().unwrap_or(1)
    }

    fn out_channels(&self) -> usize {
        self.branch_channels * self.dilations.len()
    }
}

/// A pixel-major activation: `rows x width x channels`, plus a zero tail.
#[derive(Debug, Clone)]
pub struct Activation {
    pub channels: usize,
    pub rows: usize,
    pub width: usize,
    data: Vec<f32>,
}

impl Activation {
    /// Wraps `channels x rows x width` values (a zero tail is appended).
    pub fn new(channels: usize, rows: usize, width: usize, mut data: Vec<f32>) -> Self {
        assert_eq!(
            data.len(),
            channels * rows * width,
            "activation buffer size"
        );
        data.resize((rows * width + TAIL_PIXELS) * channels, 0.0);
        Self {
            channels,
            rows,
            width,
            data,
        }
    }

    /// Value of channel `c` at `(x, y)`.
    #[inline]
    pub fn get(&self, c: usize, x: usize, y: usize) -> f32 {
        self.data[(y * self.width + x) * self.channels + c]
    }

    /// The `channels` values of pixel `(x, y)`.
    #[inline]
    pub fn pixel(&self, x: usize, y: usize) -> &[f32] {
        let i = (y * self.width + x) * self.channels;
        &self.data[i..i + self.channels]
    }

    /// The values without the tail (`rows x width x channels`).
    pub fn into_vec(mut self) -> Vec<f32> {
        self.data.truncate(self.rows * self.width * self.channels);
        self.data
    }
}

/// The fast inference network (weights copied out of a burn [`SdcNet`]).
#[derive(Debug, Clone)]
pub struct FastSdc {
    blocks: Vec<FastBlock>,
}

impl FastSdc {
    /// Copies the weights of `net` (built from `config`).
    pub fn from_net(net: &SdcNet, config: &SdcNetConfig) -> Self {
        let blocks = net
            .blocks
            .iter()
            .zip(&config.blocks)
            .map(|(b, c)| FastBlock {
                in_channels: c.in_channels,
                branch_channels: c.branch_channels,
                kernel: c.kernel_size,
                dilations: c.dilations.clone(),
                weights: b
                    .convs
                    .iter()
                    .map(|conv| {
                        // burn's [cout][cin][ky][kx] -> per tap a [cin][cout] matrix.
                        let w = to_vec(conv.weight.val().flatten(0, 3));
                        let (co, ci, k) = (c.branch_channels, c.in_channels, c.kernel_size);
                        (0..k * k)
                            .map(|t| {
                                let mut m = vec![0f32; ci * co];
                                for o in 0..co {
                                    for i in 0..ci {
                                        m[i * co + o] = w[(o * ci + i) * k * k + t];
                                    }
                                }
                                m
                            })
                            .collect()
                    })
                    .collect(),
                stacked: Vec::new(),
                biases: b
                    .convs
                    .iter()
                    .map(|conv| match &conv.bias {
                        Some(bias) => to_vec(bias.val()),
                        None => vec![0.0; c.branch_channels],
                    })
                    .collect(),
                activation: c.activation,
            })
            .collect::<Vec<FastBlock>>();
        let blocks = blocks
            .into_iter()
            .map(|mut b| {
                b.stacked = b.weights.iter().map(|taps| taps.concat()).collect();
                b
            })
            .collect();
        Self { blocks }
    }

    /// Total margin lost on each side (`(rf - 1) / 2`).
    pub fn margin(&self) -> usize {
        self.blocks.iter().map(FastBlock::margin).sum()
    }

    /// Output channels.
    pub fn dim(&self) -> usize {
        self.blocks.last().map_or(0, FastBlock::out_channels)
    }

    /// Runs the network on a normalised `3 x rows x width` input; returns the
    /// `dim x (rows - 2M) x (width - 2M)` output, each pixel L2-normalised.
    pub fn forward(&self, input: Activation) -> Activation {
        let mut x = input;
        for b in &self.blocks {
            x = block_forward(b, &x);
        }
        normalize(&mut x);
        x
    }
}

fn block_forward(b: &FastBlock, x: &Activation) -> Activation {
    assert_eq!(x.channels, b.in_channels, "input channels");
    let m = b.margin();
    assert!(
        2 * m <= TAIL_PIXELS && x.rows > 2 * m && x.width > 2 * m,
        "input too small"
    );
    let k = b.kernel;
    let cin = b.in_channels;
    let cb = b.branch_channels;
    let cout = b.out_channels();
    let rows_out = x.rows - 2 * m;
    let width_out = x.width - 2 * m;
    // Wide output: rows_out rows of the *input* width; the last 2m pixels of each row are
    // garbage (wrap-around reads) and are dropped by the compaction below.
    let n = rows_out * x.width;
    let mut wide = vec![0f32; n * cout];
    wide.par_chunks_mut(CHUNK * cout)
        .enumerate()
        .for_each(|(chunk, dst)| {
            let p0 = chunk * CHUNK;
            let pixels = dst.len() / cout;
            if cin * k * k <= IM2COL_MAX_K {
                // Few input channels (the first block): one GEMM per branch on a gathered
                // `pixels x (k k cin)` matrix beats k*k GEMMs with an inner dimension of 3.
                let kk = k * k * cin;
                let mut cols = vec![0f32; pixels * kk];
                for (j, &d) in b.dilations.iter().enumerate() {
                    let o = m - (k - 1) / 2 * d;
                    for (p, row) in cols.chunks_exact_mut(kk).enumerate() {
                        for ky in 0..k {
                            for kx in 0..k {
                                let src = (p0 + p + (o + ky * d) * x.width + o + kx * d) * cin;
                                let t = (ky * k + kx) * cin;
                                row[t..t + cin].copy_from_slice(&x.data[src..src + cin]);
                            }
                        }
                    }
                    let w = &b.stacked[j.min(b.stacked.len() - 1)];
                    gemm_f32(pixels, cb, kk, dst, j * cb, cout, false, &cols, kk, w);
                }
                return;
            }
            for (j, &d) in b.dilations.iter().enumerate() {
                let taps = &b.weights[j.min(b.weights.len() - 1)];
                let o = m - (k - 1) / 2 * d;
                for ky in 0..k {
                    for kx in 0..k {
                        let shift = (o + ky * d) * x.width + o + kx * d;
                        let w = &taps[ky * k + kx];
                        let first = ky == 0 && kx == 0;
                        let a_start = (p0 + shift) * cin;
                        // In bounds: p0 + pixels <= n = rows_out * width and
                        // shift <= 2m * width + 2m, so the slice ends at or before
                        // (rows * width + 2m) * cin <= x.data.len() (the tail holds 2m pixels).
                        let a = &x.data[a_start..a_start + pixels * cin];
                        gemm_f32(pixels, cb, cin, dst, j * cb, cout, !first, a, cin, w);
                    }
                }
            }
        });
    // Bias, ELU, and compaction to the new width.
    let bias: Vec<f32> = (0..cout)
        .map(|c| b.biases[(c / cb).min(b.biases.len() - 1)][c % cb])
        .collect();
    let mut out = vec![0f32; (rows_out * width_out + TAIL_PIXELS) * cout];
    out[..rows_out * width_out * cout]
        .par_chunks_mut(width_out * cout)
        .zip(wide.par_chunks(x.width * cout))
        .for_each(|(dst, src)| {
            let alpha = ELU_ALPHA as f32;
            for (dp, sp) in dst.chunks_exact_mut(cout).zip(src.chunks_exact(cout)) {
                for ((o, &v), &bb) in dp.iter_mut().zip(sp).zip(&bias) {
                    let v = v + bb;
                    let neg = alpha * exp_m1_neg(v);
                    *o = if b.activation && v <= 0.0 { neg } else { v };
                }
            }
        });
    Activation {
        channels: cout,
        rows: rows_out,
        width: width_out,
        data: out,
    }
}

/// `exp(x) - 1` for ELU's negative branch, branch-free so the epilogue loop vectorises:
/// `x = n ln2 + r` with `|r| <= ln2 / 2`, `exp(r)` by its degree-6 Taylor polynomial (relative
/// error below 2e-7), `2^n` assembled in the exponent bits. Inputs are clamped to `[-87, 0]`.
#[inline(always)]
pub(super) fn exp_m1_neg(x: f32) -> f32 {
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    let x = x.clamp(-87.0, 0.0);
    // floor() and the integer exponent with float adds only (no libm call on baseline x86-64,
    // no saturating float-to-int cast, which LLVM scalarises): adding 1.5 * 2^23 rounds to an
    // integer held in the low mantissa bits (|v| <= 126 here).
    const MAGIC: f32 = 12_582_912.0;
    let v = x * std::f32::consts::LOG2_E + 0.5;
    let r = (v + MAGIC) - MAGIC;
    let n = if r > v { r - 1.0 } else { r };
    let ni = (n + MAGIC).to_bits() as i32 - MAGIC.to_bits() as i32;
    let r = x - n * LN2_HI - n * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    let scale = f32::from_bits(((ni + 127) as u32) << 23);
    p * scale - 1.0
}

pub(super) fn normalize(x: &mut Activation) {
    let c = x.channels;
    x.data[..x.rows * x.width * c]
        .par_chunks_mut(c * 1024)
        .for_each(|chunk| {
            for px in chunk.chunks_exact_mut(c) {
                let n = 1.0 / (px.iter().map(|v| v * v).sum::<f32>() + NORM_EPS).sqrt();
                for v in px {
                    *v *= n;
                }
            }
        });
}

#[cfg(test)]
mod tests {
    use super::exp_m1_neg;

    #[test]
    fn fast_exp_m1_matches_std() {
        let mut worst = 0f32;
        let mut x = -90.0f32;
        while x <= 0.0 {
            let (a, b) = (exp_m1_neg(x), x.exp_m1());
            worst = worst.max((a - b).abs());
            x += 0.001;
        }
        assert!(worst < 3e-7, "max abs error {worst}");
        assert_eq!(exp_m1_neg(0.0), 0.0);
    }
}
