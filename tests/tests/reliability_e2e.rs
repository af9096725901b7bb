//! Regression tests for faults an adversarial probe found (generated inputs): inputs that used
//! to give silently wrong results or hang must give the right result or a clear error.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use sdc_engine::io::image_io::encode_png_u8;
use sdc_engine::io::pfm::{encode_pfm, Endian};
use sdc_engine::Image;
use sdc_tests::{json, sdc, sdc_bin};

/// A textured gray pair (the second shifted by 4 px) and a PFM disparity of `gt_value`
/// everywhere (`inf`: no ground truth), written into `dir`; returns (left, right, gt).
fn pair(dir: &Path, gt_value: f32) -> (PathBuf, PathBuf, PathBuf) {
    let (w, h) = (96, 64);
    let tex = |x: usize, y: usize| (((x * 37 + y * 91) ^ (x * y)) % 251) as u8;
    let left = Image::from_fn(w, h, 1, |x, y, _| tex(x, y)).expect("size");
    let right = Image::from_fn(w, h, 1, |x, y, _| tex(x + 4, y)).expect("size");
    let gt = Image::filled(w, h, 1, gt_value).expect("size");
    let paths = (dir.join("l.png"), dir.join("r.png"), dir.join("gt.pfm"));
    std::fs::write(&paths.0, encode_png_u8(&left).expect("png")).expect("write");
    std::fs::write(&paths.1, encode_png_u8(&right).expect("png")).expect("write");
    std::fs::write(&paths.2, encode_pfm(&gt, Endian::Little).expect("pfm")).expect("write");
    paths
}

fn s(p: &Path) -> String {
    p.display().to_string()
}

/// `sdc eval` on an explicit pair with GT, plus `extra` arguments, with `--json`.
fn eval_pair(l: &Path, r: &Path, gt: &Path, extra: &[&str]) -> sdc_tests::Run {
    let mut a = vec![
        "eval".to_string(),
        "--left".into(),
        s(l),
        "--right".into(),
        s(r),
        "--gt".into(),
        s(gt),
    ];
    a.extend(extra.iter().map(|x| x.to_string()));
    a.push("--json".into());
    sdc(a)
}

#[test]
fn triplets_without_a_valid_triplet_is_an_error_not_a_metric() {
    let dir = tempfile::tempdir().expect("temp dir");
    let (l, r, gt) = pair(dir.path(), f32::INFINITY);
    let run = sdc([
        "triplets",
        "--left",
        &s(&l),
        "--right",
        &s(&r),
        "--gt",
        &s(&gt),
        "--descriptors",
        "census",
        "--json",
    ]);
    assert!(!run.ok, "must fail: {}", run.stdout);
    assert!(
        run.stdout.trim().is_empty(),
        "no metrics printed: {}",
        run.stdout
    );
    assert!(run.stderr.contains("no valid triplet"), "{}", run.stderr);
    assert_eq!(run.stderr.trim().lines().count(), 1, "{}", run.stderr);
}

#[test]
fn train_without_a_valid_gt_pixel_stops_with_an_error() {
    let dir = tempfile::tempdir().expect("temp dir");
    let data = dir.path().join("data");
    let scene = data.join("allinf");
    std::fs::create_dir_all(&scene).expect("mkdir");
    pair(&scene, f32::INFINITY);
    std::fs::write(
        scene.join("scene.toml"),
        "task = \"stereo\"\nfirst = \"l.png\"\nsecond = \"r.png\"\ngt = \"gt.pfm\"\n",
    )
    .expect("toml");
    // Run with a deadline: this used to spin forever at 100 % CPU.
    let args: Vec<String> = [
        "train",
        "--preset",
        "tiny",
        "--data",
        &s(&data),
        "--steps",
        "2",
        "--out",
        &s(&dir.path().join("out")),
    ]
    .map(String::from)
    .to_vec();
    let (ok, _, stderr) = sdc_within(&args, 120);
    assert!(!ok);
    assert!(
        stderr.contains("no training triplet") && stderr.contains("allinf"),
        "{stderr}"
    );
}

