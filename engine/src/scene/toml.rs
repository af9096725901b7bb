//! Scenes described by a `scene.toml`.

use std::path::{Path, PathBuf};

use super::{Layout, Scene, SceneError, ScenePaths, Task};
use crate::io::{self, Limits};

impl Scene {
    /// Loads a scene described by a TOML file; relative paths are relative to its folder.
    ///
    /// ```toml
    /// task = "stereo"            # or "flow"; inferred from the GT when left out
    /// first = "left.png"         # also `left`
    /// second = "right.png"       # also `right`
    /// gt = "disp.pfm"            # optional
    /// gt_scale = 4.0             # for 8-bit scaled disparity PNG/PGM
    /// noc_mask = "nonocc.png"    # optional, non-zero = not occluded
    /// valid_mask = "valid.png"   # optional, non-zero = valid
    /// max_disp = 64              # optional
    /// ```
    pub fn from_toml(path: &Path, limits: &Limits) -> Result<Scene, SceneError> {
        #[derive(serde::Deserialize)]
        #[serde(deny_unknown_fields)]
        struct SceneToml {
            name: Option<String>,
            task: Option<Task>,
            #[serde(alias = "left")]
            first: PathBuf,
            #[serde(alias = "right")]
            second: PathBuf,
            gt: Option<PathBuf>,
            gt_scale: Option<f32>,
            noc_mask: Option<PathBuf>,
            valid_mask: Option<PathBuf>,
            max_disp: Option<usize>,
        }
        if path.parent().is_some_and(|d| {
            d.join("scene.toml") == path && super::Quadruplet::is_scene_flow_toml(d)
        }) {
            return Err(SceneError::Config {
                path: path.to_path_buf(),
                message: "a scene-flow quadruplet (task = \"sceneflow\"): use `sdc eval --task sceneflow`".into(),
            });
        }
        let bytes = io::read_bytes(path, limits)?;
        let text = std::str::from_utf8(&bytes).map_err(|_| SceneError::Config {
            path: path.to_path_buf(),
            message: "not UTF-8 text".into(),
        })?;
        let t = parse_scene_toml::<SceneToml>(text).map_err(|message| SceneError::Config {
            path: path.to_path_buf(),
            // In the user's words: stereo scenes say left / right.
            message: message
                .replace("missing field `first`", "missing key `left` (or `first`)")
                .replace(
                    "missing field `second`",
                    "missing key `right` (or `second`)",
                ),
        })?;
        let base = path.parent().unwrap_or(Path::new("."));
        let rel = |p: PathBuf| if p.is_absolute() { p } else { base.join(p) };
        let mut s = Scene::from_paths(
            &ScenePaths {
                task: t.task,
                first: rel(t.first),
                second: rel(t.second),
                gt: t.gt.map(rel),
                gt_format: None,
                gt_scale: t.gt_scale,
                noc_mask: t.noc_mask.map(rel),
                noc_encoding: None,
                valid_mask: t.valid_mask.map(rel),
                valid_encoding: None,
                max_disp: t.max_disp,
            },
            limits,
        )?;
        s.layout = Layout::SceneToml;
        if let Some(n) = t.name {
            s.name = n;
        } else if let Some(n) = base.file_name() {
            s.name = n.to_string_lossy().into_owned();
        }
        Ok(s)
    }
}

/// Parses scene TOML text (exposed for fuzzing).
pub fn parse_scene_toml<T: serde::de::DeserializeOwned>(text: &str) -> Result<T, String> {
    ::toml::from_str(text).map_err(|e| {
        let msg = e.message().trim().replace('\n', "; ");
        match e.span() {
            Some(span) => {
                let line = text[..span.start.min(text.len())].matches('\n').count() + 1;
                format!("line {line}: {msg}")
            }
            None => msg,
        }
    })
}
