//! The explorer's data and job flow: loading a scene, requesting descriptors / matchers /
//! curves, polling finished jobs and scheduling the next ones (and streaming them to Rerun).

use super::*;

impl ExplorerApp {
    pub(in crate::gui) fn pending_work(&self) -> bool {
        self.scene.is_some()
            && (self
                .want_described
                .iter()
                .any(|d| !self.described.contains_key(d) && !self.failed.contains(d))
                || self.want_matched.iter().any(|k| {
                    self.scene
                        .as_ref()
                        .is_some_and(|s| matchers_for(s.task).contains(&k.1.as_str()))
                        && !self.matched.contains_key(k)
                        && !self.failed.contains(&k.0)
                        && !self.failed.contains(&match_id(k))
                })
                || (self.want_curves && self.curves.is_none() && !self.failed.contains("curves")))
    }

    /// Starts loading `source`, dropping everything computed for the previous scene.
    pub fn load(&mut self, source: SceneSource) {
        for j in self.describing.values() {
            j.progress.cancel();
        }
        for j in self.matching.values() {
            j.progress.cancel();
        }
        self.describing.clear();
        self.matching.clear();
        self.described.clear();
        self.matched.clear();
        self.curves = None;
        self.curves_job = None;
        self.failed.clear();
        self.textures.clear();
        self.flow_costs.clear();
        self.diff = (None, None);
        self.diff_cache = None;
        self.xform = ViewXform::default();
        self.scene = None;
        self.source = source.clone();
        let wake = self.wake.clone();
        self.loading = Some(Job::spawn(
            format!("loading {}", source.short_label()),
            move || wake(),
            move |_| compute::load(&source),
        ));
    }

    pub(in crate::gui) fn options_for(&self, name: &str) -> DescriptorOptions {
        let weights = self
            .weights_text
            .get(name)
            .map(|s| s.trim())
            .filter(|s| !s.is_empty())
            .map(PathBuf::from);
        DescriptorOptions {
            weights,
            ..DescriptorOptions::default()
        }
    }

    /// Asks for every ticked descriptor and every ticked descriptor × matcher that applies to
    /// the scene's task (a stereo matcher ticked for a stereo scene stays ticked, unused, on a
    /// flow scene).
    pub fn request_compute(&mut self) {
        self.failed.clear();
        // Before the scene has loaded everything ticked is wanted; scheduling skips the rest.
        let task = self.scene.as_ref().map(|s| s.task);
        for d in &self.selected_descriptors {
            self.want_described.insert(d.clone());
            for m in &self.selected_matchers {
                if task.is_none_or(|t| matchers_for(t).contains(&m.as_str())) {
                    self.want_matched.insert((d.clone(), m.clone()));
                }
            }
        }
    }

    pub fn request_curves(&mut self) {
        self.failed.remove("curves");
        self.curves = None;
        self.want_curves = true;
        for d in &self.selected_descriptors {
            self.want_described.insert(d.clone());
        }
    }

    pub(in crate::gui) fn forget_descriptor(&mut self, name: &str) {
        self.described.remove(name);
        self.flow_costs.remove(name);
        self.matched.retain(|k, _| k.0 != name);
        self.textures
            .retain(|k, _| !k.contains(&format!(":{name}:")));
        self.curves = None;
    }

    /// Collects finished jobs and starts the ones whose inputs are ready.
    pub fn poll(&mut self) {
        if let Some(job) = &self.loading {
            if let Poll::Done(r) = job.poll() {
                self.loading = None;
                match r {
                    Ok(scene) => {
                        if let Some((x, y)) = self.pixel {
                            if x >= scene.width() || y >= scene.height() {
                                self.errors.push(format!(
                                    "--pixel {x},{y} is outside the {}x{} image; using its centre",
                                    scene.width(),
                                    scene.height()
                                ));
                                self.pixel = None;
                            }
                        }
                        if self.pixel.is_none() {
                            self.pixel = Some((scene.width() / 2, scene.height() / 2));
                        }
                        if let Some(r) = &self.rerun {
                            r.scene(&scene);
                        }
                        self.scene = Some(Arc::new(scene));
                        let s = self.source.clone();
                        self.recent.retain(|r| *r != s);
                        self.recent.insert(0, s);
                        self.recent.truncate(8);
                    }
                    Err(e) => self
                        .errors
                        .push(format!("loading {}: {e}", self.source.label())),
                }
            }
        }
        if let Some(job) = &self.picking {
            if let Poll::Done(r) = job.poll() {
                self.picking = None;
                match r {
                    Ok(Some(src)) => self.load(src),
                    Ok(None) => {}
                    Err(e) => self.errors.push(e),
                }
            }
        }
        for (k, r) in take_finished(&mut self.describing) {
            match r {
                Ok(d) => {
                    if let Some(r) = &self.rerun {
                        r.described(&d);
                        self.rerun_pixel = None;
                    }
                    self.flow_costs.remove(&k);
                    self.described.insert(k, Arc::new(d));
                }
                Err(e) => {
                    self.errors.push(format!("{k}: {e}"));
                    self.failed.insert(k);
                }
            }
        }
        for (k, r) in take_finished(&mut self.matching) {
            match r {
                Ok(m) => {
                    if let Some(r) = &self.rerun {
                        r.matched(&m);
                    }
                    self.matched.insert(k, Arc::new(m));
                }
                Err(e) => {
                    self.errors.push(format!("{} + {}: {e}", k.0, k.1));
                    self.failed.insert(match_id(&k));
                }
            }
        }
        if let Some(job) = &self.curves_job {
            if let Poll::Done(r) = job.poll() {
                self.curves_job = None;
                match r {
                    Ok(c) => self.curves = Some(c),
                    Err(e) => {
                        self.errors.push(format!("curves: {e}"));
                        self.failed.insert("curves".into());
                    }
                }
            }
        }
        self.schedule();
        self.stream_costs();
    }

