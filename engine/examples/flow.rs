//! Optical flow with the library: a flow scene folder (default: a synthetic pair warped from
//! the cones image, with exact ground truth), FlowFields++ with SIFT and with SDC, and the
//! outliers after matching, filtering and interpolation.
//!
//! `cargo run --release -p sdc-engine --example flow [SCENE_DIR]`
use sdc_engine::eval::flow::{evaluate_flow, FlowEvalConfig};
use sdc_engine::io::Limits;
use sdc_engine::registry::{make_descriptor, DescriptorOptions, FlowMatcher};
use sdc_engine::scene::{Scene, Task};
use sdc_engine::train::synthetic::{synthetic_scene, SyntheticConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let limits = Limits::default();
    let scene = match std::env::args().nth(1) {
        Some(dir) => Scene::from_dir_task(dir.as_ref(), Some(Task::Flow), &limits)?,
        None => {
            let cones = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/cones");
            let image = Scene::from_dir(&cones, &limits)?.first;
            synthetic_scene(
                "synthetic",
                Task::Flow,
                &image,
                None,
                &SyntheticConfig::default(),
                7,
            )
        }
    };
    for name in ["sift", "sdc"] {
        let (descriptor, _) = make_descriptor(name, &DescriptorOptions::default())?;
        let config = FlowEvalConfig::default();
        let run = evaluate_flow(&scene, descriptor.as_ref(), FlowMatcher::Ffpp, &config)?;
        let s = &run.report.stages;
        let pct = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.1} %"));
        let filtered = s.filtered.as_ref().unwrap_or(&s.matching);
        println!(
            "{}: FF++ + {name}: outliers {} matched, {} filtered (density {}), {} interpolated",
            scene.name,
            pct(s.matching.bad3),
            pct(filtered.bad3),
            pct(filtered.density),
            pct(s.interpolated.bad3)
        );
    }
    Ok(())
}
