//! SGM with a float descriptor's costs mapped differently from the default: does rounding the
//! costs to the census range lose information, and does the range suit P1 / P2? Runs SGM per
//! stereo scene under a folder, once with the default mapping and once per variant:
//!
//! - `kN`: the costs mapped to N times the default range with P1 / P2 scaled by N as well
//!   (the same energy, finer rounding); a bare N is `kN`;
//! - `fX`: the costs mapped to X times the default range with P1 / P2 as they are (lighter
//!   smoothing for X > 1, heavier below); for a binary descriptor its Hamming costs times X.
//!
//! Each scene's line also gives the sampled distances' 5th / 50th / 95th percentiles (the sample
//! of the default mapping: 32 × 32 pixels, 8 disparities each).
//!
//! `cargo run -p sdc-engine --example sgm_quant -- DATA census,sdc k1,k4,f1.4,f2.5`
use sdc_engine::eval::stereo::{default_max_disp, gt_regions};
use sdc_engine::matching::{auto_cost_scale, cost_sample, sgm_stereo, CostMapping, SgmConfig};
use sdc_engine::registry::{make_descriptor, DescriptorOptions};
use sdc_engine::scene::Task;

mod common;

/// One variant of the mapping: P1 / P2 multiplied by the first, the default scale by the second.
/// A bare positive integer N is `kN`.
fn parse_variant(v: &str) -> Option<(u16, f32)> {
    if let Some(x) = v.strip_prefix('f') {
        return x.parse::<f32>().ok().filter(|&f| f > 0.0).map(|f| (1, f));
    }
    let k = v
        .strip_prefix('k')
        .unwrap_or(v)
        .parse::<u16>()
        .ok()
        .filter(|&k| k > 0)?;
    Some((k, f32::from(k)))
}

fn main() {
    let args = common::args(3, "sgm_quant DATA DESCRIPTORS kN|fX,...");
    let variants: Vec<(u16, f32)> = args[3]
        .split(',')
        .map(|v| {
            parse_variant(v).unwrap_or_else(|| {
                eprintln!("sgm_quant: {v:?} is not kN (N a positive integer) or fX (X > 0)");
                std::process::exit(2)
            })
        })
        .collect();
    let labels: Vec<&str> = args[3].split(',').collect();
    let scenes = common::scenes(&args[1], Task::Stereo);
    for name in args[2].split(',') {
        let (d, _) = make_descriptor(name, &DescriptorOptions::default()).expect("descriptor");
        let mut sums = vec![0f64; variants.len() + 1];
        for (sname, s) in &scenes {
            let fl = d.describe(&s.first).expect("describe");
            let fr = d.describe(&s.second).expect("describe");
            let md = default_max_disp(s);
            let nd = md + 1;
            let sample = cost_sample(&fl, &fr, nd);
            let q = |p: usize| sample[sample.len() * p / 100];
            let s0 = auto_cost_scale(&fl, &fr, nd);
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
            let mut line = format!(
                "{name} {sname}: distances p5 {:.3} p50 {:.3} p95 {:.3} (scale {s0:.2}) | auto {b0:.2}",
                q(5),
                q(50),
                q(95)
            );
            sums[0] += b0;
            for (i, (&(k, f), label)) in variants.iter().zip(&labels).enumerate() {
                let c = SgmConfig {
                    p1: base.p1 * k,
                    p2: base.p2 * k,
                    cost_mapping: CostMapping::Scale(s0 * f),
                    ..base
                };
                let b = bad(&c);
                sums[i + 1] += b;
                line += &format!(" | {label} {b:.2}");
            }
            println!("{line}");
        }
        let per: Vec<String> = labels
            .iter()
            .zip(&sums[1..])
            .map(|(l, s)| format!("{l} {s:.2}"))
            .collect();
        println!("{name} SUM auto {:.2} | {}", sums[0], per.join(" | "));
    }
}
