//! Winner-takes-all stereo: for every left pixel the disparity `d` in `0..=max_disp` whose right
//! pixel `(x - d, y)` has the smallest descriptor distance, with a left-right consistency check
//! and optional parabola sub-pixel refinement. Works row by row (memory `O(width * max_disp)`),
//! rows in parallel.

use rayon::prelude::*;

use super::MatchError;
use crate::descriptor::{float_distance, hamming, FeatureMap, Features};
use crate::image::Image;

/// Parameters of [`wta_stereo`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct WtaConfig {
    /// Largest disparity searched (inclusive). Default 64.
    pub max_disp: usize,
    /// Left-right consistency check. Default on.
    pub lr_check: bool,
    /// Largest accepted difference between left and right integer disparities. Default 1
    /// (OpenCV's `disp12MaxDiff` convention).
    pub lr_max_diff: usize,
    /// Parabola fit through the costs at `d - 1, d, d + 1`. Default on.
    pub subpixel: bool,
}

impl Default for WtaConfig {
    fn default() -> Self {
        Self {
            max_disp: 64,
            lr_check: true,
            lr_max_diff: 1,
            subpixel: true,
        }
    }
}

impl WtaConfig {
    /// The same configuration with another `max_disp`.
    pub fn with_max_disp(self, max_disp: usize) -> Self {
        Self { max_disp, ..self }
    }
}

/// Fills `costs[x * nd + d]` with the distance of left pixel `x` to right pixel `x - d`
/// (`f32::INFINITY` where `x - d < 0`).
fn row_costs(left: &FeatureMap, right: &FeatureMap, y: usize, nd: usize, costs: &mut [f32]) {
    let w = left.width();
    match (&left.features, &right.features) {
        (Features::Float(l), Features::Float(r)) => {
            let c = l.channels();
            let (lr, rr) = (l.row(y), r.row(y));
            for x in 0..w {
                let p = &lr[x * c..(x + 1) * c];
                for d in 0..nd {
                    costs[x * nd + d] = if d > x {
                        f32::INFINITY
                    } else {
                        float_distance(p, &rr[(x - d) * c..(x - d + 1) * c], left.distance)
                    };
                }
            }
        }
        (Features::Binary { words: l, .. }, Features::Binary { words: r, .. }) => {
            let c = l.channels();
            let (lr, rr) = (l.row(y), r.row(y));
            for x in 0..w {
                let p = &lr[x * c..(x + 1) * c];
                for d in 0..nd {
                    costs[x * nd + d] = if d > x {
                        f32::INFINITY
                    } else {
                        hamming(p, &rr[(x - d) * c..(x - d + 1) * c])
                    };
                }
            }
        }
        _ => unreachable!("checked by wta_stereo"),
    }
}

fn argmin(values: impl Iterator<Item = f32>) -> Option<usize> {
    let mut best = None;
    let mut best_v = f32::INFINITY;
    for (i, v) in values.enumerate() {
        if v < best_v {
            best_v = v;
            best = Some(i);
        }
    }
    best
}

