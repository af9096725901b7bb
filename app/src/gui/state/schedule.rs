//! Polling finished jobs into results and starting the jobs whose inputs are ready (and
//! streaming them to Rerun).

use std::collections::{BTreeMap, BTreeSet};
use std::sync::Arc;

use sdc_engine::eval::analysis;
use sdc_engine::eval::stereo;
use sdc_engine::scene::{Scene, Task};

use super::{matchers_for, Failure, State};
use crate::compute::{self, Described};
use crate::jobs::{Job, Poll};

impl State {
    /// Collects finished jobs and starts the ones whose inputs are ready.
    pub fn poll(&mut self) {
        if let Some(Poll::Done(r)) = self.loading.as_ref().map(Job::poll) {
            self.loading = None;
            match r {
                Ok((scene, quadruplet)) => {
                    self.quadruplet = quadruplet.map(Arc::new);
                    self.loaded(scene);
                }
                Err(e) => self
                    .errors
                    .push(format!("loading {}: {e}", self.source.label())),
            }
        }
        if let Some(Poll::Done(r)) = self.picking.as_ref().map(Job::poll) {
            self.picking = None;
            match r {
                Ok(Some(src)) => self.load(src),
                Ok(None) => {}
                Err(e) => self.errors.push(e),
            }
        }
        if let Some(Poll::Done(r)) = self.picking_features.as_ref().map(Job::poll) {
            self.picking_features = None;
            match r {
                Ok(Some(files)) => self.add_features(files),
                Ok(None) => {}
                Err(e) => self.errors.push(e),
            }
        }
        for (k, r) in take_finished(&mut self.describing) {
            self.revision += 1;
            match r {
                Ok(d) => {
                    if let Some(r) = &self.rerun {
                        r.described(&d);
                        self.rerun_pixel = None;
                    }
                    self.described.insert(k, Arc::new(d));
                }
                Err(e) => {
                    // Engine errors often name the descriptor already.
                    if e.starts_with(&format!("{k}: ")) {
                        self.errors.push(e);
                    } else {
                        self.errors.push(format!("{k}: {e}"));
                    }
                    self.failed.insert(Failure::Describe(k));
                }
            }
        }
        for (k, r) in take_finished(&mut self.matching) {
            self.revision += 1;
            match r {
                Ok(m) => {
                    if let Some(r) = &self.rerun {
                        r.matched(&m);
                    }
                    self.matched.insert(k, Arc::new(m));
                }
                Err(e) => {
                    self.errors.push(format!("{} + {}: {e}", k.0, k.1));
                    self.failed.insert(Failure::Match(k));
                }
            }
        }
        for (k, r) in take_finished(&mut self.scene_flow_jobs) {
            self.revision += 1;
            match r {
                Ok(sf) => {
                    if let Some(r) = &self.rerun {
                        r.scene_flow(&sf);
                    }
                    self.scene_flow.insert(k, Arc::new(sf));
                }
                Err(e) => {
                    self.errors.push(format!("{k} + sff: {e}"));
                    self.failed.insert(Failure::SceneFlow(k));
                }
            }
        }
        if let Some(Poll::Done(r)) = self.curves_job.as_ref().map(Job::poll) {
            self.curves_job = None;
            match r {
                Ok(c) => self.curves = Some(c),
                Err(e) => {
                    self.errors.push(format!("curves: {e}"));
                    self.failed.insert(Failure::Curves);
                }
            }
        }
        self.schedule();
        self.stream_costs();
    }

    fn loaded(&mut self, scene: Scene) {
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
        self.folder_tasks = self
            .source
            .folder()
            .filter(|d| d.is_dir())
            .map(sdc_engine::scene::folder_tasks)
            .unwrap_or_default();
        self.scene = Some(Arc::new(scene));
        self.revision += 1;
        let s = self.source.clone();
        self.recent.retain(|r| *r != s);
        self.recent.insert(0, s);
        self.recent.truncate(8);
    }

