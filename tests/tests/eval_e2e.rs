//! End-to-end runs of `sdc eval` on the shipped assets and, when present, `../shared/data`.

use sdc_tests::{assets, json, root, sdc, shared_data};

fn num(v: &serde_json::Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("`{key}` is not a number in {v}"))
}

#[test]
fn default_run_uses_the_embedded_sample_and_prints_one_json_object() {
    let r = sdc(["eval", "--json"]);
    let v = json(&r);
    assert_eq!(v["task"], "stereo");
    assert_eq!(v["descriptor"], "census");
    assert_eq!(v["matcher"], "wta");
    assert_eq!(v["width"], 450);
    assert_eq!(v["height"], 375);
    // Cones GT reaches 55 px: the default range holds the next multiple of 16 disparities.
    assert_eq!(v["max_disp"], 63);
    for key in ["epe", "bad3", "bad3_all", "density"] {
        let x = num(&v, key);
        assert!(x.is_finite() && x >= 0.0, "{key} = {x}");
    }
    assert!(num(&v, "bad3_all") >= num(&v, "bad3"));
    assert!(num(&v, "density") <= 100.0);
    assert!(v["evaluated_pixels"].as_u64().unwrap_or(0) > 50_000);
    assert!(v["seconds"]["describe"].as_f64().is_some());
    assert!(v["seconds"]["match"].as_f64().is_some());
    // The occlusion mask splits the GT pixels.
    let all = v["regions"]["all"]["gt_pixels"].as_u64().unwrap_or(0);
    let noc = v["regions"]["noc"]["gt_pixels"].as_u64().unwrap_or(0);
    let occ = v["regions"]["occ"]["gt_pixels"].as_u64().unwrap_or(0);
    assert_eq!(all, noc + occ);
    assert!(occ > 0);
}

/// Reference metrics (tests/expected/census_wta.json) must be reproduced within a tolerance.
#[test]
fn sample_metrics_match_the_reference() {
    let expected: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(root().join("tests/expected/census_wta.json"))
            .expect("reference file"),
    )
    .expect("reference JSON");
    let v = json(&sdc(["eval", "--json"]));
    let e = &expected["cones_embedded"];
    for (key, tol) in [
        ("epe", 0.05),
        ("bad3", 0.5),
        ("bad3_all", 0.5),
        ("density", 0.5),
    ] {
        let (got, want) = (num(&v, key), num(e, key));
        assert!(
            (got - want).abs() <= tol,
            "{key}: got {got}, reference {want}"
        );
    }
}

#[test]
fn explicit_paths_with_guessed_scale_and_outputs() {
    let dir = tempfile::tempdir().expect("temp dir");
    let out = dir.path().join("out");
    let t = assets().join("tsukuba");
    let args = |extra: &[&str]| {
        let mut a: Vec<String> = vec![
            "eval".into(),
            "--left".into(),
            t.join("scene1.row3.col3.ppm").display().to_string(),
            "--right".into(),
            t.join("scene1.row3.col4.ppm").display().to_string(),
            "--gt".into(),
            t.join("truedisp.row3.col3.pgm").display().to_string(),
            "--json".into(),
            "--out".into(),
            out.display().to_string(),
        ];
        a.extend(extra.iter().map(|s| s.to_string()));
        a
    };
    let v = json(&sdc(args(&[])));
    assert_eq!(v["width"], 384);
    // Tsukuba GT (scale 16) tops out at 14 px.
    assert_eq!(v["max_disp"], 15);
    assert!(num(&v, "bad3") < 40.0, "census + WTA on tsukuba: {v}");
    for f in ["disparity.pfm", "disparity.png", "error.png", "report.json"] {
        assert!(out.join(f).is_file(), "{f} written");
    }
    let written = sdc_engine::io::read_pfm(&out.join("disparity.pfm"), &Default::default())
        .expect("our own PFM reads back");
    assert_eq!(written.size(), (384, 288));

    // A second run must not overwrite without being asked.
    let before = std::fs::read(out.join("report.json")).expect("report");
    let r = sdc(args(&["--max-disp", "20"]));
    assert!(!r.ok);
    assert!(r.stderr.contains("refusing to overwrite"), "{}", r.stderr);
    assert_eq!(r.stderr.trim().lines().count(), 1);
    assert_eq!(
        std::fs::read(out.join("report.json")).expect("report"),
        before
    );
    let v = json(&sdc(args(&["--max-disp", "20", "--overwrite"])));
    assert_eq!(v["max_disp"], 20);
}

