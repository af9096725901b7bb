//! Error metrics for disparity and flow estimates against ground truth.
//!
//! The error of a pixel is `|d_est - d_gt|` (stereo) or the Euclidean distance of the flow
//! vectors (flow). Over the GT pixels of a region:
//! * `epe`: mean error over GT pixels **that have an estimate**;
//! * `bad`: % of those with error above the threshold (default 3 px);
//! * `kitti_outliers`: % of those with error > 3 px **and** > 5 % of the GT magnitude (KITTI);
//! * `bad_all`: the same outlier rate counting GT pixels **without** an estimate as outliers —
//!   the fair number for comparing sparse and dense methods;
//! * `density`: % of GT pixels that have an estimate.
//!
//! An estimate is missing where it is non-finite (NaN).

use crate::image::{Image, ImageError, Mask};

/// Default outlier threshold in pixels.
pub const DEFAULT_THRESHOLD_PX: f32 = 3.0;

/// Metrics over one region. Ratios are percentages.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ErrorMetrics {
    /// Mean end-point error over GT pixels with an estimate; `None` when there is none.
    pub epe: Option<f64>,
    /// % of estimated GT pixels with error > `threshold`.
    pub bad: Option<f64>,
    /// % of GT pixels that are outliers or have no estimate.
    pub bad_all: f64,
    /// % of estimated GT pixels with error > 3 px and > 5 % of the GT magnitude.
    pub kitti_outliers: Option<f64>,
    /// % of GT pixels with an estimate.
    pub density: f64,
    /// GT pixels with an estimate.
    pub evaluated_pixels: usize,
    /// GT pixels in the region.
    pub gt_pixels: usize,
    /// Outlier threshold used for `bad` / `bad_all`, in pixels.
    pub threshold: f32,
}

/// Metrics for all GT pixels and, where an occlusion mask exists, the non-occluded and occluded
/// ones.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RegionMetrics {
    pub all: Option<ErrorMetrics>,
    pub noc: Option<ErrorMetrics>,
    pub occ: Option<ErrorMetrics>,
}

#[derive(Debug, Default, Clone, Copy)]
struct Acc {
    gt: usize,
    est: usize,
    sum: f64,
    bad: usize,
    kitti: usize,
}

impl Acc {
    fn finish(self, threshold: f32) -> Option<ErrorMetrics> {
        if self.gt == 0 {
            return None;
        }
        let pct = |n: usize, d: usize| 100.0 * n as f64 / d as f64;
        let has_est = self.est > 0;
        Some(ErrorMetrics {
            epe: has_est.then(|| self.sum / self.est as f64),
            bad: has_est.then(|| pct(self.bad, self.est)),
            bad_all: pct(self.bad + (self.gt - self.est), self.gt),
            kitti_outliers: has_est.then(|| pct(self.kitti, self.est)),
            density: pct(self.est, self.gt),
            evaluated_pixels: self.est,
            gt_pixels: self.gt,
            threshold,
        })
    }
}

impl Acc {
    /// Counts one GT pixel with its error and GT magnitude (`None`: no estimate).
    fn add(&mut self, err: Option<(f64, f64)>, threshold: f32) {
        self.gt += 1;
        if let Some((err, mag)) = err {
            self.est += 1;
            self.sum += err;
            if err > f64::from(threshold) {
                self.bad += 1;
            }
            if err > 3.0 && err > 0.05 * mag {
                self.kitti += 1;
            }
        }
    }
}

/// `est`, `gt` and the masks have one size, and `est` the channels of `gt`.
fn check_sizes<const N: usize>(
    est: &Image<f32>,
    gt: &Image<f32>,
    masks: [Option<&Mask>; N],
) -> Result<(), ImageError> {
    est.check_same_size(gt)?;
    for m in masks.into_iter().flatten() {
        m.check_same_size(gt)?;
    }
    if est.channels() != gt.channels() {
        return Err(ImageError::BufferSize {
            width: est.width(),
            height: est.height(),
            channels: gt.channels(),
            len: est.as_slice().len(),
            expected: gt.as_slice().len(),
        });
    }
    Ok(())
}

