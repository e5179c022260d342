"""The crown metrics of ``models-spec/metrics-v1.md``, the Python side (the Rust side is
``crates/metrics``; ``tests/data/metrics_fixture/`` proves that both agree).

Every function takes millimetres in one common frame and returns millimetres (mm² for CD-L2,
shares 0–1 for F-scores). Inputs are converted to float64 first; all arithmetic is float64.

* :func:`chamfer`, :func:`f_score` — point-set distances (§1–2 of the spec).
* :func:`margin_fit` — bidirectional distances between two closed polylines (§3).
* :class:`Surface` — closest point on a triangle mesh and the sign from the angle-weighted
  pseudo-normal of the closest feature (§4); :func:`penetration` (§5).
* :func:`tooth_frame`, :func:`outer_face_mask`, :func:`anatomy` — widths, occlusal height and
  cusp-scale occlusal relief in the tooth frame, on the outer surface only (§6–7).

The closest-point search is written here (numpy, exact candidate pruning with a k-d tree over the
vertices) rather than taken from a library because the spec fixes the feature classification the
sign depends on, and the Rust side (parry3d) must be reproduced on the same features.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

F64 = NDArray[np.float64]

__all__ = [
    "SIGN_TRUST_MM",
    "FOLD_COS",
    "RELIEF_CELL_MM",
    "RELIEF_CORE_FRACTION",
    "RELIEF_MIN_CELLS",
    "INTAGLIO_NEAR_MM",
    "nn_distances",
    "chamfer",
    "f_score",
    "distance_stats",
    "point_polyline_distance",
    "margin_fit",
    "Surface",
    "penetration",
    "mesial_sign",
    "tooth_frame",
    "outer_face_mask",
    "outer_vertices",
    "anatomy",
]

SIGN_TRUST_MM = 1.5
"""Open scans: a point behind the surface deeper than this counts as outside (spec §4)."""
FOLD_COS = -0.5
"""Open scans: two faces touching the closest feature with unit normals whose dot product is below
this (more than 120° apart) make a fold, where an inside answer counts as outside (spec §4.3)."""
WAY_OUT_RAY_MM = 2.0 * SIGN_TRUST_MM
"""Open scans with a known way out: the ray that confirms an inside answer, mm (spec §4.3)."""
RELIEF_CELL_MM = 0.5
"""Cell size of the occlusal height field, mm (spec §7)."""
RELIEF_CORE_FRACTION = 0.7
"""Share of the mesio-distal and bucco-lingual extents the occlusal core box spans (spec §7)."""
RELIEF_MIN_CELLS = 12
"""Fewer occupied cells than this: relief is undefined (spec §7)."""
INTAGLIO_NEAR_MM = 1.0
"""A face within this distance of the die whose normal faces the die is intaglio (spec §6)."""


def _pts(a: ArrayLike, what: str) -> F64:
    p = np.asarray(a, dtype=np.float64).reshape(-1, 3)
    if p.shape[0] == 0:
        raise ValueError(f"{what} is empty; a measure needs at least one point")
    return p


# ------------------------------------------------------------------------------------ point sets


def nn_distances(src: ArrayLike, dst: ArrayLike) -> F64:
    """Euclidean distance (mm, float64) from every point of ``src`` (N, 3) to its nearest point of ``dst``."""
    a, b = _pts(src, "source points"), _pts(dst, "target points")
    d, _ = cKDTree(b).query(a)
    return np.asarray(d, dtype=np.float64)


def chamfer(a: ArrayLike, b: ArrayLike) -> tuple[float, float]:
    """``(CD-L1 mm, CD-L2 mm²)``: ``½(mean d(a,B) + mean d(b,A))`` and ``mean d(a,B)² + mean d(b,A)²``."""
    dab, dba = nn_distances(a, b), nn_distances(b, a)
    return 0.5 * (float(dab.mean()) + float(dba.mean())), float((dab**2).mean()) + float((dba**2).mean())


def f_score(pred: ArrayLike, gt: ArrayLike, tau_mm: float) -> float:
    """F-score at ``tau_mm``: harmonic mean of precision (pred within τ of gt) and recall; 0 when both are 0."""
    p = float((nn_distances(pred, gt) <= tau_mm).mean())
    r = float((nn_distances(gt, pred) <= tau_mm).mean())
    return 0.0 if p + r == 0.0 else 2.0 * p * r / (p + r)


def distance_stats(d: ArrayLike) -> dict[str, float] | None:
    """max / min / mean / std (population) / median / count of the finite values; ``None`` when none."""
    v = np.asarray(d, dtype=np.float64).ravel()
    v = v[np.isfinite(v)]
    if v.size == 0:
        return None
    return {"max": float(v.max()), "min": float(v.min()), "mean": float(v.mean()), "std": float(v.std()),
            "median": float(np.median(v)), "count": int(v.size)}


# ------------------------------------------------------------------------------------ polylines


def point_polyline_distance(points: ArrayLike, line: ArrayLike) -> F64:
    """Distance (mm) of each point (N, 3) to the closed polyline ``line`` (M, 3; last joins first)."""
    p = _pts(points, "points")
    a = _pts(line, "polyline")
    b = np.roll(a, -1, axis=0)
    ab = b - a
    len2 = (ab * ab).sum(-1)
    out = np.empty(p.shape[0])
    for s in range(0, p.shape[0], 512):
        q = p[s : s + 512, None, :]
        t = ((q - a) * ab).sum(-1) / np.where(len2 > 0, len2, 1.0)
        t = np.where(len2 > 0, np.clip(t, 0.0, 1.0), 0.0)
        c = a + t[..., None] * ab
        out[s : s + 512] = np.sqrt(((q - c) ** 2).sum(-1)).min(axis=1)
    return out


def margin_fit(rim: ArrayLike, margin: ArrayLike) -> dict[str, float] | None:
    """Spec §3: every rim vertex to the margin polyline and every margin vertex to the rim polyline, pooled."""
    d = np.concatenate([point_polyline_distance(rim, margin), point_polyline_distance(margin, rim)])
    return distance_stats(d)


# ------------------------------------------------------------------------------------ surfaces

# Feature codes of the closest point on triangle (a, b, c).
_V0, _V1, _V2, _E01, _E12, _E20, _FACE = range(7)


def _closest_on_triangles(p: F64, a: F64, b: F64, c: F64) -> tuple[F64, NDArray[np.int64]]:
    """Closest point of ``p`` (K, 3) on triangles (K, 3)×3 and its feature code: Ericson's regions
    (*Real-Time Collision Detection* §5.1.5) tested in his order V0, V1, E01, V2, E20, E12, face."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = (ab * ap).sum(-1), (ac * ap).sum(-1)
    bp = p - b
    d3, d4 = (ab * bp).sum(-1), (ac * bp).sum(-1)
    cp = p - c
    d5, d6 = (ab * cp).sum(-1), (ac * cp).sum(-1)
    vc = d1 * d4 - d3 * d2
    vb = d5 * d2 - d1 * d6
    va = d3 * d6 - d5 * d4

    def safe(x: F64) -> F64:
        return np.where(x != 0.0, x, 1.0)

    denom = safe(va + vb + vc)
    e = (d4 - d3) + (d5 - d6)
    regions = [  # lowest priority first; later ones overwrite
        (np.ones(p.shape[0], bool), _FACE, a + (vb / denom)[:, None] * ab + (vc / denom)[:, None] * ac),
        ((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0) & (e != 0), _E12, b + ((d4 - d3) / safe(e))[:, None] * (c - b)),
        ((vb <= 0) & (d2 >= 0) & (d6 <= 0) & (d2 - d6 != 0), _E20, a + (d2 / safe(d2 - d6))[:, None] * ac),
        ((d6 >= 0) & (d5 <= d6), _V2, c),
        ((vc <= 0) & (d1 >= 0) & (d3 <= 0) & (d1 - d3 != 0), _E01, a + (d1 / safe(d1 - d3))[:, None] * ab),
        ((d3 >= 0) & (d4 <= d3), _V1, b),
        ((d1 <= 0) & (d2 <= 0), _V0, a),
    ]
    out = np.empty_like(p)
    code = np.empty(p.shape[0], dtype=np.int64)
    for mask, k, q in regions:
        out = np.where(mask[:, None], q, out)
        code[mask] = k
    return out, code


