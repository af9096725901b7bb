//! `sdc eval`: describe, match and compare with the ground truth, one scene or a folder of
//! them (the paper's Tables 2-4 layouts).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use sdc_engine::breakdown::{BreakdownConfig, PixelClasses};
use sdc_engine::eval::{self, StereoEvalConfig, StereoMatcher, StereoReport};
use sdc_engine::flow_eval::{self, FlowEvalConfig, FlowMatcher, FlowReport};
use sdc_engine::io::Limits;
use sdc_engine::report;
use sdc_engine::scene::{self, Task};

use sdc_engine::registry::{DescriptorKind, Matcher};

use crate::args::{load_scene, DescriptorArgs, FeatureFileArgs, SceneArgs};

#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    #[command(flatten)]
    pub source: SceneArgs,
    /// Largest disparity searched, inclusive (disparities 0 ..= max_disp; OpenCV's
    /// numDisparities is max_disp + 1). Default: from the GT (its maximum rounded up so that
    /// the range holds a multiple of 16 disparities, e.g. 63 for GT up to 55 px), else the
    /// dataset's hint, else 64.
    #[arg(long)]
    pub max_disp: Option<usize>,
    #[command(flatten)]
    pub descriptor: DescriptorArgs,
    /// Matcher: wta, sgm or elas (stereo); cpm or ffpp (optical flow). Default: wta for
    /// stereo, cpm for flow.
    #[arg(long)]
    pub matcher: Option<String>,
    /// With --data: comma-separated matchers for a matcher x descriptor table.
    #[arg(long, value_delimiter = ',', requires = "data")]
    pub matchers: Vec<String>,
    /// With --data: comma-separated descriptors for a matcher x descriptor table.
    #[arg(long, value_delimiter = ',', requires = "data")]
    pub descriptors: Vec<String>,
    /// Stereo: match a descriptor computed elsewhere (`.npy` files) instead of --descriptor.
    #[command(flatten)]
    pub features: FeatureFileArgs,
    /// With --data: one more column, a descriptor computed elsewhere: each pair's `.npy`
    /// maps in `DIR/<scene>[/<task>]/first.npy` and `second.npy` (as `sdc describe --data`
    /// writes them), named after DIR; stereo matchers only.
    #[arg(long, requires = "data")]
    pub features_dir: Option<PathBuf>,
    /// SGM's penalty P1 for disparity steps of 1 between neighbours (default: the reference
    /// implementation's 10, in the matcher's cost units).
    #[arg(long)]
    pub sgm_p1: Option<u16>,
    /// SGM's penalty P2 for larger steps (default 120); at least P1.
    #[arg(long)]
    pub sgm_p2: Option<u16>,
    /// ELAS parameter set: middlebury (libelas' MIDDLEBURY, the paper's) or robotics
    /// (libelas' ROBOTICS, for driving scenes such as KITTI).
    #[arg(long, default_value = "middlebury")]
    pub elas_preset: String,
    /// Outlier threshold in pixels.
    #[arg(long, default_value_t = 3.0)]
    pub threshold: f32,
    /// Flow: nearest matches per affine fit of the interpolation (EpicFlow's k).
    #[arg(long, default_value_t = 100)]
    pub epic_k: usize,
    /// Flow: kernel coefficient `a` of the interpolation weights `exp(-a d)`.
    #[arg(long, default_value_t = 1.0)]
    pub epic_kernel: f32,
    /// Flow: FlowFields++ forward-backward consistency threshold in pixels.
    #[arg(long, default_value_t = 1.5)]
    pub ffpp_consistency: f32,
    /// Flow: CPM forward-backward check threshold in pixels.
    #[arg(long, default_value_t = 3.0)]
    pub cpm_check: f32,
    /// Split each run's GT pixels into bins of image texture, distance to a GT discontinuity
    /// and GT disparity / flow length, and report each bin's metrics (`breakdown` in the
    /// JSON; with --data, tables pooled over the scenes). Needs ground truth.
    #[arg(long)]
    pub breakdown: bool,
    /// Print exactly one JSON object (a JSON array with --data) on stdout.
    #[arg(long)]
    pub json: bool,
    /// Write disparity (PFM + PNG), error map and report into this folder.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Replace existing files in --out.
    #[arg(long)]
    pub overwrite: bool,
}

