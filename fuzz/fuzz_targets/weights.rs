#![no_main]
//! The weights readers on arbitrary bytes: burnpack, safetensors, a PyTorch `.pt` header and
//! `config.json`. Each must return an error, never panic or allocate by a lying header.
use libfuzzer_sys::fuzz_target;
use sdc_engine::nn::weights::{load_burnpack_bytes, load_safetensors_bytes, load_weights, parse_config};
use sdc_engine::nn::SdcNetConfig;

fuzz_target!(|data: &[u8]| {
    let device = sdc_engine::nn::default_device();
    let Some(config) = SdcNetConfig::preset("tiny") else { return };
    let label = std::path::Path::new("fuzz-input");
    let _ = load_burnpack_bytes(data.to_vec(), &config, label, &device);
    let _ = load_safetensors_bytes(data.to_vec(), &config, label, &device);
    let _ = parse_config(data, label);
    let dir = std::env::temp_dir().join(format!("sdc-fuzz-weights-{}", std::process::id()));
    if std::fs::create_dir_all(&dir).is_ok() {
        let f = dir.join("model.pt");
        if std::fs::write(&f, data).is_ok() {
            let _ = load_weights(&f, Some(&config), &device);
        }
    }
});
