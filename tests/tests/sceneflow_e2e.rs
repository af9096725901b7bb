//! Scene flow end to end: SceneFlowFields on synthetic quadruplets with exact GT (textured
//! with the shipped sample images) and on the KITTI quadruplets of `../shared/data`.

use sdc_engine::descriptor::{Census, DenseSift, Descriptor};
use sdc_engine::io::{self, Limits};
use sdc_engine::matching::ego_motion::RigidMotion;
use sdc_engine::matching::sff::SffConfig;
use sdc_engine::scene::Quadruplet;
use sdc_engine::sceneflow_eval::{evaluate_scene_flow, SceneFlowRun};
use sdc_engine::synthetic::{synthetic_quadruplet, QuadrupletConfig};
use sdc_tests::assets;

fn textures() -> Vec<sdc_engine::Image<f32>> {
    let l = Limits::default();
    [
        "cones/im2.png",
        "tsukuba/scene1.row3.col3.ppm",
        "tsukuba/scene1.row3.col4.ppm",
    ]
    .iter()
    .map(|f| {
        io::read_image(&assets().join(f), &l)
            .expect("asset")
            .image
            .to_gray()
    })
    .collect()
}

fn synthetic() -> Quadruplet {
    let t = textures();
    let refs: Vec<&sdc_engine::Image<f32>> = t.iter().collect();
    synthetic_quadruplet("synthetic", &refs, &QuadrupletConfig::default()).expect("renders")
}

fn print(run: &SceneFlowRun) {
    println!("{}", serde_json::to_string(&run.report).expect("json"));
}

/// Pixels of the static scene: their GT scene flow is the one the true ego-motion predicts.
fn static_region(q: &Quadruplet, ego: &RigidMotion) -> sdc_engine::image::Mask {
    let c = q.calib.expect("synthetic calibration");
    let (d1, d2, fl) = (
        q.gt.d1.as_ref().expect("d1"),
        q.gt.d2.as_ref().expect("d2"),
        q.gt.flow.as_ref().expect("flow"),
    );
    sdc_engine::Image::from_fn(q.width(), q.height(), 1, |x, y, _| {
        let d = f64::from(d1.get(x, y, 0));
        if !d.is_finite() {
            return false;
        }
        let (px, py, pd) = c.project(ego.apply(c.point(x as f64, y as f64, d)));
        (px - x as f64 - f64::from(fl.get(x, y, 0))).abs() < 0.05
            && (py - y as f64 - f64::from(fl.get(x, y, 1))).abs() < 0.05
            && (pd - f64::from(d2.get(x, y, 0))).abs() < 0.05
    })
    .expect("size")
}

#[test]
fn sff_recovers_synthetic_scene_flow_and_the_ego_motion() {
    let q = synthetic();
    let config = QuadrupletConfig::default();
    let n = q.width() * q.height();
    let gt_pixels =
        q.gt.d1
            .as_ref()
            .expect("d1")
            .as_slice()
            .iter()
            .filter(|v| v.is_finite())
            .count();
    assert!(gt_pixels > n / 2, "GT on most pixels: {gt_pixels} of {n}");
    let still = static_region(&q, &config.ego);
    let moving = gt_pixels - still.as_slice().iter().filter(|&&s| s).count();
    assert!(moving > n / 50, "the moving object is in view: {moving} px");
    for (d, filtered_max, interpolated_max) in [
        (&Census::default() as &dyn Descriptor, 1.0, 20.0),
        (&DenseSift::default() as &dyn Descriptor, 3.0, 8.0),
    ] {
        let run = evaluate_scene_flow(&q, d, &SffConfig::default()).expect("runs");
        print(&run);
        let st = &run.report.stages;
        let sf = |s: &sdc_engine::sceneflow_eval::SceneFlowStage| s.all.sf.expect("sf").outliers;
        let name = d.name();
        // Filtering removes most outliers of the raw fields.
        assert!(
            sf(&st.filtered) < filtered_max,
            "{name}: filtered SF outliers {}",
            sf(&st.filtered)
        );
        assert!(
            sf(&st.filtered) < sf(&st.matching) / 4.0,
            "{name}: filtering"
        );
        assert!(st.filtered.all.density.expect("density") > 30.0, "{name}");
        assert!(
            sf(&st.interpolated) < interpolated_max,
            "{name}: interpolated {}",
            sf(&st.interpolated)
        );
        assert_eq!(st.interpolated.all.density, Some(100.0), "{name}: dense");
        if name == "sift" {
            // The ego-motion is found, and refining the static scene with it lowers its
            // flow outliers.
            let ego = run.report.ego_motion.expect("estimated");
            let (angle, dist) = ego.motion.difference(&config.ego);
            assert!(
                angle < 0.2 && dist < 0.1,
                "ego-motion off by {angle} deg, {dist} m"
            );
            let refined = run.output.ego_refined.as_ref().expect("refined");
            let m = |f| sdc_engine::sceneflow_eval::stage_metrics(f, &q.gt, Some(&still));
            let (before, after) = (m(&run.output.interpolated), m(refined));
            let fl = |s: sdc_engine::sceneflow_eval::StageMetrics| s.fl.expect("fl");
            assert!(
                fl(after).outliers < fl(before).outliers && fl(after).epe < fl(before).epe,
                "static scene: Fl {:?} -> {:?}",
                fl(before),
                fl(after)
            );
        }
    }
}