fn eval_config(args: &EvalArgs) -> Result<StereoEvalConfig> {
    if !(args.threshold.is_finite() && args.threshold > 0.0) {
        bail!("--threshold must be a positive number of pixels");
    }
    let matchers = sdc_engine::eval::MatcherSettings {
        sgm_p1: args.sgm_p1,
        sgm_p2: args.sgm_p2,
        elas_preset: sdc_engine::eval::ElasPreset::from_name(&args.elas_preset)
            .map_err(|e| anyhow::anyhow!("--elas-preset: {e}"))?,
    };
    matchers
        .validate()
        .map_err(|e| anyhow::anyhow!("--sgm-p1 / --sgm-p2: {e}"))?;
    Ok(StereoEvalConfig {
        max_disp: args.max_disp,
        threshold: args.threshold,
        matchers,
    })
}

pub(crate) fn flow_config(args: &EvalArgs) -> Result<FlowEvalConfig> {
    let threshold = eval_config(args)?.threshold;
    // Checked before anything is computed.
    if args.epic_k == 0 {
        bail!("--epic-k must be at least 1");
    }
    if !(args.epic_kernel.is_finite() && args.epic_kernel > 0.0) {
        bail!(
            "--epic-kernel {} must be a positive number",
            args.epic_kernel
        );
    }
    if !(args.ffpp_consistency.is_finite() && args.ffpp_consistency >= 0.0) {
        bail!(
            "--ffpp-consistency {} must be a number of pixels, 0 or more",
            args.ffpp_consistency
        );
    }
    if !(args.cpm_check.is_finite() && args.cpm_check >= 0.0) {
        bail!(
            "--cpm-check {} must be a number of pixels, 0 or more",
            args.cpm_check
        );
    }
    let mut c = FlowEvalConfig {
        threshold,
        ..FlowEvalConfig::default()
    };
    c.epic.k = args.epic_k;
    c.epic.kernel = args.epic_kernel;
    c.ffpp.consistency = args.ffpp_consistency;
    c.cpm.check_threshold = args.cpm_check;
    c.ffpp.init.check_threshold = args.cpm_check;
    Ok(c)
}

pub fn run(args: &EvalArgs) -> Result<()> {
    if args.source.is_scene_flow() {
        if args.breakdown {
            bail!("--breakdown is for stereo and optical flow, not scene flow");
        }
        if args.features.features_left.is_some() {
            bail!(
                "--features-left / --features-right: {}",
                crate::compute::FEATURE_FILES_NO_PYRAMID
            );
        }
        return super::sceneflow::run(args);
    }
    args.features
        .check(args.source.data.as_deref(), args.features_dir.is_some())?;
    if let Some(dir) = &args.source.data {
        return eval_data(args, dir);
    }
    // The folder-only options, refused on one pair rather than silently dropped.
    for (given, name) in [
        (!args.matchers.is_empty(), "--matchers"),
        (!args.descriptors.is_empty(), "--descriptors"),
        (args.features_dir.is_some(), "--features-dir"),
    ] {
        if given {
            bail!("{name} needs --data (a folder of scenes); for one pair use --matcher / --descriptor");
        }
    }
    let limits = Limits::default();
    let scene = load_scene(&args.source, args.max_disp, &limits)?;
    let matcher = match &args.matcher {
        Some(m) => Matcher::from_name(m)?,
        None => Matcher::default_for(scene.task),
    };
    if matcher.task() != scene.task {
        bail!(
            "scene `{}` is a {} scene but matcher `{}` is for {} (stereo: {}; flow: {})",
            scene.name,
            scene.task,
            matcher.name(),
            matcher.task(),
            StereoMatcher::NAMES,
            FlowMatcher::NAMES
        );
    }
    // Everything that can be refused is refused before computing: the output folder, the
    // options.
    if let Some(out) = &args.out {
        match matcher {
            Matcher::Stereo(_) => {
                report::check_outputs(out, &report::STEREO_OUTPUTS, args.overwrite)?
            }
            Matcher::Flow(_) => {
                report::check_outputs(out, &report::flow_output_names(), args.overwrite)?
            }
        }
    }
    if let Matcher::Flow(_) = matcher {
        flow_config(args)?;
    }
    let classes = match args.breakdown {
        true => Some(
            PixelClasses::of_scene(&scene, &BreakdownConfig::default())?.with_context(|| {
                format!("--breakdown: scene `{}` has no ground truth", scene.name)
            })?,
        ),
        false => None,
    };
    if args.features.features_left.is_some() {
        let d = &args.descriptor;
        if d.descriptor.is_some() || d.weights.is_some() || d.untrained {
            bail!("--features-left / --features-right replace --descriptor, --weights and --untrained: give one or the other");
        }
        let Matcher::Stereo(m) = matcher else {
            bail!(
                "--features-left / --features-right with `{}`: {}",
                matcher.name(),
                crate::compute::FEATURE_FILES_NO_PYRAMID
            );
        };
        if let Some((name, [fl, fr])) = args.features.load(&scene)? {
            let config = eval_config(args)?;
            let mut run =
                eval::evaluate_stereo_features(&scene, &name, [&fl, &fr], 0.0, m, &config)?;
            if let (Some(l), Some(r)) =
                (&args.features.features_left, &args.features.features_right)
            {
                run.report.weights = Some(format!("files: {} + {}", l.display(), r.display()));
            }
            return finish_stereo(args, &scene, run, classes.as_ref());
        }
    }
    let (descriptor, weights) = args.descriptor.build()?;
    match matcher {
        Matcher::Stereo(m) => {
            let config = eval_config(args)?;
            let mut run = eval::evaluate_stereo(&scene, descriptor.as_ref(), m, &config)?;
            run.report.weights = weights;
            finish_stereo(args, &scene, run, classes.as_ref())?;
        }
        Matcher::Flow(m) => {
            let config = flow_config(args)?;
            let mut run = flow_eval::evaluate_flow(&scene, descriptor.as_ref(), m, &config)?;
            run.report.weights = weights;
            if let Some(c) = &classes {
                run.add_breakdown(&scene, c)?;
            }
            if let Some(out) = &args.out {
                report::write_flow_outputs(out, &scene, &run, args.overwrite)?;
            }
            if args.json {
                println!("{}", serde_json::to_string(&run.report)?);
            } else {
                print_flow_human(&run.report, args.out.as_deref());
                if let Some(b) = &run.report.stages.interpolated.breakdown {
                    println!("  (the interpolated flow)");
                    crate::breakdown_text::print_run(b, run.report.threshold);
                }
            }
        }
    }
    Ok(())
}

