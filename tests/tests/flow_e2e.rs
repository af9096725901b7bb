//! End-to-end runs of `sdc eval --task flow` (CPM, FlowFields++, interpolation) on a generated
//! pair with exact GT and, when present, on the flow scenes of `../shared/data`.

use sdc_tests::{json, sdc, shared_data, write_noisy_shifted_flow_pair, write_shifted_flow_pair};

fn num(v: &serde_json::Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("`{key}` is not a number in {v}"))
}

#[test]
fn cpm_and_ffpp_recover_a_shift_and_report_every_stage() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let (a, b, g) = write_shifted_flow_pair(tmp.path());
    let (a, b, g) = (
        a.display().to_string(),
        b.display().to_string(),
        g.display().to_string(),
    );
    let v = json(&sdc([
        "eval",
        "--first",
        &a,
        "--second",
        &b,
        "--gt",
        &g,
        "--descriptor",
        "sift",
        "--json",
    ]));
    // The default flow matcher is CPM; a flow GT makes it a flow scene.
    assert_eq!(v["task"], "flow");
    assert_eq!(v["matcher"], "cpm");
    let m = &v["stages"]["matching"];
    assert!(v["stages"]["filtered"].is_null());
    assert!(num(m, "bad3") < 2.0, "CPM matches: {m}");
    assert!(m["matches"].as_u64().unwrap_or(0) > 2000);
    assert!(num(m, "density") > 80.0 && num(m, "density") <= 100.0);
    let i = &v["stages"]["interpolated"];
    assert!(num(i, "epe") < 0.5, "interpolated: {i}");
    assert!((num(i, "density") - 100.0).abs() < 1e-9);

    let out = tmp.path().join("ffpp");
    let out_s = out.display().to_string();
    let v = json(&sdc([
        "eval",
        "--first",
        &a,
        "--second",
        &b,
        "--gt",
        &g,
        "--descriptor",
        "census",
        "--matcher",
        "ffpp",
        "--json",
        "--out",
        &out_s,
    ]));
    assert_eq!(v["matcher"], "ffpp");
    let f = &v["stages"]["filtered"];
    assert!(num(f, "bad3") < 2.0, "filtered: {f}");
    assert!(num(f, "density") > 80.0);
    // The dense field before the check has 100 % density and is never better than filtered.
    assert!((num(&v["stages"]["matching"], "density") - 100.0).abs() < 1e-9);
    for name in [
        "flow_matching.flo",
        "flow_filtered.png",
        "flow_interpolated.flo",
        "error_interpolated.png",
        "ground_truth.png",
        "matches.txt",
        "report.json",
    ] {
        assert!(out.join(name).is_file(), "{name} missing");
    }
    let text = std::fs::read_to_string(out.join("matches.txt")).expect("matches.txt");
    let parsed = sdc_engine::matching::flow::matches_from_text(&text).expect("parses");
    assert!(parsed.len() > 1000);
    // Existing outputs are not replaced without --overwrite.
    let r = sdc([
        "eval",
        "--first",
        &a,
        "--second",
        &b,
        "--gt",
        &g,
        "--matcher",
        "ffpp",
        "--out",
        &out_s,
    ]);
    assert!(!r.ok);
    assert!(r.stderr.contains("refusing to overwrite"), "{}", r.stderr);
}

#[test]
fn flow_matcher_on_a_stereo_scene_is_a_clear_error() {
    let r = sdc(["eval", "--matcher", "cpm"]);
    assert!(!r.ok);
    assert!(r.stderr.contains("stereo scene"), "{}", r.stderr);
    let r = sdc(["eval", "--matcher", "nope"]);
    assert!(!r.ok);
    assert!(r.stderr.contains("cpm, ffpp"), "{}", r.stderr);
}

#[test]
fn sintel_alley_cpm_and_ffpp_on_real_data() {
    let Some(data) = shared_data("sintel_alley_cpm_and_ffpp_on_real_data") else {
        return;
    };
    let scene = data.join("sintel/alley_1").display().to_string();
    for (matcher, descriptor) in [("cpm", "sift"), ("ffpp", "tiny")] {
        let v = json(&sdc([
            "eval",
            "--scene",
            &scene,
            "--matcher",
            matcher,
            "--descriptor",
            descriptor,
            "--json",
        ]));
        let i = &v["stages"]["interpolated"];
        // Measured: CPM+SIFT 0.55 px / 2.0 %, FF+++Tiny 0.35 px / 1.6 % (OpenCV DIS 0.34 / 2.2).
        assert!(num(i, "epe") < 0.8, "{matcher}+{descriptor}: {i}");
        assert!(num(i, "bad3") < 3.0, "{matcher}+{descriptor}: {i}");
        // Sintel's occlusion mask splits the GT pixels.
        assert!(i["regions"]["noc"]["gt_pixels"].as_u64().unwrap_or(0) > 0);
        if matcher == "ffpp" {
            let f = &v["stages"]["filtered"];
            assert!(num(f, "density") > 85.0, "{f}");
            assert!(num(f, "bad3") < num(&v["stages"]["matching"], "bad3"));
        }
    }
}