@dataclass
class _Closest:
    point: F64
    distance: F64
    inside: NDArray[np.bool_]
    # the surface folds at the closest feature (spec §4.3); only computed where ``inside``
    folded: NDArray[np.bool_]
    # the closest feature lies on the surface's boundary (spec §4.3); only computed where ``inside``
    boundary: NDArray[np.bool_]


class Surface:
    """A triangle mesh (mm) prepared for closest-point queries with the pseudo-normal sign (spec §4).

    A mesh without faces is a point cloud: distances are to the nearest vertex and unsigned
    (:attr:`signed` is False; callers warn). Degenerate faces (repeated indices, area ≤ 1e-12 mm²
    as ``|ab × ac| ≤ 1e-12``) are skipped. Outward normals (counter-clockwise seen from outside)
    are assumed.
    """

    def __init__(self, vertices: ArrayLike, faces: ArrayLike | None = None) -> None:
        self.vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
        f = np.zeros((0, 3), np.int64) if faces is None else np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        if f.size:
            ok = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
            ok &= (f >= 0).all(1) & (f < self.vertices.shape[0]).all(1)
            f = f[ok]
            t = self.vertices[f]
            n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
            ln = np.linalg.norm(n, axis=1)
            f = f[ln > 1e-12]
        self.faces = f
        self.signed = bool(f.shape[0])
        if self.signed:
            self._prepare()
        else:
            self._tree = cKDTree(self.vertices)

    def _prepare(self) -> None:
        v, f = self.vertices, self.faces
        t = v[f]
        n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
        self.face_normals = n / np.linalg.norm(n, axis=1, keepdims=True)
        # angle-weighted vertex pseudo-normals
        vn = np.zeros_like(v)
        for k in range(3):
            e1 = t[:, (k + 1) % 3] - t[:, k]
            e2 = t[:, (k + 2) % 3] - t[:, k]
            cosang = (e1 * e2).sum(-1) / (np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1))
            ang = np.arccos(np.clip(cosang, -1.0, 1.0))
            np.add.at(vn, f[:, k], ang[:, None] * self.face_normals)
        self.vertex_normals = vn
        # edge pseudo-normals: sum of the unit normals of the faces sharing the (undirected) edge
        self._edge_normal: dict[tuple[int, int], F64] = {}
        self._edge_faces: dict[tuple[int, int], int] = {}
        for fi, tri in enumerate(f):
            for k in range(3):
                i, j = int(tri[k]), int(tri[(k + 1) % 3])
                key = (min(i, j), max(i, j))
                prev = self._edge_normal.get(key)
                self._edge_normal[key] = self.face_normals[fi] if prev is None else prev + self.face_normals[fi]
                self._edge_faces[key] = self._edge_faces.get(key, 0) + 1
        used = np.unique(f)
        self._used = used
        self._tree = cKDTree(v[used])
        edges = np.concatenate([t[:, 1] - t[:, 0], t[:, 2] - t[:, 1], t[:, 0] - t[:, 2]])
        self._max_edge = float(np.linalg.norm(edges, axis=1).max())
        # vertex → incident faces
        order = np.argsort(f.ravel(), kind="stable")
        self._vf_faces = order // 3
        self._vf_start = np.searchsorted(f.ravel()[order], np.arange(v.shape[0] + 1))

    def _faces_near(self, used_idx: list[int]) -> NDArray[np.int64]:
        verts = self._used[np.asarray(used_idx, dtype=np.int64)]
        parts = [self._vf_faces[self._vf_start[i] : self._vf_start[i + 1]] for i in verts]
        return np.unique(np.concatenate(parts)) if parts else np.zeros(0, np.int64)

    def closest(self, points: ArrayLike) -> _Closest:
        """Closest surface point, distance (mm) and the inside flag of every query point (N, 3)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if not self.signed:
            d, i = self._tree.query(p)
            none = np.zeros(p.shape[0], bool)
            return _Closest(self.vertices[i], np.asarray(d, np.float64), none, none.copy(), none.copy())
        d0, _ = self._tree.query(p)
        out_p = np.empty_like(p)
        out_d = np.empty(p.shape[0])
        inside = np.zeros(p.shape[0], bool)
        folded = np.zeros(p.shape[0], bool)
        boundary = np.zeros(p.shape[0], bool)
        for n in range(p.shape[0]):
            # every face holding a point within d0 has a vertex within d0 + longest edge: exact pruning
            near = self._tree.query_ball_point(p[n], float(d0[n]) + self._max_edge + 1e-9)
            fi = self._faces_near(near)
            tri = self.vertices[self.faces[fi]]
            q = np.broadcast_to(p[n], (fi.size, 3))
            cp, code = _closest_on_triangles(q, tri[:, 0], tri[:, 1], tri[:, 2])
            dd = np.sqrt(((q - cp) ** 2).sum(-1))
            k = int(np.argmin(dd))
            out_p[n], out_d[n] = cp[k], dd[k]
            normal = self._pseudo_normal(int(fi[k]), int(code[k]))
            inside[n] = float(np.dot(p[n] - cp[k], normal)) < 0.0
            if inside[n]:
                folded[n] = self._folded(int(fi[k]), int(code[k]))
                boundary[n] = self._on_boundary(int(fi[k]), int(code[k]))
        return _Closest(out_p, out_d, inside, folded, boundary)

    def _on_boundary(self, face: int, code: int) -> bool:
        """Spec §4.3: the closest feature is a boundary edge (one face) or a vertex of one; a face
        interior never is."""
        tri = self.faces[face]
        if code == _FACE:
            return False
        if code in (_V0, _V1, _V2):
            v = int(tri[code])
            around = self.faces[self._vf_faces[self._vf_start[v] : self._vf_start[v + 1]]]
            others = {int(w) for w in around.ravel() if int(w) != v}
            return any(self._edge_faces[(min(v, w), max(v, w))] == 1 for w in others)
        i, j = {_E01: (0, 1), _E12: (1, 2), _E20: (2, 0)}[code]
        a, b = int(tri[i]), int(tri[j])
        return self._edge_faces[(min(a, b), max(a, b))] == 1

    def _folded(self, face: int, code: int) -> bool:
        """Spec §4.3: the feature's faces (a vertex's faces; an edge's faces; a face and its edge
        neighbours) include two with unit normals more than 120° apart."""
        tri = self.faces[face]
        if code in (_V0, _V1, _V2):
            v = int(tri[code])
            fs = self._vf_faces[self._vf_start[v] : self._vf_start[v + 1]]
        else:
            pairs = [(0, 1), (1, 2), (2, 0)] if code == _FACE else [{_E01: (0, 1), _E12: (1, 2), _E20: (2, 0)}[code]]
            parts = []
            for i, j in pairs:
                a, b = int(tri[i]), int(tri[j])
                around = self._vf_faces[self._vf_start[a] : self._vf_start[a + 1]]
                parts.append(around[(self.faces[around] == b).any(1)])
            fs = np.unique(np.concatenate(parts))
        n = self.face_normals[fs]
        return bool((n @ n.T).min() < FOLD_COS)

    def _pseudo_normal(self, face: int, code: int) -> F64:
        tri = self.faces[face]
        if code == _FACE:
            return self.face_normals[face]
        if code in (_V0, _V1, _V2):
            return self.vertex_normals[int(tri[code])]
        i, j = {_E01: (0, 1), _E12: (1, 2), _E20: (2, 0)}[code]
        a, b = int(tri[i]), int(tri[j])
        return self._edge_normal[(min(a, b), max(a, b))]

    def ray_leaves(self, origin: ArrayLike, direction: ArrayLike, max_mm: float) -> bool | None:
        """Whether the ray from ``origin`` along ``direction`` (unit) first meets the surface from
        behind within ``max_mm`` (Möller–Trumbore over every face): True = it leaves the surface,
        False = it enters (front face first), None = no hit or a point cloud."""
        if not self.signed:
            return None
        o = np.asarray(origin, np.float64).reshape(3)
        d = np.asarray(direction, np.float64).reshape(3)
        t = self.vertices[self.faces]
        e1, e2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
        h = np.cross(d, e2)
        a = (e1 * h).sum(1)
        ok = np.abs(a) > 1e-12
        inv = np.where(ok, 1.0 / np.where(ok, a, 1.0), 0.0)
        s = o - t[:, 0]
        u = inv * (s * h).sum(1)
        q = np.cross(s, e1)
        v = inv * (q @ d)
        dist = inv * (e2 * q).sum(1)
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (dist > 0) & (dist <= max_mm)
        if not hit.any():
            return None
        k = int(np.flatnonzero(hit)[np.argmin(dist[hit])])
        return bool(float(self.face_normals[k] @ d) > 0.0)

    def signed_distance(self, points: ArrayLike, sign_trust_mm: float | None = SIGN_TRUST_MM,
                        way_out: ArrayLike | None = None) -> F64:
        """Signed distance (mm): negative inside. With ``sign_trust_mm`` (open scans) an inside point
        deeper than it, at a fold or behind the boundary counts as outside; ``None`` = no limit (closed
        surfaces). With ``way_out`` (the direction out of the scanned object, spec §4.3) an open-scan
        inside answer also needs the ray along it to leave the surface within :data:`WAY_OUT_RAY_MM`.
        Unsigned for a point cloud."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        c = self.closest(p)
        if sign_trust_mm is None:
            inside = c.inside
        else:
            inside = c.inside & ~c.folded & ~c.boundary & (c.distance <= sign_trust_mm)
            if way_out is not None:
                d = np.asarray(way_out, np.float64).reshape(3)
                ln = float(np.linalg.norm(d))
                if np.isfinite(ln) and ln > 1e-12:
                    d = d / ln
                    for n in np.flatnonzero(inside):
                        inside[n] = self.ray_leaves(p[n], d, WAY_OUT_RAY_MM) is True
        return np.where(inside, -c.distance, c.distance)


