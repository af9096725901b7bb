//! What the research examples share: their command line and the scenes of one task under a
//! folder (a scene that does not load is reported on stderr and skipped).
use sdc_engine::scene::{load_all, Scene, Task};

/// The command line, exiting with `usage` unless it has exactly `n` arguments after the name.
pub fn args(n: usize, usage: &str) -> Vec<String> {
    let a: Vec<String> = std::env::args().collect();
    if a.len() != n + 1 {
        eprintln!("usage: {usage}");
        std::process::exit(2);
    }
    a
}

/// Every scene of `task` under `root`, named by its path under it.
pub fn scenes(root: &str, task: Task) -> Vec<(String, Scene)> {
    let limits = sdc_engine::io::Limits::default();
    load_all(std::path::Path::new(root), Some(task), &limits)
        .into_iter()
        .filter_map(|(f, s)| match s {
            Ok(s) => Some((f.name, s)),
            Err(e) => {
                eprintln!("skipped {}: {e}", f.name);
                None
            }
        })
        .collect()
}
