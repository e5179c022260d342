//! Plain geometry types: [`TriMesh`], [`PointCloud`], [`Aabb`].

use crate::MeshError;

/// An indexed triangle mesh.
///
/// `positions` is `#V × 3` f32 in millimetres (the frame is the caller's; usually the scanner
/// frame); `faces` is `#F × 3` u32 vertex indices. Counter-clockwise winding seen from outside is
/// outward (positive signed volume for a closed mesh). A mesh with no faces is a point set.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TriMesh {
    /// Vertex positions, mm.
    pub positions: Vec<[f32; 3]>,
    /// Triangles as vertex indices.
    pub faces: Vec<[u32; 3]>,
}

impl TriMesh {
    /// Build a mesh, checking that every index is in range and every coordinate is finite.
    ///
    /// # Errors
    /// [`MeshError::IndexOutOfRange`] or [`MeshError::NonFinite`] (with source name `"mesh"`).
    pub fn new(positions: Vec<[f32; 3]>, faces: Vec<[u32; 3]>) -> Result<Self, MeshError> {
        let mesh = TriMesh { positions, faces };
        mesh.validate("mesh")?;
        Ok(mesh)
    }

    /// Check indices and coordinates; `source_name` names the input in the error.
    ///
    /// # Errors
    /// [`MeshError::IndexOutOfRange`] or [`MeshError::NonFinite`].
    pub fn validate(&self, source_name: &str) -> Result<(), MeshError> {
        check_finite(&self.positions, source_name)?;
        let n = self.positions.len();
        for (fi, f) in self.faces.iter().enumerate() {
            for &i in f {
                if i as usize >= n {
                    return Err(MeshError::IndexOutOfRange {
                        source_name: source_name.to_string(),
                        face: fi,
                        index: i64::from(i),
                        vertex_count: n,
                    });
                }
            }
        }
        Ok(())
    }

    /// Number of vertices.
    pub fn vertex_count(&self) -> usize {
        self.positions.len()
    }

    /// Number of triangles.
    pub fn face_count(&self) -> usize {
        self.faces.len()
    }

    /// True when there is no vertex.
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// Axis-aligned bounding box of the vertices (`None` when empty).
    pub fn aabb(&self) -> Option<Aabb> {
        Aabb::from_points(&self.positions)
    }

    /// The three corner positions of face `f` as f64.
    pub fn triangle(&self, f: usize) -> [[f64; 3]; 3] {
        let [a, b, c] = self.faces[f];
        [
            to_f64(self.positions[a as usize]),
            to_f64(self.positions[b as usize]),
            to_f64(self.positions[c as usize]),
        ]
    }

    /// Reverse the winding of every triangle (flips the orientation).
    pub fn flip(&mut self) {
        for f in &mut self.faces {
            f.swap(1, 2);
        }
    }

    /// Drop vertices that no face uses and renumber the faces. Returns the old index of each kept
    /// vertex.
    pub fn remove_unreferenced_vertices(&mut self) -> Vec<u32> {
        let mut map = vec![u32::MAX; self.positions.len()];
        let mut kept = Vec::new();
        for f in &mut self.faces {
            for i in f.iter_mut() {
                let old = *i as usize;
                if map[old] == u32::MAX {
                    map[old] = kept.len() as u32;
                    kept.push(old as u32);
                }
                *i = map[old];
            }
        }
        self.positions = kept.iter().map(|&o| self.positions[o as usize]).collect();
        kept
    }
}

/// Points with optional unit normals.
///
/// `positions` is `#P × 3` f32, mm; `normals`, when present, has the same length and holds unit
/// vectors in the same frame.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PointCloud {
    /// Point positions, mm.
    pub positions: Vec<[f32; 3]>,
    /// Unit normals, one per point, if known.
    pub normals: Option<Vec<[f32; 3]>>,
}

impl PointCloud {
    /// Number of points.
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// True when there is no point.
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }
}

/// Axis-aligned bounding box, mm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    /// Minimum corner.
    pub min: [f64; 3],
    /// Maximum corner.
    pub max: [f64; 3],
}

impl Aabb {
    /// Box of a set of points (`None` when empty).
    pub fn from_points(points: &[[f32; 3]]) -> Option<Aabb> {
        let first = to_f64(*points.first()?);
        let mut b = Aabb {
            min: first,
            max: first,
        };
        for p in points {
            for d in 0..3 {
                let v = f64::from(p[d]);
                b.min[d] = b.min[d].min(v);
                b.max[d] = b.max[d].max(v);
            }
        }
        Some(b)
    }

    /// Side lengths.
    pub fn extent(&self) -> [f64; 3] {
        [
            self.max[0] - self.min[0],
            self.max[1] - self.min[1],
            self.max[2] - self.min[2],
        ]
    }

    /// Length of the diagonal.
    pub fn diagonal(&self) -> f64 {
        let e = self.extent();
        (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt()
    }

    /// Centre point.
    pub fn center(&self) -> [f64; 3] {
        [
            0.5 * (self.min[0] + self.max[0]),
            0.5 * (self.min[1] + self.max[1]),
            0.5 * (self.min[2] + self.max[2]),
        ]
    }
}

pub(crate) fn to_f64(p: [f32; 3]) -> [f64; 3] {
    [f64::from(p[0]), f64::from(p[1]), f64::from(p[2])]
}

pub(crate) fn check_finite(points: &[[f32; 3]], source_name: &str) -> Result<(), MeshError> {
    for (i, p) in points.iter().enumerate() {
        if let Some(v) = p.iter().find(|v| !v.is_finite()) {
            return Err(MeshError::NonFinite {
                source_name: source_name.to_string(),
                vertex: i,
                value: v.to_string(),
            });
        }
    }
    Ok(())
}

/// Small vector helpers used across the crate (f64).
pub(crate) mod v3 {
    pub fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
        [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
    }
    pub fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    }
    pub fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
        a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    }
    pub fn norm(a: [f64; 3]) -> f64 {
        dot(a, a).sqrt()
    }
}
