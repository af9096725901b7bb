//! Readers and writers on real files: the shipped assets always, `../shared/data` when present.

use std::path::Path;

use sdc_engine::io::{self, Limits, MaskEncoding};
use sdc_engine::scene::{Layout, Scene, Task};
use sdc_engine::Image;
use sdc_tests::{assets, shared_data};

fn same(a: &Image<f32>, b: &Image<f32>) -> bool {
    a.size() == b.size()
        && a.channels() == b.channels()
        && a.as_slice()
            .iter()
            .zip(b.as_slice())
            .all(|(x, y)| x == y || (x.is_nan() && y.is_nan()))
}

#[test]
fn cones_from_assets() {
    let s = Scene::from_dir(&assets().join("cones"), &Limits::default()).expect("cones loads");
    assert_eq!(s.layout, Layout::Middlebury2003);
    assert_eq!((s.width(), s.height()), (450, 375));
    let gt = s.gt.as_ref().expect("GT");
    let finite: Vec<f32> = gt
        .as_slice()
        .iter()
        .copied()
        .filter(|v| v.is_finite())
        .collect();
    let (lo, hi) = finite
        .iter()
        .fold((f32::MAX, f32::MIN), |(a, b), &v| (a.min(v), b.max(v)));
    // MANIFEST: cones d 5.5 .. 55.0, 96.8 % valid.
    assert_eq!((lo, hi), (5.5, 55.0));
    let valid = finite.len() as f64 / gt.len_pixels() as f64;
    assert!((valid - 0.968).abs() < 0.005, "{valid}");
    assert!(s.noc.is_some());
}

#[test]
fn round_trips_of_real_ground_truth() {
    let dir = tempfile::tempdir().expect("temp dir");
    let s = Scene::from_dir(&assets().join("cones"), &Limits::default()).expect("cones loads");
    let gt = s.gt.expect("GT");
    let l = Limits::default();
    // PFM
    let p = dir.path().join("gt.pfm");
    io::write_pfm(&p, &gt, false).expect("write pfm");
    assert!(same(&io::read_pfm(&p, &l).expect("read pfm"), &gt));
    // KITTI disparity PNG (quarter-pixel GT is exact in 1/256 steps)
    let p = dir.path().join("gt_kitti.png");
    io::write_kitti_disparity(&p, &gt, false).expect("write kitti");
    assert!(same(
        &io::read_kitti_disparity(&p, &l).expect("read kitti"),
        &gt
    ));
    // Scaled 8-bit PNG at the dataset's own scale
    let p = dir.path().join("gt_scaled.png");
    io::write_scaled_disparity(&p, &gt, 4.0, false).expect("write scaled");
    assert!(same(
        &io::read_scaled_disparity(&p, 4.0, &l).expect("read scaled"),
        &gt
    ));
    // The file on disk equals the original encoding's values
    let orig = io::read_scaled_disparity(&assets().join("cones/disp2.png"), 4.0, &l).expect("orig");
    assert!(same(&orig, &gt));
    // Mask
    let noc = io::read_mask(
        &assets().join("cones/occlusion_pandora.png"),
        MaskEncoding::NonZero,
        &l,
    )
    .expect("mask");
    let p = dir.path().join("noc.png");
    io::write_mask(&p, &noc, false).expect("write mask");
    assert_eq!(
        io::read_mask(&p, MaskEncoding::NonZero, &l).expect("read mask"),
        noc
    );
}

#[test]
fn tsukuba_from_assets() {
    let s = Scene::from_dir(&assets().join("tsukuba"), &Limits::default()).expect("loads");
    assert_eq!((s.width(), s.height()), (384, 288));
    let gt = s.gt.expect("GT");
    let finite: Vec<f32> = gt
        .as_slice()
        .iter()
        .copied()
        .filter(|v| v.is_finite())
        .collect();
    let max = finite.iter().copied().fold(0.0, f32::max);
    let min = finite.iter().copied().fold(f32::MAX, f32::min);
    // MANIFEST: tsukuba d 5 .. 14 at scale 16, 79.3 % valid (18 px border = 0).
    assert_eq!((min, max), (5.0, 14.0));
    let valid = finite.len() as f64 / gt.len_pixels() as f64;
    assert!((valid - 0.793).abs() < 0.005, "{valid}");
    assert!(gt.get(5, 5, 0).is_nan(), "border has no GT");
}