/// Adds the breakdown by `classes`, writes `--out` and prints a stereo run.
fn finish_stereo(
    args: &EvalArgs,
    scene: &scene::Scene,
    mut run: eval::StereoRun,
    classes: Option<&PixelClasses>,
) -> Result<()> {
    if let Some(c) = classes {
        run.add_breakdown(scene, c)?;
    }
    if let Some(out) = &args.out {
        report::write_stereo_outputs(out, scene, &run, args.overwrite)?;
    }
    if args.json {
        println!("{}", serde_json::to_string(&run.report)?);
    } else {
        print_human(&run.report, args.out.as_deref());
        if let Some(b) = &run.report.breakdown {
            crate::breakdown_text::print_run(b, run.report.threshold);
        }
    }
    Ok(())
}

fn print_flow_human(r: &FlowReport, out: Option<&Path>) {
    println!(
        "{}: {} + {}, {}x{} (optical flow)",
        r.scene, r.descriptor, r.matcher, r.width, r.height
    );
    let stages = [
        ("matching", Some(&r.stages.matching)),
        ("filtered", r.stages.filtered.as_ref()),
        ("interpolated", Some(&r.stages.interpolated)),
    ];
    for (name, st) in stages {
        let Some(st) = st else { continue };
        let noc = st.regions.noc.map_or_else(String::new, |n| {
            format!(", noc bad{} {} %", r.threshold, fmt_opt(n.bad, 2))
        });
        let matches = st
            .matches
            .map_or_else(String::new, |n| format!(", {n} matches"));
        println!(
            "  {name:<12} EPE {} px, bad{} {} %, density {} %{noc}{matches}",
            fmt_opt(st.epe, 3),
            r.threshold,
            fmt_opt(st.bad3, 2),
            fmt_opt(st.density, 1),
        );
    }
    println!(
        "  time: describe {:.3} s, match {:.3} s, interpolate {:.3} s",
        r.seconds.describe, r.seconds.matching, r.seconds.interpolate
    );
    if let Some(o) = out {
        println!("  outputs in {}", o.display());
    }
}

use crate::compute::{
    change, first_appearances, fmt_change, fmt_opt, mean, mean_label, original_of,
};

