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

/// 3×3 median of the finite values around each finite pixel (NaN stays NaN).
pub(crate) fn median3(img: &crate::image::Image<f32>) -> crate::image::Image<f32> {
    let (w, h) = img.size();
    crate::image::Image::from_fn(w, h, 1, |x, y, _| {
        let c = img.get(x, y, 0);
        if !c.is_finite() {
            return c;
        }
        let mut v: Vec<f32> = Vec::with_capacity(9);
        for dy in -1isize..=1 {
            for dx in -1isize..=1 {
                let (xx, yy) = (x as isize + dx, y as isize + dy);
                if xx >= 0 && yy >= 0 && (xx as usize) < w && (yy as usize) < h {
                    let s = img.get(xx as usize, yy as usize, 0);
                    if s.is_finite() {
                        v.push(s);
                    }
                }
            }
        }
        v.sort_by(f32::total_cmp);
        v[v.len() / 2]
    })
    .expect("same size")
}