#[test]
fn every_shared_scene_loads_with_its_layout() {
    let Some(data) = shared_data("every_shared_scene_loads_with_its_layout") else {
        return;
    };
    let l = Limits::default();
    let cases = [
        (
            "middlebury2001/venus",
            Layout::Middlebury2001,
            Task::Stereo,
            (434, 383),
            1.0,
        ),
        (
            "middlebury2001/tsukuba",
            Layout::Middlebury2001,
            Task::Stereo,
            (384, 288),
            0.793,
        ),
        (
            "middlebury2003/teddy",
            Layout::Middlebury2003,
            Task::Stereo,
            (450, 375),
            0.98,
        ),
        (
            "eth3d/playground",
            Layout::Middlebury2014,
            Task::Stereo,
            (941, 490),
            0.496,
        ),
        (
            "kitti2012/000000",
            Layout::Kitti,
            Task::Stereo,
            (1226, 370),
            0.351,
        ),
        (
            "kitti2012/000100",
            Layout::Kitti,
            Task::Stereo,
            (1226, 370),
            0.299,
        ),
        (
            "sintel/alley_1",
            Layout::Sintel,
            Task::Flow,
            (1024, 436),
            0.9998,
        ),
        (
            "sintel/cave_2",
            Layout::Sintel,
            Task::Flow,
            (1024, 436),
            0.9998,
        ),
        (
            "flyingchairs/0000000",
            Layout::FlyingChairs,
            Task::Flow,
            (512, 384),
            1.0,
        ),
        (
            "middlebury2005/art",
            Layout::Middlebury2005,
            Task::Stereo,
            (463, 370),
            0.999,
        ),
        (
            "flyingthings3d/A-0032-0006",
            Layout::FlyingThings3D,
            Task::Stereo,
            (960, 540),
            1.0,
        ),
        (
            "middlebury_flow/Venus",
            Layout::MiddleburyFlow,
            Task::Flow,
            (420, 380),
            1.0,
        ),
        (
            "middlebury_flow/Hydrangea",
            Layout::MiddleburyFlow,
            Task::Flow,
            (584, 388),
            0.934,
        ),
        (
            "kitti2012/000008",
            Layout::Kitti,
            Task::Flow,
            (1241, 376),
            0.279,
        ),
        (
            "kitti2015/000002",
            Layout::Kitti,
            Task::Stereo,
            (1242, 375),
            0.216,
        ),
        (
            "kitti2015_stereo/000046",
            Layout::Kitti,
            Task::Stereo,
            (1242, 375),
            0.118,
        ),
    ];
    for (dir, layout, task, size, valid) in cases {
        let s = Scene::from_dir_task(&data.join(dir), Some(task), &l)
            .unwrap_or_else(|e| panic!("{dir}: {e}"));
        assert_eq!(s.layout, layout, "{dir}");
        assert_eq!(s.task, task, "{dir}");
        assert_eq!((s.width(), s.height()), size, "{dir}");
        let gt = s.gt.as_ref().unwrap_or_else(|| panic!("{dir}: GT"));
        let c = gt.channels();
        assert_eq!(c, if task == Task::Flow { 2 } else { 1 }, "{dir}");
        let n_valid = gt
            .as_slice()
            .chunks_exact(c)
            .filter(|p| p.iter().all(|v| v.is_finite()))
            .count();
        let frac = n_valid as f64 / gt.len_pixels() as f64;
        assert!(
            (frac - valid).abs() < 0.01,
            "{dir}: valid fraction {frac}, MANIFEST {valid}"
        );
    }
}