fn print_human(r: &StereoReport, out: Option<&Path>) {
    println!(
        "{}: {} + {}, {}x{}, disparities 0..={}",
        r.scene, r.descriptor, r.matcher, r.width, r.height, r.max_disp
    );
    println!(
        "  all: EPE {} px, bad{} {} %, bad{}_all {} %, density {} %  ({} px evaluated)",
        fmt_opt(r.epe, 3),
        r.threshold,
        fmt_opt(r.bad3, 2),
        r.threshold,
        fmt_opt(r.bad3_all, 2),
        fmt_opt(r.density, 1),
        r.evaluated_pixels
    );
    if let Some(n) = r.regions.noc {
        println!(
            "  noc: EPE {} px, bad{} {} %, bad{}_all {:.2} %, density {:.1} %",
            fmt_opt(n.epe, 3),
            r.threshold,
            fmt_opt(n.bad, 2),
            r.threshold,
            n.bad_all,
            n.density
        );
    }
    match r.weights.as_deref().and_then(|w| w.strip_prefix("files: ")) {
        // Maps read from feature files: nothing was described here.
        Some(files) => println!(
            "  time: match {:.3} s (features from {files})",
            r.seconds.matching
        ),
        None => println!(
            "  time: describe {:.3} s, match {:.3} s",
            r.seconds.describe, r.seconds.matching
        ),
    }
    if let Some(o) = out {
        println!("  outputs in {}", o.display());
    }
}

