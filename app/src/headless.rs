//! `sdc --headless`: runs the real [`ExplorerApp`] offscreen (egui_kittest with its wgpu
//! renderer; software rendering through Mesa's lavapipe where there is no GPU), waits for its
//! jobs, and writes screenshots of the requested views, every map as PNG, `metrics.json` and a
//! self-contained `report.html`.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use egui_kittest::Harness;
use sdc_engine::image::Image;
use sdc_engine::io::write_atomic;

use crate::gui::{AppConfig, ExplorerApp, View};

/// What a headless run writes.
#[derive(Debug, Clone)]
pub struct HeadlessConfig {
    pub app: AppConfig,
    pub views: Vec<View>,
    pub out: PathBuf,
    pub size: (f32, f32),
    pub overwrite: bool,
    /// Give up waiting for the computations after this long.
    pub timeout: Duration,
}

/// Files written, relative to `out`.
#[derive(Debug, Default, Clone)]
pub struct HeadlessOutput {
    pub screenshots: Vec<String>,
    pub maps: Vec<String>,
}

fn png_bytes(img: &image::RgbaImage) -> Result<Vec<u8>> {
    let mut buf = std::io::Cursor::new(Vec::new());
    img.write_to(&mut buf, image::ImageFormat::Png)
        .context("encoding PNG")?;
    Ok(buf.into_inner())
}

fn engine_png(img: &Image<u8>) -> Result<Vec<u8>> {
    let (w, h) = (img.width() as u32, img.height() as u32);
    let buf = match img.channels() {
        3 => image::DynamicImage::ImageRgb8(
            image::RgbImage::from_raw(w, h, img.as_slice().to_vec()).context("RGB buffer")?,
        ),
        1 => image::DynamicImage::ImageLuma8(
            image::GrayImage::from_raw(w, h, img.as_slice().to_vec()).context("gray buffer")?,
        ),
        c => bail!("cannot write a {c}-channel image as PNG"),
    };
    let mut out = std::io::Cursor::new(Vec::new());
    buf.write_to(&mut out, image::ImageFormat::Png)
        .context("encoding PNG")?;
    Ok(out.into_inner())
}

/// Steps frames until the app has nothing running (then a few more, so the layout settles);
/// false when `timeout` passed first. The one such loop: the GUI tests use it too.
pub fn step_until_idle(harness: &mut Harness<'_, ExplorerApp>, timeout: Duration) -> bool {
    let t0 = Instant::now();
    loop {
        harness.step();
        if !harness.state().busy() {
            break;
        }
        if t0.elapsed() > timeout {
            return false;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    for _ in 0..3 {
        harness.step();
    }
    true
}

/// Runs the app offscreen and writes everything into `config.out`.
/// The offscreen renderer's window-system libraries print `XDG_RUNTIME_DIR is invalid or not
/// set` on every run without a session (CI, ssh): give them a private one (mode 0700, as the
/// spec wants) when it is missing, before any renderer thread starts. The folder is removed
/// when the returned guard drops (end of the run).
fn quiet_runtime_dir() -> Option<RuntimeDir> {
    let valid = std::env::var_os("XDG_RUNTIME_DIR")
        .map(std::path::PathBuf::from)
        .is_some_and(|p| p.is_dir());
    if valid {
        return None;
    }
    let dir = std::env::temp_dir().join(format!("sdc-runtime-{}", std::process::id()));
    std::fs::create_dir_all(&dir).ok()?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let _ = std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700));
    }
    std::env::set_var("XDG_RUNTIME_DIR", &dir);
    Some(RuntimeDir(dir))
}

/// The private runtime folder of [`quiet_runtime_dir`], removed on drop.
struct RuntimeDir(std::path::PathBuf);

impl Drop for RuntimeDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

