//! Helpers for the end-to-end tests: where the `sdc` binary, the assets and `../shared/data`
//! are, and a runner that captures a command's output.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The repository root.
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ sits in the repository root")
        .to_path_buf()
}

/// `assets/` of the repository.
pub fn assets() -> PathBuf {
    root().join("assets")
}

/// `tests/bad/`, the bad-file corpus.
pub fn bad_dir() -> PathBuf {
    root().join("tests").join("bad")
}

/// `../shared/data` if it exists; otherwise prints why the caller skips and returns `None`.
pub fn shared_data(test: &str) -> Option<PathBuf> {
    let p = root().join("..").join("shared").join("data");
    if p.join("MANIFEST.md").is_file() {
        Some(p)
    } else {
        eprintln!(
            "SKIP {test}: {} is absent (real-data tests need ../shared/data)",
            p.display()
        );
        None
    }
}

/// The `sdc` binary built by the same `cargo test` run (`target/<profile>/sdc`, next to the
/// `deps/` folder holding this test executable). `cargo test --workspace` builds it because the
/// app crate has integration tests.
pub fn sdc_bin() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let profile_dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("test executable lives in target/<profile>/deps");
    let bin = profile_dir.join(format!("sdc{}", std::env::consts::EXE_SUFFIX));
    assert!(
        bin.is_file(),
        "{} not found: run the tests with `cargo test --workspace` (which builds the sdc binary)",
        bin.display()
    );
    bin
}

/// Result of running `sdc`.
#[derive(Debug)]
pub struct Run {
    pub ok: bool,
    pub code: Option<i32>,
    pub stdout: String,
    pub stderr: String,
}

impl From<Output> for Run {
    fn from(o: Output) -> Self {
        Run {
            ok: o.status.success(),
            code: o.status.code(),
            stdout: String::from_utf8_lossy(&o.stdout).into_owned(),
            stderr: String::from_utf8_lossy(&o.stderr).into_owned(),
        }
    }
}

/// Runs `sdc` with `args` in the repository root.
pub fn sdc<I, S>(args: I) -> Run
where
    I: IntoIterator<Item = S>,
    S: AsRef<std::ffi::OsStr>,
{
    Command::new(sdc_bin())
        .args(args)
        .current_dir(root())
        .output()
        .expect("sdc runs")
        .into()
}

/// Copies the asset scenes `names` (folders of `assets/`) into `data/<name>`: a data folder
/// for `--data` runs.
pub fn copy_asset_scenes(data: &Path, names: &[&str]) {
    for scene in names {
        let to = data.join(scene);
        std::fs::create_dir_all(&to).expect("mkdir");
        for f in std::fs::read_dir(assets().join(scene)).expect("asset folder") {
            let f = f.expect("entry").path();
            std::fs::copy(&f, to.join(f.file_name().expect("name"))).expect("copy");
        }
    }
}

/// Parses stdout as exactly one JSON value.
pub fn json(run: &Run) -> serde_json::Value {
    assert!(run.ok, "sdc failed: {}", run.stderr);
    serde_json::from_str(run.stdout.trim())
        .unwrap_or_else(|e| panic!("stdout is not one JSON value ({e}):\n{}", run.stdout))
}

/// Writes a 200x150 textured pair whose second image is the first moved by (7, -4), as PNGs
/// `a.png` / `b.png`, plus the exact `gt.flo` (unknown where the motion leaves the image).
/// Returns the three paths.
pub fn write_shifted_flow_pair(dir: &Path) -> (PathBuf, PathBuf, PathBuf) {
    write_noisy_shifted_flow_pair(dir, 0.0)
}

/// [`write_shifted_flow_pair`] with deterministic uniform noise of amplitude `noise` (in [0, 1]
/// grey units) added to the second image, so that descriptors differ on it.
pub fn write_noisy_shifted_flow_pair(dir: &Path, noise: f32) -> (PathBuf, PathBuf, PathBuf) {
    use sdc_engine::image::Image;
    let (w, h, (u, v)) = (200usize, 150usize, (7i64, -4i64));
    let a = sdc_engine::imgproc::octave_texture(w, h, 4);
    let inside = |x: i64, y: i64| x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h;
    let b = Image::from_fn(w, h, 1, |x, y, _| {
        let (sx, sy) = (x as i64 - u, y as i64 - v);
        // A fixed hash of the pixel in [-1, 1).
        let hash = ((x * 7919 + y * 104_729) as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 40;
        let n = noise * (hash as f32 / (1u64 << 23) as f32 - 1.0);
        if inside(sx, sy) {
            a.get(sx as usize, sy as usize, 0) + n
        } else {
            0.5
        }
    })
    .expect("size");
    let gt = Image::from_fn(w, h, 2, |x, y, c| {
        if inside(x as i64 + u, y as i64 + v) {
            [u as f32, v as f32][c]
        } else {
            f32::NAN
        }
    })
    .expect("size");
    let to_u8 = |i: &Image<f32>| i.map(|p| (p * 255.0).round().clamp(0.0, 255.0) as u8);
    let (pa, pb, pg) = (dir.join("a.png"), dir.join("b.png"), dir.join("gt.flo"));
    sdc_engine::viz::write_png(&pa, &to_u8(&a), false).expect("write a.png");
    sdc_engine::viz::write_png(&pb, &to_u8(&b), false).expect("write b.png");
    sdc_engine::io::write_flo(&pg, &gt, false).expect("write gt.flo");
    (pa, pb, pg)
}
