//! Matchers: they take two [`FeatureMap`](crate::descriptor::FeatureMap)s (stereo) or two
//! feature pyramids (flow) and return a disparity map, matches or a flow field with NaN where
//! they give no estimate.

pub mod cpm;
pub mod elas;
pub mod flow;
pub mod flowfields;
pub mod interp;
pub(crate) mod patchmatch;
pub mod sgm;
pub mod wta;

use thiserror::Error;

pub use cpm::{cpm, CpmConfig, CpmOutput};
pub use elas::{elas_stereo, ElasConfig, ElasOutput};
pub use flow::{FeaturePyramid, FlowCost, FlowMatch};
pub use flowfields::{flowfields, FlowFieldsConfig, FlowFieldsOutput};
pub use interp::{epic_interpolate, gradient_edges, EpicConfig};
pub use sgm::{sgm_stereo, CostMapping, SgmConfig};
pub use wta::{wta_stereo, WtaConfig};

/// Errors from matchers.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum MatchError {
    #[error("feature maps differ: {0}")]
    Incompatible(String),
    #[error("invalid parameter {name}: {message}")]
    InvalidParameter { name: &'static str, message: String },
}

/// 3×3 median of the finite values around each finite pixel (NaN stays NaN); rows in
/// parallel, no allocation per pixel.
pub(crate) fn median3(img: &crate::image::Image<f32>) -> crate::image::Image<f32> {
    use rayon::prelude::*;
    let (w, h) = img.size();
    let src = img.as_slice();
    let mut out = vec![f32::NAN; w * h];
    out.par_chunks_mut(w.max(1))
        .enumerate()
        .for_each(|(y, row)| {
            for (x, o) in row.iter_mut().enumerate() {
                let c = src[y * w + x];
                if !c.is_finite() {
                    *o = c;
                    continue;
                }
                let mut v = [0f32; 9];
                let mut n = 0;
                for yy in y.saturating_sub(1)..(y + 2).min(h) {
                    for xx in x.saturating_sub(1)..(x + 2).min(w) {
                        let s = src[yy * w + xx];
                        if s.is_finite() {
                            v[n] = s;
                            n += 1;
                        }
                    }
                }
                let v = &mut v[..n];
                v.sort_unstable_by(f32::total_cmp);
                *o = v[n / 2];
            }
        });
    crate::image::Image::from_vec(w, h, 1, out).expect("same size")
}

/// Removes connected segments smaller than `size` pixels (NaN where they were). Segments join
/// 4-neighbours with finite values whose Euclidean distance over the channels is at most `sim`
/// (disparities: `|d - d'|`; flow: the vector difference). ELAS' speckle filter and
/// FlowFields' small-region outlier removal.
pub fn remove_speckles(img: &mut crate::image::Image<f32>, sim: f32, size: usize) {
    let (w, h, c) = (img.width(), img.height(), img.channels());
    let px = |data: &[f32], i: usize| -> [f32; 4] {
        let mut v = [0f32; 4];
        for (k, o) in v.iter_mut().enumerate().take(c.min(4)) {
            *o = data[i * c + k];
        }
        v
    };
    let finite = |data: &[f32], i: usize| data[i * c..(i + 1) * c].iter().all(|v| v.is_finite());
    let mut label = vec![usize::MAX; w * h];
    let mut stack = Vec::new();
    let mut members = Vec::new();
    for start in 0..w * h {
        if label[start] != usize::MAX || !finite(img.as_slice(), start) {
            continue;
        }
        label[start] = start;
        stack.push(start);
        members.clear();
        while let Some(i) = stack.pop() {
            members.push(i);
            let (x, y) = (i % w, i / w);
            let data = img.as_slice();
            let d = px(data, i);
            let mut visit = |j: usize| {
                if label[j] == usize::MAX && finite(data, j) {
                    let e = px(data, j);
                    let dist2: f32 = d.iter().zip(&e).map(|(a, b)| (a - b) * (a - b)).sum();
                    if dist2.sqrt() <= sim {
                        label[j] = start;
                        stack.push(j);
                    }
                }
            };
            if x > 0 {
                visit(i - 1);
            }
            if x + 1 < w {
                visit(i + 1);
            }
            if y > 0 {
                visit(i - w);
            }
            if y + 1 < h {
                visit(i + w);
            }
        }
        if members.len() < size {
            let data = img.as_mut_slice();
            for &i in &members {
                data[i * c..(i + 1) * c]
                    .iter_mut()
                    .for_each(|v| *v = f32::NAN);
            }
        }
    }
}