/// The GT pixels that `valid` keeps: their index and [`pixel_error`]'s error.
fn gt_pixels<'a>(
    est: &'a Image<f32>,
    gt: &'a Image<f32>,
    valid: Option<&'a Mask>,
) -> impl Iterator<Item = (usize, Option<(f64, f64)>)> + 'a {
    let c = gt.channels();
    est.as_slice()
        .chunks_exact(c)
        .zip(gt.as_slice().chunks_exact(c))
        .enumerate()
        .filter(move |&(i, _)| valid.is_none_or(|m| m.as_slice()[i]))
        .filter_map(|(i, (e, g))| {
            let (has_gt, err) = pixel_error(e, g);
            has_gt.then_some((i, err))
        })
}

/// Metrics of `est` against `gt` per class of pixel: `class[i]` is pixel `i`'s class below
/// `classes` (any other value leaves the pixel out). One entry per class, `None` where it has no
/// GT pixel. `valid` as in [`evaluate`].
pub fn evaluate_classes(
    est: &Image<f32>,
    gt: &Image<f32>,
    valid: Option<&Mask>,
    class: &[u8],
    classes: usize,
    threshold: f32,
) -> Result<Vec<Option<ErrorMetrics>>, ImageError> {
    check_sizes(est, gt, [valid])?;
    if class.len() != gt.len_pixels() {
        return Err(ImageError::BufferSize {
            width: gt.width(),
            height: gt.height(),
            channels: 1,
            len: class.len(),
            expected: gt.len_pixels(),
        });
    }
    let mut accs = vec![Acc::default(); classes];
    for (i, err) in gt_pixels(est, gt, valid) {
        if let Some(acc) = accs.get_mut(usize::from(class[i])) {
            acc.add(err, threshold);
        }
    }
    Ok(accs.into_iter().map(|a| a.finish(threshold)).collect())
}

/// The metrics of the union of disjoint pixel sets from theirs (counts added, so the result is
/// what [`evaluate`] gives on all of them at once; the EPE sum within rounding). `None` when
/// `parts` has no GT pixel; thresholds must agree (the first one is kept).
pub fn pool<'a>(parts: impl IntoIterator<Item = &'a ErrorMetrics>) -> Option<ErrorMetrics> {
    let mut acc = Acc::default();
    let mut threshold = None;
    for m in parts {
        threshold.get_or_insert(m.threshold);
        let count = |pct: Option<f64>, of: usize| {
            pct.map_or(0, |p| (p * of as f64 / 100.0).round() as usize)
        };
        acc.gt += m.gt_pixels;
        acc.est += m.evaluated_pixels;
        acc.sum += m.epe.unwrap_or(0.0) * m.evaluated_pixels as f64;
        acc.bad += count(m.bad, m.evaluated_pixels);
        acc.kitti += count(m.kitti_outliers, m.evaluated_pixels);
    }
    acc.finish(threshold?)
}

/// Per-pixel error of an estimate (`None` = no GT or no estimate) and the GT magnitude.
fn pixel_error(est: &[f32], gt: &[f32]) -> (bool, Option<(f64, f64)>) {
    if !gt.iter().all(|v| v.is_finite()) {
        return (false, None);
    }
    if !est.iter().all(|v| v.is_finite()) {
        return (true, None);
    }
    let (mut e2, mut g2) = (0f64, 0f64);
    for (&a, &b) in est.iter().zip(gt) {
        let d = f64::from(a) - f64::from(b);
        e2 += d * d;
        g2 += f64::from(b) * f64::from(b);
    }
    (true, Some((e2.sqrt(), g2.sqrt())))
}

