//! Synthetic training pairs with exact ground truth: a real image warped by a random smooth
//! motion (a near-identity homography for flow, a horizontal affine map for stereo), with a
//! foreground piece cut from another image pasted on top and moving independently
//! (FlyingChairs-style). Pixels whose correspondence leaves the image or is hidden by the
//! foreground in the second frame have no ground truth (NaN), so they are never sampled.
//!
//! Scene-flow quadruplets ([`synthetic_quadruplet`]) are rendered instead: a rectified rig
//! over textured planes with camera ego-motion and an independently moving object.

use crate::image::Image;
use crate::imgproc::Rng;
use crate::matching::ego_motion::RigidMotion;
use crate::scene::{Calibration, Quadruplet, Scene, SceneFlowGt, Task};

/// Ranges of the random motions.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SyntheticConfig {
    /// Largest background translation (flow) in pixels. Default 24.
    pub max_translation: f32,
    /// Largest rotation in degrees (flow). Default 6.
    pub max_rotation_deg: f32,
    /// Largest relative scale change (flow; stereo: the disparity slope). Default 0.08.
    pub max_scale: f32,
    /// Largest projective term (flow), per pixel. Default 2e-5.
    pub max_perspective: f32,
    /// Stereo background disparity range (at the image centre). Default 4 ..= 40.
    pub disparity: (f32, f32),
    /// Paste a moving foreground piece. Default true.
    pub foreground: bool,
}

impl Default for SyntheticConfig {
    fn default() -> Self {
        Self {
            max_translation: 24.0,
            max_rotation_deg: 6.0,
            max_scale: 0.08,
            max_perspective: 2e-5,
            disparity: (4.0, 40.0),
            foreground: true,
        }
    }
}

fn sym(rng: &mut Rng, a: f32) -> f32 {
    ((rng.uniform() * 2.0 - 1.0) as f32) * a
}

/// Bilinear sample of all channels at `(x, y)`; `None` outside the image.
fn bilinear(img: &Image<f32>, x: f32, y: f32, out: &mut [f32]) -> bool {
    let (w, h) = (img.width() as f32, img.height() as f32);
    if !(x >= 0.0 && y >= 0.0 && x <= w - 1.0 && y <= h - 1.0) {
        return false;
    }
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (x1, y1) = (
        (x0 + 1).min(img.width() - 1),
        (y0 + 1).min(img.height() - 1),
    );
    let (fx, fy) = (x - x0 as f32, y - y0 as f32);
    for (c, o) in out.iter_mut().enumerate() {
        let a = img.get(x0, y0, c) * (1.0 - fx) + img.get(x1, y0, c) * fx;
        let b = img.get(x0, y1, c) * (1.0 - fx) + img.get(x1, y1, c) * fx;
        *o = a * (1.0 - fy) + b * fy;
    }
    true
}

/// A 3×3 projective map.
#[derive(Debug, Clone, Copy)]
struct Homography([f64; 9]);

impl Homography {
    fn apply(&self, x: f32, y: f32) -> Option<(f32, f32)> {
        let m = &self.0;
        let (x, y) = (f64::from(x), f64::from(y));
        let w = m[6] * x + m[7] * y + m[8];
        (w.abs() > 1e-9).then(|| {
            (
                ((m[0] * x + m[1] * y + m[2]) / w) as f32,
                ((m[3] * x + m[4] * y + m[5]) / w) as f32,
            )
        })
    }

    fn inverse(&self) -> Option<Homography> {
        let m = &self.0;
        let det = m[0] * (m[4] * m[8] - m[5] * m[7]) - m[1] * (m[3] * m[8] - m[5] * m[6])
            + m[2] * (m[3] * m[7] - m[4] * m[6]);
        if det.abs() < 1e-12 {
            return None;
        }
        let inv = [
            (m[4] * m[8] - m[5] * m[7]) / det,
            (m[2] * m[7] - m[1] * m[8]) / det,
            (m[1] * m[5] - m[2] * m[4]) / det,
            (m[5] * m[6] - m[3] * m[8]) / det,
            (m[0] * m[8] - m[2] * m[6]) / det,
            (m[2] * m[3] - m[0] * m[5]) / det,
            (m[3] * m[7] - m[4] * m[6]) / det,
            (m[1] * m[6] - m[0] * m[7]) / det,
            (m[0] * m[4] - m[1] * m[3]) / det,
        ];
        Some(Homography(inv))
    }
}