#[test]
fn scene_toml_with_relative_paths() {
    let dir = tempfile::tempdir().expect("temp dir");
    let t = assets().join("cones");
    let toml = format!(
        "name = \"cones-toml\"\ntask = \"stereo\"\nleft = \"{}\"\nright = \"{}\"\ngt = \"{}\"\ngt_scale = 4.0\nnoc_mask = \"{}\"\nmax_disp = 60\n",
        t.join("im2.png").display(),
        t.join("im6.png").display(),
        t.join("disp2.png").display(),
        t.join("occlusion_pandora.png").display()
    );
    let p = dir.path().join("scene.toml");
    std::fs::write(&p, toml).expect("write toml");
    let v = json(&sdc([
        "eval",
        "--scene",
        &p.display().to_string(),
        "--json",
    ]));
    assert_eq!(v["scene"], "cones-toml");
    assert_eq!(v["max_disp"], 60);
    assert!(v["regions"]["noc"].is_object());
    // The same scene as a folder (layout detection) gives the same pixels evaluated.
    let w = json(&sdc([
        "eval",
        "--scene",
        &t.display().to_string(),
        "--max-disp",
        "60",
        "--json",
    ]));
    assert_eq!(v["evaluated_pixels"], w["evaluated_pixels"]);
    assert_eq!(v["epe"], w["epe"]);
}

#[test]
fn bad_input_fails_with_one_line_naming_the_file() {
    let bad = root().join("tests/bad");
    let cases: Vec<(Vec<String>, &str)> = vec![
        (
            vec![
                "--left".into(),
                bad.join("truncated.png").display().to_string(),
                "--right".into(),
                bad.join("truncated.png").display().to_string(),
            ],
            "truncated.png",
        ),
        (
            vec![
                "--left".into(),
                bad.join("pair_left_16x8.png").display().to_string(),
                "--right".into(),
                bad.join("pair_right_8x8.png").display().to_string(),
            ],
            "pair_right_8x8.png",
        ),
        (
            vec![
                "--left".into(),
                assets()
                    .join("tsukuba/scene1.row3.col3.ppm")
                    .display()
                    .to_string(),
                "--right".into(),
                assets()
                    .join("tsukuba/scene1.row3.col4.ppm")
                    .display()
                    .to_string(),
                "--gt".into(),
                bad.join("gt_wrong_size.pfm").display().to_string(),
            ],
            "gt_wrong_size.pfm",
        ),
        (
            vec![
                "--left".into(),
                "no/such/left.png".into(),
                "--right".into(),
                "no/such/right.png".into(),
            ],
            "left.png",
        ),
        (
            vec![
                "--scene".into(),
                bad.join("scene_unknown_key.toml").display().to_string(),
            ],
            "scene_unknown_key.toml",
        ),
        (vec!["--descriptor".into(), "nonsense".into()], "nonsense"),
    ];
    for (args, needle) in cases {
        let mut a = vec!["eval".to_string(), "--json".to_string()];
        a.extend(args);
        let r = sdc(&a);
        assert!(!r.ok, "{a:?} should fail");
        assert_eq!(r.code, Some(1), "{a:?}");
        assert!(r.stdout.is_empty(), "nothing on stdout for {a:?}");
        assert_eq!(r.stderr.trim().lines().count(), 1, "one line: {}", r.stderr);
        assert!(
            r.stderr.contains(needle),
            "`{needle}` named in: {}",
            r.stderr
        );
        assert!(!r.stderr.contains("panicked"), "{}", r.stderr);
    }
}

#[test]
fn flow_scene_with_a_stereo_matcher_is_refused_and_defaults_to_cpm() {
    let Some(data) = shared_data("flow_scene_with_a_stereo_matcher_is_refused_and_defaults_to_cpm")
    else {
        return;
    };
    let scene = data.join("flyingchairs/0000000").display().to_string();
    let r = sdc(["eval", "--scene", &scene, "--matcher", "sgm"]);
    assert!(!r.ok);
    assert!(
        r.stderr.contains("flow scene") && r.stderr.contains("cpm, ffpp"),
        "{}",
        r.stderr
    );
    let v = json(&sdc([
        "eval",
        "--scene",
        &scene,
        "--descriptor",
        "sift",
        "--json",
    ]));
    assert_eq!(v["task"], "flow");
    assert_eq!(v["matcher"], "cpm");
}

