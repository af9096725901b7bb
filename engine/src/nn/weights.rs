//! Weights in and out.
//!
//! A weights folder holds `model.bpk` (burn's native burnpack record of the [`SdcNet`]) and
//! `config.json` (the [`SdcNetConfig`] it was built from). `--weights` also accepts a `.bpk`
//! file with `config.json` beside it, and PyTorch (`.pt` / `.pth` state_dict) or `.safetensors`
//! files whose tensor names follow our module paths (`blocks.{i}.convs.{j}.weight|bias`, see
//! `tests/torch/make_state_dict.py`); their architecture comes from a `config.json` beside them
//! or from the preset the caller names. Every tensor must be present with the right shape and no
//! extra tensor may be left over: a corrupt, truncated or mismatched file is an error.

use std::path::{Path, PathBuf};

use burn::store::{BurnpackStore, ModuleSnapshot, PytorchStore, SafetensorsStore};
use burn::tensor::Device;
use thiserror::Error;

use super::model::{SdcNet, SdcNetConfig};
use crate::io;

/// Errors loading or saving weights; each names the file.
#[derive(Debug, Error)]
pub enum NnError {
    #[error("{path}: {message}")]
    Weights { path: PathBuf, message: String },
    #[error("{path}: bad network config: {message}")]
    Config { path: PathBuf, message: String },
    #[error("invalid network config: {0}")]
    InvalidConfig(String),
    #[error(transparent)]
    Io(#[from] io::IoError),
    #[error(transparent)]
    OverBudget(#[from] crate::budget::OverBudget),
    /// A training run that cannot go on (no triplet to train on, say).
    #[error("{0}")]
    Training(String),
    /// A non-finite loss or gradient: the step was not applied.
    #[error("training diverged at step {step}: {what} (the last checkpoint holds the last finite weights; lower --lr or check the --init weights)")]
    Diverged { step: usize, what: String },
}

fn weights_err(path: &Path, message: impl Into<String>) -> NnError {
    NnError::Weights {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

/// A network with weights drawn from burn's initialisers under a fixed seed.
pub fn random_weights(
    config: &SdcNetConfig,
    seed: u64,
    device: &Device,
) -> Result<SdcNet, NnError> {
    config.validate().map_err(NnError::InvalidConfig)?;
    Ok(config.init_seeded(device, seed))
}

/// The element-wise mean of networks of one architecture: checkpoints of one run averaged
/// (stochastic weight averaging, Izmailov et al. 2018) land in a flatter region of the loss than
/// any one of them, and smooth out the step-to-step noise of a run whose learning rate is still
/// high. Every network must have the same blocks, convolutions and tensor shapes as the first.
pub fn average_weights(nets: &[SdcNet]) -> Result<SdcNet, NnError> {
    let Some(first) = nets.first() else {
        return Err(NnError::InvalidConfig("no networks to average".into()));
    };
    let shapes = |n: &SdcNet| -> Vec<(Vec<usize>, Option<Vec<usize>>)> {
        n.blocks
            .iter()
            .flat_map(|b| &b.convs)
            .map(|c| {
                (
                    c.weight.val().dims().to_vec(),
                    c.bias.as_ref().map(|b| b.val().dims().to_vec()),
                )
            })
            .collect()
    };
    let reference = shapes(first);
    if let Some(i) = nets.iter().position(|n| shapes(n) != reference) {
        return Err(NnError::InvalidConfig(format!(
            "network {} of {} has other layers or tensor shapes than the first",
            i + 1,
            nets.len()
        )));
    }
    let scale = 1.0 / nets.len() as f32;
    let mut out = first.clone();
    for (bi, block) in out.blocks.iter_mut().enumerate() {
        for (ci, conv) in block.convs.iter_mut().enumerate() {
            let mut w = conv.weight.val();
            let mut bias = conv.bias.as_ref().map(|b| b.val());
            for n in &nets[1..] {
                let other = &n.blocks[bi].convs[ci];
                w = w + other.weight.val();
                if let (Some(acc), Some(ob)) = (bias.as_mut(), other.bias.as_ref()) {
                    *acc = acc.clone() + ob.val();
                }
            }
            conv.weight = burn::module::Param::from_tensor(w.mul_scalar(scale));
            if let Some(acc) = bias {
                conv.bias = Some(burn::module::Param::from_tensor(acc.mul_scalar(scale)));
            }
        }
    }
    Ok(out)
}

/// Writes `config.json` and `model.bpk` into `dir` (created if needed), atomically per file.
pub fn save_weights(
    dir: &Path,
    net: &SdcNet,
    config: &SdcNetConfig,
    overwrite: bool,
) -> Result<(), NnError> {
    save_module(dir, net, config, overwrite)
}

/// Writes any network's `model.bpk` (burnpack) and `config.json` (`config` as JSON) into
/// `dir` (created if needed), atomically per file; existing files are refused unless
/// `overwrite`.
pub(crate) fn save_module<M: burn::module::Module, C: serde::Serialize>(
    dir: &Path,
    net: &M,
    config: &C,
    overwrite: bool,
) -> Result<(), NnError> {
    std::fs::create_dir_all(dir).map_err(|source| io::IoError::Write {
        path: dir.to_path_buf(),
        source,
    })?;
    let model = dir.join("model.bpk");
    let cfg = dir.join("config.json");
    if !overwrite {
        for p in [&model, &cfg] {
            if p.exists() {
                return Err(io::IoError::Exists { path: p.clone() }.into());
            }
        }
    }
    let mut store = BurnpackStore::from_bytes(None);
    net.save_into(&mut store)
        .map_err(|e| weights_err(&model, format!("cannot serialise: {e}")))?;
    let bytes = store
        .get_bytes()
        .map_err(|e| weights_err(&model, format!("cannot serialise: {e}")))?;
    io::write_atomic(&model, &bytes, overwrite)?;
    let json = serde_json::to_vec_pretty(config)
        .map_err(|e| weights_err(&cfg, format!("cannot serialise: {e}")))?;
    io::write_atomic(&cfg, &json, overwrite)?;
    Ok(())
}

/// The metadata key of [`safetensors_bytes`] that holds the architecture (`config.json`'s
/// JSON).
pub const SAFETENSORS_CONFIG_KEY: &str = "sdc_config";

/// The weights as safetensors: one `F32` tensor per parameter under the module paths
/// (`blocks.{i}.convs.{j}.weight` in PyTorch's `[out, in, k, k]` layout, `….bias`), so
/// `bench/sdc_torch.py`'s module loads them with `load_state_dict`, and `--weights` reads them
/// back; the architecture (`config.json`'s JSON) in the metadata key
/// [`SAFETENSORS_CONFIG_KEY`].
pub fn safetensors_bytes(net: &SdcNet, config: &SdcNetConfig) -> Result<Vec<u8>, NnError> {
    let label = Path::new("safetensors");
    let json = serde_json::to_string(config)
        .map_err(|e| weights_err(label, format!("cannot serialise the config: {e}")))?;
    let mut store = SafetensorsStore::from_bytes(None).metadata(SAFETENSORS_CONFIG_KEY, json);
    net.save_into(&mut store)
        .map_err(|e| weights_err(label, format!("cannot serialise: {e}")))?;
    store
        .get_bytes()
        .map_err(|e| weights_err(label, format!("cannot serialise: {e}")))
}

/// Writes [`safetensors_bytes`] to `path`, atomically.
pub fn save_safetensors(
    path: &Path,
    net: &SdcNet,
    config: &SdcNetConfig,
    overwrite: bool,
) -> Result<(), NnError> {
    let bytes = safetensors_bytes(net, config)?;
    io::write_atomic(path, &bytes, overwrite)?;
    Ok(())
}

/// Reads an [`SdcNetConfig`] from a `config.json`.
pub fn read_config(path: &Path) -> Result<SdcNetConfig, NnError> {
    let bytes = io::read_bytes(path, &io::Limits::default())?;
    parse_config(&bytes, path)
}

/// Parses and validates a `config.json`'s bytes (`path` names them in errors).
pub fn parse_config(bytes: &[u8], path: &Path) -> Result<SdcNetConfig, NnError> {
    if let Some(name) = strided_name(bytes) {
        return Err(NnError::Config {
            path: path.to_path_buf(),
            message: format!(
                "describes the strided network `{name}`, not an SDC-family one ({}): load it \
                 with --descriptor {name}",
                SdcNetConfig::PRESETS.join(", ")
            ),
        });
    }
    let config: SdcNetConfig = serde_json::from_slice(bytes).map_err(|e| NnError::Config {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    config.validate().map_err(|message| NnError::Config {
        path: path.to_path_buf(),
        message,
    })?;
    Ok(config)
}

/// The name in a strided network's `config.json` (it has `layers` and a `patch` side, not
/// `blocks`), if `bytes` is one.
fn strided_name(bytes: &[u8]) -> Option<String> {
    let v: serde_json::Value = serde_json::from_slice(bytes).ok()?;
    if v.get("blocks").is_some() || v.get("layers").is_none() || v.get("patch").is_none() {
        return None;
    }
    Some(
        v.get("name")
            .and_then(|n| n.as_str())
            .unwrap_or("?")
            .to_string(),
    )
}

/// A network's shape in a few words: per block the output channels and dilations, `shared`
/// for Tiny's one kernel per block.
fn shape(c: &SdcNetConfig) -> String {
    let blocks: Vec<String> = c
        .blocks
        .iter()
        .map(|b| {
            let d: Vec<String> = b.dilations.iter().map(|d| d.to_string()).collect();
            format!(
                "{}x{}{} d{}",
                b.dilations.len(),
                b.branch_channels,
                if b.share_weights { " shared" } else { "" },
                d.join("/")
            )
        })
        .collect();
    format!("[{}]", blocks.join(", "))
}

/// The weights file and the `config.json` beside it for `path` (a weights folder, or a
/// file); errs when the weights file is missing.
pub(crate) fn weights_files(path: &Path) -> Result<(PathBuf, PathBuf), NnError> {
    let (file, config) = if path.is_dir() {
        (path.join("model.bpk"), path.join("config.json"))
    } else {
        (path.to_path_buf(), path.with_file_name("config.json"))
    };
    if !file.is_file() {
        return Err(weights_err(&file, "no such weights file"));
    }
    Ok((file, config))
}

/// Refuses a weights file far larger than a network of `params` parameters needs, before it
/// is read into memory.
pub(crate) fn check_file_size(file: &Path, params: usize) -> Result<(), NnError> {
    let size = std::fs::metadata(file)
        .map_err(|source| io::IoError::Read {
            path: file.to_path_buf(),
            source,
        })?
        .len();
    if size > params as u64 * 8 + (64 << 20) {
        return Err(weights_err(
            file,
            format!("{size} bytes is far more than a {params}-parameter network needs"),
        ));
    }
    Ok(())
}

/// Loads weights (see the module docs for the accepted forms). `preset` gives the architecture
/// for files without a `config.json` beside them; when both exist they must agree.
pub fn load_weights(
    path: &Path,
    preset: Option<&SdcNetConfig>,
    device: &Device,
) -> Result<(SdcNet, SdcNetConfig), NnError> {
    let (file, config_path) = weights_files(path)?;
    let config = if config_path.is_file() {
        let bytes = io::read_bytes(&config_path, &io::Limits::default())?;
        if let (Some(p), Some(name)) = (preset, strided_name(&bytes)) {
            return Err(NnError::Config {
                path: config_path,
                message: format!(
                    "describes the strided network `{name}`, not the requested `{}` (an \
                     SDC-family network: blocks {})",
                    p.name,
                    shape(p)
                ),
            });
        }
        let c = parse_config(&bytes, &config_path)?;
        if let Some(p) = preset {
            if p.blocks != c.blocks {
                // The architecture decides, not the name: say what differs.
                let named = if c.name == p.name {
                    format!("is named `{}` but is not its architecture", c.name)
                } else {
                    format!(
                        "describes network `{}`, not the requested `{}`",
                        c.name, p.name
                    )
                };
                return Err(NnError::Config {
                    path: config_path,
                    message: format!(
                        "{named}: blocks {} here, {} in `{}`",
                        shape(&c),
                        shape(p),
                        p.name
                    ),
                });
            }
            // The architecture decides the label too: Tiny's blocks under the name `sdc` are
            // Tiny.
            let mut c = c;
            c.name.clone_from(&p.name);
            c
        } else {
            // Without a requested architecture, a preset's blocks carry the preset's name.
            let mut c = c;
            if let Some(p) = SdcNetConfig::PRESETS
                .iter()
                .filter_map(|n| SdcNetConfig::preset(n))
                .find(|p| p.blocks == c.blocks)
            {
                c.name = p.name;
            }
            c
        }
    } else {
        preset.cloned().ok_or_else(|| {
            weights_err(
                &file,
                "no config.json beside the weights: name the architecture (--descriptor sdc|tiny|dilnet|largenet)",
            )
        })?
    };
    config.validate().map_err(NnError::InvalidConfig)?;
    let mut net = config.init(device);
    check_file_size(&file, config.num_params())?;
    let result = match io::extension(&file).as_str() {
        "bpk" => {
            let bytes = io::read_bytes(&file, &io::Limits::default())?;
            return load_burnpack_bytes(bytes, &config, &file, device).map(|n| (n, config));
        }
        "safetensors" => {
            let bytes = io::read_bytes(&file, &io::Limits::default())?;
            return load_safetensors_bytes(bytes, &config, &file, device).map(|n| (n, config));
        }
        "pt" | "pth" => {
            check_pt_shapes(&file, &net)?;
            let mut store = PytorchStore::from_file(&file);
            net.load_from(&mut store).map_err(|e| weights_err(&file, e.to_string()))?
        }
        other => {
            return Err(weights_err(
                &file,
                format!("unknown weights format `.{other}` (expected .bpk, .safetensors, .pt, .pth or a folder)"),
            ))
        }
    };
    check_applied(&result, &file)?;
    check_finite(&net, &file)?;
    Ok((net, config))
}

fn check_applied(result: &burn::store::ApplyResult, file: &Path) -> Result<(), NnError> {
    applied_problems(result).map_or(Ok(()), |p| Err(weights_err(file, p)))
}

/// What a load left missing, unexpected or malformed, in one line (`None`: nothing).
pub(crate) fn applied_problems(result: &burn::store::ApplyResult) -> Option<String> {
    if result.errors.is_empty() && result.missing.is_empty() && result.unused.is_empty() {
        return None;
    }
    let mut parts = Vec::new();
    if !result.missing.is_empty() {
        let names: Vec<&str> = result.missing.iter().map(|(p, _)| p.as_str()).collect();
        parts.push(format!("missing tensors {names:?}"));
    }
    if !result.unused.is_empty() {
        parts.push(format!("unexpected tensors {:?}", result.unused));
    }
    for e in &result.errors {
        parts.push(e.to_string());
    }
    Some(parts.join("; ").replace('\n', " "))
}

/// A network of architecture `config` with weights from burnpack `bytes` (`label` names their
/// origin in errors).
pub fn load_burnpack_bytes(
    bytes: Vec<u8>,
    config: &SdcNetConfig,
    label: &Path,
    device: &Device,
) -> Result<SdcNet, NnError> {
    let store = BurnpackStore::from_bytes(Some(burn::tensor::Bytes::from_bytes_vec(bytes)));
    load_from_store(store, config, label, device)
}

/// A network of architecture `config` with weights from safetensors `bytes` (`label` names
/// their origin in errors).
pub fn load_safetensors_bytes(
    bytes: Vec<u8>,
    config: &SdcNetConfig,
    label: &Path,
    device: &Device,
) -> Result<SdcNet, NnError> {
    load_from_store(
        SafetensorsStore::from_bytes(Some(bytes)),
        config,
        label,
        device,
    )
}

/// A network of architecture `config` with every tensor from `store`, or an error naming
/// `label` and what is missing, unexpected or malformed.
fn load_from_store<S>(
    mut store: S,
    config: &SdcNetConfig,
    label: &Path,
    device: &Device,
) -> Result<SdcNet, NnError>
where
    S: burn::store::ModuleStore,
    S::Error: std::fmt::Display,
{
    config.validate().map_err(NnError::InvalidConfig)?;
    let mut net = config.init(device);
    let result = net
        .load_from(&mut store)
        .map_err(|e| weights_err(label, e.to_string()))?;
    check_applied(&result, label)?;
    check_finite(&net, label)?;
    Ok(net)
}

/// Checks a `.pt` file's tensors against `net`'s before anything is materialised (the reader
/// only parses the pickle): a tensor named like one of the network's must have its shape, and
/// no tensor may hold more values than the whole network (an expanded zero-stride tensor of a
/// few bytes on disk would otherwise be materialised to gigabytes, past any memory budget).
fn check_pt_shapes(file: &Path, net: &SdcNet) -> Result<(), NnError> {
    let reader = pytorch_reader::PytorchReader::new(file)
        .map_err(|e| weights_err(file, format!("not a readable PyTorch file: {e}")))?;
    let mut expected = std::collections::HashMap::new();
    let mut total = 0usize;
    for (bi, b) in net.blocks.iter().enumerate() {
        for (ci, c) in b.convs.iter().enumerate() {
            let w = c.weight.val().dims().to_vec();
            total += w.iter().product::<usize>();
            expected.insert(format!("blocks.{bi}.convs.{ci}.weight"), w);
            if let Some(bias) = &c.bias {
                let d = bias.val().dims().to_vec();
                total += d.iter().product::<usize>();
                expected.insert(format!("blocks.{bi}.convs.{ci}.bias"), d);
            }
        }
    }
    let mut names: Vec<&String> = reader.tensors().keys().collect();
    names.sort();
    let tensors: Vec<(&String, &pytorch_reader::Tensor)> = names
        .into_iter()
        .filter_map(|n| reader.get(n).map(|t| (n, t)))
        .collect();
    for (name, t) in &tensors {
        let n = t.shape().iter().try_fold(1usize, |a, &d| a.checked_mul(d));
        if n.is_none_or(|n| n > total) {
            return Err(weights_err(
                file,
                format!(
                    "tensor {name} of shape {:?} holds more values than the whole {total}-parameter network",
                    t.shape()
                ),
            ));
        }
    }
    for (name, t) in tensors {
        if let Some(want) = expected.get(name.as_str()) {
            if t.shape() != want.as_slice() {
                return Err(weights_err(
                    file,
                    format!(
                        "tensor {name} has shape {:?}, the architecture's is {want:?}",
                        t.shape()
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// Refuses a network with a NaN or infinite parameter, naming the tensor (`blocks.B.convs.C.
/// weight` or `.bias`, burn's module path) and the first bad index: such weights make every
/// descriptor NaN, and every result silently empty.
pub fn check_finite(net: &SdcNet, label: &Path) -> Result<(), NnError> {
    for (bi, b) in net.blocks.iter().enumerate() {
        for (ci, c) in b.convs.iter().enumerate() {
            let tensors = [
                (
                    "weight",
                    Some(super::model::to_vec(c.weight.val().flatten(0, 3))),
                ),
                (
                    "bias",
                    c.bias.as_ref().map(|b| super::model::to_vec(b.val())),
                ),
            ];
            for (what, values) in tensors {
                let Some(values) = values else { continue };
                if let Some((i, v)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
                    return Err(weights_err(
                        label,
                        format!("tensor blocks.{bi}.convs.{ci}.{what} holds {v} at index {i} (weights must be finite)"),
                    ));
                }
            }
        }
    }
    Ok(())
}