/// Winner-takes-all disparity of the left image (`x_right = x_left - d`); NaN where the
/// left-right check fails or no disparity could be searched.
pub fn wta_stereo(
    left: &FeatureMap,
    right: &FeatureMap,
    config: &WtaConfig,
) -> Result<Image<f32>, MatchError> {
    left.check_compatible(right)?;
    let (w, h) = (left.width(), left.height());
    if config.max_disp >= w {
        return Err(MatchError::InvalidParameter {
            name: "max_disp",
            message: format!("{} must be below the image width {w}", config.max_disp),
        });
    }
    let nd = config.max_disp + 1;
    let mut out = vec![f32::NAN; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let mut costs = vec![0f32; w * nd];
        row_costs(left, right, y, nd, &mut costs);
        let left_disp: Vec<Option<usize>> = (0..w)
            .map(|x| argmin(costs[x * nd..(x + 1) * nd].iter().copied()))
            .collect();
        let right_disp: Vec<Option<usize>> = (0..w)
            .map(|xr| {
                argmin((0..nd).map(|d| {
                    if xr + d < w {
                        costs[(xr + d) * nd + d]
                    } else {
                        f32::INFINITY
                    }
                }))
            })
            .collect();
        for x in 0..w {
            let Some(d) = left_disp[x] else { continue };
            if config.lr_check {
                match right_disp[x - d] {
                    Some(dr) if dr.abs_diff(d) <= config.lr_max_diff => {}
                    _ => continue,
                }
            }
            let mut v = d as f32;
            if config.subpixel && d > 0 && d + 1 < nd {
                let c = &costs[x * nd..(x + 1) * nd];
                let (a, b, e) = (c[d - 1], c[d], c[d + 1]);
                let denom = a - 2.0 * b + e;
                if a.is_finite() && e.is_finite() && denom > 0.0 {
                    v += ((a - e) / (2.0 * denom)).clamp(-0.5, 0.5);
                }
            }
            row[x] = v;
        }
    });
    Image::from_vec(w, h, 1, out).map_err(|e| MatchError::Incompatible(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::descriptor::{Census, Descriptor};

    fn texture(x: usize, y: usize) -> f32 {
        crate::imgproc::noise(x, y, 0)
    }

    #[test]
    fn recovers_a_constant_disparity() -> Result<(), Box<dyn std::error::Error>> {
        let d = 5;
        let right = Image::from_fn(60, 20, 1, |x, y, _| texture(x, y))?;
        // left(x) = right(x - d)
        let left = Image::from_fn(60, 20, 1, |x, y, _| {
            texture(x.wrapping_sub(d).min(10_000), y)
        })?;
        let c = Census::default();
        let disp = wta_stereo(
            &c.describe(&left)?,
            &c.describe(&right)?,
            &WtaConfig {
                max_disp: 16,
                ..WtaConfig::default()
            },
        )?;
        let mut correct = 0;
        let mut total = 0;
        for y in 4..16 {
            for x in 20..55 {
                total += 1;
                if (disp.get(x, y, 0) - d as f32).abs() < 0.5 {
                    correct += 1;
                }
            }
        }
        assert!(correct * 100 >= total * 95, "{correct}/{total}");
        Ok(())
    }

    #[test]
    fn lr_check_invalidates_inconsistent_pixels() -> Result<(), Box<dyn std::error::Error>> {
        // Uncorrelated images: without the check every pixel gets a disparity; with it, a pixel
        // survives only if its best match chooses it back (about half of them for pure noise).
        let left = Image::from_fn(60, 20, 1, |x, y, _| texture(x, y))?;
        let right = Image::from_fn(60, 20, 1, |x, y, _| texture(x + 1000, y + 77))?;
        let c = Census::default();
        let (fl, fr) = (c.describe(&left)?, c.describe(&right)?);
        let count = |lr_check| -> Result<usize, MatchError> {
            let cfg = WtaConfig {
                lr_check,
                ..WtaConfig::default().with_max_disp(20)
            };
            Ok(wta_stereo(&fl, &fr, &cfg)?
                .as_slice()
                .iter()
                .filter(|v| v.is_finite())
                .count())
        };
        assert_eq!(count(false)?, 1200);
        let with_check = count(true)?;
        assert!(with_check * 10 < 1200 * 7, "{with_check} of 1200 survive");
        Ok(())
    }

    #[test]
    fn refuses_bad_range() -> Result<(), Box<dyn std::error::Error>> {
        let img = Image::filled(8, 8, 1, 0.5f32)?;
        let f = Census::default().describe(&img)?;
        assert!(matches!(
            wta_stereo(&f, &f, &WtaConfig::default().with_max_disp(8)),
            Err(MatchError::InvalidParameter { .. })
        ));
        Ok(())
    }
}
