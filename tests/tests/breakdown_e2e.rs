//! `sdc eval --breakdown`: the bins of one run partition its GT pixels and add up to its
//! metrics; the folder tables pool the scenes' bins; bad requests are refused in one line.

use sdc_tests::{copy_asset_scenes, json, sdc};

fn num(v: &serde_json::Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

/// Per bin of one criterion: (label, GT pixels, bad_all %).
fn bins(criterion: &serde_json::Value) -> Vec<(String, f64, f64)> {
    criterion["bins"]
        .as_array()
        .expect("bins")
        .iter()
        .filter(|b| !b["metrics"].is_null())
        .map(|b| {
            (
                b["label"].as_str().expect("label").to_string(),
                num(&b["metrics"]["gt_pixels"]),
                num(&b["metrics"]["bad_all"]),
            )
        })
        .collect()
}

#[test]
fn the_bins_of_a_run_partition_its_pixels_and_add_up_to_its_metrics() {
    let r = json(&sdc(["eval", "--matcher", "sgm", "--breakdown", "--json"]));
    let all = &r["regions"]["all"];
    let gt = num(&all["gt_pixels"]);
    let bad3_all = num(&r["bad3_all"]);
    let b = r["breakdown"].as_array().expect("a breakdown");
    let names: Vec<&str> = b
        .iter()
        .map(|c| c["criterion"].as_str().expect("name"))
        .collect();
    assert_eq!(names, ["texture", "edges", "magnitude", "border"]);
    for c in b {
        let bins = bins(c);
        assert!(bins.len() >= 2, "cones fills several bins: {bins:?}");
        let pixels: f64 = bins.iter().map(|b| b.1).sum();
        assert_eq!(pixels, gt, "{}: every GT pixel in one bin", c["criterion"]);
        let pooled: f64 = bins.iter().map(|b| b.1 * b.2).sum::<f64>() / pixels;
        assert!(
            (pooled - bad3_all).abs() < 1e-6,
            "{}: bins {pooled} vs run {bad3_all}",
            c["criterion"]
        );
    }
    // What the bins are for: SGM with census fails far more at the GT's discontinuities than
    // away from them (measured on cones: 47.6 % against 8.8 %), on all and on non-occluded
    // pixels.
    let edges = bins(&b[1]);
    let (at, far) = (&edges[0], &edges[edges.len() - 1]);
    assert!(
        at.2 > 2.0 * far.2,
        "at a discontinuity {at:?} vs far {far:?}"
    );
    let noc = |i: usize| num(&b[1]["bins"][i]["noc"]["bad_all"]);
    assert!(noc(0) > 2.0 * noc(edges.len() - 1));
    // The non-occluded parts of the bins add up to the run's noc region.
    for c in b {
        let px: f64 = c["bins"]
            .as_array()
            .expect("bins")
            .iter()
            .filter(|b| !b["noc"].is_null())
            .map(|b| num(&b["noc"]["gt_pixels"]))
            .sum();
        assert_eq!(px, num(&r["regions"]["noc"]["gt_pixels"]));
    }

    // The human output prints the same bins.
    let h = sdc(["eval", "--matcher", "sgm", "--breakdown"]);
    assert!(h.ok, "{}", h.stderr);
    assert!(
        h.stdout.contains("distance to a GT discontinuity"),
        "{}",
        h.stdout
    );
    assert!(h.stdout.contains(&format!("{:.2} %", at.2)), "{}", h.stdout);
}

#[test]
fn a_folder_pools_its_scenes_bins_per_column() {
    let tmp = tempfile::tempdir().expect("tmp");
    let data = tmp.path().join("data");
    copy_asset_scenes(&data, &["cones", "tsukuba"]);
    let d = data.to_str().expect("utf-8");
    let args = |json: bool| {
        let mut a = vec![
            "eval",
            "--data",
            d,
            "--matchers",
            "sgm",
            "--descriptors",
            "census,sift",
            "--breakdown",
        ];
        if json {
            a.push("--json");
        }
        a
    };
    let runs = json(&sdc(args(true)));
    let runs = runs.as_array().expect("array");
    assert_eq!(runs.len(), 4, "2 scenes x 2 descriptors");
    // Pool the magnitude bins of sgm+sift over both scenes by hand.
    let mut sums: Vec<(String, f64, f64)> = Vec::new();
    for r in runs.iter().filter(|r| r["descriptor"] == "sift") {
        for (label, px, bad) in bins(&r["breakdown"][2]) {
            match sums.iter_mut().find(|s| s.0 == label) {
                Some(s) => {
                    s.1 += px;
                    s.2 += px * bad / 100.0;
                }
                None => sums.push((label, px, px * bad / 100.0)),
            }
        }
    }
    let out = sdc(args(false));
    assert!(out.ok, "{}", out.stderr);
    let table: Vec<&str> = out
        .stdout
        .lines()
        .skip_while(|l| !l.contains("GT disparity / flow length"))
        .collect();
    assert!(
        table.first().is_some_and(|l| l.contains("2 scenes")),
        "{}",
        out.stdout
    );
    for (label, px, bad) in &sums {
        let row = table
            .iter()
            .find(|l| l.starts_with(label.as_str()))
            .unwrap_or_else(|| panic!("no row {label}:\n{}", out.stdout));
        let pooled = 100.0 * bad / px;
        // The sift cell: its value and, in brackets, the change against census.
        let cell = format!("{pooled:.1} (");
        assert!(row.contains(&cell), "row {row:?} lacks {cell}");
    }
}

#[test]
fn bad_breakdown_requests_are_refused_in_one_line() {
    // No ground truth: nothing to bin.
    let r = sdc([
        "eval",
        "--left",
        "assets/cones/im2.png",
        "--right",
        "assets/cones/im6.png",
        "--breakdown",
    ]);
    assert!(!r.ok);
    assert!(r.stderr.contains("no ground truth"), "{}", r.stderr);
    assert_eq!(r.stderr.trim().lines().count(), 1, "{}", r.stderr);
    // Scene flow has four components; the breakdown is for stereo and optical flow.
    let r = sdc([
        "eval",
        "--task",
        "sceneflow",
        "--scene",
        "assets/cones",
        "--breakdown",
    ]);
    assert!(!r.ok);
    assert!(r.stderr.contains("--breakdown"), "{}", r.stderr);
}

#[test]
fn every_flow_stage_has_its_bins() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let (a, b, g) = sdc_tests::write_shifted_flow_pair(tmp.path());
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
        "--matcher",
        "ffpp",
        "--descriptor",
        "census",
        "--breakdown",
        "--json",
    ]));
    for stage in ["matching", "filtered", "interpolated"] {
        let st = &v["stages"][stage];
        let gt = num(&st["regions"]["all"]["gt_pixels"]);
        let b = st["breakdown"].as_array().expect("a breakdown per stage");
        assert_eq!(b.len(), 4);
        for c in b {
            let px: f64 = bins(c).iter().map(|b| b.1).sum();
            assert_eq!(px, gt, "{stage} {}", c["criterion"]);
        }
        // A pure shift by (7, -4): every GT flow is 8.06 px long, so one magnitude bin
        // (< 10) holds every pixel, and the GT has no discontinuity.
        let mag = bins(&b[2]);
        assert_eq!(mag.len(), 1, "{stage}: {mag:?}");
        assert_eq!(mag[0].0, "< 10");
        let edges = bins(&b[1]);
        assert_eq!(edges.len(), 1, "{stage}: {edges:?}");
        assert_eq!(edges[0].0, "≥ 10");
    }
}

