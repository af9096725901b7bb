//! Scene flow end to end: SceneFlowFields on synthetic quadruplets with exact GT (textured
//! with the shipped sample images) and on the KITTI quadruplets of `../shared/data`.

use sdc_engine::descriptor::{Census, DenseSift, Descriptor};
use sdc_engine::eval::sceneflow::{evaluate_scene_flow, SceneFlowRun};
use sdc_engine::io::{self, Limits};
use sdc_engine::matching::ego_motion::RigidMotion;
use sdc_engine::matching::sff::SffConfig;
use sdc_engine::scene::Quadruplet;
use sdc_engine::train::synthetic::{synthetic_quadruplet, QuadrupletConfig};
use sdc_tests::assets;

fn textures() -> Vec<sdc_engine::Image<f32>> {
    let l = Limits::default();
    [
        "cones/im2.png",
        "tsukuba/scene1.row3.col3.ppm",
        "tsukuba/scene1.row3.col4.ppm",
    ]
    .iter()
    .map(|f| {
        io::read_image(&assets().join(f), &l)
            .expect("asset")
            .image
            .to_gray()
    })
    .collect()
}

fn synthetic() -> Quadruplet {
    let t = textures();
    let refs: Vec<&sdc_engine::Image<f32>> = t.iter().collect();
    synthetic_quadruplet("synthetic", &refs, &QuadrupletConfig::default()).expect("renders")
}

fn print(run: &SceneFlowRun) {
    println!("{}", serde_json::to_string(&run.report).expect("json"));
}

/// Pixels of the static scene: their GT scene flow is the one the true ego-motion predicts.
fn static_region(q: &Quadruplet, ego: &RigidMotion) -> sdc_engine::image::Mask {
    let c = q.calib.expect("synthetic calibration");
    let (d1, d2, fl) = (
        q.gt.d1.as_ref().expect("d1"),
        q.gt.d2.as_ref().expect("d2"),
        q.gt.flow.as_ref().expect("flow"),
    );
    sdc_engine::Image::from_fn(q.width(), q.height(), 1, |x, y, _| {
        let d = f64::from(d1.get(x, y, 0));
        if !d.is_finite() {
            return false;
        }
        let (px, py, pd) = c.project(ego.apply(c.point(x as f64, y as f64, d)));
        (px - x as f64 - f64::from(fl.get(x, y, 0))).abs() < 0.05
            && (py - y as f64 - f64::from(fl.get(x, y, 1))).abs() < 0.05
            && (pd - f64::from(d2.get(x, y, 0))).abs() < 0.05
    })
    .expect("size")
}

#[test]
fn sff_recovers_synthetic_scene_flow_and_the_ego_motion() {
    let q = synthetic();
    let config = QuadrupletConfig::default();
    let n = q.width() * q.height();
    let gt_pixels =
        q.gt.d1
            .as_ref()
            .expect("d1")
            .as_slice()
            .iter()
            .filter(|v| v.is_finite())
            .count();
    assert!(gt_pixels > n / 2, "GT on most pixels: {gt_pixels} of {n}");
    let still = static_region(&q, &config.ego);
    let moving = gt_pixels - still.as_slice().iter().filter(|&&s| s).count();
    assert!(moving > n / 50, "the moving object is in view: {moving} px");
    for (d, filtered_max, interpolated_max) in [
        (&Census::default() as &dyn Descriptor, 1.0, 20.0),
        (&DenseSift::default() as &dyn Descriptor, 3.0, 8.0),
    ] {
        let run = evaluate_scene_flow(&q, d, &SffConfig::default()).expect("runs");
        print(&run);
        let st = &run.report.stages;
        let sf = |s: &sdc_engine::eval::sceneflow::SceneFlowStage| s.all.sf.expect("sf").outliers;
        let name = d.name();
        // Filtering removes most outliers of the raw fields.
        assert!(
            sf(&st.filtered) < filtered_max,
            "{name}: filtered SF outliers {}",
            sf(&st.filtered)
        );
        assert!(
            sf(&st.filtered) < sf(&st.matching) / 4.0,
            "{name}: filtering"
        );
        assert!(st.filtered.all.density.expect("density") > 30.0, "{name}");
        assert!(
            sf(&st.interpolated) < interpolated_max,
            "{name}: interpolated {}",
            sf(&st.interpolated)
        );
        assert_eq!(st.interpolated.all.density, Some(100.0), "{name}: dense");
        if name == "sift" {
            // The ego-motion is found, and refining the static scene with it lowers its
            // flow outliers.
            let ego = run.report.ego_motion.expect("estimated");
            let (angle, dist) = ego.motion.difference(&config.ego);
            assert!(
                angle < 0.2 && dist < 0.1,
                "ego-motion off by {angle} deg, {dist} m"
            );
            let refined = run.output.ego_refined.as_ref().expect("refined");
            let m = |f| sdc_engine::eval::sceneflow::stage_metrics(f, &q.gt, Some(&still));
            let (before, after) = (m(&run.output.interpolated), m(refined));
            let fl = |s: sdc_engine::eval::sceneflow::StageMetrics| s.fl.expect("fl");
            assert!(
                fl(after).outliers < fl(before).outliers && fl(after).epe < fl(before).epe,
                "static scene: Fl {:?} -> {:?}",
                fl(before),
                fl(after)
            );
        }
    }
}

