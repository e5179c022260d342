//! Marching-cubes case tables, generated once at first use from the cube's geometry.
//!
//! Rather than embedding the classic 256 × 16 triangle table, the table is derived: for each of
//! the 256 inside/outside corner configurations, the crossed edges of each cube face are joined
//! into segments with one fixed rule for ambiguous faces (*inside corners are separated*), the
//! segments form closed loops on the cube surface, and each loop is triangulated. Because the
//! rule on a face depends only on that face's four corner states, two cells sharing a face always
//! agree there, so the surface has no cracks. A loop is triangulated as a fan whose diagonals
//! never join two vertices lying on one cube face (such a diagonal could be shared with the
//! neighbouring cell and make an edge non-manifold); when no fan qualifies, the loop gets a
//! centre vertex. Loops are wound so that triangle normals point from inside (value < level) to
//! outside.
//!
//! Numbering: corner `c` has offset `(c & 1, (c >> 1) & 1, (c >> 2) & 1)` in (x, y, z); edge
//! `4·a + m` runs along axis `a` from the `m`-th corner (ascending) whose bit `a` is clear.

use std::sync::OnceLock;

/// Corner offsets (x, y, z) of the 8 cube corners.
pub const CORNERS: [[usize; 3]; 8] = {
    let mut c = [[0usize; 3]; 8];
    let mut i = 0;
    while i < 8 {
        c[i] = [i & 1, (i >> 1) & 1, (i >> 2) & 1];
        i += 1;
    }
    c
};

/// The 12 edges as (corner from, corner to, axis), `to = from + unit(axis)`.
pub const EDGES: [(u8, u8, u8); 12] = {
    let mut e = [(0u8, 0u8, 0u8); 12];
    let mut n = 0;
    let mut a = 0;
    while a < 3 {
        let mut c = 0;
        while c < 8 {
            if c & (1 << a) == 0 {
                e[n] = (c as u8, (c | (1 << a)) as u8, a as u8);
                n += 1;
            }
            c += 1;
        }
        a += 1;
    }
    e
};

/// One polygon of a case: its loop (edge ids) and triangles. Vertex code 12 is the polygon's
/// centre vertex (present when `center` is true).
#[derive(Debug, Clone, Default)]
pub struct Polygon {
    /// Edge ids around the loop, in outward winding order.
    pub edges: Vec<u8>,
    /// Triangles as vertex codes (edge ids, or 12 for the centre).
    pub triangles: Vec<[u8; 3]>,
    /// Whether the triangulation uses a centre vertex.
    pub center: bool,
}

/// The table: for each configuration (bit `c` set when corner `c` is inside), its polygons.
pub fn table() -> &'static [Vec<Polygon>; 256] {
    static TABLE: OnceLock<Box<[Vec<Polygon>; 256]>> = OnceLock::new();
    TABLE.get_or_init(build)
}

fn edge_between(a: u8, b: u8) -> u8 {
    EDGES
        .iter()
        .position(|&(f, t, _)| (f == a && t == b) || (f == b && t == a))
        .map_or(u8::MAX, |p| p as u8)
}

/// The six faces: corner cycles counter-clockwise seen from outside the cube.
fn faces() -> [[u8; 4]; 6] {
    let mut out = [[0u8; 4]; 6];
    let mut n = 0;
    for a in 0..3usize {
        let (b, c) = ((a + 1) % 3, (a + 2) % 3);
        for side in 0..2usize {
            let corner = |ub: usize, uc: usize| ((side << a) | (ub << b) | (uc << c)) as u8;
            let cyc = [corner(0, 0), corner(1, 0), corner(1, 1), corner(0, 1)];
            // (b, c, a) is right-handed, so this cycle is CCW seen from +a; reverse for the −a side.
            out[n] = if side == 1 {
                cyc
            } else {
                [cyc[0], cyc[3], cyc[2], cyc[1]]
            };
            n += 1;
        }
    }
    out
}

