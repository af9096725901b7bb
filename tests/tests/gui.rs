//! The explorer driven through egui_kittest (wgpu renderer; software rendering on Mesa's
//! lavapipe where there is no GPU): load the sample scene, compute a descriptor, click a pixel,
//! open the side-by-side view; snapshots of the main views with a tolerance.

use std::time::Duration;

use egui_kittest::kittest::Queryable;
use egui_kittest::{Harness, SnapshotOptions};
use sdc_app::gui::{AppConfig, ExplorerApp, View};

fn harness(config: AppConfig) -> Harness<'static, ExplorerApp> {
    Harness::builder()
        .with_size(egui::Vec2::new(1280.0, 900.0))
        .wgpu()
        .build_eframe(|cc| ExplorerApp::new(cc, config))
}

/// Steps frames until the app has nothing running.
fn settle(h: &mut Harness<'static, ExplorerApp>) {
    assert!(
        sdc_app::headless::step_until_idle(h, Duration::from_secs(300)),
        "jobs did not finish"
    );
}

fn snapshot_options() -> SnapshotOptions {
    // Software rendering differs slightly between Mesa versions: tolerate small colour
    // differences and a few hundred changed pixels, not a different layout.
    SnapshotOptions::new().threshold(2.0).max_failed_pixels(600)
}

#[test]
fn explorer_loads_computes_clicks_and_compares() {
    let mut h = harness(AppConfig {
        descriptors: vec!["census".into()],
        matchers: vec!["wta".into(), "sgm".into()],
        pixel: Some((10, 10)),
        ..AppConfig::default()
    });
    settle(&mut h);
    let scene = h.state().scene().expect("the sample loads");
    assert_eq!((scene.width(), scene.height()), (450, 375));
    assert!(
        h.state().described().is_empty(),
        "nothing computed before asked"
    );
    h.get_by_label("first image");
    h.snapshot_options("view_images", &snapshot_options());

    h.get_by_label("Compute").click();
    settle(&mut h);
    assert!(h.state().errors().is_empty(), "{:?}", h.state().errors());
    let census = &h.state().described()["census"];
    assert_eq!(census.first.dim(), 31, "9x7 centre-symmetric census");
    assert_eq!(h.state().matched().len(), 2, "census x (wta, sgm)");

    h.get_by_label("Feature PCA").click();
    settle(&mut h);
    h.get_by_label("census PCA first");
    h.snapshot_options("view_features", &snapshot_options());

    // Click the middle of the first image: the selected pixel follows, the cost plot appears.
    h.get_by_label("Match costs").click();
    settle(&mut h);
    let img = h.get_by_label("first image").rect();
    h.get_by_label("first image").click();
    settle(&mut h);
    let (x, y) = h.state().pixel().expect("a pixel is selected");
    assert!(
        (200..250).contains(&x) && (165..210).contains(&y),
        "clicked ({x}, {y}) in {img:?}"
    );
    assert!(h
        .query_by_label_contains(&format!("pixel ({x}, {y})"))
        .is_some());
    h.snapshot_options("view_costs", &snapshot_options());

    h.get_by_label("Matchers").click();
    settle(&mut h);
    h.get_by_label("census sgm disparity");
    h.get_by_label("census wta error");
    assert!(
        h.query_by_label_contains("px, broke").is_some(),
        "difference view shown"
    );
    h.snapshot_options("view_matchers", &snapshot_options());
    // SGM beats WTA on cones with census (measured: 17 % vs 43 % bad3_all).
    let m = h.state().matched();
    let bad = |k: &str| {
        m[&("census".to_string(), k.to_string())]
            .regions
            .all
            .expect("GT")
            .bad_all
    };
    assert!(
        bad("sgm") < bad("wta"),
        "sgm {} vs wta {}",
        bad("sgm"),
        bad("wta")
    );
}

