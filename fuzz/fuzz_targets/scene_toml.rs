#![no_main]
use libfuzzer_sys::fuzz_target;

#[derive(serde::Deserialize)]
#[allow(dead_code)] // only parsed
struct Probe {
    first: std::path::PathBuf,
    second: std::path::PathBuf,
    gt_scale: Option<f32>,
    max_disp: Option<usize>,
}

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = sdc_engine::scene::parse_scene_toml::<Probe>(text);
        // The real scene loader too, on a file of this content (paths will not exist).
        let dir = std::env::temp_dir().join(format!("sdc-fuzz-{}", std::process::id()));
        let _ = std::fs::create_dir_all(&dir);
        let p = dir.join("scene.toml");
        if std::fs::write(&p, data).is_ok() {
            let _ = sdc_engine::scene::Scene::from_toml(&p, &sdc_engine::io::Limits::default());
        }
    }
});
