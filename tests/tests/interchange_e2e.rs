//! Descriptors and weights in and out: `sdc describe` writes feature maps as `.npy`, and
//! `sdc eval --features-left/--features-right` (and `--features-dir`, `sdc triplets`, the
//! explorer) match them: a descriptor taken out and brought back gives the matcher's result
//! of the descriptor itself; `sdc export` writes weights that `--weights` reads back.

use sdc_tests::{assets, copy_asset_scenes, json, sdc, write_shifted_flow_pair};

fn cones(name: &str) -> String {
    assets().join("cones").join(name).display().to_string()
}

#[test]
fn a_described_pair_matched_from_its_files_gives_the_descriptors_own_result() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("features");
    let out_s = out.display().to_string();
    let scene = assets().join("cones").display().to_string();
    for (descriptor, matcher) in [("census", "sgm"), ("sift", "wta"), ("census", "elas")] {
        let r = sdc([
            "describe",
            &cones("im2.png"),
            &cones("im6.png"),
            "--descriptor",
            descriptor,
            "--out",
            &out_s,
            "--pca",
            "--overwrite",
        ]);
        assert!(r.ok, "{}", r.stderr);
        assert!(r.stderr.contains("450x375"), "{}", r.stderr);
        let own = json(&sdc([
            "eval",
            "--scene",
            &scene,
            "--descriptor",
            descriptor,
            "--matcher",
            matcher,
            "--json",
        ]));
        let left = out
            .join(format!("im2.{descriptor}.npy"))
            .display()
            .to_string();
        let right = out
            .join(format!("im6.{descriptor}.npy"))
            .display()
            .to_string();
        let from_files = json(&sdc([
            "eval",
            "--scene",
            &scene,
            "--features-left",
            &left,
            "--features-right",
            &right,
            "--matcher",
            matcher,
            "--json",
        ]));
        assert_eq!(from_files["descriptor"], format!("im2.{descriptor}"));
        for key in ["bad3_all", "epe", "density", "max_disp"] {
            assert!(own[key].is_number(), "{key}: {own}");
            assert_eq!(own[key], from_files[key], "{descriptor} + {matcher}: {key}");
        }
        for png in ["im2", "im6"] {
            let p = out.join(format!("{png}.{descriptor}.pca.png"));
            let img = sdc_engine::io::read_image(&p, &Default::default()).expect("pca png");
            assert_eq!(img.image.size(), (450, 375));
            assert_eq!(img.image.channels(), 3);
        }
    }
}

#[test]
fn describe_refuses_to_overwrite_and_leaves_the_old_files() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().display().to_string();
    let args = ["describe", &cones("im2.png"), "--out", &out];
    assert!(sdc(args).ok);
    let path = tmp.path().join("im2.census.npy");
    std::fs::write(&path, b"mine").expect("write");
    let r = sdc(args);
    assert!(!r.ok);
    assert!(
        r.stderr.contains("im2.census.npy") && r.stderr.contains("--overwrite"),
        "{}",
        r.stderr
    );
    assert_eq!(std::fs::read(&path).expect("read"), b"mine");
    assert!(sdc(args.iter().copied().chain(["--overwrite"])).ok);
    let back = sdc_engine::descriptor::read_feature_map(&path, &Default::default(), None)
        .expect("a feature map again");
    assert_eq!((back.width(), back.height(), back.dim()), (450, 375, 32));
}

#[test]
fn feature_files_that_do_not_fit_the_scene_are_refused_naming_the_file() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().display().to_string();
    assert!(
        sdc([
            "describe",
            &cones("im2.png"),
            &cones("im6.png"),
            "--out",
            &out
        ])
        .ok
    );
    let npy = |n: &str| tmp.path().join(n).display().to_string();
    let tsukuba = assets().join("tsukuba").display().to_string();
    let r = sdc([
        "eval",
        "--scene",
        &tsukuba,
        "--features-left",
        &npy("im2.census.npy"),
        "--features-right",
        &npy("im6.census.npy"),
    ]);
    assert!(!r.ok);
    assert!(
        r.stderr.contains("im2.census.npy") && r.stderr.contains("450x375"),
        "{}",
        r.stderr
    );
    assert_eq!(r.stderr.trim().lines().count(), 1, "{}", r.stderr);
    // A flow pair: the flow matchers need a pyramid, which one feature file is not.
    let (a, b, gt) = write_shifted_flow_pair(tmp.path());
    let (a, b, gt) = (
        a.display().to_string(),
        b.display().to_string(),
        gt.display().to_string(),
    );
    let r = sdc([
        "eval",
        "--left",
        &a,
        "--right",
        &b,
        "--gt",
        &gt,
        "--features-left",
        &npy("im2.census.npy"),
        "--features-right",
        &npy("im6.census.npy"),
    ]);
    assert!(!r.ok);
    assert!(r.stderr.contains("image pyramid"), "{}", r.stderr);
}