#[test]
fn pfm_with_windows_line_ends_reads_right_and_trailing_bytes_are_refused() {
    let dir = tempfile::tempdir().expect("temp dir");
    let (l, r, gt) = pair(dir.path(), 4.0);
    let eval = |gt: &Path| eval_pair(&l, &r, gt, &[]);
    let want = json(&eval(&gt));
    // The same PFM with `\r\n` line ends in its header.
    let bytes = std::fs::read(&gt).expect("read");
    let data_len = 96 * 64 * 4;
    let (head, data) = bytes.split_at(bytes.len() - data_len);
    let mut crlf: Vec<u8> = Vec::new();
    for &b in head {
        if b == b'\n' {
            crlf.push(b'\r');
        }
        crlf.push(b);
    }
    crlf.extend_from_slice(data);
    let gt_crlf = dir.path().join("gt_crlf.pfm");
    std::fs::write(&gt_crlf, &crlf).expect("write");
    let got = json(&eval(&gt_crlf));
    for key in ["epe", "bad3", "bad3_all", "density"] {
        assert_eq!(got[key], want[key], "{key}");
    }
    // One byte more than the header announces: an error naming the file, no metrics.
    let mut long = bytes.clone();
    long.push(0);
    let gt_long = dir.path().join("gt_long.pfm");
    std::fs::write(&gt_long, &long).expect("write");
    let run = eval(&gt_long);
    assert!(!run.ok);
    assert!(
        run.stderr.contains("gt_long.pfm") && run.stderr.contains("trailing data"),
        "{}",
        run.stderr
    );
}

#[test]
fn impossible_gt_disparities_are_no_ground_truth_and_keep_the_default_range() {
    let dir = tempfile::tempdir().expect("temp dir");
    let (l, r, gt) = pair(dir.path(), 4.0);
    // One pixel at 1e20, one negative, one at the image width: none is a disparity a pixel of
    // a 96-px-wide image can have.
    let mut g = Image::filled(96, 64, 1, 4.0f32).expect("size");
    for (i, v) in [(5usize, 1e20f32), (6, -2.0), (7, 96.0)] {
        g.as_mut_slice()[i] = v;
    }
    let odd = dir.path().join("gt_odd.pfm");
    std::fs::write(&odd, encode_pfm(&g, Endian::Little).expect("pfm")).expect("write");
    let eval = |gt: &Path| json(&eval_pair(&l, &r, gt, &[]));
    let (clean, got) = (eval(&gt), eval(&odd));
    // GT max 4: the range holds 16 disparities, not wrapped around to 1.
    assert_eq!(got["max_disp"], 15, "{got}");
    assert_eq!(got["max_disp"], clean["max_disp"]);
    let n = |v: &serde_json::Value| v["evaluated_pixels"].as_u64().expect("count");
    assert_eq!(
        n(&got) + 3,
        n(&clean),
        "the three impossible values are not evaluated"
    );
}

#[test]
fn truncated_jpeg_input_is_an_error_naming_the_file() {
    let dir = tempfile::tempdir().expect("temp dir");
    let (w, h) = (96u32, 64u32);
    let rgb: Vec<u8> = (0..w * h * 3).map(|i| ((i * 37) % 251) as u8).collect();
    let img = Image::from_vec(w as usize, h as usize, 3, rgb).expect("size");
    // A complete PNG left image and the right one as a JPEG cut at half its length.
    let left = dir.path().join("l.png");
    std::fs::write(&left, encode_png_u8(&img).expect("png")).expect("write");
    let jpeg = sdc_engine::io::image_io::encode_jpeg_u8(&img, 90).expect("jpeg");
    let right = dir.path().join("r_cut.jpg");
    std::fs::write(&right, &jpeg[..jpeg.len() / 2]).expect("write");
    let run = sdc(["eval", "--left", &s(&left), "--right", &s(&right), "--json"]);
    assert!(!run.ok, "{}", run.stdout);
    assert!(
        run.stderr.contains("r_cut.jpg") && run.stderr.contains("truncated"),
        "{}",
        run.stderr
    );
}

#[test]
fn a_gt_scale_the_file_does_not_use_is_an_error() {
    let dir = tempfile::tempdir().expect("temp dir");
    let (l, r, gt) = pair(dir.path(), 4.0);
    // A 16-bit KITTI disparity PNG (value / 256) and a PFM both carry their own scale.
    let kitti = dir.path().join("disp_kitti.png");
    let d = Image::filled(96, 64, 1, 4u16 * 256).expect("size");
    std::fs::write(
        &kitti,
        sdc_engine::io::image_io::encode_png_u16(&d).expect("png16"),
    )
    .expect("write");
    for file in [&kitti, &gt] {
        let run = eval_pair(&l, &r, file, &["--gt-scale", "4"]);
        let name = file
            .file_name()
            .expect("name")
            .to_string_lossy()
            .into_owned();
        assert!(!run.ok, "{name}: {}", run.stdout);
        assert!(
            run.stderr.contains(&name) && run.stderr.contains("scale"),
            "{}",
            run.stderr
        );
        // Without the flag the same file evaluates.
        let ok = eval_pair(&l, &r, file, &[]);
        assert!(ok.ok, "{}", ok.stderr);
    }
}

