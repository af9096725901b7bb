//! `sdc train` end to end on the shipped assets (two scenes: one trains, one validates).

use sdc_engine::nn::{self, DenseSdc, SdcNetConfig};
use sdc_engine::Image;
use sdc_tests::{assets, json, root, sdc};

fn train(out: &std::path::Path, steps: &str, extra: &[&str]) -> sdc_tests::Run {
    let mut a = vec![
        "train".to_string(),
        "--preset".into(),
        "tiny".into(),
        "--data".into(),
        assets().display().to_string(),
        "--steps".into(),
        steps.into(),
        "--batch".into(),
        "8".into(),
        "--val-every".into(),
        "2".into(),
        "--out".into(),
        out.display().to_string(),
    ];
    a.extend(extra.iter().map(|s| s.to_string()));
    sdc(a)
}

fn describe(dir: &std::path::Path) -> Image<f32> {
    let device = nn::default_device();
    let (net, config) =
        nn::load_weights(dir, Some(&SdcNetConfig::tiny()), &device).expect("weights");
    let img = Image::from_fn(30, 20, 3, |x, y, c| {
        ((x * 7 + y * 3 + c) % 11) as f32 / 10.0
    })
    .expect("size");
    DenseSdc::new(config, net, device).describe(&img)
}

#[test]
fn train_writes_weights_log_and_resumes_exactly() {
    let dir = tempfile::tempdir().expect("temp dir");
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let r = train(&a, "6", &[]);
    assert!(r.ok, "{}", r.stderr);
    for f in [
        "model.bpk",
        "config.json",
        "log.csv",
        "train_config.json",
        "checkpoint/state.json",
    ] {
        assert!(a.join(f).is_file(), "{f}");
    }
    let log = std::fs::read_to_string(a.join("log.csv")).expect("log");
    assert_eq!(log.lines().count(), 4, "header + steps 2, 4, 6:\n{log}");
    let info: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(a.join("train_config.json")).expect("cfg"))
            .expect("json");
    assert_eq!(info["validation_scenes"][0], "tsukuba");
    assert_eq!(info["train_scenes"][0], "cones");
    // The output folder refuses to be reused silently.
    let r = train(&a, "6", &[]);
    assert!(!r.ok && r.stderr.contains("not empty"), "{}", r.stderr);
    // 4 steps, then resume to 6: the same weights as 6 straight steps.
    assert!(train(&b, "4", &[]).ok);
    let r = train(&b, "6", &["--resume"]);
    assert!(r.ok, "{}", r.stderr);
    let (wa, wb) = (describe(&a), describe(&b));
    let d = wa
        .as_slice()
        .iter()
        .zip(wb.as_slice())
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max);
    assert!(d < 1e-5, "resumed weights differ by {d}");
    // The trained folder works as --weights.
    let v = json(&sdc([
        "eval",
        "--descriptor",
        "tiny",
        "--weights",
        &a.display().to_string(),
        "--json",
    ]));
    assert_eq!(v["weights"], a.display().to_string());
    let _ = root();
}

#[test]
fn synthetic_data_adds_scene_flow_quadruplets_with_three_tasks() {
    let dir = tempfile::tempdir().expect("temp dir");
    let out = dir.path().join("syn");
    let r = train(&out, "2", &["--synthetic", "3"]);
    assert!(r.ok, "{}", r.stderr);
    let info: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("train_config.json")).expect("cfg"))
            .expect("json");
    let names: Vec<&str> = info["train_scenes"]
        .as_array()
        .expect("train scenes")
        .iter()
        .filter_map(|v| v.as_str())
        .collect();
    // 3 warped pairs and one quadruplet (a third of 3): its stereo, flow and scene-flow pairs.
    assert_eq!(
        names
            .iter()
            .filter(|n| n.starts_with("synthetic/0"))
            .count(),
        3,
        "{names:?}"
    );
    assert_eq!(
        names.iter().filter(|n| **n == "synthetic/sf_0000").count(),
        3,
        "{names:?}"
    );
    assert!(
        r.stderr.contains("synthetic"),
        "the sampling line names the family: {}",
        r.stderr
    );
}
