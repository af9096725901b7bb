//! The messages around bad input (issue 15's list): each names the user's file and the user's
//! words once, states its cause once, and comes before any computing.

use std::path::{Path, PathBuf};

use sdc_engine::io::image_io::encode_png_u8;
use sdc_engine::Image;
use sdc_tests::sdc;

fn s(p: &Path) -> String {
    p.display().to_string()
}

/// A textured gray pair of `w x h` (the second shifted by 3 px) in `dir`.
fn pair(dir: &Path, w: usize, h: usize) -> (PathBuf, PathBuf) {
    let tex = |x: usize, y: usize| (((x * 37 + y * 91) ^ (x * y)) % 251) as u8;
    let l = Image::from_fn(w, h, 1, |x, y, _| tex(x, y)).expect("size");
    let r = Image::from_fn(w, h, 1, |x, y, _| tex(x + 3, y)).expect("size");
    let paths = (dir.join("l.png"), dir.join("r.png"));
    std::fs::write(&paths.0, encode_png_u8(&l).expect("png")).expect("write");
    std::fs::write(&paths.1, encode_png_u8(&r).expect("png")).expect("write");
    paths
}

/// One line on stderr, failing, containing each of `parts`; no part twice.
fn one_clear_line(run: &sdc_tests::Run, parts: &[&str]) {
    assert!(!run.ok, "must fail: {}", run.stdout);
    let e = run.stderr.trim();
    assert_eq!(e.lines().count(), 1, "one line: {e}");
    assert!(!e.contains("panicked"), "{e}");
    for p in parts {
        assert_eq!(e.matches(p).count(), 1, "`{p}` once in: {e}");
    }
}

#[test]
fn reader_errors_name_the_file_once_and_the_cause_once() {
    let dir = tempfile::tempdir().expect("temp dir");
    let (l, r) = pair(dir.path(), 40, 30);
    let missing = dir.path().join("nothere.png");
    let run = sdc(["eval", "--left", &s(&missing), "--right", &s(&r)]);
    one_clear_line(&run, &["nothere.png", "No such file or directory"]);

    let with_gt = |gt: &Path| sdc(["eval", "--left", &s(&l), "--right", &s(&r), "--gt", &s(gt)]);
    let big = dir.path().join("big.pfm");
    std::fs::write(&big, b"PF\n3000000 2\n-1\n").expect("write");
    one_clear_line(&with_gt(&big), &["big.pfm", "width over the limit 32768"]);

    let empty = dir.path().join("empty.png");
    std::fs::write(&empty, b"").expect("write");
    one_clear_line(&with_gt(&empty), &["empty.png: empty file"]);
    let run = sdc(["eval", "--left", &s(&empty), "--right", &s(&r)]);
    one_clear_line(&run, &["empty.png", "empty file"]);
}

#[test]
fn scene_errors_speak_the_users_words() {
    let dir = tempfile::tempdir().expect("temp dir");
    let (l, _) = pair(dir.path(), 40, 30);
    let nothere = dir.path().join("nothere");
    let run = sdc(["eval", "--scene", &s(&nothere)]);
    one_clear_line(&run, &["nothere: no such file or folder"]);

    let toml = dir.path().join("scene.toml");
    std::fs::write(&toml, format!("task = \"stereo\"\nleft = \"{}\"\n", s(&l))).expect("write");
    let run = sdc(["eval", "--scene", &s(&toml)]);
    one_clear_line(&run, &["scene.toml", "missing key `right` (or `second`)"]);

    // A 1x1 pair: the image is too small, named; not a flag the user never passed.
    let tiny_dir = dir.path().join("tiny");
    std::fs::create_dir_all(&tiny_dir).expect("mkdir");
    let (tl, tr) = pair(&tiny_dir, 1, 1);
    let run = sdc(["eval", "--left", &s(&tl), "--right", &s(&tr)]);
    one_clear_line(&run, &["l.png: image 1x1 is too small to match"]);
    assert!(!run.stderr.contains("max_disp"), "{}", run.stderr);
}

