//! The RANSAC detector of the first versions (minimal samples on a random subsample), kept as
//! the fallback when no vote peak is a sphere.

use std::collections::HashMap;

use nalgebra::{Point3, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::SphereOptions;

#[derive(Clone, Copy, Debug)]
pub(super) struct Hypothesis {
    pub(super) center: Point3<f64>,
    pub(super) support: usize,
}

pub(super) struct Detection {
    pub(super) best: Option<Hypothesis>,
    pub(super) second: Option<Hypothesis>,
    pub(super) sample_len: usize,
}

/// Hash grid over a point set, cells of side `h`, indices sorted by cell.
pub(super) struct Grid {
    h: f64,
    order: Vec<u32>,
    cells: HashMap<[i32; 3], (u32, u32)>,
}

impl Grid {
    fn key(h: f64, p: &Point3<f64>) -> [i32; 3] {
        [
            (p.x / h).floor() as i32,
            (p.y / h).floor() as i32,
            (p.z / h).floor() as i32,
        ]
    }

    fn new(pts: &[Point3<f64>], h: f64) -> Grid {
        let mut keyed: Vec<([i32; 3], u32)> = pts
            .iter()
            .enumerate()
            .map(|(i, p)| (Self::key(h, p), i as u32))
            .collect();
        keyed.sort_unstable();
        let mut cells = HashMap::with_capacity(keyed.len() / 4 + 1);
        let mut start = 0usize;
        while start < keyed.len() {
            let k = keyed[start].0;
            let mut end = start + 1;
            while end < keyed.len() && keyed[end].0 == k {
                end += 1;
            }
            cells.insert(k, (start as u32, end as u32));
            start = end;
        }
        Grid {
            h,
            order: keyed.into_iter().map(|(_, i)| i).collect(),
            cells,
        }
    }

    /// Calls `f` with the index of every point in the 27 cells around `p`.
    #[inline]
    fn around(&self, p: &Point3<f64>, mut f: impl FnMut(usize)) {
        let k = Self::key(self.h, p);
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    let kk = [
                        k[0].saturating_add(dx),
                        k[1].saturating_add(dy),
                        k[2].saturating_add(dz),
                    ];
                    if let Some(&(s, e)) = self.cells.get(&kk) {
                        for &i in &self.order[s as usize..e as usize] {
                            f(i as usize);
                        }
                    }
                }
            }
        }
    }
}

/// Centre of the circle through three points and its plane normal, or None if degenerate.
pub(super) fn circumcircle(
    a: &Point3<f64>,
    b: &Point3<f64>,
    c: &Point3<f64>,
) -> Option<(Point3<f64>, f64, Vector3<f64>)> {
    let u = b - a;
    let v = c - a;
    let w = u.cross(&v);
    let w2 = w.norm_squared();
    if w2 <= 1e-12 * u.norm_squared() * v.norm_squared() || w2 == 0.0 {
        return None;
    }
    let q = a + (v.cross(&w) * u.norm_squared() + w.cross(&u) * v.norm_squared()) / (2.0 * w2);
    let rho = (q - a).norm();
    Some((q, rho, w / w2.sqrt()))
}

impl Detection {
    /// Keeps `hyp` as the best hypothesis or the best one more than `r` from it.
    fn consider(&mut self, hyp: Hypothesis, r: f64) {
        let (c, s) = (hyp.center, hyp.support);
        match self.best {
            None => self.best = Some(hyp),
            Some(b) if s > b.support => {
                if (b.center - c).norm() > r {
                    self.second = Some(b);
                } else if self.second.is_some_and(|s2| (s2.center - c).norm() <= r) {
                    self.second = None;
                }
                self.best = Some(hyp);
            }
            Some(b) => {
                if (b.center - c).norm() > r && self.second.is_none_or(|s2| s > s2.support) {
                    self.second = Some(hyp);
                }
            }
        }
    }
}

/// At most `n` of the finite `points`, drawn at random when there are more.
fn subsample(points: &[Point3<f64>], n: usize, rng: &mut ChaCha8Rng) -> Vec<Point3<f64>> {
    let finite = |p: &Point3<f64>| p.coords.iter().all(|v| v.is_finite());
    if points.len() > n {
        rand::seq::index::sample(rng, points.len(), n)
            .into_iter()
            .map(|i| points[i])
            .filter(finite)
            .collect()
    } else {
        points.iter().copied().filter(finite).collect()
    }
}

/// RANSAC on a random subsample: circles through three nearby points lifted to spheres of the
/// radius on the side away from the scanner, scored by the points of the near cap.
pub(super) fn detect(
    points: &[Point3<f64>],
    opts: &SphereOptions,
    rng: &mut ChaCha8Rng,
) -> Detection {
    let r = opts.radius;
    let tau = opts.ransac_threshold.max(1e-9);
    let o = opts.scanner_origin;
    let sample = subsample(points, opts.detect_sample.max(16), rng);
    let m = sample.len();
    let mut det = Detection {
        best: None,
        second: None,
        sample_len: m.max(1),
    };
    if m < 3 {
        return det;
    }
    let grid = Grid::new(&sample, 2.0 * r);
    let (lo2, hi2) = ((r - tau).max(0.0).powi(2), (r + tau).powi(2));
    let min_sep2 = (0.1 * r).powi(2);
    let max_sep2 = (2.0 * r).powi(2);
    let mut neigh: Vec<usize> = Vec::new();

    let score = |c: &Point3<f64>| -> usize {
        let axis = o - c;
        let mut n = 0usize;
        grid.around(c, |i| {
            let d = sample[i] - c;
            let d2 = d.norm_squared();
            if d2 >= lo2 && d2 <= hi2 && d.dot(&axis) > 0.0 {
                n += 1;
            }
        });
        n
    };

    for _ in 0..opts.ransac_iterations {
        let i = rng.random_range(0..m);
        let a = sample[i];
        neigh.clear();
        grid.around(&a, |j| {
            let d2 = (sample[j] - a).norm_squared();
            if d2 >= min_sep2 && d2 <= max_sep2 {
                neigh.push(j);
            }
        });
        if neigh.len() < 2 {
            continue;
        }
        let j = neigh[rng.random_range(0..neigh.len())];
        let k = neigh[rng.random_range(0..neigh.len())];
        if j == k {
            continue;
        }
        let Some((q, rho, normal)) = circumcircle(&a, &sample[j], &sample[k]) else {
            continue;
        };
        if rho > r + tau {
            continue;
        }
        let h = (r * r - rho * rho).max(0.0).sqrt();
        // the scanner sees the near cap: the centre is on the far side of the circle's plane
        let away = if normal.dot(&(q - o)) >= 0.0 {
            normal
        } else {
            -normal
        };
        let c = q + away * h;
        let s = score(&c);
        det.consider(
            Hypothesis {
                center: c,
                support: s,
            },
            r,
        );
    }
    det
}