/// The background motion: first-frame point → second-frame point, and its inverse.
fn background_motion(
    task: Task,
    w: usize,
    h: usize,
    cfg: &SyntheticConfig,
    rng: &mut Rng,
) -> (Homography, Homography) {
    let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
    let m = match task {
        Task::Flow => {
            let s = 1.0 + f64::from(sym(rng, cfg.max_scale));
            let t = f64::from(sym(rng, cfg.max_rotation_deg)).to_radians();
            let (tx, ty) = (
                f64::from(sym(rng, cfg.max_translation)),
                f64::from(sym(rng, cfg.max_translation)),
            );
            let (p, q) = (
                f64::from(sym(rng, cfg.max_perspective)),
                f64::from(sym(rng, cfg.max_perspective)),
            );
            let (a, b, c, d) = (s * t.cos(), -s * t.sin(), s * t.sin(), s * t.cos());
            // Rotate / scale about the centre, then translate; a small projective row.
            [
                a,
                b,
                cx - a * cx - b * cy + tx,
                c,
                d,
                cy - c * cx - d * cy + ty,
                p,
                q,
                1.0 - p * cx - q * cy,
            ]
        }
        Task::Stereo => {
            // x' = x - d(x, y), d = d0 + gx (x - cx) + gy (y - cy): a slanted plane, d >= 0.
            let d0 = f64::from(cfg.disparity.0)
                + rng.uniform() * f64::from(cfg.disparity.1 - cfg.disparity.0);
            let gx = f64::from(sym(rng, cfg.max_scale)) * d0 / cx.max(1.0);
            let gy = f64::from(sym(rng, cfg.max_scale)) * d0 / cy.max(1.0);
            [
                1.0 - gx,
                -gy,
                -(d0 - gx * cx - gy * cy),
                0.0,
                1.0,
                0.0,
                0.0,
                0.0,
                1.0,
            ]
        }
    };
    let fwd = Homography(m);
    let inv = fwd
        .inverse()
        .unwrap_or(Homography([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]));
    (fwd, inv)
}

/// A foreground piece: an ellipse cut from `source`, placed at `centre1` in the first frame
/// and moved by `motion` in the second.
#[derive(Debug, Clone, Copy)]
struct Piece {
    src_centre: (f32, f32),
    centre1: (f32, f32),
    radii: (f32, f32),
    motion: (f32, f32),
}

impl Piece {
    fn inside(&self, x: f32, y: f32, frame: usize) -> bool {
        let (cx, cy) = if frame == 0 {
            self.centre1
        } else {
            (
                self.centre1.0 + self.motion.0,
                self.centre1.1 + self.motion.1,
            )
        };
        let (u, v) = ((x - cx) / self.radii.0, (y - cy) / self.radii.1);
        u * u + v * v <= 1.0
    }

    /// Source coordinates of frame pixel `(x, y)`.
    fn source(&self, x: f32, y: f32, frame: usize) -> (f32, f32) {
        let (cx, cy) = if frame == 0 {
            self.centre1
        } else {
            (
                self.centre1.0 + self.motion.0,
                self.centre1.1 + self.motion.1,
            )
        };
        (self.src_centre.0 + x - cx, self.src_centre.1 + y - cy)
    }
}

