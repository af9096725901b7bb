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

/// The largest element-wise difference of two feature maps.
fn max_diff(x: &Image<f32>, y: &Image<f32>) -> f32 {
    x.as_slice()
        .iter()
        .zip(y.as_slice())
        .map(|(p, q)| (p - q).abs())
        .fold(0.0f32, f32::max)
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
    let d = max_diff(&describe(&a), &describe(&b));
    assert!(d < 1e-5, "resumed weights differ by {d}");
    // Resuming with other step-shaping settings than the run's is refused (a default --lr
    // once replaced a run's own), naming the setting and the run's command.
    let before = std::fs::read(b.join("checkpoint/state.json")).expect("state");
    for (extra, name) in [
        (&["--lr", "0.01"][..], "learning_rate: run 0.001, now 0.01"),
        (&["--seed", "5"][..], "seed: run 0, now 5"),
        (&["--margin", "1.5"][..], "margin"),
        (&["--warp", "0.2"][..], "warp"),
    ] {
        let mut args = extra.to_vec();
        args.push("--resume");
        let r = train(&b, "8", &args);
        let errors: Vec<&str> = r.stderr.lines().filter(|l| l.contains("error")).collect();
        assert!(
            !r.ok
                && errors.len() == 1
                && errors[0].contains("train_config.json")
                && errors[0].contains(name)
                && errors[0].contains("--preset tiny"),
            "{extra:?}: {}",
            r.stderr
        );
    }
    assert_eq!(
        std::fs::read(b.join("checkpoint/state.json")).expect("state"),
        before,
        "a refused resume leaves the checkpoint as it was"
    );
    // A longer --steps extends the run on its own learning-rate curve: decay by 0.7 every step
    // (a tenth of the first --steps, at least 1), not every 2 steps (a tenth of 20).
    let r = train(&b, "20", &["--resume"]);
    assert!(r.ok, "{}", r.stderr);
    let log = std::fs::read_to_string(b.join("log.csv")).expect("log");
    let lr8: f64 = log
        .lines()
        .find(|l| l.starts_with("8,"))
        .and_then(|l| l.split(',').nth(1))
        .and_then(|v| v.parse().ok())
        .expect("step 8 in the log");
    let want = 0.001 * 0.7f64.powi(8);
    assert!(
        (lr8 - want).abs() < 1e-9,
        "lr at step 8: {lr8}, want {want}"
    );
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

/// `(step, val_loss)` of every validation row of a run's `log.csv`.
fn val_losses(dir: &std::path::Path) -> Vec<(usize, f32)> {
    std::fs::read_to_string(dir.join("log.csv"))
        .expect("log")
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[0].parse().expect("step"), f[3].parse().expect("val_loss"))
        })
        .collect()
}

#[test]
fn best_holds_the_weights_of_the_lowest_validation_loss_and_survives_resume() {
    let dir = tempfile::tempdir().expect("temp dir");
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    assert!(train(&a, "8", &["--lr", "0.01"]).ok);
    let losses = val_losses(&a);
    let (step, loss) = losses
        .iter()
        .copied()
        .min_by(|x, y| x.1.total_cmp(&y.1))
        .expect("validation rows");
    let best: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(a.join("best/best.json")).expect("best.json"),
    )
    .expect("json");
    assert_eq!(best["step"], step, "{losses:?}");
    assert_eq!(best["val_loss"].as_f64().map(|v| v as f32), Some(loss));
    // best/ is a weights folder: the final weights where the last validation was the best,
    // another step's otherwise.
    let d = max_diff(&describe(&a), &describe(&a.join("best")));
    if step == 8 {
        assert!(d < 1e-6, "{d}");
    } else {
        assert!(d > 0.0, "best/ (step {step}) equals the step-8 weights");
    }
    // A resumed run improves on its own best rather than starting a new one: 4 steps then 8
    // keeps the straight run's record.
    assert!(train(&b, "4", &["--lr", "0.01"]).ok);
    let r = train(&b, "8", &["--lr", "0.01", "--resume"]);
    assert!(r.ok, "{}", r.stderr);
    assert_eq!(
        std::fs::read_to_string(b.join("best/best.json")).expect("best.json"),
        std::fs::read_to_string(a.join("best/best.json")).expect("best.json")
    );
    // A damaged record is refused by name before the run goes on.
    std::fs::write(b.join("best/best.json"), "{ not json").expect("write");
    let r = train(&b, "10", &["--lr", "0.01", "--resume"]);
    assert!(
        !r.ok && r.stderr.contains("best.json: not a best-weights record"),
        "{}",
        r.stderr
    );
    // A fresh run with --overwrite drops the older run's best/ and writes its own.
    std::fs::write(b.join("best/stale"), "x").expect("write");
    assert!(train(&b, "2", &["--overwrite"]).ok);
    assert!(!b.join("best/stale").exists() && b.join("best/best.json").is_file());
}

