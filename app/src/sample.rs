//! The default sample scene, embedded in the binary so `sdc eval` works from any folder:
//! Middlebury 2003 "cones" at quarter size (450x375; Scharstein & Szeliski, CVPR 2003), left
//! GT at scale 4, non-occlusion mask from CNES/Pandora (Apache-2.0). Copied from
//! `../shared/data/middlebury2003/cones/` into `assets/cones/`.

use sdc_engine::io::{Limits, MaskEncoding};
use sdc_engine::scene::{EncodedScene, GtFormat, Scene, SceneError};

const LEFT: &[u8] = include_bytes!("../../assets/cones/im2.png");
const RIGHT: &[u8] = include_bytes!("../../assets/cones/im6.png");
const GT: &[u8] = include_bytes!("../../assets/cones/disp2.png");
const NOC: &[u8] = include_bytes!("../../assets/cones/occlusion_pandora.png");

/// Name shown in reports.
pub const SAMPLE_NAME: &str = "cones (embedded sample)";

/// Decodes the embedded sample.
pub fn sample_scene() -> Result<Scene, SceneError> {
    Scene::from_encoded(
        &EncodedScene {
            name: SAMPLE_NAME,
            first: LEFT,
            second: RIGHT,
            gt: Some((GT, GtFormat::Scaled(4.0))),
            noc: Some((NOC, MaskEncoding::NonZero)),
        },
        &Limits::default(),
    )
}