#[test]
fn triplets_per_bin_add_up_to_each_descriptors_accuracy() {
    let r = json(&sdc([
        "triplets",
        "--count",
        "600",
        "--descriptors",
        "census,sift",
        "--breakdown",
        "--json",
    ]));
    let descs = r["descriptors"].as_object().expect("descriptors");
    assert_eq!(descs.len(), 2);
    for (name, d) in descs {
        let total = num(&d["triplets"]);
        let acc = num(&d["accuracy"]);
        let b = d["breakdown"].as_array().expect("a breakdown");
        assert_eq!(b.len(), 4);
        for c in b {
            let bins = c["bins"].as_array().expect("bins");
            let n: f64 = bins.iter().map(|b| num(&b["triplets"])).sum();
            assert_eq!(
                n, total,
                "{name} {}: every triplet in one bin",
                c["criterion"]
            );
            let right: f64 = bins
                .iter()
                .filter(|b| !b["accuracy"].is_null())
                .map(|b| num(&b["accuracy"]) * num(&b["triplets"]) / 100.0)
                .sum();
            assert!(
                (100.0 * right / total - acc).abs() < 1e-6,
                "{name} {}",
                c["criterion"]
            );
        }
    }
    // Both descriptors are measured on the same triplets, so their bins hold the same counts.
    let counts = |d: &serde_json::Value| -> Vec<f64> {
        d["breakdown"][0]["bins"]
            .as_array()
            .expect("bins")
            .iter()
            .map(|b| num(&b["triplets"]))
            .collect()
    };
    assert_eq!(counts(&descs["census"]), counts(&descs["sift"]));
    let h = sdc([
        "triplets",
        "--count",
        "300",
        "--descriptors",
        "census",
        "--breakdown",
    ]);
    assert!(h.ok, "{}", h.stderr);
    assert!(
        h.stdout
            .contains("accuracy % / AUC by the reference pixel's image texture"),
        "{}",
        h.stdout
    );
}
