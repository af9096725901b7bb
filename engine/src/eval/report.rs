//! Writing a run's outputs to a folder: disparity as PFM and colour PNG, the KITTI-coloured
//! error map, and the JSON report. Every file is written atomically; existing files are only
//! replaced when the caller passes `overwrite`.

use std::path::{Path, PathBuf};

use crate::eval::stereo::StereoRun;
use crate::io::{self, IoError};
use crate::scene::Scene;
use crate::viz;

/// The files [`write_stereo_outputs`] may write.
pub const STEREO_OUTPUTS: [&str; 4] =
    ["disparity.pfm", "disparity.png", "error.png", "report.json"];

/// Writes `disparity.pfm`, `disparity.png`, `error.png` (when GT exists) and `report.json`
/// into `dir` (created if missing), as one run: see [`Staging`]. Returns the paths written.
pub fn write_stereo_outputs(
    dir: &Path,
    scene: &Scene,
    run: &StereoRun,
    overwrite: bool,
) -> Result<Vec<PathBuf>, IoError> {
    let st = Staging::new(dir, &STEREO_OUTPUTS, overwrite)?;
    let mut written = Vec::new();
    let name = "disparity.pfm";
    io::write_pfm(&st.path(name), &run.disparity, true)?;
    written.push(name);
    let range = viz::Range::Fixed {
        min: 0.0,
        max: run.report.max_disp as f32,
    };
    let name = "disparity.png";
    viz::write_png(
        &st.path(name),
        &viz::colorize_disparity(&run.disparity, range),
        true,
    )?;
    written.push(name);
    if let Some(gt) = &scene.gt {
        let name = "error.png";
        viz::write_png(
            &st.path(name),
            &viz::kitti_error_map(&run.disparity, gt, scene.noc.as_ref()),
            true,
        )?;
        written.push(name);
    }
    write_json(&st.path("report.json"), &run.report, true)?;
    written.push("report.json");
    st.commit(&written, &run_output_names())
}

/// Every file a stereo, flow or scene-flow run may write: with `overwrite`, a run removes the
/// ones it does not write, whichever task wrote them (a flow run over a stereo run's folder
/// leaves no `disparity.*` behind).
pub fn run_output_names() -> Vec<String> {
    let mut names: Vec<String> = STEREO_OUTPUTS.iter().map(|s| s.to_string()).collect();
    for n in flow_output_names()
        .into_iter()
        .chain(scene_flow_output_names())
    {
        if !names.contains(&n) {
            names.push(n);
        }
    }
    names
}

/// Removes the `.sdc-partial-PID` folders in `dir` whose process is gone: what a run killed
/// part-way (kill -9, power loss) left. Folders of live processes, and every folder where
/// liveness cannot be told (not Linux), are kept.
fn remove_stale_partials(dir: &Path) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name();
        let Some(pid) = name
            .to_str()
            .and_then(|n| n.strip_prefix(".sdc-partial-"))
            .and_then(|p| p.parse::<u32>().ok())
        else {
            continue;
        };
        let gone = cfg!(target_os = "linux") && !Path::new(&format!("/proc/{pid}")).exists();
        if pid != std::process::id() && gone {
            let _ = std::fs::remove_dir_all(e.path());
        }
    }
}

/// One run's outputs, written into a hidden folder inside the target (`.sdc-partial-PID`)
/// and moved into place only when all of them exist, `report.json` last; with `overwrite`,
/// the previous run's files this run does not write are removed first. A run that fails
/// part-way leaves the target as it was: a folder is either a whole run or the old one.
#[derive(Debug)]
pub struct Staging {
    dir: PathBuf,
    tmp: PathBuf,
    committed: bool,
}

impl Staging {
    /// Creates `dir` and the staging folder; unless `overwrite`, refuses up front when any of
    /// `names` exists in `dir`.
    pub fn new(dir: &Path, names: &[impl AsRef<Path>], overwrite: bool) -> Result<Self, IoError> {
        check_outputs(dir, names, overwrite)?;
        let write_err = |path: &Path| {
            let path = path.to_path_buf();
            move |source| IoError::Write { path, source }
        };
        std::fs::create_dir_all(dir).map_err(write_err(dir))?;
        remove_stale_partials(dir);
        let tmp = dir.join(format!(".sdc-partial-{}", std::process::id()));
        if tmp.exists() {
            std::fs::remove_dir_all(&tmp).map_err(write_err(&tmp))?;
        }
        std::fs::create_dir(&tmp).map_err(write_err(&tmp))?;
        Ok(Self {
            dir: dir.to_path_buf(),
            tmp,
            committed: false,
        })
    }