#[test]
fn real_flow_ground_truth_round_trips() {
    let Some(data) = shared_data("real_flow_ground_truth_round_trips") else {
        return;
    };
    let dir = tempfile::tempdir().expect("temp dir");
    let l = Limits::default();
    let flo = io::read_flo(&data.join("sintel/cave_2/flow/frame_0002.flo"), &l).expect("read");
    // MANIFEST: cave_2 max 46.4 px.
    let max = flo
        .as_slice()
        .chunks_exact(2)
        .filter(|p| p[0].is_finite())
        .map(|p| p[0].hypot(p[1]))
        .fold(0.0f32, f32::max);
    assert!((max - 46.4).abs() < 0.1, "max {max}");
    let p = dir.path().join("f.flo");
    io::write_flo(&p, &flo, false).expect("write flo");
    assert!(same(&io::read_flo(&p, &l).expect("read back"), &flo));
    // Through KITTI flow PNG: quantised to 1/64 px.
    let p = dir.path().join("f.png");
    io::write_kitti_flow(&p, &flo, false).expect("write kitti flow");
    let k = io::read_kitti_flow(&p, &l).expect("read kitti flow");
    for (a, b) in flo.as_slice().iter().zip(k.as_slice()) {
        assert!((a - b).abs() <= 1.0 / 128.0 + 1e-6 || (a.is_nan() && b.is_nan()));
    }
    // Real KITTI disparity and ETH3D PFM read and round trip.
    let kd = io::read_kitti_disparity(&data.join("kitti2012/000010/disp_noc/000010_10.png"), &l)
        .expect("kitti disp");
    let p = dir.path().join("k.png");
    io::write_kitti_disparity(&p, &kd, false).expect("write");
    assert!(same(&io::read_kitti_disparity(&p, &l).expect("read"), &kd));
    let e = io::read_pfm(&data.join("eth3d/playground/disp0.pfm"), &l).expect("eth3d pfm");
    let p = dir.path().join("e.pfm");
    io::write_pfm(&p, &e, false).expect("write");
    assert!(same(&io::read_pfm(&p, &l).expect("read"), &e));
}

#[test]
fn every_shared_scene_is_discovered_with_its_tasks() {
    let Some(data) = shared_data("every_shared_scene_is_discovered_with_its_tasks") else {
        return;
    };
    let found = sdc_engine::scene::discover_scenes(&data);
    let with =
        |name: &str, task: Task| found.iter().any(|f| f.name == name && f.task == Some(task));
    // MANIFEST.md: 63 KITTI 2012 quadruplets (000008 with flow too), 3 KITTI 2015 scene-flow
    // scenes (stereo and flow GT), 1 KITTI 2015 stereo, Middlebury 2001 (6), 2003 (2), 2005 Art,
    // ETH3D, FlyingThings3D, FlyingChairs (2), Sintel (7), Middlebury flow (7 with GT).
    let count = |prefix: &str, task: Task| {
        found
            .iter()
            .filter(|f| f.name.starts_with(prefix) && f.task == Some(task))
            .count()
    };
    assert_eq!(count("kitti2012/", Task::Stereo), 63);
    assert_eq!(count("kitti2012/", Task::Flow), 1);
    assert_eq!(count("kitti2015/", Task::Stereo), 3);
    assert_eq!(count("kitti2015/", Task::Flow), 3);
    assert_eq!(count("kitti2015_stereo/", Task::Stereo), 1);
    assert_eq!(count("middlebury2001/", Task::Stereo), 6);
    assert_eq!(count("middlebury2003/", Task::Stereo), 2);
    assert_eq!(count("sintel/", Task::Flow), 7);
    assert_eq!(count("flyingchairs/", Task::Flow), 2);
    assert_eq!(count("middlebury_flow/", Task::Flow), 7);
    for (name, task) in [
        ("middlebury2005/art", Task::Stereo),
        ("flyingthings3d/A-0032-0006", Task::Stereo),
        ("eth3d/playground", Task::Stereo),
        ("kitti2012/000008", Task::Stereo),
        ("kitti2012/000008", Task::Flow),
    ] {
        assert!(with(name, task), "{name} ({task}) not discovered");
    }
    // Scene-flow quadruplets: every KITTI 2012 folder (left/right at t and t+1) and the three
    // KITTI 2015 scene-flow scenes, not the stereo-only KITTI 2015 one.
    let quads = sdc_engine::scene::discover_quadruplets(&data);
    assert_eq!(
        quads
            .iter()
            .filter(|(n, _)| n.starts_with("kitti2012/"))
            .count(),
        63
    );
    assert_eq!(
        quads
            .iter()
            .filter(|(n, _)| n.starts_with("kitti2015/"))
            .count(),
        3
    );
    assert_eq!(quads.len(), 66, "{quads:?}");
    // Every pair found loads, and a folder with two tasks loads each of them.
    let l = Limits::default();
    for (f, s) in sdc_engine::scene::load_all(&data.join("kitti2015"), None, &l) {
        let s = s.unwrap_or_else(|e| panic!("{}: {e}", f.name));
        assert_eq!(Some(s.task), f.task, "{}", f.name);
        assert!(s.gt.is_some(), "{}: GT", f.name);
        assert_eq!(f.tasks_in_folder, 2);
        assert!(f.out_dir(Path::new("out")).ends_with(s.task.to_string()));
    }
}
