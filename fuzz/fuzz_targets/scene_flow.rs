#![no_main]
//! The scene-flow parsers: KITTI calibration text, and a scene-flow `scene.toml` through the
//! real quadruplet loader (its image paths will not exist).
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    for cams in [("02", "03"), ("00", "01")] {
        if let Ok(c) = sdc_engine::scene::parse_kitti_calibration(text, cams) {
            assert!(c.focal > 0.0 && c.baseline > 0.0 && c.cx.is_finite() && c.cy.is_finite());
        }
    }
    let dir = std::env::temp_dir().join(format!("sdc-fuzz-sf-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&dir);
    let p = dir.join("scene.toml");
    if std::fs::write(&p, data).is_ok() {
        let _ = sdc_engine::scene::Quadruplet::from_toml(&p, &sdc_engine::io::Limits::default());
        let _ = sdc_engine::scene::Quadruplet::from_dir(&dir, &sdc_engine::io::Limits::default());
    }
});