    /// Where to write output `name` now.
    pub fn path(&self, name: &str) -> PathBuf {
        self.tmp.join(name)
    }

    /// Moves `written` (in order, so `report.json` goes last) into place, after removing the
    /// files of `all` that this run did not write; returns the final paths.
    pub fn commit(
        mut self,
        written: &[impl AsRef<str>],
        all: &[impl AsRef<str>],
    ) -> Result<Vec<PathBuf>, IoError> {
        // Each name once (a view asked for twice is one file).
        let mut written: Vec<&str> = written.iter().map(|n| n.as_ref()).collect();
        let mut seen = std::collections::HashSet::new();
        written.retain(|n| seen.insert(*n));
        for stale in all.iter().map(|n| n.as_ref()) {
            let p = self.dir.join(stale);
            if !written.contains(&stale) && p.is_file() {
                std::fs::remove_file(&p).map_err(|source| IoError::Write { path: p, source })?;
            }
        }
        let mut out = Vec::new();
        for name in written {
            let (from, to) = (self.tmp.join(name), self.dir.join(name));
            std::fs::rename(&from, &to).map_err(|source| IoError::Write {
                path: to.clone(),
                source,
            })?;
            out.push(to);
        }
        self.committed = true;
        let _ = std::fs::remove_dir_all(&self.tmp);
        Ok(out)
    }
}

impl Drop for Staging {
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_dir_all(&self.tmp);
        }
    }
}

