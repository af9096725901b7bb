//! Every file in `tests/bad/` must make its reader return an error that names the file —
//! never a panic, never a success. New files must be added to the table below (the test fails
//! for a file it does not know).

use std::path::Path;

use sdc_engine::io::{self, Limits, MaskEncoding};
use sdc_engine::scene::{self, Scene, ScenePaths};
use sdc_tests::{assets, bad_dir};

type Reader = fn(&Path) -> Result<(), String>;

fn err<T, E: std::fmt::Display>(r: Result<T, E>) -> Result<(), String> {
    match r {
        Ok(_) => Ok(()),
        Err(e) => Err(e.to_string()),
    }
}

fn image(p: &Path) -> Result<(), String> {
    err(io::read_image(p, &Limits::default()))
}
fn pfm_gt(p: &Path) -> Result<(), String> {
    err(scene::read_ground_truth(p, None, None, &Limits::default()))
}
fn flo(p: &Path) -> Result<(), String> {
    err(io::read_flo(p, &Limits::default()))
}
fn kitti_disp(p: &Path) -> Result<(), String> {
    err(io::read_kitti_disparity(p, &Limits::default()))
}
fn kitti_flow(p: &Path) -> Result<(), String> {
    err(io::read_kitti_flow(p, &Limits::default()))
}
fn scaled(p: &Path) -> Result<(), String> {
    err(io::read_scaled_disparity(p, 4.0, &Limits::default()))
}
fn mask(p: &Path) -> Result<(), String> {
    err(io::read_mask(p, MaskEncoding::NonZero, &Limits::default()))
}
/// As the feature map of `sdc eval --features-left` reads it.
fn npy_features(p: &Path) -> Result<(), String> {
    err(sdc_engine::descriptor::read_feature_map(
        p,
        &Limits::default(),
        None,
    ))
}
fn scene_toml(p: &Path) -> Result<(), String> {
    err(Scene::from_toml(p, &Limits::default()))
}
/// As the GT of tsukuba (384x288).
fn gt_for_tsukuba(p: &Path) -> Result<(), String> {
    let t = assets().join("tsukuba");
    err(Scene::from_paths(
        &ScenePaths {
            first: t.join("scene1.row3.col3.ppm"),
            second: t.join("scene1.row3.col4.ppm"),
            gt: Some(p.to_path_buf()),
            ..ScenePaths::default()
        },
        &Limits::default(),
    ))
}
/// As the left image of a pair whose right image is `pair_right_8x8.png`.
fn pair_left(p: &Path) -> Result<(), String> {
    err(Scene::from_paths(
        &ScenePaths {
            first: p.to_path_buf(),
            second: bad_dir().join("pair_right_8x8.png"),
            ..ScenePaths::default()
        },
        &Limits::default(),
    ))
}
/// As the right image of a pair whose left image is `pair_left_16x8.png`.
fn pair_right(p: &Path) -> Result<(), String> {
    err(Scene::from_paths(
        &ScenePaths {
            first: bad_dir().join("pair_left_16x8.png"),
            second: p.to_path_buf(),
            ..ScenePaths::default()
        },
        &Limits::default(),
    ))
}

const TABLE: &[(&str, Reader, &str)] = &[
    ("truncated.png", image, ""),
    ("empty.png", image, ""),
    ("not_an_image.png", image, "not a PNG"),
    ("lying_size.png", image, "refused"),
    ("kitti_disparity_8bit.png", kitti_disp, "16-bit"),
    ("kitti_flow_gray16.png", kitti_flow, "16-bit RGB"),
    (
        "scaled_disparity_rgb_mixed.png",
        scaled,
        "differing channels",
    ),
    ("mask_16bit.png", mask, "8-bit"),
    ("bad_magic.pfm", pfm_gt, "magic"),
    ("truncated.pfm", pfm_gt, "truncated"),
    ("lying_size.pfm", pfm_gt, "refused"),
    ("zero_scale.pfm", pfm_gt, "scale"),
    ("nan_scale.pfm", pfm_gt, "scale"),
    ("bad_width.pfm", pfm_gt, "width"),
    ("color.pfm", pfm_gt, "one channel"),
    ("empty.pfm", pfm_gt, "header"),
    ("bad_tag.flo", flo, "tag"),
    ("truncated.flo", flo, "truncated"),
    ("lying_size.flo", flo, "refused"),
    ("negative_size.flo", flo, "not positive"),
    ("nan.flo", flo, "NaN"),
    ("empty.flo", flo, "truncated"),
    ("gt_wrong_size.pfm", gt_for_tsukuba, "does not match"),
    ("pair_left_16x8.png", pair_left, "differs"),
    ("pair_right_8x8.png", pair_right, "differs"),
    ("scene_unknown_key.toml", scene_toml, "unknown field"),
    ("scene_missing_image.toml", scene_toml, "does_not_exist.png"),
    ("scene_not_toml.toml", scene_toml, ""),
    ("scene_pair_mismatch.toml", scene_toml, "differs"),
    ("truncated.npy", npy_features, "truncated"),
    ("lying_shape.npy", npy_features, "refused"),
    ("not_numpy.npy", npy_features, "magic"),
    ("nan_features.npy", npy_features, "non-finite"),
    ("complex.npy", npy_features, "dtype"),
    ("bad_header.npy", npy_features, "unexpected value"),
];

#[test]
fn every_bad_file_fails_cleanly() {
    let dir = bad_dir();
    let mut seen = 0;
    for entry in std::fs::read_dir(&dir).expect("tests/bad exists") {
        let path = entry.expect("dir entry").path();
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        if name == "make_bad.py" {
            continue;
        }
        let Some((_, reader, needle)) = TABLE.iter().find(|(n, _, _)| *n == name) else {
            panic!("{name} is in tests/bad but not in the table of bad_files.rs");
        };
        seen += 1;
        let result = std::panic::catch_unwind(|| reader(&path));
        let Ok(result) = result else {
            panic!("{name}: the reader panicked");
        };
        let Err(msg) = result else {
            panic!("{name}: read without an error");
        };
        // The message names the file (or, for a scene or pair, the file at fault).
        let stem = name.split('.').next().unwrap_or(&name);
        let names_file = msg.contains(&name)
            || msg.contains(stem)
            || msg.contains("pair_")
            || msg.contains("does_not_exist");
        assert!(names_file, "{name}: error does not name the file: {msg}");
        assert!(
            msg.to_lowercase().contains(&needle.to_lowercase()),
            "{name}: `{needle}` not in: {msg}"
        );
        assert!(!msg.contains('\n'), "{name}: one-line message: {msg}");
    }
    assert_eq!(seen, TABLE.len(), "every table entry has its file");
}
