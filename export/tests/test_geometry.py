"""Tests of crownsmith_train.geometry against naive reference loops."""

import numpy as np
import pytest

from crownsmith_train import geometry as g


def naive_fps(points: np.ndarray, count: int) -> list[int]:
    pts = [tuple(map(float, p)) for p in points]
    n = len(pts)
    chosen = [0]
    run = [float("inf")] * n
    while len(chosen) < min(n, count):
        last = pts[chosen[-1]]
        for i, p in enumerate(pts):
            d = (p[0] - last[0]) ** 2 + (p[1] - last[1]) ** 2 + (p[2] - last[2]) ** 2
            run[i] = min(run[i], d)
        best, best_i = -1.0, -1
        for i in range(n):
            if i in chosen:
                continue
            if run[i] > best:  # strict: lowest index wins ties
                best, best_i = run[i], i
        chosen.append(best_i)
    return [chosen[k % len(chosen)] for k in range(count)]


def test_fps_matches_naive_loop():
    pts = np.random.default_rng(3).normal(size=(300, 3))
    assert g.farthest_point_sampling(pts, 40).tolist() == naive_fps(pts, 40)


def test_fps_ties_go_to_lowest_index_and_duplicates_are_not_repeated():
    # a grid has many equal distances; duplicates must not be chosen twice while others remain
    grid = np.stack(np.meshgrid(np.arange(4.0), np.arange(4.0), [0.0]), -1).reshape(-1, 3)
    pts = np.concatenate([grid, grid[:3]])  # 3 duplicates at the end
    idx = g.farthest_point_sampling(pts, 16)
    assert idx.tolist() == naive_fps(pts, 16)
    assert len(set(idx.tolist())) == 16
    assert idx[1] == 15  # farthest corner from (0, 0, 0) in the grid


def test_fps_cyclic_repeat_when_too_few_points():
    pts = np.random.default_rng(0).normal(size=(5, 3))
    idx = g.farthest_point_sampling(pts, 12)
    first = idx[:5].tolist()
    assert sorted(first) == list(range(5))
    assert idx.tolist() == [first[k % 5] for k in range(12)]


def test_fps_rejects_empty():
    with pytest.raises(ValueError):
        g.farthest_point_sampling(np.zeros((0, 3)), 3)


def test_resample_closed_square_equal_spacing_and_starts_at_first_point():
    sq = np.array([[0, 0, 0], [2, 0, 0], [2, 2, 0], [0, 2, 0]], float)
    out = g.resample_closed_polyline(sq, 16)
    assert np.allclose(out[0], sq[0])
    seg = g.polyline_segment_lengths(out, closed=True)
    assert np.allclose(seg, 0.5)
    assert np.allclose(out[4], [2, 0, 0])


def test_resample_matches_naive_walk_on_irregular_polyline():
    rng = np.random.default_rng(1)
    ang = np.sort(rng.uniform(0, 2 * np.pi, 40))
    pts = np.stack([np.cos(ang) * 5, np.sin(ang) * 3, rng.normal(0, 0.2, 40)], 1)
    m = 37
    out = g.resample_closed_polyline(pts, m)
    # naive: walk along the segments
    n = len(pts)
    lengths = [float(np.linalg.norm(pts[(i + 1) % n] - pts[i])) for i in range(n)]
    total = sum(lengths)
    for k in range(m):
        t = k * total / m
        acc = 0.0
        for i in range(n):
            if acc + lengths[i] > t:
                f = (t - acc) / lengths[i]
                ref = pts[i] + f * (pts[(i + 1) % n] - pts[i])
                break
            acc += lengths[i]
        assert np.allclose(out[k], ref, atol=1e-12)


def test_resample_skips_zero_length_segments():
    pts = np.array([[0, 0, 0], [1, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    out = g.resample_closed_polyline(pts, 8)
    assert np.all(np.isfinite(out))
    assert np.allclose(g.polyline_segment_lengths(out), 0.5)


def test_signed_area_orientation():
    sq = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    assert g.signed_area_xy(sq) == pytest.approx(1.0)
    assert g.signed_area_xy(sq[::-1]) == pytest.approx(-1.0)


def _icosphere_like(n: int = 40):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=3, radius=2.0)
    return np.asarray(m.vertices), np.asarray(m.faces)


def test_vertex_normals_of_sphere_point_outward():
    v, f = _icosphere_like()
    n, ok = g.vertex_normals(v, f)
    assert ok.all()
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
    assert np.min(np.einsum("ij,ij->i", n, v / 2.0)) > 0.99


def test_face_normals_mask_degenerate():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0]], float)
    f = np.array([[0, 1, 2], [0, 1, 3]])
    n, ok = g.face_normals(v, f)
    assert ok.tolist() == [True, False]
    assert np.allclose(n[0], [0, 0, 1]) and np.allclose(n[1], 0)


