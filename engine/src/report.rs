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
    let names = ["disparity.pfm", "disparity.png", "error.png", "report.json"];
    prepare_dir(dir, &names, overwrite)?;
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
    written.push(write_json(&dir.join(names[3]), &run.report, overwrite)?);
    Ok(written)
}

/// Creates `dir` and, unless `overwrite`, refuses up front when any of `names` exists there, so
/// a run never leaves a half-replaced set of outputs.
fn prepare_dir(dir: &Path, names: &[impl AsRef<Path>], overwrite: bool) -> Result<(), IoError> {
    std::fs::create_dir_all(dir).map_err(|source| IoError::Write {
        path: dir.to_path_buf(),
        source,
    })?;
    if !overwrite {
        for n in names {
            let p = dir.join(n);
            if p.exists() {
                return Err(IoError::Exists { path: p });
            }
        }
    }
    Ok(())
}

/// Writes `value` as pretty JSON, atomically; returns the path.
fn write_json(
    p: &Path,
    value: &impl serde::Serialize,
    overwrite: bool,
) -> Result<PathBuf, IoError> {
    let json = serde_json::to_vec_pretty(value).map_err(|e| IoError::Write {
        path: p.to_path_buf(),
        source: std::io::Error::other(e),
    })?;
    io::write_atomic(p, &json, overwrite)?;
    Ok(p.to_path_buf())
}

/// Writes a flow run's outputs into `dir` (created if missing): per stage (`matching`,
/// `filtered` where the matcher has it, `interpolated`) the flow as `.flo`, its colour-wheel
/// PNG and, with GT, the KITTI error map; `ground_truth.png`; `matches.txt` (the interpolated
/// matches, `x1 y1 x2 y2` per line); and `report.json`. The colour wheel is scaled to the GT's
/// largest motion (else the interpolated field's) so all stages compare. Returns the paths.
pub fn write_flow_outputs(
    dir: &Path,
    scene: &Scene,
    run: &crate::flow_eval::FlowRun,
    overwrite: bool,
) -> Result<Vec<PathBuf>, IoError> {
    let o = &run.outputs;
    let mut stages: Vec<(&str, &crate::image::Image<f32>)> = vec![("matching", &o.matching)];
    if let Some(f) = &o.filtered {
        stages.push(("filtered", f));
    }
    stages.push(("interpolated", &o.interpolated));
    let mut names: Vec<String> = Vec::new();
    for (s, _) in &stages {
        names.push(format!("flow_{s}.flo"));
        names.push(format!("flow_{s}.png"));
        if scene.gt.is_some() {
            names.push(format!("error_{s}.png"));
        }
    }
    if scene.gt.is_some() {
        names.push("ground_truth.png".into());
    }
    names.push("matches.txt".into());
    names.push("report.json".into());
    prepare_dir(dir, &names, overwrite)?;
    let max_radius = |f: &crate::image::Image<f32>| {
        f.as_slice()
            .chunks_exact(2)
            .filter(|p| p[0].is_finite() && p[1].is_finite())
            .map(|p| p[0].hypot(p[1]))
            .fold(0.0f32, f32::max)
    };
    let radius = scene
        .gt
        .as_ref()
        .map(max_radius)
        .unwrap_or_else(|| max_radius(&o.interpolated))
        .max(1.0);
    let mut written = Vec::new();
    for (s, flow) in &stages {
        let p = dir.join(format!("flow_{s}.flo"));
        io::write_flo(&p, flow, overwrite)?;
        written.push(p);
        let p = dir.join(format!("flow_{s}.png"));
        viz::write_png(&p, &viz::colorize_flow(flow, Some(radius)), overwrite)?;
        written.push(p);
        if let Some(gt) = &scene.gt {
            let p = dir.join(format!("error_{s}.png"));
            viz::write_png(
                &p,
                &viz::kitti_error_map(flow, gt, scene.noc.as_ref()),
                overwrite,
            )?;
            written.push(p);
        }
    }
    if let Some(gt) = &scene.gt {
        let p = dir.join("ground_truth.png");
        viz::write_png(&p, &viz::colorize_flow(gt, Some(radius)), overwrite)?;
        written.push(p);
    }
    let p = dir.join("matches.txt");
    io::write_atomic(
        &p,
        crate::matching::flow::matches_to_text(&o.matches).as_bytes(),
        overwrite,
    )?;
    written.push(p);
    written.push(write_json(
        &dir.join("report.json"),
        &run.report,
        overwrite,
    )?);
    Ok(written)
}
