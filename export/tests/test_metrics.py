"""The metrics of models-spec/metrics-v1.md: hand-checkable cases and the shared fixture."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from crownsmith_train import metrics as M

FIXTURE = Path(__file__).resolve().parents[2] / "tests" / "data" / "metrics_fixture" / "fixture.json"


def close(a: float, b: float, rel: float = 1e-6, floor: float = 1e-9) -> bool:
    return abs(a - b) <= max(rel * abs(b), floor)


def cube(h: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    v = np.array([[x, y, z] for z in (-h, h) for y in (-h, h) for x in (-h, h)], float)
    quads = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]]
    f = [[q[0], q[1], q[2]] for q in quads] + [[q[0], q[2], q[3]] for q in quads]
    return v, np.array(f)


def test_chamfer_and_fscore_by_hand() -> None:
    a = np.zeros((1, 3))
    b = np.array([[0.0, 0, 0], [3.0, 0, 0]])
    l1, l2 = M.chamfer(a, b)
    assert l1 == pytest.approx(0.75) and l2 == pytest.approx(4.5)
    assert M.f_score(a, b, 1.0) == pytest.approx(2 / 3)
    with pytest.raises(ValueError, match="empty"):
        M.chamfer(a, np.zeros((0, 3)))


def test_margin_fit_of_concentric_circles() -> None:
    t = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    c1 = np.stack([5 * np.cos(t), 5 * np.sin(t), 0 * t], 1)
    t2 = np.linspace(0, 2 * np.pi, 500, endpoint=False)
    c2 = np.stack([5.3 * np.cos(t2), 5.3 * np.sin(t2), 0 * t2], 1)
    s = M.margin_fit(c1, c2)
    assert s is not None and abs(s["mean"] - 0.3) < 1e-3 and s["count"] == 900


def test_signed_distance_of_a_cube_at_faces_edges_vertices() -> None:
    v, f = cube()
    s = M.Surface(v, f)
    rng = np.random.default_rng(0)
    p = rng.uniform(-1.8, 1.8, size=(400, 3))
    outside = np.clip(np.abs(p) - 1.0, 0, None)
    want = np.where((np.abs(p) < 1).all(1), -(1 - np.abs(p)).min(1), np.linalg.norm(outside, axis=1))
    got = s.signed_distance(p, None)
    np.testing.assert_allclose(got, want, atol=1e-12)
    # open-scan rule: deeper than the trust depth counts as outside
    assert s.signed_distance(np.zeros((1, 3)), 0.5)[0] == pytest.approx(1.0)
    cloud = M.Surface(v, None)
    assert not cloud.signed and cloud.signed_distance([[0, 0, 3.0]])[0] == pytest.approx(np.sqrt(1 + 1 + 4))


def test_open_scan_rule_ignores_inside_answers_behind_the_boundary() -> None:
    # an open square sheet z = 0 facing +z, x, y in [0, 2] (4 faces); the Rust twin is
    # distance.rs `an_inside_answer_behind_the_boundary_counts_as_outside`
    v = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 2, 0], [1, 2, 0], [2, 2, 0]], float)
    f = np.array([[0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4]])
    s = M.Surface(v, f)
    got = s.signed_distance([[0.5, 1.0, -0.2], [2.5, 1.0, -0.2], [2.3, 2.4, -0.1], [1.0, 1.0, -0.3]])
    # under a face: inside; behind the edge x = 2 and the corner (2, 2): outside
    np.testing.assert_allclose(got, [-0.2, np.hypot(0.5, 0.2), np.sqrt(0.09 + 0.16 + 0.01), -0.3], atol=1e-12)
    # closed surfaces (no trust limit) keep the plain pseudo-normal sign
    assert s.signed_distance([[2.5, 1.0, -0.2]], None)[0] == pytest.approx(-np.hypot(0.5, 0.2))


def test_open_scan_rule_needs_the_ray_along_the_way_out_to_leave() -> None:
    # a vertical sheet x = 0 facing −x (y 0–2, z 0–1); the Rust twin is distance.rs
    # `an_inside_answer_needs_the_ray_along_the_way_out_to_leave`
    v = np.array([[0, 0, 0], [0, 2, 0], [0, 2, 1], [0, 0, 1]], float)
    s = M.Surface(v, np.array([[0, 2, 1], [0, 3, 2]]))
    p = [[0.2, 1.0, 0.5]]
    assert s.signed_distance(p)[0] == pytest.approx(-0.2)
    assert s.signed_distance(p, way_out=[-2.0, 0, 0])[0] == pytest.approx(-0.2)
    # the ray up runs beside the sheet and meets nothing: outside
    assert s.signed_distance(p, way_out=[0, 0, 1.0])[0] == pytest.approx(0.2)
    assert s.signed_distance([[-0.3, 1.0, 0.5]], way_out=[0, 0, 1.0])[0] == pytest.approx(0.3)
    assert s.ray_leaves([0.2, 1.0, 0.5], [-1.0, 0, 0], 3.0) is True
    assert s.ray_leaves([-0.3, 1.0, 0.5], [1.0, 0, 0], 3.0) is False
    assert s.ray_leaves([-0.3, 1.0, 0.5], [-1.0, 0, 0], 3.0) is None
    assert M.penetration(p, s, way_out=[0, 0, 1.0])["penetration_depth_mm"] == 0.0


def test_penetration_report() -> None:
    v, f = cube()
    pen = M.penetration([[0, 0, 0.9], [0, 0, 2.0]], M.Surface(v, f), None)
    assert pen["penetration_depth_mm"] == pytest.approx(0.1) and pen["penetrating_share"] == 0.5


def test_relief_is_zero_on_a_quadratic_dome_and_positive_with_cusps() -> None:
    x, y = np.meshgrid(np.linspace(-5, 5, 81), np.linspace(-4, 4, 65))
    z = 6 - 0.08 * x**2 - 0.1 * y**2 + 0.02 * x * y
    pts = np.stack([x.ravel(), y.ravel(), z.ravel()], 1)
    margin = np.array([[5.0, 0, 0], [0, 4, 0], [-5, 0, 0], [0, -4, 0]])
    a = M.anatomy(pts, margin)
    assert a["md_width_mm"] == pytest.approx(10) and a["bl_width_mm"] == pytest.approx(8)
    assert a["occlusal_height_mm"] == pytest.approx(6) and a["relief_rms_mm"] < 1e-9
    cusps = pts.copy()
    cusps[:, 2] += 0.5 * np.cos(2 * x.ravel()) * np.cos(2 * y.ravel())
    b = M.anatomy(cusps, margin)
    assert b["relief_rms_mm"] > 0.2 and b["relief_range_mm"] > 0.8


def test_tooth_frame_mesial_sign() -> None:
    assert M.mesial_sign(16) == 1 and M.mesial_sign(26) == -1 and M.mesial_sign(36) == 1 and M.mesial_sign(46) == -1
    with pytest.raises(ValueError, match="FDI 19"):
        M.mesial_sign(19)


@pytest.fixture(scope="module")
def fx() -> dict:
    return json.loads(FIXTURE.read_text())


def test_fixture_point_sets_and_margin(fx: dict) -> None:
    e = fx["expected"]
    a, b = np.array(fx["points_a"]), np.array(fx["points_b"])
    l1, l2 = M.chamfer(a, b)
    assert close(l1, e["chamfer_l1_mm"]) and close(l2, e["chamfer_l2_mm2"])
    assert close(M.f_score(a, b, 0.1), e["f_score_0_1"]) and close(M.f_score(a, b, 0.3), e["f_score_0_3"])
    s = M.margin_fit(fx["rim"], fx["margin"])
    assert s is not None
    for k, v in e["margin_fit"].items():
        assert close(s[k], v), k


def test_fixture_signed_distance_matches_brute_force(fx: dict) -> None:
    v, f = np.array(fx["crown"]["vertices"]), np.array(fx["crown"]["faces"])
    q = np.array(fx["queries"])
    s = M.Surface(v, f)
    sd = s.signed_distance(q, None)
    np.testing.assert_allclose(sd, fx["expected"]["signed_distance_unbounded_mm"], rtol=1e-6, atol=1e-9)
    t = v[f]
    for p, d in zip(q[:50], sd[:50]):
        cp, _ = M._closest_on_triangles(np.broadcast_to(p, (len(f), 3)), t[:, 0], t[:, 1], t[:, 2])
        assert abs(np.linalg.norm(p - cp, axis=1).min() - abs(d)) < 1e-12
    assert (sd < 0).any() and (sd > 0).any()
    box = M.Surface(fx["box"]["vertices"], fx["box"]["faces"])
    bq = np.array(fx["box"]["queries"])
    e = fx["expected"]
    np.testing.assert_allclose(box.signed_distance(bq, None), e["box_signed_distance_unbounded_mm"], rtol=1e-6, atol=1e-9)
    trust = box.signed_distance(bq, M.SIGN_TRUST_MM)
    np.testing.assert_allclose(trust, e["box_signed_distance_trust_mm"], rtol=1e-6, atol=1e-9)
    assert (trust != box.signed_distance(bq, None)).any()
    sheet = M.Surface(fx["folded_sheet"]["vertices"], fx["folded_sheet"]["faces"])
    sq = np.array(fx["folded_sheet"]["queries"])
    st = sheet.signed_distance(sq, M.SIGN_TRUST_MM)
    np.testing.assert_allclose(st, e["folded_sheet_signed_distance_trust_mm"], rtol=1e-6, atol=1e-9)
    c = sheet.closest(sq)
    folded = c.inside & c.folded
    assert folded.tolist() == e["folded_sheet_folded"]
    # a fold's inside answer is ignored: above the flipped faces and below their neighbours
    assert folded.any() and (st[folded] > 0).all() and (st < 0).any()


def test_fixture_anatomy_on_outer_surface(fx: dict) -> None:
    e = fx["expected"]
    v, f, die = np.array(fx["crown"]["vertices"]), np.array(fx["crown"]["faces"]), np.array(fx["die_points"])
    mask = M.outer_face_mask(v, f, die)
    assert int(mask.sum()) == e["outer_faces"] == e["outer_faces_by_construction"]
    o, r = M.tooth_frame(fx["frame"]["origin_mm"], fx["frame"]["rotation_rows_xyz"], fx["frame"]["fdi"])
    a = M.anatomy(M.to_frame(M.outer_vertices(v, f, die), o, r), M.to_frame(fx["margin"], o, r))
    for k, want in e["anatomy"].items():
        assert close(a[k], want), k
    assert e["anatomy"]["relief_rms_mm"] > 0.1 and e["anatomy"]["relief_cells"] >= M.RELIEF_MIN_CELLS
