//! ELAS support-point probe: per stereo scene and descriptor, how many support points ELAS
//! keeps, how many of them are wrong (> 3 px from the GT), and the final bad3_all:
//!
//! `cargo run --release -p sdc-engine --example elas_probe -- DATA sobel,sdc`
//!
//! With `ELAS_PROBE_PNG=DIR` it also writes, per scene and descriptor, the support points over
//! the grey first image (green: within 3 px of the GT, red: wrong, blue: no GT).
use sdc_engine::descriptor::sobel::texture;
use sdc_engine::eval::{default_max_disp, gt_regions, make_descriptor, DescriptorOptions};
use sdc_engine::matching::{elas_stereo_textured, ElasConfig};
use sdc_engine::scene::{load_all, Task};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.len() != 3 {
        eprintln!("usage: elas_probe DATA DESCRIPTORS (comma-separated)");
        std::process::exit(2);
    }
    let root = std::path::PathBuf::from(&args[1]);
    let limits = sdc_engine::io::Limits::default();
    let scenes: Vec<_> = load_all(&root, Some(Task::Stereo), &limits)
        .into_iter()
        .filter_map(|(f, s)| s.ok().map(|s| (f.name, s)))
        .collect();
    for name in args[2].split(',') {
        let (d, _) = make_descriptor(name, &DescriptorOptions::default()).expect("descriptor");
        for (sname, s) in &scenes {
            let fl = d.describe(&s.first).expect("describe");
            let fr = d.describe(&s.second).expect("describe");
            let c = ElasConfig {
                disp_max: default_max_disp(s),
                ..ElasConfig::middlebury()
            };
            let (tl, tr) = (texture(&s.first), texture(&s.second));
            let out = elas_stereo_textured(&fl, &fr, Some([&tl, &tr]), &c).expect("elas");
            let gt = s.gt.as_ref().expect("gt");
            let (mut n, mut bad) = (0, 0);
            for p in &out.support {
                let g = gt.get(p.x as usize, p.y as usize, 0);
                if g.is_finite() && g > 0.0 {
                    n += 1;
                    if (g - p.d).abs() > 3.0 {
                        bad += 1;
                    }
                }
            }
            if let Ok(dir) = std::env::var("ELAS_PROBE_PNG") {
                // Support points over the grey first image: green right, red wrong.
                let (w, h) = (s.first.width(), s.first.height());
                let mut px = vec![0u8; w * h * 3];
                for y in 0..h {
                    for x in 0..w {
                        let v = s.first.pixel(x, y);
                        let g = (v.iter().sum::<f32>() / v.len() as f32 * 160.0) as u8;
                        px[(y * w + x) * 3..][..3].copy_from_slice(&[g, g, g]);
                    }
                }
                for p in &out.support {
                    let g = gt.get(p.x as usize, p.y as usize, 0);
                    let c = if !g.is_finite() {
                        [0, 0, 255]
                    } else if (g - p.d).abs() > 3.0 {
                        [255, 0, 0]
                    } else {
                        [0, 255, 0]
                    };
                    let (x0, y0) = (p.x as usize, p.y as usize);
                    for y in y0.saturating_sub(1)..(y0 + 2).min(h) {
                        for x in x0.saturating_sub(1)..(x0 + 2).min(w) {
                            px[(y * w + x) * 3..][..3].copy_from_slice(&c);
                        }
                    }
                }
                let file = format!("{dir}/{name}_{}.png", sname.replace('/', "_"));
                image::RgbImage::from_raw(w as u32, h as u32, px)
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
                "{name} {sname}: support {} (with GT {n}, wrong {:.1} %), bad3_all {b:.1}",
                out.support.len(),
                100.0 * bad as f64 / n.max(1) as f64
            );
        }
    }
}
