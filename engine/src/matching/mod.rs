//! Matchers: they take two [`FeatureMap`](crate::descriptor::FeatureMap)s (stereo) or two
//! feature pyramids (flow) and return a disparity map, matches or a flow field with NaN where
//! they give no estimate.

pub mod cpm;
pub mod ego_motion;
pub mod elas;
pub mod flow;
pub mod flowfields;
pub mod interp;
pub(crate) mod patchmatch;
pub mod sff;
pub mod sgm;
pub mod wta;

use thiserror::Error;

use crate::descriptor::{FeatureMap, Features};

pub use cpm::{cpm, CpmConfig, CpmOutput};
pub use elas::{elas_stereo, elas_stereo_textured, ElasConfig, ElasOutput};
pub use flow::{FeaturePyramid, FlowCost, FlowMatch};
pub use flowfields::{flowfields, FlowFieldsConfig, FlowFieldsOutput};
pub use interp::{epic_interpolate, gradient_edges, EpicConfig};
pub use sgm::{
    auto_cost_scale, cost_sample, sgm_stereo, sgm_stereo_planned, CostMapping, CostStorage,
    SgmConfig, SgmPlan,
};
pub use wta::{wta_stereo, WtaConfig};

/// Errors from matchers.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum MatchError {
    /// The two feature maps are not of the same image size.
    #[error("feature maps differ in size: {first_width}x{first_height} and {second_width}x{second_height}")]
    SizeMismatch {
        first_width: usize,
        first_height: usize,
        second_width: usize,
        second_height: usize,
    },
    /// The two feature maps are not of the same descriptor (kind, dimension or distance).
    #[error("feature maps are of different descriptors: {first} and {second}")]
    KindMismatch { first: String, second: String },
    #[error("feature maps differ: {0}")]
    Incompatible(String),
    #[error("invalid parameter {name}: {message}")]
    InvalidParameter { name: &'static str, message: String },
}

impl FeatureMap {
    /// The descriptor in a few words: `float 128-d (L2)`, `binary 31-bit (Hamming)`.
    pub fn kind_text(&self) -> String {
        match &self.features {
            Features::Float(i) => format!("float {}-d ({:?})", i.channels(), self.distance),
            Features::Binary { bits, .. } => format!("binary {bits}-bit ({:?})", self.distance),
        }
    }

    /// Whether `other` is of the same descriptor: float or binary, dimension, distance (the
    /// check of matchers whose two maps may differ in size, e.g. pyramid levels).
    pub fn check_same_kind(&self, other: &FeatureMap) -> Result<(), MatchError> {
        let same = match (&self.features, &other.features) {
            (Features::Float(a), Features::Float(b)) => a.channels() == b.channels(),
            (Features::Binary { words: a, bits: x }, Features::Binary { words: b, bits: y }) => {
                a.channels() == b.channels() && x == y
            }
            _ => false,
        };
        if !same || self.distance != other.distance {
            return Err(MatchError::KindMismatch {
                first: self.kind_text(),
                second: other.kind_text(),
            });
        }
        Ok(())
    }

    /// The first check of every matcher: the same image size and the same descriptor.
    pub fn check_compatible(&self, other: &FeatureMap) -> Result<(), MatchError> {
        if (self.width(), self.height()) != (other.width(), other.height()) {
            return Err(MatchError::SizeMismatch {
                first_width: self.width(),
                first_height: self.height(),
                second_width: other.width(),
                second_height: other.height(),
            });
        }
        self.check_same_kind(other)
    }
}

/// Paeth's 19 compare-exchanges that leave the median of 9 values at index 4 (Devillard's
/// `opt_med9`).
#[rustfmt::skip]
const MEDIAN9_PAIRS: [(usize, usize); 19] = [
    (1, 2), (4, 5), (7, 8), (0, 1), (3, 4), (6, 7), (1, 2), (4, 5), (7, 8), (0, 3),
    (5, 8), (4, 7), (3, 6), (1, 4), (2, 5), (4, 7), (4, 2), (6, 4), (4, 2),
];

/// The median of 9 finite values by Paeth's 19 compare-exchanges (as in Devillard's `opt_med9`):
/// no branches, no sort. Ties and ±0 aside, the value a full sort puts in the middle.
#[inline]
fn median9(mut p: [f32; 9]) -> f32 {
    for (a, b) in MEDIAN9_PAIRS {
        let (lo, hi) = (p[a].min(p[b]), p[a].max(p[b]));
        p[a] = lo;
        p[b] = hi;
    }
    p[4]
}

