//! Measurement pairs: the paper's three measurement modes (eq. 23, 29, 34), their combination,
//! and free random pairs, all within the joint limits and from a caller-seeded RNG.

use std::fmt;
use std::str::FromStr;

use rand::Rng;

use crate::robot::Robot;

/// Two joint configurations (rad) whose marker centres give one measured distance.
#[derive(Clone, Debug, PartialEq)]
pub struct Pair {
    /// joint values of the first configuration, rad (mm for a prismatic joint)
    pub a: Vec<f64>,
    /// joint values of the second configuration
    pub b: Vec<f64>,
}

/// How the pairs of a measurement plan are chosen.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Method {
    /// Mode 1, eq. (23): only joint i moves, between two angles, all others at home.
    RotateJoint,
    /// Mode 2, eq. (29): from the home configuration to one where joints i−1 and i are turned.
    FromInitial,
    /// Mode 3, eq. (34): joint i held at a non-zero angle while joint i−1 moves between two angles.
    AdjacentLocked,
    /// The paper's strategy (end of section 2.2): modes 1, 2 and 3 in turn.
    Combined,
    /// Both configurations uniformly random within the limits.
    Random,
}

impl Method {
    /// every method, in the paper's order
    pub const ALL: [Method; 5] = [
        Method::RotateJoint,
        Method::FromInitial,
        Method::AdjacentLocked,
        Method::Combined,
        Method::Random,
    ];

    /// the name the command line and the files use (`rotate-joint`, …)
    pub fn name(&self) -> &'static str {
        match self {
            Method::RotateJoint => "rotate-joint",
            Method::FromInitial => "from-initial",
            Method::AdjacentLocked => "adjacent-locked",
            Method::Combined => "combined",
            Method::Random => "random",
        }
    }
}

impl fmt::Display for Method {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("unknown measurement method {0:?}; expected one of rotate-joint, from-initial, adjacent-locked, combined, random")]
/// A method name that is not one of [`Method::ALL`].
pub struct UnknownMethod(pub String);

impl FromStr for Method {
    type Err = UnknownMethod;
    fn from_str(s: &str) -> Result<Method, UnknownMethod> {
        Method::ALL
            .iter()
            .copied()
            .find(|m| m.name() == s)
            .ok_or_else(|| UnknownMethod(s.to_string()))
    }
}

/// Smallest angle change (rad) between the two ends of a moving joint, and smallest |angle| of a
/// joint that the mode requires to be non-zero: 5°.
pub const MIN_MOTION: f64 = 5.0 * std::f64::consts::PI / 180.0;

/// The "home" value of joint i: 0, or the limit nearest to 0 when 0 is outside the limits.
pub fn home_value(robot: &Robot, i: usize) -> f64 {
    let (lo, hi) = robot.limits_or_default(i);
    0.0f64.clamp(lo, hi)
}

fn home(robot: &Robot) -> Vec<f64> {
    (0..robot.dof()).map(|i| home_value(robot, i)).collect()
}

/// An angle within joint i's limits, at least `MIN_MOTION` away from each of `avoid`
/// (best effort: after 100 tries the last draw is kept).
fn angle(robot: &Robot, i: usize, avoid: &[f64], rng: &mut impl Rng) -> f64 {
    let (lo, hi) = robot.limits_or_default(i);
    let min = robot.joints[i].step_like(MIN_MOTION);
    let mut x = rng.random_range(lo..=hi);
    for _ in 0..100 {
        if avoid.iter().all(|a| (x - a).abs() >= min) {
            break;
        }
        x = rng.random_range(lo..=hi);
    }
    x
}

fn rotate_joint(robot: &Robot, i: usize, rng: &mut impl Rng) -> Pair {
    let h = home(robot);
    let z = h[i];
    let t1 = angle(robot, i, &[z], rng);
    let t2 = angle(robot, i, &[z, t1], rng);
    let mut a = h.clone();
    let mut b = h;
    a[i] = t1;
    b[i] = t2;
    Pair { a, b }
}

/// Mode 2 for joints (i−1, i), i ≥ 1 (0-based).
fn from_initial(robot: &Robot, i: usize, rng: &mut impl Rng) -> Pair {
    let a = home(robot);
    let mut b = a.clone();
    if i == 0 {
        b[0] = angle(robot, 0, &[a[0]], rng);
    } else {
        b[i - 1] = angle(robot, i - 1, &[a[i - 1]], rng);
        b[i] = angle(robot, i, &[a[i]], rng);
    }
    Pair { a, b }
}

