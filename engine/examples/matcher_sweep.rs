//! Matcher-parameter sweep: bad3_all of SGM over a grid of P1 / P2 and of ELAS over a range of
//! `beta`, per descriptor, on every stereo scene under a folder (each scene's features computed
//! once), with the sums; and the 95th percentile of the Sobel descriptor's random-pair L1 costs
//! per scene (the range ELAS scales other descriptors into). Meant for training scenes only:
//!
//! `cargo run --release -p sdc-engine --example matcher_sweep -- DATA census,sobel,sdc`
//!
//! Learned descriptors use their shipped weights.
use sdc_engine::descriptor::{Descriptor, SobelElas};
use sdc_engine::eval::stereo::{default_max_disp, gt_regions};
use sdc_engine::matching::{elas_stereo, sgm_stereo, ElasConfig, SgmConfig};
use sdc_engine::registry::{make_descriptor, DescriptorOptions};
use sdc_engine::scene::Task;

mod common;

fn main() {
    let args = common::args(2, "matcher_sweep DATA DESCRIPTORS (comma-separated)");
    let names: Vec<&str> = args[2].split(',').collect();
    let scenes = common::scenes(&args[1], Task::Stereo);
    let sgm_grid: Vec<(u16, u16)> = vec![
        (10, 120),
        (5, 60),
        (5, 120),
        (10, 60),
        (10, 240),
        (20, 120),
        (20, 240),
        (20, 480),
        (40, 480),
    ];
    let betas = [0.005f32, 0.01, 0.02, 0.04, 0.08];
    for (sname, s) in &scenes {
        let l = SobelElas.describe(&s.first).expect("sobel");
        let r = SobelElas.describe(&s.second).expect("sobel");
        let (w, h) = (l.width(), l.height());
        let mut seed = 0x5EED_u64;
        let mut below = |n: usize| {
            seed = seed
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            ((seed >> 33) as usize) % n
        };
        let mut v: Vec<f32> = (0..4000)
            .map(|_| l.distance_to((below(w), below(h)), &r, (below(w), below(h))))
            .collect();
        v.sort_by(f32::total_cmp);
        println!(
            "sobel {sname}: random-pair L1 p50 {} p95 {}",
            v[2000], v[3800]
        );
    }
    for name in &names {
        let (d, _) = make_descriptor(name, &DescriptorOptions::default()).expect("descriptor");
        let mut sgm_sum = vec![0f64; sgm_grid.len()];
        let mut elas_sum = vec![0f64; betas.len()];
        for (sname, s) in &scenes {
            let fl = d.describe(&s.first).expect("describe");
            let fr = d.describe(&s.second).expect("describe");
            let md = default_max_disp(s);
            let mut line = format!("{name} {sname}: sgm");
            for (i, &(p1, p2)) in sgm_grid.iter().enumerate() {
                let c = SgmConfig {
                    max_disp: md,
                    p1,
                    p2,
                    ..SgmConfig::default()
                };
                let disp = sgm_stereo(&fl, &fr, &c).expect("sgm");
                let b = gt_regions(s, &disp, 3.0)
                    .expect("gt")
                    .all
                    .expect("gt")
                    .bad_all;
                sgm_sum[i] += b;
                line += &format!(" {b:.1}");
            }
            line += " | elas";
            for (i, &beta) in betas.iter().enumerate() {
                let c = ElasConfig {
                    disp_max: md,
                    beta,
                    ..ElasConfig::middlebury()
                };
                let disp = elas_stereo(&fl, &fr, &c).expect("elas").disparity;
                let b = gt_regions(s, &disp, 3.0)
                    .expect("gt")
                    .all
                    .expect("gt")
                    .bad_all;
                elas_sum[i] += b;
                line += &format!(" {b:.1}");
            }
            println!("{line}");
        }
        let sg: Vec<String> = sgm_grid
            .iter()
            .zip(&sgm_sum)
            .map(|((p1, p2), s)| format!("P1 {p1} P2 {p2}: {s:.1}"))
            .collect();
        let el: Vec<String> = betas
            .iter()
            .zip(&elas_sum)
            .map(|(b, s)| format!("beta {b}: {s:.1}"))
            .collect();
        println!(
            "{name} SUM sgm [{}] elas [{}]",
            sg.join(", "),
            el.join(", ")
        );
    }
}
