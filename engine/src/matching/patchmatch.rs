//! PatchMatch on a grid of seeds (Barnes et al. 2009, in the form CPM uses): alternating scan
//! order, propagation from the already visited 8-neighbours, random search in windows halving
//! from a per-seed radius, early stop when few seeds improve. Shared by CPM and FlowFields++.

use crate::imgproc::Rng;

/// Seeds on a regular `gw x gh` grid (index `gy * gw + gx`).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Grid {
    pub gw: usize,
    pub gh: usize,
}

impl Grid {
    pub(crate) fn len(&self) -> usize {
        self.gw * self.gh
    }

    /// The up-to-8 grid neighbours of seed `i`.
    pub(crate) fn neighbours(&self, i: usize) -> impl Iterator<Item = usize> + '_ {
        let (gx, gy) = ((i % self.gw) as isize, (i / self.gw) as isize);
        const OFF: [(isize, isize); 8] = [
            (0, -1),
            (0, 1),
            (1, 0),
            (-1, 0),
            (-1, -1),
            (-1, 1),
            (1, -1),
            (1, 1),
        ];
        OFF.iter().filter_map(move |&(dx, dy)| {
            let (x, y) = (gx + dx, gy + dy);
            (x >= 0 && y >= 0 && (x as usize) < self.gw && (y as usize) < self.gh)
                .then(|| y as usize * self.gw + x as usize)
        })
    }
}

/// Iteration control of [`patchmatch`].
#[derive(Debug, Clone, Copy)]
pub(crate) struct PmParams {
    /// Most iterations (each one scan over all seeds).
    pub max_iters: usize,
    /// Stop when fewer than this fraction of the seeds improved in an iteration, or when the
    /// fraction dropped by less than 0.01 from the previous iteration (the CPM reference rule).
    pub stop_ratio: f32,
    /// Search horizontally only (stereo).
    pub horizontal_only: bool,
}

/// Runs PatchMatch on `grid`. `flows[i]` is seed `i`'s current flow (integer-valued, in the
/// units `cost` expects), `best[i]` is filled with its cost, `radius[i]` its random-search
/// radius. Returns the number of iterations run.
pub(crate) fn patchmatch(
    grid: Grid,
    flows: &mut [[f32; 2]],
    best: &mut [f32],
    radius: &[f32],
    cost: &impl Fn(usize, [f32; 2]) -> f32,
    params: PmParams,
    rng: &mut Rng,
) -> usize {
    let n = grid.len();
    debug_assert!(flows.len() == n && best.len() == n && radius.len() == n);
    for i in 0..n {
        best[i] = cost(i, flows[i]);
    }
    let mut visited = vec![false; n];
    let mut last_ratio = 2.0f32;
    let mut iter = 0;
    while iter < params.max_iters {
        visited.iter_mut().for_each(|v| *v = false);
        let mut updated = 0usize;
        let order: Box<dyn Iterator<Item = usize>> = if iter % 2 == 0 {
            Box::new(0..n)
        } else {
            Box::new((0..n).rev())
        };
        for i in order {
            let mut improved = false;
            // Propagation: try the flows of the neighbours visited in this scan.
            for j in grid.neighbours(i) {
                if !visited[j] {
                    continue;
                }
                let t = flows[j];
                if t == flows[i] {
                    continue;
                }
                let c = cost(i, t);
                if c < best[i] {
                    best[i] = c;
                    flows[i] = t;
                    improved = true;
                }
            }
            // Random search in windows halving around the current best.
            let mut mag = (radius[i] + 0.5) as i64;
            while mag >= 1 {
                let span = (2 * mag + 1) as usize;
                let du = rng.below(span) as i64 - mag;
                let dv = if params.horizontal_only {
                    0
                } else {
                    rng.below(span) as i64 - mag
                };
                if du != 0 || dv != 0 {
                    let t = [flows[i][0] + du as f32, flows[i][1] + dv as f32];
                    let c = cost(i, t);
                    if c < best[i] {
                        best[i] = c;
                        flows[i] = t;
                        improved = true;
                    }
                }
                mag /= 2;
            }
            visited[i] = true;
            updated += usize::from(improved);
        }
        iter += 1;
        let ratio = updated as f32 / n.max(1) as f32;
        if ratio < params.stop_ratio || last_ratio - ratio < 0.01 {
            break;
        }
        last_ratio = ratio;
    }
    iter
}

