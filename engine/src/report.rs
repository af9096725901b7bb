//! Writing a run's outputs to a folder: disparity as PFM and colour PNG, the KITTI-coloured
//! error map, and the JSON report. Every file is written atomically; existing files are only
//! replaced when the caller passes `overwrite`.

use std::path::{Path, PathBuf};

use crate::eval::StereoRun;
use crate::io::{self, IoError};
use crate::scene::Scene;
use crate::viz;

/// Writes `disparity.pfm`, `disparity.png`, `error.png` (when GT exists) and `report.json`
/// into `dir` (created if missing). Returns the paths written.
pub fn write_stereo_outputs(
    dir: &Path,
    scene: &Scene,
    run: &StereoRun,
    overwrite: bool,
) -> Result<Vec<PathBuf>, IoError> {
    std::fs::create_dir_all(dir).map_err(|source| IoError::Write {
        path: dir.to_path_buf(),
        source,
    })?;
    let names = ["disparity.pfm", "disparity.png", "error.png", "report.json"];
    // Refuse up front so a run never leaves a half-replaced set of outputs.
    if !overwrite {
        for n in names {
            let p = dir.join(n);
            if p.exists() {
                return Err(IoError::Exists { path: p });
            }
        }
    }
    let mut written = Vec::new();
    let p = dir.join(names[0]);
    io::write_pfm(&p, &run.disparity, overwrite)?;
    written.push(p);
    let range = viz::Range::Fixed {
        min: 0.0,
        max: run.report.max_disp as f32,
    };
    let p = dir.join(names[1]);
    viz::write_png(
        &p,
        &viz::colorize_disparity(&run.disparity, range),
        overwrite,
    )?;
    written.push(p);
    if let Some(gt) = &scene.gt {
        let p = dir.join(names[2]);
        viz::write_png(
            &p,
            &viz::kitti_error_map(&run.disparity, gt, scene.noc.as_ref()),
            overwrite,
        )?;
        written.push(p);
    }
    let p = dir.join(names[3]);
    let json = serde_json::to_vec_pretty(&run.report).map_err(|e| IoError::Write {
        path: p.clone(),
        source: std::io::Error::other(e),
    })?;
    io::write_atomic(&p, &json, overwrite)?;
    written.push(p);
    Ok(written)
}
