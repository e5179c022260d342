//! Surfaces the unit tests of this crate measure.

use crownsmith_mesh::TriMesh;

/// A closed, outward sphere-like surface: an octahedron split 1 → 4 `levels` times, every
/// vertex then put at `radius(u)` mm along its unit direction `u`.
pub(crate) fn octahedron_sphere(levels: usize, radius: impl Fn([f64; 3]) -> f64) -> TriMesh {
    let mut pos: Vec<[f64; 3]> = vec![
        [1.0, 0.0, 0.0],
        [-1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, -1.0, 0.0],
        [0.0, 0.0, 1.0],
        [0.0, 0.0, -1.0],
    ];
    let mut faces: Vec<[u32; 3]> = vec![
        [0, 2, 4],
        [2, 1, 4],
        [1, 3, 4],
        [3, 0, 4],
        [2, 0, 5],
        [1, 2, 5],
        [3, 1, 5],
        [0, 3, 5],
    ];
    for _ in 0..levels {
        let mut mid = std::collections::HashMap::new();
        let mut next = Vec::new();
        for f in &faces {
            let m = [(f[0], f[1]), (f[1], f[2]), (f[2], f[0])].map(|(a, b)| {
                *mid.entry((a.min(b), a.max(b))).or_insert_with(|| {
                    let (pa, pb) = (pos[a as usize], pos[b as usize]);
                    pos.push([0, 1, 2].map(|k| 0.5 * (pa[k] + pb[k])));
                    (pos.len() - 1) as u32
                })
            });
            next.extend([
                [f[0], m[0], m[2]],
                [m[0], f[1], m[1]],
                [m[2], m[1], f[2]],
                [m[0], m[1], m[2]],
            ]);
        }
        faces = next;
    }
    let positions = pos
        .iter()
        .map(|p| {
            let l = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
            let u = p.map(|x| x / l);
            let r = radius(u);
            u.map(|x| (x * r) as f32)
        })
        .collect();
    TriMesh { positions, faces }
}
