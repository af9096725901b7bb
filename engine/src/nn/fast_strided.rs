//! A dedicated fp32 CPU forward for the strided baselines of Table 1 ([`super::strided`]), the
//! path [`super::StridedDense`] takes on the CPU device (burn's forward stays the reference and
//! the GPU path).
//!
//! Activations are pixel-major (`[row][col][channel]`). A convolution with stride `s` is, per
//! output row, one GEMM on gathered columns (`ow x (k k cin)`, for `k k cin` up to
//! [`IM2COL_MAX_K`]) or a sum over its `k x k` taps of `ow x cin x cout` GEMMs read straight
//! from the input with a row stride of `s cin` (no copy). Output rows are grouped into tasks of
//! about [`TASK_PIXELS`] pixels run in parallel (rayon), each GEMM single-threaded (the `gemm`
//! crate through [`gemm_f32`]). Zero padding is materialised once per padded layer. Batch norm
//! (evaluation: running statistics) is folded into the convolution's weights and bias. The
//! bias, the non-linearity, the 2x2 max pool (floor or ceiling mode, as the stream's) and the
//! surround stream's 2x2 average pool of its input follow burn's definitions; the stream ends
//! in a per-pixel L2 normalisation (norm clamped at 1e-12, as [`super::StridedStream`]).
//!
//! Tested against burn's forward for every preset, batch-norm statistics included.

use rayon::prelude::*;

use super::model::to_vec;
use super::strided::{Act, StridedStream};
use crate::kernels::matmul::gemm_f32;

/// Layers whose `k * k * cin` is at most this gather their columns into one GEMM per row.
pub const IM2COL_MAX_K: usize = 1024;

/// Output pixels per parallel task.
pub const TASK_PIXELS: usize = 1024;

/// A pixel-major map: `height x width x channels` values.
#[derive(Debug, Clone, PartialEq)]
pub struct Map {
    pub width: usize,
    pub height: usize,
    pub channels: usize,
    pub data: Vec<f32>,
}

impl Map {
    /// Wraps `height x width x channels` pixel-major values.
    pub fn new(width: usize, height: usize, channels: usize, data: Vec<f32>) -> Self {
        assert_eq!(data.len(), width * height * channels, "map buffer size");
        Self {
            width,
            height,
            channels,
            data,
        }
    }

    /// The map with `p` zero pixels on every side.
    fn zero_padded(&self, p: usize) -> Map {
        if p == 0 {
            return self.clone();
        }
        let (w, c) = (self.width + 2 * p, self.channels);
        let mut data = vec![0.0f32; w * (self.height + 2 * p) * c];
        let row = self.width * c;
        for (y, src) in self.data.chunks_exact(row).enumerate() {
            let at = ((y + p) * w + p) * c;
            data[at..at + row].copy_from_slice(src);
        }
        Map::new(w, self.height + 2 * p, c, data)
    }
}

#[derive(Debug, Clone)]
struct FastLayer {
    kernel: usize,
    stride: usize,
    padding: usize,
    cin: usize,
    cout: usize,
    /// `(k k cin) x cout`, row `(ky k + kx) cin + ci` (so tap `t`'s `cin x cout` matrix is the
    /// contiguous rows `t cin ..`), batch norm folded in.
    weights: Vec<f32>,
    bias: Vec<f32>,
    act: Act,
    pool: bool,
}

/// One stream of a strided network, its weights copied out of a burn [`StridedStream`].
#[derive(Debug, Clone)]
pub struct FastStream {
    layers: Vec<FastLayer>,
    half: bool,
    ceil: bool,
}

impl FastStream {
    /// Copies the weights of `stream`, folding each batch norm's running statistics into the
    /// convolution before it.
    pub fn from_stream(stream: &StridedStream) -> Self {
        let mut norms = stream.norms.iter();
        let mut cin = 3;
        let layers = stream
            .layers
            .iter()
            .zip(&stream.convs)
            .map(|(l, conv)| {
                let (k, cout) = (l.kernel, l.channels);
                // burn's [cout][cin][ky][kx] -> [(ky k + kx) cin + ci][cout].
                let w = to_vec(conv.weight.val().flatten(0, 3));
                let mut weights = vec![0.0f32; k * k * cin * cout];
                for o in 0..cout {
                    for i in 0..cin {
                        for t in 0..k * k {
                            weights[(t * cin + i) * cout + o] = w[(o * cin + i) * k * k + t];
                        }
                    }
                }
                let mut bias = match &conv.bias {
                    Some(b) => to_vec(b.val()),
                    None => vec![0.0; cout],
                };
                if l.batch_norm {
                    if let Some(n) = norms.next() {
                        let gamma = to_vec(n.gamma.val());
                        let beta = to_vec(n.beta.val());
                        let mean = to_vec(n.running_mean.value());
                        let var = to_vec(n.running_var.value());
                        let scale: Vec<f32> = gamma
                            .iter()
                            .zip(&var)
                            .map(|(g, v)| {
                                (f64::from(*g) / (f64::from(*v) + n.epsilon).sqrt()) as f32
                            })
                            .collect();
                        for row in weights.chunks_exact_mut(cout) {
                            row.iter_mut().zip(&scale).for_each(|(w, s)| *w *= s);
                        }
                        for o in 0..cout {
                            bias[o] = (bias[o] - mean[o]) * scale[o] + beta[o];
                        }
                    }
                }
                let layer = FastLayer {
                    kernel: k,
                    stride: l.stride,
                    padding: l.padding,
                    cin,
                    cout,
                    weights,
                    bias,
                    act: l.act,
                    pool: l.pool,
                };
                cin = cout;
                layer
            })
            .collect();
        Self {
            layers,
            half: stream.half,
            ceil: stream.ceil,
        }
    }

