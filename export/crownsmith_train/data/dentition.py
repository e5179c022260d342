"""Synthetic dentitions shared by the procedural and the SSM generator.

A tooth is a star-shaped solid around its centre: a radial function ``r(theta, phi)`` (mm) in the
tooth frame ``(e1, e2, e3)`` with ``e3`` the occlusal direction (away from the root), ``phi`` the
polar angle from ``e3`` (0 = occlusal pole) and ``theta`` the azimuth from ``e1`` (mesio-distal) toward
``e2``. Surface point: ``origin + r * (sin(phi) cos(theta) e1 + sin(phi) sin(theta) e2 + cos(phi) e3)``.
Both generators describe teeth this way, so the bite, the gingiva, the preparation and the ground
truth crown (``prep.py``) are one code path. All coordinates are mm; the "scanner frame" of generated
cases is the SSM's: x = patient left, y = vertical (up), z = anterior.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from crownsmith_train.data.case_io import Mesh
from crownsmith_train.geometry import apply_linear

F64 = NDArray[np.float64]
RadiusFn = Callable[[F64, F64], F64]

UP = np.array([0.0, 1.0, 0.0])


def is_upper(fdi: int) -> bool:
    """True for FDI quadrants 1 and 2 (maxilla)."""
    return fdi // 10 in (1, 2)


def arch_order(upper: bool) -> list[int]:
    """FDI numbers of one arch from the patient's right molars to the left molars (no third molars)."""
    if upper:
        return [17, 16, 15, 14, 13, 12, 11, 21, 22, 23, 24, 25, 26, 27]
    return [47, 46, 45, 44, 43, 42, 41, 31, 32, 33, 34, 35, 36, 37]


ALL_FDI = sorted(arch_order(True) + arch_order(False))


@dataclass
class Tooth:
    """A star-shaped tooth crown (with a short root stump) in the scanner frame.

    Attributes:
        fdi: FDI number.
        origin: ``(3,)`` mm, the centre the radial function is taken from.
        axes: ``(3, 3)`` rows ``e1`` (mesio-distal), ``e2``, ``e3`` (occlusal), right-handed orthonormal.
        radius: vectorised ``r(theta, phi)`` in mm for broadcastable float64 arrays (theta any real,
            phi in [0, pi]).
        cervical_h: height (along the jaw's occlusal direction, mm) where the gingiva crest should lie
            at this tooth.
        half_bl: half bucco-lingual width (mm), used to shape the gingiva.
    """

    fdi: int
    origin: F64
    axes: F64
    radius: RadiusFn
    cervical_h: float = 0.0
    half_bl: float = 4.0
    meta: dict = field(default_factory=dict)

    def directions(self, theta: F64, phi: F64) -> F64:
        """Unit directions ``(..., 3)`` scanner frame for broadcastable ``theta``, ``phi`` (rad)."""
        st, ct, sp, cp = np.sin(theta), np.cos(theta), np.sin(phi), np.cos(phi)
        e1, e2, e3 = self.axes
        return (sp * ct)[..., None] * e1 + (sp * st)[..., None] * e2 + cp[..., None] * e3

    def surface(self, theta: F64, phi: F64) -> F64:
        """Surface points ``(..., 3)`` mm for broadcastable ``theta``, ``phi``."""
        theta, phi = np.broadcast_arrays(np.asarray(theta, float), np.asarray(phi, float))
        r = self.radius(theta, phi)
        return self.origin + r[..., None] * self.directions(theta, phi)

    def to_polar(self, points: F64) -> tuple[F64, F64, F64]:
        """``(theta, phi, r)`` of ``(N, 3)`` points in this tooth's frame; theta in [0, 2 pi)."""
        local = apply_linear(np.asarray(points, float) - self.origin, self.axes)
        r = np.linalg.norm(local, axis=1)
        phi = np.arccos(np.clip(local[:, 2] / np.maximum(r, 1e-12), -1.0, 1.0))
        theta = np.mod(np.arctan2(local[:, 1], local[:, 0]), 2 * np.pi)
        return theta, phi, r

    def inside(self, points: F64, margin_mm: float = 0.0) -> NDArray[np.bool_]:
        """``(N,)`` mask of points strictly inside the solid shrunk by ``margin_mm``."""
        theta, phi, r = self.to_polar(points)
        return r < self.radius(theta, phi) - margin_mm

    def translated(self, t: F64) -> "Tooth":
        return Tooth(self.fdi, self.origin + np.asarray(t, float), self.axes, self.radius,
                     self.cervical_h + float(np.dot(t, self.occlusal_sign * UP)), self.half_bl, dict(self.meta))

    @property
    def occlusal_sign(self) -> float:
        """+1 for the lower jaw (occlusal = +y), -1 for the upper jaw."""
        return -1.0 if is_upper(self.fdi) else 1.0

    def grid_mesh(self, n_theta: int = 48, n_phi: int = 32) -> Mesh:
        """Closed triangle mesh on a ``n_theta`` × ``n_phi`` polar grid (outward winding)."""
        theta = np.arange(n_theta) * (2 * np.pi / n_theta)
        phi = np.arange(1, n_phi) * (np.pi / n_phi)
        rows = self.surface(theta[None, :], phi[:, None])
        top = self.surface(np.zeros(1), np.zeros(1))[0]
        bottom = self.surface(np.zeros(1), np.full(1, np.pi))[0]
        return grid_to_mesh(rows, top=top, bottom=bottom)