def test_sample_surface_seeded_uniform_and_on_surface():
    v, f = _icosphere_like()
    p1, n1, fi = g.sample_surface(v, f, 20000, seed=7)
    p2, _, _ = g.sample_surface(v, f, 20000, seed=7)
    assert np.array_equal(p1, p2)
    r = np.linalg.norm(p1, axis=1)
    assert r.max() <= 2.0 + 1e-9 and r.min() > 1.95
    assert np.min(np.einsum("ij,ij->i", n1, p1 / r[:, None])) > 0.95
    # area weighting: each octant gets ~1/8 of the samples
    octant = (p1[:, 0] > 0) * 4 + (p1[:, 1] > 0) * 2 + (p1[:, 2] > 0)
    counts = np.bincount(octant, minlength=8) / len(p1)
    assert np.all(np.abs(counts - 0.125) < 0.01)


def test_sample_surface_unit_square_area_weighting():
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [10, 0, 0], [10.1, 0, 0], [10, 0.1, 0]], float)
    f = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6]])
    _, _, fi = g.sample_surface(v, f, 10000, seed=1)
    frac_small = np.mean(fi == 2)
    assert abs(frac_small - 0.005 / 1.005) < 0.004


def test_bounding_box():
    lo, hi = g.bounding_box([[0, 1, 2], [3, -1, 5]])
    assert lo.tolist() == [0, -1, 2] and hi.tolist() == [3, 1, 5]
    assert g.bounding_box_extent([[0, 1, 2], [3, -1, 5]]) == 3.0


def test_rotation_matrix_is_proper():
    r = g.rotation_matrix([0.3, -0.2, 0.5])
    assert np.allclose(r @ r.T, np.eye(3)) and np.isclose(np.linalg.det(r), 1.0)
    assert np.allclose(g.rotation_matrix([0, 0, np.pi / 2]) @ [1, 0, 0], [0, 1, 0])


def test_closest_points_on_triangles_against_brute_force():
    rng = np.random.default_rng(5)
    n = 500
    a, b, c = rng.normal(size=(3, n, 3))
    p = rng.normal(size=(n, 3)) * 2
    q = g.closest_points_on_triangles(p, a, b, c)
    # brute force over a dense barycentric grid
    s = np.linspace(0, 1, 81)
    uu, vv = np.meshgrid(s, s)
    keep = uu + vv <= 1
    uu, vv = uu[keep], vv[keep]
    for i in range(0, n, 25):
        grid = a[i] + uu[:, None] * (b[i] - a[i]) + vv[:, None] * (c[i] - a[i])
        dref = np.min(np.linalg.norm(grid - p[i], axis=1))
        d = np.linalg.norm(q[i] - p[i])
        assert d <= dref + 1e-9
        assert d >= dref - 0.05


def test_closest_points_on_mesh_matches_brute_force():
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=3, radius=5.0)
    rng = np.random.default_rng(2)
    p = rng.normal(size=(300, 3))
    p = p / np.linalg.norm(p, axis=1, keepdims=True) * rng.uniform(4.0, 6.0, (300, 1))
    cp, d, fi = g.closest_points_on_mesh(p, m.vertices, m.faces)
    # brute force: every triangle for every point
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    for i in range(0, 300, 15):
        q = g.closest_points_on_triangles(np.repeat(p[i : i + 1], len(f), 0), v[f[:, 0]], v[f[:, 1]], v[f[:, 2]])
        dref = np.linalg.norm(q - p[i], axis=1).min()
        assert d[i] == pytest.approx(dref, abs=1e-9)
    assert np.allclose(np.linalg.norm(cp - p, axis=1), d)
    assert np.all(fi >= 0)