#[test]
fn kitti_quadruplets_run_end_to_end_with_missing_components_null() {
    let Some(data) =
        sdc_tests::shared_data("kitti_quadruplets_run_end_to_end_with_missing_components_null")
    else {
        return;
    };
    // KITTI 2015: all four components with GT, calibration, the ego-motion stage.
    let dir = data.join("kitti2015/000002");
    let v = sdc_tests::json(&sdc_tests::sdc([
        "eval",
        "--task",
        "sceneflow",
        "--scene",
        &dir.display().to_string(),
        "--descriptor",
        "census",
        "--json",
    ]));
    assert_eq!(v["task"], "sceneflow");
    for stage in ["matching", "filtered", "interpolated", "ego_refined"] {
        let s = &v["stages"][stage];
        for c in ["d1", "d2", "fl", "sf"] {
            let o = s[c]["outliers"].as_f64().unwrap_or(-1.0);
            assert!((0.0..=100.0).contains(&o), "{stage} {c}: {s}");
        }
        assert!(
            s["noc"]["sf"]["outliers"].is_number(),
            "{stage}: noc from the noc GT"
        );
        let density = s["density"].as_f64().expect("density");
        assert!(
            density > 0.0 && density <= 100.0,
            "{stage} density {density}"
        );
    }
    assert_eq!(v["stages"]["interpolated"]["density"], 100.0);
    assert!(
        v["ego_motion"]["inliers"].as_u64().unwrap_or(0) > 100,
        "{}",
        v["ego_motion"]
    );
    // Filtering keeps the matches that survive every check: far fewer outliers.
    let sf = |s: &str| v["stages"][s]["sf"]["outliers"].as_f64().expect("sf");
    assert!(
        sf("filtered") < sf("matching") / 3.0,
        "{} vs {}",
        sf("filtered"),
        sf("matching")
    );
    // KITTI 2012 000008: D1 and Fl GT, no D2, no calibration here: D2 and SF are null and the
    // ego-motion stage is skipped, said so.
    let v = sdc_tests::json(&sdc_tests::sdc([
        "eval",
        "--task",
        "sceneflow",
        "--scene",
        &data.join("kitti2012/000008").display().to_string(),
        "--descriptor",
        "census",
        "--json",
    ]));
    let m = &v["stages"]["matching"];
    assert!(
        m["d1"]["outliers"].is_number() && m["fl"]["outliers"].is_number(),
        "{m}"
    );
    assert!(m["d2"].is_null() && m["sf"].is_null(), "{m}");
    assert!(v["stages"]["ego_refined"].is_null());
    assert_eq!(v["ego_skipped"], "no calibration");
}

#[test]
fn bad_quadruplets_are_one_line_errors_naming_the_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let img = |w: usize, h: usize| {
        sdc_engine::io::image_io::encode_png_u8(
            &sdc_engine::Image::from_fn(w, h, 1, |x, y, _| ((x * 13 + y * 7) % 251) as u8)
                .expect("size"),
        )
        .expect("png")
    };
    let scene = dir.path().join("q");
    for d in ["image_2", "image_3", "calib_cam"] {
        std::fs::create_dir_all(scene.join(d)).expect("mkdir");
    }
    let write = |p: &str, bytes: &[u8]| std::fs::write(scene.join(p), bytes).expect("write");
    write("image_2/000001_10.png", &img(64, 40));
    write("image_3/000001_10.png", &img(64, 40));
    write("image_2/000001_11.png", &img(64, 40));
    let run = |scene: &std::path::Path| {
        sdc_tests::sdc([
            "eval",
            "--task",
            "sceneflow",
            "--scene",
            &scene.display().to_string(),
        ])
    };
    let one_line = |r: &sdc_tests::Run, needle: &str| {
        assert!(!r.ok, "must fail");
        assert_eq!(r.stderr.trim().lines().count(), 1, "{}", r.stderr);
        assert!(r.stderr.contains(needle), "{needle} in {}", r.stderr);
    };
    // The right image at t+1 is missing.
    one_line(&run(&scene), "image_3/000001_11.png");
    // Present but of another size.
    write("image_3/000001_11.png", &img(60, 40));
    one_line(&run(&scene), "000001_11.png");
    // Right size, and a calibration file that does not parse.
    write("image_3/000001_11.png", &img(64, 40));
    write("calib_cam/000001.txt", b"P_rect_02: 1 2 three\n");
    one_line(&run(&scene), "calib_cam/000001.txt");
    // Fixed: it runs (no GT: every component null).
    std::fs::remove_file(scene.join("calib_cam/000001.txt")).expect("rm");
    let v = sdc_tests::json(&sdc_tests::sdc([
        "eval",
        "--task",
        "sceneflow",
        "--scene",
        &scene.display().to_string(),
        "--json",
    ]));
    assert!(v["stages"]["matching"]["d1"].is_null(), "{v}");
}