#[test]
fn matchers_view_shows_elas_support_points_on_request() {
    let mut h = harness(AppConfig {
        descriptors: vec!["census".into()],
        matchers: vec!["elas".into()],
        compute_on_start: true,
        ..AppConfig::default()
    });
    settle(&mut h);
    assert!(h.state().errors().is_empty(), "{:?}", h.state().errors());
    h.get_by_label("Matchers").click();
    settle(&mut h);
    h.get_by_label("census elas error");
    assert!(h.query_by_label("census elas support points").is_none());
    h.get_by_label_contains("show its support points").click();
    settle(&mut h);
    h.get_by_label("census elas support points");
    assert!(h.query_by_label("census elas error").is_none());
    assert!(
        h.query_by_label_contains("support points ·").is_some(),
        "the count under the overlay"
    );
}

#[test]
fn breakdown_view_bins_every_result_and_compares_with_the_original() {
    let mut h = harness(AppConfig {
        descriptors: vec!["census".into(), "sift".into()],
        matchers: vec!["sgm".into()],
        compute_on_start: true,
        ..AppConfig::default()
    });
    settle(&mut h);
    assert!(h.state().errors().is_empty(), "{:?}", h.state().errors());
    let m = h.state().matched();
    for ((d, _), r) in m {
        let all = r.regions.all.expect("cones has GT");
        let b = r.breakdown.as_ref().expect("a breakdown with GT");
        assert_eq!(b.len(), 4, "{d}: texture, edges, magnitude, border");
        for c in b {
            let px: usize = c
                .bins
                .iter()
                .filter_map(|b| b.metrics)
                .map(|m| m.gt_pixels)
                .sum();
            assert_eq!(px, all.gt_pixels, "{d} {:?}", c.criterion);
        }
    }
    h.get_by_label("Breakdown").click();
    settle(&mut h);
    assert_eq!(h.state().view, View::Breakdown);
    // One table per criterion, each with a column per result; sift's cells carry the change
    // against census, SGM's original descriptor.
    assert_eq!(h.query_all_by_label("sift + sgm").count(), 4);
    assert_eq!(h.query_all_by_label("census + sgm").count(), 4);
    assert!(
        h.query_all_by_label_contains(" %)").count() >= 16,
        "4 bins x 4 criteria"
    );
    h.get_by_label("distance to a GT discontinuity (px)");
    h.get_by_label("distance to the image border (px; left / right for disparity)");
    h.snapshot_options("view_breakdown", &snapshot_options());
}

#[test]
fn curves_view_scores_the_ticked_descriptors() {
    let mut h = harness(AppConfig {
        descriptors: vec!["census".into(), "sobel".into()],
        matchers: vec![],
        curve_triplets: 300,
        ..AppConfig::default()
    });
    settle(&mut h);
    h.get_by_label("Compute curves").click();
    settle(&mut h);
    assert_eq!(h.state().view, View::Curves);
    let curves = h.state().curves().expect("curves computed");
    assert_eq!(curves.len(), 2);
    for (name, r) in curves {
        assert!(r.triplets > 250, "{name}: {} triplets", r.triplets);
        assert!(
            r.accuracy > 60.0 && r.auc > 0.6,
            "{name}: {} / {}",
            r.accuracy,
            r.auc
        );
    }
    h.get_by_label("ROC");
}

#[test]
fn a_broken_scene_shows_an_error_instead_of_crashing() {
    let dir = tempfile::tempdir().expect("tempdir");
    let left = dir.path().join("left.png");
    std::fs::write(&left, b"not a png").expect("write");
    let mut h = harness(AppConfig {
        source: sdc_app::compute::SceneSource::Files {
            first: left.clone(),
            second: left,
            gt: None,
            gt_scale: None,
        },
        ..AppConfig::default()
    });
    settle(&mut h);
    assert!(h.state().scene().is_none());
    let e = h.state().errors().join(" ");
    assert!(e.contains("left.png"), "{e}");
    assert!(
        h.query_by_label_contains("left.png").is_some(),
        "error shown in the UI"
    );
}