/// A synthetic pair from `image` (and, for the foreground, `source`; `image` itself when
/// `None`). Deterministic for `seed`. Stereo GT is a disparity (1 channel), flow GT 2 channels.
pub fn synthetic_scene(
    name: &str,
    task: Task,
    image: &Image<f32>,
    source: Option<&Image<f32>>,
    config: &SyntheticConfig,
    seed: u64,
) -> Scene {
    let mut rng = Rng::new(seed ^ 0x5F1E_C7A1);
    let (w, h, ch) = (image.width(), image.height(), image.channels());
    let src = source.filter(|s| s.channels() == ch).unwrap_or(image);
    let (fwd, inv) = background_motion(task, w, h, config, &mut rng);
    let piece = (config.foreground && w > 40 && h > 40).then(|| {
        let radii = (
            (0.08 + 0.12 * rng.uniform() as f32) * w as f32,
            (0.08 + 0.12 * rng.uniform() as f32) * h as f32,
        );
        let pick = |rng: &mut Rng, n: usize, r: f32| {
            r + (rng.uniform() as f32) * (n as f32 - 2.0 * r).max(1.0)
        };
        let motion = match task {
            // Closer than the background: more disparity.
            Task::Stereo => (
                -(config.disparity.1 + 4.0 + 16.0 * rng.uniform() as f32),
                0.0,
            ),
            Task::Flow => (
                sym(&mut rng, config.max_translation * 1.5),
                sym(&mut rng, config.max_translation * 1.5),
            ),
        };
        Piece {
            src_centre: (
                pick(&mut rng, src.width(), radii.0),
                pick(&mut rng, src.height(), radii.1),
            ),
            centre1: (pick(&mut rng, w, radii.0), pick(&mut rng, h, radii.1)),
            radii,
            motion,
        }
    });
    let mut px = vec![0f32; ch];
    let mut frame = |k: usize| {
        Image::from_fn(w, h, ch, |x, y, c| {
            let (xf, yf) = (x as f32, y as f32);
            if let Some(p) = piece.filter(|p| p.inside(xf, yf, k)) {
                let (sx, sy) = p.source(xf, yf, k);
                if c == 0 && !bilinear(src, sx, sy, &mut px) {
                    px.iter_mut().for_each(|v| *v = 0.5);
                }
                return px[c];
            }
            if k == 0 {
                return image.get(x, y, c);
            }
            if c == 0 {
                let ok = inv
                    .apply(xf, yf)
                    .is_some_and(|(u, v)| bilinear(image, u, v, &mut px));
                if !ok {
                    px.iter_mut().for_each(|v| *v = 0.0);
                }
            }
            px[c]
        })
        .expect("same size as the input")
    };
    let first = frame(0);
    let second = frame(1);
    let gc = match task {
        Task::Stereo => 1,
        Task::Flow => 2,
    };
    let inside_image =
        |x: f32, y: f32| x >= 0.0 && y >= 0.0 && x <= (w - 1) as f32 && y <= (h - 1) as f32;
    let gt = Image::from_fn(w, h, gc, |x, y, c| {
        let (xf, yf) = (x as f32, y as f32);
        let (u, v) = match piece.filter(|p| p.inside(xf, yf, 0)) {
            Some(p) => (xf + p.motion.0, yf + p.motion.1),
            None => match fwd.apply(xf, yf) {
                Some((u, v)) if !piece.is_some_and(|p| p.inside(u, v, 1)) => (u, v),
                _ => return f32::NAN, // hidden by the foreground in frame 2
            },
        };
        if !inside_image(u, v) {
            return f32::NAN;
        }
        match (task, c) {
            (Task::Stereo, _) => xf - u,
            (Task::Flow, 0) => u - xf,
            (Task::Flow, _) => v - yf,
        }
    })
    .expect("same size as the input");
    Scene::from_images(name, task, first, second, Some(gt))
}