#[test]
fn warp_augmentation_changes_training_resumes_exactly_and_refuses_bad_gradients() {
    let dir = tempfile::tempdir().expect("temp dir");
    let (plain, a, b) = (
        dir.path().join("plain"),
        dir.path().join("a"),
        dir.path().join("b"),
    );
    assert!(train(&plain, "4", &[]).ok);
    let r = train(&a, "4", &["--warp", "0.3"]);
    assert!(r.ok, "{}", r.stderr);
    let info: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(a.join("train_config.json")).expect("cfg"))
            .expect("json");
    assert!((info["run"]["warp"].as_f64().expect("warp") - 0.3).abs() < 1e-6);
    let wa = describe(&a);
    assert!(
        max_diff(&wa, &describe(&plain)) > 1e-4,
        "warped patches change the steps"
    );
    // The warps are drawn from the seed and the step: a resumed run draws the same ones.
    assert!(train(&b, "2", &["--warp", "0.3"]).ok);
    let r = train(&b, "4", &["--warp", "0.3", "--resume"]);
    assert!(r.ok, "{}", r.stderr);
    assert!(max_diff(&wa, &describe(&b)) < 1e-5);
    for bad in ["--warp=0.5", "--warp=-0.1", "--warp=NaN"] {
        let r = train(&dir.path().join("bad"), "2", &[bad, "--overwrite"]);
        assert!(
            !r.ok && r.stderr.contains("warp gradient") && r.stderr.lines().count() <= 2,
            "{bad}: {}",
            r.stderr
        );
    }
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

#[test]
fn init_starts_from_the_given_weights_on_every_cpu_backend() {
    // With a learning rate of ~0, a run started with --init ends with the weights it was given
    // (it used to ignore --init and start from the seeded random weights).
    let dir = tempfile::tempdir().expect("temp dir");
    let given = dir.path().join("given");
    let r = train(&given, "2", &["--seed", "5"]);
    assert!(r.ok, "{}", r.stderr);
    let want = describe(&given);
    for backend in ["fast", "burn"] {
        let out = dir.path().join(backend);
        let r = train(
            &out,
            "2",
            &[
                "--init",
                &given.display().to_string(),
                "--lr",
                "1e-12",
                "--backend",
                backend,
            ],
        );
        assert!(r.ok, "{backend}: {}", r.stderr);
        assert!(
            r.stderr.contains("starting from the weights"),
            "{}",
            r.stderr
        );
        let got = describe(&out);
        let diff = want
            .as_slice()
            .iter()
            .zip(got.as_slice())
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(
            diff < 1e-3,
            "{backend}: the run did not start from --init (max diff {diff})"
        );
        // And a seeded start without --init differs.
        let fresh = dir.path().join(format!("{backend}-fresh"));
        assert!(train(&fresh, "2", &["--lr", "1e-12", "--backend", backend]).ok);
        let other = describe(&fresh);
        let d = want
            .as_slice()
            .iter()
            .zip(other.as_slice())
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(d > 1e-2, "{backend}: the check could not fail ({d})");
    }
    // --max-minutes stops with a checkpoint that resumes.
    let out = dir.path().join("timed");
    let r = train(&out, "100000", &["--max-minutes", "0.0001"]);
    assert!(r.ok, "{}", r.stderr);
    assert!(r.stderr.contains("--max-minutes"), "{}", r.stderr);
    assert!(out.join("checkpoint/state.json").is_file() && out.join("model.bpk").is_file());
    assert!(!train(&dir.path().join("bad"), "2", &["--max-minutes", "0"]).ok);
}

/// Every parameter of the weights in `dir`.
fn params(dir: &std::path::Path) -> Vec<f32> {
    let (net, _) = nn::load_weights(dir, None, &nn::default_device()).expect("weights");
    net.parameters()
}

