//! Finding scenes: the walk over a data folder, with the one layout detector of
//! [`super::layouts`], and loading everything found.

use std::path::{Path, PathBuf};

use super::{Layout, Scene, SceneError, Task};
use crate::io::Limits;

/// One pair found under a data folder.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FoundScene {
    /// The scene's folder.
    pub dir: PathBuf,
    /// Its path relative to the data folder (`kitti2012/000008`), the same for every task of
    /// the folder: a held-out name holds out all of them.
    pub name: String,
    /// The task of this pair; `None` for a scene TOML (it declares its own).
    pub task: Option<Task>,
    /// How many tasks the folder holds (outputs of a folder with two go to one sub-folder per
    /// task).
    pub tasks_in_folder: usize,
}

impl FoundScene {
    /// Loads the pair.
    pub fn load(&self, limits: &Limits) -> Result<Scene, SceneError> {
        let mut s = Scene::from_dir_task(&self.dir, self.task, limits)?;
        s.name.clone_from(&self.name);
        Ok(s)
    }

    /// The output folder of this pair under `out`: `out/<name>`, or `out/<name>/<task>` when
    /// the folder holds several tasks.
    pub fn out_dir(&self, out: &Path) -> PathBuf {
        let base = out.join(&self.name);
        match self.task {
            Some(t) if self.tasks_in_folder > 1 => base.join(t.to_string()),
            _ => base,
        }
    }
}

/// The tasks a scene folder holds a pair for, the default first (empty for a scene TOML or a
/// folder of no known layout).
pub fn folder_tasks(dir: &Path) -> Vec<Task> {
    match Layout::detect(dir) {
        None | Some(Layout::SceneToml) => Vec::new(),
        Some(l) => l.tasks(dir),
    }
}

/// Every folder under `root` (itself included, up to 4 levels deep) that holds a scene of a
/// known layout, sorted.
pub fn discover(root: &Path) -> Vec<PathBuf> {
    fn walk(d: &Path, depth: usize, out: &mut Vec<PathBuf>) {
        if Layout::detect(d).is_some() {
            out.push(d.to_path_buf());
            return;
        }
        if depth == 0 {
            return;
        }
        let Ok(entries) = std::fs::read_dir(d) else {
            return;
        };
        let mut dirs: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_dir())
            .collect();
        dirs.sort();
        for sub in dirs {
            walk(&sub, depth - 1, out);
        }
    }
    let mut out = Vec::new();
    walk(root, 4, &mut out);
    out
}

/// Every pair under `root`: one per task of each folder [`discover`] finds (a KITTI scene
/// with disparity and flow GT gives two), named by its path relative to `root` (the folder's
/// own name when `root` is the scene).
pub fn discover_scenes(root: &Path) -> Vec<FoundScene> {
    let mut out = Vec::new();
    for dir in discover(root) {
        let Some(layout) = Layout::detect(&dir) else {
            continue;
        };
        let name = relative_name(root, &dir);
        // A scene-flow TOML is a quadruplet, not a pair (`discover_quadruplets` finds it).
        if layout == Layout::SceneToml && super::Quadruplet::is_scene_flow_toml(&dir) {
            continue;
        }
        let tasks: Vec<Option<Task>> = if layout == Layout::SceneToml {
            vec![None]
        } else {
            layout.tasks(&dir).into_iter().map(Some).collect()
        };
        let n = tasks.len();
        out.extend(tasks.into_iter().map(|task| FoundScene {
            dir: dir.clone(),
            name: name.clone(),
            task,
            tasks_in_folder: n,
        }));
    }
    out
}

/// Every scene-flow quadruplet under `root` (KITTI folders with left and right images at t
/// and t+1, scene-flow `scene.toml`s), as (name relative to `root`, folder).
pub fn discover_quadruplets(root: &Path) -> Vec<(String, PathBuf)> {
    discover(root)
        .into_iter()
        .filter(|d| {
            Layout::detect(d) == Some(Layout::Kitti) && super::Quadruplet::is_kitti_quadruplet(d)
                || super::Quadruplet::is_scene_flow_toml(d)
        })
        .map(|d| (relative_name(root, &d), d))
        .collect()
}

/// `dir`'s path relative to `root` with `/` separators (its own name when it is `root`).
fn relative_name(root: &Path, dir: &Path) -> String {
    let rel = dir.strip_prefix(root).unwrap_or(dir);
    if rel.as_os_str().is_empty() {
        dir.file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "scene".into())
    } else {
        rel.to_string_lossy().replace('\\', "/")
    }
}

/// Loads every pair under `root` (of `task` only, when given), each with its result: a
/// folder that fails to load does not stop the others.
pub fn load_all(
    root: &Path,
    task: Option<Task>,
    limits: &Limits,
) -> Vec<(FoundScene, Result<Scene, SceneError>)> {
    discover_scenes(root)
        .into_iter()
        .filter(|f| task.is_none() || f.task.is_none() || f.task == task)
        .map(|f| {
            let s = f.load(limits);
            (f, s)
        })
        .filter(|(f, s)| {
            // A scene TOML declares its task only when loaded.
            f.task.is_some() || task.is_none() || s.as_ref().map_or(true, |s| Some(s.task) == task)
        })
        .collect()
}
