//! What the optical-flow matchers share: correspondences, feature pyramids, the matching cost
//! between two descriptor vectors, and the conversions between sparse matches and flow images.

use crate::descriptor::{Descriptor, DescriptorError, FeatureMap, Features};
use crate::image::Image;
use crate::imgproc::gaussian_blur;

use super::MatchError;

/// One correspondence: pixel `(x1, y1)` of the first image matches `(x2, y2)` of the second.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FlowMatch {
    pub x1: f32,
    pub y1: f32,
    pub x2: f32,
    pub y2: f32,
}

impl FlowMatch {
    /// The flow vector `(x2 - x1, y2 - y1)`.
    pub fn flow(&self) -> [f32; 2] {
        [self.x2 - self.x1, self.y2 - self.y1]
    }
}

/// How the flow matchers compare two descriptor vectors.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FlowCost {
    /// Sum of absolute differences for float descriptors, Hamming for binary ones: what CPM and
    /// FlowFields use, and what the paper kept when it swapped in SDC (default).
    #[default]
    Sad,
    /// The descriptor's own distance (L2 for SDC and SIFT, L1 for Sobel, Hamming for census).
    Native,
}

/// A borrowed pair of feature maps with the cost chosen once: `at` is the only thing the
/// PatchMatch loops call.
pub(crate) struct PairCost<'a> {
    first: &'a FeatureMap,
    second: &'a FeatureMap,
    cost: FlowCost,
    w2: i64,
    h2: i64,
}

impl<'a> PairCost<'a> {
    pub(crate) fn new(
        first: &'a FeatureMap,
        second: &'a FeatureMap,
        cost: FlowCost,
    ) -> Result<Self, MatchError> {
        first.check_same_kind(second)?;
        Ok(Self {
            first,
            second,
            cost,
            w2: second.width() as i64,
            h2: second.height() as i64,
        })
    }

    /// Cost of matching `(x1, y1)` of the first map to `(x2, y2)` of the second; positions
    /// outside the second map are clamped to its border (as the CPM reference does).
    #[inline]
    pub(crate) fn at(&self, x1: usize, y1: usize, x2: i64, y2: i64) -> f32 {
        let x2 = x2.clamp(0, self.w2 - 1) as usize;
        let y2 = y2.clamp(0, self.h2 - 1) as usize;
        match (&self.first.features, &self.second.features, self.cost) {
            (Features::Float(a), Features::Float(b), FlowCost::Sad) => a
                .pixel(x1, y1)
                .iter()
                .zip(b.pixel(x2, y2))
                .map(|(p, q)| (p - q).abs())
                .sum(),
            _ => self.first.distance_to((x1, y1), self.second, (x2, y2)),
        }
    }
}

/// Feature maps of an image pyramid: level 0 is full resolution, level `l` has been scaled by
/// `ratio^l`.
#[derive(Debug, Clone)]
pub struct FeaturePyramid {
    pub levels: Vec<FeatureMap>,
    pub ratio: f32,
}

impl FeaturePyramid {
    /// Describes every level of [`image_pyramid`]`(image, ratio, min_size)`. `level0`, when
    /// given, is used for the full-resolution level instead of describing it again (it must
    /// come from the same descriptor and image).
    pub fn describe(
        descriptor: &dyn Descriptor,
        image: &Image<f32>,
        ratio: f32,
        min_size: usize,
        level0: Option<FeatureMap>,
    ) -> Result<Self, DescriptorError> {
        let images = image_pyramid(image, ratio, min_size);
        let mut levels = Vec::with_capacity(images.len());
        let mut level0 = level0;
        for (l, img) in images.iter().enumerate() {
            match level0.take() {
                Some(f) if l == 0 && f.width() == img.width() && f.height() == img.height() => {
                    levels.push(f)
                }
                _ => levels.push(descriptor.describe(img)?),
            }
        }
        Ok(Self { levels, ratio })
    }
}

/// Image pyramid with `ratio` (0 < ratio < 1) between levels: each level is the previous one
/// smoothed with a Gaussian of sigma `sqrt(1/ratio² - 1) / 2` (the anti-alias blur for that
/// ratio) and resampled bilinearly; levels stop before the shorter side would fall below
/// `min_size` pixels. Level 0 is the input.
pub fn image_pyramid(image: &Image<f32>, ratio: f32, min_size: usize) -> Vec<Image<f32>> {
    let mut out = vec![image.clone()];
    let ratio = ratio.clamp(0.1, 0.9);
    let sigma = (1.0 / (ratio * ratio) - 1.0).sqrt() / 2.0;
    loop {
        let prev = out.last().expect("level 0 exists");
        let (w, h) = prev.size();
        let (nw, nh) = (
            (w as f32 * ratio).round() as usize,
            (h as f32 * ratio).round() as usize,
        );
        if nw.min(nh) < min_size.max(2) || out.len() >= 16 {
            break;
        }
        let smooth = gaussian_blur(prev, sigma);
        out.push(resize_bilinear(&smooth, nw, nh));
    }
    out
}

