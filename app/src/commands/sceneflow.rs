//! `sdc eval --task sceneflow`: SceneFlowFields on quadruplets (left and right at t and t+1),
//! every stage against the KITTI scene-flow GT (the paper's Table 5 layout with `--data`).

use anyhow::{bail, Result};
use sdc_engine::eval::report;
use sdc_engine::eval::sceneflow::{
    evaluate_scene_flow, ComponentMetrics, SceneFlowReport, SceneFlowStage, SFF_ORIGINAL_DESCRIPTOR,
};
use sdc_engine::io::Limits;
use sdc_engine::matching::sff::SffConfig;
use sdc_engine::registry::DescriptorKind;
use sdc_engine::scene::{self, Quadruplet};

use super::eval_args::EvalArgs;
use crate::args::DescriptorArgs;
use crate::table::{change, first_appearances, fmt_change, fmt_opt, mean, mean_label};

/// The SFF parameters from the flow options of `eval` (interpolation, consistency).
fn sff_config(args: &EvalArgs) -> Result<SffConfig> {
    let flow = super::eval_args::flow_config(args)?;
    Ok(SffConfig {
        fields: flow.ffpp,
        epic: flow.epic,
        interp_step: flow.interp_step,
        ..SffConfig::default()
    })
}

pub fn run(args: &EvalArgs) -> Result<()> {
    if args.source.left.is_some() || args.source.gt.is_some() {
        bail!("--task sceneflow takes a quadruplet folder: --scene DIR or --data DIR (not --left/--right/--gt)");
    }
    if let Some(m) = args.matcher.as_deref().filter(|m| *m != "sff") {
        bail!("--task sceneflow runs SceneFlowFields (`sff`), not `{m}`");
    }
    let config = sff_config(args)?;
    let limits = Limits::default();
    let scenes: Vec<(String, std::path::PathBuf)> = match (&args.source.scene, &args.source.data) {
        (Some(dir), _) => vec![(
            dir.file_name().map_or_else(
                || dir.display().to_string(),
                |n| n.to_string_lossy().into_owned(),
            ),
            dir.clone(),
        )],
        (None, Some(root)) => {
            let found = scene::discover_quadruplets(root);
            if found.is_empty() {
                bail!(
                    "{}: no scene-flow quadruplet (KITTI folders with left and right images at t and t+1)",
                    root.display()
                );
            }
            found
        }
        (None, None) => bail!("--task sceneflow needs --scene DIR or --data DIR"),
    };
    let names = if args.descriptors.is_empty() {
        vec![args.descriptor.name().to_string()]
    } else {
        args.descriptors.clone()
    };
    let mut descriptors = Vec::new();
    for n in &names {
        let d = DescriptorArgs {
            descriptor: Some(n.clone()),
            weights: args
                .descriptor
                .weights
                .clone()
                .filter(|_| DescriptorKind::is_learned_name(n)),
            ..args.descriptor.clone()
        };
        descriptors.push(d.build()?);
    }
    let grid = descriptors.len() > 1 || scenes.len() > 1;
    if let Some(out) = &args.out {
        for (name, _) in &scenes {
            for (d, _) in &descriptors {
                let sub = sub_dir(out, name, d.name(), grid, scenes.len());
                report::check_outputs(&sub, &report::scene_flow_output_names(), args.overwrite)?;
            }
        }
    }
    let mut reports: Vec<SceneFlowReport> = Vec::new();
    let mut failures: Vec<(String, String)> = Vec::new();
    for (name, dir) in &scenes {
        let mut one = || -> Result<()> {
            let mut q = Quadruplet::from_dir(dir, &limits)?;
            q.name.clone_from(name);
            for (d, weights) in &descriptors {
                let mut run = evaluate_scene_flow(&q, d.as_ref(), &config)?;
                run.report.weights.clone_from(weights);
                if let Some(out) = &args.out {
                    let sub = sub_dir(out, name, d.name(), grid, scenes.len());
                    report::write_scene_flow_outputs(&sub, &q, &run, args.overwrite)?;
                }
                if !args.json && !grid {
                    print_human(&run.report);
                }
                reports.push(run.report);
            }
            Ok(())
        };
        if let Err(e) = one() {
            let text = crate::error_text(&e);
            if scenes.len() == 1 {
                bail!("{text}");
            }
            eprintln!("error: {name}: {text}");
            failures.push((name.clone(), text));
        }
    }
    if args.json {
        // One object for one quadruplet and descriptor (`--scene`); an array with `--data`.
        if !grid && reports.len() == 1 && args.source.data.is_none() {
            println!("{}", serde_json::to_string(&reports[0])?);
        } else {
            let mut all: Vec<serde_json::Value> = Vec::new();
            for r in &reports {
                all.push(serde_json::to_value(r)?);
            }
            for (scene, error) in &failures {
                all.push(serde_json::json!({ "scene": scene, "error": error }));
            }
            println!("{}", serde_json::to_string(&all)?);
        }
    } else if grid {
        print_table(&reports);
    }
    if !failures.is_empty() {
        bail!("{} quadruplet(s) failed", failures.len());
    }
    Ok(())
}