/// Evaluates `est` against `gt` (same size and channel count: 1 for disparity, 2 for flow).
/// `valid` excludes pixels from every region (`false` = excluded); `noc` splits the GT pixels
/// into non-occluded (`true`) and occluded.
pub fn evaluate(
    est: &Image<f32>,
    gt: &Image<f32>,
    valid: Option<&Mask>,
    noc: Option<&Mask>,
    threshold: f32,
) -> Result<RegionMetrics, ImageError> {
    check_sizes(est, gt, [valid, noc])?;
    let (mut all, mut n, mut o) = (Acc::default(), Acc::default(), Acc::default());
    for (i, err) in gt_pixels(est, gt, valid) {
        let region = noc.map(|m| if m.as_slice()[i] { &mut n } else { &mut o });
        for acc in std::iter::once(&mut all).chain(region) {
            acc.add(err, threshold);
        }
    }
    Ok(RegionMetrics {
        all: all.finish(threshold),
        noc: noc.and_then(|_| n.finish(threshold)),
        occ: noc.and_then(|_| o.finish(threshold)),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn img(w: usize, h: usize, c: usize, v: Vec<f32>) -> Image<f32> {
        Image::from_vec(w, h, c, v).expect("test sizes are right")
    }

    #[test]
    fn hand_made_disparity_case() -> Result<(), ImageError> {
        // 4 GT pixels (one pixel without GT), errors 0, 1, 5 and one missing estimate.
        let gt = img(5, 1, 1, vec![10.0, 10.0, 10.0, 10.0, f32::NAN]);
        let est = img(5, 1, 1, vec![10.0, 11.0, 15.0, f32::NAN, 3.0]);
        let m = evaluate(&est, &gt, None, None, 3.0)?.all.expect("has GT");
        assert_eq!(m.gt_pixels, 4);
        assert_eq!(m.evaluated_pixels, 3);
        assert!((m.epe.expect("estimates") - 2.0).abs() < 1e-12);
        assert!((m.bad.expect("estimates") - 100.0 / 3.0).abs() < 1e-9);
        assert!((m.bad_all - 50.0).abs() < 1e-12);
        assert!((m.density - 75.0).abs() < 1e-12);
        // 5 px > 3 px and > 0.5 px (5 % of 10): a KITTI outlier.
        assert!((m.kitti_outliers.expect("estimates") - 100.0 / 3.0).abs() < 1e-9);
        Ok(())
    }

    #[test]
    fn kitti_rule_uses_relative_error() -> Result<(), ImageError> {
        // Error 4 px on a GT of 100: over 3 px but under 5 % (5 px): not a KITTI outlier.
        let gt = img(1, 1, 1, vec![100.0]);
        let est = img(1, 1, 1, vec![104.0]);
        let m = evaluate(&est, &gt, None, None, 3.0)?.all.expect("has GT");
        assert_eq!(m.bad, Some(100.0));
        assert_eq!(m.kitti_outliers, Some(0.0));
        Ok(())
    }

    #[test]
    fn flow_regions_and_valid_mask() -> Result<(), ImageError> {
        let gt = img(3, 1, 2, vec![0.0, 0.0, 3.0, 4.0, 1.0, 1.0]);
        let est = img(3, 1, 2, vec![3.0, 4.0, 3.0, 4.0, 0.0, 0.0]);
        let noc = Image::from_vec(3, 1, 1, vec![true, false, true])?;
        let valid = Image::from_vec(3, 1, 1, vec![true, true, false])?;
        let r = evaluate(&est, &gt, Some(&valid), Some(&noc), 3.0)?;
        let all = r.all.expect("has GT");
        assert_eq!(all.gt_pixels, 2);
        assert!((all.epe.expect("estimates") - 2.5).abs() < 1e-12);
        let noc_m = r.noc.expect("noc pixels");
        assert_eq!(noc_m.gt_pixels, 1);
        assert_eq!(noc_m.bad, Some(100.0));
        let occ_m = r.occ.expect("occ pixels");
        assert_eq!(occ_m.epe, Some(0.0));
        Ok(())
    }

    #[test]
    fn empty_regions_and_size_mismatch() -> Result<(), ImageError> {
        let gt = img(2, 1, 1, vec![f32::NAN, f32::NAN]);
        let est = img(2, 1, 1, vec![1.0, 2.0]);
        assert_eq!(evaluate(&est, &gt, None, None, 3.0)?.all, None);
        let est3 = img(3, 1, 1, vec![1.0, 2.0, 3.0]);
        assert!(evaluate(&est3, &gt, None, None, 3.0).is_err());
        Ok(())
    }
}