/// 3×3 median of the finite values around each finite pixel (NaN stays NaN); rows in
/// parallel, no allocation per pixel, interior pixels 16 at a time.
pub(crate) fn median3(img: &crate::image::Image<f32>) -> crate::image::Image<f32> {
    use rayon::prelude::*;
    let (w, h) = img.size();
    let src = img.as_slice();
    let mut out = vec![f32::NAN; w * h];
    out.par_chunks_mut(w.max(1))
        .enumerate()
        .for_each(|(y, row)| median_row(src, w, h, y, row));
    crate::image::Image::from_vec(w, h, 1, out).expect("same size")
}

/// Pixels per block of [`median_row`]'s vectorised path.
const MEDIAN_LANES: usize = 16;

crate::kernels::simd::multiversion! {
    /// Row `y` of [`median3`], compiled for the widest SIMD the CPU has.
    fn median_row, median_row_at(src: &[f32], w: usize, h: usize, y: usize, row: &mut [f32]) {
        let mut x = 0;
        if y > 0 && y + 1 < h {
            row[0] = median_at(src, w, h, 0, y);
            x = 1;
            // Blocks of interior pixels whose 3×3 windows are all finite: Paeth's network on 16
            // pixels at once (lane l = pixel x + l).
            while x + MEDIAN_LANES < w {
                let mut p = [[0f32; MEDIAN_LANES]; 9];
                for (k, lanes) in p.iter_mut().enumerate() {
                    let start = (y + k / 3 - 1) * w + x + k % 3 - 1;
                    lanes.copy_from_slice(&src[start..start + MEDIAN_LANES]);
                }
                let mut finite = true;
                for lanes in &p {
                    for v in lanes {
                        finite &= v.is_finite();
                    }
                }
                if finite {
                    for (a, b) in MEDIAN9_PAIRS {
                        let (mut lo, mut hi) = ([0f32; MEDIAN_LANES], [0f32; MEDIAN_LANES]);
                        for (((l, h), &u), &v) in lo.iter_mut().zip(&mut hi).zip(&p[a]).zip(&p[b]) {
                            (*l, *h) = (u.min(v), u.max(v));
                        }
                        (p[a], p[b]) = (lo, hi);
                    }
                    row[x..x + MEDIAN_LANES].copy_from_slice(&p[4]);
                } else {
                    for (k, o) in row[x..x + MEDIAN_LANES].iter_mut().enumerate() {
                        *o = median_at(src, w, h, x + k, y);
                    }
                }
                x += MEDIAN_LANES;
            }
        }
        for (xx, o) in row.iter_mut().enumerate().skip(x) {
            *o = median_at(src, w, h, xx, y);
        }
    }
}