/// A textured planar patch of a synthetic 3-D scene (left camera frame at t, metres): the
/// points `origin + s * axis_s + t * axis_t` for `s, t` in the extent (`None` = unbounded).
#[derive(Debug, Clone, Copy)]
struct Patch {
    origin: [f64; 3],
    axis_s: [f64; 3],
    axis_t: [f64; 3],
    extent: Option<(f64, f64)>,
    /// Which texture, and texels per metre.
    texture: usize,
    texels_per_m: f64,
    /// Independent motion t → t+1 (before the camera's ego-motion).
    motion: RigidMotion,
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// What a camera ray hits: patch index, the point (in the camera frame at t's coordinates of
/// that time), and its texture coordinates.
struct Hit {
    patch: usize,
    depth: f64,
    st: (f64, f64),
}

/// The patches as seen at `time` (0 or 1) in a camera whose centre is `offset` (the right
/// camera: `(baseline, 0, 0)`) from the left camera of that time.
fn cast(
    patches: &[Patch],
    ego: &RigidMotion,
    time: usize,
    offset: f64,
    dir: [f64; 3],
) -> Option<Hit> {
    let mut best: Option<Hit> = None;
    for (k, p) in patches.iter().enumerate() {
        // The patch in the camera frame of `time`: object motion, then ego-motion.
        let (o, a, b) = if time == 0 {
            (p.origin, p.axis_s, p.axis_t)
        } else {
            let m = |v: [f64; 3]| ego.apply(p.motion.apply(v));
            let rot = |v: [f64; 3]| {
                let z = m([0.0; 3]);
                sub(m(v), z)
            };
            (m(p.origin), rot(p.axis_s), rot(p.axis_t))
        };
        let o = [o[0] - offset, o[1], o[2]];
        let n = cross(a, b);
        let den = dot(n, dir);
        if den.abs() < 1e-12 {
            continue;
        }
        let lambda = dot(n, o) / den;
        if lambda <= 1e-6 {
            continue;
        }
        let x = [dir[0] * lambda, dir[1] * lambda, dir[2] * lambda];
        let r = sub(x, o);
        // Coordinates in the (orthogonal) patch axes.
        let s = dot(r, a) / dot(a, a);
        let t = dot(r, b) / dot(b, b);
        if let Some((ws, wt)) = p.extent {
            if !(0.0..=ws).contains(&s) || !(0.0..=wt).contains(&t) {
                continue;
            }
        }
        let depth = x[2];
        if best.as_ref().is_none_or(|h| depth < h.depth) {
            best = Some(Hit {
                patch: k,
                depth,
                st: (s, t),
            });
        }
    }
    best
}

/// The patch and depth a pixel sees (`None`: nothing).
type SurfaceAt = Option<(usize, f64)>;

/// Parameters of [`synthetic_quadruplet`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct QuadrupletConfig {
    pub width: usize,
    pub height: usize,
    /// Camera ego-motion t → t+1.
    pub ego: RigidMotion,
    /// Translation (m) of the independently moving box face.
    pub object_motion: [f64; 3],
}

impl Default for QuadrupletConfig {
    fn default() -> Self {
        Self {
            width: 320,
            height: 160,
            // Forward 0.8 m and a 1° turn: in the camera frame the world comes closer.
            ego: RigidMotion::from_axis_angle([0.0, 1.0, 0.0], 1.0, [0.05, 0.0, -0.8]),
            object_motion: [0.6, 0.0, 0.4],
        }
    }
}