#[test]
fn options_that_do_not_apply_or_cannot_work_are_refused_before_computing() {
    let dir = tempfile::tempdir().expect("temp dir");
    let (l, r) = pair(dir.path(), 48, 32);
    let base = |extra: &[&str]| {
        let mut a = vec![
            "eval".to_string(),
            "--left".into(),
            s(&l),
            "--right".into(),
            s(&r),
        ];
        a.extend(extra.iter().map(|x| x.to_string()));
        sdc(a)
    };
    let run = base(&["--weights", "assets/weights/tiny"]);
    one_clear_line(&run, &["`census` takes no weights"]);
    let run = base(&["--task", "flow", "--matcher", "cpm", "--epic-k", "0"]);
    one_clear_line(&run, &["--epic-k must be at least 1"]);
    let run = base(&["--task", "flow", "--matcher", "cpm", "--cpm-check=-1"]);
    one_clear_line(&run, &["--cpm-check -1"]);

    // An existing output is refused naming the flag, and the folder is checked first.
    let out = dir.path().join("out");
    let first = base(&["--out", &s(&out), "--json"]);
    assert!(first.ok, "{}", first.stderr);
    let report = std::fs::read(out.join("report.json")).expect("report");
    let again = base(&["--out", &s(&out), "--max-disp", "9"]);
    one_clear_line(&again, &["disparity.pfm", "pass --overwrite to replace it"]);
    assert_eq!(
        std::fs::read(out.join("report.json")).expect("report"),
        report
    );
    // No staging folder is left behind.
    let leftovers: Vec<_> = std::fs::read_dir(&out)
        .expect("out")
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with(".sdc-partial"))
        .collect();
    assert!(leftovers.is_empty());
}

#[test]
fn weights_are_checked_by_architecture_not_by_name() {
    let dir = tempfile::tempdir().expect("temp dir");
    let (l, r) = pair(dir.path(), 48, 32);
    // Tiny's weights with a config renamed `sdc`.
    let w = dir.path().join("fake_sdc");
    std::fs::create_dir_all(&w).expect("mkdir");
    std::fs::copy(
        sdc_tests::root().join("assets/weights/tiny/model.bpk"),
        w.join("model.bpk"),
    )
    .expect("copy weights");
    let cfg = std::fs::read_to_string(sdc_tests::root().join("assets/weights/tiny/config.json"))
        .expect("config");
    let mut v: serde_json::Value = serde_json::from_str(&cfg).expect("json");
    v["name"] = serde_json::Value::String("sdc".into());
    std::fs::write(w.join("config.json"), v.to_string()).expect("write");
    let run = sdc([
        "eval",
        "--left",
        &s(&l),
        "--right",
        &s(&r),
        "--descriptor",
        "sdc",
        "--weights",
        &s(&w),
    ]);
    one_clear_line(&run, &["is named `sdc` but is not its architecture"]);
    assert!(
        run.stderr.contains("shared"),
        "names what differs: {}",
        run.stderr
    );
}

#[test]
fn a_broken_scene_in_a_batch_is_reported_and_the_rest_still_runs() {
    let dir = tempfile::tempdir().expect("temp dir");
    let data = dir.path().join("data");
    let good = data.join("good");
    let bad = data.join("bad");
    for d in [&good, &bad] {
        std::fs::create_dir_all(d).expect("mkdir");
    }
    let (gl, gr) = pair(&good, 48, 32);
    let gt = Image::filled(48, 32, 1, 3.0f32).expect("size");
    let gt_bytes =
        sdc_engine::io::pfm::encode_pfm(&gt, sdc_engine::io::pfm::Endian::Little).expect("pfm");
    std::fs::write(
        good.join("scene.toml"),
        format!(
            "task = \"stereo\"\nleft = \"{}\"\nright = \"{}\"\ngt = \"gt.pfm\"\n",
            s(&gl),
            s(&gr)
        ),
    )
    .expect("write");
    std::fs::write(good.join("gt.pfm"), &gt_bytes).expect("write");
    // The broken one: its right image is missing.
    std::fs::write(
        bad.join("scene.toml"),
        format!(
            "task = \"stereo\"\nleft = \"{}\"\nright = \"missing.png\"\ngt = \"gt.pfm\"\n",
            s(&gl)
        ),
    )
    .expect("write");
    std::fs::write(bad.join("gt.pfm"), &gt_bytes).expect("write");
    let run = sdc(["eval", "--data", &s(&data), "--json"]);
    assert!(!run.ok, "some scene failed: exit non-zero");
    let v: serde_json::Value = serde_json::from_str(run.stdout.trim()).expect("one JSON array");
    let rows = v.as_array().expect("array");
    assert!(
        rows.iter()
            .any(|r| r["scene"] == "good" && r["bad3"].is_number()),
        "{v}"
    );
    assert!(
        rows.iter().any(|r| r["scene"] == "bad"
            && r["error"]
                .as_str()
                .is_some_and(|e| e.contains("missing.png"))),
        "{v}"
    );
    assert!(run.stderr.contains("1 scene(s)"), "{}", run.stderr);
}