fn build() -> Box<[Vec<Polygon>; 256]> {
    let faces = faces();
    let mut faces_of_edge = [[u8::MAX; 2]; 12];
    for (fi, f) in faces.iter().enumerate() {
        for m in 0..4 {
            let e = edge_between(f[m], f[(m + 1) % 4]) as usize;
            let slot = if faces_of_edge[e][0] == u8::MAX { 0 } else { 1 };
            faces_of_edge[e][slot] = fi as u8;
        }
    }
    let share_face = |a: u8, b: u8| {
        let (fa, fb) = (faces_of_edge[a as usize], faces_of_edge[b as usize]);
        fa.iter().any(|x| fb.contains(x))
    };
    let mut table: Box<[Vec<Polygon>; 256]> = Box::new(std::array::from_fn(|_| Vec::new()));
    for cfg in 0..256usize {
        let inside = |c: u8| cfg & (1 << c) != 0;
        // Directed segments from the exit edge of each inside run to its entry edge.
        let mut next = [u8::MAX; 12];
        for f in &faces {
            let states: Vec<bool> = f.iter().map(|&c| inside(c)).collect();
            if states.iter().all(|&s| s) || states.iter().all(|&s| !s) {
                continue;
            }
            for m in 0..4 {
                // a run starts at m when m is inside and m−1 is outside
                if states[m] && !states[(m + 3) % 4] {
                    let e_in = edge_between(f[(m + 3) % 4], f[m]);
                    let mut last = m;
                    while states[(last + 1) % 4] {
                        last = (last + 1) % 4;
                    }
                    let e_out = edge_between(f[last], f[(last + 1) % 4]);
                    next[e_out as usize] = e_in;
                }
            }
        }
        let mut seen = [false; 12];
        for start in 0..12u8 {
            if next[start as usize] == u8::MAX || seen[start as usize] {
                continue;
            }
            let mut lp = Vec::new();
            let mut e = start;
            while !seen[e as usize] {
                seen[e as usize] = true;
                lp.push(e);
                e = next[e as usize];
            }
            // The loop runs counter-clockwise around the inside region seen from outside the
            // cube, which makes the right-hand normal point into the inside: reverse it.
            lp.reverse();
            table[cfg].push(triangulate(lp, &share_face));
        }
    }
    table
}

fn triangulate(lp: Vec<u8>, share_face: &impl Fn(u8, u8) -> bool) -> Polygon {
    let k = lp.len();
    for apex in 0..k {
        let ok = (2..k - 1).all(|s| !share_face(lp[apex], lp[(apex + s) % k]));
        if ok {
            let triangles = (1..k - 1)
                .map(|s| [lp[apex], lp[(apex + s) % k], lp[(apex + s + 1) % k]])
                .collect();
            return Polygon {
                edges: lp,
                triangles,
                center: false,
            };
        }
    }
    let triangles = (0..k).map(|s| [12, lp[s], lp[(s + 1) % k]]).collect();
    Polygon {
        edges: lp,
        triangles,
        center: true,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_configuration_has_closed_loops() {
        let t = table();
        assert!(t[0].is_empty() && t[255].is_empty());
        for (cfg, polys) in t.iter().enumerate() {
            let crossed = EDGES
                .iter()
                .filter(|&&(a, b, _)| ((cfg >> a) & 1) != ((cfg >> b) & 1))
                .count();
            let used: usize = polys.iter().map(|p| p.edges.len()).sum();
            assert_eq!(
                crossed, used,
                "configuration {cfg}: every crossed edge in exactly one loop"
            );
            for p in polys {
                assert!(p.edges.len() >= 3, "configuration {cfg}");
            }
        }
    }

    #[test]
    fn complement_reverses_orientation() {
        // Swapping inside and outside must give the same loops with opposite winding (up to the
        // ambiguous-face rule, which is not symmetric): check on the unambiguous single-corner cases.
        let t = table();
        for c in 0..8 {
            let a = &t[1 << c][0].edges;
            let b = &t[255 ^ (1 << c)][0].edges;
            let mut rb = b.clone();
            rb.reverse();
            let pos = rb.iter().position(|e| *e == a[0]).unwrap();
            rb.rotate_left(pos);
            assert_eq!(a, &rb);
        }
    }
}