    /// The stream on a normalised 3-channel input: its map, unit length at every pixel. An
    /// empty map (zero width or height) where the input is smaller than the stream's window.
    pub fn forward(&self, input: &Map) -> Map {
        let mut x = if self.half {
            avg_pool_2x2(input)
        } else {
            input.clone()
        };
        for l in &self.layers {
            x = conv(l, &x);
            if l.pool {
                x = max_pool_2x2(&x, self.ceil);
            }
        }
        normalize(&mut x);
        x
    }
}

/// One convolution with its bias and non-linearity.
fn conv(l: &FastLayer, x: &Map) -> Map {
    assert_eq!(x.channels, l.cin, "input channels");
    let x = x.zero_padded(l.padding);
    let (k, s, cin, cout) = (l.kernel, l.stride, l.cin, l.cout);
    if x.width < k || x.height < k {
        return Map::new(0, 0, cout, Vec::new());
    }
    let (ow, oh) = ((x.width - k) / s + 1, (x.height - k) / s + 1);
    let kk = k * k * cin;
    let mut out = vec![0.0f32; ow * oh * cout];
    let rows_per_task = TASK_PIXELS.div_ceil(ow).max(1);
    out.par_chunks_mut(rows_per_task * ow * cout)
        .enumerate()
        .for_each(|(task, dst)| {
            let mut cols = if kk <= IM2COL_MAX_K {
                vec![0.0f32; ow * kk]
            } else {
                Vec::new()
            };
            for (r, dst) in dst.chunks_exact_mut(ow * cout).enumerate() {
                let oy = task * rows_per_task + r;
                if kk <= IM2COL_MAX_K {
                    for (ox, col) in cols.chunks_exact_mut(kk).enumerate() {
                        for ky in 0..k {
                            let at = ((oy * s + ky) * x.width + ox * s) * cin;
                            col[ky * k * cin..(ky + 1) * k * cin]
                                .copy_from_slice(&x.data[at..at + k * cin]);
                        }
                    }
                    gemm_f32(ow, cout, kk, dst, 0, cout, false, &cols, kk, &l.weights);
                } else {
                    for t in 0..k * k {
                        let (ky, kx) = (t / k, t % k);
                        let at = ((oy * s + ky) * x.width + kx) * cin;
                        let b = &l.weights[t * cin * cout..(t + 1) * cin * cout];
                        gemm_f32(
                            ow,
                            cout,
                            cin,
                            dst,
                            0,
                            cout,
                            t > 0,
                            &x.data[at..],
                            s * cin,
                            b,
                        );
                    }
                }
                for px in dst.chunks_exact_mut(cout) {
                    for (v, b) in px.iter_mut().zip(&l.bias) {
                        *v = activate(l.act, *v + b);
                    }
                }
            }
        });
    Map::new(ow, oh, cout, out)
}

#[inline]
fn activate(act: Act, v: f32) -> f32 {
    match act {
        Act::Linear => v,
        Act::Relu => v.max(0.0),
        Act::Leaky => {
            if v >= 0.0 {
                v
            } else {
                0.1 * v
            }
        }
        Act::Tanh => v.tanh(),
    }
}

/// 2x2 max pool of stride 2; in ceiling mode a last, partial window (its valid values only).
fn max_pool_2x2(x: &Map, ceil: bool) -> Map {
    let out_side = |n: usize| if ceil { n.div_ceil(2) } else { n / 2 };
    let (ow, oh, c) = (out_side(x.width), out_side(x.height), x.channels);
    let mut out = vec![f32::NEG_INFINITY; ow * oh * c];
    out.par_chunks_mut((ow * c).max(1))
        .enumerate()
        .for_each(|(oy, dst)| {
            for dy in 0..2 {
                let y = 2 * oy + dy;
                if y >= x.height {
                    continue;
                }
                for (ox, px) in dst.chunks_exact_mut(c).enumerate() {
                    for dx in 0..2 {
                        let xx = 2 * ox + dx;
                        if xx >= x.width {
                            continue;
                        }
                        let src = &x.data[(y * x.width + xx) * c..][..c];
                        px.iter_mut().zip(src).for_each(|(o, v)| *o = o.max(*v));
                    }
                }
            }
        });
    Map::new(ow, oh, c, out)
}

