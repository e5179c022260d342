"""Template baseline: the classical CAD-library crown.

For the tooth position (FDI) take a mean crown from a library and place it by fitting its cervical
ring to the given margin line with a similarity transform (rotation, translation, isotropic
scale; iterative closest points with the closed-form Umeyama step). Works in the model frame.

Libraries (:class:`TemplateLibrary`, per FDI: points ``(T, 3)``, unit normals ``(T, 3)``,
cervical ring ``(R, 3)``, all model frame):

* ``from_training(items)`` — the mean GT crown per FDI of the training set: starting from the
  medoid case, points are averaged over nearest-neighbour correspondences (3 rounds). This is
  what a lab's library would hold for the population the data comes from.
* ``from_ssm(dir)`` — the SSM mean shapes (``../shared/data/teeth-ssm``), brought into a
  canonical model frame of the mean arch (z occlusal, y toward the arch centre, origin at the
  ring centroid, ``scale_per_mm`` of the context spec).

The cervical ring of a template is the lowest point (min z) in each of ``ring_bins`` angular bins
around the template's vertical axis.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from .context import ContextSpec

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]

__all__ = [
    "Template",
    "TemplateLibrary",
    "cervical_ring",
    "umeyama",
    "fit_similarity_icp",
    "SSM_DIR",
]

SSM_DIR = Path(__file__).resolve().parents[3] / "shared" / "data" / "teeth-ssm"


def cervical_ring(points: F64, bins: int = 48, outer: float = 0.75) -> F64:
    """Cervical ring of a crown standing on +z: per angular bin around the vertical axis through
    the xy-centroid, the lowest point among the bin's *outer* points (xy radius ≥ ``outer`` × the
    bin's largest radius), so that a closed bottom or points near the axis are ignored.
    ``(T, 3)`` → ``(≤ bins, 3)`` (empty bins skipped), angle order."""
    c = points[:, :2].mean(0)
    dx, dy = points[:, 0] - c[0], points[:, 1] - c[1]
    ang = np.arctan2(dy, dx)
    rad = np.hypot(dx, dy)
    b = np.minimum(((ang + np.pi) / (2 * np.pi) * bins).astype(int), bins - 1)
    ring = []
    for k in range(bins):
        sel = np.flatnonzero(b == k)
        if sel.size:
            sel = sel[rad[sel] >= outer * rad[sel].max()]
            ring.append(points[sel[np.argmin(points[sel, 2])]])
    return np.asarray(ring)


def umeyama(src: F64, dst: F64, with_scale: bool = True) -> tuple[float, F64, F64]:
    """Least-squares similarity ``dst ≈ s R src + t`` for corresponding ``(N, 3)`` sets (Umeyama 1991)."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    cov = xd.T @ xs / src.shape[0]
    u, d, vt = np.linalg.svd(cov)
    sgn = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sgn[2, 2] = -1.0
    rot = u @ sgn @ vt
    var_s = (xs**2).sum() / src.shape[0]
    s = float(np.trace(np.diag(d) @ sgn) / var_s) if with_scale and var_s > 0 else 1.0
    t = mu_d - s * rot @ mu_s
    return s, rot, t


def fit_similarity_icp(
    ring: F64, margin: F64, iters: int = 20, with_scale: bool = True, max_angle: float = 0.6
) -> tuple[float, F64, F64]:
    """Similarity aligning a template ring to a margin line (both ``(·, 3)``, model frame).

    Symmetric ICP: each round pairs every ring point with its nearest margin point and every
    margin point with its nearest (transformed) ring point, then solves :func:`umeyama` on all
    pairs. Starts at the identity (the model frame is already canonical). Rotations beyond
    ``max_angle`` rad from the identity are rejected (the previous estimate is kept).
    """
    s, rot, t = 1.0, np.eye(3), np.zeros(3)
    mtree = cKDTree(margin)
    for _ in range(iters):
        cur = s * ring @ rot.T + t
        _, i_rm = mtree.query(cur)
        _, i_mr = cKDTree(cur).query(margin)
        src = np.concatenate([ring, ring[i_mr]])
        dst = np.concatenate([margin[i_rm], margin])
        s2, r2, t2 = umeyama(src, dst, with_scale)
        ang = np.arccos(np.clip((np.trace(r2) - 1) / 2, -1, 1))
        if ang > max_angle or not (0.5 < s2 < 2.0):
            break
        s, rot, t = s2, r2, t2
    return s, rot, t