def penetration(points: ArrayLike, surface: Surface, sign_trust_mm: float | None = SIGN_TRUST_MM,
                contact_mm: float = 0.5, way_out: ArrayLike | None = None) -> dict[str, Any]:
    """Spec §5: crown points (N, 3) mm against another surface.

    Returns ``min_signed_distance_mm``, ``penetration_depth_mm`` (≥ 0, deepest inside),
    ``penetrating_share`` (share of points with sd < 0), ``contact_share`` (sd ≤ ``contact_mm``),
    ``signed`` (False for a point-cloud surface: then no point is ever inside, warn). ``way_out``
    as for :meth:`Surface.signed_distance` (−z for the antagonist in the model frame)."""
    sd = surface.signed_distance(_pts(points, "crown points"), sign_trust_mm, way_out)
    mn = float(sd.min())
    return {"min_signed_distance_mm": mn, "penetration_depth_mm": max(0.0, -mn),
            "penetrating_share": float((sd < 0).mean()), "contact_share": float((sd <= contact_mm).mean()),
            "signed": surface.signed}


# ------------------------------------------------------------------------------------ anatomy


def mesial_sign(fdi: int) -> float:
    """+1 when the model frame's +x points mesially (FDI quadrants 1, 3, 5, 7), −1 for 2, 4, 6, 8."""
    q = fdi // 10
    if q not in range(1, 9) or fdi % 10 not in range(1, 9):
        raise ValueError(f"FDI {fdi}: not a tooth number (quadrant 1–8, position 1–8)")
    return 1.0 if q % 2 == 1 else -1.0


