//! Feature maps stored as NumPy `.npy` arrays of shape `(height, width, dim)`: what
//! `sdc describe` writes, and how descriptors computed elsewhere (a PyTorch network, another
//! library) come into the matchers (`sdc eval --features-left/--features-right`).
//!
//! - Float maps are `float32` arrays, one vector per pixel.
//! - Binary maps (census, BRIEF) are `uint8` arrays of the packed bits, bit `k` of a pixel's
//!   code in byte `k / 8` at bit `k % 8` (`np.unpackbits(a, axis=2, bitorder='little')`
//!   gives the bits); a code of `bits` bits takes `ceil(bits / 8)` bytes, so a map read back
//!   has `8 * ceil(bits / 8)` bits whose extra ones are 0, and the same Hamming distances.

use std::path::Path;

use super::{Distance, FeatureMap, Features};
use crate::image::Image;
use crate::io::{self, FormatError, IoError, Limits, NpyImage};

/// The array of a feature map: float maps as `f32`, binary maps as their packed bytes.
pub fn feature_map_to_npy(map: &FeatureMap) -> NpyImage {
    match &map.features {
        Features::Float(img) => NpyImage::F32(img.clone()),
        Features::Binary { words, bits } => NpyImage::U8(packed_bytes(words, *bits)),
    }
}

/// Binary codes as `ceil(bits / 8)` bytes per pixel, bit `k` in byte `k / 8`.
fn packed_bytes(words: &Image<u64>, bits: usize) -> Image<u8> {
    let nbytes = bits.div_ceil(8);
    let mut out = Vec::with_capacity(words.len_pixels() * nbytes);
    for code in words.as_slice().chunks_exact(words.channels()) {
        let bytes: Vec<u8> = code.iter().flat_map(|w| w.to_le_bytes()).collect();
        out.extend_from_slice(&bytes[..nbytes]);
    }
    Image::from_vec(words.width(), words.height(), nbytes, out)
        .expect("nbytes per pixel of the map's own size")
}

/// A feature map from an array. `distance`: how its vectors are compared; `None` means L2
/// for float arrays and Hamming (packed bits) for `uint8` ones. A `uint8` array with L1 or
/// L2 is read as byte-valued vectors (e.g. the ELAS Sobel descriptor); Hamming on a float
/// array is refused, as are non-finite values (a matcher would silently rank them).
pub fn feature_map_from_npy(
    array: NpyImage,
    distance: Option<Distance>,
) -> Result<FeatureMap, FormatError> {
    let features = match (array, distance) {
        (NpyImage::F32(_), Some(Distance::Hamming)) => {
            return Err(FormatError::Unsupported(
                "Hamming distance on a float array (Hamming reads uint8 packed bits)".into(),
            ))
        }
        (NpyImage::F32(img), _) => {
            let c = img.channels();
            if let Some(i) = img.as_slice().iter().position(|v| !v.is_finite()) {
                let p = i / c;
                return Err(FormatError::InvalidValue(format!(
                    "non-finite feature at pixel ({}, {}), channel {}",
                    p % img.width(),
                    p / img.width(),
                    i % c
                )));
            }
            // Distances sum `c` squared differences of up to twice the largest magnitude in
            // float32: past this bound they overflow to infinity and every match ties.
            let bound = (f64::from(f32::MAX) / (4.0 * c as f64)).sqrt() as f32;
            if let Some(i) = img.as_slice().iter().position(|v| v.abs() > bound) {
                let p = i / c;
                return Err(FormatError::InvalidValue(format!(
                    "feature {:e} at pixel ({}, {}), channel {} is too large: distances of {c}-channel features overflow float32 beyond |x| = {bound:e}; scale the features down (e.g. normalise them)",
                    img.as_slice()[i],
                    p % img.width(),
                    p / img.width(),
                    i % c
                )));
            }
            Features::Float(img)
        }
        (NpyImage::U8(img), None | Some(Distance::Hamming)) => {
            let (w, h, nbytes) = (img.width(), img.height(), img.channels());
            let words = nbytes.div_ceil(8);
            let mut out = Vec::with_capacity(w * h * words);
            for code in img.as_slice().chunks_exact(nbytes) {
                for chunk in code.chunks(8) {
                    let mut b = [0u8; 8];
                    b[..chunk.len()].copy_from_slice(chunk);
                    out.push(u64::from_le_bytes(b));
                }
            }
            Features::Binary {
                words: Image::from_vec(w, h, words, out)
                    .map_err(|e| FormatError::Codec(e.to_string()))?,
                bits: nbytes * 8,
            }
        }
        (NpyImage::U8(img), Some(_)) => Features::Float(img.map(f32::from)),
    };
    let distance = match &features {
        Features::Binary { .. } => Distance::Hamming,
        Features::Float(_) => distance.unwrap_or(Distance::L2),
    };
    Ok(FeatureMap {
        features,
        distance,
        native_elas_costs: false,
    })
}

