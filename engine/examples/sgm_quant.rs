//! SGM with float descriptors: does rounding the costs to the census range (95th percentile at
//! 31) lose information? Runs SGM per stereo scene under a folder with the costs mapped to
//! k times that range and P1 / P2 scaled by k as well (the same energy, finer rounding).
//!
//! `cargo run -p sdc-engine --example sgm_quant -- DATA sdc 1,4,16`
use sdc_engine::eval::{default_max_disp, gt_regions, make_descriptor, DescriptorOptions};
use sdc_engine::matching::{auto_cost_scale, sgm_stereo, CostMapping, SgmConfig};
use sdc_engine::scene::Task;

mod common;

fn main() {
    let args = common::args(3, "sgm_quant DATA DESCRIPTORS K1,K2,...");
    let ks: Vec<u16> = args[3].split(',').map(|k| k.parse().expect("k")).collect();
    let scenes = common::scenes(&args[1], Task::Stereo);
    for name in args[2].split(',') {
        let (d, _) = make_descriptor(name, &DescriptorOptions::default()).expect("descriptor");
        let mut sums = vec![0f64; ks.len() + 1];
        for (sname, s) in &scenes {
            let fl = d.describe(&s.first).expect("describe");
            let fr = d.describe(&s.second).expect("describe");
            let md = default_max_disp(s);
            let s0 = auto_cost_scale(&fl, &fr, md + 1);
            let bad = |c: &SgmConfig| {
                let disp = sgm_stereo(&fl, &fr, c).expect("sgm");
                gt_regions(s, &disp, 3.0)
                    .expect("gt")
                    .all
                    .expect("gt")
                    .bad_all
            };
            let base = SgmConfig {
                max_disp: md,
                ..SgmConfig::default()
            };
            let b0 = bad(&base);
            let mut line = format!("{name} {sname}: auto {b0:.2}");
            sums[0] += b0;
            for (i, &k) in ks.iter().enumerate() {
                let c = SgmConfig {
                    p1: 10 * k,
                    p2: 120 * k,
                    cost_mapping: CostMapping::Scale(s0 * f32::from(k)),
                    ..base
                };
                let b = bad(&c);
                sums[i + 1] += b;
                line += &format!(" | k={k} {b:.2}");
            }
            println!("{line}");
        }
        println!(
            "{name} SUM auto {:.2} | k {:?}: {:.2?}",
            sums[0],
            ks,
            &sums[1..]
        );
    }
}