/// 2x2 average pool of stride 2 (floor mode).
fn avg_pool_2x2(x: &Map) -> Map {
    let (ow, oh, c) = (x.width / 2, x.height / 2, x.channels);
    let mut out = vec![0.0f32; ow * oh * c];
    for oy in 0..oh {
        for ox in 0..ow {
            let dst = &mut out[(oy * ow + ox) * c..][..c];
            for (dy, dx) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
                let src = &x.data[((2 * oy + dy) * x.width + 2 * ox + dx) * c..][..c];
                dst.iter_mut().zip(src).for_each(|(o, v)| *o += 0.25 * v);
            }
        }
    }
    Map::new(ow, oh, c, out)
}

/// Every pixel scaled to unit length (norm clamped at 1e-12).
fn normalize(x: &mut Map) {
    let c = x.channels.max(1);
    x.data.par_chunks_mut(c * 1024).for_each(|chunk| {
        for px in chunk.chunks_exact_mut(c) {
            let n = px.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-12);
            px.iter_mut().for_each(|v| *v /= n);
        }
    });
}

#[cfg(test)]
mod tests {
    use burn::module::{Param, RunningState};
    use burn::tensor::{Distribution, Tensor, TensorData};

    use super::*;
    use crate::nn::strided::StridedNetConfig;

    fn random_input(w: usize, h: usize, seed: u64) -> Vec<f32> {
        let mut rng = crate::imgproc::Rng::new(seed);
        (0..3 * w * h)
            .map(|_| rng.uniform() as f32 * 2.0 - 1.0)
            .collect()
    }

    /// burn's forward of `stream` on a `3 x h x w` planar input, pixel-major.
    fn burn_forward(stream: &StridedStream, planar: &[f32], w: usize, h: usize) -> Map {
        let device = crate::nn::default_device();
        let x = Tensor::<4>::from_data(TensorData::new(planar.to_vec(), [1, 3, h, w]), &device);
        let y = stream.forward(x).permute([0, 2, 3, 1]);
        let [_, mh, mw, c] = y.dims();
        let v = y
            .into_data()
            .convert::<f32>()
            .try_to_vec::<f32>()
            .expect("f32");
        Map::new(mw, mh, c, v)
    }

    fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }

    fn pixel_major(planar: &[f32], w: usize, h: usize) -> Map {
        let mut data = vec![0.0f32; 3 * w * h];
        for c in 0..3 {
            for i in 0..w * h {
                data[i * 3 + c] = planar[c * w * h + i];
            }
        }
        Map::new(w, h, 3, data)
    }

    #[test]
    fn every_preset_matches_burns_forward_batch_norm_statistics_included() {
        let device = crate::nn::default_device();
        for (i, name) in ["l2net", "patchbatch", "2stream", "ffcnn"]
            .iter()
            .enumerate()
        {
            let config = StridedNetConfig::preset(name).expect(name);
            let mut net = config.init_seeded(&device, 11 + i as u64);
            // Non-trivial batch-norm statistics, so the folding is tested.
            for s in &mut net.streams {
                for n in &mut s.norms {
                    let [c] = n.gamma.val().dims();
                    let r = |lo: f64, hi: f64| {
                        Tensor::<1>::random([c], Distribution::Uniform(lo, hi), &device)
                    };
                    n.gamma = Param::from_tensor(r(0.5, 1.5));
                    n.beta = Param::from_tensor(r(-0.3, 0.3));
                    n.running_mean = RunningState::new(r(-0.2, 0.2));
                    n.running_var = RunningState::new(r(0.5, 2.0));
                }
            }
            // Odd sizes, so floor and ceiling pools differ at the last row and column.
            let (w, h) = (83, 71);
            let planar = random_input(w, h, 5 + i as u64);
            let input = pixel_major(&planar, w, h);
            for stream in &net.streams {
                let want = burn_forward(stream, &planar, w, h);
                let got = FastStream::from_stream(stream).forward(&input);
                assert_eq!(
                    (got.width, got.height, got.channels),
                    (want.width, want.height, want.channels),
                    "{name}: map size"
                );
                let d = max_abs_diff(&got.data, &want.data);
                assert!(
                    d < 1e-4,
                    "{name} (surround: {}): max |diff| {d}",
                    stream.half
                );
            }
        }
    }

    #[test]
    fn an_input_smaller_than_the_window_gives_an_empty_map() {
        let device = crate::nn::default_device();
        let net = StridedNetConfig::preset("ffcnn")
            .expect("ffcnn")
            .init_seeded(&device, 3);
        let input = pixel_major(&random_input(20, 20, 1), 20, 20);
        let out = FastStream::from_stream(&net.streams[0]).forward(&input);
        assert_eq!(out.width * out.height, 0);
    }
}