#[test]
fn triplets_measure_feature_files_beside_the_descriptors_on_the_same_triplets() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("f");
    let out_s = out.display().to_string();
    // A flow pair: triplets need no pyramid, so feature files work for flow here.
    let (a, b, gt) = write_shifted_flow_pair(tmp.path());
    let (a, b, gt) = (
        a.display().to_string(),
        b.display().to_string(),
        gt.display().to_string(),
    );
    let r = sdc(["describe", &a, &b, "--descriptor", "sift", "--out", &out_s]);
    assert!(r.ok, "{}", r.stderr);
    let npy = |n: &str| out.join(n).display().to_string();
    let v = json(&sdc([
        "triplets",
        "--left",
        &a,
        "--right",
        &b,
        "--gt",
        &gt,
        "--descriptors",
        "census,sift",
        "--count",
        "400",
        "--features-left",
        &npy("a.sift.npy"),
        "--features-right",
        &npy("b.sift.npy"),
        "--json",
    ]));
    let d = &v["descriptors"];
    for key in ["accuracy", "auc", "fpr95", "robustness_at", "triplets"] {
        assert!(!d["sift"][key].is_null(), "{key}: {v}");
        assert_eq!(d["sift"][key], d["a.sift"][key], "{key}");
    }
    assert!(d["census"]["triplets"] == d["a.sift"]["triplets"]);
}

#[test]
fn the_explorer_shows_feature_files_beside_the_descriptors() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let feats = tmp.path().join("f");
    let feats_s = feats.display().to_string();
    let r = sdc([
        "describe",
        &cones("im2.png"),
        &cones("im6.png"),
        "--out",
        &feats_s,
    ]);
    assert!(r.ok, "{}", r.stderr);
    let out = tmp.path().join("report");
    let out_s = out.display().to_string();
    let npy = |n: &str| feats.join(n).display().to_string();
    let r = sdc([
        "--headless",
        "--out",
        &out_s,
        "--descriptors",
        "census",
        "--matchers",
        "wta",
        "--views",
        "matchers",
        "--features-left",
        &npy("im2.census.npy"),
        "--features-right",
        &npy("im6.census.npy"),
    ]);
    assert!(r.ok, "{}", r.stderr);
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("metrics.json")).expect("metrics"))
            .expect("json");
    assert_eq!(m["errors"], serde_json::json!([]));
    let files = m["descriptors"]
        .as_array()
        .expect("descriptors")
        .iter()
        .find(|d| d["descriptor"] == "im2.census")
        .expect("the files are a descriptor");
    assert!(files["weights"]
        .as_str()
        .is_some_and(|w| w.contains("im6.census.npy")));
    let bad = |d: &str| {
        m["matchers"]
            .as_array()
            .expect("matchers")
            .iter()
            .find(|r| r["descriptor"] == d)
            .map(|r| r["all"]["bad_all"].clone())
            .expect("a result")
    };
    assert!(bad("census").is_number());
    assert_eq!(bad("census"), bad("im2.census"));
    assert!(out.join("pca_im2.census_1.png").is_file());
}

