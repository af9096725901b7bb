//! SDC Explorer engine: images and ground-truth formats, scenes, dense descriptors, matchers,
//! metrics, colour maps and reports. No GUI dependency: the app builds on this crate, never the
//! other way round.
//!
//! Conventions: stereo disparity `d` maps left pixel `(x, y)` to right pixel `(x - d, y)`;
//! flow `(u, v)` maps pixel `(x, y)` of frame 1 to `(x + u, y + v)` in frame 2; NaN marks
//! "no value" in every disparity map and flow field.

pub mod analysis;
pub mod breakdown;
pub mod budget;
pub mod descriptor;
pub mod descriptor_eval;
pub mod eval;
pub mod flow_eval;
pub mod image;
pub mod imgproc;
pub mod io;
pub mod matching;
pub mod matmul;
pub mod metrics;
pub mod nn;
pub mod plot;
pub mod registry;
pub mod report;
pub mod scene;
pub mod sceneflow_eval;
pub mod simd;
pub mod synthetic;
pub mod train;
pub mod triplets;
pub mod viz;

pub use image::{Image, ImageError, Mask};
