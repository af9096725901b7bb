//! Why a descriptor fails robustness at 50 px: per scene of a folder and descriptor, 500 triplets
//! (seed 7); for each, d0 (reference to the rounded positive) and the smallest distance on the
//! 50-px ring around the positive (the disc's for flow, the row's two for stereo) — a failure
//! is a ring distance at or below d0 — with the mean d0 of failures and successes, the GT motion
//! contrast within 40 px and the local flow gradient (over 8 px) at the reference.
//!
//! `cargo run --release -p sdc-engine --example ring_probe -- DATA sdc,daisy flow|stereo`
use sdc_engine::eval::descriptors::{distance, robustness, vector_at};
use sdc_engine::registry::{make_descriptor, DescriptorOptions};
use sdc_engine::scene::triplets::{sample_triplets, TripletConfig};
use sdc_engine::scene::Task;

mod common;

fn main() {
    let a = common::args(3, "ring_probe DATA DESCRIPTORS flow|stereo");
    let task = if a[3] == "flow" {
        Task::Flow
    } else {
        Task::Stereo
    };
    let r = 50isize;
    for (scene_name, s) in common::scenes(&a[1], task) {
        let t = sample_triplets(
            &s,
            &TripletConfig {
                count: 500,
                seed: 7,
                ..TripletConfig::default()
            },
        );
        for name in a[2].split(',') {
            let (d, _) = make_descriptor(name, &DescriptorOptions::default()).expect("descriptor");
            let fa = d.describe(&s.first).expect("describe");
            let fb = d.describe(&s.second).expect("describe");
            let (w, h) = (fb.width() as isize, fb.height() as isize);
            let (mut ok_d0, mut bad_d0, mut bad_min, mut nb, mut rand_d) =
                (0f32, 0f32, 0f32, 0usize, 0f32);
            let mut d0s = Vec::new();
            let gt = s.gt.as_ref().expect("ground truth");
            let (gw, gh) = (gt.width() as isize, gt.height() as isize);
            let flow = |x: isize, y: isize| -> Option<(f32, f32)> {
                if x < 0 || y < 0 || x >= gw || y >= gh {
                    return None;
                }
                let u = gt.get(x as usize, y as usize, 0);
                let v = if gt.channels() > 1 {
                    gt.get(x as usize, y as usize, 1)
                } else {
                    0.0
                };
                (u.is_finite() && v.is_finite() && u.abs() < 1e4 && v.abs() < 1e4).then_some((u, v))
            };
            let (mut mc_ok, mut mc_bad, mut jac_ok, mut jac_bad) = (0f32, 0f32, 0f32, 0f32);
            for tr in &t {
                let rv = vector_at(&fa, tr.reference);
                let (px, py) = (tr.positive.0.round(), tr.positive.1.round());
                let d0 = distance(&rv, &vector_at(&fb, (px, py)), fa.distance);
                let mut mn = f32::INFINITY;
                // Stereo: the two candidates on the row; flow: the circle, sampled densely.
                let n = match task {
                    Task::Stereo => 2,
                    Task::Flow => (2.0 * std::f32::consts::PI * r as f32) as usize * 2,
                };
                for k in 0..n {
                    let ang = k as f32 / n as f32 * std::f32::consts::TAU;
                    let (x, y) = (
                        (px + r as f32 * ang.cos()).round(),
                        (py + r as f32 * ang.sin()).round(),
                    );
                    if x < 0.0 || y < 0.0 || x >= w as f32 || y >= h as f32 {
                        continue;
                    }
                    mn = mn.min(distance(&rv, &vector_at(&fb, (x, y)), fa.distance));
                }
                rand_d += distance(
                    &rv,
                    &vector_at(
                        &fb,
                        (
                            ((px as isize + 97) % w) as f32,
                            ((py as isize + 53) % h) as f32,
                        ),
                    ),
                    fa.distance,
                );
                d0s.push(d0);
                let (rx, ry) = (
                    tr.reference.0.round() as isize,
                    tr.reference.1.round() as isize,
                );
                let f0 = flow(rx, ry).unwrap_or((0.0, 0.0));
                let mut mc = 0f32;
                for dy in (-40..=40).step_by(10) {
                    for dx in (-40..=40).step_by(10) {
                        if let Some(q) = flow(rx + dx, ry + dy) {
                            mc = mc.max(((q.0 - f0.0).powi(2) + (q.1 - f0.1).powi(2)).sqrt());
                        }
                    }
                }
                let mut jac = 0f32;
                for (dx, dy) in [(8isize, 0isize), (0, 8), (-8, 0), (0, -8)] {
                    if let Some(q) = flow(rx + dx, ry + dy) {
                        jac = jac.max(((q.0 - f0.0).powi(2) + (q.1 - f0.1).powi(2)).sqrt() / 8.0);
                    }
                }
                if mn <= d0 {
                    nb += 1;
                    bad_d0 += d0;
                    bad_min += mn;
                    mc_bad += mc;
                    jac_bad += jac;
                } else {
                    ok_d0 += d0;
                    mc_ok += mc;
                    jac_ok += jac;
                }
            }
            d0s.sort_by(f32::total_cmp);
            let official = robustness(&fa, &fb, &t, task, 50);
            eprintln!(
                "official robustness_at(50): {:?}",
                official.curve_at().last()
            );
            let n = t.len();
            println!("{} {name}: ring-50 failures {nb}/{n}; d0 median {:.3}; mean d0 ok {:.3} fail {:.3}; ring min at failures {:.3}; random-pair {:.3}; motion contrast (40 px) ok {:.1} fail {:.1}; local flow gradient ok {:.3} fail {:.3}",
                scene_name, d0s[n / 2], ok_d0 / (n - nb).max(1) as f32, bad_d0 / nb.max(1) as f32, bad_min / nb.max(1) as f32, rand_d / n as f32, mc_ok / (n - nb).max(1) as f32, mc_bad / nb.max(1) as f32, jac_ok / (n - nb).max(1) as f32, jac_bad / nb.max(1) as f32);
        }
    }
}