/// bad-`threshold` (%) over the scene's GT pixels of two guesses that ignore the images: the
/// all-zero disparity map, and (in expectation) a disparity drawn uniformly from `0 ..= max_disp`.
fn chance_bad3(scene: &sdc_engine::scene::Scene, max_disp: usize, threshold: f64) -> (f64, f64) {
    let gt = scene.gt.as_ref().expect("stereo scene with GT");
    let valid = scene.gt_valid_mask().expect("GT mask");
    let (mut n, mut zero_bad, mut random_bad) = (0usize, 0usize, 0.0f64);
    for (&d, &ok) in gt.as_slice().iter().zip(valid.as_slice()) {
        if !ok {
            continue;
        }
        let d = f64::from(d);
        n += 1;
        zero_bad += usize::from(d > threshold);
        // Integers k in 0..=max_disp with |k - d| <= threshold are good.
        let lo = (d - threshold).ceil().max(0.0);
        let hi = (d + threshold).floor().min(max_disp as f64);
        let good = (hi - lo + 1.0).max(0.0);
        random_bad += 1.0 - good / (max_disp as f64 + 1.0);
    }
    assert!(n > 0, "{}: no GT pixel", scene.name);
    (
        100.0 * zero_bad as f64 / n as f64,
        100.0 * random_bad / n as f64,
    )
}

#[test]
fn every_stereo_scene_of_shared_data() {
    let Some(data) = shared_data("every_stereo_scene_of_shared_data") else {
        return;
    };
    let v = json(&sdc([
        "eval",
        "--data",
        &data.display().to_string(),
        "--matchers",
        "wta,sgm",
        "--json",
    ]));
    let runs = v.as_array().expect("array of reports");
    let names: Vec<&str> = runs.iter().filter_map(|r| r["scene"].as_str()).collect();
    for expected in [
        "middlebury2001/tsukuba",
        "middlebury2001/venus",
        "middlebury2003/cones",
        "middlebury2003/teddy",
        "eth3d/playground",
        "eth3d/terrains_2s",
        "middlebury2014/Adirondack",
        "middlebury2006/Baby1",
        "kitti2012/000000",
    ] {
        assert!(names.contains(&expected), "{expected} in {names:?}");
    }
    assert!(
        runs.iter().all(|r| r.get("error").is_none()),
        "failed scenes: {:?}",
        runs.iter()
            .filter(|r| r.get("error").is_some())
            .collect::<Vec<_>>()
    );
    let (mut wta_runs, mut wta_far_below) = (0usize, Vec::new());
    for r in runs {
        let name = r["scene"].as_str().expect("scene name");
        let matcher = r["matcher"].as_str().expect("matcher");
        let bad3 = num(r, "bad3");
        let density = num(r, "density");
        // Every real scene must be matched far better than a guess that knows nothing of the
        // images: the all-zero disparity map, or a uniform random disparity in the searched
        // range. Both are computed here from the scene's own GT, independently of the pipeline
        // under test.
        let scene = sdc_engine::scene::Scene::from_dir(
            &data.join(name),
            &sdc_engine::io::Limits::default(),
        )
        .unwrap_or_else(|e| panic!("{name}: {e}"));
        let max_disp = r["max_disp"].as_u64().expect("max_disp") as usize;
        let (zero, random) = chance_bad3(&scene, max_disp, num(r, "threshold"));
        let chance = zero.min(random);
        match matcher {
            // SGM (census costs) on every scene: far below chance.
            "sgm" => assert!(
                bad3 < 0.5 * chance,
                "{name}: SGM bad3 {bad3:.1} % is not far below chance (zero guess {zero:.1} %, random {random:.1} %)"
            ),
            // Census + WTA is a weak baseline: it must beat chance on every scene, and be far
            // below it on nearly all. On weakly textured scenes (ETH3D terrains_2s: 75 % bad3
            // against SGM's 3 %) a per-pixel winner is often wrong; that is what SGM's
            // smoothness term is for.
            "wta" => {
                assert!(
                    bad3 < chance,
                    "{name}: WTA bad3 {bad3:.1} % is not below chance (zero guess {zero:.1} %, random {random:.1} %)"
                );
                wta_runs += 1;
                if bad3 < 0.7 * chance {
                    wta_far_below.push(name);
                }
            }
            other => panic!("unexpected matcher {other}"),
        }
        assert!(
            density > 30.0 && density <= 100.0,
            "{name} {matcher}: density {density}"
        );
    }
    assert!(wta_runs > 0, "no WTA run");
    assert!(
        wta_far_below.len() as f64 >= 0.9 * wta_runs as f64,
        "WTA far below chance on only {} of {wta_runs} scenes",
        wta_far_below.len()
    );
}

