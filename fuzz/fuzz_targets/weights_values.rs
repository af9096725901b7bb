#![no_main]
//! The weights loaders on valid Tiny files whose values and bytes the fuzzer rewrites
//! (seeds: `python3 fuzz/seeds/make_seeds.py`, which also writes the non-finite and the
//! expanded-tensor cases). Property: a load either fails with an error, or gives a network
//! whose every weight is finite; never a panic, never an allocation by a lying shape.
//!
//! Input: pairs of (u32 offset, 4 bytes), each written into the file at offset modulo its
//! length; the first byte picks the file (even: safetensors, odd: the `.pt` zip).
use libfuzzer_sys::fuzz_target;
use sdc_engine::nn::weights::{load_safetensors_bytes, load_weights, safetensors_bytes};
use sdc_engine::nn::SdcNetConfig;

const SAFETENSORS: &[u8] = include_bytes!("../../tests/torch/tiny_state_dict.safetensors");
const PT: &[u8] = include_bytes!("../../tests/torch/tiny_state_dict.pt");

fuzz_target!(|data: &[u8]| {
    let Some((&pick, edits)) = data.split_first() else { return };
    let mut file = if pick % 2 == 0 { SAFETENSORS.to_vec() } else { PT.to_vec() };
    for e in edits.chunks_exact(8) {
        let at = u32::from_le_bytes([e[0], e[1], e[2], e[3]]) as usize % (file.len() - 4);
        file[at..at + 4].copy_from_slice(&e[4..8]);
    }
    let device = sdc_engine::nn::default_device();
    let config = SdcNetConfig::tiny();
    let label = std::path::Path::new("fuzz-input");
    let net = if pick % 2 == 0 {
        load_safetensors_bytes(file, &config, label, &device).ok()
    } else {
        let dir = std::env::temp_dir().join(format!("sdc-fuzz-values-{}", std::process::id()));
        let f = dir.join("model.pt");
        if std::fs::create_dir_all(&dir).is_err() || std::fs::write(&f, &file).is_err() {
            return;
        }
        load_weights(&f, Some(&config), &device).ok().map(|(net, _)| net)
    };
    if let Some(net) = net {
        // Every value of the loaded network is finite.
        let bytes = safetensors_bytes(&net, &config).expect("a loaded net serialises");
        let header = 8 + u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes")) as usize;
        for v in bytes[header..].chunks_exact(4) {
            let v = f32::from_le_bytes([v[0], v[1], v[2], v[3]]);
            assert!(v.is_finite(), "a loaded weight is {v}");
        }
    }
});
