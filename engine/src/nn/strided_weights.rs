//! Weights of Table 1's strided baselines in and out.
//!
//! A weights folder holds `model.bpk` (burn's burnpack record of the [`StridedNet`], under its
//! module paths `streams.{s}.convs.{i}.weight|bias` and `streams.{s}.norms.{j}.…`) and
//! `config.json` (the [`StridedNetConfig`] it was built from), as `sdc train --preset l2net`
//! writes them; `--weights` also takes the `.bpk` file with its `config.json` beside it. The
//! architecture decides: weights of another network (an SDC-family one, or another strided
//! baseline) are refused with both architectures named. Every tensor must be present with its
//! shape, none may be left over, and every value must be finite.

use std::path::Path;

use burn::module::{Module, ModuleVisitor, Param};
use burn::store::{BurnpackStore, ModuleSnapshot};
use burn::tensor::{Device, Tensor};

use super::strided::{StridedNet, StridedNetConfig};
use super::weights::NnError;
use crate::io;

fn weights_err(path: &Path, message: impl Into<String>) -> NnError {
    NnError::Weights {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

/// A strided network's layers in a few words: `Conv(k,n,s,p)` per layer, `+BN`, `+Pool`, and
/// `×2 streams` for a central-surround net.
pub fn strided_shape(c: &StridedNetConfig) -> String {
    let layers: Vec<String> = c
        .layers
        .iter()
        .map(|l| {
            format!(
                "Conv({},{},{},{}){}{}",
                l.kernel,
                l.channels,
                l.stride,
                l.padding,
                if l.batch_norm { "+BN" } else { "" },
                if l.pool { "+Pool" } else { "" }
            )
        })
        .collect();
    format!(
        "{}{} on {} px",
        layers.join("-"),
        if c.surround { " x2 streams" } else { "" },
        c.patch
    )
}

/// The architecture of `a` and `b` is the same (everything but the name).
fn same_architecture(a: &StridedNetConfig, b: &StridedNetConfig) -> bool {
    a.layers == b.layers
        && a.patch == b.patch
        && a.surround == b.surround
        && a.ceil_pools == b.ceil_pools
        && a.mean == b.mean
        && a.std == b.std
}

/// Writes `config.json` and `model.bpk` into `dir` (created if needed), atomically per file;
/// existing files are refused unless `overwrite`.
pub fn save_strided_weights(
    dir: &Path,
    net: &StridedNet,
    config: &StridedNetConfig,
    overwrite: bool,
) -> Result<(), NnError> {
    super::weights::save_module(dir, net, config, overwrite)
}

/// The `config.json` at `path` as a strided architecture; one of an SDC-family network (it has
/// `blocks`) is refused naming it and `expected`.
fn read_strided_config(
    path: &Path,
    expected: &StridedNetConfig,
) -> Result<StridedNetConfig, NnError> {
    let bytes = io::read_bytes(path, &io::Limits::default())?;
    let err = |message: String| NnError::Config {
        path: path.to_path_buf(),
        message,
    };
    let value: serde_json::Value =
        serde_json::from_slice(&bytes).map_err(|e| err(e.to_string()))?;
    if value.get("blocks").is_some() {
        let name = value.get("name").and_then(|n| n.as_str()).unwrap_or("?");
        return Err(err(format!(
            "describes the SDC-family network `{name}` (stride-1 blocks), not the strided `{}` \
             ({})",
            expected.name,
            strided_shape(expected)
        )));
    }
    let config: StridedNetConfig = serde_json::from_value(value).map_err(|e| err(e.to_string()))?;
    if config.layers.is_empty() || config.patch == 0 {
        return Err(err("a strided network needs layers and a patch side".into()));
    }
    Ok(config)
}

/// Refuses the `config.json` at `path` unless it describes `expected`'s architecture (both
/// networks named).
pub fn check_strided_config(path: &Path, expected: &StridedNetConfig) -> Result<(), NnError> {
    let c = read_strided_config(path, expected)?;
    if !same_architecture(&c, expected) {
        return Err(NnError::Config {
            path: path.to_path_buf(),
            message: format!(
                "describes network `{}` ({}), not the requested `{}` ({})",
                c.name,
                strided_shape(&c),
                expected.name,
                strided_shape(expected)
            ),
        });
    }
    Ok(())
}

/// Loads the weights of the strided network `expected` from a folder (`model.bpk` +
/// `config.json`) or a `.bpk` file (module docs). Without a `config.json`, the file must hold
/// `expected`'s tensors.
pub fn load_strided_weights(
    path: &Path,
    expected: &StridedNetConfig,
    device: &Device,
) -> Result<StridedNet, NnError> {
    let (file, config_path) = super::weights::weights_files(path)?;
    if io::extension(&file) != "bpk" {
        return Err(weights_err(
            &file,
            format!(
                "unknown weights format for the strided `{}` (expected a .bpk file or a folder)",
                expected.name
            ),
        ));
    }
    if config_path.is_file() {
        check_strided_config(&config_path, expected)?;
    }
    super::weights::check_file_size(&file, expected.num_params())?;
    let bytes = io::read_bytes(&file, &io::Limits::default())?;
    let mut store = BurnpackStore::from_bytes(Some(burn::tensor::Bytes::from_bytes_vec(bytes)));
    let mut net = expected.init_seeded(device, 0);
    let not_its = |detail: String| {
        let mut detail = detail.replace('\n', " ");
        if detail.len() > 300 {
            let mut cut = 300;
            while !detail.is_char_boundary(cut) {
                cut -= 1;
            }
            detail.truncate(cut);
            detail.push('…');
        }
        weights_err(
            &file,
            format!("not the weights of `{}`: {detail}", expected.name),
        )
    };
    let result = net
        .load_from(&mut store)
        .map_err(|e| not_its(e.to_string()))?;
    if let Some(problems) = super::weights::applied_problems(&result) {
        return Err(not_its(problems));
    }
    check_finite_params(&net, &file)?;
    Ok(net)
}

/// Refuses a module with a NaN or infinite float parameter (batch-norm statistics included),
/// naming the tensor by its module path and the first bad index.
pub fn check_finite_params<M: Module>(net: &M, label: &Path) -> Result<(), NnError> {
    #[derive(Default)]
    struct Finite {
        path: Vec<String>,
        bad: Option<String>,
    }
    impl ModuleVisitor for Finite {
        fn enter_module(&mut self, name: &str, _container: &str) {
            self.path.push(name.to_string());
        }
        fn exit_module(&mut self, _name: &str, _container: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if self.bad.is_some() {
                return;
            }
            let values = param
                .val()
                .into_data()
                .convert::<f32>()
                .try_to_vec::<f32>()
                .unwrap_or_default();
            if let Some((i, v)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
                let name = self
                    .path
                    .iter()
                    .filter(|p| !p.is_empty())
                    .cloned()
                    .collect::<Vec<_>>()
                    .join(".");
                self.bad = Some(format!(
                    "tensor {name} holds {v} at index {i} (weights must be finite)"
                ));
            }
        }
    }
    let mut v = Finite::default();
    net.visit(&mut v);
    match v.bad {
        Some(message) => Err(weights_err(label, message)),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::Image;
    use crate::nn::{SdcNetConfig, StridedDense};

    fn describe(config: &StridedNetConfig, net: StridedNet) -> Result<Image<f32>, NnError> {
        let (w, h) = (48, 40);
        let data: Vec<f32> = (0..w * h * 3)
            .map(|i| ((i * 37 % 101) as f32) / 100.0)
            .collect();
        let img =
            Image::from_vec(w, h, 3, data).map_err(|e| NnError::InvalidConfig(e.to_string()))?;
        StridedDense::new(config.clone(), net, crate::nn::default_device()).describe(&img)
    }

    #[test]
    fn strided_weights_round_trip_and_refuse_other_architectures(
    ) -> Result<(), Box<dyn std::error::Error>> {
        let device = crate::nn::default_device();
        let dir = tempfile::tempdir()?;
        for name in StridedNetConfig::PRESETS {
            let config = StridedNetConfig::preset(name).ok_or("preset")?;
            let net = config.init_seeded(&device, 3);
            let want = describe(&config, net.clone())?;
            let out = dir.path().join(name);
            save_strided_weights(&out, &net, &config, false)?;
            // Not overwritten unasked.
            assert!(save_strided_weights(&out, &net, &config, false).is_err());
            let loaded = load_strided_weights(&out, &config, &device)?;
            assert_eq!(
                describe(&config, loaded)?.as_slice(),
                want.as_slice(),
                "{name}"
            );
            // The .bpk file with its config.json beside it.
            load_strided_weights(&out.join("model.bpk"), &config, &device)?;
        }
        // Another strided net's weights: both named.
        let l2 = StridedNetConfig::l2net();
        let e = load_strided_weights(&dir.path().join("ffcnn"), &l2, &device)
            .expect_err("ffcnn weights for l2net");
        let msg = e.to_string();
        assert!(msg.contains("`ffcnn`") && msg.contains("`l2net`"), "{msg}");
        // Without the config.json, the tensors decide.
        std::fs::remove_file(dir.path().join("ffcnn/config.json"))?;
        let e = load_strided_weights(&dir.path().join("ffcnn"), &l2, &device)
            .expect_err("ffcnn tensors for l2net");
        assert!(e.to_string().contains("not the weights of `l2net`"), "{e}");
        // An SDC-family folder: both named.
        let sdc = dir.path().join("sdc");
        let tiny = SdcNetConfig::tiny();
        crate::nn::save_weights(&sdc, &tiny.init_seeded(&device, 1), &tiny, false)?;
        let e = load_strided_weights(&sdc, &l2, &device).expect_err("tiny weights for l2net");
        let msg = e.to_string();
        assert!(msg.contains("`tiny`") && msg.contains("`l2net`"), "{msg}");
        Ok(())
    }

    #[test]
    fn non_finite_strided_weights_are_refused_by_name() -> Result<(), Box<dyn std::error::Error>> {
        let device = crate::nn::default_device();
        let config = StridedNetConfig::patchbatch();
        let mut net = config.init_seeded(&device, 3);
        let w = net.streams[0].convs[1].weight.val();
        let mut values = crate::nn::model::to_vec(w.clone().flatten(0, 3));
        values[7] = f32::NAN;
        let shape = w.dims();
        let bad = Tensor::<4>::from_data(burn::tensor::TensorData::new(values, shape), &device);
        net.streams[0].convs[1].weight = Param::from_tensor(bad);
        let dir = tempfile::tempdir()?;
        save_strided_weights(dir.path(), &net, &config, false)?;
        let e = load_strided_weights(dir.path(), &config, &device).expect_err("NaN");
        let msg = e.to_string();
        assert!(
            msg.contains("streams.0.convs.1.weight") && msg.contains("index 7"),
            "{msg}"
        );
        Ok(())
    }
}
