//! [`Surface`]: the die as f64 positions with vertex adjacency, normals and boundary flags.

use crownsmith_mesh::TriMesh;

use crate::geom::{V3, add, cross, norm, normalized, sub, to_f64};

/// The working copy of a die: `#V` f64 positions (mm, the die's frame), faces, the vertex 1-ring
/// as a compressed row list, area-weighted unit vertex normals (oriented outward: away from the
/// centroid on average, whatever the winding) and a boundary flag per vertex.
pub(crate) struct Surface {
    pub pos: Vec<V3>,
    pub faces: Vec<[u32; 3]>,
    nbr_start: Vec<usize>,
    nbr: Vec<u32>,
    vf_start: Vec<usize>,
    vf: Vec<u32>,
    pub normals: Vec<V3>,
    pub boundary: Vec<bool>,
    /// Median edge length, mm.
    pub median_edge: f64,
}

impl Surface {
    pub fn new(mesh: &TriMesh) -> Surface {
        let pos: Vec<V3> = mesh.positions.iter().map(|&p| to_f64(p)).collect();
        let n = pos.len();
        let faces = mesh.faces.clone();
        let mut edges: Vec<(u32, u32)> = Vec::with_capacity(faces.len() * 3);
        let mut normals = vec![[0.0; 3]; n];
        let mut vf_count = vec![0usize; n + 1];
        for f in &faces {
            let [a, b, c] = *f;
            for (u, v) in [(a, b), (b, c), (c, a)] {
                edges.push((u.min(v), u.max(v)));
            }
            let (pa, pb, pc) = (pos[a as usize], pos[b as usize], pos[c as usize]);
            let fnrm = cross(sub(pb, pa), sub(pc, pa));
            for &i in f {
                normals[i as usize] = add(normals[i as usize], fnrm);
                vf_count[i as usize + 1] += 1;
            }
        }
        for nrm in &mut normals {
            *nrm = normalized(*nrm).unwrap_or([0.0; 3]);
        }
        // inward winding (a flipped export) would turn every crest into a groove: make the
        // normals point away from the centroid on average
        if n > 0 {
            let c = pos.iter().fold([0.0; 3], |a, p| add(a, *p));
            let c = [c[0] / n as f64, c[1] / n as f64, c[2] / n as f64];
            let outward: f64 = pos
                .iter()
                .zip(&normals)
                .map(|(p, nn)| crate::geom::dot(sub(*p, c), *nn))
                .sum();
            if outward < 0.0 {
                for nn in &mut normals {
                    *nn = [-nn[0], -nn[1], -nn[2]];
                }
            }
        }
        edges.sort_unstable();
        let mut boundary = vec![false; n];
        let mut unique: Vec<(u32, u32)> = Vec::with_capacity(edges.len() / 2 + 1);
        let mut i = 0;
        while i < edges.len() {
            let mut j = i + 1;
            while j < edges.len() && edges[j] == edges[i] {
                j += 1;
            }
            if j - i == 1 {
                boundary[edges[i].0 as usize] = true;
                boundary[edges[i].1 as usize] = true;
            }
            unique.push(edges[i]);
            i = j;
        }
        let mut lengths: Vec<f64> = unique
            .iter()
            .map(|&(u, v)| norm(sub(pos[u as usize], pos[v as usize])))
            .collect();
        let median_edge = if lengths.is_empty() {
            0.0
        } else {
            let m = lengths.len() / 2;
            *lengths.select_nth_unstable_by(m, f64::total_cmp).1
        };
        let mut deg = vec![0usize; n + 1];
        for &(u, v) in &unique {
            deg[u as usize + 1] += 1;
            deg[v as usize + 1] += 1;
        }
        for k in 0..n {
            deg[k + 1] += deg[k];
        }
        let nbr_start = deg.clone();
        let mut fill = deg;
        let mut nbr = vec![0u32; unique.len() * 2];
        for &(u, v) in &unique {
            nbr[fill[u as usize]] = v;
            fill[u as usize] += 1;
            nbr[fill[v as usize]] = u;
            fill[v as usize] += 1;
        }
        for k in 0..n {
            vf_count[k + 1] += vf_count[k];
        }
        let vf_start = vf_count.clone();
        let mut vfill = vf_count;
        let mut vf = vec![0u32; faces.len() * 3];
        for (fi, f) in faces.iter().enumerate() {
            for &i in f {
                vf[vfill[i as usize]] = fi as u32;
                vfill[i as usize] += 1;
            }
        }
        Surface {
            pos,
            faces,
            nbr_start,
            nbr,
            vf_start,
            vf,
            normals,
            boundary,
            median_edge,
        }
    }

    /// The 1-ring of vertex `i`.
    pub fn neighbours(&self, i: usize) -> &[u32] {
        &self.nbr[self.nbr_start[i]..self.nbr_start[i + 1]]
    }

    /// Faces incident to vertex `i`.
    pub fn vertex_faces(&self, i: usize) -> &[u32] {
        &self.vf[self.vf_start[i]..self.vf_start[i + 1]]
    }

    /// Vertices reached from `seed` over mesh edges while staying within `radius` mm (straight
    /// line) of `seed`. `stamp`/`mark` is a reusable visited set (`mark.len() == #V`).
    pub fn ball(&self, seed: usize, radius: f64, mark: &mut [u32], stamp: u32, out: &mut Vec<u32>) {
        out.clear();
        let c = self.pos[seed];
        let r2 = radius * radius;
        out.push(seed as u32);
        mark[seed] = stamp;
        let mut head = 0;
        while head < out.len() {
            let v = out[head] as usize;
            head += 1;
            for &w in self.neighbours(v) {
                let wi = w as usize;
                if mark[wi] == stamp {
                    continue;
                }
                mark[wi] = stamp;
                let d = sub(self.pos[wi], c);
                if d[0] * d[0] + d[1] * d[1] + d[2] * d[2] <= r2 {
                    out.push(w);
                }
            }
        }
    }
}