/// Unless `overwrite`, refuses when any of `names` exists in `dir` (and when `dir` is a file):
/// called before computing, so a run never computes what it could not write.
pub fn check_outputs(
    dir: &Path,
    names: &[impl AsRef<Path>],
    overwrite: bool,
) -> Result<(), IoError> {
    if dir.exists() && !dir.is_dir() {
        return Err(IoError::Write {
            path: dir.to_path_buf(),
            source: std::io::Error::other("is a file, not a folder"),
        });
    }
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

/// The files [`write_flow_outputs`] may write.
pub fn flow_output_names() -> Vec<String> {
    let mut names = Vec::new();
    for s in ["matching", "filtered", "interpolated"] {
        names.push(format!("flow_{s}.flo"));
        names.push(format!("flow_{s}.png"));
        names.push(format!("error_{s}.png"));
    }
    names.extend(["ground_truth.png", "matches.txt", "report.json"].map(String::from));
    names
}

/// Writes each stage's flow (`flow_<stage>.flo` + colour-wheel PNG), its KITTI error map when
/// GT exists, the GT colour map, the matches and `report.json` into `dir`, as one run (see
/// [`Staging`]). Returns the paths written.
pub fn write_flow_outputs(
    dir: &Path,
    scene: &Scene,
    run: &crate::eval::flow::FlowRun,
    overwrite: bool,
) -> Result<Vec<PathBuf>, IoError> {
    let o = &run.outputs;
    let mut stages: Vec<(&str, &crate::image::Image<f32>)> = vec![("matching", &o.matching)];
    if let Some(f) = &o.filtered {
        stages.push(("filtered", f));
    }
    stages.push(("interpolated", &o.interpolated));
    let all = flow_output_names();
    let st = Staging::new(dir, &all, overwrite)?;
    let radius = scene
        .gt
        .as_ref()
        .map(viz::max_flow_radius)
        .unwrap_or_else(|| viz::max_flow_radius(&o.interpolated))
        .max(1.0);
    let mut written: Vec<String> = Vec::new();
    for (s, flow) in &stages {
        let name = format!("flow_{s}.flo");
        io::write_flo(&st.path(&name), flow, true)?;
        written.push(name);
        let name = format!("flow_{s}.png");
        viz::write_png(
            &st.path(&name),
            &viz::colorize_flow(flow, Some(radius)),
            true,
        )?;
        written.push(name);
        if let Some(gt) = &scene.gt {
            let name = format!("error_{s}.png");
            viz::write_png(
                &st.path(&name),
                &viz::kitti_error_map(flow, gt, scene.noc.as_ref()),
                true,
            )?;
            written.push(name);
        }
    }
    if let Some(gt) = &scene.gt {
        let name = "ground_truth.png".to_string();
        viz::write_png(&st.path(&name), &viz::colorize_flow(gt, Some(radius)), true)?;
        written.push(name);
    }
    let name = "matches.txt".to_string();
    io::write_atomic(
        &st.path(&name),
        crate::matching::flow::matches_to_text(&o.matches).as_bytes(),
        true,
    )?;
    written.push(name);
    write_json(&st.path("report.json"), &run.report, true)?;
    written.push("report.json".into());
    st.commit(&written, &run_output_names())
}

/// The stages [`write_scene_flow_outputs`] writes.
pub const SCENE_FLOW_STAGES: [&str; 4] = ["matching", "filtered", "interpolated", "ego_refined"];

/// The files [`write_scene_flow_outputs`] may write.
pub fn scene_flow_output_names() -> Vec<String> {
    let mut names = Vec::new();
    for s in SCENE_FLOW_STAGES {
        for c in ["d1", "d2"] {
            names.push(format!("{c}_{s}.pfm"));
            names.push(format!("{c}_{s}.png"));
            names.push(format!("error_{c}_{s}.png"));
        }
        names.push(format!("flow_{s}.flo"));
        names.push(format!("flow_{s}.png"));
        names.push(format!("error_fl_{s}.png"));
    }
    names.push("report.json".into());
    names
}

/// Writes each scene-flow stage — D1 and D2 as PFM + Turbo PNG, the flow as `.flo` + colour
/// wheel, and the KITTI error map of each component with GT — and `report.json` into `dir`,
/// as one run (see [`Staging`]). Returns the paths written.
pub fn write_scene_flow_outputs(
    dir: &Path,
    q: &crate::scene::Quadruplet,
    run: &crate::eval::sceneflow::SceneFlowRun,
    overwrite: bool,
) -> Result<Vec<PathBuf>, IoError> {
    use crate::image::Image;
    let o = &run.output;
    let mut stages: Vec<(&str, &Image<f32>)> = vec![
        ("matching", &o.matching),
        ("filtered", &o.filtered),
        ("interpolated", &o.interpolated),
    ];
    if let Some(e) = &o.ego_refined {
        stages.push(("ego_refined", e));
    }
    let all = scene_flow_output_names();
    let st = Staging::new(dir, &all, overwrite)?;
    let channels = |f: &Image<f32>, c0: usize, n: usize| f.select_channels(c0, n);
    // One colour scale for every stage: the GT's range, else the estimate's.
    let (max_d, radius) = crate::eval::sceneflow::colour_scales(q, &o.interpolated);
    let mut written: Vec<String> = Vec::new();
    for (s, f) in &stages {
        for (k, c, gt, noc) in [
            (0, "d1", &q.gt.d1, &q.gt.d1_noc),
            (1, "d2", &q.gt.d2, &q.gt.d2_noc),
        ] {
            let d = channels(f, k, 1);
            let name = format!("{c}_{s}.pfm");
            io::write_pfm(&st.path(&name), &d, true)?;
            written.push(name);
            let name = format!("{c}_{s}.png");
            viz::write_png(
                &st.path(&name),
                &viz::colorize_disparity(
                    &d,
                    viz::Range::Fixed {
                        min: 0.0,
                        max: max_d,
                    },
                ),
                true,
            )?;
            written.push(name);
            if let Some(g) = gt {
                let name = format!("error_{c}_{s}.png");
                viz::write_png(
                    &st.path(&name),
                    &viz::kitti_error_map(&d, g, noc.as_ref()),
                    true,
                )?;
                written.push(name);
            }
        }
        let fl = channels(f, 2, 2);
        let name = format!("flow_{s}.flo");
        io::write_flo(&st.path(&name), &fl, true)?;
        written.push(name);
        let name = format!("flow_{s}.png");
        viz::write_png(
            &st.path(&name),
            &viz::colorize_flow(&fl, Some(radius)),
            true,
        )?;
        written.push(name);
        if let Some(g) = &q.gt.flow {
            let name = format!("error_fl_{s}.png");
            viz::write_png(
                &st.path(&name),
                &viz::kitti_error_map(&fl, g, q.gt.flow_noc.as_ref()),
                true,
            )?;
            written.push(name);
        }
    }
    write_json(&st.path("report.json"), &run.report, true)?;
    written.push("report.json".into());
    st.commit(&written, &run_output_names())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_that_fails_part_way_leaves_the_old_one_and_stale_files_go(
    ) -> Result<(), Box<dyn std::error::Error>> {
        let dir = tempfile::tempdir()?;
        let d = dir.path();
        // The previous run: three files.
        for (n, v) in [
            ("a.txt", "old a"),
            ("b.txt", "old b"),
            ("report.json", "old"),
        ] {
            std::fs::write(d.join(n), v)?;
        }
        let all = ["a.txt", "b.txt", "report.json"];
        // Without overwrite: refused up front.
        assert!(matches!(
            Staging::new(d, &all, false),
            Err(IoError::Exists { .. })
        ));
        // A run that writes one file and then fails (dropped uncommitted).
        {
            let st = Staging::new(d, &all, true)?;
            std::fs::write(st.path("a.txt"), "new a")?;
        }
        assert_eq!(std::fs::read_to_string(d.join("a.txt"))?, "old a");
        assert_eq!(std::fs::read_to_string(d.join("report.json"))?, "old");
        // A whole run that writes a and the report: b (not written by it) is removed.
        let st = Staging::new(d, &all, true)?;
        std::fs::write(st.path("a.txt"), "new a")?;
        std::fs::write(st.path("report.json"), "new")?;
        let out = st.commit(&["a.txt", "report.json"], &all)?;
        assert_eq!(out, vec![d.join("a.txt"), d.join("report.json")]);
        assert_eq!(std::fs::read_to_string(d.join("a.txt"))?, "new a");
        assert!(!d.join("b.txt").exists(), "a stale file of the old run");
        let names: Vec<String> = std::fs::read_dir(d)?
            .map(|e| e.map(|e| e.file_name().to_string_lossy().into_owned()))
            .collect::<Result<_, _>>()?;
        assert!(
            names.iter().all(|n| !n.starts_with(".sdc-partial")),
            "{names:?}"
        );
        // A name written twice is one file, and the commit is whole.
        let st = Staging::new(d, &all, true)?;
        std::fs::write(st.path("a.txt"), "newer a")?;
        std::fs::write(st.path("report.json"), "newer")?;
        st.commit(&["a.txt", "a.txt", "report.json"], &all)?;
        assert_eq!(std::fs::read_to_string(d.join("report.json"))?, "newer");
        Ok(())
    }

    #[cfg(unix)]
    #[test]
    fn partial_folders_of_dead_processes_are_removed_live_ones_kept(
    ) -> Result<(), Box<dyn std::error::Error>> {
        let dir = tempfile::tempdir()?;
        let d = dir.path();
        // A pid no process has (above the kernel's pid_max), and this process's parent.
        let dead = d.join(".sdc-partial-4294967290");
        let live = d.join(format!(
            ".sdc-partial-{}",
            std::os::unix::process::parent_id()
        ));
        for p in [&dead, &live] {
            std::fs::create_dir(p)?;
            std::fs::write(p.join("x.png"), "half")?;
        }
        let st = Staging::new(d, &["r.json"], false)?;
        drop(st);
        assert_eq!(dead.exists(), !cfg!(target_os = "linux"), "stale folder");
        assert!(live.exists(), "a live process's folder");
        Ok(())
    }

    #[test]
    fn an_overwrite_removes_every_task_s_stale_outputs() {
        let names = run_output_names();
        for n in [
            "disparity.pfm",
            "flow_matching.flo",
            "matches.txt",
            "d1_matching.pfm",
        ] {
            assert!(names.iter().any(|x| x == n), "{n}");
        }
        let mut unique = names.clone();
        unique.sort();
        unique.dedup();
        assert_eq!(unique.len(), names.len());
    }
}