fn eval_data(args: &EvalArgs, dir: &Path) -> Result<()> {
    let limits = Limits::default();
    let scenes = scene::discover_scenes(dir);
    if scenes.is_empty() {
        bail!("{}: no scenes found", dir.display());
    }
    // The grid: --matchers x --descriptors when given, else the single --matcher/--descriptor,
    // else the default matcher of --task (stereo when no task is given).
    let matchers: Vec<Matcher> = if !args.matchers.is_empty() {
        args.matchers
            .iter()
            .map(|m| Ok::<_, anyhow::Error>(Matcher::from_name(m)?))
            .collect::<Result<_>>()?
    } else if let Some(m) = &args.matcher {
        vec![Matcher::from_name(m)?]
    } else {
        vec![Matcher::default_for(
            args.source.pair_task().unwrap_or(Task::Stereo),
        )]
    };
    if let Some(t) = args.source.pair_task() {
        if let Some(m) = matchers.iter().find(|m| m.task() != t) {
            bail!("--task {t} but matcher `{}` is for {}", m.name(), m.task());
        }
    }
    let names = if args.descriptors.is_empty() {
        vec![args.descriptor.name().to_string()]
    } else {
        args.descriptors.clone()
    };
    let learned = DescriptorKind::is_learned_name;
    if let Some(w) = &args.descriptor.weights {
        if !names.iter().any(|n| learned(n)) {
            bail!(
                "--weights {}: none of {} takes weights (only the learned ones do: sdc, tiny, dilnet, largenet)",
                w.display(),
                names.join(", ")
            );
        }
    }
    let mut descriptors = Vec::new();
    for n in &names {
        let d = DescriptorArgs {
            descriptor: Some(n.clone()),
            // Weights go to the learned descriptors only.
            weights: args.descriptor.weights.clone().filter(|_| learned(n)),
            ..args.descriptor.clone()
        };
        descriptors.push(d.build()?);
    }
    // The column of --features-dir.
    let files_column = match &args.features_dir {
        Some(fd) => {
            if let Some(m) = matchers.iter().find(|m| m.task() != Task::Stereo) {
                bail!(
                    "--features-dir with `{}`: {}",
                    m.name(),
                    crate::compute::FEATURE_FILES_NO_PYRAMID
                );
            }
            let dir = crate::compute::FeatureDir::open(fd, args.features.feature_distance, &names)
                .map_err(anyhow::Error::msg)?;
            Some(dir)
        }
        None => None,
    };
    let grid = matchers.len() * (descriptors.len() + usize::from(files_column.is_some())) > 1;
    let stereo_config = eval_config(args)?;
    let flow_cfg = flow_config(args)?;
    let mut stereo_reports = Vec::new();
    let mut flow_reports = Vec::new();
    // A scene that fails is reported (stderr, and an error entry in the JSON) and the batch
    // goes on; the exit status says that some failed.
    let mut failures: Vec<(String, String)> = Vec::new();
    // Scenes are loaded one at a time (all of them would not fit in memory together); the
    // pairs of a task no matcher runs are not loaded.
    for found in scenes.iter().filter(|f| {
        f.task
            .is_none_or(|t| matchers.iter().any(|m| m.task() == t))
    }) {
        let rel = found.name.as_str();
        let mut one_scene = || -> Result<()> {
            let scene = found.load(&limits)?;
            if scene.gt.is_none() {
                return Ok(());
            }
            // The scene's pixel bins, shared by every run of it.
            let classes = match args.breakdown {
                true => PixelClasses::of_scene(&scene, &BreakdownConfig::default())?,
                false => None,
            };
            // The --features-dir maps of this pair, read once for every stereo matcher.
            let files = match &files_column {
                Some(dir) if scene.task == Task::Stereo => {
                    let files = dir.files(found);
                    let maps = files.read(&scene).map_err(anyhow::Error::msg)?;
                    let pair = found.out_dir(&dir.dir);
                    Some((&dir.name, maps, format!("files: {}", pair.display())))
                }
                _ => None,
            };
            let sub_dir = |matcher: Matcher, column: &str| {
                args.out.as_ref().map(|out| {
                    let base = found.out_dir(out);
                    if grid {
                        base.join(format!("{}-{column}", matcher.name()))
                    } else {
                        base
                    }
                })
            };
            // Records a stereo run: the scene's relative name, its weights, --out, the line.
            let mut record = |mut run: eval::StereoRun,
                              weights: Option<String>,
                              sub: Option<PathBuf>|
             -> Result<()> {
                run.report.scene = rel.to_string();
                run.report.weights = weights;
                if let Some(c) = &classes {
                    run.add_breakdown(&scene, c)?;
                }
                if let Some(sub) = &sub {
                    report::write_stereo_outputs(sub, &scene, &run, args.overwrite)?;
                }
                if !args.json && !grid {
                    print_human(&run.report, None);
                }
                stereo_reports.push(run.report);
                Ok(())
            };
            for &matcher in matchers.iter().filter(|m| m.task() == scene.task) {
                for (descriptor, weights) in &descriptors {
                    let sub = sub_dir(matcher, descriptor.name());
                    match matcher {
                        Matcher::Stereo(m) => {
                            let run = eval::evaluate_stereo(
                                &scene,
                                descriptor.as_ref(),
                                m,
                                &stereo_config,
                            )?;
                            record(run, weights.clone(), sub)?;
                        }
                        Matcher::Flow(m) => {
                            let mut run = flow_eval::evaluate_flow(
                                &scene,
                                descriptor.as_ref(),
                                m,
                                &flow_cfg,
                            )?;
                            run.report.scene = rel.to_string();
                            run.report.weights.clone_from(weights);
                            if let Some(c) = &classes {
                                run.add_breakdown(&scene, c)?;
                            }
                            if let Some(sub) = &sub {
                                report::write_flow_outputs(sub, &scene, &run, args.overwrite)?;
                            }
                            if !args.json && !grid {
                                print_flow_human(&run.report, None);
                            }
                            flow_reports.push(run.report);
                        }
                    }
                }
                if let (Some((name, [fl, fr], weights)), Matcher::Stereo(m)) = (&files, matcher) {
                    let run = eval::evaluate_stereo_features(
                        &scene,
                        name,
                        [fl, fr],
                        0.0,
                        m,
                        &stereo_config,
                    )?;
                    record(run, Some(weights.clone()), sub_dir(matcher, name))?;
                }
            }
            Ok(())
        };
        if let Err(e) = one_scene() {
            let text = crate::error_text(&e);
            eprintln!("error: {rel}: {text}");
            failures.push((rel.to_string(), text));
        }
    }
    if stereo_reports.is_empty() && flow_reports.is_empty() && failures.is_empty() {
        // Checked before any output: an empty JSON list would read as a success.
        let tasks: Vec<String> = matchers.iter().map(|m| m.task().to_string()).collect();
        bail!(
            "{}: nothing to evaluate: no {} scene with ground truth for {}",
            dir.display(),
            tasks.join(" or "),
            matchers
                .iter()
                .map(|m| m.name())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    if args.json {
        let mut all: Vec<serde_json::Value> = Vec::new();
        for r in &stereo_reports {
            all.push(serde_json::to_value(r)?);
        }
        for r in &flow_reports {
            all.push(serde_json::to_value(r)?);
        }
        for (scene, error) in &failures {
            all.push(serde_json::json!({ "scene": scene, "error": error }));
        }
        println!("{}", serde_json::to_string(&all)?);
    } else {
        if grid {
            if !stereo_reports.is_empty() {
                print_table(&stereo_reports);
            }
            if !flow_reports.is_empty() {
                print_flow_table(&flow_reports);
            }
        }
        if args.breakdown {
            print_pooled_breakdowns(&stereo_reports, &flow_reports)?;
        }
    }
    if !failures.is_empty() {
        let names: Vec<&str> = failures.iter().map(|(s, _)| s.as_str()).collect();
        bail!(
            "{} scene(s) of {} failed: {}",
            failures.len(),
            dir.display(),
            names.join(", ")
        );
    }
    Ok(())
}

/// The `--breakdown` tables of a folder: the stereo runs' bins and the interpolated flow's,
/// pooled over the scenes.
fn print_pooled_breakdowns(stereo: &[StereoReport], flow: &[FlowReport]) -> Result<()> {
    use crate::breakdown_text::{print_pooled, Entry};
    fn entry<'a>(
        scene: &'a str,
        matcher: &'a str,
        descriptor: &'a str,
        b: &'a Option<Vec<sdc_engine::breakdown::Breakdown>>,
    ) -> Option<Entry<'a>> {
        b.as_deref().map(|breakdown| Entry {
            scene,
            matcher,
            descriptor,
            breakdown,
        })
    }
    let s: Vec<Entry<'_>> = stereo
        .iter()
        .filter_map(|r| entry(&r.scene, &r.matcher, &r.descriptor, &r.breakdown))
        .collect();
    print_pooled(&s, "stereo")?;
    let f: Vec<Entry<'_>> = flow
        .iter()
        .filter_map(|r| {
            let b = &r.stages.interpolated.breakdown;
            entry(&r.scene, &r.matcher, &r.descriptor, b)
        })
        .collect();
    print_pooled(&f, "optical flow (interpolated)")
}