/// The 3×3 median at one pixel: NaN where the pixel is not finite, else the median of the
/// finite values of its window (the upper one of an even count).
fn median_at(src: &[f32], w: usize, h: usize, x: usize, y: usize) -> f32 {
    let c = src[y * w + x];
    if !c.is_finite() {
        return c;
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
    if n == 9 {
        median9(v)
    } else {
        let v = &mut v[..n];
        v.sort_unstable_by(f32::total_cmp);
        v[n / 2]
    }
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

#[cfg(test)]
mod tests {
    use super::median9;

    #[test]
    fn every_matcher_refuses_mismatched_maps_with_a_typed_error(
    ) -> Result<(), Box<dyn std::error::Error>> {
        use super::*;
        use crate::descriptor::{Census, Descriptor, SobelElas};
        let tex = |w: usize, h: usize| {
            crate::image::Image::from_fn(w, h, 1, |x, y, _| crate::imgproc::noise(x, y, 0))
        };
        let (a, b) = (tex(40, 30)?, tex(44, 30)?);
        let census = Census::default().describe(&a)?;
        let census_wide = Census::default().describe(&b)?;
        let sobel = SobelElas.describe(&a)?;
        type Run = fn(&FeatureMap, &FeatureMap) -> Result<(), MatchError>;
        let runs: [(&str, Run); 3] = [
            ("wta", |l, r| {
                wta_stereo(l, r, &WtaConfig::default().with_max_disp(8)).map(|_| ())
            }),
            ("sgm", |l, r| {
                let c = SgmConfig {
                    max_disp: 8,
                    ..SgmConfig::default()
                };
                sgm_stereo(l, r, &c).map(|_| ())
            }),
            ("elas", |l, r| {
                let c = ElasConfig {
                    disp_max: 8,
                    ..ElasConfig::middlebury()
                };
                elas_stereo(l, r, &c).map(|_| ())
            }),
        ];
        for (name, run) in runs {
            assert!(
                matches!(run(&census, &sobel), Err(MatchError::KindMismatch { .. })),
                "{name}: census vs sobel"
            );
            let e = run(&census, &census_wide).expect_err("sizes differ");
            assert!(matches!(e, MatchError::SizeMismatch { .. }), "{name}: {e}");
            assert_eq!(
                e.to_string(),
                "feature maps differ in size: 40x30 and 44x30",
                "{name}"
            );
        }
        let e = census.check_same_kind(&sobel).expect_err("kinds differ");
        assert_eq!(
            e.to_string(),
            "feature maps are of different descriptors: binary 31-bit (Hamming) and float 16-d (L1)"
        );
        assert!(census.check_compatible(&census).is_ok());
        Ok(())
    }

    #[test]
    fn median_of_nine_equals_the_middle_of_a_sort() {
        // Every permutation of 9 distinct values (Heap's algorithm), then random values with ties.
        let mut a = [0f32, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0];
        let mut c = [0usize; 9];
        let mut count = 1;
        assert_eq!(median9(a), 4.0);
        let mut i = 0;
        while i < 9 {
            if c[i] < i {
                a.swap(if i % 2 == 0 { 0 } else { c[i] }, i);
                assert_eq!(median9(a), 4.0, "{a:?}");
                count += 1;
                c[i] += 1;
                i = 0;
            } else {
                c[i] = 0;
                i += 1;
            }
        }
        assert_eq!(count, 362_880);
        let mut r = crate::imgproc::Rng::new(5);
        for _ in 0..10_000 {
            let mut v = [0f32; 9];
            for x in &mut v {
                *x = r.below(5) as f32 * 0.5;
            }
            let mut s = v;
            s.sort_by(f32::total_cmp);
            assert_eq!(median9(v), s[4], "{v:?}");
        }
    }

    #[test]
    fn median_filter_matches_a_sort_of_each_window() -> Result<(), Box<dyn std::error::Error>> {
        // Finite blocks (the vectorised path), a lone NaN in one, and a NaN-speckled part.
        let (w, h) = (53, 9);
        let mut r = crate::imgproc::Rng::new(8);
        let img = crate::image::Image::from_fn(w, h, 1, |x, y, _| {
            if (x > 35 && r.below(4) == 0) || (x, y) == (5, 3) {
                f32::NAN
            } else {
                r.below(7) as f32 * 0.25
            }
        })?;
        let src = img.as_slice();
        for level in crate::kernels::simd::Level::ALL {
            for y in 0..h {
                let mut row = vec![0f32; w];
                super::median_row_at(level, src, w, h, y, &mut row);
                for (x, &g) in row.iter().enumerate() {
                    let c = img.get(x, y, 0);
                    let mut v: Vec<f32> = (y.saturating_sub(1)..(y + 2).min(h))
                        .flat_map(|yy| {
                            (x.saturating_sub(1)..(x + 2).min(w)).map(move |xx| (xx, yy))
                        })
                        .map(|(xx, yy)| img.get(xx, yy, 0))
                        .filter(|s| s.is_finite())
                        .collect();
                    v.sort_by(f32::total_cmp);
                    let want = if c.is_finite() { v[v.len() / 2] } else { c };
                    assert!(
                        g.to_bits() == want.to_bits(),
                        "({x}, {y}) {level:?}: {g} vs {want}"
                    );
                }
            }
        }
        let whole = super::median3(&img);
        let mut row = vec![0f32; w];
        super::median_row_at(
            crate::kernels::simd::Level::Baseline,
            src,
            w,
            h,
            4,
            &mut row,
        );
        let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&whole.as_slice()[4 * w..5 * w]), bits(&row));
        Ok(())
    }
}