/// Mode 3 for joints (i−1, i), i ≥ 1 (0-based): joint i locked at a non-zero angle.
fn adjacent_locked(robot: &Robot, i: usize, rng: &mut impl Rng) -> Pair {
    if i == 0 {
        return rotate_joint(robot, 0, rng);
    }
    let h = home(robot);
    let locked = angle(robot, i, &[h[i]], rng);
    let t1 = angle(robot, i - 1, &[h[i - 1]], rng);
    let t2 = angle(robot, i - 1, &[h[i - 1], t1], rng);
    let mut a = h.clone();
    a[i] = locked;
    let mut b = a.clone();
    a[i - 1] = t1;
    b[i - 1] = t2;
    Pair { a, b }
}

/// `n_pairs` pairs of the given method, within the joint limits (±π where none). Modes cycle over
/// the joints (mode 1: joints 1…n; modes 2 and 3: joint pairs (1,2)…(n−1,n)); `Combined` cycles
/// over all of mode 1's, then mode 2's, then mode 3's. Locked joints sit at home (0, or the limit
/// nearest 0 if 0 is outside the limits). Deterministic for a given RNG state.
pub fn generate(robot: &Robot, method: Method, n_pairs: usize, rng: &mut impl Rng) -> Vec<Pair> {
    let n = robot.dof();
    let adjacent: Vec<usize> = if n >= 2 { (1..n).collect() } else { vec![0] };
    let mut out = Vec::with_capacity(n_pairs);
    for k in 0..n_pairs {
        let p = match method {
            Method::RotateJoint => rotate_joint(robot, k % n, rng),
            Method::FromInitial => from_initial(robot, adjacent[k % adjacent.len()], rng),
            Method::AdjacentLocked => adjacent_locked(robot, adjacent[k % adjacent.len()], rng),
            Method::Combined => {
                let cycle = n + 2 * adjacent.len();
                let c = k % cycle;
                if c < n {
                    rotate_joint(robot, c, rng)
                } else if c < n + adjacent.len() {
                    from_initial(robot, adjacent[c - n], rng)
                } else {
                    adjacent_locked(robot, adjacent[c - n - adjacent.len()], rng)
                }
            }
            Method::Random => {
                let a = crate::synthetic::random_config(rng, robot);
                let b = crate::synthetic::random_config(rng, robot);
                Pair { a, b }
            }
        };
        out.push(p);
    }
    out
}

/// Which of the paper's modes a measured pair fits (angles in rad, `tol` in rad), or `None` for a
/// free pair. Checked in the order mode 1, 2, 3; the two configurations may come in either order.
/// - `RotateJoint`: exactly one joint differs from home in either configuration, and it differs
///   between them;
/// - `FromInitial`: one configuration is home, the other differs from it in joints i−1 and i only;
/// - `AdjacentLocked`: only joints i−1 and i are away from home, joint i is the same non-zero
///   angle in both, joint i−1 differs.
pub fn classify(a: &[f64], b: &[f64], tol: f64) -> Option<Method> {
    let n = a.len();
    if b.len() != n || n == 0 {
        return None;
    }
    let nz = |x: f64| x.abs() > tol;
    let support: Vec<usize> = (0..n).filter(|&j| nz(a[j]) || nz(b[j])).collect();
    let differ: Vec<usize> = (0..n).filter(|&j| (a[j] - b[j]).abs() > tol).collect();
    if support.len() == 1 && differ == support {
        return Some(Method::RotateJoint);
    }
    if support.len() == 2 && support[1] == support[0] + 1 {
        let (i0, i1) = (support[0], support[1]);
        let a_home = !nz(a[i0]) && !nz(a[i1]);
        let b_home = !nz(b[i0]) && !nz(b[i1]);
        let other = if a_home {
            Some(b)
        } else if b_home {
            Some(a)
        } else {
            None
        };
        if let Some(o) = other {
            if nz(o[i0]) && nz(o[i1]) {
                return Some(Method::FromInitial);
            }
        }
        if differ == [i0] && nz(a[i1]) {
            return Some(Method::AdjacentLocked);
        }
    }
    None
}

/// A sparse pair graph of `keys.len()` scans in which every scan has `partners` partners (every
/// other scan when there are fewer than `partners + 1`): the scans ordered by their key (e.g. a hash
/// of each scan id, so that the order is random and depends on the ids only), each paired with the
/// next `⌈partners/2⌉` in that order, cyclically. The graph is connected (the first offset is a
/// cycle through every scan), its pairs join scans that are neighbours in no other order, and a
/// scan added later changes only the pairs that span its place in the order. Pairs are
/// `(i, j)` with `i < j`, sorted, each once; equal keys are ordered by index.
pub fn random_graph(keys: &[u64], partners: usize) -> Vec<(usize, usize)> {
    let n = keys.len();
    let half = partners.div_ceil(2);
    if n < 2 || half == 0 {
        return Vec::new();
    }
    if 2 * half + 1 >= n {
        return (0..n)
            .flat_map(|i| (i + 1..n).map(move |j| (i, j)))
            .collect();
    }
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by_key(|&i| (keys[i], i));
    let mut out: Vec<(usize, usize)> = Vec::with_capacity(n * half);
    for (pos, &a) in order.iter().enumerate() {
        for off in 1..=half {
            let b = order[(pos + off) % n];
            out.push((a.min(b), a.max(b)));
        }
    }
    out.sort_unstable();
    out.dedup();
    out
}