pub fn run(config: &HeadlessConfig) -> Result<HeadlessOutput> {
    if config.out.is_file() {
        bail!("{}: is a file, not a folder", config.out.display());
    }
    std::fs::create_dir_all(&config.out)
        .with_context(|| format!("creating {}", config.out.display()))?;
    // Fail before computing anything when a previous report is in the way.
    for f in ["report.html", "metrics.json"] {
        let p = config.out.join(f);
        if p.exists() && !config.overwrite {
            bail!(
                "{}: exists (pass --overwrite to replace this report)",
                p.display()
            );
        }
    }
    let _runtime_dir = quiet_runtime_dir();
    let app_config = AppConfig {
        compute_on_start: true,
        ..config.app.clone()
    };
    let mut harness = Harness::builder()
        .with_size(egui::Vec2::new(config.size.0, config.size.1))
        .wgpu()
        .build_eframe(|cc| ExplorerApp::new(cc, app_config));
    if !step_until_idle(&mut harness, config.timeout) {
        bail!(
            "the computations did not finish within {} s",
            config.timeout.as_secs()
        );
    }
    let app = harness.state();
    if app.scene().is_none() {
        bail!(
            "no scene loaded: {}",
            app.errors().last().cloned().unwrap_or_default()
        );
    }
    // An output that was asked for and could not be written is an error, not a warning.
    if let Some(e) = app.errors().iter().find(|e| e.starts_with("Rerun:")) {
        bail!("{e}");
    }
    for e in app.errors() {
        eprintln!("warning: {e}");
    }
    // Everything is encoded in memory first, then written as one run (`report::Staging`):
    // every name is checked against --overwrite before anything is written, the files go into
    // a staging folder and are moved into place with report.html last, so a run that fails
    // part-way leaves the previous report as it was.
    let mut out = HeadlessOutput::default();
    let mut files: Vec<(String, Vec<u8>)> = Vec::new();
    for view in &config.views {
        if *view == View::SceneFlow && harness.state().state().quadruplet().is_none() {
            continue;
        }
        harness.state_mut().view = *view;
        // A few frames: layout settles, textures upload, plots fit their bounds.
        for _ in 0..4 {
            harness.step();
        }
        let shot = harness
            .render()
            .map_err(|e| anyhow::anyhow!("rendering the {} view: {e}", view.name()))?;
        let name = format!("view_{}.png", view.name());
        files.push((name.clone(), png_bytes(&shot)?));
        out.screenshots.push(name);
    }
    let app = harness.state();
    let scene = app.scene().context("scene")?;
    let mut map = |name: String, bytes: Vec<u8>| {
        out.maps.push(name.clone());
        files.push((name, bytes));
    };
    for (name, d) in app.described() {
        for (i, img) in d.pca.iter().enumerate() {
            map(format!("pca_{name}_{}.png", i + 1), engine_png(img)?);
        }
    }
    // Flow results are named as flow (`flow_*`), stereo ones as disparity.
    let kind = match scene.task {
        sdc_engine::scene::Task::Flow => "flow",
        _ => "disparity",
    };
    for ((d, m), r) in app.matched() {
        map(format!("{kind}_{d}_{m}.png"), engine_png(&r.colour)?);
        if let Some(e) = &r.error {
            map(format!("error_{d}_{m}.png"), engine_png(e)?);
        }
        if let Some((overlay, _)) = &r.support {
            map(format!("support_{d}_{m}.png"), engine_png(overlay)?);
        }
    }
    // Scene flow: the last stage's D1, D2 and flow per descriptor, with their error maps.
    for (d, sf) in app.state().scene_flow() {
        if let Some(last) = sf.stages.last() {
            for (i, c) in crate::compute::SCENE_FLOW_COMPONENTS.iter().enumerate() {
                map(
                    format!("sceneflow_{d}_{c}.png"),
                    engine_png(&last.colour[i])?,
                );
                if let Some(e) = &last.error[i] {
                    map(format!("sceneflow_error_{d}_{c}.png"), engine_png(e)?);
                }
            }
        }
    }
    if let Some(img) = crate::compute::colorize_ground_truth(scene) {
        map("ground_truth.png".into(), engine_png(&img)?);
    }
    let mut names: Vec<String> = files.iter().map(|(n, _)| n.clone()).collect();
    names.extend(["metrics.json".into(), "report.html".into()]);
    let st = sdc_engine::eval::report::Staging::new(&config.out, &names, config.overwrite)?;
    let write = |name: &str, bytes: &[u8]| -> Result<()> {
        write_atomic(&st.path(name), bytes, true).map_err(|e| anyhow::anyhow!("{e}"))
    };
    for (name, bytes) in &files {
        write(name, bytes)?;
    }
    let metrics = metrics_json(app);
    write(
        "metrics.json",
        &serde_json::to_vec_pretty(&metrics).context("metrics")?,
    )?;
    // The report embeds the images just written into the staging folder.
    let html = report_html(&st.path(""), app, &metrics, &out)?;
    write("report.html", html.as_bytes())?;
    st.commit(&names, &names)?;
    app.flush_rerun();
    Ok(out)
}

