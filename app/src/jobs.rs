//! Background jobs: every computation of the explorer runs on its own thread; the UI polls
//! the result channel each frame and never waits. A job reports progress (fraction + stage)
//! and can be cancelled: its result is then dropped, and the worker stops at its next check.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, TryRecvError};
use std::sync::{Arc, Mutex};
use std::time::Instant;

/// Shared progress of one job, written by the worker, read by the UI.
#[derive(Debug, Clone, Default)]
pub struct Progress {
    state: Arc<Mutex<(f32, String)>>,
    cancel: Arc<AtomicBool>,
}

impl Progress {
    /// Sets the completed fraction (0..=1) and the current stage.
    pub fn set(&self, fraction: f32, stage: &str) {
        if let Ok(mut s) = self.state.lock() {
            *s = (fraction.clamp(0.0, 1.0), stage.to_string());
        }
    }

    pub fn get(&self) -> (f32, String) {
        self.state
            .lock()
            .map(|s| s.clone())
            .unwrap_or((0.0, String::new()))
    }

    pub fn cancel(&self) {
        self.cancel.store(true, Ordering::Relaxed);
    }

    pub fn is_cancelled(&self) -> bool {
        self.cancel.load(Ordering::Relaxed)
    }

    /// `Err` once cancelled, for `?` between stages.
    pub fn check(&self) -> Result<(), String> {
        if self.is_cancelled() {
            Err("cancelled".into())
        } else {
            Ok(())
        }
    }
}

/// A running job producing a `T`.
#[derive(Debug)]
pub struct Job<T> {
    pub label: String,
    pub progress: Progress,
    pub started: Instant,
    rx: Receiver<Result<T, String>>,
}

/// What polling a job found.
#[derive(Debug)]
pub enum Poll<T> {
    Running,
    Done(Result<T, String>),
}

impl<T: Send + 'static> Job<T> {
    /// Starts `work` on a new thread; `wake` (a repaint request) runs when it finishes.
    pub fn spawn(
        label: impl Into<String>,
        wake: impl Fn() + Send + 'static,
        work: impl FnOnce(&Progress) -> Result<T, String> + Send + 'static,
    ) -> Self {
        let (tx, rx) = mpsc::sync_channel(1);
        let progress = Progress::default();
        let p = progress.clone();
        let label = label.into();
        let name = label.clone();
        let spawned = std::thread::Builder::new()
            .name(format!("job: {name}"))
            .spawn(move || {
                let out = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| work(&p)))
                    .unwrap_or_else(|e| {
                        let msg = e
                            .downcast_ref::<String>()
                            .cloned()
                            .or_else(|| e.downcast_ref::<&str>().map(|s| s.to_string()))
                            .unwrap_or_else(|| "unknown panic".into());
                        Err(format!("internal error: {msg}"))
                    });
                let _ = tx.send(out);
                wake();
            });
        let rx = match spawned {
            Ok(_) => rx,
            Err(e) => {
                let (tx, rx) = mpsc::sync_channel(1);
                let _ = tx.send(Err(format!("could not start a thread: {e}")));
                rx
            }
        };
        Job {
            label,
            progress,
            started: Instant::now(),
            rx,
        }
    }

    pub fn poll(&self) -> Poll<T> {
        match self.rx.try_recv() {
            Ok(r) => Poll::Done(r),
            Err(TryRecvError::Empty) => Poll::Running,
            Err(TryRecvError::Disconnected) => Poll::Done(Err("the worker stopped".into())),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn wait<T: Send + 'static>(job: &Job<T>) -> Result<T, String> {
        let t0 = Instant::now();
        loop {
            if let Poll::Done(r) = job.poll() {
                return r;
            }
            assert!(t0.elapsed().as_secs() < 30, "job hung");
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
    }

    #[test]
    fn results_progress_panics_and_cancel() {
        let ok = Job::spawn(
            "ok",
            || {},
            |p| {
                p.set(0.5, "half");
                Ok(7)
            },
        );
        assert_eq!(wait(&ok), Ok(7));
        assert_eq!(ok.progress.get().1, "half");
        let bad: Job<i32> = Job::spawn("panics", || {}, |_| panic!("boom"));
        assert!(wait(&bad).is_err_and(|e| e.contains("boom")));
        let (go_tx, go_rx) = mpsc::sync_channel::<()>(1);
        let c: Job<i32> = Job::spawn(
            "cancel",
            || {},
            move |p| {
                let _ = go_rx.recv();
                p.check()?;
                Ok(1)
            },
        );
        c.progress.cancel();
        let _ = go_tx.send(());
        assert_eq!(wait(&c), Err("cancelled".into()));
    }
}
