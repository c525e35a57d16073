//! Static 3-D kd-tree over a point cloud (kiddo 6 `ImmutableKdTree`), with the queries the
//! registration code needs: bounded nearest neighbour (ICP correspondences), k nearest
//! neighbours (normals) and radius neighbourhoods.
//!
//! Item indices are positions in the slice the tree was built from. Distances returned are
//! Euclidean (not squared) unless a name says `_sq`.

use std::num::NonZeroUsize;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::Point3;

/// A kd-tree over a fixed set of points. An empty input gives an empty tree whose queries
/// return nothing.
pub struct KdTree {
    tree: Option<ImmutableKdTree<f64, 3>>,
    len: usize,
}

/// One neighbour: its index in the cloud the tree was built from, and its squared distance.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Neighbour {
    /// Index of the point in the cloud the tree was built from.
    pub index: usize,
    /// Squared distance to the query, mm².
    pub distance_sq: f64,
}

#[inline]
fn arr(p: &Point3<f64>) -> [f64; 3] {
    [p.x, p.y, p.z]
}

impl KdTree {
    /// Builds the tree (in parallel on the current rayon pool for large clouds).
    ///
    /// # Panics
    /// If the cloud has more than `u32::MAX` points (kiddo stores `u32` item indices).
    pub fn new(points: &[Point3<f64>]) -> Self {
        let coords: Vec<[f64; 3]> = points.iter().map(arr).collect();
        Self::from_coords(&coords)
    }

    /// Builds the tree from raw coordinates.
    pub fn from_coords(coords: &[[f64; 3]]) -> Self {
        if coords.is_empty() {
            return Self { tree: None, len: 0 };
        }
        let tree = ImmutableKdTree::<f64, 3>::new_from_slice_parallel(coords)
            .expect("kd-tree construction: more points than u32 indices");
        Self {
            tree: Some(tree),
            len: coords.len(),
        }
    }

    /// Number of points in the tree.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether the tree holds no point.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Nearest point within `max_distance` (inclusive), found by a bounded query: the search
    /// never looks outside the ball, so far-away query points cost little.
    #[inline]
    pub fn nearest_within(&self, q: &Point3<f64>, max_distance: f64) -> Option<Neighbour> {
        self.nearest_within_sq(q, max_distance * max_distance)
    }

    /// As [`Self::nearest_within`] with the bound given as a squared distance.
    #[inline]
    pub fn nearest_within_sq(&self, q: &Point3<f64>, max_distance_sq: f64) -> Option<Neighbour> {
        let tree = self.tree.as_ref()?;
        let res = tree
            .query(&arr(q))
            .nearest_n::<SquaredEuclidean<f64>>(NonZeroUsize::MIN)
            .within(max_distance_sq)
            .execute();
        res.first().map(|r| Neighbour {
            index: r.item as usize,
            distance_sq: r.distance,
        })
    }

    /// The two nearest points within `max_distance_sq` (squared, inclusive), nearest first.
    #[inline]
    pub fn two_nearest_within_sq(
        &self,
        q: &Point3<f64>,
        max_distance_sq: f64,
    ) -> (Option<Neighbour>, Option<Neighbour>) {
        let Some(tree) = self.tree.as_ref() else {
            return (None, None);
        };
        let res = tree
            .query(&arr(q))
            .nearest_n::<SquaredEuclidean<f64>>(NonZeroUsize::MIN.saturating_add(1))
            .within(max_distance_sq)
            .execute();
        let at = |k: usize| {
            res.get(k).map(|r| Neighbour {
                index: r.item as usize,
                distance_sq: r.distance,
            })
        };
        (at(0), at(1))
    }

    /// Nearest point, unbounded.
    #[inline]
    pub fn nearest(&self, q: &Point3<f64>) -> Option<Neighbour> {
        let tree = self.tree.as_ref()?;
        let r = tree
            .query(&arr(q))
            .nearest_one::<SquaredEuclidean<f64>>()
            .execute();
        Some(Neighbour {
            index: r.item as usize,
            distance_sq: r.distance,
        })
    }

    /// The `k` nearest points (the query point itself included if it is in the cloud), sorted by
    /// increasing distance. Fewer than `k` if the cloud is smaller.
    pub fn knn(&self, q: &Point3<f64>, k: usize) -> Vec<Neighbour> {
        let (Some(tree), Some(k)) = (self.tree.as_ref(), NonZeroUsize::new(k)) else {
            return Vec::new();
        };
        tree.query(&arr(q))
            .nearest_n::<SquaredEuclidean<f64>>(k)
            .execute()
            .into_iter()
            .map(|r| Neighbour {
                index: r.item as usize,
                distance_sq: r.distance,
            })
            .collect()
    }

    /// Indices of the `k` nearest points, appended to `out` (cleared first), in no particular
    /// order. The allocation-light form used by normal estimation.
    pub fn knn_indices_into(&self, q: &Point3<f64>, k: usize, out: &mut Vec<usize>) {
        out.clear();
        let (Some(tree), Some(k)) = (self.tree.as_ref(), NonZeroUsize::new(k)) else {
            return;
        };
        let res = tree
            .query(&arr(q))
            .nearest_n::<SquaredEuclidean<f64>>(k)
            .unsorted()
            .execute();
        out.extend(res.into_iter().map(|r| r.item as usize));
    }

    /// Up to `k` nearest points within `radius`, in no particular order (hybrid search).
    pub fn knn_within_indices_into(
        &self,
        q: &Point3<f64>,
        k: usize,
        radius: f64,
        out: &mut Vec<usize>,
    ) {
        out.clear();
        let (Some(tree), Some(k)) = (self.tree.as_ref(), NonZeroUsize::new(k)) else {
            return;
        };
        let res = tree
            .query(&arr(q))
            .nearest_n::<SquaredEuclidean<f64>>(k)
            .within(radius * radius)
            .unsorted()
            .execute();
        out.extend(res.into_iter().map(|r| r.item as usize));
    }

    /// All points within `radius` (inclusive), sorted by increasing distance.
    pub fn within(&self, q: &Point3<f64>, radius: f64) -> Vec<Neighbour> {
        let Some(tree) = self.tree.as_ref() else {
            return Vec::new();
        };
        tree.query(&arr(q))
            .within::<SquaredEuclidean<f64>>(radius * radius)
            .execute()
            .into_iter()
            .map(|r| Neighbour {
                index: r.item as usize,
                distance_sq: r.distance,
            })
            .collect()
    }

    /// Indices of all points within `radius` (inclusive), in no particular order, into `out`
    /// (cleared first).
    pub fn within_indices_into(&self, q: &Point3<f64>, radius: f64, out: &mut Vec<usize>) {
        out.clear();
        let Some(tree) = self.tree.as_ref() else {
            return;
        };
        let res = tree
            .query(&arr(q))
            .within::<SquaredEuclidean<f64>>(radius * radius)
            .unsorted()
            .execute();
        out.extend(res.into_iter().map(|r| r.item as usize));
    }

    /// Number of points within `radius` (inclusive).
    pub fn count_within(&self, q: &Point3<f64>, radius: f64) -> usize {
        let Some(tree) = self.tree.as_ref() else {
            return 0;
        };
        tree.query(&arr(q))
            .within::<SquaredEuclidean<f64>>(radius * radius)
            .unsorted()
            .execute()
            .len()
    }
}