fn metrics_json(app: &ExplorerApp) -> serde_json::Value {
    let scene = app.scene();
    let matchers: Vec<serde_json::Value> = app
        .matched()
        .iter()
        .map(|((d, m), r)| {
            let mut v = serde_json::json!({
                "descriptor": d, "matcher": m,
                "all": r.regions.all, "noc": r.regions.noc, "occ": r.regions.occ,
                "seconds": r.seconds,
            });
            // A disparity range only means something for stereo.
            if scene.is_some_and(|s| s.task != sdc_engine::scene::Task::Flow) {
                v["max_disp"] = serde_json::json!(r.max_disp);
            }
            if let Some(b) = &r.breakdown {
                v["breakdown"] = serde_json::json!(b);
            }
            if let Some((_, c)) = &r.support {
                v["support"] = serde_json::json!({
                    "points": c.points, "with_gt": c.with_gt, "wrong": c.wrong,
                    "wrong_percent": c.wrong_percent(),
                });
            }
            v
        })
        .collect();
    let descriptors: Vec<serde_json::Value> = app
        .described()
        .iter()
        .map(|(n, d)| {
            serde_json::json!({"descriptor": n, "dim": d.first.dim(), "weights": d.weights, "seconds": d.seconds})
        })
        .collect();
    let curves: Vec<serde_json::Value> = app
        .curves()
        .map(|c| {
            c.iter()
                .map(|(n, r)| {
                    serde_json::json!({"descriptor": n, "accuracy": r.accuracy, "auc": r.auc,
                        "fpr95": r.fpr95, "triplets": r.triplets, "robustness_at": r.robustness_at})
                })
                .collect()
        })
        .unwrap_or_default();
    serde_json::json!({
        "scene": scene.map(|s| s.name.clone()),
        "task": scene.map(|s| s.task),
        "width": scene.map(|s| s.width()),
        "height": scene.map(|s| s.height()),
        "descriptors": descriptors,
        "matchers": matchers,
        "triplets": curves,
        "scene_flow": app.state().scene_flow().values().map(|r| &r.report).collect::<Vec<_>>(),
        "errors": app.errors(),
    })
}

/// Standard base64 (RFC 4648) for data URIs.
pub fn base64(bytes: &[u8]) -> String {
    const T: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut s = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for c in bytes.chunks(3) {
        let n = (u32::from(c[0]) << 16)
            | (u32::from(*c.get(1).unwrap_or(&0)) << 8)
            | u32::from(*c.get(2).unwrap_or(&0));
        for (i, shift) in [18, 12, 6, 0].into_iter().enumerate() {
            if i <= c.len() {
                s.push(T[((n >> shift) & 63) as usize] as char);
            } else {
                s.push('=');
            }
        }
    }
    s
}

use crate::table::esc;

fn img_tag(dir: &Path, file: &str) -> Result<String> {
    let bytes = std::fs::read(dir.join(file)).with_context(|| format!("reading {file}"))?;
    Ok(format!(
        "<figure><img src=\"data:image/png;base64,{}\" alt=\"{}\"><figcaption>{}</figcaption></figure>",
        base64(&bytes),
        esc(file),
        esc(file)
    ))
}