fn sub_dir(
    out: &std::path::Path,
    scene: &str,
    descriptor: &str,
    grid: bool,
    scenes: usize,
) -> std::path::PathBuf {
    let base = if scenes > 1 {
        out.join(scene)
    } else {
        out.to_path_buf()
    };
    if grid {
        base.join(format!("sff-{descriptor}"))
    } else {
        base
    }
}

fn pct(c: Option<ComponentMetrics>) -> String {
    c.map_or_else(|| "-".into(), |c| format!("{:.2}", c.outliers))
}

fn print_human(r: &SceneFlowReport) {
    println!(
        "{}: {} + SceneFlowFields, {}x{} (scene flow)",
        r.scene, r.descriptor, r.width, r.height
    );
    let st = &r.stages;
    for (name, s) in st.named() {
        match s {
            Some(s) => println!("  {name:<13}{}", s.summary()),
            None => println!(
                "  {name:<13}skipped ({})",
                r.ego_skipped.as_deref().unwrap_or("no ego-motion")
            ),
        }
    }
    if let Some(e) = &r.ego_motion {
        println!(
            "  ego-motion: rotation {:.3}°, translation ({:.3}, {:.3}, {:.3}) m, {} of {} matches agree",
            e.rotation_degrees,
            e.translation[0],
            e.translation[1],
            e.translation[2],
            e.inliers,
            e.correspondences
        );
    }
    let s = &r.seconds;
    println!(
        "  time: describe {:.2} s, matching {:.2} s, filtering {:.3} s, interpolation {:.2} s, ego-motion {:.3} s",
        s.describe, s.matching, s.filtering, s.interpolation, s.ego_motion
    );
}

/// The paper's Table 5 layout: per scene and descriptor, the outliers of D1 / D2 / Fl / SF
/// after each stage, with the filtered density.
fn print_table(reports: &[SceneFlowReport]) {
    let summary = summary(reports);
    // Wide enough for every scene name and summary label.
    let w = reports
        .iter()
        .map(|r| r.scene.len())
        .chain(summary.iter().map(|(l, _)| l.len()))
        .fold(20, usize::max);
    println!(
        "{:<w$} {:<8} {:>27} {:>33} {:>27} {:>27}",
        "scene",
        "desc",
        "matching D1/D2/Fl/SF %",
        "filtered D1/D2/Fl/SF % (dens)",
        "interpolated D1/D2/Fl/SF",
        "ego-refined D1/D2/Fl/SF"
    );
    let four = |s: &SceneFlowStage| {
        format!(
            "{}/{}/{}/{}",
            pct(s.all.d1),
            pct(s.all.d2),
            pct(s.all.fl),
            pct(s.all.sf)
        )
    };
    for r in reports {
        let st = &r.stages;
        println!(
            "{:<w$} {:<8} {:>27} {:>33} {:>27} {:>27}",
            r.scene,
            r.descriptor,
            four(&st.matching),
            format!(
                "{} ({})",
                four(&st.filtered),
                st.filtered
                    .all
                    .density
                    .map_or_else(|| "-".into(), |d| format!("{d:.1}"))
            ),
            four(&st.interpolated),
            st.ego_refined
                .as_ref()
                .map_or_else(|| "skipped".into(), four)
        );
    }
    for (label, rows) in summary {
        for (d, cells) in rows {
            println!(
                "{label:<w$} {d:<8} {:>27} {:>33} {:>27} {:>27}",
                cells[0], cells[1], cells[2], cells[3]
            );
        }
    }
}

