//! Stereo with the library: a scene folder (default: the repository's cones sample), SDC and
//! census features, SGM, and bad-3 px against the ground truth.
//!
//! `cargo run --release -p sdc-engine --example stereo [SCENE_DIR]`
use sdc_engine::eval::stereo::{evaluate_stereo, StereoEvalConfig};
use sdc_engine::io::Limits;
use sdc_engine::registry::{make_descriptor, DescriptorOptions, StereoMatcher};
use sdc_engine::scene::Scene;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = std::env::args().nth(1).map_or_else(
        || std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/cones"),
        std::path::PathBuf::from,
    );
    let scene = Scene::from_dir(&dir, &Limits::default())?;
    let config = StereoEvalConfig::default();
    for name in ["census", "sdc"] {
        // The shipped SDC weights are embedded in the library; census has none.
        let (descriptor, _) = make_descriptor(name, &DescriptorOptions::default())?;
        let run = evaluate_stereo(&scene, descriptor.as_ref(), StereoMatcher::Sgm, &config)?;
        let r = &run.report;
        let pct = |v: Option<f64>| v.map_or("no GT".into(), |v| format!("{v:.2} %"));
        let (bad3, density) = (pct(r.bad3_all), pct(r.density));
        println!(
            "{}: SGM + {name}: bad3 {bad3}, density {density}",
            scene.name
        );
    }
    Ok(())
}
