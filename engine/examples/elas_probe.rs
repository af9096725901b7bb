//! ELAS support-point probe: per stereo scene and descriptor, how many support points ELAS
//! keeps, how many of them are wrong (> 3 px from the GT), and the final bad3_all:
//!
//! `cargo run --release -p sdc-engine --example elas_probe -- DATA sobel,sdc`
//!
//! With `ELAS_PROBE_PNG=DIR` it also writes, per scene and descriptor, the support points over
//! the grey first image (green: within 3 px of the GT, red: wrong, yellow: no GT).
use sdc_engine::eval::analysis::support_overlay;
use sdc_engine::eval::stereo::{default_max_disp, gt_regions, match_stereo_full, stereo_texture};
use sdc_engine::registry::{make_descriptor, DescriptorOptions, StereoMatcher};
use sdc_engine::scene::Task;

mod common;

fn main() {
    let args = common::args(2, "elas_probe DATA DESCRIPTORS (comma-separated)");
    let scenes = common::scenes(&args[1], Task::Stereo);
    for name in args[2].split(',') {
        let (d, _) = make_descriptor(name, &DescriptorOptions::default()).expect("descriptor");
        for (sname, s) in &scenes {
            let fl = d.describe(&s.first).expect("describe");
            let fr = d.describe(&s.second).expect("describe");
            // The same ELAS run as `sdc eval --matcher elas`, with its support points.
            let texture = stereo_texture(StereoMatcher::Elas, &s.first, &s.second);
            let out = match_stereo_full(
                &fl,
                &fr,
                texture.as_ref(),
                StereoMatcher::Elas,
                default_max_disp(s),
                &sdc_engine::eval::stereo::MatcherSettings::default(),
            )
            .expect("elas");
            let (overlay, counts) = support_overlay(&s.first, &out.support, s.gt.as_ref(), 3.0);
            if let Ok(dir) = std::env::var("ELAS_PROBE_PNG") {
                let file = format!("{dir}/{name}_{}.png", sname.replace('/', "_"));
                let (w, h) = overlay.size();
                image::RgbImage::from_raw(w as u32, h as u32, overlay.into_vec())
                    .expect("w * h * 3 bytes")
                    .save(file)
                    .expect("write");
            }
            let b = gt_regions(s, &out.disparity, 3.0)
                .expect("gt")
                .all
                .expect("gt")
                .bad_all;
            println!(
                "{name} {sname}: support {} (with GT {}, wrong {:.1} %), bad3_all {b:.1}",
                counts.points,
                counts.with_gt,
                counts.wrong_percent().unwrap_or(0.0)
            );
        }
    }
}