#[test]
fn a_described_data_folder_is_one_more_column_of_the_batch_table() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let data = tmp.path().join("data");
    copy_asset_scenes(&data, &["cones", "tsukuba"]);
    let data_s = data.display().to_string();
    let feats = tmp.path().join("feats").join("mine");
    let feats_s = feats.display().to_string();
    let r = sdc([
        "describe",
        "--data",
        &data_s,
        "--descriptor",
        "sobel",
        "--out",
        &feats_s,
    ]);
    assert!(r.ok, "{}", r.stderr);
    for scene in ["cones", "tsukuba"] {
        for f in ["first.npy", "second.npy"] {
            assert!(feats.join(scene).join(f).is_file(), "{scene}/{f}");
        }
    }
    let args = [
        "eval",
        "--data",
        &data_s,
        "--matchers",
        "wta,sgm",
        "--descriptors",
        "census,sobel",
        "--features-dir",
        &feats_s,
        "--feature-distance",
        "l1",
    ];
    let table = sdc(args);
    assert!(table.ok, "{}", table.stderr);
    assert!(table.stdout.contains("sgm+mine"), "{}", table.stdout);
    let v = json(&sdc(args.iter().copied().chain(["--json"])));
    let runs = v.as_array().expect("array");
    let get = |m: &str, d: &str, s: &str| {
        runs.iter()
            .find(|r| r["matcher"] == m && r["descriptor"] == d && r["scene"] == s)
            .map(|r| r["bad3_all"].clone())
            .unwrap_or_else(|| panic!("{m}+{d} on {s}: {v}"))
    };
    for m in ["wta", "sgm"] {
        for s in ["cones", "tsukuba"] {
            assert!(get(m, "sobel", s).is_number());
            assert_eq!(get(m, "sobel", s), get(m, "mine", s), "{m} on {s}");
        }
    }
    // The same folder in the triplet evaluation: the row of the descriptor that made it.
    let v = json(&sdc([
        "triplets",
        "--data",
        &data_s,
        "--descriptors",
        "census,sobel",
        "--count",
        "300",
        "--features-dir",
        &feats_s,
        "--feature-distance",
        "l1",
        "--json",
    ]));
    let d = &v["descriptors"];
    for key in ["accuracy", "auc", "robustness_at", "triplets"] {
        assert!(!d["sobel"][key].is_null(), "{key}: {v}");
        assert_eq!(d["sobel"][key], d["mine"][key], "{key}");
    }
    // A folder missing a scene's files fails that scene, naming the file.
    std::fs::remove_file(feats.join("tsukuba").join("second.npy")).expect("rm");
    let r = sdc(args);
    assert!(!r.ok);
    assert!(
        r.stderr.contains("tsukuba") && r.stderr.contains("second.npy"),
        "{}",
        r.stderr
    );
}

#[test]
fn exported_weights_read_back_give_the_same_descriptor() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("tiny.safetensors");
    let out_s = out.display().to_string();
    let r = sdc(["export", "--descriptor", "tiny", "--out", &out_s]);
    assert!(r.ok, "{}", r.stderr);
    let bytes = std::fs::read(&out).expect("written");
    // safetensors: a little-endian u64 header length, then the JSON header.
    let len = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes")) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + len]).expect("header");
    assert_eq!(
        header["blocks.0.convs.0.weight"]["shape"],
        serde_json::json!([16, 3, 3, 3])
    );
    assert!(header["__metadata__"]["sdc_config"]
        .as_str()
        .is_some_and(|c| c.contains("\"tiny\"")));
    let bad = |extra: &[&str]| {
        let mut args = vec!["eval", "--descriptor", "tiny", "--matcher", "sgm", "--json"];
        args.extend_from_slice(extra);
        json(&sdc(args))["bad3_all"].clone()
    };
    assert!(bad(&[]).is_number());
    assert_eq!(bad(&[]), bad(&["--weights", &out_s]));
    // Refused: an existing file, another extension, a hand-made descriptor.
    let r = sdc(["export", "--descriptor", "tiny", "--out", &out_s]);
    assert!(!r.ok && r.stderr.contains("--overwrite"), "{}", r.stderr);
    let pt = tmp.path().join("x.pt").display().to_string();
    let r = sdc(["export", "--out", &pt]);
    assert!(!r.ok && r.stderr.contains(".safetensors"), "{}", r.stderr);
    let st = tmp.path().join("c.safetensors").display().to_string();
    let r = sdc(["export", "--descriptor", "census", "--out", &st]);
    assert!(!r.ok && r.stderr.contains("census"), "{}", r.stderr);
}

#[test]
fn float16_maps_are_half_the_size_and_match_nearly_alike() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().display().to_string();
    let r = sdc([
        "describe",
        &cones("im2.png"),
        &cones("im6.png"),
        "--descriptor",
        "sift",
        "--float16",
        "--out",
        &out,
    ]);
    assert!(r.ok, "{}", r.stderr);
    assert!(r.stderr.contains("float16"), "{}", r.stderr);
    let left = tmp.path().join("im2.sift.npy");
    let size = std::fs::metadata(&left).expect("written").len();
    assert_eq!(size, 128 + 450 * 375 * 128 * 2);
    let scene = assets().join("cones").display().to_string();
    let bad = |extra: &[&str]| {
        let mut args = vec!["eval", "--scene", &scene, "--matcher", "sgm", "--json"];
        args.extend_from_slice(extra);
        json(&sdc(args))["bad3_all"].as_f64().expect("bad3_all")
    };
    let (l, r) = (
        left.display().to_string(),
        tmp.path().join("im6.sift.npy").display().to_string(),
    );
    let own = bad(&["--descriptor", "sift"]);
    let half = bad(&["--features-left", &l, "--features-right", &r]);
    assert!(
        (own - half).abs() < 0.5,
        "sift {own} %, float16 files {half} %"
    );
}