/// A synthetic scene-flow quadruplet with exact ground truth: a rectified rig (focal
/// `0.9 · width`, baseline 0.5 m, principal point at the centre) over a piecewise-planar scene
/// — a ground plane 1.5 m below the cameras, a slanted wall about 25 m ahead and a box face
/// about 10 m ahead that moves by `object_motion` — textured with `textures` (cycled), the
/// camera moving by `ego`. D1, D2 and Fl are given where the point is visible in all four
/// views; occluded pixels have no GT.
pub fn synthetic_quadruplet(
    name: &str,
    textures: &[&Image<f32>],
    config: &QuadrupletConfig,
) -> Result<Quadruplet, crate::scene::SceneError> {
    let (w, h) = (config.width.max(8), config.height.max(8));
    let calib = Calibration {
        focal: 0.9 * w as f64,
        cx: (w as f64 - 1.0) / 2.0,
        cy: (h as f64 - 1.0) / 2.0,
        baseline: 0.5,
    };
    let still = RigidMotion::IDENTITY;
    let nt = textures.len().max(1);
    let mov = config.object_motion;
    let patches = [
        // Ground: y = 1.5 below, spanned by x and z.
        Patch {
            origin: [-50.0, 1.5, 0.5],
            axis_s: [1.0, 0.0, 0.0],
            axis_t: [0.0, 0.0, 1.0],
            extent: None,
            texture: 0,
            texels_per_m: 18.0,
            motion: still,
        },
        // A wall ahead, turned by ~17° about the vertical axis.
        Patch {
            origin: [-40.0, -15.0, 34.0],
            axis_s: [0.956, 0.0, -0.292],
            axis_t: [0.0, 1.0, 0.0],
            extent: None,
            texture: 1 % nt,
            texels_per_m: 10.0,
            motion: still,
        },
        // The moving box face.
        Patch {
            origin: [-2.2, -0.6, 10.0],
            axis_s: [1.0, 0.0, 0.15],
            axis_t: [0.0, 1.0, 0.0],
            extent: Some((3.0, 2.0)),
            texture: 2 % nt,
            texels_per_m: 40.0,
            motion: RigidMotion {
                rotation: still.rotation,
                translation: mov,
            },
        },
    ];
    let ray = |x: f64, y: f64| {
        [
            (x - calib.cx) / calib.focal,
            (y - calib.cy) / calib.focal,
            1.0,
        ]
    };
    let channels = textures.first().map_or(1, |t| t.channels());
    let render = |time: usize,
                  offset: f64|
     -> Result<(Image<f32>, Vec<SurfaceAt>), crate::image::ImageError> {
        let mut ids = vec![None; w * h];
        let mut img = Image::filled(w, h, channels, 0.0f32)?;
        let mut px = vec![0f32; channels];
        for y in 0..h {
            for x in 0..w {
                let Some(hit) = cast(&patches, &config.ego, time, offset, ray(x as f64, y as f64))
                else {
                    continue;
                };
                ids[y * w + x] = Some((hit.patch, hit.depth));
                let p = &patches[hit.patch];
                if textures.is_empty() {
                    continue;
                }
                let tex = textures[p.texture % nt];
                let (tw, th) = (tex.width() as f64, tex.height() as f64);
                // Tiled: texture coordinates wrap (mirrored, so tiles meet without seams).
                let mirror = |v: f64, n: f64| {
                    let m = v.rem_euclid(2.0 * (n - 1.0));
                    if m > n - 1.0 {
                        2.0 * (n - 1.0) - m
                    } else {
                        m
                    }
                };
                let (u, v) = (
                    mirror(hit.st.0 * p.texels_per_m, tw),
                    mirror(hit.st.1 * p.texels_per_m, th),
                );
                if bilinear(tex, u as f32, v as f32, &mut px) {
                    img.pixel_mut(x, y).copy_from_slice(&px);
                }
            }
        }
        Ok((img, ids))
    };
    let err = |e: crate::image::ImageError| crate::scene::SceneError::Layout {
        dir: std::path::PathBuf::from(format!("<{name}>")),
        message: e.to_string(),
    };
    let b = calib.baseline;
    let (left, ids_l0) = render(0, 0.0).map_err(err)?;
    let (right, ids_r0) = render(0, b).map_err(err)?;
    let (left_next, ids_l1) = render(1, 0.0).map_err(err)?;
    let (right_next, ids_r1) = render(1, b).map_err(err)?;
    let mut d1 = Image::filled(w, h, 1, f32::NAN).map_err(err)?;
    let mut d2 = d1.clone();
    let mut flow = Image::filled(w, h, 2, f32::NAN).map_err(err)?;
    // Visible in another view: the same patch at (nearly) the same depth at the rounded pixel.
    let seen = |ids: &[SurfaceAt], x: f64, y: f64, patch: usize, depth: f64| {
        let (xi, yi) = (x.round(), y.round());
        if xi < 0.0 || yi < 0.0 || xi >= w as f64 || yi >= h as f64 {
            return false;
        }
        ids[yi as usize * w + xi as usize]
            .is_some_and(|(k, z)| k == patch && (z - depth).abs() <= 0.03 * depth + 0.05)
    };
    for y in 0..h {
        for x in 0..w {
            let Some((k, z)) = ids_l0[y * w + x] else {
                continue;
            };
            let r = ray(x as f64, y as f64);
            let p0 = [r[0] * z, r[1] * z, z];
            let p1 = config.ego.apply(patches[k].motion.apply(p0));
            if p1[2] <= 0.1 {
                continue;
            }
            let (xd, yd) = (x as f64, y as f64);
            let dd1 = calib.focal * b / z;
            let (x1, y1, dd2) = calib.project(p1);
            let visible = seen(&ids_r0, xd - dd1, yd, k, z)
                && seen(&ids_l1, x1, y1, k, p1[2])
                && seen(&ids_r1, x1 - dd2, y1, k, p1[2]);
            if !visible {
                continue;
            }
            d1.pixel_mut(x, y)[0] = dd1 as f32;
            d2.pixel_mut(x, y)[0] = dd2 as f32;
            flow.pixel_mut(x, y)
                .copy_from_slice(&[(x1 - xd) as f32, (y1 - yd) as f32]);
        }
    }
    Quadruplet::from_images(
        name,
        [left, right, left_next, right_next],
        SceneFlowGt {
            d1: Some(d1),
            d2: Some(d2),
            flow: Some(flow),
            ..SceneFlowGt::default()
        },
        Some(calib),
    )
}