#[test]
fn the_cross_pair_lands_where_the_scene_flow_says() {
    // Left t → right t+1 at (x + u − d2, y + v): the right image at t+1 shows there what the
    // left image shows at (x, y) (textures rendered, so up to interpolation).
    let q = synthetic();
    let cross = q.cross_pair().expect("Fl and D2");
    let g = cross.gt.as_ref().expect("gt");
    let (mut n, mut err, mut off) = (0usize, 0.0f64, 0.0f64);
    for y in 10..q.height() - 10 {
        for x in 10..q.width() - 10 {
            let (u, v) = (g.get(x, y, 0), g.get(x, y, 1));
            if !(u.is_finite() && v.is_finite()) {
                continue;
            }
            let (tx, ty) = ((x as f32 + u).round(), (y as f32 + v).round());
            if tx < 0.0 || ty < 0.0 || tx >= q.width() as f32 || ty >= q.height() as f32 {
                continue;
            }
            let a = q.left.get(x, y, 0);
            err += f64::from((a - q.right_next.get(tx as usize, ty as usize, 0)).abs());
            // Against no shift at all, to show the GT carries the motion.
            off += f64::from((a - q.right_next.get(x, y, 0)).abs());
            n += 1;
        }
    }
    assert!(n > 1000, "{n} pixels");
    let (err, off) = (err / n as f64, off / n as f64);
    assert!(
        err < 0.5 * off,
        "photometric error {err} with the GT vs {off} without"
    );
    // The three pairs of the quadruplet share its name (one image pair, three tasks).
    let pairs = q.pairs();
    assert_eq!(pairs.len(), 3);
    assert!(pairs.iter().all(|p| p.name == q.name));
}

