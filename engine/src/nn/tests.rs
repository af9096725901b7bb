//! Tests of the network: sizes, dense = patch-wise, tiled = untiled, fast = burn, weights I/O.

use super::dense::{prepare_input, DenseSdc, InferenceBackend};
use super::model::SdcNetConfig;
use super::{average_weights, default_device, load_weights, random_weights, save_weights, NnError};
use crate::image::Image;
use burn::module::Module;

fn texture(w: usize, h: usize) -> Image<f32> {
    Image::from_fn(w, h, 3, |x, y, c| {
        let v = ((x * 37 + y * 91 + c * 17) ^ (x * y + 3 * c)) % 101;
        v as f32 / 100.0
    })
    .expect("valid size")
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[test]
fn presets_have_the_papers_sizes() {
    let sdc = SdcNetConfig::sdc();
    assert_eq!(sdc.receptive_field(), 81);
    assert_eq!(sdc.num_params(), 1_951_040);
    assert_eq!(sdc.dim(), 128);
    let tiny = SdcNetConfig::tiny();
    assert_eq!(tiny.receptive_field(), 25);
    assert_eq!(tiny.num_params(), 123_264);
    assert_eq!(tiny.dim(), 120);
    // Table 1's learned baselines of factor 1 (its RF 96 for DilNet counts 6 x 16 without
    // the centre pixel).
    let dilnet = SdcNetConfig::dilnet();
    assert_eq!(dilnet.receptive_field(), 97);
    assert_eq!(dilnet.num_params(), 5_429_312);
    assert_eq!(dilnet.dim(), 128);
    let largenet = SdcNetConfig::largenet();
    assert_eq!(largenet.receptive_field(), 81);
    assert_eq!(largenet.num_params(), 22_547_264);
    assert_eq!(largenet.dim(), 128);
    for name in SdcNetConfig::PRESETS {
        let p = SdcNetConfig::preset(name).expect("preset");
        assert_eq!(p.name, name);
        p.validate().expect("valid");
    }
    // The modules agree with the configuration's count.
    let device = default_device();
    assert_eq!(dilnet.init(&device).num_params(), 5_429_312);
    assert_eq!(sdc.init(&device).num_params(), 1_951_040);
    assert_eq!(tiny.init(&device).num_params(), 123_264);
}

#[test]
fn invalid_configs_are_rejected() {
    let mut c = SdcNetConfig::tiny();
    c.blocks[1].in_channels = 7;
    assert!(c.validate().is_err());
    let mut c = SdcNetConfig::tiny();
    c.blocks[0].kernel_size = 4;
    assert!(c.validate().is_err());
}

#[test]
fn tiny_dense_equals_patchwise_and_fast_equals_burn() -> Result<(), NnError> {
    let device = default_device();
    let config = SdcNetConfig::tiny();
    let net = random_weights(&config, 7, &device)?;
    let img = texture(37, 29);
    let fast = DenseSdc::new(config.clone(), net.clone(), device.clone());
    let burn = fast.clone().with_backend(InferenceBackend::Burn);
    let dense_fast = fast.describe(&img);
    let dense_burn = burn.describe(&img);
    assert_eq!(dense_fast.size(), (37, 29));
    assert_eq!(dense_fast.channels(), 120);
    let d = max_abs_diff(dense_fast.as_slice(), dense_burn.as_slice());
    assert!(d <= 1e-4, "fast vs burn: {d}");
    // Unit vectors.
    let n: f32 = dense_fast.pixel(5, 5).iter().map(|v| v * v).sum();
    assert!((n - 1.0).abs() < 1e-4);
    // Patch-wise (burn) at a few pixels, borders included.
    for &(x, y) in &[(0, 0), (36, 28), (18, 3), (1, 27), (20, 14)] {
        let patch = burn.describe_patch(&img, x, y);
        let d = max_abs_diff(&patch, dense_fast.pixel(x, y));
        assert!(d <= 1e-4, "pixel ({x}, {y}): {d}");
    }
    // Tiled = untiled.
    let tiled = fast.clone().with_tile(64).describe(&img);
    // A region equals the same pixels of the whole map.
    let region = fast.describe_region(&img, 5, 7, 10, 6);
    for y in 0..6 {
        for x in 0..10 {
            assert!(max_abs_diff(region.pixel(x, y), dense_fast.pixel(x + 5, y + 7)) <= 1e-5);
        }
    }
    assert!(max_abs_diff(tiled.as_slice(), dense_fast.as_slice()) <= 1e-5);
    Ok(())
}

#[test]
fn sdc_dense_equals_patchwise_and_tiles() -> Result<(), NnError> {
    let device = default_device();
    let config = SdcNetConfig::sdc();
    let net = random_weights(&config, 3, &device)?;
    let img = texture(23, 19);
    let fast = DenseSdc::new(config, net, device);
    let dense = fast.describe(&img);
    let burn = fast.clone().with_backend(InferenceBackend::Burn);
    for &(x, y) in &[(0, 0), (22, 18), (11, 9)] {
        let patch = burn.describe_patch(&img, x, y);
        let d = max_abs_diff(&patch, dense.pixel(x, y));
        assert!(d <= 1e-4, "pixel ({x}, {y}): {d}");
    }
    let tiled = fast.with_tile(100).describe(&img);
    assert!(max_abs_diff(tiled.as_slice(), dense.as_slice()) <= 1e-5);
    Ok(())
}

#[test]
fn gray_input_is_replicated() {
    let config = SdcNetConfig::tiny();
    let gray = Image::from_fn(6, 5, 1, |x, y, _| (x + y) as f32 / 10.0).expect("size");
    let a = prepare_input(&gray, &config, 2);
    let b = prepare_input(&gray.to_rgb(), &config, 2);
    for c in 0..3 {
        for y in 0..a.rows {
            for x in 0..a.width {
                assert_eq!(a.get(c, x, y), b.get(c, x, y));
            }
        }
    }
}

#[test]
fn weights_round_trip_and_bad_files() -> Result<(), Box<dyn std::error::Error>> {
    let device = default_device();
    let config = SdcNetConfig::tiny();
    let net = random_weights(&config, 11, &device)?;
    let dir = tempfile::tempdir()?;
    let w = dir.path().join("w");
    save_weights(&w, &net, &config, false)?;
    assert!(
        save_weights(&w, &net, &config, false).is_err(),
        "no silent overwrite"
    );
    let (loaded, c2) = load_weights(&w, None, &device)?;
    assert_eq!(c2, config);
    let img = texture(20, 16);
    let a = DenseSdc::new(config.clone(), net, device.clone()).describe(&img);
    let b = DenseSdc::new(config.clone(), loaded, device.clone()).describe(&img);
    assert_eq!(a.as_slice(), b.as_slice());

    // Truncated weights.
    let bytes = std::fs::read(w.join("model.bpk"))?;
    let t = dir.path().join("t");
    std::fs::create_dir(&t)?;
    std::fs::copy(w.join("config.json"), t.join("config.json"))?;
    std::fs::write(t.join("model.bpk"), &bytes[..bytes.len() / 2])?;
    let e = load_weights(&t, None, &device).expect_err("truncated");
    assert!(e.to_string().contains("model.bpk"), "{e}");
    // Garbage.
    std::fs::write(t.join("model.bpk"), b"not a burnpack file at all")?;
    assert!(load_weights(&t, None, &device).is_err());
    // Mismatched architecture: tiny weights with the sdc config.
    std::fs::write(t.join("model.bpk"), &bytes)?;
    std::fs::write(
        t.join("config.json"),
        serde_json::to_vec(&SdcNetConfig::sdc())?,
    )?;
    let e = load_weights(&t, None, &device).expect_err("mismatch");
    assert!(e.to_string().contains("model.bpk"), "{e}");
    // Corrupt config.
    std::fs::write(t.join("config.json"), b"{ nope")?;
    let e = load_weights(&t, None, &device).expect_err("bad config");
    assert!(e.to_string().contains("config.json"), "{e}");
    // Requested preset differs from the folder's config.
    let e = load_weights(&w, Some(&SdcNetConfig::sdc()), &device).expect_err("preset mismatch");
    assert!(e.to_string().contains("not the requested"), "{e}");
    Ok(())
}

#[test]
fn averaged_weights_are_the_elementwise_mean() -> Result<(), NnError> {
    let device = default_device();
    let config = SdcNetConfig::tiny();
    let a = random_weights(&config, 1, &device)?;
    let b = random_weights(&config, 2, &device)?;
    let c = random_weights(&config, 3, &device)?;
    let (pa, pb, pc) = (a.parameters(), b.parameters(), c.parameters());
    assert_eq!(pa.len(), config.num_params());
    assert!(
        max_abs_diff(&pa, &pb) > 1e-3,
        "different seeds, different nets"
    );
    let mean = average_weights(&[a.clone(), b, c])?.parameters();
    let expected: Vec<f32> = (0..pa.len())
        .map(|i| (pa[i] + pb[i] + pc[i]) / 3.0)
        .collect();
    assert!(max_abs_diff(&mean, &expected) < 1e-6);
    // A network averaged with itself is itself (up to the rounding of the mean).
    let same = average_weights(&[a.clone(), a.clone()])?.parameters();
    assert!(max_abs_diff(&same, &pa) < 1e-6);
    // Nothing to average, or networks of different architectures: errors, not a guess.
    assert!(average_weights(&[]).is_err());
    let sdc = random_weights(&SdcNetConfig::sdc(), 1, &device)?;
    let e = average_weights(&[a, sdc]).expect_err("different architectures");
    assert!(e.to_string().contains("network 2 of 2"), "{e}");
    Ok(())
}

/// Per-pixel cosine similarities of two feature maps of the same size.
fn cosines<'a>(a: &'a Image<f32>, b: &'a Image<f32>) -> impl Iterator<Item = f64> + 'a {
    let c = a.channels();
    a.as_slice()
        .chunks_exact(c)
        .zip(b.as_slice().chunks_exact(c))
        .map(|(pa, pb)| {
            let dot: f64 = pa
                .iter()
                .zip(pb)
                .map(|(x, y)| f64::from(*x) * f64::from(*y))
                .sum();
            let na: f64 = pa.iter().map(|x| f64::from(*x).powi(2)).sum::<f64>().sqrt();
            let nb: f64 = pb.iter().map(|x| f64::from(*x).powi(2)).sum::<f64>().sqrt();
            dot / (na * nb).max(1e-30)
        })
}

/// Per-pixel cosine similarity of two feature maps of the same size (min, mean).
fn cosine_stats(a: &Image<f32>, b: &Image<f32>) -> (f64, f64) {
    let (mut min, mut sum, mut n) = (f64::INFINITY, 0f64, 0usize);
    for cos in cosines(a, b) {
        min = min.min(cos);
        sum += cos;
        n += 1;
    }
    (min, sum / n as f64)
}

#[test]
fn bf16_dense_matches_fp32_on_the_cones_sample_with_the_shipped_tiny() -> Result<(), NnError> {
    let Ok(tier) = crate::kernels::matmul::Precision::Bf16.tier() else {
        eprintln!("SKIP bf16 dense test: this CPU has no bf16 unit (AVX512-BF16 / AMX-BF16)");
        return Ok(());
    };
    let device = default_device();
    let (net, config, _) = super::shipped_weights("tiny", &device).expect("tiny ships")?;
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/cones/im2.png");
    let img = crate::io::image_io::read_image(&path, &crate::io::Limits::default())
        .expect("cones sample")
        .image;
    let fp32 = DenseSdc::new(config.clone(), net.clone(), device.clone());
    let bf16 = fp32
        .clone()
        .with_precision(crate::kernels::matmul::Precision::Bf16)
        .expect("bf16 tier");
    assert_eq!(bf16.kernel(), tier);
    let (a, b) = (fp32.describe(&img), bf16.describe(&img));
    assert_eq!((a.size(), a.channels()), (b.size(), b.channels()));
    let (min, mean) = cosine_stats(&a, &b);
    let below = cosines(&a, &b).filter(|&c| c < 0.999).count();
    let pixels = a.width() * a.height();
    eprintln!(
        "tiny bf16 ({tier}) vs fp32 on cones: per-pixel cosine min {min:.6}, mean {mean:.6}, {below} of {pixels} below 0.999"
    );
    // bf16 rounds every layer's input to 8 mantissa bits, so a pixel's error relative to its
    // feature grows where the network's output before the L2 normalisation is short. The
    // trained Tiny has a few such pixels (14 of 168750 on cones below 0.999, the lowest 0.9987:
    // an L2 distance of 0.05 between unit vectors, a tenth of a typical positive distance).
    // What a kernel bug would break: a region (a border ring alone is ~1 % of the pixels), the
    // mean, or a pixel's whole direction.
    assert!(min >= 0.995, "min cosine {min}");
    assert!(mean >= 0.9999, "mean cosine {mean}");
    assert!(
        below * 1000 <= pixels,
        "{below} of {pixels} pixels below cosine 0.999"
    );
    Ok(())
}

#[test]
fn bf16_dense_sdc_matches_fp32_and_is_tile_independent() -> Result<(), NnError> {
    let Ok(tier) = crate::kernels::matmul::Precision::Bf16.tier() else {
        eprintln!("SKIP bf16 dense test: this CPU has no bf16 unit (AVX512-BF16 / AMX-BF16)");
        return Ok(());
    };
    let device = default_device();
    let config = SdcNetConfig::sdc();
    let net = random_weights(&config, 3, &device)?;
    let img = texture(45, 23);
    let fp32 = DenseSdc::new(config.clone(), net.clone(), device.clone());
    let bf16 = fp32
        .clone()
        .with_precision(crate::kernels::matmul::Precision::Bf16)
        .expect("bf16 tier");
    let a = fp32.describe(&img);
    let b = bf16.describe(&img);
    let (min, mean) = cosine_stats(&a, &b);
    eprintln!("sdc (random) bf16 ({tier}) vs fp32: per-pixel cosine min {min:.6}, mean {mean:.6}");
    assert!(min >= 0.999, "min cosine {min}");
    // Tiles see their full halo: the tiled bf16 result is the untiled one, bit for bit.
    let tiled = bf16.clone().with_tile(97).describe(&img);
    assert_eq!(tiled.as_slice(), b.as_slice());
    // Every tier below the detected one gives (nearly) the same answer.
    if tier == crate::kernels::matmul::Tier::Amx {
        let avx =
            super::bf16::Bf16Sdc::from_net(&net, &config, crate::kernels::matmul::Tier::Avx512Bf16);
        let m = avx.margin();
        let padded = prepare_input(&img, &config, m);
        let out = avx.forward(&padded);
        let c = Image::from_vec(out.width, out.rows, out.channels, out.into_vec()).expect("size");
        let (min, _) = cosine_stats(&b, &c);
        assert!(min >= 0.9999, "amx vs avx512bf16 min cosine {min}");
    }
    // The burn backend refuses bf16 with a message.
    let err = fp32
        .with_backend(InferenceBackend::Burn)
        .with_precision(crate::kernels::matmul::Precision::Bf16)
        .expect_err("burn is fp32");
    assert!(err.contains("fast backend"), "{err}");
    Ok(())
}
