//! What a session observes and which observations may be compared.
//!
//! A [`ScanCentre`] is one measured marker centre with the joint values it was measured at.
//! [`Comparable`] is the one rule that says which two centres a distance may join. The fitted
//! pairs, the cross-validation's left-out pairs, the groups the folds and the model choice leave
//! out whole, the repeated poses and the noise model all use it. None of them works it out again
//! on its own (issue 44).

use nalgebra::{Matrix3, Vector3};

/// One scan: the commanded joint angles and the measured marker centre.
#[derive(Clone, Debug, PartialEq)]
pub struct ScanCentre {
    /// joint angles, rad
    pub theta: Vec<f64>,
    /// marker centre in the instrument frame, mm
    pub centre: Vector3<f64>,
    /// covariance of the centre measurement, mm² (zeros: unknown, the noise model estimates it)
    pub covariance: Matrix3<f64>,
    /// the frame the centre is in (an instrument station, a fixture placement; 0 when there is
    /// one): distances are formed, fitted and scored only between scans of one frame
    pub frame: usize,
    /// the marker point measured: 0 the `[tool]` point, then robot.toml's `[[markers]]`; a
    /// distance joins two positions of one marker
    pub marker: usize,
}

/// Which two centres may be compared.
///
/// Two centres are comparable when they are in one frame, are of one marker, and are in one
/// placement. A distance between them then depends only on the robot.
///
/// A placement is a set of scans whose coordinates share one rigid frame. Examples are a
/// fixture (a breadboard of sockets) moved between placements within one instrument frame, or
/// the two ends of one ball-bar setup. By default a frame is one placement
/// ([`Comparable::same_frame`]). When the pairs are listed (pairs.csv), the placements are the
/// groups that the listed pairs join, directly or through other scans ([`Comparable::joined_by`]).
/// A scan in no listed pair is comparable with no other scan.
///
/// The scans connected by listed pairs share one rigid frame for a simple reason: a scan has one
/// centre per marker, so it cannot be in two placements.
#[derive(Clone, Debug, Default, PartialEq, Eq, Hash)]
pub struct Comparable {
    /// each scan's placement (`None`: the frame is the placement)
    placement: Option<Vec<usize>>,
}

impl Comparable {
    /// Every pair of one frame and one marker (the default).
    pub fn same_frame() -> Comparable {
        Comparable { placement: None }
    }

    /// The placements that `pairs` join, over `n` scans. Pairs with an index of `n` or more are
    /// ignored.
    pub fn joined_by(n: usize, pairs: &[(usize, usize)]) -> Comparable {
        fn root(parent: &mut [usize], mut i: usize) -> usize {
            while parent[i] != i {
                parent[i] = parent[parent[i]];
                i = parent[i];
            }
            i
        }
        let mut parent: Vec<usize> = (0..n).collect();
        for &(a, b) in pairs.iter().filter(|&&(a, b)| a < n && b < n) {
            let (ra, rb) = (root(&mut parent, a), root(&mut parent, b));
            parent[ra.max(rb)] = ra.min(rb);
        }
        // numbered in the order of each placement's first scan
        let mut number = vec![usize::MAX; n];
        let mut next = 0;
        let placement = (0..n)
            .map(|i| {
                let r = root(&mut parent, i);
                if number[r] == usize::MAX {
                    number[r] = next;
                    next += 1;
                }
                number[r]
            })
            .collect();
        Comparable {
            placement: Some(placement),
        }
    }

    /// Whether the placements are listed (pairs.csv), rather than one per frame.
    pub fn is_listed(&self) -> bool {
        self.placement.is_some()
    }

    /// Scan `i`'s placement, numbered within the rule. Without listed pairs, every scan is in
    /// placement 0 (its frame is the placement). A scan beyond the listed ones is in a placement
    /// of its own.
    pub fn placement(&self, i: usize) -> usize {
        match &self.placement {
            None => 0,
            Some(p) => p.get(i).copied().unwrap_or(usize::MAX - i),
        }
    }

