//! Scene flow with the library: a KITTI scene-flow folder (default: a ray-cast synthetic
//! quadruplet textured with the cones images, with exact ground truth), SceneFlowFields with
//! census and with SDC, and the KITTI outliers of every stage.
//!
//! `cargo run --release -p sdc-engine --example sceneflow [KITTI_SCENE_DIR]`
use sdc_engine::eval::sceneflow::evaluate_scene_flow;
use sdc_engine::io::Limits;
use sdc_engine::matching::sff::SffConfig;
use sdc_engine::registry::{make_descriptor, DescriptorOptions};
use sdc_engine::scene::{Quadruplet, Scene};
use sdc_engine::train::synthetic::{synthetic_quadruplet, QuadrupletConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let limits = Limits::default();
    let q = match std::env::args().nth(1) {
        Some(dir) => Quadruplet::from_dir(dir.as_ref(), &limits)?,
        None => {
            let cones = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/cones");
            let s = Scene::from_dir(&cones, &limits)?;
            let textures = [s.first.to_gray(), s.second.to_gray()];
            let refs: Vec<_> = textures.iter().collect();
            synthetic_quadruplet("synthetic", &refs, &QuadrupletConfig::default())?
        }
    };
    for name in ["census", "sdc"] {
        let (descriptor, _) = make_descriptor(name, &DescriptorOptions::default())?;
        let run = evaluate_scene_flow(&q, descriptor.as_ref(), &SffConfig::default())?;
        let st = &run.report.stages;
        println!("{name}: matched    {}", st.matching.summary());
        println!("{name}: filtered   {}", st.filtered.summary());
        println!("{name}: interpolated {}", st.interpolated.summary());
    }
    Ok(())
}