#[test]
fn flow_scene_runs_cpm_and_ffpp_side_by_side() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (first, second, gt) = sdc_tests::write_shifted_flow_pair(dir.path());
    let mut h = harness(AppConfig {
        source: sdc_app::compute::SceneSource::Files {
            first,
            second,
            gt: Some(gt),
            gt_scale: None,
        },
        descriptors: vec!["census".into()],
        matchers: vec!["wta".into(), "cpm".into(), "ffpp".into()],
        ..AppConfig::default()
    });
    settle(&mut h);
    assert_eq!(
        h.state().scene().expect("pair loads").task,
        sdc_engine::scene::Task::Flow
    );
    h.get_by_label("Compute").click();
    settle(&mut h);
    assert!(h.state().errors().is_empty(), "{:?}", h.state().errors());
    // The stereo matcher ticked at start is not run on a flow scene.
    let m = h.state().matched();
    assert_eq!(m.len(), 2, "census x (cpm, ffpp)");
    for (k, stages) in [("cpm", 2), ("ffpp", 3)] {
        let r = &m[&("census".to_string(), k.to_string())];
        assert_eq!(r.stages.len(), stages, "{k}");
        let all = r.regions.all.expect("GT");
        assert!(all.density > 99.0 && all.bad_all < 5.0, "{k}: {all:?}");
    }
    h.get_by_label("Matchers").click();
    settle(&mut h);
    h.get_by_label("census cpm flow");
    h.get_by_label("census ffpp error");
    assert!(h.query_by_label_contains("filtered: bad3").is_some());
    // The flow cost maps of the selected pixel, drawn over several frames from the cache.
    h.get_by_label("Match costs").click();
    settle(&mut h);
    h.get_by_label("census cost map");
}

/// A textured gray pair of `w x h` with long file names (as a CLI-given pair has) in `dir`.
fn long_named_pair(
    dir: &std::path::Path,
    w: usize,
    h: usize,
) -> (std::path::PathBuf, std::path::PathBuf) {
    use sdc_engine::io::image_io::encode_png_u8;
    let tex = |x: usize, y: usize| (((x * 37 + y * 91) ^ (x * y)) % 251) as u8;
    let l = sdc_engine::Image::from_fn(w, h, 1, |x, y, _| tex(x, y)).expect("size");
    let r = sdc_engine::Image::from_fn(w, h, 1, |x, y, _| tex(x + 5, y)).expect("size");
    let deep = dir
        .join("a_rather_long_folder_name_as_people_have")
        .join("and_another_one_below_it");
    std::fs::create_dir_all(&deep).expect("mkdir");
    let paths = (
        deep.join(format!("left_image_of_the_pair_{w}x{h}.png")),
        deep.join(format!("right_image_of_the_pair_{w}x{h}.png")),
    );
    std::fs::write(&paths.0, encode_png_u8(&l).expect("png")).expect("write");
    std::fs::write(&paths.1, encode_png_u8(&r).expect("png")).expect("write");
    paths
}

