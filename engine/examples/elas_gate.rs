//! Does ELAS + a learned descriptor lose in weak texture because its costs, unlike libelas'
//! Sobel costs, are never flat there? bad3_all of ELAS (MIDDLEBURY, the images' texture tests as
//! in `sdc eval`) per descriptor on every stereo scene under a folder, with the dense costs
//! multiplied by `min(1, texture / G)` for each gate `G` (0: libelas, the product's ELAS), and
//! the sums (a research tool; the gate is not a product default). A variant `mN` runs
//! instead with [`ElasConfig::descriptor_margin`] N (libelas' border rule with a descriptor
//! support of N px each side; `m0` is the product's ELAS too):
//!
//! `cargo run --release -p sdc-engine --example elas_gate -- DATA sobel,sdc 0,5,10,20`
//! `cargo run --release -p sdc-engine --example elas_gate -- DATA sobel,sdc m0,m20,m40`
//!
//! Learned descriptors use their shipped weights.
use sdc_engine::descriptor::sobel::texture;
use sdc_engine::eval::stereo::{default_max_disp, gt_regions};
use sdc_engine::matching::{elas_stereo_textured, ElasConfig};
use sdc_engine::registry::{make_descriptor, DescriptorOptions};
use sdc_engine::scene::Task;

mod common;

fn main() {
    let args = common::args(
        3,
        "elas_gate DATA DESCRIPTORS VARIANTS (comma-separated; a variant: gate G or margin mN)",
    );
    let names: Vec<&str> = args[2].split(',').collect();
    // (label, gate, margin)
    let gates: Vec<(String, f32, usize)> = args[3]
        .split(',')
        .map(|v| match v.strip_prefix('m') {
            Some(m) => (
                v.to_string(),
                0.0,
                m.parse()
                    .unwrap_or_else(|_| panic!("margin `{v}` is not m<pixels>")),
            ),
            None => (
                format!("G{v}"),
                v.parse()
                    .unwrap_or_else(|_| panic!("gate `{v}` is not a number")),
                0,
            ),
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
            for (i, (label, gate, margin)) in gates.iter().enumerate() {
                let c = ElasConfig {
                    disp_max: default_max_disp(s),
                    cost_texture_gate: *gate,
                    descriptor_margin: *margin,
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
                line += &format!(" {label} {b:.2}");
            }
            println!("{line}");
        }
        let total: Vec<String> = gates
            .iter()
            .zip(&sums)
            .map(|((label, _, _), s)| format!("{label} {s:.2}"))
            .collect();
        println!("{name} SUM ({} scenes): {}", scenes.len(), total.join(", "));
    }
}