#[test]
fn explicit_sintel_files_with_occ_and_invalid_masks_equal_the_scene_folder() {
    let Some(data) =
        shared_data("explicit_sintel_files_with_occ_and_invalid_masks_equal_the_scene_folder")
    else {
        return;
    };
    let d = data.join("sintel/alley_1");
    let p = |s: &str| d.join(s).display().to_string();
    let scene = d.display().to_string();
    let by_scene = json(&sdc([
        "eval",
        "--scene",
        &scene,
        "--descriptor",
        "census",
        "--json",
    ]));
    let (a, b, g) = (
        p("clean/frame_0002.png"),
        p("clean/frame_0003.png"),
        p("flow/frame_0002.flo"),
    );
    let (o, i) = (p("occlusions/frame_0002.png"), p("invalid/frame_0002.png"));
    let by_files = json(&sdc([
        "eval",
        "--first",
        &a,
        "--second",
        &b,
        "--gt",
        &g,
        "--occ",
        &o,
        "--invalid",
        &i,
        "--descriptor",
        "census",
        "--json",
    ]));
    for stage in ["matching", "interpolated"] {
        let (s, f) = (&by_scene["stages"][stage], &by_files["stages"][stage]);
        assert_eq!(s["regions"], f["regions"], "{stage}");
    }
    assert!(by_files["stages"]["matching"]["regions"]["occ"]["gt_pixels"].as_u64() > Some(1000));
}

#[test]
fn batch_flow_table_ends_with_means_and_the_change_against_sift() {
    let tmp = tempfile::tempdir().expect("tempdir");
    // Two noisy copies of the shifted pair as Middlebury-flow folders (frame10 -> frame11,
    // flow10): the noise leaves both descriptors some outliers.
    for (scene, noise) in [("s1", 0.1), ("s2", 0.2)] {
        let dir = tmp.path().join(scene);
        std::fs::create_dir(&dir).expect("mkdir");
        let (a, b, g) = write_noisy_shifted_flow_pair(&dir, noise);
        for (from, to) in [(a, "frame10.png"), (b, "frame11.png"), (g, "flow10.flo")] {
            std::fs::rename(from, dir.join(to)).expect("rename");
        }
    }
    let data = tmp.path().display().to_string();
    let args = [
        "eval",
        "--data",
        &data,
        "--task",
        "flow",
        "--matchers",
        "cpm",
        "--descriptors",
        "sift,census",
    ];
    let r = sdc(args);
    assert!(r.ok, "{}", r.stderr);
    let v = json(&sdc(args.iter().copied().chain(["--json"])));
    let runs = v.as_array().expect("array");
    let mean_of = |d: &str, stage: &str, key: &str| {
        let xs: Vec<f64> = runs
            .iter()
            .filter(|r| r["descriptor"] == d)
            .map(|r| num(&r["stages"][stage], key))
            .collect();
        assert_eq!(xs.len(), 2, "{d}");
        xs.iter().sum::<f64>() / 2.0
    };
    let row = |label: &str, col: &str| -> Vec<String> {
        let line = r
            .stdout
            .lines()
            .find(|l| l.starts_with(label) && l.contains(col))
            .unwrap_or_else(|| panic!("no `{label}` row for {col} in\n{}", r.stdout));
        line[label.len()..]
            .split_whitespace()
            .skip(1)
            .filter(|t| !matches!(*t, "%" | "/" | "pt"))
            .map(str::to_string)
            .collect()
    };
    let close = |got: &str, want: f64, what: &str| {
        let got: f64 = got.parse().unwrap_or_else(|_| panic!("{what}: `{got}`"));
        assert!(
            (got - want).abs() <= 0.051,
            "{what}: {got} against {want:.3}"
        );
    };
    // mean row: matching bad3, filtered bad3/density, interpolated bad3 (CPM: no filtered
    // stage of its own, so it repeats matching).
    for d in ["sift", "census"] {
        let m = row("mean (2 scenes)", &format!("cpm+{d}"));
        assert_eq!(m.len(), 3, "{m:?}");
        close(&m[0], mean_of(d, "matching", "bad3"), "matching bad3");
        let (fb, fd) = m[1].split_once('/').expect("bad3/density");
        close(fb, mean_of(d, "matching", "bad3"), "filtered bad3");
        close(fd, mean_of(d, "matching", "density"), "filtered density");
        close(
            &m[2],
            mean_of(d, "interpolated", "bad3"),
            "interpolated bad3",
        );
    }
    let c = row("vs original", "cpm+census");
    assert_eq!(c.len(), 4, "{c:?}");
    // Relative change against SIFT's mean; none (`-`) where SIFT's mean is 0 (it can be on
    // this exact shift).
    let pct = |stage: &str| {
        let (x, b) = (
            mean_of("census", stage, "bad3"),
            mean_of("sift", stage, "bad3"),
        );
        (b != 0.0).then(|| 100.0 * (x - b) / b)
    };
    let close_change = |got: &str, want: Option<f64>, what: &str| match want {
        Some(w) => close(got, w, what),
        None => assert_eq!(got, "-", "{what}"),
    };
    close_change(&c[0], pct("matching"), "matching change");
    close_change(&c[1], pct("matching"), "filtered change");
    close(
        &c[2],
        mean_of("census", "matching", "density") - mean_of("sift", "matching", "density"),
        "density change in points",
    );
    close_change(&c[3], pct("interpolated"), "interpolated change");
    assert!(
        pct("interpolated").is_some(),
        "the pair must leave SIFT some interpolation outliers for a relative change:\n{}",
        r.stdout
    );
    assert!(
        !r.stdout
            .lines()
            .any(|l| l.starts_with("vs original") && l.contains("cpm+sift")),
        "SIFT is CPM's original:\n{}",
        r.stdout
    );
}