/// The paper's Tables 3 / 4 layout: per scene and matcher x descriptor, EPE and bad-3 % after
/// matching, after filtering (with the density of GT pixels covered) and after interpolation.
/// CPM's matches are already checked, so its "filtered" column repeats them.
fn print_flow_table(reports: &[FlowReport]) {
    let summary = flow_summary(reports);
    // Wide enough for every scene name and summary label.
    let w = reports
        .iter()
        .map(|r| r.scene.len())
        .chain(summary.iter().map(|(l, _)| l.len()))
        .fold(22, usize::max);
    println!(
        "{:<w$} {:<14} {:>15} {:>22} {:>15}",
        "scene", "matcher+desc", "match EPE/bad3", "filtered EPE/bad3/dens", "interp EPE/bad3"
    );
    let st = |s: &flow_eval::StageReport| format!("{}/{}", fmt_opt(s.epe, 2), fmt_opt(s.bad3, 1));
    for r in reports {
        let matching = &r.stages.matching;
        let filt = r.stages.filtered.as_ref().unwrap_or(matching);
        println!(
            "{:<w$} {:<14} {:>15} {:>22} {:>15}",
            r.scene,
            format!("{}+{}", r.matcher, r.descriptor),
            st(matching),
            format!("{}/{}", st(filt), fmt_opt(filt.density, 1)),
            st(&r.stages.interpolated)
        );
    }
    for (label, cells) in summary {
        for (col, cell) in cells {
            println!(
                "{label:<w$} {col:<14} {:>15} {:>22} {:>15}",
                cell[0], cell[1], cell[2]
            );
        }
    }
}

/// The columns (matcher, descriptor) of a batch's reports, in the order they first appear.
fn columns<'a>(keys: impl Iterator<Item = (&'a str, &'a str)>) -> Vec<(String, String)> {
    let keys: Vec<(&str, &str)> = keys.collect();
    first_appearances(keys.iter())
        .into_iter()
        .map(|&(m, d)| (m.to_string(), d.to_string()))
        .collect()
}

/// What a column (matcher, descriptor) of a table is compared with.
enum Baseline {
    /// The column is its matcher's original descriptor.
    Itself,
    /// The index of the column of its matcher's original descriptor.
    Column(usize),
    /// Its matcher has no original descriptor, or that is not in the table.
    Missing,
}

