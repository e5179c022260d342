//! Property test (issue 23, "never refuse a valid die"): the same die at three triangle
//! densities and open or closed at its base is accepted, and gives a valid, crossing-free solid
//! whose intaglio keeps the die out of the material — a die meshed by other software differs
//! from ours in exactly these ways. The densities are the sample case's die (11k faces) split
//! 1 → 4 once and twice (45k, 178k faces: the surface unchanged, every margin point still on it),
//! each also closed by a fan over its open base (as lab software exports a die).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use crownsmith_mesh::topology::boundary_loops;
use crownsmith_mesh::{ReadLimits, TriMesh};
use crownsmith_model::{Model, ModelOptions};
use crownsmith_pipeline::{Options, Pipeline, load_case};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// Every triangle split in four at its edge midpoints (shared midpoints: stays manifold).
fn subdivide(mesh: &TriMesh) -> TriMesh {
    let mut positions = mesh.positions.clone();
    let mut mid = std::collections::HashMap::new();
    let mut at = |a: u32, b: u32, positions: &mut Vec<[f32; 3]>| -> u32 {
        *mid.entry((a.min(b), a.max(b))).or_insert_with(|| {
            let (p, q) = (positions[a as usize], positions[b as usize]);
            positions.push([0, 1, 2].map(|k| 0.5 * (p[k] + q[k])));
            (positions.len() - 1) as u32
        })
    };
    let mut faces = Vec::with_capacity(4 * mesh.faces.len());
    for &[a, b, c] in &mesh.faces {
        let (ab, bc, ca) = (
            at(a, b, &mut positions),
            at(b, c, &mut positions),
            at(c, a, &mut positions),
        );
        faces.extend([[a, ab, ca], [ab, b, bc], [ca, bc, c], [ab, bc, ca]]);
    }
    TriMesh { positions, faces }
}

/// The die with every boundary loop closed by a fan at the loop's centroid (a closed die).
fn close(mesh: &TriMesh) -> TriMesh {
    let mut out = mesh.clone();
    for lp in boundary_loops(mesh) {
        let n = lp.len() as f32;
        let c = lp.iter().fold([0.0f32; 3], |s, &v| {
            let p = mesh.positions[v as usize];
            [s[0] + p[0] / n, s[1] + p[1] / n, s[2] + p[2] / n]
        });
        out.positions.push(c);
        let ci = (out.positions.len() - 1) as u32;
        // The fan runs against the loop's faces, so the shared edges cancel.
        for k in 0..lp.len() {
            out.faces.push([lp[(k + 1) % lp.len()], lp[k], ci]);
        }
    }
    out
}

#[test]
fn the_sample_die_at_three_densities_open_and_closed_gives_a_seated_valid_crown() {
    let dir = root().join("models/default");
    if !dir.join("manifest.json").is_file() {
        eprintln!("skipped: models/default is not present");
        return;
    }
    let model = Model::load(&dir, &ModelOptions::default()).expect("models/default");
    let pipeline = Pipeline::new(Arc::new(model));
    let base = load_case(
        &root().join("tests/data/sample_case"),
        &ReadLimits::default(),
    )
    .expect("sample case");
    assert!(
        !boundary_loops(&base.die).is_empty(),
        "the sample die is open at its base"
    );
    let mut dies = vec![base.die.clone()];
    dies.push(subdivide(&dies[0]));
    dies.push(subdivide(&dies[1]));
    for die in dies {
        for closed in [false, true] {
            let die = if closed { close(&die) } else { die.clone() };
            assert_eq!(boundary_loops(&die).is_empty(), closed);
            let faces = die.faces.len();
            let mut case = base.clone();
            case.die = die;
            let crown = pipeline
                .generate(&case, &Options::default())
                .unwrap_or_else(|e| panic!("{faces}-face die (closed {closed}) refused: {e}"));
            let qa = crown.qa.expect("qa");
            let what = format!("{faces}-face die (closed {closed})");
            let solid = qa.solid.expect("a solid");
            assert!(solid.is_valid(), "{what}: {solid:?}");
            assert_eq!(solid.self_intersections, 0, "{what}");
            let fit = qa.margin_fit.expect("margin fit");
            assert!(fit.max < 0.02, "{what}: margin {fit:?}");
            let c = qa.die_clearance.expect("die clearance");
            eprintln!(
                "{what}: die clearance min {:.3} mm, {:.2} % inside, median {:.3} mm",
                c.min_mm,
                100.0 * c.share_inside,
                c.median_mm
            );
            assert!(
                c.share_inside <= 0.01,
                "{what}: {:.2} % of the die inside the material",
                100.0 * c.share_inside
            );
        }
    }
}