def grid_to_mesh(rows: F64, top: F64 | None = None, bottom: F64 | None = None) -> Mesh:
    """Triangulate a ``(R, C, 3)`` ring grid (rows from the top down, columns periodic, counter-clockwise
    around the occlusal axis) with optional pole vertices; faces point outward.

    Vertex order: ``top`` (if given), rows row-major, ``bottom`` (if given).
    """
    n_rows, n_cols, _ = rows.shape
    verts = [rows.reshape(-1, 3)]
    off = 0
    faces = []
    if top is not None:
        verts.insert(0, np.asarray(top, float)[None])
        off = 1
    j = np.arange(n_cols)
    jn = (j + 1) % n_cols
    if top is not None:
        faces.append(np.stack([np.zeros(n_cols, np.int64), off + j, off + jn], axis=1))
    for i in range(n_rows - 1):
        a = off + i * n_cols + j
        b = off + (i + 1) * n_cols + j
        c = off + (i + 1) * n_cols + jn
        d = off + i * n_cols + jn
        faces.append(np.stack([a, b, c], axis=1))
        faces.append(np.stack([a, c, d], axis=1))
    if bottom is not None:
        pole = off + n_rows * n_cols
        last = off + (n_rows - 1) * n_cols
        verts.append(np.asarray(bottom, float)[None])
        faces.append(np.stack([last + j, np.full(n_cols, pole), last + jn], axis=1))
    return Mesh(np.concatenate(verts), np.concatenate(faces).astype(np.int64))


def merge_meshes(meshes: list[Mesh]) -> Mesh:
    """Concatenate triangle meshes (vertex order: first mesh first)."""
    verts, faces, off = [], [], 0
    for m in meshes:
        verts.append(m.vertices)
        if m.faces is not None:
            faces.append(m.faces + off)
        off += m.vertices.shape[0]
    return Mesh(np.concatenate(verts), np.concatenate(faces) if faces else None)


def keep_faces(mesh: Mesh, keep: NDArray[np.bool_]) -> Mesh:
    """The sub-mesh of the faces where ``keep`` (F,) is true, unreferenced vertices dropped (order kept)."""
    assert mesh.faces is not None
    faces = mesh.faces[keep]
    used = np.zeros(mesh.vertices.shape[0], dtype=bool)
    used[faces.ravel()] = True
    remap = np.cumsum(used) - 1
    normals = None if mesh.normals is None else mesh.normals[used]
    return Mesh(mesh.vertices[used], remap[faces], normals)


# ----------------------------------------------------------------------------------------- the arch curve


