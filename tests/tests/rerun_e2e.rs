//! `--rerun-save`: the explorer (headless) and training write Rerun recordings; we decode them
//! back with Rerun's own decoder and check what they hold.

use std::collections::BTreeSet;
use std::io::BufReader;

use rerun::external::re_log_encoding::DecoderApp;
use rerun::external::re_log_types::LogMsg;
use rerun::log::Chunk;
use sdc_tests::sdc;

/// Entity paths of every data chunk in an `.rrd`.
fn entities(path: &std::path::Path) -> BTreeSet<String> {
    let file = std::fs::File::open(path).expect("recording exists");
    let decoder = DecoderApp::decode_eager(BufReader::new(file)).expect("a valid .rrd");
    let mut out = BTreeSet::new();
    for msg in decoder {
        if let LogMsg::ArrowMsg(_, arrow) = msg.expect("message decodes") {
            let chunk = Chunk::from_arrow_msg(&arrow).expect("chunk");
            out.insert(chunk.entity_path().to_string());
        }
    }
    out
}

#[test]
fn headless_run_streams_images_maps_costs_and_metrics() {
    let dir = tempfile::tempdir().expect("tempdir");
    let rrd = dir.path().join("explorer.rrd");
    let out = dir.path().join("out");
    let r = sdc([
        "--headless",
        "--out",
        out.to_str().expect("utf-8"),
        "--descriptors",
        "census",
        "--matchers",
        "wta,elas",
        "--views",
        "images",
        "--rerun-save",
        rrd.to_str().expect("utf-8"),
    ]);
    assert!(r.ok, "{}", r.stderr);
    let e = entities(&rrd);
    assert!(
        !e.contains("/matchers/census/wta/support"),
        "only ELAS has support points"
    );
    for want in [
        "/matchers/census/elas/support",
        "/matchers/census/elas/support_wrong_percent",
        "/scene/first",
        "/scene/second",
        "/scene/ground_truth",
        "/features/census/first_pca",
        "/matchers/census/wta/disparity",
        "/matchers/census/wta/error",
        "/matchers/census/wta/bad3_all",
        "/matchers/census/wta/breakdown/texture",
        "/matchers/census/elas/breakdown/edges",
        "/matchers/census/elas/breakdown/magnitude",
        "/matchers/census/elas/breakdown/border",
        "/costs/census",
    ] {
        assert!(e.contains(want), "{want} missing from {e:?}");
    }
    // An existing recording is not replaced without --overwrite.
    let again = sdc([
        "--headless",
        "--out",
        dir.path().join("out2").to_str().expect("utf-8"),
        "--rerun-save",
        rrd.to_str().expect("utf-8"),
    ]);
    assert!(
        !again.ok && again.stderr.contains("explorer.rrd"),
        "{}",
        again.stderr
    );
}

#[test]
fn a_scene_flow_folder_streams_its_scene_flow() {
    let Some(data) = sdc_tests::shared_data("a_scene_flow_folder_streams_its_scene_flow") else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let rrd = dir.path().join("sf.rrd");
    let out = dir.path().join("out");
    let r = sdc([
        "--headless",
        "--out",
        out.to_str().expect("utf-8"),
        data.join("kitti2015/000002").to_str().expect("utf-8"),
        "--descriptors",
        "census",
        "--matchers",
        "wta",
        "--views",
        "sceneflow",
        "--rerun-save",
        rrd.to_str().expect("utf-8"),
    ]);
    assert!(r.ok, "{}", r.stderr);
    let e = entities(&rrd);
    for want in [
        "/sceneflow/census/d1",
        "/sceneflow/census/d2",
        "/sceneflow/census/flow",
        "/sceneflow/census/flow_error",
        "/sceneflow/census/filtered/sf_outliers",
        "/sceneflow/census/ego_refined/sf_outliers",
    ] {
        assert!(e.contains(want), "{want} missing from {e:?}");
    }
    // The headless report has the view and the maps.
    for f in [
        "view_sceneflow.png",
        "sceneflow_census_d2.png",
        "sceneflow_error_census_flow.png",
    ] {
        assert!(out.join(f).is_file(), "{f}");
    }
    let metrics: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).expect("metrics"))
            .expect("json");
    assert_eq!(metrics["scene_flow"][0]["task"], "sceneflow");
}
