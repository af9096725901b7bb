//! The camera's rigid motion between t and t+1 from 3-D–3-D correspondences (points
//! triangulated from the disparities at t and t+1): Horn's closed-form fit (unit quaternion,
//! the largest eigenvector of his 4×4 matrix by Jacobi rotations) inside RANSAC, scored by the
//! reprojection error in pixels (a metric 3-D residual would favour near points: depth error
//! grows with the square of the depth).

use crate::imgproc::Rng;
use crate::scene::Calibration;

/// `p ↦ R p + t` (camera frame at t to camera frame at t+1, metres).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RigidMotion {
    pub rotation: [[f64; 3]; 3],
    pub translation: [f64; 3],
}

impl RigidMotion {
    pub const IDENTITY: RigidMotion = RigidMotion {
        rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        translation: [0.0; 3],
    };

    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        let r = &self.rotation;
        [
            r[0][0] * p[0] + r[0][1] * p[1] + r[0][2] * p[2] + self.translation[0],
            r[1][0] * p[0] + r[1][1] * p[1] + r[1][2] * p[2] + self.translation[1],
            r[2][0] * p[0] + r[2][1] * p[1] + r[2][2] * p[2] + self.translation[2],
        ]
    }

    /// Rotation angle in degrees.
    pub fn angle_degrees(&self) -> f64 {
        let r = &self.rotation;
        let c = ((r[0][0] + r[1][1] + r[2][2] - 1.0) / 2.0).clamp(-1.0, 1.0);
        c.acos().to_degrees()
    }

    /// The rotation about `axis` (unit) by `degrees`, with `translation`.
    pub fn from_axis_angle(axis: [f64; 3], degrees: f64, translation: [f64; 3]) -> Self {
        let (s, c) = degrees.to_radians().sin_cos();
        let [x, y, z] = axis;
        let k = 1.0 - c;
        RigidMotion {
            rotation: [
                [c + x * x * k, x * y * k - z * s, x * z * k + y * s],
                [y * x * k + z * s, c + y * y * k, y * z * k - x * s],
                [z * x * k - y * s, z * y * k + x * s, c + z * z * k],
            ],
            translation,
        }
    }

    /// The angle (degrees) of `self⁻¹ ∘ other`'s rotation and the distance of the
    /// translations: how far two motions are apart.
    pub fn difference(&self, other: &RigidMotion) -> (f64, f64) {
        let (a, b) = (&self.rotation, &other.rotation);
        // trace(Aᵀ B)
        let mut tr = 0.0;
        for i in 0..3 {
            for j in 0..3 {
                tr += a[j][i] * b[j][i];
            }
        }
        let angle = ((tr - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees();
        let d = (0..3)
            .map(|i| (self.translation[i] - other.translation[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        (angle, d)
    }
}

/// The least-squares rigid motion taking `src[i]` to `dst[i]` (Horn 1987); `None` for fewer
/// than 3 points or a degenerate (collinear) set.
pub fn fit_rigid(src: &[[f64; 3]], dst: &[[f64; 3]]) -> Option<RigidMotion> {
    fit_rigid_weighted(src, dst, &vec![1.0; src.len()])
}

/// [`fit_rigid`] with a weight per point (Horn's weighted form).
pub fn fit_rigid_weighted(
    src: &[[f64; 3]],
    dst: &[[f64; 3]],
    weights: &[f64],
) -> Option<RigidMotion> {
    let n = src.len().min(dst.len()).min(weights.len());
    let total: f64 = weights[..n].iter().sum();
    if n < 3 || !(total.is_finite() && total > 0.0) {
        return None;
    }
    let mean = |p: &[[f64; 3]]| {
        let mut m = [0.0; 3];
        for (q, w) in p[..n].iter().zip(weights) {
            for k in 0..3 {
                m[k] += w * q[k] / total;
            }
        }
        m
    };
    let (ms, md) = (mean(src), mean(dst));
    // Cross-covariance S[a][b] = Σ w (src_a)(dst_b).
    let mut s = [[0.0f64; 3]; 3];
    for i in 0..n {
        for a in 0..3 {
            for b in 0..3 {
                s[a][b] += weights[i] * (src[i][a] - ms[a]) * (dst[i][b] - md[b]);
            }
        }
    }
    let [[sxx, sxy, sxz], [syx, syy, syz], [szx, szy, szz]] = s;
    let nmat = [
        [sxx + syy + szz, syz - szy, szx - sxz, sxy - syx],
        [syz - szy, sxx - syy - szz, sxy + syx, szx + sxz],
        [szx - sxz, sxy + syx, -sxx + syy - szz, syz + szy],
        [sxy - syx, szx + sxz, syz + szy, -sxx - syy + szz],
    ];
    let (values, vectors) = jacobi_eigen4(nmat);
    let mut best = 0;
    for k in 1..4 {
        if values[k] > values[best] {
            best = k;
        }
    }
    // Degenerate: the two largest eigenvalues (nearly) equal — the rotation is not defined.
    let mut sorted = values;
    sorted.sort_by(|a, b| b.total_cmp(a));
    let scale = sorted
        .iter()
        .map(|v| v.abs())
        .fold(0.0, f64::max)
        .max(1e-300);
    if (sorted[0] - sorted[1]) / scale < 1e-9 {
        return None;
    }
    let q = [
        vectors[0][best],
        vectors[1][best],
        vectors[2][best],
        vectors[3][best],
    ];
    let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if !(norm.is_finite() && norm > 0.0) {
        return None;
    }
    let [w, x, y, z] = q.map(|v| v / norm);
    let r = [
        [
            w * w + x * x - y * y - z * z,
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (y * x + w * z),
            w * w - x * x + y * y - z * z,
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (z * x - w * y),
            2.0 * (z * y + w * x),
            w * w - x * x - y * y + z * z,
        ],
    ];
    let rm = RigidMotion {
        rotation: r,
        translation: [0.0; 3],
    }
    .apply(ms);
    Some(RigidMotion {
        rotation: r,
        translation: [md[0] - rm[0], md[1] - rm[1], md[2] - rm[2]],
    })
}

/// Eigen-decomposition of a symmetric 4×4 matrix by cyclic Jacobi rotations: eigenvalues and
/// the eigenvectors as columns.
fn jacobi_eigen4(mut a: [[f64; 4]; 4]) -> ([f64; 4], [[f64; 4]; 4]) {
    let mut v = [[0.0f64; 4]; 4];
    for (i, row) in v.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    for _sweep in 0..50 {
        let off: f64 = (0..4)
            .flat_map(|i| (0..4).filter(move |&j| j != i).map(move |j| (i, j)))
            .map(|(i, j)| a[i][j] * a[i][j])
            .sum();
        if off < 1e-30 {
            break;
        }
        for p in 0..4 {
            for q in p + 1..4 {
                if a[p][q].abs() < 1e-300 {
                    continue;
                }
                let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                let sign = if theta >= 0.0 { 1.0 } else { -1.0 };
                let t = sign / (theta.abs() + (theta * theta + 1.0).sqrt());
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for row in a.iter_mut() {
                    let (akp, akq) = (row[p], row[q]);
                    row[p] = c * akp - s * akq;
                    row[q] = s * akp + c * akq;
                }
                let (rp, rq) = (a[p], a[q]);
                for k in 0..4 {
                    a[p][k] = c * rp[k] - s * rq[k];
                    a[q][k] = s * rp[k] + c * rq[k];
                }
                for row in v.iter_mut() {
                    let (vkp, vkq) = (row[p], row[q]);
                    row[p] = c * vkp - s * vkq;
                    row[q] = s * vkp + c * vkq;
                }
            }
        }
    }
    ([a[0][0], a[1][1], a[2][2], a[3][3]], v)
}

/// One correspondence: pixel and disparity at t, pixel and disparity at t+1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Correspondence {
    pub x: f64,
    pub y: f64,
    pub d1: f64,
    pub x_next: f64,
    pub y_next: f64,
    pub d2: f64,
}

/// Parameters of [`estimate_ego_motion`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EgoConfig {
    /// RANSAC hypotheses. Default 500.
    pub iterations: usize,
    /// A correspondence is an inlier when its reprojection (x, y and disparity at t+1) is
    /// within this many pixels. Default 1.5.
    pub inlier_px: f64,
    /// Correspondences with a smaller disparity are not used (their depth is too uncertain).
    /// Default 2 px.
    pub min_disparity: f64,
    /// RANSAC seed.
    pub seed: u64,
}

impl Default for EgoConfig {
    fn default() -> Self {
        Self {
            iterations: 500,
            inlier_px: 1.5,
            min_disparity: 2.0,
            seed: 7,
        }
    }
}

/// The estimated motion and which correspondences agree with it.
#[derive(Debug, Clone)]
pub struct EgoEstimate {
    pub motion: RigidMotion,
    /// Per correspondence given: an inlier of the final fit.
    pub inliers: Vec<bool>,
}

/// Reprojection error (px) of a correspondence under `m`.
pub fn reprojection_error(c: &Correspondence, m: &RigidMotion, calib: &Calibration) -> f64 {
    let p = m.apply(calib.point(c.x, c.y, c.d1));
    if p[2] <= 1e-6 {
        return f64::INFINITY;
    }
    let (x, y, d) = calib.project(p);
    ((x - c.x_next).powi(2) + (y - c.y_next).powi(2) + (d - c.d2).powi(2)).sqrt()
}

/// RANSAC over minimal sets of 3 correspondences, then a refit on the inliers (twice).
/// `None` when fewer than 3 usable correspondences exist or no hypothesis has 3 inliers.
pub fn estimate_ego_motion(
    corr: &[Correspondence],
    calib: &Calibration,
    config: &EgoConfig,
) -> Option<EgoEstimate> {
    let usable: Vec<usize> = (0..corr.len())
        .filter(|&i| {
            let c = &corr[i];
            c.d1 >= config.min_disparity
                && c.d2 >= config.min_disparity
                && [c.x, c.y, c.d1, c.x_next, c.y_next, c.d2]
                    .iter()
                    .all(|v| v.is_finite())
        })
        .collect();
    if usable.len() < 3 {
        return None;
    }
    let p0: Vec<[f64; 3]> = corr.iter().map(|c| calib.point(c.x, c.y, c.d1)).collect();
    let p1: Vec<[f64; 3]> = corr
        .iter()
        .map(|c| calib.point(c.x_next, c.y_next, c.d2))
        .collect();
    let count = |m: &RigidMotion| {
        usable
            .iter()
            .filter(|&&i| reprojection_error(&corr[i], m, calib) <= config.inlier_px)
            .count()
    };
    let mut rng = Rng::new(config.seed);
    let mut best: Option<(usize, RigidMotion)> = None;
    for _ in 0..config.iterations.max(1) {
        let pick = [(); 3].map(|_| usable[rng.below(usable.len())]);
        if pick[0] == pick[1] || pick[1] == pick[2] || pick[0] == pick[2] {
            continue;
        }
        let src: Vec<[f64; 3]> = pick.iter().map(|&i| p0[i]).collect();
        let dst: Vec<[f64; 3]> = pick.iter().map(|&i| p1[i]).collect();
        let Some(m) = fit_rigid(&src, &dst) else {
            continue;
        };
        let n = count(&m);
        if best.as_ref().is_none_or(|(b, _)| n > *b) {
            best = Some((n, m));
        }
    }
    let (n, mut motion) = best?;
    if n < 3 {
        return None;
    }
    // Refits on the inliers, each weighted by the inverse variance of its depth (a disparity
    // error of σ px moves a point by σ·Z²/(f·b): far points are weighted down by Z⁻⁴).
    for _ in 0..3 {
        let inl: Vec<usize> = usable
            .iter()
            .copied()
            .filter(|&i| reprojection_error(&corr[i], &motion, calib) <= config.inlier_px)
            .collect();
        let src: Vec<[f64; 3]> = inl.iter().map(|&i| p0[i]).collect();
        let dst: Vec<[f64; 3]> = inl.iter().map(|&i| p1[i]).collect();
        let weights: Vec<f64> = inl
            .iter()
            .map(|&i| (corr[i].d1 * corr[i].d2).powi(2))
            .collect();
        match fit_rigid_weighted(&src, &dst, &weights) {
            Some(m) if count(&m) >= inl.len() => motion = m,
            _ => break,
        }
    }
    let inliers = (0..corr.len())
        .map(|i| {
            usable.binary_search(&i).is_ok()
                && reprojection_error(&corr[i], &motion, calib) <= config.inlier_px
        })
        .collect();
    Some(EgoEstimate { motion, inliers })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn calib() -> Calibration {
        Calibration {
            focal: 700.0,
            cx: 300.0,
            cy: 100.0,
            baseline: 0.5,
        }
    }

    #[test]
    fn horn_recovers_a_rigid_motion_exactly() {
        let m = RigidMotion::from_axis_angle([0.0, 0.6, 0.8], 3.0, [0.2, -0.05, 1.1]);
        let src: Vec<[f64; 3]> = (0..20)
            .map(|i| {
                let f = i as f64;
                [f.sin() * 4.0, (f * 0.7).cos() * 2.0, 8.0 + f * 0.9]
            })
            .collect();
        let dst: Vec<[f64; 3]> = src.iter().map(|&p| m.apply(p)).collect();
        let fit = fit_rigid(&src, &dst).expect("fits");
        let (angle, dist) = fit.difference(&m);
        assert!(angle < 1e-6 && dist < 1e-9, "{angle} deg, {dist} m");
        assert!((fit.angle_degrees() - 3.0).abs() < 1e-6);
        // Collinear points do not define a rotation.
        let line: Vec<[f64; 3]> = (0..5).map(|i| [i as f64, 0.0, 5.0]).collect();
        assert!(fit_rigid(&line, &line.iter().map(|&p| m.apply(p)).collect::<Vec<_>>()).is_none());
    }

    #[test]
    fn ransac_ignores_a_moving_object_and_noise() {
        let c = calib();
        let ego = RigidMotion::from_axis_angle([0.0, 1.0, 0.0], 1.5, [0.05, 0.0, -1.0]);
        let object = RigidMotion::from_axis_angle([0.0, 1.0, 0.0], 0.0, [1.5, 0.0, 2.0]);
        let mut rng = Rng::new(3);
        let mut corr = Vec::new();
        let mut truth = Vec::new();
        for i in 0..400 {
            let (x, y) = (20.0 + rng.uniform() * 560.0, 20.0 + rng.uniform() * 160.0);
            let d = 5.0 + rng.uniform() * 40.0;
            let moving = i % 4 == 0; // a quarter on an independently moving object
            let p = c.point(x, y, d);
            let q = if moving {
                object.apply(ego.apply(p))
            } else {
                ego.apply(p)
            };
            let (xn, yn, dn) = c.project(q);
            let noise = |rng: &mut Rng| (rng.uniform() - 0.5) * 0.6;
            corr.push(Correspondence {
                x,
                y,
                d1: d + noise(&mut rng),
                x_next: xn + noise(&mut rng),
                y_next: yn + noise(&mut rng),
                d2: dn + noise(&mut rng),
            });
            truth.push(!moving);
        }
        let est = estimate_ego_motion(&corr, &c, &EgoConfig::default()).expect("estimates");
        let (angle, dist) = est.motion.difference(&ego);
        assert!(angle < 0.2 && dist < 0.05, "{angle} deg, {dist} m off");
        let agree = est
            .inliers
            .iter()
            .zip(&truth)
            .filter(|(a, b)| a == b)
            .count();
        assert!(
            agree >= 380,
            "inliers agree with the truth at {agree} of 400"
        );
    }
}