/// A stage's D1 / D2 / Fl / SF outliers (%) and its density.
fn stage_values(s: Option<&SceneFlowStage>) -> [Option<f64>; 5] {
    let o = |c: Option<ComponentMetrics>| c.map(|c| c.outliers);
    s.map_or([None; 5], |s| {
        [
            o(s.all.d1),
            o(s.all.d2),
            o(s.all.fl),
            o(s.all.sf),
            s.all.density,
        ]
    })
}

/// One descriptor's cells of a summary row: its name and one cell per stage.
type SummaryCells = (String, [String; 4]);

/// The rows under the Table 5 layout: per descriptor the mean over the quadruplets every
/// descriptor ran on (per value, `-` where a quadruplet lacks it: no such GT, a skipped
/// refinement), then its change against SFF's original descriptor
/// ([`SFF_ORIGINAL_DESCRIPTOR`], SIFT): outliers relative in %, density in percentage points.
fn summary(reports: &[SceneFlowReport]) -> Vec<(String, Vec<SummaryCells>)> {
    let descs = first_appearances(reports.iter().map(|r| r.descriptor.as_str()));
    let scenes = first_appearances(reports.iter().map(|r| r.scene.as_str()));
    let get = |s: &str, d: &str| reports.iter().find(|r| r.scene == s && r.descriptor == d);
    let common: Vec<&str> = scenes
        .into_iter()
        .filter(|s| descs.iter().all(|d| get(s, d).is_some()))
        .collect();
    if common.is_empty() {
        return Vec::new();
    }
    // Per descriptor, per stage: the five means.
    let means: Vec<[[Option<f64>; 5]; 4]> = descs
        .iter()
        .map(|d| {
            let rs: Vec<&SceneFlowReport> = common.iter().filter_map(|s| get(s, d)).collect();
            std::array::from_fn(|stage| {
                std::array::from_fn(|i| {
                    mean(
                        rs.iter()
                            .map(|r| stage_values(r.stages.named()[stage].1)[i]),
                    )
                })
            })
        })
        .collect();
    let four = |v: &[Option<f64>; 5], f: &dyn Fn(Option<f64>) -> String| {
        format!("{}/{}/{}/{}", f(v[0]), f(v[1]), f(v[2]), f(v[3]))
    };
    let plain = |v: Option<f64>| fmt_opt(v, 2);
    let cells = |m: &[[Option<f64>; 5]; 4], f: &dyn Fn(Option<f64>) -> String, dens: String| {
        [
            four(&m[0], f),
            format!("{} ({dens})", four(&m[1], f)),
            four(&m[2], f),
            four(&m[3], f),
        ]
    };
    let mean_rows = descs
        .iter()
        .zip(&means)
        .map(|(d, m)| (d.to_string(), cells(m, &plain, fmt_opt(m[1][4], 1))))
        .collect();
    let mut out = vec![(mean_label(common.len(), None), mean_rows)];
    let orig = SFF_ORIGINAL_DESCRIPTOR.name();
    if let Some(b) = descs.iter().position(|d| *d == orig).map(|i| means[i]) {
        let rows: Vec<(String, [String; 4])> = descs
            .iter()
            .zip(&means)
            .filter(|(d, _)| **d != orig)
            .map(|(d, m)| {
                // Relative changes, stage by stage and value by value, against the original.
                let rel: [[Option<f64>; 5]; 4] = std::array::from_fn(|st| {
                    std::array::from_fn(|i| m[st][i].zip(b[st][i]).and_then(|(x, y)| change(x, y)))
                });
                let dens = m[1][4]
                    .zip(b[1][4])
                    .map_or_else(|| "-".to_string(), |(x, y)| format!("{:+.1} pt", x - y));
                (d.to_string(), cells(&rel, &|v| fmt_change(v), dens))
            })
            .collect();
        if !rows.is_empty() {
            out.push((format!("vs {orig} %"), rows));
        }
    }
    out
}
