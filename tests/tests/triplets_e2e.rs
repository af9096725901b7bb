//! End-to-end runs of `sdc triplets`.

use sdc_tests::{assets, json, sdc};

fn run(extra: &[&str]) -> serde_json::Value {
    let mut a = vec![
        "triplets",
        "--count",
        "300",
        "--max-radius",
        "20",
        "--descriptors",
        "census,sift,sobel",
        "--json",
    ];
    a.extend_from_slice(extra);
    json(&sdc(a))
}

#[test]
fn json_report_on_the_embedded_sample() {
    let v = run(&[]);
    assert_eq!(v["count"], 300);
    for d in ["census", "sift", "sobel"] {
        let r = &v["descriptors"][d];
        let acc = r["accuracy"].as_f64().expect("accuracy");
        let auc = r["auc"].as_f64().expect("auc");
        let fpr95 = r["fpr95"].as_f64().expect("fpr95");
        // Real descriptors on a real pair: far better than chance.
        assert!(acc > 75.0 && acc <= 100.0, "{d}: accuracy {acc}");
        assert!(auc > 0.75 && auc <= 1.0, "{d}: auc {auc}");
        assert!((0.0..=1.0).contains(&fpr95), "{d}: fpr95 {fpr95}");
        let rob = r["robustness"].as_array().expect("robustness");
        assert_eq!(rob.len(), 20);
        assert_eq!(rob[0][0], 1);
        // Within-r robustness can only fall with r.
        let vals: Vec<f64> = rob.iter().map(|p| p[1].as_f64().expect("value")).collect();
        assert!(
            vals.windows(2).all(|w| w[1] <= w[0] + 1e-9),
            "{d}: {vals:?}"
        );
        let at: Vec<f64> = r["robustness_at"]
            .as_array()
            .expect("robustness_at")
            .iter()
            .map(|p| p[1].as_f64().expect("value"))
            .collect();
        assert!(
            at.iter().zip(&vals).all(|(a, w)| a + 1e-9 >= *w),
            "at >= within"
        );
    }
    // Deterministic for a seed (timings aside); another seed gives other triplets.
    let strip = |mut v: serde_json::Value| {
        if let Some(m) = v["descriptors"].as_object_mut() {
            for d in m.values_mut() {
                d.as_object_mut().map(|o| o.remove("describe_seconds"));
            }
        }
        v
    };
    assert_eq!(strip(v.clone()), strip(run(&[])));
    assert_ne!(
        v["descriptors"]["census"]["accuracy"],
        run(&["--seed", "7"])["descriptors"]["census"]["accuracy"]
    );
}

#[test]
fn plots_and_csv_are_written() {
    let dir = tempfile::tempdir().expect("temp dir");
    let out = dir.path().join("t");
    let _ = run(&["--out", &out.display().to_string()]);
    for f in [
        "roc.png",
        "robustness.png",
        "robustness_at.png",
        "roc.csv",
        "robustness.csv",
        "report.json",
    ] {
        assert!(out.join(f).is_file(), "{f}");
    }
    let img = sdc_engine::io::read_image(&out.join("roc.png"), &Default::default()).expect("png");
    assert_eq!(img.image.size(), (640, 480));
    let csv = std::fs::read_to_string(out.join("robustness.csv")).expect("csv");
    assert!(csv.starts_with("radius,census_within,census_at,sift_within"));
    assert_eq!(csv.lines().count(), 21);
    // No silent overwrite.
    let r = sdc([
        "triplets",
        "--count",
        "50",
        "--descriptors",
        "census",
        "--out",
        &out.display().to_string(),
    ]);
    assert!(!r.ok && r.stderr.contains("overwrite"), "{}", r.stderr);
}

#[test]
fn scene_without_ground_truth_is_refused() {
    let t = assets().join("tsukuba");
    let r = sdc([
        "triplets",
        "--left",
        &t.join("scene1.row3.col3.ppm").display().to_string(),
        "--right",
        &t.join("scene1.row3.col4.ppm").display().to_string(),
    ]);
    assert!(!r.ok);
    assert!(r.stderr.contains("ground truth"), "{}", r.stderr);
}