/// Bilinear resampling to `nw x nh` (pixel centres aligned: `x_src = (x + 0.5) w / nw - 0.5`).
pub fn resize_bilinear(img: &Image<f32>, nw: usize, nh: usize) -> Image<f32> {
    let (w, h, c) = (img.width(), img.height(), img.channels());
    let sx = w as f32 / nw as f32;
    let sy = h as f32 / nh as f32;
    let mut out = vec![0f32; nw * nh * c];
    for y in 0..nh {
        let fy = ((y as f32 + 0.5) * sy - 0.5).clamp(0.0, (h - 1) as f32);
        let y0 = fy.floor() as usize;
        let y1 = (y0 + 1).min(h - 1);
        let ty = fy - y0 as f32;
        for x in 0..nw {
            let fx = ((x as f32 + 0.5) * sx - 0.5).clamp(0.0, (w - 1) as f32);
            let x0 = fx.floor() as usize;
            let x1 = (x0 + 1).min(w - 1);
            let tx = fx - x0 as f32;
            for ch in 0..c {
                let a = img.get(x0, y0, ch) * (1.0 - tx) + img.get(x1, y0, ch) * tx;
                let b = img.get(x0, y1, ch) * (1.0 - tx) + img.get(x1, y1, ch) * tx;
                out[(y * nw + x) * c + ch] = a * (1.0 - ty) + b * ty;
            }
        }
    }
    Image::from_vec(nw, nh, c, out).expect("sized from nw, nh")
}

/// Paints each match's `block x block` square (centred on `(x1, y1)`) with its flow; NaN
/// elsewhere. This is how CPM's one-match-per-block output is evaluated and shown.
pub fn matches_to_blocks(
    matches: &[FlowMatch],
    width: usize,
    height: usize,
    block: usize,
) -> Result<Image<f32>, MatchError> {
    let mut out = Image::filled(width, height, 2, f32::NAN)
        .map_err(|e| MatchError::Incompatible(e.to_string()))?;
    let r = (block / 2) as i64;
    for m in matches {
        let (cx, cy) = (m.x1.round() as i64, m.y1.round() as i64);
        let f = m.flow();
        for y in (cy - r).max(0)..=(cy + r).min(height as i64 - 1) {
            for x in (cx - r).max(0)..=(cx + r).min(width as i64 - 1) {
                out.pixel_mut(x as usize, y as usize).copy_from_slice(&f);
            }
        }
    }
    Ok(out)
}

/// The finite pixels of a flow field taken as matches, one per `step x step` cell (the cell's
/// centre pixel when finite, else the first finite pixel in raster order).
pub fn flow_to_matches(flow: &Image<f32>, step: usize) -> Vec<FlowMatch> {
    let (w, h) = flow.size();
    let step = step.max(1);
    let mut out = Vec::new();
    for cy in (0..h).step_by(step) {
        for cx in (0..w).step_by(step) {
            let (ex, ey) = ((cx + step).min(w), (cy + step).min(h));
            let centre = ((cx + ex) / 2, (cy + ey) / 2);
            let pick = std::iter::once(centre)
                .chain((cy..ey).flat_map(|y| (cx..ex).map(move |x| (x, y))))
                .find(|&(x, y)| flow.pixel(x, y).iter().all(|v| v.is_finite()));
            if let Some((x, y)) = pick {
                let f = flow.pixel(x, y);
                out.push(FlowMatch {
                    x1: x as f32,
                    y1: y as f32,
                    x2: x as f32 + f[0],
                    y2: y as f32 + f[1],
                });
            }
        }
    }
    out
}

/// Matches in the CPM reference's text format: one `x1 y1 x2 y2` line per match.
pub fn matches_to_text(matches: &[FlowMatch]) -> String {
    let mut s = String::with_capacity(matches.len() * 24);
    for m in matches {
        s.push_str(&format!("{} {} {} {}\n", m.x1, m.y1, m.x2, m.y2));
    }
    s
}

/// Parses the `x1 y1 x2 y2` text format (spaces or commas; `#` comments and blank lines
/// ignored). Errors name the line.
pub fn matches_from_text(text: &str) -> Result<Vec<FlowMatch>, String> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let v: Vec<f32> = line
            .split(|c: char| c == ',' || c.is_whitespace())
            .filter(|t| !t.is_empty())
            .map(str::parse::<f32>)
            .collect::<Result<_, _>>()
            .map_err(|e| format!("line {}: {e}", i + 1))?;
        if v.len() != 4 || !v.iter().all(|x| x.is_finite()) {
            return Err(format!(
                "line {}: expected 4 finite numbers `x1 y1 x2 y2`",
                i + 1
            ));
        }
        out.push(FlowMatch {
            x1: v[0],
            y1: v[1],
            x2: v[2],
            y2: v[3],
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pyramid_sizes_and_constant_images() -> Result<(), crate::image::ImageError> {
        let img = Image::filled(100, 64, 1, 0.25f32)?;
        let p = image_pyramid(&img, 0.5, 15);
        let sizes: Vec<_> = p.iter().map(Image::size).collect();
        assert_eq!(sizes, vec![(100, 64), (50, 32), (25, 16)]);
        assert!(p[2].as_slice().iter().all(|v| (v - 0.25).abs() < 1e-6));
        Ok(())
    }

    #[test]
    fn blocks_and_back() {
        let m = vec![FlowMatch {
            x1: 4.0,
            y1: 4.0,
            x2: 6.0,
            y2: 3.0,
        }];
        let img = matches_to_blocks(&m, 9, 9, 3).expect("valid size");
        let finite = img
            .as_slice()
            .chunks_exact(2)
            .filter(|p| p[0].is_finite())
            .count();
        assert_eq!(finite, 9);
        assert_eq!(img.pixel(3, 5), &[2.0, -1.0]);
        let back = flow_to_matches(&img, 3);
        assert_eq!(back.len(), 1);
        assert_eq!(back[0], m[0]);
    }

    #[test]
    fn text_format_round_trip_and_errors() {
        let m = vec![FlowMatch {
            x1: 1.0,
            y1: 2.0,
            x2: 3.5,
            y2: 4.0,
        }];
        assert_eq!(matches_from_text(&matches_to_text(&m)), Ok(m));
        assert!(matches_from_text("1 2 3\n")
            .expect_err("must fail")
            .contains("line 1"));
        assert!(matches_from_text("# c\n1,2,3,x\n")
            .expect_err("must fail")
            .contains("line 2"));
    }
}