    /// Streams the selected pixel's cost curves (stereo) when the pixel or the descriptors change.
    pub(in crate::gui) fn stream_costs(&mut self) {
        let (Some(r), Some(scene), Some((x, y))) = (&self.rerun, &self.scene, self.pixel) else {
            return;
        };
        if self.rerun_pixel == Some((x, y))
            || scene.task != Task::Stereo
            || self.described.is_empty()
        {
            return;
        }
        let max_disp = eval::default_max_disp(scene);
        for (name, d) in &self.described {
            r.cost_curve(
                name,
                (x, y),
                &analysis::stereo_cost_curve(&d.first, &d.second, x, y, max_disp),
            );
        }
        self.rerun_pixel = Some((x, y));
    }

    /// Writes out what was streamed to Rerun (headless runs end with this).
    pub fn flush_rerun(&self) {
        if let Some(r) = &self.rerun {
            r.flush();
        }
    }

    pub(in crate::gui) fn schedule(&mut self) {
        let Some(scene) = self.scene.clone() else {
            return;
        };
        let needed: BTreeSet<String> = self
            .want_described
            .iter()
            .cloned()
            .chain(self.want_matched.iter().map(|k| k.0.clone()))
            .collect();
        for d in needed {
            if self.described.contains_key(&d)
                || self.describing.contains_key(&d)
                || self.failed.contains(&d)
            {
                continue;
            }
            let (s, name, opts, wake) = (
                scene.clone(),
                d.clone(),
                self.options_for(&d),
                self.wake.clone(),
            );
            self.describing.insert(
                d.clone(),
                Job::spawn(
                    format!("describing with {d}"),
                    move || wake(),
                    move |p| compute::describe(&s, &name, &opts, p),
                ),
            );
        }
        let max_disp = eval::default_max_disp(&scene);
        for k in self.want_matched.clone() {
            if self.matched.contains_key(&k)
                || self.matching.contains_key(&k)
                || self.failed.contains(&match_id(&k))
            {
                continue;
            }
            let Some(d) = self.described.get(&k.0).cloned() else {
                continue;
            };
            if !matchers_for(scene.task).contains(&k.1.as_str()) {
                continue;
            }
            let (s, m, wake) = (scene.clone(), k.1.clone(), self.wake.clone());
            let opts = self.options_for(&k.0);
            self.matching.insert(
                k.clone(),
                Job::spawn(
                    format!("{} + {}", k.0, k.1),
                    move || wake(),
                    move |p| compute::run_matcher(&s, &d, &m, max_disp, &opts, p),
                ),
            );
        }
        if self.want_curves
            && self.curves.is_none()
            && self.curves_job.is_none()
            && !self.failed.contains("curves")
        {
            let sel: Vec<Arc<Described>> = self
                .selected_descriptors
                .iter()
                .filter_map(|d| self.described.get(d).cloned())
                .collect();
            let waiting = self
                .selected_descriptors
                .iter()
                .any(|d| !self.described.contains_key(d) && !self.failed.contains(d));
            if !waiting && !sel.is_empty() {
                let (s, wake, n) = (scene.clone(), self.wake.clone(), self.config.curve_triplets);
                self.curves_job = Some(Job::spawn(
                    "curves",
                    move || wake(),
                    move |p| compute::curves(&s, &sel, n, p),
                ));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Polls until no job runs (the state alone: no frame is drawn).
    fn settle(app: &mut ExplorerApp) {
        let t0 = std::time::Instant::now();
        loop {
            app.poll();
            if !app.busy() {
                break;
            }
            assert!(
                t0.elapsed() < std::time::Duration::from_secs(120),
                "jobs did not finish"
            );
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
    }

    #[test]
    fn requests_flow_through_jobs_into_results_without_a_frame() {
        let config = AppConfig {
            descriptors: vec!["census".into()],
            matchers: vec!["wta".into(), "cpm".into()],
            ..AppConfig::default()
        };
        let mut app = ExplorerApp::with_wake(config, Arc::new(|| {}));
        settle(&mut app);
        assert!(app.scene().is_some(), "the sample loads: {:?}", app.errors);
        assert!(app.described().is_empty(), "nothing before it is asked");
        app.request_compute();
        settle(&mut app);
        assert!(app.errors.is_empty(), "{:?}", app.errors);
        assert!(app.described().contains_key("census"));
        let keys: Vec<&MatchKey> = app.matched().keys().collect();
        // The flow matcher ticked at start is not run on the stereo sample.
        assert_eq!(keys, vec![&("census".to_string(), "wta".to_string())]);
        // Asking again computes nothing new (results are cached).
        app.request_compute();
        assert!(!app.busy(), "cached results start no job");
        // A scene that does not load is an error naming the file, and no scene.
        app.load(SceneSource::Files {
            first: "nothere_left.png".into(),
            second: "nothere_right.png".into(),
            gt: None,
            gt_scale: None,
        });
        settle(&mut app);
        assert!(
            app.errors.iter().any(|e| e.contains("nothere_left.png")),
            "{:?}",
            app.errors
        );
    }
}