#[test]
fn average_writes_the_mean_of_two_runs_and_refuses_mixed_architectures() {
    let dir = tempfile::tempdir().expect("temp dir");
    let (a, b, m) = (
        dir.path().join("a"),
        dir.path().join("b"),
        dir.path().join("m"),
    );
    assert!(train(&a, "2", &[]).ok);
    assert!(train(&b, "2", &["--seed", "5"]).ok);
    let s = |p: &std::path::Path| p.display().to_string();
    let r = sdc(["average", &s(&a), &s(&b), "--out", &s(&m)]);
    assert!(r.ok, "{}", r.stderr);
    let (pa, pb, pm) = (params(&a), params(&b), params(&m));
    assert_eq!(pa.len(), pm.len());
    let worst = (0..pa.len())
        .map(|i| (pm[i] - (pa[i] + pb[i]) / 2.0).abs())
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-6, "not the mean: {worst}");
    assert!(
        pa.iter().zip(&pb).any(|(x, y)| (x - y).abs() > 1e-4),
        "two seeds, two runs"
    );
    // The result is a weights folder like any other.
    let v = json(&sdc([
        "eval",
        "--descriptor",
        "tiny",
        "--weights",
        &s(&m),
        "--json",
    ]));
    assert_eq!(v["weights"], s(&m));
    // No silent overwrite; another architecture is refused naming the file.
    let r = sdc(["average", &s(&a), &s(&b), "--out", &s(&m)]);
    assert!(!r.ok && r.stderr.contains("overwrite"), "{}", r.stderr);
    let big = dir.path().join("sdc");
    let device = nn::default_device();
    let net = nn::random_weights(&SdcNetConfig::sdc(), 0, &device).expect("net");
    nn::save_weights(&big, &net, &SdcNetConfig::sdc(), false).expect("save");
    let r = sdc([
        "average",
        &s(&a),
        &s(&big),
        "--out",
        &s(&dir.path().join("x")),
    ]);
    assert!(
        !r.ok && r.stderr.contains(&s(&big)) && r.stderr.contains("architecture"),
        "{}",
        r.stderr
    );
    assert!(!dir.path().join("x").exists());
}

#[test]
fn a_strided_baseline_trains_resumes_and_its_weights_work_everywhere() {
    let dir = tempfile::tempdir().expect("temp dir");
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let data = assets();
    let run = |out: &std::path::Path, steps: &str, extra: &[&str]| {
        let mut args = vec![
            "train",
            "--preset",
            "l2net",
            "--data",
            data.to_str().unwrap_or_default(),
            "--steps",
            steps,
            "--batch",
            "8",
            "--val-every",
            "2",
            "--out",
            out.to_str().unwrap_or_default(),
        ];
        args.extend_from_slice(extra);
        sdc(args)
    };
    let r = run(&a, "4", &[]);
    assert!(r.ok, "{}", r.stderr);
    let info: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(a.join("train_config.json")).expect("cfg"))
            .expect("json");
    assert_eq!(info["backend"], "burn-strided");
    assert_eq!(info["run"]["train"]["strided"]["name"], "l2net");
    // Two steps, resumed to four: the same weights as four straight steps.
    assert!(run(&b, "2", &[]).ok);
    let r = run(&b, "4", &["--resume"]);
    assert!(r.ok, "{}", r.stderr);
    let config = nn::StridedNetConfig::l2net();
    let device = nn::default_device();
    let img = Image::from_fn(40, 30, 3, |x, y, c| {
        ((x * 7 + y * 3 + c) % 11) as f32 / 10.0
    })
    .expect("size");
    let describe = |d: &std::path::Path| {
        let net = nn::load_strided_weights(d, &config, &device).expect("strided weights");
        nn::StridedDense::new(config.clone(), net, device.clone())
            .describe(&img)
            .expect("dense map")
    };
    let d = max_diff(&describe(&a), &describe(&b));
    assert!(d < 1e-5, "resumed strided weights differ by {d}");
    // The trained folder works as --weights, in a matcher and in the triplet table; another
    // network's folder is refused with both named.
    let weights = format!("l2net={}", a.display());
    let v = json(&sdc([
        "eval",
        "--descriptor",
        "l2net",
        "--weights",
        &a.display().to_string(),
        "--matcher",
        "wta",
        "--json",
    ]));
    assert_eq!(v["weights"], a.display().to_string());
    let r = sdc([
        "triplets",
        "--descriptors",
        "l2net,census",
        "--weights",
        &weights,
        "--count",
        "100",
    ]);
    assert!(
        r.ok && r.stdout.lines().any(|l| l.starts_with("l2net")),
        "{}",
        r.stderr
    );
    let r = sdc([
        "eval",
        "--descriptor",
        "ffcnn",
        "--weights",
        &a.display().to_string(),
    ]);
    assert!(
        !r.ok && r.stderr.contains("`l2net`") && r.stderr.contains("`ffcnn`"),
        "{}",
        r.stderr
    );
    let r = sdc([
        "eval",
        "--descriptor",
        "sdc",
        "--weights",
        &a.display().to_string(),
    ]);
    assert!(
        !r.ok && r.stderr.contains("`l2net`") && r.stderr.contains("`sdc`"),
        "{}",
        r.stderr
    );
    // Strided nets train on patches with burn: the dense sampler and the fast trainer are
    // refused in one line each.
    let c = dir.path().join("c");
    let r = run(&c, "2", &["--sampler", "dense"]);
    assert!(
        !r.ok && r.stderr.contains("--sampler patch"),
        "{}",
        r.stderr
    );
    let r = run(&c, "2", &["--backend", "fast", "--overwrite"]);
    assert!(!r.ok && r.stderr.contains("--backend burn"), "{}", r.stderr);
}