#[test]
fn a_scene_flow_toml_is_a_quadruplet_and_not_a_pair() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scene = dir.path().join("mine");
    std::fs::create_dir_all(&scene).expect("mkdir");
    let q = synthetic();
    for (f, img) in [
        ("l0.png", &q.left),
        ("r0.png", &q.right),
        ("l1.png", &q.left_next),
        ("r1.png", &q.right_next),
    ] {
        let png = sdc_engine::io::image_io::encode_png_u8(&img.to_gray_u8()).expect("png");
        std::fs::write(scene.join(f), png).expect("write");
    }
    io::write_pfm(&scene.join("d1.pfm"), q.gt.d1.as_ref().expect("d1"), false).expect("pfm");
    let c = q.calib.expect("calib");
    std::fs::write(
        scene.join("scene.toml"),
        format!(
            "task = \"sceneflow\"\nleft = \"l0.png\"\nright = \"r0.png\"\nleft_next = \"l1.png\"\nright_next = \"r1.png\"\nd1 = \"d1.pfm\"\ncalib = {{ focal = {}, cx = {}, cy = {}, baseline = {} }}\n",
            c.focal, c.cx, c.cy, c.baseline
        ),
    )
    .expect("toml");
    assert_eq!(
        sdc_engine::scene::discover_quadruplets(dir.path()),
        vec![("mine".to_string(), scene.clone())]
    );
    assert!(
        sdc_engine::scene::discover_scenes(dir.path()).is_empty(),
        "not a pair"
    );
    let v = sdc_tests::json(&sdc_tests::sdc([
        "eval",
        "--task",
        "sceneflow",
        "--data",
        &dir.path().display().to_string(),
        "--descriptor",
        "census",
        "--json",
    ]));
    let r = &v.as_array().expect("array")[0];
    assert_eq!(r["scene"], "mine");
    assert!(r["stages"]["filtered"]["d1"]["outliers"].is_number(), "{r}");
    assert!(r["stages"]["filtered"]["d2"].is_null() && r["stages"]["filtered"]["sf"].is_null());
    assert!(
        r["ego_motion"].is_object(),
        "calibration from the TOML: {r}"
    );
    // A descriptor grid ends with the means and the change against SIFT, SFF's original.
    let grid = [
        "eval",
        "--task",
        "sceneflow",
        "--data",
        dir.path().to_str().expect("utf-8"),
        "--descriptors",
        "sift,census",
    ];
    let text = sdc_tests::sdc(grid);
    assert!(text.ok, "{}", text.stderr);
    let v = sdc_tests::json(&sdc_tests::sdc(grid.iter().copied().chain(["--json"])));
    let d1 = |d: &str, stage: &str| {
        v.as_array()
            .expect("array")
            .iter()
            .find(|r| r["descriptor"] == d)
            .expect(d)["stages"][stage]["d1"]["outliers"]
            .as_f64()
            .expect("D1 outliers")
    };
    // The D1 value of the `stage`-th stage cell (`d1/d2/fl/sf`; no D2 / flow GT here: `-`).
    let first = |line: &str, stage: usize| -> String {
        let cells: Vec<&str> = line
            .split_whitespace()
            .filter(|t| t.split('/').count() == 4)
            .collect();
        assert_eq!(cells.len(), 4, "four stages in {line}");
        let parts: Vec<&str> = cells[stage].split('/').collect();
        assert_eq!(&parts[1..], ["-", "-", "-"], "{line}");
        parts[0].to_string()
    };
    let line = |prefix: &str, d: &str| {
        let l = text
            .stdout
            .lines()
            .find(|l| l.starts_with(prefix) && l.split_whitespace().any(|t| t == d))
            .unwrap_or_else(|| panic!("no `{prefix}` row for {d}:\n{}", text.stdout));
        l[prefix.len()..].to_string()
    };
    for d in ["sift", "census"] {
        let l = line("mean (1 scene)", d);
        for (i, stage) in [(0, "matching"), (1, "filtered"), (2, "interpolated")] {
            let got: f64 = first(&l, i).parse().expect("number");
            assert!((got - d1(d, stage)).abs() <= 0.0051, "{d} {stage}: {got}");
        }
    }
    let l = line("vs sift %", "census");
    for (i, stage) in [(0, "matching"), (1, "filtered"), (2, "interpolated")] {
        let (x, b) = (d1("census", stage), d1("sift", stage));
        let got = first(&l, i);
        if b == 0.0 {
            assert_eq!(got, "-", "{stage}");
        } else {
            let got: f64 = got.parse().expect("number");
            let want = 100.0 * (x - b) / b;
            assert!((got - want).abs() <= 0.051, "{stage}: {got} against {want}");
        }
    }
    assert!(
        !text.stdout.lines().any(|l| l
            .strip_prefix("vs sift %")
            .is_some_and(|rest| rest.split_whitespace().next() == Some("sift"))),
        "no change row for SIFT itself:\n{}",
        text.stdout
    );
    // --out writes every stage's maps (no D2 / flow GT here: no error maps for them).
    let out = dir.path().join("out");
    let r = sdc_tests::sdc([
        "eval",
        "--task",
        "sceneflow",
        "--scene",
        &scene.display().to_string(),
        "--descriptor",
        "census",
        "--out",
        &out.display().to_string(),
    ]);
    assert!(r.ok, "{}", r.stderr);
    assert!(
        r.stdout.contains("ego_refined"),
        "human summary: {}",
        r.stdout
    );
    for f in [
        "d1_matching.pfm",
        "d1_filtered.png",
        "d2_interpolated.pfm",
        "flow_ego_refined.flo",
        "flow_interpolated.png",
        "error_d1_interpolated.png",
        "report.json",
    ] {
        assert!(out.join(f).is_file(), "{f}");
    }
    assert!(
        !out.join("error_d2_interpolated.png").exists(),
        "no D2 GT, no D2 error map"
    );
    let d1 = io::read_pfm(&out.join("d1_interpolated.pfm"), &Limits::default()).expect("pfm");
    assert_eq!(d1.size(), (q.width(), q.height()));
    // Not replaced without --overwrite.
    let again = sdc_tests::sdc([
        "eval",
        "--task",
        "sceneflow",
        "--scene",
        &scene.display().to_string(),
        "--out",
        &out.display().to_string(),
    ]);
    assert!(
        !again.ok && again.stderr.contains("--overwrite"),
        "{}",
        again.stderr
    );
    // The explorer loads it as a quadruplet (its stereo pair at t as the scene).
    let report = dir.path().join("report");
    let r = sdc_tests::sdc([
        "--headless",
        "--out",
        &report.display().to_string(),
        &scene.display().to_string(),
        "--descriptors",
        "census",
        "--matchers",
        "wta",
        "--views",
        "sceneflow",
    ]);
    assert!(r.ok, "{}", r.stderr);
    assert!(
        report.join("view_sceneflow.png").is_file()
            && report.join("sceneflow_census_d1.png").is_file()
    );
    // As a pair it is refused with what to do instead.
    let run = sdc_tests::sdc(["eval", "--scene", &scene.display().to_string()]);
    assert!(
        !run.ok && run.stderr.contains("--task sceneflow"),
        "{}",
        run.stderr
    );
}