#[test]
fn learned_descriptors_from_the_cli() {
    // Weights saved by the engine (burnpack + config.json) load through --weights.
    let dir = tempfile::tempdir().expect("temp dir");
    let device = sdc_engine::nn::default_device();
    let config = sdc_engine::nn::SdcNetConfig::sdc();
    let net = sdc_engine::nn::random_weights(&config, 5, &device).expect("init");
    let w = dir.path().join("sdc-weights");
    sdc_engine::nn::save_weights(&w, &net, &config, false).expect("save");
    let t = assets().join("tsukuba");
    let r = sdc([
        "eval",
        "--left",
        &t.join("scene1.row3.col3.ppm").display().to_string(),
        "--right",
        &t.join("scene1.row3.col4.ppm").display().to_string(),
        "--gt",
        &t.join("truedisp.row3.col3.pgm").display().to_string(),
        "--descriptor",
        "sdc",
        "--weights",
        &w.display().to_string(),
        "--json",
    ]);
    let v = json(&r);
    assert_eq!(v["descriptor"], "sdc");
    assert_eq!(v["weights"], w.display().to_string());
    assert!(r.stderr.is_empty(), "no warning with weights: {}", r.stderr);
    // Without weights: sdc and tiny use the shipped weights; --untrained a seeded random
    // network, said so on stderr and in the report.
    let r = sdc(["eval", "--descriptor", "sdc", "--json"]);
    let v = json(&r);
    assert_eq!(v["weights"], "shipped (assets/weights/sdc)", "{v}");
    assert!(r.stderr.is_empty(), "{}", r.stderr);
    let shipped_sdc = num(&v, "bad3_all");
    let r = sdc(["eval", "--descriptor", "sdc", "--untrained", "--json"]);
    let v = json(&r);
    assert!(r.stderr.contains("untrained"), "{}", r.stderr);
    assert!(shipped_sdc < num(&v, "bad3_all"), "{shipped_sdc} vs {v}");
    let r = sdc(["eval", "--descriptor", "tiny", "--json"]);
    let v = json(&r);
    assert!(
        v["weights"].as_str().unwrap_or("").contains("shipped"),
        "{v}"
    );
    assert!(r.stderr.is_empty(), "{}", r.stderr);
    let shipped_bad3 = num(&v, "bad3_all");
    let r = sdc(["eval", "--descriptor", "tiny", "--untrained", "--json"]);
    let v = json(&r);
    assert!(v["weights"].as_str().unwrap_or("").contains("untrained"));
    assert!(r.stderr.contains("untrained"), "{}", r.stderr);
    // Training helps inside WTA stereo on the sample (cones was a training scene; the held-out
    // comparison is in assets/weights/tiny/TRAINING.md).
    assert!(shipped_bad3 < num(&v, "bad3_all"), "{shipped_bad3} vs {v}");
    // A weights folder for the other architecture is refused.
    let r = sdc([
        "eval",
        "--descriptor",
        "tiny",
        "--weights",
        &w.display().to_string(),
    ]);
    assert!(!r.ok);
    assert!(r.stderr.contains("config.json"), "{}", r.stderr);
}