/// Radius of the smallest circle enclosing `points` (incremental algorithm with the
/// circumcircle of three points; expected linear time for the few points used here).
pub(crate) fn minimal_circle_radius(points: &[[f32; 2]]) -> f32 {
    type P = (f64, f64);
    let d = |a: P, b: P| ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt();
    let p: Vec<P> = points
        .iter()
        .map(|q| (f64::from(q[0]), f64::from(q[1])))
        .collect();
    if p.is_empty() {
        return 0.0;
    }
    const EPS: f64 = 1e-6;
    let mut o = p[0];
    let mut r = 0.0;
    for i in 1..p.len() {
        if d(p[i], o) - r <= EPS {
            continue;
        }
        o = p[i];
        r = 0.0;
        for j in 0..i {
            if d(p[j], o) - r <= EPS {
                continue;
            }
            o = ((p[i].0 + p[j].0) / 2.0, (p[i].1 + p[j].1) / 2.0);
            r = d(o, p[j]);
            for k in 0..j {
                if d(o, p[k]) - r <= EPS {
                    continue;
                }
                // Circumcentre of p[i], p[j], p[k]; collinear points keep the diameter circle.
                let (a, b, c) = (p[i], p[j], p[k]);
                let den = 2.0 * (a.0 * (b.1 - c.1) + b.0 * (c.1 - a.1) + c.0 * (a.1 - b.1));
                if den.abs() < 1e-12 {
                    continue;
                }
                let a2 = a.0 * a.0 + a.1 * a.1;
                let b2 = b.0 * b.0 + b.1 * b.1;
                let c2 = c.0 * c.0 + c.1 * c.1;
                o = (
                    (a2 * (b.1 - c.1) + b2 * (c.1 - a.1) + c2 * (a.1 - b.1)) / den,
                    (a2 * (c.0 - b.0) + b2 * (a.0 - c.0) + c2 * (b.0 - a.0)) / den,
                );
                r = d(o, p[k]);
            }
        }
    }
    r as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn neighbours_at_corners_and_inside() {
        let g = Grid { gw: 3, gh: 3 };
        assert_eq!(g.neighbours(0).count(), 3);
        assert_eq!(g.neighbours(4).count(), 8);
        assert_eq!(g.neighbours(5).count(), 5);
    }

    #[test]
    fn minimal_circle_of_known_sets() {
        assert_eq!(minimal_circle_radius(&[[1.0, 1.0]]), 0.0);
        assert!((minimal_circle_radius(&[[0.0, 0.0], [4.0, 0.0]]) - 2.0).abs() < 1e-6);
        // Equilateral-ish: right triangle's circle has the hypotenuse as diameter.
        let r = minimal_circle_radius(&[[0.0, 0.0], [6.0, 0.0], [0.0, 8.0], [1.0, 1.0]]);
        assert!((r - 5.0).abs() < 1e-5, "{r}");
        // An acute triangle needs its circumcircle.
        // Centre (1, 5/12): r² = 1 + (5/12)².
        let r = minimal_circle_radius(&[[0.0, 0.0], [2.0, 0.0], [1.0, 1.5]]);
        let expect = (1.0f32 + (5.0f32 / 12.0).powi(2)).sqrt();
        assert!((r - expect).abs() < 1e-5, "{r} vs {expect}");
    }

    #[test]
    fn finds_a_minimum_of_a_smooth_cost() {
        // Every seed's cost is the distance to the flow (7, -5): random search plus
        // propagation must reach it from zero.
        let grid = Grid { gw: 10, gh: 10 };
        let mut flows = vec![[0.0f32; 2]; 100];
        let mut best = vec![0.0f32; 100];
        let radius = vec![16.0f32; 100];
        let cost = |_i: usize, f: [f32; 2]| (f[0] - 7.0).abs() + (f[1] + 5.0).abs();
        let params = PmParams {
            max_iters: 8,
            stop_ratio: 0.0,
            horizontal_only: false,
        };
        patchmatch(
            grid,
            &mut flows,
            &mut best,
            &radius,
            &cost,
            params,
            &mut Rng::new(1),
        );
        let exact = flows.iter().filter(|f| **f == [7.0, -5.0]).count();
        assert!(exact >= 95, "{exact} of 100 seeds at the minimum");
    }
}