def tooth_frame(origin: ArrayLike, rotation: ArrayLike, fdi: int) -> tuple[F64, F64]:
    """Spec §6: the tooth frame ``(origin (3,), rows (3, 3))`` from the model frame (origin mm, rotation rows
    x, y, z): axes mesial = ±x, lingual = y, occlusal = z; ``t = rows (p − origin)``, mm (no scale)."""
    r = np.asarray(rotation, dtype=np.float64).reshape(3, 3).copy()
    r[0] *= mesial_sign(fdi)
    return np.asarray(origin, dtype=np.float64).reshape(3), r


def to_frame(points: ArrayLike, origin: F64, rows: F64) -> F64:
    """``(N, 3)`` points into a frame: ``t_i = ((R_i0 d_0 + R_i1 d_1) + R_i2 d_2)``, ``d = p − origin``."""
    d = np.asarray(points, dtype=np.float64).reshape(-1, 3) - origin
    return np.stack([(rows[i, 0] * d[:, 0] + rows[i, 1] * d[:, 1]) + rows[i, 2] * d[:, 2] for i in range(3)], axis=1)


def outer_face_mask(vertices: ArrayLike, faces: ArrayLike, die_points: ArrayLike | None,
                    near_mm: float = INTAGLIO_NEAR_MM) -> NDArray[np.bool_]:
    """Spec §6: True for faces of the crown's outer surface. A face is intaglio (False) when the die vertex
    nearest to its centroid ``g`` is within ``near_mm`` and the face normal points at it
    (``n · (q − g) > 0``). Without a die every face is outer."""
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if die_points is None or len(die_points) == 0 or f.size == 0:
        return np.ones(f.shape[0], bool)
    t = v[f]
    g = ((t[:, 0] + t[:, 1]) + t[:, 2]) / 3.0
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    die = np.asarray(die_points, dtype=np.float64).reshape(-1, 3)
    d, i = cKDTree(die).query(g)
    facing = (n * (die[i] - g)).sum(-1) > 0.0
    return ~((d <= near_mm) & facing)