/// Reads a feature map from a `.npy` file (see [`feature_map_from_npy`]); errors name it.
pub fn read_feature_map(
    path: &Path,
    limits: &Limits,
    distance: Option<Distance>,
) -> Result<FeatureMap, IoError> {
    let array = io::read_npy(path, limits)?;
    feature_map_from_npy(array, distance).map_err(|e| IoError::format(path, e))
}

/// Writes a feature map as `.npy`, atomically (see [`feature_map_to_npy`]); a float map as
/// `float16` with `half` (half the size, 11 significant bits), else `float32`.
pub fn write_feature_map(
    path: &Path,
    map: &FeatureMap,
    half: bool,
    overwrite: bool,
) -> Result<(), IoError> {
    match &map.features {
        // Written from the map itself: a large float map is not copied first.
        Features::Float(img) => io::write_npy_f32(path, img, half, overwrite),
        Features::Binary { words, bits } => {
            io::write_npy_u8(path, &packed_bytes(words, *bits), overwrite)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::descriptor::{Census, DenseSift, Descriptor};

    #[test]
    fn features_whose_distances_would_overflow_are_refused() {
        // x 1e20: finite values whose squared differences overflow float32, so every SGM cost
        // and every triplet distance was infinite (100 % outliers, AUC 0.5, exit 0).
        let img = Image::from_fn(4, 3, 8, |x, y, c| (x + y + c) as f32 * 1e20).expect("size");
        let e = feature_map_from_npy(NpyImage::F32(img), None)
            .expect_err("too large")
            .to_string();
        assert!(e.contains("too large") && e.contains("overflow"), "{e}");
        let ok = Image::from_fn(4, 3, 8, |x, y, c| (x + y + c) as f32 * 1e10).expect("size");
        assert!(feature_map_from_npy(NpyImage::F32(ok), None).is_ok());
    }

    fn image() -> Image<f32> {
        Image::from_fn(23, 17, 1, |x, y, _| {
            ((x * 7 + y * 13) % 11) as f32 / 11.0 + 0.02 * x as f32
        })
        .expect("size")
    }

    fn same_distances(a: &FeatureMap, b: &FeatureMap) {
        for (p, q) in [((3, 4), (5, 4)), ((0, 0), (22, 16)), ((10, 8), (9, 8))] {
            assert_eq!(
                a.distance_to(p, a, q),
                b.distance_to(p, b, q),
                "{p:?} {q:?}"
            );
        }
    }

    #[test]
    fn binary_and_float_maps_keep_their_distances_through_npy() {
        let lim = Limits::default();
        let census = Census::default().describe(&image()).expect("census");
        let bytes = io::encode_npy_u8(match &feature_map_to_npy(&census) {
            NpyImage::U8(i) => i,
            NpyImage::F32(_) => panic!("census is binary"),
        });
        let back =
            feature_map_from_npy(io::decode_npy(&bytes, &lim).expect("npy"), None).expect("map");
        assert_eq!(back.distance, Distance::Hamming);
        assert_eq!(back.dim(), census.dim().div_ceil(8) * 8);
        same_distances(&census, &back);
        let sift = DenseSift::default().describe(&image()).expect("sift");
        let back = feature_map_from_npy(feature_map_to_npy(&sift), None).expect("map");
        assert_eq!((back.distance, back.dim()), (Distance::L2, sift.dim()));
        same_distances(&sift, &back);
    }

    #[test]
    fn what_would_rank_silently_wrong_is_refused() {
        let mut img = Image::filled(3, 2, 4, 0.5f32).expect("size");
        assert!(feature_map_from_npy(NpyImage::F32(img.clone()), Some(Distance::Hamming)).is_err());
        img.set(2, 1, 3, f32::NAN);
        let e = feature_map_from_npy(NpyImage::F32(img), None).expect_err("NaN");
        assert!(e.to_string().contains("pixel (2, 1), channel 3"), "{e}");
        let bytes = Image::filled(3, 2, 16, 7u8).expect("size");
        let l1 = feature_map_from_npy(NpyImage::U8(bytes), Some(Distance::L1)).expect("bytes");
        assert_eq!((l1.distance, l1.dim()), (Distance::L1, 16));
        assert_eq!(l1.distance_to((0, 0), &l1, (1, 1)), 0.0);
    }
}