#[test]
fn headless_refuses_a_recording_it_cannot_write_and_takes_gt_scale() {
    let dir = tempfile::tempdir().expect("temp dir");
    let rr = dir.path().join("rrdir");
    std::fs::create_dir_all(&rr).expect("mkdir");
    let run = sdc([
        "--headless",
        "--out",
        &s(&dir.path().join("out")),
        "--rerun-save",
        &s(&rr),
        "--overwrite",
    ]);
    one_clear_line(&run, &["rrdir: is a folder"]);
    let run = sdc(["--help"]);
    assert!(run.stdout.contains("--gt-scale"), "{}", run.stdout);
}

#[test]
fn pixel_takes_x_comma_y() {
    use sdc_app::args::parse_pixel;
    assert_eq!(parse_pixel("120,80"), Ok((120, 80)));
    assert_eq!(parse_pixel("120 80"), Ok((120, 80)));
    assert!(parse_pixel("120").is_err());
    assert!(parse_pixel("a,b").is_err());
    assert!(parse_pixel("1,2,3").is_err());
}

#[test]
fn one_matcher_registry_for_eval_and_the_explorer() {
    let dir = tempfile::tempdir().expect("temp dir");
    // `flowfields` is an alias of ffpp in `sdc eval`; the explorer takes it too.
    let run = sdc([
        "--headless",
        "--out",
        &s(&dir.path().join("out")),
        "--descriptors",
        "census",
        "--matchers",
        "wta,flowfields",
        "--views",
        "images",
    ]);
    assert!(run.ok, "{}", run.stderr);
    let run = sdc([
        "--headless",
        "--out",
        &s(&dir.path().join("o2")),
        "--matchers",
        "nope",
    ]);
    one_clear_line(
        &run,
        &["unknown matcher `nope` (stereo: wta, sgm, elas; flow: cpm, ffpp)"],
    );
}

#[test]
fn no_display_and_no_session_are_said_plainly_or_not_at_all() {
    use std::process::Command;
    let dir = tempfile::tempdir().expect("temp dir");
    // The window without a display: one line that says what to do, no internal paths.
    let out = Command::new(sdc_tests::sdc_bin())
        .env_remove("DISPLAY")
        .env_remove("WAYLAND_DISPLAY")
        .env_remove("WAYLAND_SOCKET")
        .output()
        .expect("runs");
    let run = sdc_tests::Run::from(out);
    one_clear_line(&run, &["no display", "--headless --out DIR"]);
    assert!(!run.stderr.contains(".cargo"), "{}", run.stderr);
    // Headless without a session: no XDG_RUNTIME_DIR noise, and a pixel outside the image is
    // a warning naming it.
    let out = Command::new(sdc_tests::sdc_bin())
        .env_remove("XDG_RUNTIME_DIR")
        .args([
            "--headless",
            "--out",
            &s(&dir.path().join("out")),
            "--descriptors",
            "census",
            "--matchers",
            "wta",
            "--views",
            "images",
            "--pixel",
            "5000,10",
        ])
        .output()
        .expect("runs");
    let run = sdc_tests::Run::from(out);
    assert!(run.ok, "{}", run.stderr);
    assert!(!run.stderr.contains("XDG_RUNTIME_DIR"), "{}", run.stderr);
    assert!(
        run.stderr
            .contains("--pixel 5000,10 is outside the 450x375 image; using its centre"),
        "{}",
        run.stderr
    );
}