#[test]
fn bench_descriptor_prints_one_json_object() {
    for d in ["census", "tiny"] {
        let v = json(&sdc([
            "bench",
            "descriptor",
            "--descriptor",
            d,
            "--width",
            "40",
            "--height",
            "30",
            "--repeat",
            "1",
            "--json",
        ]));
        assert_eq!(v["descriptor"], d);
        assert_eq!(v["width"], 40);
        assert!(v["seconds"].as_f64().is_some_and(|s| s > 0.0));
        if d == "tiny" {
            // 2 x 369,360 MACs x 1200 pixels.
            let g = v["gflop"].as_f64().expect("gflop");
            assert!((g - 2.0 * 369_360.0 * 1200.0 / 1e9).abs() < 1e-9, "{g}");
        } else {
            assert!(v["gflop"].is_null());
        }
    }
}

#[test]
fn sgm_beats_wta_on_the_sample() {
    let wta = json(&sdc(["eval", "--json"]));
    let sgm = json(&sdc(["eval", "--matcher", "sgm", "--json"]));
    assert_eq!(sgm["matcher"], "sgm");
    let (w, s) = (num(&wta, "bad3_all"), num(&sgm, "bad3_all"));
    assert!(s < w, "SGM bad3_all {s} vs WTA {w}");
    assert!(num(&sgm, "density") > num(&wta, "density"));
}

#[test]
fn elas_on_the_sample_beats_wta_and_is_dense() {
    let wta = json(&sdc(["eval", "--matcher", "wta", "--json"]));
    let elas = json(&sdc(["eval", "--matcher", "elas", "--json"]));
    assert_eq!(elas["matcher"], "elas");
    // Measured: census + ELAS 8.5 % bad3_all at 100 % density vs WTA 42.8 % at 66 %.
    assert!(
        num(&elas, "bad3_all") < num(&wta, "bad3_all") / 2.0,
        "{elas}"
    );
    assert!(num(&elas, "density") > 90.0, "{elas}");
}

#[test]
fn bf16_and_fp32_tiny_agree_inside_the_matchers_on_the_sample() {
    if let Err(e) = sdc_engine::nn::Precision::Bf16.tier() {
        eprintln!("SKIP bf16 matcher comparison: {e}");
        return;
    }
    for matcher in ["wta", "sgm"] {
        let run = |precision: &str| {
            json(&sdc([
                "eval",
                "--descriptor",
                "tiny",
                "--matcher",
                matcher,
                "--precision",
                precision,
                "--json",
            ]))
        };
        let (b, f) = (run("bf16"), run("fp32"));
        for key in ["bad3", "bad3_all"] {
            let (x, y) = (num(&b, key), num(&f, key));
            eprintln!("{matcher} {key}: bf16 {x:.3} fp32 {y:.3}");
            assert!(
                (x - y).abs() <= 0.3,
                "{matcher} {key}: bf16 {x} vs fp32 {y}"
            );
        }
    }
    // Without a bf16 unit the request fails with one line naming the feature; with one, an
    // unknown precision is refused by the parser.
    let r = sdc(["eval", "--descriptor", "tiny", "--precision", "fp16"]);
    assert!(!r.ok && r.stderr.contains("fp16"), "{}", r.stderr);
}

/// The numbers of `line` that follow its first `skip` whitespace-separated words, `%` signs
/// dropped; `original` stays a word.
fn cells(line: &str, skip: usize) -> Vec<String> {
    line.split_whitespace()
        .skip(skip)
        .filter(|t| *t != "%")
        .map(str::to_string)
        .collect()
}

