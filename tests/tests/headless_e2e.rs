//! `sdc --headless`: the real app rendered offscreen from a fresh clone (embedded sample).

use sdc_tests::sdc;

#[test]
fn headless_writes_screenshots_maps_metrics_and_a_self_contained_report() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("report");
    let args = [
        "--headless",
        "--out",
        out.to_str().expect("utf-8 path"),
        "--descriptors",
        "census",
        "--matchers",
        "wta,sgm",
        "--views",
        "images,matchers,costs",
        "--size",
        "1000x800",
    ];
    let run = sdc(args);
    assert!(run.ok, "{}", run.stderr);
    for f in [
        "view_images.png",
        "view_matchers.png",
        "view_costs.png",
        "pca_census_1.png",
        "disparity_census_sgm.png",
        "error_census_wta.png",
        "ground_truth.png",
        "metrics.json",
        "report.html",
    ] {
        assert!(out.join(f).is_file(), "{f} missing: {}", run.stdout);
    }
    let shot = std::fs::read(out.join("view_images.png")).expect("png");
    assert_eq!(&shot[1..4], b"PNG");
    // 1000x800 points at 1 pixel per point.
    let w = u32::from_be_bytes([shot[16], shot[17], shot[18], shot[19]]);
    let h = u32::from_be_bytes([shot[20], shot[21], shot[22], shot[23]]);
    assert_eq!((w, h), (1000, 800));
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("metrics.json")).expect("json"))
            .expect("json");
    let matchers = m["matchers"].as_array().expect("matchers");
    assert_eq!(matchers.len(), 2);
    let bad = |name: &str| {
        matchers.iter().find(|r| r["matcher"] == name).expect(name)["all"]["bad_all"]
            .as_f64()
            .expect("bad_all")
    };
    // The same numbers `sdc eval` gives on the sample (census + WTA, tests/expected).
    assert!((bad("wta") - 42.81).abs() < 0.5, "wta {}", bad("wta"));
    assert!(bad("sgm") < bad("wta"));
    let html = std::fs::read_to_string(out.join("report.html")).expect("html");
    assert!(html.contains("data:image/png;base64,"));
    assert!(
        !html.contains("src=\"view_"),
        "images are embedded, not linked"
    );

    // A second run refuses to overwrite without --overwrite.
    let again = sdc(args);
    assert!(!again.ok);
    assert!(again.stderr.contains("report.html"), "{}", again.stderr);
    assert!(again.stderr.contains("overwrite"), "{}", again.stderr);
}

#[test]
fn headless_writes_elas_support_points_with_their_accuracy() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("report");
    let run = sdc([
        "--headless",
        "--out",
        out.to_str().expect("utf-8 path"),
        "--descriptors",
        "census",
        "--matchers",
        "sgm,elas",
        "--views",
        "matchers",
    ]);
    assert!(run.ok, "{}", run.stderr);
    assert!(out.join("support_census_elas.png").is_file());
    assert!(!out.join("support_census_sgm.png").exists(), "SGM has none");
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("metrics.json")).expect("json"))
            .expect("json");
    let matchers = m["matchers"].as_array().expect("matchers");
    let elas = matchers
        .iter()
        .find(|r| r["matcher"] == "elas")
        .expect("elas");
    let s = &elas["support"];
    let (points, with_gt, wrong) = (
        s["points"].as_u64().expect("points"),
        s["with_gt"].as_u64().expect("with_gt"),
        s["wrong"].as_u64().expect("wrong"),
    );
    // A 450x375 image on a 5-px grid has at most ~6700 candidates; after libelas' redundancy
    // removal census keeps about a thousand on cones (measured: 951, 881 with GT, 10.4 % of
    // those wrong: the kept ones lie at depth edges), nearly all with GT.
    assert!(points > 300 && points < 7000, "{s}");
    assert!(with_gt <= points && with_gt > points * 8 / 10, "{s}");
    assert!(wrong > 0 && wrong < with_gt / 5, "{s}");
    let sgm = matchers
        .iter()
        .find(|r| r["matcher"] == "sgm")
        .expect("sgm");
    assert!(sgm.get("support").is_none());
}

#[test]
fn headless_rejects_bad_options_clearly() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().to_str().expect("utf-8").to_string();
    let r = sdc(["--headless", "--out", &out, "--views", "nope"]);
    assert!(
        !r.ok && r.stderr.contains("unknown view `nope`"),
        "{}",
        r.stderr
    );
    let r = sdc(["--headless", "--out", &out, "--descriptors", "sfit"]);
    assert!(
        !r.ok && r.stderr.contains("unknown descriptor `sfit`"),
        "{}",
        r.stderr
    );
    let r = sdc(["--headless"]);
    assert!(!r.ok, "--headless without --out");
}

#[test]
fn headless_names_flow_results_as_flow_and_gives_them_no_disparity_range() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (first, second, gt) = sdc_tests::write_shifted_flow_pair(dir.path());
    let out = dir.path().join("report");
    let p = |x: &std::path::Path| x.to_str().expect("utf-8 path").to_string();
    let run = sdc([
        "--headless".to_string(),
        "--out".into(),
        p(&out),
        "--left".into(),
        p(&first),
        "--right".into(),
        p(&second),
        "--gt".into(),
        p(&gt),
        "--descriptors".into(),
        "census".into(),
        "--matchers".into(),
        "cpm".into(),
        "--views".into(),
        "images".into(),
    ]);
    assert!(run.ok, "{}", run.stderr);
    assert!(out.join("flow_census_cpm.png").is_file(), "{}", run.stdout);
    assert!(out.join("error_census_cpm.png").is_file());
    assert!(!out.join("disparity_census_cpm.png").exists());
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("metrics.json")).expect("json"))
            .expect("json");
    let r = &m["matchers"][0];
    assert_eq!(r["matcher"], "cpm");
    assert!(r.get("max_disp").is_none(), "{r}");
}
