//! Rigid transforms (rotation + translation), f64.

/// `p' = R p + t`. `rotation` is row-major and orthonormal with determinant +1 (not checked
/// on construction; see [`RigidTransform::is_rigid`]). Units follow the points (mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigidTransform {
    /// Row-major rotation matrix.
    pub rotation: [[f64; 3]; 3],
    /// Translation, mm.
    pub translation: [f64; 3],
}

impl Default for RigidTransform {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl RigidTransform {
    /// The identity.
    pub const IDENTITY: RigidTransform = RigidTransform {
        rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        translation: [0.0; 3],
    };

    /// Rotation about a unit `axis` by `angle` radians (Rodrigues), then translation.
    pub fn from_axis_angle(axis: [f64; 3], angle: f64, translation: [f64; 3]) -> RigidTransform {
        let l = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
        let [x, y, z] = if l > 0.0 {
            [axis[0] / l, axis[1] / l, axis[2] / l]
        } else {
            [0.0, 0.0, 1.0]
        };
        let (s, c) = angle.sin_cos();
        let t = 1.0 - c;
        RigidTransform {
            rotation: [
                [t * x * x + c, t * x * y - s * z, t * x * z + s * y],
                [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
                [t * x * z - s * y, t * y * z + s * x, t * z * z + c],
            ],
            translation,
        }
    }

    /// Apply to a point.
    pub fn point(&self, p: [f64; 3]) -> [f64; 3] {
        let r = &self.rotation;
        let t = &self.translation;
        [
            r[0][0] * p[0] + r[0][1] * p[1] + r[0][2] * p[2] + t[0],
            r[1][0] * p[0] + r[1][1] * p[1] + r[1][2] * p[2] + t[1],
            r[2][0] * p[0] + r[2][1] * p[1] + r[2][2] * p[2] + t[2],
        ]
    }

    /// Apply to a direction (rotation only).
    pub fn direction(&self, d: [f64; 3]) -> [f64; 3] {
        let r = &self.rotation;
        [
            r[0][0] * d[0] + r[0][1] * d[1] + r[0][2] * d[2],
            r[1][0] * d[0] + r[1][1] * d[1] + r[1][2] * d[2],
            r[2][0] * d[0] + r[2][1] * d[1] + r[2][2] * d[2],
        ]
    }

    /// Apply to f32 points in place.
    pub fn apply_points(&self, pts: &mut [[f32; 3]]) {
        for p in pts {
            *p = self.point(p.map(f64::from)).map(|v| v as f32);
        }
    }

    /// Apply to f32 directions in place.
    pub fn apply_directions(&self, dirs: &mut [[f32; 3]]) {
        for d in dirs {
            *d = self.direction(d.map(f64::from)).map(|v| v as f32);
        }
    }

    /// The inverse transform (`Rᵀ`, `−Rᵀ t`).
    pub fn inverse(&self) -> RigidTransform {
        let r = &self.rotation;
        let rt = [
            [r[0][0], r[1][0], r[2][0]],
            [r[0][1], r[1][1], r[2][1]],
            [r[0][2], r[1][2], r[2][2]],
        ];
        let inv = RigidTransform {
            rotation: rt,
            translation: [0.0; 3],
        };
        let t = inv.direction(self.translation);
        RigidTransform {
            rotation: rt,
            translation: [-t[0], -t[1], -t[2]],
        }
    }

    /// `self ∘ other` (apply `other` first).
    pub fn compose(&self, other: &RigidTransform) -> RigidTransform {
        let mut rot = [[0.0; 3]; 3];
        for (i, row) in rot.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = (0..3)
                    .map(|k| self.rotation[i][k] * other.rotation[k][j])
                    .sum();
            }
        }
        RigidTransform {
            rotation: rot,
            translation: self.point(other.translation),
        }
    }

    /// True when the rotation is orthonormal with determinant +1 (to `tol`).
    pub fn is_rigid(&self, tol: f64) -> bool {
        let r = &self.rotation;
        for i in 0..3 {
            for j in 0..3 {
                let d: f64 = (0..3).map(|k| r[i][k] * r[j][k]).sum();
                if (d - if i == j { 1.0 } else { 0.0 }).abs() > tol {
                    return false;
                }
            }
        }
        let det = r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1])
            - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
            + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0]);
        (det - 1.0).abs() <= tol
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inverse_and_compose() {
        let t = RigidTransform::from_axis_angle([1.0, 2.0, 0.5], 0.7, [3.0, -1.0, 2.0]);
        assert!(t.is_rigid(1e-12));
        let p = [0.3, -4.0, 9.0];
        let back = t.inverse().point(t.point(p));
        for d in 0..3 {
            assert!((back[d] - p[d]).abs() < 1e-12);
        }
        let id = t.compose(&t.inverse());
        assert!(id.is_rigid(1e-12));
        assert!(id.translation.iter().all(|v| v.abs() < 1e-12));
    }
}