#[test]
fn batch_table_ends_with_means_and_the_change_against_each_matchers_original() {
    let tmp = tempfile::tempdir().expect("tempdir");
    sdc_tests::copy_asset_scenes(tmp.path(), &["cones", "tsukuba"]);
    let data = tmp.path().display().to_string();
    let args = [
        "eval",
        "--data",
        &data,
        "--matchers",
        "wta,sgm",
        "--descriptors",
        "census,sobel",
    ];
    let r = sdc(args);
    assert!(r.ok, "{}", r.stderr);
    let v = json(&sdc(args.iter().copied().chain(["--json"])));
    let runs = v.as_array().expect("array");
    // The means over both scenes from the JSON reports: bad3_all over all pixels; noc only
    // from cones, the one scene with an occlusion mask.
    let mean_of = |m: &str, d: &str| {
        let rs: Vec<&serde_json::Value> = runs
            .iter()
            .filter(|r| r["matcher"] == m && r["descriptor"] == d)
            .collect();
        assert_eq!(rs.len(), 2, "{m}+{d}");
        let all = rs.iter().map(|r| num(r, "bad3_all")).sum::<f64>() / 2.0;
        let noc: Vec<f64> = rs
            .iter()
            .filter_map(|r| r["regions"]["noc"]["bad_all"].as_f64())
            .collect();
        assert_eq!(noc.len(), 1, "{m}+{d}: noc from cones only");
        (noc[0], all)
    };
    let header = r.stdout.lines().next().expect("header");
    let cols = cells(header, 5);
    assert_eq!(cols, ["wta+census", "wta+sobel", "sgm+census", "sgm+sobel"]);
    let mean_line = r
        .stdout
        .lines()
        .find(|l| l.starts_with("mean (2 scenes; noc 1)"))
        .unwrap_or_else(|| panic!("no mean row in\n{}", r.stdout));
    let change_line = r
        .stdout
        .lines()
        .find(|l| l.starts_with("vs original"))
        .unwrap_or_else(|| panic!("no change row in\n{}", r.stdout));
    let means = cells(mean_line, 5);
    let changes = cells(change_line, 2);
    assert_eq!(means.len(), 8, "{mean_line}");
    assert_eq!(changes.len(), 4, "{change_line}");
    for (i, col) in cols.iter().enumerate() {
        let (m, d) = col.split_once('+').expect("matcher+descriptor");
        let (noc, all) = mean_of(m, d);
        let (got_noc, got_all) = means[2 * i].split_once('/').expect("noc/all");
        let close = |got: &str, want: f64| {
            let got: f64 = got.parse().expect("number");
            assert!(
                (got - want).abs() <= 0.051,
                "{col}: {got} against {want:.3}"
            );
        };
        close(got_noc, noc);
        close(got_all, all);
        if d == "census" {
            assert_eq!(changes[i], "original", "{col}");
        } else {
            let (bnoc, ball) = mean_of(m, "census");
            let (cn, ca) = changes[i].split_once('/').expect("noc/all change");
            let close_pct = |got: &str, x: f64, b: f64| {
                let got: f64 = got.parse().expect("number");
                let want = 100.0 * (x - b) / b;
                assert!(
                    (got - want).abs() <= 0.051,
                    "{col}: {got} % against {want:.3} %"
                );
            };
            close_pct(cn, noc, bnoc);
            close_pct(ca, all, ball);
        }
    }
}

#[test]
fn middlebury_2005_2006_scale_follows_the_data_without_a_scene_toml() {
    let Some(data) =
        shared_data("middlebury_2005_2006_scale_follows_the_data_without_a_scene_toml")
    else {
        return;
    };
    let limits = sdc_engine::io::Limits::default();
    // Third-size copies storing full-size disparities (their scene.toml says gt_scale = 3),
    // and the older Art copy whose values are at its own size (no scene.toml, scale 1).
    for (scene, want) in [
        ("middlebury2006/Baby1", 3.0f32),
        ("middlebury2005/Books", 3.0),
        ("middlebury2005/art", 1.0),
    ] {
        let src = data.join(scene);
        let dir = tempfile::tempdir().expect("temp dir");
        for f in ["view1.png", "view5.png", "disp1.png", "disp5.png"] {
            std::fs::copy(src.join(f), dir.path().join(f)).expect("copy");
        }
        let s = sdc_engine::scene::Scene::from_dir(dir.path(), &limits).expect("loads");
        let raw = sdc_engine::io::read_scaled_disparity(&src.join("disp1.png"), 1.0, &limits)
            .expect("gt");
        let gt = s.gt.as_ref().expect("gt");
        let (mut n, mut off) = (0usize, 0usize);
        for (g, r) in gt.as_slice().iter().zip(raw.as_slice()) {
            if g.is_finite() && r.is_finite() {
                n += 1;
                off += usize::from((g * want - r).abs() > 1e-3);
            }
        }
        assert!(n > 10_000, "{scene}: {n} GT pixels");
        assert_eq!(off, 0, "{scene}: not read at scale {want}");
        if src.join("scene.toml").is_file() {
            let t = sdc_engine::scene::Scene::from_dir(&src, &limits).expect("toml");
            assert_eq!(t.gt.as_ref().map(|g| g.size()), Some(gt.size()));
        }
    }
}

