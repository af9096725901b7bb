//! Does ELAS + a learned descriptor lose in weak texture because its costs, unlike libelas'
//! Sobel costs, are never flat there? bad3_all of ELAS (MIDDLEBURY, the images' texture tests as
//! in `sdc eval`) per descriptor on every stereo scene under a folder, with the dense costs
//! multiplied by `min(1, texture / G)` for each gate `G` (0: libelas, the product's ELAS), and
//! the sums (a research tool; the gate is not a product default):
//!
//! `cargo run --release -p sdc-engine --example elas_gate -- DATA sobel,sdc 0,5,10,20`
//!
//! Learned descriptors use their shipped weights.
use sdc_engine::descriptor::sobel::texture;
use sdc_engine::eval::{default_max_disp, gt_regions, make_descriptor, DescriptorOptions};
use sdc_engine::matching::{elas_stereo_textured, ElasConfig};
use sdc_engine::scene::Task;

mod common;

fn main() {
    let args = common::args(3, "elas_gate DATA DESCRIPTORS GATES (both comma-separated)");
    let names: Vec<&str> = args[2].split(',').collect();
    let gates: Vec<f32> = args[3]
        .split(',')
        .map(|g| {
            g.parse()
                .unwrap_or_else(|_| panic!("gate `{g}` is not a number"))
        })
        .collect();
    let scenes = common::scenes(&args[1], Task::Stereo);
    let textures: Vec<_> = scenes
        .iter()
        .map(|(_, s)| [texture(&s.first), texture(&s.second)])
        .collect();
    for name in &names {
        let (d, _) = make_descriptor(name, &DescriptorOptions::default()).expect("descriptor");
        let mut sums = vec![0f64; gates.len()];
        for ((sname, s), t) in scenes.iter().zip(&textures) {
            let fl = d.describe(&s.first).expect("describe");
            let fr = d.describe(&s.second).expect("describe");
            let mut line = format!("{name} {sname}:");
            for (i, &gate) in gates.iter().enumerate() {
                let c = ElasConfig {
                    disp_max: default_max_disp(s),
                    cost_texture_gate: gate,
                    ..ElasConfig::middlebury()
                };
                let disp = elas_stereo_textured(&fl, &fr, Some([&t[0], &t[1]]), &c)
                    .expect("elas")
                    .disparity;
                let b = gt_regions(s, &disp, 3.0)
                    .expect("gt")
                    .all
                    .expect("gt")
                    .bad_all;
                sums[i] += b;
                line += &format!(" G{gate} {b:.2}");
            }
            println!("{line}");
        }
        let total: Vec<String> = gates
            .iter()
            .zip(&sums)
            .map(|(g, s)| format!("G{g} {s:.2}"))
            .collect();
        println!("{name} SUM ({} scenes): {}", scenes.len(), total.join(", "));
    }
}
