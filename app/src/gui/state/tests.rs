//! Unit tests of the explorer state (no frame is drawn).

use super::*;

/// Polls until no job runs (the state alone: no frame is drawn).
fn settle(s: &mut State) {
    let t0 = std::time::Instant::now();
    loop {
        s.poll();
        if !s.busy() {
            break;
        }
        assert!(
            t0.elapsed() < std::time::Duration::from_secs(120),
            "jobs did not finish"
        );
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
}

/// The state on the embedded sample with census and `matchers` ticked, once it has loaded.
fn census_state(matchers: &[&str]) -> State {
    let config = AppConfig {
        descriptors: vec!["census".into()],
        matchers: matchers.iter().map(|m| m.to_string()).collect(),
        ..AppConfig::default()
    };
    let mut s = State::new(config, Arc::new(|| {}));
    settle(&mut s);
    s
}

#[test]
fn requests_flow_through_jobs_into_results_without_a_frame() {
    let mut s = census_state(&["wta", "cpm"]);
    assert!(s.scene().is_some(), "the sample loads: {:?}", s.errors());
    assert!(s.described().is_empty(), "nothing before it is asked");
    s.apply(Command::Compute);
    settle(&mut s);
    assert!(s.errors().is_empty(), "{:?}", s.errors());
    assert!(s.described().contains_key("census"));
    let keys: Vec<&MatchKey> = s.matched().keys().collect();
    // The flow matcher ticked at start is not run on the stereo sample.
    assert_eq!(keys, vec![&("census".to_string(), "wta".to_string())]);
    // Asking again computes nothing new (results are cached).
    s.apply(Command::Compute);
    assert!(!s.busy(), "cached results start no job");
    // New weights for a descriptor drop its results (and bump the revision the views'
    // caches key on); the same text again changes nothing.
    let r = s.revision();
    s.apply(Command::SetWeights("census".into(), "x".into()));
    assert!(s.described().is_empty() && s.matched().is_empty());
    assert!(s.revision() > r);
    let r = s.revision();
    s.apply(Command::SetWeights("census".into(), "x".into()));
    assert_eq!(s.revision(), r);
    // A ticked descriptor cancelled while computing is no longer wanted.
    s.apply(Command::SetWeights("census".into(), String::new()));
    s.apply(Command::Compute);
    s.poll();
    assert!(!s.jobs().is_empty(), "census is being computed");
    s.apply(Command::CancelDescribe("census".into()));
    settle(&mut s);
    assert!(s.described().is_empty(), "cancelled");
    // A scene that does not load is an error naming the file, and no scene.
    s.apply(Command::Load(SceneSource::Files {
        first: "nothere_left.png".into(),
        second: "nothere_right.png".into(),
        gt: None,
        gt_scale: None,
    }));
    settle(&mut s);
    assert!(s.scene().is_none());
    assert!(
        s.errors().iter().any(|e| e.contains("nothere_left.png")),
        "{:?}",
        s.errors()
    );
    s.apply(Command::DismissErrors);
    assert!(s.errors().is_empty());
}

/// Feature files of the pair are one more descriptor: read, matched, in the curves; a
/// built-in name is refused; loading another scene drops them.
#[test]
fn feature_files_are_a_descriptor_of_their_pair_only() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let sample = crate::sample::sample_scene().expect("sample");
    let census = sdc_engine::descriptor::Census::default();
    let paths = ["left", "right"].map(|n| tmp.path().join(format!("{n}.mine.npy")));
    for (img, p) in [&sample.first, &sample.second].into_iter().zip(&paths) {
        let map = sdc_engine::descriptor::Descriptor::describe(&census, img).expect("census");
        sdc_engine::descriptor::write_feature_map(p, &map, false, false).expect("write");
    }
    let files = FeatureFiles::new(paths[0].clone(), paths[1].clone(), None);
    assert_eq!(files.name, "left.mine");
    let config = AppConfig {
        descriptors: vec!["census".into()],
        matchers: vec!["wta".into()],
        features: vec![files.clone()],
        ..AppConfig::default()
    };
    let mut s = State::new(config, Arc::new(|| {}));
    settle(&mut s);
    assert!(s.is_descriptor_selected("left.mine"));
    s.apply(Command::Compute);
    s.apply(Command::ComputeCurves);
    settle(&mut s);
    assert!(s.errors().is_empty(), "{:?}", s.errors());
    assert!(s.described()["left.mine"].from_files);
    let bad = |d: &str| {
        s.matched()[&(d.to_string(), "wta".to_string())]
            .regions
            .all
            .map(|m| m.bad_all)
    };
    assert!(bad("census").is_some());
    assert_eq!(bad("census"), bad("left.mine"));
    let curves = s.curves().expect("curves");
    assert_eq!(curves.len(), 2);
    assert_eq!(curves[0].1.auc, curves[1].1.auc);
    // A built-in name would mix results up.
    let clash = FeatureFiles {
        name: "sift".into(),
        ..files.clone()
    };
    s.apply(Command::AddFeatures(clash));
    assert!(
        s.errors().iter().any(|e| e.contains("built-in")),
        "{:?}",
        s.errors()
    );
    assert!(!s.feature_files().contains_key("sift"));
    s.apply(Command::Load(SceneSource::Sample));
    settle(&mut s);
    assert!(s.feature_files().is_empty());
    assert!(!s.is_descriptor_selected("left.mine"));
}

#[test]
fn matcher_settings_drop_only_the_results_they_change_and_bad_ones_are_refused() {
    let mut s = census_state(&["wta", "sgm"]);
    s.apply(Command::Compute);
    settle(&mut s);
    assert!(s.errors().is_empty(), "{:?}", s.errors());
    let key = |m: &str| ("census".to_string(), m.to_string());
    let bad3 = |s: &State| {
        s.matched()[&key("sgm")]
            .regions
            .all
            .as_ref()
            .map(|a| a.bad_all)
    };
    let before = bad3(&s);
    assert_eq!(s.matched().len(), 2);
    let changed = MatcherSettings {
        sgm_p1: Some(40),
        sgm_p2: Some(400),
        ..MatcherSettings::default()
    };
    s.apply(Command::SetMatcherSettings(changed));
    assert_eq!(s.matcher_settings(), changed);
    // SGM's result is dropped, WTA's (no settings) kept.
    assert!(!s.matched().contains_key(&key("sgm")));
    assert!(s.matched().contains_key(&key("wta")));
    s.apply(Command::Compute);
    settle(&mut s);
    let after = bad3(&s);
    assert!(
        after.is_some() && after != before,
        "{before:?} vs {after:?}"
    );
    // P1 above P2 is refused with an error; the settings stay.
    s.apply(Command::SetMatcherSettings(MatcherSettings {
        sgm_p1: Some(500),
        sgm_p2: Some(100),
        ..MatcherSettings::default()
    }));
    assert_eq!(s.matcher_settings(), changed);
    assert!(
        s.errors().iter().any(|e| e.contains("P1 500 and P2 100")),
        "{:?}",
        s.errors()
    );
}
