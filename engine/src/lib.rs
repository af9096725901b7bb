//! SDC Explorer engine: images and ground-truth formats, scenes, dense descriptors, matchers,
//! metrics, colour maps and reports. No GUI dependency: the app builds on this crate, never the
//! other way round.
//!
//! Conventions: stereo disparity `d` maps left pixel `(x, y)` to right pixel `(x - d, y)`;
//! flow `(u, v)` maps pixel `(x, y)` of frame 1 to `(x + u, y + v)` in frame 2; NaN marks
//! "no value" in every disparity map and flow field.
//!
//! The data flow: image → [`descriptor`] (a dense map per image) → cost → [`matching`]
//! (a matcher) → [`eval::metrics`] / [`viz`] → [`eval::report`] or the explorer. A library user's stereo
//! run on the repository's cones sample (Middlebury 2003, GT as 8-bit disparity × 4), with the
//! shipped SDC weights and SGM:
//!
//! ```
//! use sdc_engine::eval::stereo::{evaluate_stereo, StereoEvalConfig};
//! use sdc_engine::registry::{make_descriptor, DescriptorOptions, StereoMatcher};
//! use sdc_engine::io::Limits;
//! use sdc_engine::scene::{Scene, ScenePaths};
//!
//! let cones = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/cones");
//! let scene = Scene::from_paths(
//!     &ScenePaths {
//!         first: cones.join("im2.png"),
//!         second: cones.join("im6.png"),
//!         gt: Some(cones.join("disp2.png")),
//!         gt_scale: Some(4.0),
//!         ..ScenePaths::default()
//!     },
//!     &Limits::default(),
//! )?;
//! // The shipped SDC weights are embedded in the library.
//! let (sdc, _weights) = make_descriptor("sdc", &DescriptorOptions::default())?;
//! let run = evaluate_stereo(&scene, sdc.as_ref(), StereoMatcher::Sgm, &StereoEvalConfig::default())?;
//! let bad3 = run.report.bad3_all.expect("the scene has ground truth");
//! println!("SDC + SGM on cones: bad3 {bad3:.2} % of the GT pixels");
//! assert!(bad3 < 20.0);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod budget;
pub mod descriptor;
pub mod eval;
pub mod image;
pub mod imgproc;
pub mod io;
pub mod kernels;
pub mod matching;
pub mod nn;
pub mod plot;
pub mod registry;
pub mod scene;
pub mod train;
pub mod viz;

pub use image::{Image, ImageError, Mask};
