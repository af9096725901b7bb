//! Weights that ship with the product, embedded in the binary so `--descriptor tiny` and
//! `--descriptor sdc` work from any folder with no download: `assets/weights/<preset>/`
//! (model.bpk + config.json, with TRAINING.md saying how they were made). Only presets that
//! have trained weights are listed; the others fall back to seeded random weights (and say so).

use std::path::Path;

use burn::tensor::Device;

use super::model::{SdcNet, SdcNetConfig};
use super::weights::{load_burnpack_bytes, NnError};

const TINY_MODEL: &[u8] = include_bytes!("../../../assets/weights/tiny/model.bpk");
const TINY_CONFIG: &str = include_str!("../../../assets/weights/tiny/config.json");
const SDC_MODEL: &[u8] = include_bytes!("../../../assets/weights/sdc/model.bpk");
const SDC_CONFIG: &str = include_str!("../../../assets/weights/sdc/config.json");

/// Embedded `(model.bpk, config.json)` of `preset`, if trained weights ship for it.
pub fn shipped_files(preset: &str) -> Option<(&'static [u8], &'static str)> {
    match preset {
        "tiny" => Some((TINY_MODEL, TINY_CONFIG)),
        "sdc" => Some((SDC_MODEL, SDC_CONFIG)),
        _ => None,
    }
}

/// The shipped network of `preset` and a description for reports, or `None` when no trained
/// weights ship for it.
pub fn shipped_weights(
    preset: &str,
    device: &Device,
) -> Option<Result<(SdcNet, SdcNetConfig, String), NnError>> {
    let (model, config) = shipped_files(preset)?;
    let label = format!("shipped (assets/weights/{preset})");
    let path = Path::new("assets/weights").join(preset).join("model.bpk");
    Some((|| {
        let config: SdcNetConfig = serde_json::from_str(config).map_err(|e| NnError::Config {
            path: path.with_file_name("config.json"),
            message: e.to_string(),
        })?;
        let net = load_burnpack_bytes(model.to_vec(), &config, &path, device)?;
        Ok((net, config, label))
    })())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_tiny_loads_and_matches_its_preset() {
        let device = crate::nn::default_device();
        let (_, config, label) = shipped_weights("tiny", &device)
            .expect("tiny ships")
            .expect("loads");
        assert_eq!(config.blocks, SdcNetConfig::tiny().blocks);
        assert!(label.contains("shipped"));
        assert!(shipped_weights("nonexistent", &device).is_none());
    }
}