#[test]
fn every_matcher_refuses_a_range_beyond_the_image_alike() {
    let dir = tempfile::tempdir().expect("temp dir");
    let (l, r, gt) = pair(dir.path(), 4.0);
    for matcher in ["wta", "sgm", "elas"] {
        let run = eval_pair(&l, &r, &gt, &["--matcher", matcher, "--max-disp", "100000"]);
        assert!(
            !run.ok,
            "{matcher} accepted --max-disp 100000: {}",
            run.stdout
        );
        assert!(
            run.stderr.contains("must be below the image width 96"),
            "{}",
            run.stderr
        );
    }
    // In range, ELAS reports the range it was given.
    let v = json(&eval_pair(
        &l,
        &r,
        &gt,
        &["--matcher", "elas", "--max-disp", "40"],
    ));
    assert_eq!(v["max_disp"], 40);
}

#[test]
fn descriptors_over_the_memory_budget_are_refused_before_allocating() {
    let dir = tempfile::tempdir().expect("temp dir");
    // 2000x1500: tiny, sift and daisy need 1.5-2.9 GB, census 72 MB; the budget is 1 GB (the
    // probe's case was 8000x6000 on a 24 GB machine: an abort allocating 23 GB).
    let (w, h) = (2000, 1500);
    let tex = |x: usize, y: usize| (((x * 37 + y * 91) ^ (x * y)) % 251) as u8;
    let img = Image::from_fn(w, h, 1, |x, y, _| tex(x, y)).expect("size");
    let l = dir.path().join("big.png");
    std::fs::write(&l, encode_png_u8(&img).expect("png")).expect("write");
    let eval = |d: &str| {
        sdc([
            "eval",
            "--left",
            &s(&l),
            "--right",
            &s(&l),
            "--descriptor",
            d,
            "--max-disp",
            "8",
            "--memory-budget",
            "1G",
            "--json",
        ])
    };
    for d in ["tiny", "sift", "daisy"] {
        let run = eval(d);
        assert!(!run.ok, "{d} must be refused: {}", run.stdout);
        let e = run.stderr.trim();
        assert_eq!(e.lines().count(), 1, "{e}");
        assert!(
            e.contains(&format!("describing a 2000x1500 image with {d} needs")),
            "{e}"
        );
        assert!(e.contains("over the memory budget of 1024 MB with "), "{e}");
        assert!(e.contains("downscale to "), "{e}");
    }
    // Within the budget the same run works.
    let run = eval("census");
    assert!(run.ok, "{}", run.stderr);
}

#[test]
fn bench_sizes_are_checked_against_the_budget() {
    for cmd in ["descriptor", "matcher"] {
        let run = sdc([
            "bench", cmd, "--width", "100000", "--height", "100000", "--repeat", "1",
        ]);
        assert!(!run.ok, "bench {cmd} must be refused");
        let e = run.stderr.trim();
        assert_eq!(e.lines().count(), 1, "{e}");
        assert!(e.contains("a 100000x100000"), "{e}");
        assert!(e.contains("over the memory budget"), "{e}");
    }
}

#[test]
fn sgm_over_the_budget_says_what_would_fit_and_that_range_works() {
    let dir = tempfile::tempdir().expect("temp dir");
    // 600x200 at 501 disparities: the lowest-memory plan needs ~38 MB besides the process's
    // own ~15 MB, over a 40 MB budget.
    let (w, h) = (600, 200);
    let tex = |x: usize, y: usize| (((x * 37 + y * 91) ^ (x * y)) % 251) as u8;
    let left = Image::from_fn(w, h, 1, |x, y, _| tex(x, y)).expect("size");
    let right = Image::from_fn(w, h, 1, |x, y, _| tex(x + 4, y)).expect("size");
    let (l, r) = (dir.path().join("l.png"), dir.path().join("r.png"));
    std::fs::write(&l, encode_png_u8(&left).expect("png")).expect("write");
    std::fs::write(&r, encode_png_u8(&right).expect("png")).expect("write");
    let eval = |max_disp: &str| {
        sdc([
            "eval",
            "--left",
            &s(&l),
            "--right",
            &s(&r),
            "--matcher",
            "sgm",
            "--max-disp",
            max_disp,
            "--memory-budget",
            "40M",
            "--json",
        ])
    };
    let run = eval("500");
    assert!(!run.ok, "{}", run.stdout);
    let e = run.stderr.trim();
    assert_eq!(e.lines().count(), 1, "{e}");
    assert!(e.contains("SGM of 600x200 at 501 disparities"), "{e}");
    assert!(e.contains("over the memory budget of 40 MB with "), "{e}");
    let fits: String = e
        .split("--max-disp ")
        .nth(1)
        .expect("a --max-disp suggestion")
        .chars()
        .take_while(char::is_ascii_digit)
        .collect();
    // The suggestion is exact for the memory in use when it was made (the engine's unit test
    // checks that one more disparity does not fit); a second process holds about as much, so
    // run a little below it.
    let fits: usize = fits.parse().expect("a number");
    let below = (fits * 95 / 100).to_string();
    let v = json(&eval(&below));
    assert_eq!(v["max_disp"].as_u64(), below.parse().ok());
}