    /// Streams the selected pixel's cost curves (stereo) when the pixel or the descriptors change.
    fn stream_costs(&mut self) {
        let (Some(r), Some(scene), Some((x, y))) = (&self.rerun, &self.scene, self.pixel) else {
            return;
        };
        if self.rerun_pixel == Some((x, y))
            || scene.task != Task::Stereo
            || self.described.is_empty()
        {
            return;
        }
        let max_disp = stereo::default_max_disp(scene);
        for (name, d) in &self.described {
            r.cost_curve(
                name,
                (x, y),
                &analysis::stereo_cost_curve(&d.first, &d.second, x, y, max_disp),
            );
        }
        self.rerun_pixel = Some((x, y));
    }

    fn schedule(&mut self) {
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
                || self.failed.contains(&Failure::Describe(d.clone()))
            {
                continue;
            }
            let (s, name, opts, wake) = (
                scene.clone(),
                d.clone(),
                self.options_for(&d),
                self.wake.clone(),
            );
            let job = match self.features.get(&d).cloned() {
                Some(files) => Job::spawn(
                    format!("reading {d}"),
                    move || wake(),
                    move |p| compute::load_features(&s, &files, p),
                ),
                None => Job::spawn(
                    format!("describing with {d}"),
                    move || wake(),
                    move |p| compute::describe(&s, &name, &opts, p),
                ),
            };
            self.describing.insert(d.clone(), job);
        }
        let max_disp = stereo::default_max_disp(&scene);
        for k in self.want_matched.clone() {
            if self.matched.contains_key(&k)
                || self.matching.contains_key(&k)
                || self.failed.contains(&Failure::Match(k.clone()))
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
            let settings = self.matcher_settings;
            self.matching.insert(
                k.clone(),
                Job::spawn(
                    format!("{} + {}", k.0, k.1),
                    move || wake(),
                    move |p| compute::run_matcher(&s, &d, &m, max_disp, &opts, &settings, p),
                ),
            );
        }
        if let (true, Some(q)) = (self.want_scene_flow, self.quadruplet.clone()) {
            for d in self.selected_descriptors.clone() {
                if self.scene_flow.contains_key(&d)
                    || self.scene_flow_jobs.contains_key(&d)
                    || self.failed.contains(&Failure::SceneFlow(d.clone()))
                {
                    continue;
                }
                if self.features.contains_key(&d) {
                    self.errors
                        .push(format!("{d} + sff: {}", compute::FEATURE_FILES_NO_PYRAMID));
                    self.failed.insert(Failure::SceneFlow(d));
                    continue;
                }
                let (q, name, opts, wake) = (
                    q.clone(),
                    d.clone(),
                    self.options_for(&d),
                    self.wake.clone(),
                );
                self.scene_flow_jobs.insert(
                    d.clone(),
                    Job::spawn(
                        format!("{d} + SceneFlowFields"),
                        move || wake(),
                        move |p| compute::run_scene_flow(&q, &name, &opts, p),
                    ),
                );
            }
        }
        if self.want_curves
            && self.curves.is_none()
            && self.curves_job.is_none()
            && !self.failed.contains(&Failure::Curves)
        {
            let sel: Vec<Arc<Described>> = self
                .selected_descriptors
                .iter()
                .filter_map(|d| self.described.get(d).cloned())
                .collect();
            let waiting = self.selected_descriptors.iter().any(|d| {
                !self.described.contains_key(d)
                    && !self.failed.contains(&Failure::Describe(d.clone()))
            });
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

/// Removes the finished jobs of `jobs` and returns their results.
fn take_finished<K: Ord + Clone, T: Send + 'static>(
    jobs: &mut BTreeMap<K, Job<T>>,
) -> Vec<(K, Result<T, String>)> {
    let done: Vec<(K, Result<T, String>)> = jobs
        .iter()
        .filter_map(|(k, j)| match j.poll() {
            Poll::Done(r) => Some((k.clone(), r)),
            Poll::Running => None,
        })
        .collect();
    for (k, _) in &done {
        jobs.remove(k);
    }
    done
}