/// `n` synthetic pairs (alternating stereo / flow) warped from `sources`' images.
pub fn synthetic_scenes(sources: &[&Image<f32>], n: usize, seed: u64) -> Vec<Scene> {
    if sources.is_empty() {
        return Vec::new();
    }
    (0..n)
        .map(|i| {
            let img = sources[i % sources.len()];
            let fg = sources[(i * 7 + 3) % sources.len()];
            let task = if i % 2 == 0 { Task::Stereo } else { Task::Flow };
            synthetic_scene(
                &format!("synthetic/{i:04}"),
                task,
                img,
                Some(fg),
                &SyntheticConfig::default(),
                seed.wrapping_mul(1_000_003).wrapping_add(i as u64),
            )
        })
        .collect()
}

/// `n` synthetic scene-flow quadruplets (random ego-motion and object motion, textures from
/// `sources`), each giving its stereo, flow and scene-flow pairs under one name
/// (`synthetic/sf_0001`): one image pair with three tasks for the sampler.
pub fn synthetic_scene_flow(
    sources: &[&Image<f32>],
    n: usize,
    seed: u64,
) -> Result<Vec<Scene>, crate::scene::SceneError> {
    if sources.is_empty() {
        return Ok(Vec::new());
    }
    let mut out = Vec::new();
    for i in 0..n {
        let mut rng = crate::imgproc::Rng::new(seed ^ 0x5F_0000 ^ (i as u64).wrapping_mul(0x9E37));
        let sym = |rng: &mut crate::imgproc::Rng, a: f64| (rng.uniform() * 2.0 - 1.0) * a;
        let gray: Vec<Image<f32>> = (0..3)
            .map(|k| sources[(i * 3 + k * 5 + 1) % sources.len()].to_gray())
            .collect();
        let refs: Vec<&Image<f32>> = gray.iter().collect();
        let config = QuadrupletConfig {
            width: 480,
            height: 240,
            ego: RigidMotion::from_axis_angle(
                [0.0, 1.0, 0.0],
                sym(&mut rng, 2.0),
                [
                    sym(&mut rng, 0.2),
                    sym(&mut rng, 0.05),
                    -0.3 - rng.uniform() * 1.0,
                ],
            ),
            object_motion: [sym(&mut rng, 1.0), sym(&mut rng, 0.1), sym(&mut rng, 1.0)],
        };
        let q = synthetic_quadruplet(&format!("synthetic/sf_{i:04}"), &refs, &config)?;
        out.extend(q.pairs());
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn texture(w: usize, h: usize) -> Image<f32> {
        let n = Image::from_fn(w, h, 1, |x, y, _| crate::imgproc::noise(x, y, 0)).expect("size");
        crate::imgproc::gaussian_blur(&n, 1.0)
    }

    /// The GT is exact: first-frame pixels equal the second frame at their correspondence (up
    /// to the double bilinear interpolation, and at foreground edges, where the 2×2 neighbourhood
    /// of the correspondence mixes in the other layer). Returns the pixels checked.
    fn check_exact(s: &Scene, tol: f32) -> usize {
        let mut errors: Vec<f32> = Vec::new();
        let gt = s.gt.as_ref().expect("gt");
        let mut px = vec![0f32; s.first.channels()];
        let mut checked = 0;
        for y in 2..s.height() - 2 {
            for x in 2..s.width() - 2 {
                let g = gt.pixel(x, y);
                if !g[0].is_finite() {
                    continue;
                }
                let (u, v) = match s.task {
                    Task::Stereo => (x as f32 - g[0], y as f32),
                    Task::Flow => (x as f32 + g[0], y as f32 + g[1]),
                };
                if !(2.0..(s.width() - 3) as f32).contains(&u)
                    || !(2.0..(s.height() - 3) as f32).contains(&v)
                {
                    continue;
                }
                assert!(bilinear(&s.second, u, v, &mut px));
                errors.push((s.first.get(x, y, 0) - px[0]).abs());
                checked += 1;
            }
        }
        errors.sort_by(f32::total_cmp);
        let q = |p: f64| errors[((errors.len() - 1) as f64 * p) as usize];
        assert!(
            q(0.5) < tol / 5.0 && q(0.97) < tol,
            "median {} p97 {}",
            q(0.5),
            q(0.97)
        );
        checked
    }

    #[test]
    fn flow_pairs_have_exact_ground_truth_and_occlusions_masked() {
        let img = texture(160, 120);
        let src = texture(90, 70).map(|v| 1.0 - v);
        for seed in 0..4 {
            let s = synthetic_scene(
                "syn",
                Task::Flow,
                &img,
                Some(&src),
                &SyntheticConfig::default(),
                seed,
            );
            let n = check_exact(&s, 0.06);
            assert!(n > 5000, "seed {seed}: only {n} pixels with GT checked");
            let gt = s.gt.as_ref().expect("gt");
            let nan = gt.as_slice().iter().filter(|v| v.is_nan()).count();
            assert!(nan > 0, "some pixels leave the image or get occluded");
        }
    }

    #[test]
    fn stereo_pairs_are_horizontal_with_positive_disparity() {
        let img = texture(200, 100);
        let s = synthetic_scene(
            "syn",
            Task::Stereo,
            &img,
            None,
            &SyntheticConfig::default(),
            7,
        );
        assert!(check_exact(&s, 0.06) > 5000);
        let gt = s.gt.as_ref().expect("gt");
        assert_eq!(gt.channels(), 1);
        let finite: Vec<f32> = gt
            .as_slice()
            .iter()
            .copied()
            .filter(|v| v.is_finite())
            .collect();
        assert!(finite.iter().all(|d| *d > 0.0), "disparities are positive");
        let max = finite.iter().copied().fold(0.0f32, f32::max);
        assert!(
            max > 40.0,
            "the foreground is closer than the background: {max}"
        );
        // Deterministic for a seed.
        let again = synthetic_scene(
            "syn",
            Task::Stereo,
            &img,
            None,
            &SyntheticConfig::default(),
            7,
        );
        assert_eq!(again.second.as_slice(), s.second.as_slice());
    }
}