@dataclass
class Template:
    """One library crown (model frame): ``points``/``normals`` ``(T, 3)``, ``ring`` ``(R, 3)``."""

    points: F64
    normals: F64
    ring: F64
    n_cases: int = 0


def _normalize(v: F64) -> F64:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _mean_shape(clouds: list[tuple[F64, F64]], rounds: int = 3) -> tuple[F64, F64]:
    """Mean of oriented point sets by nearest-neighbour correspondences from the medoid."""
    if len(clouds) == 1:
        return clouds[0]
    trees = [cKDTree(p) for p, _ in clouds]
    n = len(clouds)
    if n <= 40:
        sub = [p[:: max(1, len(p) // 512)] for p, _ in clouds]
        cost = np.zeros((n, n))
        for i in range(n):
            for j in range(n):
                if i != j:
                    cost[i, j] = trees[j].query(sub[i])[0].mean() + trees[i].query(sub[j])[0].mean()
        ref_p, ref_n = clouds[int(cost.sum(1).argmin())]
    else:
        ref_p, ref_n = clouds[0]
    ref_p, ref_n = ref_p.copy(), ref_n.copy()
    for _ in range(rounds):
        acc_p = np.zeros_like(ref_p)
        acc_n = np.zeros_like(ref_n)
        for (p, nrm), tree in zip(clouds, trees):
            _, idx = tree.query(ref_p)
            acc_p += p[idx]
            acc_n += nrm[idx]
        ref_p, ref_n = acc_p / n, _normalize(acc_n)
    return ref_p, ref_n


@dataclass
class TemplateLibrary:
    """Mean crowns per FDI, model frame (see the module docstring)."""

    templates: dict[int, Template] = field(default_factory=dict)
    source: str = ""
    ring_bins: int = 48
    #: heights (model units above the template's lowest point) at which a cervical ring is tried;
    #: the SSM crowns reach further down than a preparation margin, so their ring level is searched
    #: and the part below the fitted ring is cut away. ``(0.0,)`` = the template's own ring only.
    ring_levels: tuple[float, ...] = (0.0,)
    #: fit the isotropic scale too (similarity) or only a rigid motion
    with_scale: bool = True

    # ---------------------------------------------------------------- construction
    @classmethod
    def from_training(cls, items: Iterable[dict[str, np.ndarray]], ring_bins: int = 48) -> "TemplateLibrary":
        """From dataset items (``gt_points``, ``gt_normals``, ``fdi``; see ``dataset.py``)."""
        by_fdi: dict[int, list[tuple[F64, F64]]] = {}
        for it in items:
            by_fdi.setdefault(int(it["fdi"]), []).append(
                (np.asarray(it["gt_points"], np.float64), np.asarray(it["gt_normals"], np.float64))
            )
        lib = cls(source="training-set mean GT crown per FDI", ring_bins=ring_bins)
        for fdi, clouds in sorted(by_fdi.items()):
            p, n = _mean_shape(clouds)
            lib.templates[fdi] = Template(p, n, cervical_ring(p, ring_bins), len(clouds))
        return lib

    @classmethod
    def from_ssm(cls, ssm_dir: str | Path = SSM_DIR, ring_bins: int = 48,
                 scale_per_mm: float = ContextSpec().scale_per_mm) -> "TemplateLibrary":
        """From the SSM mean shapes (``ssm/eigValVec/meanAlignedPG_<fdi>.npy``, mm, SSM frame:
        x patient left, y vertical, z anterior). Normals are estimated from the points (PCA of 16
        neighbours, oriented away from the tooth centroid)."""
        ev = Path(ssm_dir) / "ssm" / "eigValVec"
        files = sorted(ev.glob("meanAlignedPG_*.npy"))
        if not files:
            raise FileNotFoundError(f"no SSM mean shapes under {ev}")
        shapes = {int(f.stem.split("_")[-1]): np.load(f).astype(np.float64) for f in files}
        lib = cls(source=f"SSM mean shapes ({ev})", ring_bins=ring_bins,
                  ring_levels=(0.0, 0.05, 0.1, 0.15, 0.2, 0.25))
        for fdi, pts in shapes.items():
            upper = fdi // 10 in (1, 2)
            jaw = np.concatenate([p for f, p in shapes.items() if (f // 10 in (1, 2)) == upper])
            z = np.array([0.0, -1.0, 0.0]) if upper else np.array([0.0, 1.0, 0.0])
            g = jaw.mean(0) - pts.mean(0)
            h = g - (g @ z) * z
            y = h / np.linalg.norm(h)
            x = np.cross(y, z)
            rot = np.stack([x, y, z])
            local = (pts - pts.mean(0)) @ rot.T
            ring_mm = cervical_ring(local, ring_bins)
            local = (local - ring_mm.mean(0)) * scale_per_mm
            nrm = _estimate_normals(local)
            lib.templates[fdi] = Template(local, nrm, cervical_ring(local, ring_bins), 0)
        return lib

    # ---------------------------------------------------------------- prediction
    def predict(self, margin: F64, fdi: int, n_points: int = 2048) -> tuple[F32, F32, dict]:
        """Place the template of ``fdi`` on ``margin`` ``(M, 3)`` (model frame).

        Unknown FDI (not in the library, or 0): every template is fitted and the one with the
        smallest ring-to-margin residual is kept. Returns points, normals ``(n_points, 3)`` f32
        and a dict with the fitted ``scale``, ``fdi`` used and ``residual`` (model units).
        """
        margin = np.asarray(margin, np.float64)
        cands = [fdi] if fdi in self.templates else sorted(self.templates)
        mtree = cKDTree(margin)
        best = None
        for f in cands:
            t = self.templates[f]
            zmin = t.points[:, 2].min()
            for lv in self.ring_levels:
                ring0 = t.ring if lv == 0.0 else cervical_ring(t.points[t.points[:, 2] >= zmin + lv], self.ring_bins)
                s, rot, tr = fit_similarity_icp(ring0, margin, with_scale=self.with_scale)
                ring = s * ring0 @ rot.T + tr
                res = mtree.query(ring)[0].mean() + cKDTree(ring).query(margin)[0].mean()
                if best is None or res < best[0]:
                    best = (res, f, s, rot, tr, lv, ring)
        res, f, s, rot, tr, lv, ring = best  # type: ignore[misc]
        t = self.templates[f]
        pts = s * t.points @ rot.T + tr
        nrm = t.normals @ rot.T
        if lv > 0.0:  # cut the template below the fitted ring (nearest ring point in xy)
            _, j = cKDTree(ring[:, :2]).query(pts[:, :2])
            keep = pts[:, 2] >= ring[j, 2] - 0.02
            if keep.sum() >= 64:
                pts, nrm = pts[keep], nrm[keep]
        idx = np.arange(n_points) % pts.shape[0]
        info = {"scale": s, "fdi": f, "residual": float(res), "ring_level": lv}
        return pts[idx].astype(np.float32), nrm[idx].astype(np.float32), info

    # ---------------------------------------------------------------- persistence
    def save(self, path: str | Path) -> None:
        arrays: dict[str, np.ndarray] = {"source": np.asarray(self.source)}
        for f, t in self.templates.items():
            arrays[f"p{f}"] = t.points
            arrays[f"n{f}"] = t.normals
            arrays[f"r{f}"] = t.ring
            arrays[f"c{f}"] = np.asarray(t.n_cases)
        np.savez(path, **arrays)

    @classmethod
    def load(cls, path: str | Path) -> "TemplateLibrary":
        with np.load(path) as z:
            lib = cls(source=str(z["source"]))
            for k in z.files:
                if k.startswith("p"):
                    f = int(k[1:])
                    lib.templates[f] = Template(z[k], z[f"n{f}"], z[f"r{f}"], int(z[f"c{f}"]))
        return lib


def _estimate_normals(points: F64, k: int = 16) -> F64:
    tree = cKDTree(points)
    _, idx = tree.query(points, k=min(k, len(points)))
    nb = points[idx] - points[idx].mean(1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", nb, nb)
    _, vecs = np.linalg.eigh(cov)
    n = vecs[:, :, 0]
    c = points.mean(0)
    flip = ((points - c) * n).sum(1) < 0
    n[flip] *= -1
    return _normalize(n)