@dataclass
class ArchCurve:
    """Horizontal centre line of one jaw plus the gingiva crest height along it.

    Attributes:
        points: ``(S, 3)`` mm samples (y = 0) along the curve, spacing ~``step``.
        tangents, normals: ``(S, 3)`` unit horizontal tangent and in-plane normal.
        crest_h: ``(S,)`` gingiva crest height (mm, along the jaw's occlusal direction ``sign * y``).
        half_bl: ``(S,)`` local half bucco-lingual tooth width (mm).
        sign: +1 lower jaw, -1 upper jaw.
    """

    points: F64
    tangents: F64
    normals: F64
    crest_h: F64
    half_bl: F64
    sign: float
    scallop_mm: float = 1.2

    def __post_init__(self) -> None:
        self._tree = cKDTree(self.points[:, [0, 2]])

    def gingiva_height(self, points: F64) -> tuple[F64, F64]:
        """Gingiva surface height ``(N,)`` (occlusal-direction mm) above each point's horizontal position,
        and the lateral offset ``u`` (N,) from the centre line; ``-inf`` beyond the band."""
        _, idx = self._tree.query(points[:, [0, 2]])
        rel = points - self.points[idx]
        u = np.einsum("ij,ij->i", rel, self.normals[idx])
        hb = self.half_bl[idx]
        h = self.crest_h[idx] - self.scallop_mm * (u / hb) ** 2 - 3.0 * np.maximum(np.abs(u) - hb - 1.0, 0.0) ** 2
        return h, u

    def band_mesh(self, half_width_extra: float = 4.5, n_u: int = 25) -> Mesh:
        """The gingiva band as a triangle mesh (a ridge along the curve, walls falling away)."""
        s = self.points.shape[0]
        t = np.linspace(-1.0, 1.0, n_u)
        w = self.half_bl[:, None] + half_width_extra
        u = t[None, :] * w  # (S, n_u)
        hb = self.half_bl[:, None]
        h = self.crest_h[:, None] - self.scallop_mm * (u / hb) ** 2 - 3.0 * np.maximum(np.abs(u) - hb - 1.0, 0.0) ** 2
        h = np.maximum(h, self.crest_h[:, None] - 9.0)
        pts = self.points[:, None, :] + u[..., None] * self.normals[:, None, :]
        pts[..., 1] = self.sign * h
        verts = pts.reshape(-1, 3)
        i = np.arange(s - 1)[:, None]
        j = np.arange(n_u - 1)[None, :]
        a = (i * n_u + j).ravel()
        b = ((i + 1) * n_u + j).ravel()
        c = b + 1
        d = a + 1
        faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
        mesh = Mesh(verts, faces.astype(np.int64))
        # orient so that the band's normal points occlusally (out of the gum)
        f0 = faces[faces.shape[0] // 4]
        n = np.cross(verts[f0[1]] - verts[f0[0]], verts[f0[2]] - verts[f0[0]])
        if n[1] * self.sign < 0:
            mesh.faces = mesh.faces[:, [0, 2, 1]]
        return mesh


def arch_curve_from_teeth(teeth: list[Tooth], step: float = 0.5, extend_mm: float = 7.0,
                          scallop_mm: float = 1.2) -> ArchCurve:
    """Smooth horizontal curve through the tooth origins (in arch order), extended at both ends."""
    order = arch_order(is_upper(teeth[0].fdi))
    by = {t.fdi: t for t in teeth}
    seq = [by[f] for f in order if f in by]
    c = np.array([[t.origin[0], 0.0, t.origin[2]] for t in seq])
    crest = np.array([t.cervical_h for t in seq])
    hbl = np.array([t.half_bl for t in seq])
    # extend along the end tangents
    t0 = c[0] - c[1]
    t1 = c[-1] - c[-2]
    c = np.concatenate([c[:1] + extend_mm * t0 / np.linalg.norm(t0), c, c[-1:] + extend_mm * t1 / np.linalg.norm(t1)])
    crest = np.concatenate([crest[:1], crest, crest[-1:]])
    hbl = np.concatenate([hbl[:1], hbl, hbl[-1:]])
    seg = np.linalg.norm(np.diff(c, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    ss = np.arange(0.0, s[-1] + 1e-9, step)
    pts = np.stack([np.interp(ss, s, c[:, k]) for k in range(3)], axis=1)
    # smooth the polyline (moving average, ends fixed)
    for _ in range(6):
        pts[1:-1] = 0.25 * pts[:-2] + 0.5 * pts[1:-1] + 0.25 * pts[2:]
    tan = np.gradient(pts, axis=0)
    tan /= np.linalg.norm(tan, axis=1, keepdims=True)
    nrm = np.cross(tan, UP)
    sign = -1.0 if is_upper(teeth[0].fdi) else 1.0
    crest_s = np.interp(ss, s, crest)
    hbl_s = np.interp(ss, s, hbl)
    return ArchCurve(pts, tan, nrm, crest_s, hbl_s, sign, scallop_mm)


# ----------------------------------------------------------------------------------- proximal contacts


def _crown_points(t: Tooth, n_theta: int = 40, n_phi: int = 14) -> F64:
    th = np.arange(n_theta) * (2 * np.pi / n_theta)
    ph = np.linspace(0.05, 0.6 * np.pi, n_phi)
    return t.surface(th[None, :], ph[:, None]).reshape(-1, 3)


def proximal_depth(a: Tooth, b: Tooth, pa: F64 | None = None, pb: F64 | None = None) -> float:
    """Radial overlap (mm) of two neighbouring crowns: > 0 they interpenetrate, < 0 they are apart
    (then ≈ minus the gap). Measured on crown surface samples of each against the other's radial surface."""
    pa = _crown_points(a) if pa is None else pa
    pb = _crown_points(b) if pb is None else pb
    th, ph, r = b.to_polar(pa)
    d1 = float(np.max(b.radius(th, ph) - r))
    th, ph, r = a.to_polar(pb)
    d2 = float(np.max(a.radius(th, ph) - r))
    return max(d1, d2)


def _move_to_contact(fixed: Tooth, moving: Tooth, direction: F64, target: float, max_mm: float = 4.0) -> Tooth:
    """Translate ``moving`` along ``direction`` (unit, away from ``fixed``) until its proximal depth
    with ``fixed`` is ``target`` (bisection on the shift, clamped to ±``max_mm``)."""
    pf = _crown_points(fixed)
    pm0 = _crown_points(moving)

    def depth(shift: float) -> float:
        t = moving.translated(shift * direction)
        return proximal_depth(fixed, t, pf, pm0 + shift * direction)

    lo, hi = -max_mm, max_mm  # depth decreases with the shift
    if depth(hi) > target or depth(lo) < target:
        return moving
    for _ in range(10):  # 8 mm / 2^10 -> 0.008 mm
        mid = 0.5 * (lo + hi)
        if depth(mid) > target:
            lo = mid
        else:
            hi = mid
    return moving.translated(hi * direction)


def close_contacts(teeth: list[Tooth], target_mm: float = 0.02) -> list[Tooth]:
    """Re-space one jaw along its arch so that neighbouring crowns touch (``target_mm`` radial overlap,
    i.e. a tight proximal contact) instead of interpenetrating or leaving gaps.

    The two central incisors are moved apart/together symmetrically, then every tooth is moved, from
    the midline outward, horizontally away from its already placed inner neighbour.
    """
    order = arch_order(is_upper(teeth[0].fdi))
    by = {t.fdi: t for t in teeth}
    seq = [by[f] for f in order if f in by]
    mid = len(seq) // 2
    if len(seq) < 2:
        return teeth

    def horizontal(v: F64) -> F64:
        v = np.array([v[0], 0.0, v[2]])
        return v / max(np.linalg.norm(v), 1e-9)

    a, b = seq[mid - 1], seq[mid]
    d = horizontal(b.origin - a.origin)
    # symmetric: move b, then share the shift
    b2 = _move_to_contact(a, b, d, target_mm)
    shift = float(np.dot(b2.origin - b.origin, d))
    seq[mid - 1] = a.translated(-0.5 * shift * d)
    seq[mid] = b.translated(0.5 * shift * d)
    for i in range(mid + 1, len(seq)):
        seq[i] = _move_to_contact(seq[i - 1], seq[i], horizontal(seq[i].origin - seq[i - 1].origin), target_mm)
    for i in range(mid - 2, -1, -1):
        seq[i] = _move_to_contact(seq[i + 1], seq[i], horizontal(seq[i].origin - seq[i + 1].origin), target_mm)
    placed = {t.fdi: t for t in seq}
    return [placed.get(t.fdi, t) for t in teeth]


# ----------------------------------------------------------------------------------------------- the bite


def occlusal_samples(teeth: list[Tooth], n_theta: int = 96, n_phi: int = 40) -> tuple[F64, NDArray[np.int64]]:
    theta = np.arange(n_theta) * (2 * np.pi / n_theta)
    phi = np.linspace(0.0, 0.62 * np.pi, n_phi)
    pts, owner = [], []
    for k, t in enumerate(teeth):
        p = t.surface(theta[None, :], phi[:, None]).reshape(-1, 3)
        pts.append(p)
        owner.append(np.full(p.shape[0], k))
    return np.concatenate(pts), np.concatenate(owner)


def bite_offset(upper: list[Tooth], lower: list[Tooth], gap_mm: float = 0.075,
                lower_samples: tuple[F64, NDArray[np.int64]] | None = None) -> float:
    """Vertical translation ``dy`` (mm, along +y) of the upper teeth that puts the two arches in a bite.

    After moving the upper teeth by ``dy * y`` the smallest distance between upper and lower tooth
    surfaces is ``gap_mm`` (within ~0.01 mm, measured on dense surface samples) and no sample of one
    arch lies inside a tooth of the other. ``lower_samples`` caches ``occlusal_samples(lower)``.
    """
    up_pts, up_own = occlusal_samples(upper)
    lo_pts, lo_own = occlusal_samples(lower) if lower_samples is None else lower_samples
    # coarse: vertical clearance per 0.25 mm column of the horizontal plane
    cell = 0.25
    key_up = np.floor(up_pts[:, [0, 2]] / cell).astype(np.int64)
    key_lo = np.floor(lo_pts[:, [0, 2]] / cell).astype(np.int64)
    base = np.minimum(key_up.min(0), key_lo.min(0))
    dims = np.maximum(key_up.max(0), key_lo.max(0)) - base + 1
    fu = (key_up[:, 0] - base[0]) * dims[1] + (key_up[:, 1] - base[1])
    fl = (key_lo[:, 0] - base[0]) * dims[1] + (key_lo[:, 1] - base[1])
    umin = np.full(dims[0] * dims[1], np.inf)
    lmax = np.full(dims[0] * dims[1], -np.inf)
    np.minimum.at(umin, fu, up_pts[:, 1])
    np.maximum.at(lmax, fl, lo_pts[:, 1])
    both = np.isfinite(umin) & np.isfinite(lmax)
    if not np.any(both):
        raise ValueError("bite: the arches do not overlap horizontally")
    clearance = float(np.min(umin[both] - lmax[both]))
    dy_contact = -clearance
    # candidates: samples in columns whose clearance is within 1.5 mm of the minimum
    near_cols = both & (umin - lmax <= clearance + 1.5)
    cu = near_cols[fu]
    cl = near_cols[fl]
    upc, upo = up_pts[cu], up_own[cu]
    loc, loo = lo_pts[cl], lo_own[cl]
    tree_lo = cKDTree(loc)
    tree_up = cKDTree(upc)
    shift = np.array([0.0, 1.0, 0.0])

    def signed_gap(dy: float) -> float:
        moved = upc + dy * shift
        d, j = tree_lo.query(moved, distance_upper_bound=2.0)
        dmin = float(np.min(d))
        near = d < 0.6
        inside = False
        for k in np.unique(loo[j[near]]):
            sel = near & (loo[np.minimum(j, len(loo) - 1)] == k)
            if np.any(lower[k].inside(moved[sel])):
                inside = True
                break
        if not inside:
            d2, j2 = tree_up.query(loc - dy * shift, distance_upper_bound=0.6)
            near2 = np.isfinite(d2)
            for k in np.unique(upo[j2[near2]]):
                sel = near2 & (upo[np.minimum(j2, len(upo) - 1)] == k)
                if np.any(upper[k].inside(loc[sel] - dy * shift)):
                    inside = True
                    break
        return -dmin if inside else dmin

    lo_dy, hi_dy = dy_contact - 0.3, dy_contact + 0.5
    # Bracket the contact; bounded so that a degenerate draw (e.g. teeth that never separate)
    # fails with a ValueError, which the generators answer by redrawing, instead of looping.
    for _ in range(40):
        if signed_gap(hi_dy) >= gap_mm:
            break
        hi_dy += 0.5
    else:
        raise ValueError("bite construction: the jaws do not separate within 20 mm")
    for _ in range(40):
        if signed_gap(lo_dy) <= gap_mm:
            break
        lo_dy -= 0.3
    else:
        raise ValueError("bite construction: the jaws do not come into contact within 12 mm")
    for _ in range(8):  # bracket 0.8 mm / 2^8 -> 0.003 mm
        mid = 0.5 * (lo_dy + hi_dy)
        if signed_gap(mid) > gap_mm:
            hi_dy = mid
        else:
            lo_dy = mid
    return hi_dy


def settle_teeth(upper: list[Tooth], lower: list[Tooth], gap_mm: float, max_move_mm: float = 1.5) -> list[Tooth]:
    """Move each upper tooth on its own toward the lower jaw (at most ``max_move_mm``) until its own
    first contact is ``gap_mm`` away: every tooth with an antagonist ends up in contact, like a real
    intercuspidation. Returns the moved upper teeth."""
    lo_pts, lo_own = occlusal_samples(lower)
    out = []
    for t in upper:
        near = np.hypot(lo_pts[:, 0] - t.origin[0], lo_pts[:, 2] - t.origin[2]) < 12.0
        try:
            dy = bite_offset([t], lower, gap_mm, (lo_pts[near], lo_own[near]))
        except ValueError:
            dy = 0.0
        dy = float(np.clip(dy, -max_move_mm, 0.0))
        out.append(t.translated(np.array([0.0, dy, 0.0])))
    return out


def settle_lower_teeth(upper: list[Tooth], lower: list[Tooth], gap_mm: float, max_move_mm: float = 1.5) -> list[Tooth]:
    """The counterpart of :func:`settle_teeth` for the lower jaw: each lower tooth rises on its own (at
    most ``max_move_mm``) until its first contact with the (fixed) upper jaw is ``gap_mm`` away, so that
    a tooth the upper settling left without contact gets one. Returns the moved lower teeth."""
    up_pts, up_own = occlusal_samples(upper)
    out = []
    for t in lower:
        near = np.hypot(up_pts[:, 0] - t.origin[0], up_pts[:, 2] - t.origin[2]) < 12.0
        if not np.any(near):
            out.append(t)
            continue
        owners = np.unique(up_own[near])
        sub = [upper[k] for k in owners]
        try:
            # moving the upper teeth by dy equals moving this lower tooth by -dy
            dy = bite_offset(sub, [t], gap_mm)
        except ValueError:
            dy = 0.0
        dy = float(np.clip(-dy, 0.0, max_move_mm))
        out.append(t.translated(np.array([0.0, dy, 0.0])))
    return out


def arch_surface_mesh(teeth: list[Tooth], curve: ArchCurve, n_theta: int = 48, n_phi: int = 32,
                      skip_fdi: int | None = None) -> tuple[Mesh, Mesh]:
    """The visible scan surface of one jaw: (gingiva band, teeth above the gum).

    Tooth faces entirely more than 0.2 mm under the gingiva are dropped, and so are band faces inside a
    tooth. ``skip_fdi`` leaves one tooth out (the prepared tooth, replaced by its die).
    """
    band = curve.band_mesh()
    bv = band.vertices
    inside = np.zeros(bv.shape[0], dtype=bool)
    for t in teeth:
        near = np.linalg.norm(bv - t.origin, axis=1) < 14.0
        if np.any(near):
            inside[near] |= t.inside(bv[near])
    assert band.faces is not None
    band = keep_faces(band, ~np.all(inside[band.faces], axis=1))
    parts = []
    for t in teeth:
        if t.fdi == skip_fdi:
            continue
        m = t.grid_mesh(n_theta, n_phi)
        g, _ = curve.gingiva_height(m.vertices)
        h = curve.sign * m.vertices[:, 1]
        below = h < g - 0.2
        assert m.faces is not None
        parts.append(keep_faces(m, ~np.all(below[m.faces], axis=1)))
    return band, merge_meshes(parts)