/// The breakdown tables: per criterion, each bin's share of the GT pixels and every result's
/// bad3 % with its change against the matcher's original descriptor.
fn breakdown_html(
    h: &mut String,
    matched: &std::collections::BTreeMap<
        crate::gui::MatchKey,
        std::sync::Arc<crate::compute::Matched>,
    >,
) {
    use sdc_engine::eval::breakdown::Criterion;
    let results: Vec<(&str, &str, &[sdc_engine::eval::breakdown::Breakdown])> = matched
        .iter()
        .filter_map(|((d, m), r)| Some((d.as_str(), m.as_str(), r.breakdown.as_deref()?)))
        .collect();
    let Some((_, _, first)) = results.first() else {
        return;
    };
    h.push_str("<h2>Breakdown (bad3 % per bin)</h2>");
    for (k, c) in Criterion::ALL.into_iter().enumerate() {
        let Some(bins) = first.get(k).map(|b| &b.bins) else {
            continue;
        };
        h.push_str(&format!(
            "<h3>{}</h3><table><tr><th>bin</th><th>pixels %</th>",
            esc(c.title())
        ));
        for (d, m, _) in &results {
            h.push_str(&format!("<th>{} + {}</th>", esc(d), esc(m)));
        }
        h.push_str("</tr>");
        for (i, bin) in bins.iter().enumerate() {
            h.push_str(&format!(
                "<tr><td>{}</td><td>{:.1}</td>",
                esc(&bin.label),
                bin.share
            ));
            for &(d, m, _) in &results {
                let cell = crate::breakdown_text::bin_cell(&results, k, i, d, m);
                h.push_str(&format!("<td>{}</td>", esc(&cell)));
            }
            h.push_str("</tr>");
        }
        h.push_str("</table>");
    }
}

fn report_html(
    dir: &Path,
    app: &ExplorerApp,
    metrics: &serde_json::Value,
    out: &HeadlessOutput,
) -> Result<String> {
    let scene = app.scene().context("scene")?;
    let mut h = String::new();
    h.push_str("<!doctype html><html><head><meta charset=\"utf-8\"><title>SDC Explorer report</title><style>body{font-family:sans-serif;margin:2em;background:#181818;color:#ddd}table{border-collapse:collapse}td,th{border:1px solid #555;padding:4px 8px;text-align:right}th{background:#2a2a2a}img{max-width:100%}figure{display:inline-block;margin:6px;max-width:48%}figcaption{font-size:80%;color:#999}</style></head><body>");
    h.push_str(&format!(
        "<h1>SDC Explorer report</h1><p>Scene <b>{}</b> ({}, {}×{}, {})</p>",
        esc(&scene.name),
        scene.task,
        scene.width(),
        scene.height(),
        if scene.gt.is_some() {
            "with ground truth"
        } else {
            "no ground truth"
        }
    ));
    let matched = app.matched();
    h.push_str("<h2>Matchers (3 px threshold)</h2>");
    h.push_str(&crate::table::metrics_table(matched).to_html());
    breakdown_html(&mut h, matched);
    if let Some(c) = app.curves() {
        h.push_str("<h2>Triplets on this scene</h2>");
        h.push_str(&crate::table::triplets_table(c).to_html());
    }
    h.push_str("<h2>Views</h2>");
    for s in &out.screenshots {
        h.push_str(&img_tag(dir, s)?);
    }
    h.push_str("<h2>Maps</h2>");
    for s in &out.maps {
        h.push_str(&img_tag(dir, s)?);
    }
    h.push_str(&format!(
        "<h2>metrics.json</h2><pre>{}</pre></body></html>",
        esc(&serde_json::to_string_pretty(metrics).unwrap_or_default())
    ));
    Ok(h)
}

#[cfg(test)]
mod tests {
    use super::base64;

    #[test]
    fn base64_matches_rfc4648_vectors() {
        for (i, o) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            assert_eq!(base64(i.as_bytes()), o);
        }
    }
}