/// Runs `sdc` with a deadline (a hang is a failure, not a stuck test run).
fn sdc_within(args: &[String], secs: u64) -> (bool, String, String) {
    let mut child = std::process::Command::new(sdc_bin())
        .args(args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawn sdc");
    let start = Instant::now();
    let status = loop {
        if let Some(st) = child.try_wait().expect("wait") {
            break st;
        }
        if start.elapsed() > Duration::from_secs(secs) {
            let _ = child.kill();
            panic!("sdc {args:?} did not stop within {secs} s");
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let out = child.wait_with_output().expect("output");
    (
        status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Tiny's shipped-architecture weights as `.safetensors` in `dir/name`, its float values
/// (the data after the header) handed to `edit` first.
fn tiny_weights_edited(dir: &Path, name: &str, edit: impl FnOnce(&mut [u8])) -> PathBuf {
    let config = sdc_engine::nn::SdcNetConfig::tiny();
    let device = sdc_engine::nn::default_device();
    let net = sdc_engine::nn::random_weights(&config, 3, &device).expect("init");
    let mut bytes = sdc_engine::nn::weights::safetensors_bytes(&net, &config).expect("bytes");
    let mut n = [0u8; 8];
    n.copy_from_slice(&bytes[..8]);
    let data = 8 + u64::from_le_bytes(n) as usize;
    edit(&mut bytes[data..]);
    let path = dir.join(name);
    std::fs::write(&path, bytes).expect("write");
    path
}

/// Tiny's weights with one value (in the middle of the data: inside some tensor) replaced.
fn tiny_weights_with(dir: &Path, value: f32) -> PathBuf {
    tiny_weights_edited(dir, "bad.safetensors", |data| {
        let at = data.len() / 8 * 4;
        data[at..at + 4].copy_from_slice(&value.to_le_bytes());
    })
}

#[test]
fn non_finite_weights_are_refused_at_load_naming_the_tensor_and_nothing_hangs() {
    // A NaN or infinite weight made every distance NaN: `sdc triplets` then spun forever in
    // the ROC's tie loop, and `eval` exited 0 with density 0 %.
    let dir = tempfile::tempdir().expect("temp dir");
    let (l, r, gt) = pair(dir.path(), 4.0);
    for value in [f32::NAN, f32::INFINITY] {
        let w = tiny_weights_with(dir.path(), value);
        for cmd in ["triplets", "eval"] {
            let mut a: Vec<String> = [cmd, "--left", &s(&l), "--right", &s(&r), "--gt", &s(&gt)]
                .map(String::from)
                .to_vec();
            let flag = if cmd == "triplets" {
                "--descriptors"
            } else {
                "--descriptor"
            };
            a.extend([flag, "tiny", "--weights", &s(&w)].map(String::from));
            let (ok, _, stderr) = sdc_within(&a, 120);
            assert!(!ok, "{cmd} with a {value} weight succeeded");
            assert!(
                stderr.contains("bad.safetensors")
                    && stderr.contains("tensor blocks.")
                    && stderr.contains("finite"),
                "{cmd}: {stderr}"
            );
        }
    }
}

/// A training folder with one textured stereo scene (GT 4 px everywhere).
fn train_data(dir: &Path) -> PathBuf {
    let data = dir.join("data");
    let scene = data.join("shift4");
    std::fs::create_dir_all(&scene).expect("mkdir");
    pair(&scene, 4.0);
    std::fs::write(
        scene.join("scene.toml"),
        "task = \"stereo\"\nfirst = \"l.png\"\nsecond = \"r.png\"\ngt = \"gt.pfm\"\n",
    )
    .expect("toml");
    data
}

/// `sdc train` of Tiny on `data` into `out` for `steps` steps, validating every step, batch 8,
/// plus `extra`.
fn tiny_train_args(data: &Path, out: &Path, steps: &str, extra: &[&str]) -> Vec<String> {
    let mut a: Vec<String> = [
        "train",
        "--preset",
        "tiny",
        "--data",
        &s(data),
        "--steps",
        steps,
        "--val-every",
        "1",
        "--batch",
        "8",
        "--out",
        &s(out),
    ]
    .map(String::from)
    .to_vec();
    a.extend(extra.iter().map(|x| x.to_string()));
    a
}

#[test]
fn a_diverging_run_stops_with_an_error_and_keeps_the_last_finite_checkpoint() {
    let dir = tempfile::tempdir().expect("temp dir");
    let data = train_data(dir.path());
    let out = dir.path().join("out");
    let a: Vec<String> = [
        "train",
        "--preset",
        "tiny",
        "--data",
        &s(&data),
        "--steps",
        "6",
        "--val-every",
        "1",
        "--batch",
        "8",
        "--lr",
        "1e30",
        "--out",
        &s(&out),
    ]
    .map(String::from)
    .to_vec();
    let (ok, _, stderr) = sdc_within(&a, 300);
    assert!(!ok, "a run at lr 1e30 succeeded: {stderr}");
    assert!(stderr.contains("diverged at step"), "{stderr}");
    // Whatever checkpoint is on disk loads (its weights are finite).
    let ckpt = out.join("checkpoint");
    if ckpt.join("model.bpk").is_file() {
        let config = sdc_engine::nn::SdcNetConfig::tiny();
        sdc_engine::nn::load_weights(&ckpt, Some(&config), &sdc_engine::nn::default_device())
            .expect("the last checkpoint is finite");
    }
    // No final weights were written for the diverged run.
    assert!(
        !out.join("model.bpk").is_file(),
        "weights of a diverged run"
    );
}

#[test]
fn dense_sampler_trains_and_resumes_only_with_its_own_crops() {
    let dir = tempfile::tempdir().expect("temp dir");
    let data = train_data(dir.path());
    let out = dir.path().join("out");
    let run_with = |steps: &str, crop: &str, resume: bool, extra: &[&str]| {
        let mut a: Vec<String> = [
            "train",
            "--preset",
            "tiny",
            "--data",
            &s(&data),
            "--steps",
            steps,
            "--val-every",
            "2",
            "--sampler",
            "dense",
            "--stereo-crop",
            crop,
            "--pairs-per-step",
            "1",
            "--out",
            &s(&out),
        ]
        .map(String::from)
        .to_vec();
        if resume {
            a.push("--resume".into());
        }
        a.extend(extra.iter().map(|e| e.to_string()));
        sdc_within(&a, 300)
    };
    let run = |steps: &str, crop: &str, resume: bool| run_with(steps, crop, resume, &[]);
    let (ok, _, stderr) = run("2", "48x16", false);
    assert!(ok, "{stderr}");
    assert!(out.join("model.bpk").is_file());
    // A crop narrower than the paper's far offsets says what it cuts them to.
    assert!(
        stderr.contains("note: stereo crops of 48x16 hold negatives up to 47 px"),
        "{stderr}"
    );
    // Each step's triplets are counted: one per usable reference pixel, far above a batch.
    let triplets: usize = stderr
        .lines()
        .filter_map(|l| l.split(", ").find(|p| p.ends_with(" triplets")))
        .filter_map(|p| p.trim_end_matches(" triplets").parse::<usize>().ok())
        .sum();
    assert!(
        triplets > 2 * 200,
        "{triplets} triplets in 2 steps: {stderr}"
    );
    // Another crop on resume is refused, naming the setting; the same one goes on.
    let (ok, _, stderr) = run("4", "40x16", true);
    assert!(!ok && stderr.contains("stereo_crop"), "{stderr}");
    let (ok, _, stderr) = run("4", "48x16", true);
    assert!(ok, "{stderr}");
    assert!(stderr.contains("resumed at step 2"), "{stderr}");
    // Hard negatives are a setting of the run like the crops: another K on resume is
    // refused by name, and they need the fast trainer.
    let (ok, _, stderr) = run_with("6", "48x16", true, &["--hard-negatives", "4"]);
    assert!(!ok && stderr.contains("hard_negatives"), "{stderr}");
    let (ok, _, stderr) = run_with(
        "6",
        "48x16",
        true,
        &["--backend", "burn", "--hard-negatives", "4"],
    );
    assert!(!ok && stderr.contains("fast trainer only"), "{stderr}");
    let (ok, _, stderr) = run_with("6", "48x16", true, &[]);
    assert!(ok, "{stderr}");
}

#[test]
fn folder_options_on_one_pair_and_empty_folders_are_errors() {
    let dir = tempfile::tempdir().expect("temp dir");
    let (l, r, gt) = pair(dir.path(), 4.0);
    // Options only a folder run reads were silently dropped (census + WTA ran instead).
    for extra in [
        &["--matchers", "sgm"][..],
        &["--descriptors", "sift"][..],
        &["--features-dir", "somewhere"][..],
    ] {
        let run = eval_pair(&l, &r, &gt, extra);
        assert!(!run.ok, "{extra:?} on one pair succeeded: {}", run.stdout);
        assert!(
            run.stderr.contains(extra[0]) && run.stderr.contains("--data"),
            "{extra:?}: {}",
            run.stderr
        );
    }
    // A stereo-only folder asked for flow: nothing to evaluate is an error, not `[]`.
    let data = train_data(dir.path());
    let run = sdc(["eval", "--data", &s(&data), "--task", "flow", "--json"]);
    assert!(!run.ok, "{}", run.stdout);
    assert!(run.stderr.contains("nothing to evaluate"), "{}", run.stderr);
}

#[test]
fn messages_name_the_real_problem() {
    let dir = tempfile::tempdir().expect("temp dir");
    let data = train_data(dir.path());
    // --out an existing file: not "pass --overwrite" (which then failed with "File exists").
    let file = dir.path().join("empty");
    std::fs::write(&file, "").expect("write");
    let run = sdc([
        "train",
        "--preset",
        "tiny",
        "--data",
        &s(&data),
        "--steps",
        "1",
        "--out",
        &s(&file),
        "--overwrite",
    ]);
    assert!(!run.ok);
    assert!(
        run.stderr.contains("is a file, not a folder"),
        "{}",
        run.stderr
    );
    // Scene flow on a stereo scene.toml: not "not a KITTI scene folder".
    let run = sdc([
        "eval",
        "--data",
        &s(&data.join("shift4")),
        "--task",
        "sceneflow",
    ]);
    assert!(!run.ok);
    assert!(
        run.stderr.contains("no scene-flow quadruplet") && !run.stderr.contains("not a KITTI"),
        "{}",
        run.stderr
    );
    // sdc average of files without config.json: its own flag, --preset.
    let config = sdc_engine::nn::SdcNetConfig::tiny();
    let net = sdc_engine::nn::random_weights(&config, 1, &sdc_engine::nn::default_device())
        .expect("init");
    let w = dir.path().join("w.safetensors");
    sdc_engine::nn::weights::save_safetensors(&w, &net, &config, false).expect("save");
    let run = sdc([
        "average",
        &s(&w),
        &s(&w),
        "--out",
        &s(&dir.path().join("avg")),
    ]);
    assert!(!run.ok);
    assert!(
        run.stderr.contains("--preset") && !run.stderr.contains("--descriptor"),
        "{}",
        run.stderr
    );
}

#[test]
fn an_overwrite_leaves_no_file_of_another_task_and_stale_partials_go() {
    let dir = tempfile::tempdir().expect("temp dir");
    let (l, r, gt) = pair(dir.path(), 4.0);
    let out = dir.path().join("out");
    // A run killed part-way left its staging folder (a pid no process has).
    let stale = out.join(".sdc-partial-4294967290");
    std::fs::create_dir_all(&stale).expect("mkdir");
    std::fs::write(stale.join("disparity.png"), "half").expect("write");
    let run = eval_pair(&l, &r, &gt, &["--out", &s(&out)]);
    assert!(run.ok, "{}", run.stderr);
    assert!(out.join("disparity.pfm").is_file());
    assert!(!stale.exists(), "the dead run's staging folder stayed");
    // The same folder overwritten by a flow run: no disparity file of the stereo run stays.
    let flow =
        Image::from_fn(96, 64, 2, |_, _, c| if c == 0 { -4.0f32 } else { 0.0 }).expect("size");
    let gt_flo = dir.path().join("gt.flo");
    sdc_engine::io::write_flo(&gt_flo, &flow, false).expect("flo");
    let run = eval_pair(&l, &r, &gt_flo, &["--out", &s(&out), "--overwrite"]);
    assert!(run.ok, "{}", run.stderr);
    assert!(out.join("flow_interpolated.flo").is_file());
    for old in ["disparity.pfm", "disparity.png"] {
        assert!(!out.join(old).exists(), "{old} of the stereo run stayed");
    }
}

#[test]
fn a_feature_file_over_the_memory_budget_is_refused_before_it_is_read() {
    // It used to load whole under the budget, and the error then blamed --max-disp.
    let dir = tempfile::tempdir().expect("temp dir");
    let (l, r, gt) = pair(dir.path(), 4.0);
    // 96 x 64 pixels of 2048 channels: 48 MB each.
    let map = Image::filled(96, 64, 2048, 0.5f32).expect("size");
    let (a, b) = (dir.path().join("a.npy"), dir.path().join("b.npy"));
    for p in [&a, &b] {
        sdc_engine::io::write_npy_f32(p, &map, false, false).expect("npy");
    }
    let run = eval_pair(
        &l,
        &r,
        &gt,
        &[
            "--features-left",
            &s(&a),
            "--features-right",
            &s(&b),
            "--memory-budget",
            "80M",
        ],
    );
    assert!(!run.ok, "{}", run.stdout);
    assert!(
        run.stderr.contains("a.npy") && run.stderr.contains("memory budget"),
        "{}",
        run.stderr
    );
    assert!(!run.stderr.contains("max_disp"), "{}", run.stderr);
}

#[test]
fn a_config_named_sdc_with_tiny_blocks_is_labelled_tiny() {
    let dir = tempfile::tempdir().expect("temp dir");
    let (l, r, gt) = pair(dir.path(), 4.0);
    let mut config = sdc_engine::nn::SdcNetConfig::tiny();
    config.name = "sdc".into();
    let net = sdc_engine::nn::random_weights(&config, 2, &sdc_engine::nn::default_device())
        .expect("init");
    let w = dir.path().join("w");
    sdc_engine::nn::save_weights(&w, &net, &config, false).expect("save");
    let run = eval_pair(&l, &r, &gt, &["--descriptor", "tiny", "--weights", &s(&w)]);
    assert!(run.ok, "{}", run.stderr);
    assert_eq!(json(&run)["descriptor"], "tiny");
    let (_, loaded) =
        sdc_engine::nn::load_weights(&w, None, &sdc_engine::nn::default_device()).expect("loads");
    assert_eq!(loaded.name, "tiny");
}

#[test]
fn a_resumed_run_that_cannot_write_names_the_path() {
    // Root ignores permission bits, so the unwritable places are made of directories where
    // the run writes files: the log it appends to, and the final weights.
    let dir = tempfile::tempdir().expect("temp dir");
    let data = train_data(dir.path());
    let out = dir.path().join("out");
    let run = |steps: &str, resume: bool| {
        let extra: &[&str] = if resume { &["--resume"] } else { &[] };
        sdc_within(&tiny_train_args(&data, &out, steps, extra), 300)
    };
    let (ok, _, stderr) = run("1", false);
    assert!(ok, "{stderr}");
    let log = out.join("log.csv");
    std::fs::remove_file(&log).expect("rm log");
    std::fs::create_dir(&log).expect("log as a folder");
    let (ok, _, stderr) = run("2", true);
    assert!(!ok, "{stderr}");
    assert!(stderr.contains(&s(&log)), "the log is not named: {stderr}");
    std::fs::remove_dir(&log).expect("rm dir");
    std::fs::write(
        &log,
        "step,learning_rate,loss,val_loss,val_accuracy,seconds\n",
    )
    .expect("log");
    let model = out.join("model.bpk");
    std::fs::remove_file(&model).expect("rm weights");
    std::fs::create_dir(&model).expect("weights as a folder");
    let (ok, _, stderr) = run("2", true);
    assert!(!ok, "{stderr}");
    assert!(
        stderr.contains(&s(&model)),
        "the weights are not named: {stderr}"
    );
    assert_eq!(
        stderr
            .trim()
            .lines()
            .filter(|l| l.starts_with("error"))
            .count(),
        1,
        "{stderr}"
    );
}

/// Tiny's weights as `.safetensors`, every value multiplied by `factor` (finite).
fn tiny_weights_scaled(dir: &Path, factor: f32) -> PathBuf {
    tiny_weights_edited(dir, "scaled.safetensors", |data| {
        for v in data.chunks_exact_mut(4) {
            let x = f32::from_le_bytes([v[0], v[1], v[2], v[3]]) * factor;
            v.copy_from_slice(&x.to_le_bytes());
        }
    })
}

#[test]
fn finite_weights_whose_features_overflow_are_an_error_in_every_command() {
    // Weights ×1e18 are finite (so they load) but overflow float32 inside the net: every
    // command that computes a map must refuse it rather than match NaN features.
    let dir = tempfile::tempdir().expect("temp dir");
    let (l, r, gt) = pair(dir.path(), 4.0);
    let w = tiny_weights_scaled(dir.path(), 1e18);
    for matcher in ["wta", "sgm", "elas"] {
        let run = eval_pair(
            &l,
            &r,
            &gt,
            &[
                "--descriptor",
                "tiny",
                "--weights",
                &s(&w),
                "--matcher",
                matcher,
            ],
        );
        assert!(!run.ok, "{matcher}: {}", run.stdout);
        assert!(
            run.stderr.contains("not finite"),
            "{matcher}: {}",
            run.stderr
        );
    }
    let run = sdc([
        "describe",
        "--descriptor",
        "tiny",
        "--weights",
        &s(&w),
        "--out",
        &s(&dir.path().join("d")),
        &s(&l),
    ]);
    assert!(
        !run.ok && run.stderr.contains("not finite"),
        "{}",
        run.stderr
    );
    assert!(
        !dir.path().join("d/l.tiny.npy").exists(),
        "a NaN map was written"
    );
    // The explorer reports it and finishes: curves of no described descriptor are not
    // pending (they were, and `--headless` waited for them until its timeout).
    let a: Vec<String> = [
        "--left",
        &s(&l),
        "--right",
        &s(&r),
        "--gt",
        &s(&gt),
        "--descriptors",
        "tiny",
        "--matchers",
        "wta",
        "--weights",
        &format!("tiny={}", s(&w)),
        "--headless",
        "--out",
        &s(&dir.path().join("h")),
        "--views",
        "features,matchers",
        "--timeout",
        "200",
    ]
    .map(String::from)
    .to_vec();
    let (_, _, stderr) = sdc_within(&a, 300);
    assert!(!stderr.contains("did not finish"), "{stderr}");
    assert!(
        stderr.contains("not finite") && !stderr.contains("tiny: tiny:"),
        "{stderr}"
    );
}

#[test]
fn a_step_whose_weights_overflow_stops_at_validation_and_validation_names_are_checked() {
    let dir = tempfile::tempdir().expect("temp dir");
    let data = train_data(dir.path());
    // A second scene, so that one can be held out.
    let other = data.join("shift4b");
    std::fs::create_dir_all(&other).expect("mkdir");
    pair(&other, 4.0);
    std::fs::copy(data.join("shift4/scene.toml"), other.join("scene.toml")).expect("toml");
    let train = |out: &str, extra: &[&str]| {
        sdc_within(
            &tiny_train_args(&data, &dir.path().join(out), "3", extra),
            300,
        )
    };
    // lr 1e20: step 1's loss is finite, its update is not usable.
    let (ok, _, stderr) = train("a", &["--lr", "1e20", "--validation", "shift4b"]);
    assert!(!ok, "{stderr}");
    assert!(stderr.contains("diverged at step 1"), "{stderr}");
    assert!(stderr.contains("validation loss NaN"), "{stderr}");
    // No progress line reports the overflowed validation as a number.
    assert!(!stderr.contains("step 1/3"), "{stderr}");
    // A validation name that is no scene is an error naming it.
    let (ok, _, stderr) = train("b", &["--validation", "shift5"]);
    assert!(!ok && stderr.contains("--validation shift5"), "{stderr}");
    // Every scene held out: said as such.
    let (ok, _, stderr) = train("c", &["--validation", "shift4,shift4b"]);
    assert!(
        !ok && stderr.contains("held out for validation"),
        "{stderr}"
    );
}

#[test]
fn nothing_to_evaluate_prints_no_json_list() {
    let dir = tempfile::tempdir().expect("temp dir");
    let data = train_data(dir.path());
    let run = sdc(["eval", "--data", &s(&data), "--task", "flow", "--json"]);
    assert!(
        !run.ok && run.stderr.contains("nothing to evaluate"),
        "{}",
        run.stderr
    );
    assert!(run.stdout.trim().is_empty(), "stdout: {}", run.stdout);
}
