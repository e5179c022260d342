//! Small f64 vector and 3 × 3 symmetric-matrix helpers (no dependency needed for 3 × 3).

pub(crate) type V3 = [f64; 3];

pub(crate) fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
pub(crate) fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
pub(crate) fn cross(a: V3, b: V3) -> V3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
pub(crate) fn norm(a: V3) -> f64 {
    dot(a, a).sqrt()
}
pub(crate) fn scale(a: V3, s: f64) -> V3 {
    [a[0] * s, a[1] * s, a[2] * s]
}

/// Squared distance evaluated as the contract states: `(dx·dx + dy·dy) + dz·dz`, left to right.
pub(crate) fn dist2(p: V3, q: V3) -> f64 {
    let dx = p[0] - q[0];
    let dy = p[1] - q[1];
    let dz = p[2] - q[2];
    dx * dx + dy * dy + dz * dz
}

/// Mean of points (plain left-to-right sums).
pub(crate) fn mean(points: &[V3]) -> V3 {
    let mut s = [0.0; 3];
    for p in points {
        s[0] += p[0];
        s[1] += p[1];
        s[2] += p[2];
    }
    let n = points.len().max(1) as f64;
    [s[0] / n, s[1] / n, s[2] / n]
}

/// Population covariance (`Σ (p−μ)(p−μ)ᵀ / n`).
pub(crate) fn covariance(points: &[V3]) -> [[f64; 3]; 3] {
    let m = mean(points);
    let mut c = [[0.0; 3]; 3];
    for p in points {
        let d = sub(*p, m);
        for i in 0..3 {
            for j in 0..3 {
                c[i][j] += d[i] * d[j];
            }
        }
    }
    let n = points.len().max(1) as f64;
    for row in c.iter_mut() {
        for v in row.iter_mut() {
            *v /= n;
        }
    }
    c
}

/// Eigen-decomposition of a symmetric 3 × 3 matrix by cyclic Jacobi rotations (accurate to
/// rounding). Returns eigenvalues ascending and the matching unit eigenvectors (sign arbitrary:
/// callers fix it by the contract's rules).
#[allow(clippy::needless_range_loop)] // index form mirrors the textbook rotation
pub(crate) fn sym_eigen(a: [[f64; 3]; 3]) -> ([f64; 3], [V3; 3]) {
    let mut a = a;
    let mut v = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    for _sweep in 0..64 {
        let off = a[0][1].abs() + a[0][2].abs() + a[1][2].abs();
        let scale_ = a[0][0].abs() + a[1][1].abs() + a[2][2].abs();
        if off <= f64::EPSILON * 1e-3 * scale_.max(f64::MIN_POSITIVE) {
            break;
        }
        for (p, q) in [(0usize, 1usize), (0, 2), (1, 2)] {
            if a[p][q] == 0.0 {
                continue;
            }
            let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
            let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
            let t = if theta == 0.0 { 1.0 } else { t };
            let c = 1.0 / (t * t + 1.0).sqrt();
            let s = t * c;
            // A ← Jᵀ A J
            for k in 0..3 {
                let akp = a[k][p];
                let akq = a[k][q];
                a[k][p] = c * akp - s * akq;
                a[k][q] = s * akp + c * akq;
            }
            for k in 0..3 {
                let apk = a[p][k];
                let aqk = a[q][k];
                a[p][k] = c * apk - s * aqk;
                a[q][k] = s * apk + c * aqk;
            }
            for row in v.iter_mut() {
                let vp = row[p];
                let vq = row[q];
                row[p] = c * vp - s * vq;
                row[q] = s * vp + c * vq;
            }
        }
    }
    let vals = [a[0][0], a[1][1], a[2][2]];
    let mut order = [0usize, 1, 2];
    order.sort_by(|&i, &j| vals[i].total_cmp(&vals[j]));
    let vecs = order.map(|k| {
        let e = [v[0][k], v[1][k], v[2][k]];
        let n = norm(e);
        if n > 0.0 { scale(e, 1.0 / n) } else { e }
    });
    (order.map(|k| vals[k]), vecs)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eigen_of_a_rotated_diagonal_matrix() {
        // R diag(1, 4, 9) Rᵀ for a rotation about (1,1,1).
        let (s, c) = (0.3f64.sin(), 0.3f64.cos());
        let k = scale([1.0, 1.0, 1.0], 1.0 / 3f64.sqrt());
        let kx = [[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]];
        let mut r = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                let kk: f64 = (0..3).map(|m| kx[i][m] * kx[m][j]).sum();
                r[i][j] = f64::from(u8::from(i == j)) + s * kx[i][j] + (1.0 - c) * kk;
            }
        }
        let d = [1.0, 4.0, 9.0];
        let mut a = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                a[i][j] = (0..3).map(|m| r[i][m] * d[m] * r[j][m]).sum();
            }
        }
        let (vals, vecs) = sym_eigen(a);
        for (i, want) in d.iter().enumerate() {
            assert!((vals[i] - want).abs() < 1e-12, "{vals:?}");
            let col = [r[0][i], r[1][i], r[2][i]];
            assert!((dot(vecs[i], col).abs() - 1.0).abs() < 1e-12);
        }
    }
}
