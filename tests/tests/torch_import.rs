//! PyTorch interop: a Tiny state_dict written by PyTorch (tests/torch/make_state_dict.py) loads
//! as .pt and as .safetensors, and our dense descriptors equal PyTorch's on the same image.

use sdc_engine::nn::{self, DenseSdc, InferenceBackend, SdcNetConfig};
use sdc_engine::Image;
use sdc_tests::{json, root, sdc};

fn test_image(w: usize, h: usize) -> Image<f32> {
    Image::from_fn(w, h, 3, |x, y, c| {
        (((x * 37 + y * 91 + c * 17) ^ (x * y)) % 251) as f32 / 250.0
    })
    .expect("valid size")
}

fn check(file: &str) {
    let dir = root().join("tests/torch");
    let expected: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("tiny_expected.json")).expect("expected file"),
    )
    .expect("json");
    let device = nn::default_device();
    let (net, config) = nn::load_weights(&dir.join(file), Some(&SdcNetConfig::tiny()), &device)
        .unwrap_or_else(|e| panic!("{file}: {e}"));
    let w = expected["image"]["width"].as_u64().expect("width") as usize;
    let h = expected["image"]["height"].as_u64().expect("height") as usize;
    let img = test_image(w, h);
    for backend in [InferenceBackend::Fast, InferenceBackend::Burn] {
        let dense = DenseSdc::new(config.clone(), net.clone(), device.clone())
            .with_backend(backend)
            .describe(&img);
        for p in expected["pixels"].as_array().expect("pixels") {
            let (x, y) = (
                p["x"].as_u64().expect("x") as usize,
                p["y"].as_u64().expect("y") as usize,
            );
            let want: Vec<f32> = p["descriptor"]
                .as_array()
                .expect("descriptor")
                .iter()
                .map(|v| v.as_f64().expect("number") as f32)
                .collect();
            let got = dense.pixel(x, y);
            assert_eq!(got.len(), want.len());
            let d = got
                .iter()
                .zip(&want)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max);
            assert!(d <= 1e-4, "{file} {backend:?} ({x}, {y}): max diff {d}");
        }
    }
}

#[test]
fn pytorch_pt_state_dict_matches_pytorch_outputs() {
    check("tiny_state_dict.pt");
}

#[test]
fn safetensors_state_dict_matches_pytorch_outputs() {
    check("tiny_state_dict.safetensors");
}

#[test]
fn pytorch_weights_with_the_wrong_architecture_fail_cleanly() {
    let device = nn::default_device();
    let p = root().join("tests/torch/tiny_state_dict.pt");
    let e = nn::load_weights(&p, Some(&SdcNetConfig::sdc()), &device).expect_err("mismatch");
    let msg = e.to_string();
    assert!(msg.contains("tiny_state_dict.pt"), "{msg}");
    // A file that is not a checkpoint at all.
    let dir = tempfile::tempdir().expect("temp dir");
    let bad = dir.path().join("bad.pt");
    std::fs::write(&bad, b"PK\x03\x04 definitely not a torch zip").expect("write");
    assert!(nn::load_weights(&bad, Some(&SdcNetConfig::tiny()), &device).is_err());
    let bad = dir.path().join("bad.safetensors");
    std::fs::write(&bad, [255u8; 16]).expect("write");
    assert!(nn::load_weights(&bad, Some(&SdcNetConfig::tiny()), &device).is_err());
}

#[test]
fn eval_with_tiny_pytorch_weights_from_the_cli() {
    let w = root().join("tests/torch/tiny_state_dict.pt");
    let v = json(&sdc([
        "eval",
        "--descriptor",
        "tiny",
        "--weights",
        &w.display().to_string(),
        "--json",
    ]));
    assert_eq!(v["descriptor"], "tiny");
    assert!(v["weights"]
        .as_str()
        .unwrap_or("")
        .ends_with("tiny_state_dict.pt"));
    assert!(v["density"].as_f64().is_some());
}

#[test]
fn pt_tensors_are_checked_against_the_architecture_before_they_are_materialised() {
    // The shapes come from the pickle, before any tensor is read: a tensor larger than the
    // whole network (an expanded zero-stride tensor is a few bytes on disk and gigabytes in
    // memory) or of another shape than the network's is refused, naming it.
    let device = nn::default_device();
    let dir = tempfile::tempdir().expect("temp dir");
    let small = SdcNetConfig::new(
        "small".into(),
        vec![sdc_engine::nn::SdcBlockConfig::new(3, 4, 3, vec![1])],
    );
    let net = nn::random_weights(&small, 1, &device).expect("init");
    nn::save_weights(dir.path(), &net, &small, false).expect("config.json");
    let pt = dir.path().join("tiny.pt");
    std::fs::copy(root().join("tests/torch/tiny_state_dict.pt"), &pt).expect("copy");
    let msg = nn::load_weights(&pt, None, &device)
        .expect_err("tiny's tensors in a 1-block net")
        .to_string();
    assert!(
        msg.contains("tiny.pt")
            && msg.contains("tensor blocks.")
            && msg.contains("values than the whole"),
        "{msg}"
    );
    // Tiny's tensors for SDC: each fits in SDC, but not in its shapes.
    let fixture = root().join("tests/torch/tiny_state_dict.pt");
    let msg = nn::load_weights(&fixture, Some(&SdcNetConfig::sdc()), &device)
        .expect_err("tiny for sdc")
        .to_string();
    assert!(msg.contains("has shape"), "{msg}");
}
