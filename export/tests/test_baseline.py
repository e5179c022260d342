"""Template baseline: Umeyama / ICP recover known similarities; library construction; SSM library."""

from __future__ import annotations

import numpy as np
import pytest

from crownsmith_train.baseline import SSM_DIR, TemplateLibrary, cervical_ring, fit_similarity_icp, umeyama
from crownsmith_train.geometry import rotation_matrix


def ring(n: int = 96, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    r = 0.4 + 0.05 * np.cos(3 * t + rng.uniform(0, 6))
    return np.stack([r * np.cos(t), 0.8 * r * np.sin(t), 0.03 * np.cos(2 * t)], -1)


def test_umeyama_recovers_similarity() -> None:
    src = np.random.default_rng(1).normal(size=(50, 3))
    rot = rotation_matrix([0.2, -0.1, 0.3])
    dst = 1.3 * src @ rot.T + np.array([0.1, -0.2, 0.05])
    s, r, t = umeyama(src, dst)
    assert s == pytest.approx(1.3, rel=1e-9)
    assert np.allclose(r, rot, atol=1e-9) and np.allclose(t, [0.1, -0.2, 0.05], atol=1e-9)


def test_icp_aligns_ring_to_margin() -> None:
    src = ring()
    rot = rotation_matrix([0.0, 0.0, 0.15])
    margin = 1.1 * ring(128) @ rot.T + np.array([0.02, -0.01, 0.0])
    s, r, t = fit_similarity_icp(src, margin)
    moved = s * src @ r.T + t
    from scipy.spatial import cKDTree

    assert cKDTree(margin).query(moved)[0].mean() < 0.01
    assert s == pytest.approx(1.1, rel=0.05)


def test_cervical_ring_takes_lowest_point_per_bin() -> None:
    rng = np.random.default_rng(2)
    pts = rng.normal(size=(2000, 3))
    r = cervical_ring(pts, bins=12)
    assert r.shape == (12, 3)
    ang = np.arctan2(pts[:, 1] - pts[:, 1].mean(), pts[:, 0] - pts[:, 0].mean())
    b = np.minimum(((ang + np.pi) / (2 * np.pi) * 12).astype(int), 11)
    cx, cy = pts[:, 0] - pts[:, 0].mean(), pts[:, 1] - pts[:, 1].mean()
    rad = np.hypot(cx, cy)
    sel = (b == 0) & (rad >= 0.75 * rad[b == 0].max())
    assert r[0, 2] == pytest.approx(pts[sel, 2].min())  # lowest of the bin's outer points


def test_library_from_training_and_predict(tmp_path) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(3)
    items = []
    base = rng.normal(size=(2048, 3)) * [0.4, 0.35, 0.3] + [0, 0, 0.35]
    for k in range(4):
        p = base + rng.normal(scale=0.005, size=base.shape)
        n = p / np.linalg.norm(p, axis=1, keepdims=True)
        items.append({"gt_points": p, "gt_normals": n, "fdi": np.asarray(36 if k < 3 else 11)})
    lib = TemplateLibrary.from_training(items)
    assert sorted(lib.templates) == [11, 36]
    assert lib.templates[36].n_cases == 3
    margin = lib.templates[36].ring
    pts, nrm, info = lib.predict(margin, 36)
    assert pts.shape == (2048, 3) and nrm.shape == (2048, 3)
    assert info["fdi"] == 36 and info["scale"] == pytest.approx(1.0, abs=0.05)
    _, _, info0 = lib.predict(margin, 0)  # unknown FDI: best-fitting template
    assert info0["fdi"] in (11, 36)
    lib.save(tmp_path / "lib.npz")
    again = TemplateLibrary.load(tmp_path / "lib.npz")
    assert np.allclose(again.templates[36].points, lib.templates[36].points)


def test_ssm_library() -> None:
    if not (SSM_DIR / "ssm" / "eigValVec").exists():
        pytest.skip(f"SSM data not present at {SSM_DIR}")
    lib = TemplateLibrary.from_ssm(SSM_DIR)
    assert len(lib.templates) == 28
    t = lib.templates[36]
    assert abs(t.ring.mean(0)[2]) < 0.2  # ring near z = 0 after centring
    assert t.points[:, 2].max() > 0.3  # crown extends occlusally (+z, ≥ 3 mm)
    assert np.allclose(np.linalg.norm(t.normals, axis=1), 1.0)
