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
        "wta",
        "--views",
        "images",
        "--rerun-save",
        rrd.to_str().expect("utf-8"),
    ]);
    assert!(r.ok, "{}", r.stderr);
    let e = entities(&rrd);
    for want in [
        "/scene/first",
        "/scene/second",
        "/scene/ground_truth",
        "/features/census/first_pca",
        "/matchers/census/wta/disparity",
        "/matchers/census/wta/error",
        "/matchers/census/wta/bad3_all",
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
