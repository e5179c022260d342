//! Farthest point sampling, exactly as the model contract (`models-spec/`) states it.

/// Indices of `n` points chosen by farthest point sampling.
///
/// Squared Euclidean distances in f64; the first index is 0; each next index is the arg-max of
/// the running minimum distance to the chosen set, ties to the lowest index. When `n` exceeds the
/// number of points, all points are taken in FPS order and that order is repeated cyclically
/// (so the result always has `n` entries). Empty input gives an empty result.
///
/// Cost: O(n · #points).
pub fn farthest_point_sampling(points: &[[f32; 3]], n: usize) -> Vec<usize> {
    let m = points.len();
    if m == 0 || n == 0 {
        return Vec::new();
    }
    let take = n.min(m);
    let pts: Vec<[f64; 3]> = points.iter().map(|p| p.map(f64::from)).collect();
    let mut dist = vec![f64::INFINITY; m];
    let mut order = Vec::with_capacity(n);
    let mut cur = 0usize;
    for _ in 0..take {
        order.push(cur);
        let c = pts[cur];
        let mut best = 0usize;
        let mut best_d = f64::NEG_INFINITY;
        for (i, p) in pts.iter().enumerate() {
            let dx = p[0] - c[0];
            let dy = p[1] - c[1];
            let dz = p[2] - c[2];
            let d = dx * dx + dy * dy + dz * dz;
            if d < dist[i] {
                dist[i] = d;
            }
            if dist[i] > best_d {
                best_d = dist[i];
                best = i;
            }
        }
        cur = best;
    }
    for k in take..n {
        order.push(order[k % take]);
    }
    order
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_a_naive_definition() {
        let pts: Vec<[f32; 3]> = (0..200)
            .map(|i| {
                let t = i as f32 * 0.37;
                [t.sin() * 3.0, (t * 1.7).cos() * 2.0, (t * 0.3).sin()]
            })
            .collect();
        let got = farthest_point_sampling(&pts, 40);
        // naive: recompute min distance to the chosen set from scratch each time
        let mut chosen = vec![0usize];
        while chosen.len() < 40 {
            let mut best = (f64::NEG_INFINITY, 0usize);
            for (i, p) in pts.iter().enumerate() {
                let d = chosen
                    .iter()
                    .map(|&c| {
                        let q = pts[c];
                        (0..3)
                            .map(|k| (f64::from(p[k]) - f64::from(q[k])).powi(2))
                            .sum::<f64>()
                    })
                    .fold(f64::INFINITY, f64::min);
                if d > best.0 {
                    best = (d, i);
                }
            }
            chosen.push(best.1);
        }
        assert_eq!(got, chosen);
    }

    #[test]
    fn repeats_cyclically_when_short() {
        let pts = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.2, 0.0, 0.0]];
        assert_eq!(farthest_point_sampling(&pts, 7), vec![0, 1, 2, 0, 1, 2, 0]);
        assert!(farthest_point_sampling(&[], 3).is_empty());
    }
}