/// Where `c`'s baseline is among `cols`: the same matcher with its original descriptor
/// ([`Matcher::original_descriptor`]).
fn baseline(cols: &[(String, String)], c: &(String, String)) -> Baseline {
    let Some(orig) = original_of(&c.0) else {
        return Baseline::Missing;
    };
    if c.1 == orig {
        return Baseline::Itself;
    }
    cols.iter()
        .position(|o| o.0 == c.0 && o.1 == orig)
        .map_or(Baseline::Missing, Baseline::Column)
}

/// The scenes of `scenes` where every column has a value (`has`): means are taken over these
/// only, so that the columns compare on the same scenes.
fn common_scenes<'a>(
    scenes: &[&'a str],
    cols: &[(String, String)],
    has: impl Fn(&str, &(String, String)) -> bool,
) -> Vec<&'a str> {
    scenes
        .iter()
        .copied()
        .filter(|s| cols.iter().all(|c| has(s, c)))
        .collect()
}

/// One column's cells of a flow summary row: its name (`matcher+descriptor`) and the matching,
/// filtered and interpolated values.
type FlowSummaryCell = (String, [String; 3]);

/// The summary under the flow table: per column, the mean over the scenes every column has
/// (bad3 % after matching, after filtering with its density, after interpolation), then its
/// change against the same matcher with its original descriptor (bad3: relative %, density:
/// percentage points).
fn flow_summary(reports: &[FlowReport]) -> Vec<(String, Vec<FlowSummaryCell>)> {
    let cols = columns(
        reports
            .iter()
            .map(|r| (r.matcher.as_str(), r.descriptor.as_str())),
    );
    let scenes = first_appearances(reports.iter().map(|r| r.scene.as_str()));
    let cell = |s: &str, (m, d): &(String, String)| {
        reports
            .iter()
            .find(|r| r.scene == s && &r.matcher == m && &r.descriptor == d)
    };
    // bad3 after matching, after filtering, its density, bad3 after interpolation.
    let values = |r: &FlowReport| {
        let filt = r.stages.filtered.as_ref().unwrap_or(&r.stages.matching);
        [
            r.stages.matching.bad3,
            filt.bad3,
            filt.density,
            r.stages.interpolated.bad3,
        ]
    };
    let common = common_scenes(&scenes, &cols, |s, c| {
        cell(s, c).is_some_and(|r| values(r).iter().all(Option::is_some))
    });
    if common.is_empty() {
        return Vec::new();
    }
    let means: Vec<[f64; 4]> = cols
        .iter()
        .map(|c| {
            let rs: Vec<[Option<f64>; 4]> = common
                .iter()
                .filter_map(|s| cell(s, c).map(values))
                .collect();
            std::array::from_fn(|i| mean(rs.iter().map(|v| v[i])).unwrap_or(f64::NAN))
        })
        .collect();
    let name = |(m, d): &(String, String)| format!("{m}+{d}");
    let mean_cells = cols
        .iter()
        .zip(&means)
        .map(|(c, v)| {
            (
                name(c),
                [
                    format!("{:.1}", v[0]),
                    format!("{:.1}/{:.1}", v[1], v[2]),
                    format!("{:.1}", v[3]),
                ],
            )
        })
        .collect();
    let mut change_cells = Vec::new();
    for (c, v) in cols.iter().zip(&means) {
        let Baseline::Column(i) = baseline(&cols, c) else {
            continue;
        };
        let b = means[i];
        change_cells.push((
            name(c),
            [
                format!("{} %", fmt_change(change(v[0], b[0]))),
                format!(
                    "{} % / {:+.1} pt",
                    fmt_change(change(v[1], b[1])),
                    v[2] - b[2]
                ),
                format!("{} %", fmt_change(change(v[3], b[3]))),
            ],
        ));
    }
    let mut out = vec![(mean_label(common.len(), None), mean_cells)];
    if !change_cells.is_empty() {
        out.push(("vs original".to_string(), change_cells));
    }
    out
}

