//! A dedicated CPU inference path for [`SdcNet`](super::SdcNet): each dilated convolution is a
//! sum over its `k x k` taps of one GEMM on a shifted view of the input, with no im2col buffer.
//!
//! Activations are channel-major (`[c][row][col]`) with a row stride equal to the current valid
//! width. For a tap `(ky, kx)` of a branch with dilation `d`, the input shifted by
//! `(o + ky d) * stride + o + kx d` is, read as a `channels x (rows_out * stride)` matrix, exactly
//! the tap's input for every output pixel — plus `2m` garbage columns per row (reads that wrap
//! into the next row), which are dropped when the block's output is compacted. So one block is
//! `branches * k * k` GEMMs of `branch_channels x in_channels x rows_out * stride`, run by the
//! `gemm` crate (multithreaded with rayon), followed by bias + ELU + compaction.
//!
//! It reads the weights of a burn [`SdcNet`](super::SdcNet) and is tested against burn's forward.

use rayon::prelude::*;

use super::model::{SdcNet, SdcNetConfig, ELU_ALPHA, NORM_EPS};

/// Extra zeroed values after every activation buffer, covering the wrap-around reads of the
/// last row (at most `2 * margin` values; margins here are at most 16).
const TAIL: usize = 256;

#[derive(Debug, Clone)]
struct FastBlock {
    in_channels: usize,
    branch_channels: usize,
    kernel: usize,
    dilations: Vec<usize>,
    /// One `[branch_channels][in_channels][k][k]` weight tensor per convolution (one if shared).
    weights: Vec<Vec<f32>>,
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

/// A channel-major activation: `channels x rows x width`, row stride `width`, plus a zero tail.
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
        data.resize(channels * rows * width + TAIL, 0.0);
        Self {
            channels,
            rows,
            width,
            data,
        }
    }

    /// Value of channel `c` at `(x, y)`.
    pub fn get(&self, c: usize, x: usize, y: usize) -> f32 {
        self.data[(c * self.rows + y) * self.width + x]
    }
}

/// The fast inference network (weights copied out of a burn [`SdcNet`]).
#[derive(Debug, Clone)]
pub struct FastSdc {
    blocks: Vec<FastBlock>,
}

fn to_vec(t: burn::tensor::Tensor<1>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .expect("f32 tensor data")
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
                    .map(|conv| to_vec(conv.weight.val().flatten(0, 3)))
                    .collect(),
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
        2 * m <= TAIL && x.rows > 2 * m && x.width > 2 * m,
        "input too small"
    );
    let k = b.kernel;
    let rows_out = x.rows - 2 * m;
    let width_out = x.width - 2 * m;
    // Wide output: rows_out rows of the *input* stride; the last 2m columns of each row are
    // garbage (wrap-around reads) and are dropped by the compaction below.
    let n = rows_out * x.width;
    let cb = b.branch_channels;
    let mut wide = vec![0f32; b.out_channels() * n];
    let rhs_rs = (x.rows * x.width) as isize;
    for (j, &d) in b.dilations.iter().enumerate() {
        let w = &b.weights[j.min(b.weights.len() - 1)];
        let o = m - (k - 1) / 2 * d;
        let dst = &mut wide[j * cb * n..(j + 1) * cb * n];
        for ky in 0..k {
            for kx in 0..k {
                let shift = (o + ky * d) * x.width + o + kx * d;
                let first = ky == 0 && kx == 0;
                // Bounds: the largest rhs index read is
                // (cin - 1) * rows * width + shift + n - 1
                //   <= cin * rows * width + 2m - 1 < x.data.len() (2m <= TAIL),
                // the largest lhs index (cb - 1) * cin * k * k + (cin - 1) * k * k + ky * k + kx
                //   < w.len() = cb * cin * k * k, and dst is exactly cb x n.
                debug_assert!((b.in_channels - 1) * x.rows * x.width + shift + n <= x.data.len());
                debug_assert_eq!(w.len(), cb * b.in_channels * k * k);
                #[allow(unsafe_code)] // gemm's API is raw pointers; bounds are checked above.
                // SAFETY: every index gemm touches is in bounds (see the comment above); dst
                // does not alias lhs or rhs.
                unsafe {
                    gemm::gemm(
                        cb,
                        n,
                        b.in_channels,
                        dst.as_mut_ptr(),
                        1,
                        n as isize,
                        !first,
                        w.as_ptr().add(ky * k + kx),
                        (k * k) as isize,
                        (b.in_channels * k * k) as isize,
                        x.data.as_ptr().add(shift),
                        1,
                        rhs_rs,
                        1.0,
                        1.0,
                        false,
                        false,
                        false,
                        gemm::Parallelism::Rayon(0),
                    );
                }
            }
        }
    }
    // Bias, ELU, and compaction to the new stride.
    let plane = rows_out * width_out;
    let mut out = vec![0f32; b.out_channels() * plane + TAIL];
    out[..b.out_channels() * plane]
        .par_chunks_mut(plane)
        .enumerate()
        .for_each(|(c, dst)| {
            let (j, cj) = (c / cb, c % cb);
            let bias = b.biases[j.min(b.biases.len() - 1)][cj];
            let src = &wide[c * n..(c + 1) * n];
            for (dr, sr) in dst
                .chunks_exact_mut(width_out)
                .zip(src.chunks_exact(x.width))
            {
                for (o, &v) in dr.iter_mut().zip(sr) {
                    let v = v + bias;
                    *o = if b.activation && v <= 0.0 {
                        (ELU_ALPHA as f32) * v.exp_m1()
                    } else {
                        v
                    };
                }
            }
        });
    Activation {
        channels: b.out_channels(),
        rows: rows_out,
        width: width_out,
        data: out,
    }
}

fn normalize(x: &mut Activation) {
    let plane = x.rows * x.width;
    let mut norm = vec![NORM_EPS; plane];
    for c in 0..x.channels {
        for (n, v) in norm.iter_mut().zip(&x.data[c * plane..(c + 1) * plane]) {
            *n += v * v;
        }
    }
    for n in &mut norm {
        *n = 1.0 / n.sqrt();
    }
    x.data[..x.channels * plane]
        .par_chunks_mut(plane)
        .for_each(|ch| {
            for (v, n) in ch.iter_mut().zip(&norm) {
                *v *= n;
            }
        });
}