    /// The class of scan `i`: (frame, marker, placement). Two scans are comparable exactly when
    /// their classes are equal.
    pub fn class(&self, scans: &[ScanCentre], i: usize) -> (usize, usize, usize) {
        (scans[i].frame, scans[i].marker, self.placement(i))
    }

    /// Whether a distance may join scans `a` and `b`: two scans of one class.
    pub fn allows(&self, scans: &[ScanCentre], a: usize, b: usize) -> bool {
        a != b && self.class(scans, a) == self.class(scans, b)
    }

    /// The scans of `among` split by class (in the order of each class's first scan, scans in
    /// the order given): each class's scans are mutually comparable, and no two classes are.
    pub fn classes(&self, scans: &[ScanCentre], among: &[usize]) -> Vec<Vec<usize>> {
        let mut index: std::collections::HashMap<(usize, usize, usize), usize> =
            std::collections::HashMap::new();
        let mut out: Vec<Vec<usize>> = Vec::new();
        for &i in among {
            let k = *index.entry(self.class(scans, i)).or_insert_with(|| {
                out.push(Vec::new());
                out.len() - 1
            });
            out[k].push(i);
        }
        out
    }

    /// The groups a fold may leave out whole because their scans share a frame and a placement
    /// and no other group's (each scan's group; `None` when there is only one such group): the
    /// frames, or the listed placements.
    pub fn groups(&self, scans: &[ScanCentre]) -> Option<Vec<Option<usize>>> {
        let mut number: std::collections::HashMap<(usize, usize), usize> =
            std::collections::HashMap::new();
        let groups: Vec<Option<usize>> = (0..scans.len())
            .map(|i| {
                let next = number.len();
                Some(
                    *number
                        .entry((scans[i].frame, self.placement(i)))
                        .or_insert(next),
                )
            })
            .collect();
        (number.len() > 1).then_some(groups)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scan(frame: usize, marker: usize) -> ScanCentre {
        ScanCentre {
            theta: vec![0.0],
            centre: Vector3::zeros(),
            covariance: Matrix3::zeros(),
            frame,
            marker,
        }
    }

    #[test]
    fn frames_markers_and_listed_placements_decide_together() {
        let scans = vec![
            scan(0, 0),
            scan(0, 0),
            scan(0, 0),
            scan(0, 1),
            scan(1, 0),
            scan(0, 0),
        ];
        let any = Comparable::same_frame();
        assert!(any.allows(&scans, 0, 2) && any.allows(&scans, 5, 0));
        assert!(!any.allows(&scans, 0, 3), "another marker");
        assert!(!any.allows(&scans, 0, 4), "another frame");
        assert!(!any.allows(&scans, 1, 1), "a scan with itself");
        assert_eq!(
            any.groups(&scans),
            Some(vec![Some(0), Some(0), Some(0), Some(0), Some(1), Some(0)])
        );

        // two placements in frame 0: {0, 1} and {2, 5} (joined through 5); scan 3 listed with 0
        let listed = Comparable::joined_by(6, &[(0, 1), (2, 5), (0, 3), (9, 0)]);
        assert!(listed.allows(&scans, 0, 1) && listed.allows(&scans, 5, 2));
        assert!(!listed.allows(&scans, 1, 2), "across placements, one frame");
        assert!(!listed.allows(&scans, 0, 3), "listed, but another marker");
        assert!(!listed.allows(&scans, 4, 0), "in no listed pair");
        assert_eq!(
            listed.classes(&scans, &[0, 1, 2, 3, 4, 5]),
            vec![vec![0, 1], vec![2, 5], vec![3], vec![4]]
        );
        let g = listed.groups(&scans).unwrap();
        assert_eq!(g[0], g[1]);
        assert_ne!(g[1], g[2]);
        assert_eq!(g[2], g[5]);
        // one frame, no listed pairs: one group, nothing to leave out whole
        assert_eq!(Comparable::same_frame().groups(&scans[..3]), None);
    }
}