/// The paper's Table 2 layout: one row per scene, per matcher x descriptor the bad-3 % over
/// non-occluded / all GT pixels (pixels without an estimate count as outliers) and the EPE.
///
/// Two rows follow the scenes: per column the mean over the scenes every column has a bad3_all
/// for, and its relative change (noc / all, %) against the same matcher with its original
/// descriptor ([`Matcher::original_descriptor`]: census for SGM and WTA, Sobel for ELAS), the
/// paper's "Original" against "SDC".
fn print_table(reports: &[StereoReport]) {
    let cols = columns(
        reports
            .iter()
            .map(|r| (r.matcher.as_str(), r.descriptor.as_str())),
    );
    let scenes = first_appearances(reports.iter().map(|r| r.scene.as_str()));
    let summary = stereo_summary(reports, &cols, &scenes);
    let title = "scene (bad3_all noc/all %, EPE)";
    // Wide enough for every scene name and summary label.
    let w = scenes
        .iter()
        .map(|s| s.len())
        .chain(summary.iter().map(|(l, _)| l.len()))
        .fold(title.len(), usize::max);
    print!("{title:<w$}");
    for (m, d) in &cols {
        print!(" {:>22}", format!("{m}+{d}"));
    }
    println!();
    for &s in &scenes {
        print!("{s:<w$}");
        for (m, d) in &cols {
            let cell = reports
                .iter()
                .find(|r| r.scene == s && &r.matcher == m && &r.descriptor == d)
                .map(|r| {
                    let noc = r
                        .regions
                        .noc
                        .map_or_else(|| "-".to_string(), |n| format!("{:.1}", n.bad_all));
                    format!("{noc}/{} {}", fmt_opt(r.bad3_all, 1), fmt_opt(r.epe, 2))
                })
                .unwrap_or_default();
            print!(" {cell:>22}");
        }
        println!();
    }
    for (label, cells) in summary {
        print!("{label:<w$}");
        for cell in cells {
            print!(" {cell:>22}");
        }
        println!();
    }
}

/// The mean and the change-against-the-original rows under [`print_table`], one cell per
/// column: `original` for a matcher's original descriptor itself, empty where that original is
/// not in the table (the change row is left out if no column has one).
fn stereo_summary(
    reports: &[StereoReport],
    cols: &[(String, String)],
    scenes: &[&str],
) -> Vec<(String, Vec<String>)> {
    let cell = |s: &str, (m, d): &(String, String)| {
        reports
            .iter()
            .find(|r| r.scene == s && &r.matcher == m && &r.descriptor == d)
    };
    let common = common_scenes(scenes, cols, |s, c| {
        cell(s, c).is_some_and(|r| r.bad3_all.is_some())
    });
    if common.is_empty() {
        return Vec::new();
    }
    // The noc means are over the scenes with an occlusion mask (the same for every column).
    let with_noc = common_scenes(&common, cols, |s, c| {
        cell(s, c).is_some_and(|r| r.regions.noc.is_some())
    });
    // Per column: noc bad3_all, all bad3_all, EPE.
    let means: Vec<(Option<f64>, f64, Option<f64>)> = cols
        .iter()
        .map(|c| {
            let rs: Vec<&StereoReport> = common.iter().filter_map(|s| cell(s, c)).collect();
            let noc = with_noc
                .iter()
                .filter_map(|s| cell(s, c))
                .map(|r| r.regions.noc.map(|n| n.bad_all));
            (
                mean(noc),
                mean(rs.iter().map(|r| r.bad3_all)).unwrap_or(f64::NAN),
                mean(rs.iter().map(|r| r.epe)),
            )
        })
        .collect();
    let mean_row = means
        .iter()
        .map(|&(noc, all, epe)| format!("{}/{all:.1} {}", fmt_opt(noc, 1), fmt_opt(epe, 2)))
        .collect();
    let change_row: Vec<String> = cols
        .iter()
        .zip(&means)
        .map(|(c, &(noc, all, _))| {
            let (bnoc, ball, _) = match baseline(cols, c) {
                Baseline::Itself => return "original".to_string(),
                Baseline::Missing => return String::new(),
                Baseline::Column(i) => means[i],
            };
            let noc = noc.zip(bnoc).and_then(|(x, b)| change(x, b));
            format!("{}/{} %", fmt_change(noc), fmt_change(change(all, ball)))
        })
        .collect();
    let mut out = vec![(mean_label(common.len(), Some(with_noc.len())), mean_row)];
    if change_row.iter().any(|c| !c.is_empty() && c != "original") {
        out.push(("vs original".to_string(), change_row));
    }
    out
}
