"""Tests of the procedural generator (and the shared dentition / preparation code)."""

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from crownsmith_train.context import ContextSpec, build_context
from crownsmith_train.data.case_io import Case, read_case, write_case
from crownsmith_train.data.dentition import bite_offset, occlusal_samples
from crownsmith_train.data.procedural import generate_case, make_dentition
from crownsmith_train.geometry import polyline_segment_lengths


def boundary_vertices(faces: np.ndarray) -> np.ndarray:
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    uniq, count = np.unique(e, axis=0, return_counts=True)
    return np.unique(uniq[count == 1])


def distance_to_polyline(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    a, b = poly, np.roll(poly, -1, axis=0)
    ab = b - a
    t = np.clip(np.einsum("pij,ij->pi", points[:, None] - a[None], ab) / np.einsum("ij,ij->i", ab, ab), 0, 1)
    proj = a[None] + t[..., None] * ab[None]
    return np.min(np.linalg.norm(points[:, None] - proj, axis=2), axis=1)


FDIS = [36, 46, 11, 23, 14, 27, 32, 45]


@pytest.fixture(scope="module")
def cases() -> dict[int, Case]:
    return {f: generate_case(f, seed=5 + f) for f in FDIS}


def test_deterministic():
    a, b = generate_case(36, seed=3), generate_case(36, seed=3)
    assert np.array_equal(a.master.vertices, b.master.vertices)
    assert np.array_equal(a.margin, b.margin)
    c = generate_case(36, seed=4)
    assert not np.array_equal(a.margin.shape, c.margin.shape) or not np.allclose(a.margin, c.margin)


@pytest.mark.parametrize("fdi", FDIS)
def test_margin_line(cases, fdi):
    m = cases[fdi].margin
    assert m.shape[0] >= 16
    seg = polyline_segment_lengths(m, closed=True)
    assert 0.2 <= seg.min() and seg.max() <= 0.5
    assert seg.std() < 0.05  # equal spacing, closed


@pytest.mark.parametrize("fdi", FDIS)
def test_crown_gt_is_open_shell_bounded_by_margin(cases, fdi):
    c = cases[fdi]
    gt = c.crown_gt
    b = boundary_vertices(gt.faces)
    assert len(b) == 128  # one boundary loop: the margin row
    assert distance_to_polyline(gt.vertices[b], c.margin).max() < 0.05
    # outward: normals point away from the crown's centre above the margin
    centre = gt.vertices.mean(axis=0)
    out = np.einsum("ij,ij->i", gt.normals, gt.vertices - centre)
    assert np.mean(out > 0) > 0.95
    # the crown rises from the margin toward the antagonist (several mm)
    assert 4.0 < np.ptp(gt.vertices, axis=0).max() < 14.0


@pytest.mark.parametrize("fdi", FDIS)
def test_die_is_a_reduced_stump_carrying_the_margin(cases, fdi):
    c = cases[fdi]
    die = c.die.vertices
    tree = cKDTree(die)
    d, _ = tree.query(c.margin)
    assert d.max() < 0.2  # the margin lies on the die
    # reduction: the die top is 1.3–2.5 mm below the crown's outer surface, the die is inside it
    mi = build_context(c)
    gz = mi.frame.to_model(c.crown_gt.vertices)[:, 2] / 0.1
    dz = mi.frame.to_model(die)[:, 2] / 0.1
    assert 1.2 < gz.max() - dz.max() < 3.5
    dgt, _ = cKDTree(c.crown_gt.vertices).query(die[dz > dz.max() - 1.0])
    assert np.median(dgt) > 0.8


def test_bite_gap_and_no_penetration():
    upper, lower = make_dentition(seed=21)
    gap = 0.07
    dy = bite_offset(upper, lower, gap)
    moved = [t.translated(np.array([0.0, dy, 0.0])) for t in upper]
    up, _ = occlusal_samples(moved, n_theta=160, n_phi=80)
    lo, lo_own = occlusal_samples(lower, n_theta=160, n_phi=80)
    d, j = cKDTree(lo).query(up)
    assert gap - 0.02 < d.min() < gap + 0.02
    for k, t in enumerate(lower):
        assert not np.any(t.inside(up[d < 1.0], margin_mm=0.005))


def test_case_round_trips_through_case_io(cases, tmp_path: Path):
    c = cases[36]
    write_case(c, tmp_path / "c")
    back = read_case(tmp_path / "c")
    assert back.tooth_fdi == 36 and "procedural" in back.provenance
    np.testing.assert_allclose(back.margin, c.margin)
    mi = build_context(back)
    assert mi.context.shape == (2048, 6) and np.all(np.isfinite(mi.context))


@pytest.mark.parametrize("fdi", FDIS)
def test_master_contains_die_and_antagonist_is_other_jaw(cases, fdi):
    c = cases[fdi]
    n = c.die.vertices.shape[0]
    assert np.array_equal(c.master.vertices[-n:], c.die.vertices)
    mi = build_context(c)
    antag_z = mi.frame.to_model(c.antagonist.vertices)[:, 2]
    assert np.median(antag_z) > 0  # the antagonist jaw is on the occlusal side


def test_augmentation_ranges_and_similarity(cases):
    from crownsmith_train.data.augment import augment_case

    c = cases[46]
    a = augment_case(c, seed=9)
    b = augment_case(c, seed=9)
    assert np.array_equal(a.master.vertices, b.master.vertices)
    info = a.extra["augmentation"]
    assert all(abs(t) <= 0.2 for t in info["translation_mm"])
    assert 0.8 <= info["scale"] <= 1.2
    assert all(abs(r) <= 0.35 for r in info["euler_xyz_rad"])
    s = info["scale"]
    # a similarity: distances scale by s, the margin centroid moves by the translation only
    i, j = 10, 4000
    d0 = np.linalg.norm(c.master.vertices[i] - c.master.vertices[j])
    d1 = np.linalg.norm(a.master.vertices[i] - a.master.vertices[j])
    assert d1 == pytest.approx(s * d0, rel=1e-9)
    np.testing.assert_allclose(a.margin.mean(0) - c.margin.mean(0), info["translation_mm"], atol=1e-9)
    # normals stay unit and rotate with the setup
    assert np.allclose(np.linalg.norm(a.crown_gt.normals, axis=1), 1.0)
    # the model-frame margin is the original one scaled by s (frame is similarity-invariant)
    # the legacy frame is similarity-covariant; crop_tangent is not under scaling (the 14 mm crop then holds
    # other vertices, so the crop's principal axis moves)
    legacy = ContextSpec(lingual_reference="master_all")
    np.testing.assert_allclose(build_context(a, legacy).margin, s * build_context(c, legacy).margin, atol=2e-5)
    # crop_tangent is covariant under rigid motions (the crop moves with the case)
    from crownsmith_train.geometry import rotation_matrix

    r = c.transformed(rotation_matrix(np.array([0.3, -0.2, 0.5])), np.array([4.0, -2.0, 7.0]), 1.0)
    np.testing.assert_allclose(build_context(r).margin, build_context(c).margin, atol=2e-5)
    np.testing.assert_allclose(build_context(r).context, build_context(c).context, atol=2e-5)
    # different seeds differ
    assert not np.allclose(augment_case(c, seed=10).margin, a.margin)


def test_generate_data_command(tmp_path: Path):
    import json

    from crownsmith_train.data.generate import main

    out = tmp_path / "gen"
    rc = main(["--source", "procedural", "--n", "2", "--seed", "5", "--fdi", "36,11", "--out", str(out),
               "--augment", "1", "--quiet"])
    assert rc == 0
    index = json.loads((out / "index.json").read_text())
    ids = [e["case_id"] for e in index["cases"]]
    assert ids == ["procedural-36-5", "procedural-36-5-aug0", "procedural-11-6", "procedural-11-6-aug0"]
    for cid in ids:
        assert read_case(out / cid).crown_gt is not None


def test_generate_data_jobs_do_not_change_the_cases(tmp_path: Path):
    from crownsmith_train.data.generate import main

    outs = []
    for jobs in (1, 2):
        out = tmp_path / f"jobs{jobs}"
        assert main(["--source", "procedural", "--n", "3", "--seed", "7", "--fdi", "36,11,24", "--out", str(out),
                     "--augment", "1", "--jobs", str(jobs), "--quiet"]) == 0
        outs.append(out)
    assert (outs[0] / "index.json").read_text() == (outs[1] / "index.json").read_text()
    files = sorted(p.relative_to(outs[0]) for p in outs[0].rglob("*") if p.is_file())
    assert len(files) > 6
    for f in files:
        assert (outs[0] / f).read_bytes() == (outs[1] / f).read_bytes(), f
    assert main(["--source", "procedural", "--n", "1", "--out", str(tmp_path / "x"), "--jobs", "0"]) == 2


def test_generate_data_rejects_bad_fdi_and_missing_ssm(tmp_path: Path, capsys):
    from crownsmith_train.data.generate import main

    with pytest.raises(SystemExit):
        main(["--source", "procedural", "--n", "1", "--fdi", "18", "--out", str(tmp_path)])
    rc = main(["--source", "ssm", "--n", "1", "--out", str(tmp_path / "x"), "--ssm-dir", str(tmp_path / "nope")])
    assert rc == 1
    assert "--ssm-dir" in capsys.readouterr().err


def test_render_writes_png(cases, tmp_path: Path):
    from crownsmith_train.data.render import main

    write_case(cases[11], tmp_path / "c")
    out = tmp_path / "c.png"
    assert main(["--case", str(tmp_path / "c"), "-o", str(out), "--max-faces", "3000"]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 20000


def test_close_contacts_gives_tight_proximal_contacts():
    from crownsmith_train.data.dentition import close_contacts, proximal_depth

    upper, lower = make_dentition(seed=4)
    # disturb the spacing: one gap of 1 mm and one overlap of 0.8 mm
    lower = [t.translated(np.array([1.0, 0, 0])) if t.fdi == 36 else t for t in lower]
    lower = [t.translated(np.array([0.8, 0, 0])) if t.fdi == 44 else t for t in lower]
    fixed = close_contacts(lower, target_mm=0.02)
    depths = [proximal_depth(a, b) for a, b in zip(fixed[:-1], fixed[1:])]
    assert np.allclose(depths, 0.02, atol=0.015)
    # teeth only slide horizontally
    for a, b in zip(lower, fixed):
        assert a.origin[1] == pytest.approx(b.origin[1])


@pytest.mark.parametrize("fdi", [36, 16, 45])
def test_prepared_tooth_is_in_occlusion_without_penetration(fdi):
    from crownsmith_train.data.synth import crop_mesh
    from crownsmith_train.geometry import closest_points_on_mesh, face_normals

    c = generate_case(fdi, seed=30 + fdi)
    a = crop_mesh(c.antagonist, c.crown_gt.vertices.mean(0), 12.0)
    q, d, tri = closest_points_on_mesh(c.crown_gt.vertices, a.vertices, a.faces)
    n, _ = face_normals(a.vertices, a.faces)
    side = np.einsum("ij,ij->i", c.crown_gt.vertices - q, n[tri])
    assert 0.0 < d.min() < 0.15  # first contact ~0.05–0.1 mm (coarse antagonist mesh, 0.01 mm noise)
    assert not np.any((side < 0) & (d > 1e-3) & (d < 0.3))  # no crown vertex behind an antagonist face
