//! Nearest-neighbour queries over a static point set (`kiddo` immutable k-d tree).

use kiddo::{ImmutableKdTree, SquaredEuclidean};

/// A static k-d tree over points in mm. Distances returned are Euclidean (not squared), mm.
pub struct PointIndex {
    tree: Option<ImmutableKdTree<f32, 3>>,
    len: usize,
}

impl PointIndex {
    /// Build the index (O(n log n)). `points` keeps its indices: query results refer to them.
    ///
    /// # Behaviour
    /// An empty slice (or one the tree cannot be built from) gives an index that answers every
    /// query with nothing.
    pub fn new(points: &[[f32; 3]]) -> PointIndex {
        let tree = if points.is_empty() {
            None
        } else {
            ImmutableKdTree::new_from_slice(points).ok()
        };
        let len = if tree.is_some() { points.len() } else { 0 };
        PointIndex { tree, len }
    }

    /// Number of indexed points.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when no point is indexed.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Nearest indexed point to `q`: `(index, distance mm)`; `None` when the index is empty.
    pub fn nearest(&self, q: [f32; 3]) -> Option<(usize, f32)> {
        let tree = self.tree.as_ref()?;
        let nn = tree
            .query(&q)
            .nearest_one::<SquaredEuclidean<f32>>()
            .execute();
        Some((nn.item as usize, nn.distance.max(0.0).sqrt()))
    }

    /// The `k` nearest points to `q`, closest first: `(index, distance mm)`.
    pub fn knn(&self, q: [f32; 3], k: usize) -> Vec<(usize, f32)> {
        let (Some(tree), Some(k)) = (
            self.tree.as_ref(),
            std::num::NonZeroUsize::new(k.min(self.len)),
        ) else {
            return Vec::new();
        };
        tree.query(&q)
            .nearest_n::<SquaredEuclidean<f32>>(k)
            .execute()
            .into_iter()
            .map(|nn| (nn.item as usize, nn.distance.max(0.0).sqrt()))
            .collect()
    }

    /// Distance from every query point to its nearest indexed point, mm.
    pub fn nearest_distances(&self, queries: &[[f32; 3]]) -> Vec<f32> {
        queries
            .iter()
            .map(|q| self.nearest(*q).map_or(f32::INFINITY, |(_, d)| d))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn agrees_with_brute_force() {
        let pts: Vec<[f32; 3]> = (0..500)
            .map(|i| {
                let t = i as f32;
                [
                    (t * 0.713).sin() * 5.0,
                    (t * 1.31).cos() * 5.0,
                    (t * 0.17).sin() * 5.0,
                ]
            })
            .collect();
        let idx = PointIndex::new(&pts);
        for j in 0..50 {
            let q = [j as f32 * 0.2 - 5.0, 0.3, -0.1 * j as f32];
            let brute = pts
                .iter()
                .map(|p| {
                    ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
                })
                .fold(f32::INFINITY, f32::min);
            let (_, d) = idx.nearest(q).unwrap();
            assert!((d - brute).abs() < 1e-4);
            let k = idx.knn(q, 5);
            assert_eq!(k.len(), 5);
            assert!((k[0].1 - brute).abs() < 1e-4);
            assert!(k.windows(2).all(|w| w[0].1 <= w[1].1));
        }
    }
}