#[test]
fn the_views_get_most_of_the_width_idle_and_while_computing() {
    let dir = tempfile::tempdir().expect("tempdir");
    let middlebury = long_named_pair(dir.path(), 741, 500);
    let kitti = long_named_pair(dir.path(), 1242, 375);
    let sources = [
        ("sample", sdc_app::compute::SceneSource::Sample),
        (
            "741x500 pair",
            sdc_app::compute::SceneSource::Files {
                first: middlebury.0.clone(),
                second: middlebury.1.clone(),
                gt: None,
                gt_scale: None,
            },
        ),
        (
            "KITTI-shaped pair",
            sdc_app::compute::SceneSource::Files {
                first: kitti.0.clone(),
                second: kitti.1.clone(),
                gt: None,
                gt_scale: None,
            },
        ),
    ];
    for (w, h) in [(1400.0, 1000.0), (1242.0, 600.0)] {
        for (name, source) in sources.clone() {
            let config = AppConfig {
                source,
                descriptors: vec!["census".into()],
                matchers: vec!["wta".into()],
                compute_on_start: true,
                ..AppConfig::default()
            };
            let mut hn = Harness::builder()
                .with_size(egui::Vec2::new(w, h))
                .wgpu()
                .build_eframe(|cc| ExplorerApp::new(cc, config));
            // While loading / computing: the first frames.
            let mut seen_busy = false;
            for _ in 0..4 {
                hn.step();
                seen_busy |= hn.state().busy();
                let c = hn.state().central_width();
                assert!(c > 0.65 * w, "{name} at {w}x{h}, busy: central view {c} px");
            }
            assert!(seen_busy, "{name}: a job was running in the first frames");
            settle(&mut hn);
            // (Pairs without GT get a note that curves need it; nothing else may fail.)
            let errors: Vec<&String> = hn
                .state()
                .errors()
                .iter()
                .filter(|e| !e.contains("curves need it"))
                .collect();
            assert!(errors.is_empty(), "{name}: {errors:?}");
            let c = hn.state().central_width();
            assert!(c > 0.65 * w, "{name} at {w}x{h}, idle: central view {c} px");
        }
    }
}

#[test]
fn a_folder_with_stereo_and_flow_switches_between_them() {
    let Some(data) = sdc_tests::shared_data("a_folder_with_stereo_and_flow_switches_between_them")
    else {
        return;
    };
    let mut h = harness(AppConfig {
        source: sdc_app::compute::SceneSource::Dir(data.join("kitti2015/000002")),
        ..AppConfig::default()
    });
    settle(&mut h);
    assert!(h.state().errors().is_empty(), "{:?}", h.state().errors());
    assert_eq!(
        h.state().scene().expect("loads").task,
        sdc_engine::scene::Task::Stereo,
        "stereo first"
    );
    h.get_by_label("flow").click();
    settle(&mut h);
    let s = h.state().scene().expect("the flow pair loads");
    assert_eq!(s.task, sdc_engine::scene::Task::Flow);
    assert!(s.gt.as_ref().is_some_and(|g| g.channels() == 2), "flow GT");
    // And back.
    h.get_by_label("stereo").click();
    settle(&mut h);
    assert_eq!(
        h.state().scene().expect("loads").task,
        sdc_engine::scene::Task::Stereo
    );
}

#[test]
fn a_scene_flow_folder_runs_sff_in_its_view() {
    let Some(data) = sdc_tests::shared_data("a_scene_flow_folder_runs_sff_in_its_view") else {
        return;
    };
    let mut h = harness(AppConfig {
        source: sdc_app::compute::SceneSource::Dir(data.join("kitti2015/000002")),
        descriptors: vec!["census".into()],
        ..AppConfig::default()
    });
    settle(&mut h);
    assert!(
        h.state().state().quadruplet().is_some(),
        "loaded as a quadruplet too"
    );
    h.state_mut().view = View::SceneFlow;
    settle(&mut h);
    h.get_by_label("Run SceneFlowFields").click();
    settle(&mut h);
    assert!(h.state().errors().is_empty(), "{:?}", h.state().errors());
    let sf = &h.state().state().scene_flow()["census"];
    let stages: Vec<&str> = sf.stages.iter().map(|s| s.stage.as_str()).collect();
    assert_eq!(
        stages,
        ["matching", "filtered", "interpolated", "ego_refined"]
    );
    assert!(
        sf.stages
            .iter()
            .all(|s| s.error.iter().all(Option::is_some)),
        "error maps of D1, D2, Fl"
    );
    assert!(
        h.query_by_label_contains("ego_refined: D1").is_some(),
        "the stage metrics are shown"
    );
    // A stereo pair has no quadruplet: the view says what it needs.
    let mut h = harness(AppConfig::default());
    settle(&mut h);
    h.state_mut().view = View::SceneFlow;
    settle(&mut h);
    assert!(h.query_by_label_contains("needs a quadruplet").is_some());
}