#[test]
fn matcher_settings_reach_sgm_and_elas_and_bad_ones_are_refused() {
    let run = |extra: &[&str]| {
        let mut a = vec!["eval", "--json"];
        a.extend_from_slice(extra);
        json(&sdc(a))
    };
    // SGM's penalties change its result; the defaults are the reference implementation's.
    let sgm = run(&["--matcher", "sgm"]);
    let same = run(&["--matcher", "sgm", "--sgm-p1", "10", "--sgm-p2", "120"]);
    let other = run(&["--matcher", "sgm", "--sgm-p1", "20", "--sgm-p2", "300"]);
    assert_eq!(num(&sgm, "bad3_all"), num(&same, "bad3_all"));
    assert_ne!(num(&sgm, "bad3_all"), num(&other, "bad3_all"));
    // ELAS's ROBOTICS preset does not fill gaps as MIDDLEBURY does.
    let mid = run(&["--matcher", "elas"]);
    let rob = run(&["--matcher", "elas", "--elas-preset", "robotics"]);
    assert!(
        num(&rob, "density") < num(&mid, "density"),
        "{rob} vs {mid}"
    );
    // Bad settings are one-line errors naming the option.
    let r = sdc([
        "eval",
        "--matcher",
        "sgm",
        "--sgm-p1",
        "50",
        "--sgm-p2",
        "20",
    ]);
    assert!(
        !r.ok && r.stderr.contains("--sgm-p1 / --sgm-p2"),
        "{}",
        r.stderr
    );
    let r = sdc(["eval", "--matcher", "elas", "--elas-preset", "kitti"]);
    assert!(!r.ok && r.stderr.contains("robotics"), "{}", r.stderr);
}

#[test]
fn the_strided_baselines_run_untrained_in_triplets_and_matchers_with_table_1s_columns() {
    let r = sdc([
        "triplets",
        "--descriptors",
        "l2net,patchbatch,2stream,ffcnn",
        "--untrained",
        "--count",
        "200",
    ]);
    assert!(r.ok, "{}", r.stderr);
    // The last three columns: RF, size, factor.
    let tail = |name: &str| -> Vec<String> {
        let line = r.stdout.lines().find(|l| l.starts_with(name)).unwrap_or("");
        let mut v: Vec<String> = line
            .split_whitespace()
            .rev()
            .take(3)
            .map(String::from)
            .collect();
        v.reverse();
        v
    };
    assert_eq!(tail("l2net"), ["32", "1.34M", "4"], "{}", r.stdout);
    assert_eq!(tail("patchbatch"), ["51", "0.92M", "16"], "{}", r.stdout);
    assert_eq!(tail("2stream"), ["64", "2.41M", "4"], "{}", r.stdout);
    assert_eq!(tail("ffcnn"), ["56", "4.89M", "4"], "{}", r.stdout);
    assert!(
        r.stderr.contains("sdc train --preset l2net"),
        "{}",
        r.stderr
    );
    // Inside a matcher: a full-resolution map (upsampled from 1/4), metrics on the sample.
    let r = sdc([
        "eval",
        "--descriptor",
        "l2net",
        "--untrained",
        "--matcher",
        "sgm",
        "--json",
    ]);
    let v = json(&r);
    let bad3 = num(&v, "bad3_all");
    assert!(bad3 > 0.0 && bad3 < 100.0, "{v}");
    // The two-stream net too (two maps, at 1/4 and 1/8, concatenated per pixel).
    let r = sdc([
        "eval",
        "--descriptor",
        "2stream",
        "--untrained",
        "--matcher",
        "wta",
        "--json",
    ]);
    let v = json(&r);
    let bad3 = num(&v, "bad3_all");
    assert!(bad3 > 0.0 && bad3 < 100.0, "{v}");
    // Without --untrained, or with weights: one clear line each.
    let r = sdc(["eval", "--descriptor", "l2net"]);
    assert!(!r.ok && r.stderr.contains("--untrained"), "{}", r.stderr);
    let r = sdc([
        "eval",
        "--descriptor",
        "patchbatch",
        "--weights",
        "assets/weights/sdc",
    ]);
    assert!(
        !r.ok && r.stderr.contains("`sdc`") && r.stderr.contains("`patchbatch`"),
        "{}",
        r.stderr
    );
}
