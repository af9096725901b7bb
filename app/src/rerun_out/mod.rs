//! Streaming results to the Rerun viewer (cargo feature `rerun`, on by default): input images,
//! ground truth, feature PCA, disparity and error maps, cost curves, and metrics as scalars
//! (training streams its loss the same way). A recording can be saved (`--rerun-save`), sent
//! to a viewer it spawns (`--rerun`, needs `rerun` on the PATH: `pip install rerun-sdk==0.36.3`),
//! or to a running viewer (`--rerun-connect URL`).
//!
//! Always compiled: the targets and arguments are here whether or not the SDK is; without the
//! `rerun` feature [`RerunLog`] is a stand-in whose `open` fails with what to rebuild and whose
//! other methods do nothing, so callers need no `cfg`.

use std::path::PathBuf;

use anyhow::{bail, Result};

#[cfg(feature = "rerun")]
mod log;
#[cfg(feature = "rerun")]
pub use log::RerunLog;

/// Where a Rerun recording goes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RerunTarget {
    /// Spawn a viewer (the `rerun` binary) and stream to it.
    Spawn,
    /// Save to an `.rrd` file.
    Save(PathBuf),
    /// Stream to a running viewer, e.g. `rerun+http://127.0.0.1:9876/proxy`.
    Connect(String),
}

/// Streaming to the Rerun viewer (needs the `rerun` cargo feature, on by default).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct RerunArgs {
    /// Stream results to a Rerun viewer spawned for it (`rerun` on the PATH: `pip install
    /// rerun-sdk==0.36.3`).
    #[arg(long, conflicts_with_all = ["rerun_save", "rerun_connect"])]
    pub rerun: bool,
    /// Save a Rerun recording (.rrd).
    #[arg(long, value_name = "FILE.rrd", conflicts_with = "rerun_connect")]
    pub rerun_save: Option<PathBuf>,
    /// Stream to a running Rerun viewer, e.g. rerun+http://127.0.0.1:9876/proxy.
    #[arg(long, value_name = "URL")]
    pub rerun_connect: Option<String>,
}

impl RerunArgs {
    /// The chosen target; refuses to replace an existing recording unless `overwrite`.
    pub fn target(&self, overwrite: bool) -> Result<Option<RerunTarget>> {
        let t = if self.rerun {
            Some(RerunTarget::Spawn)
        } else if let Some(p) = &self.rerun_save {
            if p.is_dir() {
                bail!(
                    "{}: is a folder; --rerun-save needs a file such as run.rrd",
                    p.display()
                );
            }
            if p.exists() && !overwrite {
                bail!("{}: exists (pass --overwrite to replace it)", p.display());
            }
            Some(RerunTarget::Save(p.clone()))
        } else {
            self.rerun_connect.clone().map(RerunTarget::Connect)
        };
        if t.is_some() && !cfg!(feature = "rerun") {
            bail!("this sdc was built without the `rerun` feature (cargo build --features rerun)");
        }
        Ok(t)
    }
}

/// The stand-in without the `rerun` feature.
#[cfg(not(feature = "rerun"))]
#[derive(Debug, Clone)]
pub struct RerunLog;

#[cfg(not(feature = "rerun"))]
impl RerunLog {
    pub fn open(_app_id: &'static str, _target: &RerunTarget) -> Result<Self> {
        bail!("this sdc was built without the `rerun` feature (cargo build --features rerun)")
    }
    pub fn flush(&self) {}
    pub fn scene(&self, _scene: &sdc_engine::scene::Scene) {}
    pub fn described(&self, _d: &crate::compute::Described) {}
    pub fn matched(&self, _m: &crate::compute::Matched) {}
    pub fn scene_flow(&self, _s: &crate::compute::SceneFlowResult) {}
    pub fn cost_curve(&self, _descriptor: &str, _pixel: (usize, usize), _costs: &[f32]) {}
    pub fn train_step(&self, _step: usize, _values: &[(&str, f64)]) {}
}
