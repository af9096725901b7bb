//! One file per command, each with its arguments (`XArgs`) and its `run` (as rerun's
//! `commands/`). Dependencies run one way: commands → {gui, headless, rerun_out, compute,
//! args}; gui → {compute, rerun_out}; rerun_out → compute.

pub mod average;
pub mod bench;
pub mod describe;
pub mod eval;
pub mod eval_args;
pub mod eval_tables;
pub mod explore;
pub mod export;
pub mod sceneflow;
pub mod train;
pub mod triplets;