/// A 64-bit mix of `x` (SplitMix64's finalizer): distinct inputs give distinct, well-spread keys
/// for [`random_graph`].
pub fn mix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::presets::youbot;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// Every scan has its partners, the graph is connected, and a scan added changes few pairs.
    #[test]
    fn random_graph_degrees_connectivity_and_stability() {
        let keys: Vec<u64> = (0..500u64).map(mix64).collect();
        for k in [1, 2, 5, 10, 20] {
            let g = random_graph(&keys, k);
            let mut degree = vec![0usize; keys.len()];
            for &(a, b) in &g {
                assert!(a < b);
                degree[a] += 1;
                degree[b] += 1;
            }
            let want = 2 * k.div_ceil(2);
            assert!(degree.iter().all(|&d| d == want), "k {k}: {degree:?}");
            // connected: a walk over the pairs reaches every scan
            let mut seen = vec![false; keys.len()];
            let mut stack = vec![0];
            seen[0] = true;
            while let Some(i) = stack.pop() {
                for &(a, b) in &g {
                    let j = if a == i {
                        b
                    } else if b == i {
                        a
                    } else {
                        continue;
                    };
                    if !seen[j] {
                        seen[j] = true;
                        stack.push(j);
                    }
                }
            }
            assert!(seen.iter().all(|&s| s), "k {k}: not connected");
        }
        // one scan more: all pairs but those across its place stay (for offsets 1..=5 those are
        // 1 + 2 + … + 5)
        let g = random_graph(&keys, 10);
        let mut more = keys.clone();
        more.push(mix64(10_000));
        let g2 = random_graph(&more, 10);
        let kept = g.iter().filter(|p| g2.contains(p)).count();
        assert!(
            g.len() - kept <= 15,
            "{} of {} pairs changed",
            g.len() - kept,
            g.len()
        );
        // few scans: every pair, once
        assert_eq!(random_graph(&keys[..5], 10).len(), 10);
        assert_eq!(random_graph(&keys[..1], 10), vec![]);
    }

    #[test]
    fn names_round_trip() {
        for m in Method::ALL {
            assert_eq!(m.name().parse::<Method>().unwrap(), m);
        }
        assert!("mode-7".parse::<Method>().is_err());
    }

    #[test]
    fn generated_pairs_fit_their_mode_and_limits() {
        let r = youbot();
        for m in Method::ALL {
            let mut rng = ChaCha8Rng::seed_from_u64(3);
            let pairs = generate(&r, m, 60, &mut rng);
            assert_eq!(pairs.len(), 60);
            for p in &pairs {
                for (i, (&x, &y)) in p.a.iter().zip(&p.b).enumerate() {
                    let (lo, hi) = r.limits_or_default(i);
                    assert!(lo <= x && x <= hi && lo <= y && y <= hi);
                }
                let c = classify(&p.a, &p.b, 1e-9);
                match m {
                    Method::Combined => assert!(c.is_some() && c != Some(Method::Random)),
                    Method::Random => assert_eq!(c, None),
                    _ => assert_eq!(c, Some(m), "{p:?}"),
                }
            }
            // same seed, same pairs
            let mut rng2 = ChaCha8Rng::seed_from_u64(3);
            assert_eq!(generate(&r, m, 60, &mut rng2), pairs);
        }
        // every joint is driven in mode 1
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let pairs = generate(&r, Method::RotateJoint, 10, &mut rng);
        for j in 0..5 {
            assert!(pairs.iter().any(|p| (p.a[j] - p.b[j]).abs() >= MIN_MOTION));
        }
    }

    #[test]
    fn classify_examples() {
        assert_eq!(
            classify(&[0.0, 0.3, 0.0], &[0.0, -0.2, 0.0], 1e-6),
            Some(Method::RotateJoint)
        );
        assert_eq!(
            classify(&[0.0, 0.0, 0.0], &[0.4, -0.2, 0.0], 1e-6),
            Some(Method::FromInitial)
        );
        assert_eq!(
            classify(&[0.0, 0.5, 0.7], &[0.0, -0.1, 0.7], 1e-6),
            Some(Method::AdjacentLocked)
        );
        assert_eq!(classify(&[0.1, 0.5, 0.7], &[0.0, -0.1, 0.7], 1e-6), None);
        assert_eq!(classify(&[0.0, 0.5, 0.0], &[0.0, 0.5, 0.0], 1e-6), None);
        assert_eq!(classify(&[0.2, 0.0, 0.4], &[0.0, 0.0, 0.0], 1e-6), None); // not adjacent
    }
}