def outer_vertices(vertices: ArrayLike, faces: ArrayLike, die_points: ArrayLike | None,
                   near_mm: float = INTAGLIO_NEAR_MM) -> F64:
    """The vertices (ascending index, each once) used by the outer faces of :func:`outer_face_mask`."""
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    m = outer_face_mask(v, f, die_points, near_mm)
    return v[np.unique(f[m])]


def anatomy(points: ArrayLike, margin: ArrayLike, cell_mm: float = RELIEF_CELL_MM,
            core_fraction: float = RELIEF_CORE_FRACTION, min_cells: int = RELIEF_MIN_CELLS) -> dict[str, float | None]:
    """Spec §6–7 on outer-surface points (N, 3) and the margin (M, 3), both in the tooth frame, mm.

    Returns ``md_width_mm`` (x extent), ``bl_width_mm`` (y extent), ``occlusal_height_mm`` (max z − mean
    margin z), ``relief_rms_mm`` and ``relief_range_mm`` of the occlusal height field after removing its
    least-squares quadratic (``None`` with fewer than ``min_cells`` occupied cells), ``relief_cells``.
    """
    p = _pts(points, "outer-surface points")
    m = _pts(margin, "margin")
    x0, x1 = float(p[:, 0].min()), float(p[:, 0].max())
    y0, y1 = float(p[:, 1].min()), float(p[:, 1].max())
    out: dict[str, float | None] = {
        "md_width_mm": x1 - x0,
        "bl_width_mm": y1 - y0,
        "occlusal_height_mm": float(p[:, 2].max()) - float(m[:, 2].mean()),
    }
    xc, yc = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    a, b = 0.5 * core_fraction * (x1 - x0), 0.5 * core_fraction * (y1 - y0)
    u, v = p[:, 0] - xc, p[:, 1] - yc
    core = np.nonzero((np.abs(u) <= a) & (np.abs(v) <= b))[0]
    best: dict[tuple[int, int], int] = {}
    for k in core:
        key = (math.floor((u[k] + a) / cell_mm), math.floor((v[k] + b) / cell_mm))
        j = best.get(key)
        if j is None or p[k, 2] > p[j, 2]:
            best[key] = int(k)
    out["relief_cells"] = float(len(best))
    if len(best) < min_cells:
        out["relief_rms_mm"] = None
        out["relief_range_mm"] = None
        return out
    idx = np.array(sorted(best.values()), dtype=np.int64)
    uu, vv, zz = u[idx], v[idx], p[idx, 2]
    design = np.stack([np.ones_like(uu), uu, vv, uu * uu, uu * vv, vv * vv], axis=1)
    coef, *_ = np.linalg.lstsq(design, zz, rcond=None)
    r = zz - design @ coef
    out["relief_rms_mm"] = float(np.sqrt((r * r).mean()))
    out["relief_range_mm"] = float(r.max() - r.min())
    return out
