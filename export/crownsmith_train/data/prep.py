"""Simulated crown preparation of one tooth: margin line, die and ground-truth crown.

Works on a :class:`~crownsmith_train.data.dentition.Tooth` (radial function in its frame) and the
gingiva of its jaw (:class:`~crownsmith_train.data.dentition.ArchCurve`):

* gingival line: per azimuth, where the tooth surface goes under the gingiva band;
* margin line: ``margin_above_mm`` above the gingival line (supragingival, follows the gingiva);
* ground truth crown: the tooth surface from the occlusal pole down to the margin, an open shell whose
  boundary row is the margin line, outward winding and normals;
* die: the same surface, reduced by ``occlusal_mm`` occlusally and ``axial_mm`` axially from a smoothed
  copy (no cusps), with a chamfer that meets the tooth at the margin, an occlusal taper (no undercuts),
  and the unprepared root surface from the margin down to the gingival line.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import gaussian_filter1d, uniform_filter1d

from crownsmith_train.data.case_io import Mesh
from crownsmith_train.data.dentition import ArchCurve, Tooth, grid_to_mesh
from crownsmith_train.geometry import apply_linear, resample_polyline_spacing, vertex_normals

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class PrepParams:
    """Preparation geometry (mm unless stated)."""

    occlusal_mm: float = 1.75
    axial_mm: float = 1.25
    chamfer_mm: float = 0.9  # height over which the reduction grows from 0 at the margin to full
    margin_above_mm: float = 0.5
    taper_deg: float = 6.0  # convergence of each axial wall toward occlusal
    n_theta: int = 128
    n_rows: int = 40
    margin_spacing_mm: float = 0.3
    #: every die row above the margin at least this much higher (along the tooth axis) than the row
    #: below it, mm; 0 = off (the dies of the data of models 2.0–2.3 and held-out set v1)
    min_rise_mm: float = 0.0

    @staticmethod
    def sample(rng: np.random.Generator, margin_above_mm: tuple[float, float] = (0.3, 0.8)) -> "PrepParams":
        """Random but plausible parameters (occlusal 1.5–2, axial 1–1.5, margin ``margin_above_mm``
        above the gum, default 0.3–0.8)."""
        return PrepParams(
            occlusal_mm=float(rng.uniform(1.5, 2.0)),
            axial_mm=float(rng.uniform(1.0, 1.5)),
            chamfer_mm=float(rng.uniform(0.7, 1.1)),
            margin_above_mm=float(rng.uniform(*margin_above_mm)),
            taper_deg=float(rng.uniform(4.0, 8.0)),
        )


@dataclass
class Preparation:
    """Result of :func:`prepare`.

    Attributes:
        margin: ``(M, 3)`` mm, the margin line resampled to ~``margin_spacing_mm`` (ordered, closed,
            counter-clockwise seen from the occlusal side).
        crown_gt: open shell (outer crown surface above the margin), outward normals.
        die: the prepared stump from the gingival line up, open at the bottom.
        margin_rows: ``(n_theta, 3)`` the margin as the boundary row of ``crown_gt``.
    """

    margin: F64
    crown_gt: Mesh
    die: Mesh
    margin_rows: F64


def _crossing_phi(tooth: Tooth, curve: ArchCurve, theta: F64, level_mm: float) -> F64:
    """Per azimuth, the first polar angle (from the top down) where the surface height drops below
    ``gingiva + level_mm``."""
    phis = np.linspace(0.25 * np.pi, 0.985 * np.pi, 360)
    pts = tooth.surface(theta[None, :], phis[:, None])  # (P, T, 3)
    flat = pts.reshape(-1, 3)
    g, _ = curve.gingiva_height(flat)
    rel = (curve.sign * flat[:, 1] - g - level_mm).reshape(pts.shape[:2])  # (P, T)
    below = rel < 0
    first = np.where(below.any(axis=0), below.argmax(axis=0), len(phis) - 1)
    first = np.maximum(first, 1)
    cols = np.arange(theta.size)
    r0, r1 = rel[first - 1, cols], rel[first, cols]
    frac = np.clip(r0 / np.where(r0 - r1 != 0, r0 - r1, 1.0), 0.0, 1.0)
    return phis[first - 1] + frac * (phis[first] - phis[first - 1])


def _smooth_periodic(x: F64, size: int) -> F64:
    return uniform_filter1d(x, size=size, mode="wrap")


def prepare(tooth: Tooth, curve: ArchCurve, params: PrepParams = PrepParams()) -> Preparation:
    """Prepare ``tooth`` (see the module docstring). Raises ``ValueError`` when no margin is found."""
    nt, nr = params.n_theta, params.n_rows
    theta = np.arange(nt) * (2 * np.pi / nt)
    phi_g = _smooth_periodic(_smooth_periodic(_crossing_phi(tooth, curve, theta, 0.0), 15), 15)
    phi_m = _smooth_periodic(_smooth_periodic(_crossing_phi(tooth, curve, theta, params.margin_above_mm), 15), 15)
    phi_m = np.minimum(phi_m, phi_g - 0.02)
    if np.any(phi_m < 0.3 * np.pi):
        raise ValueError(f"tooth {tooth.fdi}: the gingiva covers the crown; no margin can be placed")

    # ground truth: rows k = 1..nr at phi = phi_m * k / nr (row nr = margin), plus the occlusal pole
    k = np.arange(1, nr + 1) / nr
    phi_rows = k[:, None] * phi_m[None, :]  # (nr, nt)
    gt_rows = tooth.surface(np.broadcast_to(theta, phi_rows.shape), phi_rows)
    top = tooth.surface(np.zeros(1), np.zeros(1))[0]
    crown = grid_to_mesh(gt_rows, top=top)
    crown.normals, _ = vertex_normals(crown.vertices, crown.faces)
    margin_rows = gt_rows[-1]

    # die: reduce a smoothed radial profile, chamfer at the margin, then enforce the occlusal taper
    r = tooth.radius(np.broadcast_to(theta, phi_rows.shape), phi_rows)  # (nr, nt)
    r_s = gaussian_filter1d(gaussian_filter1d(r, 3.0, axis=0, mode="nearest"), 4.0, axis=1, mode="wrap")
    cosp = np.cos(phi_rows)
    red = np.where(cosp > 0, params.occlusal_mm * cosp**2 + params.axial_mm * (1 - cosp**2), params.axial_mm)
    # arc length above the margin along each column (mm), for the chamfer ramp
    seg = np.linalg.norm(np.diff(gt_rows, axis=0), axis=2)  # (nr-1, nt)
    above = np.concatenate([np.cumsum(seg[::-1], axis=0)[::-1], np.zeros((1, nt))], axis=0)
    w = np.clip(above / params.chamfer_mm, 0.0, 1.0)
    w = w * w * (3 - 2 * w)
    # the smoothed stump may not come closer than 85 % of the nominal reduction to the tooth anywhere
    # (fissures), so the crown has room for its material everywhere
    r_die = (1 - w) * r + w * np.maximum(np.minimum(r_s - red, r - 0.85 * red), 0.5)
    dirs = tooth.directions(np.broadcast_to(theta, phi_rows.shape), phi_rows)
    die_rows = tooth.origin + r_die[..., None] * dirs
    # taper: walking up from the margin the horizontal radius may not grow (plus convergence)
    local = apply_linear(die_rows - tooth.origin, tooth.axes)  # (nr, nt, 3)
    rho = np.hypot(local[..., 0], local[..., 1])
    z = local[..., 2]
    tan_t = np.tan(np.radians(params.taper_deg))
    start = nr - 1
    for i in range(start - 1, -1, -1):
        if params.min_rise_mm > 0:
            # reduced along rays that point up, the chamfer of a crown whose wall leans in over a
            # high (scalloped) margin would dip below the margin: a moat inside a raised lip, which
            # a die cut along the margin splits off (the real held-out teeth 24, 27, 31, 33)
            z[i] = np.maximum(z[i], z[i + 1] + params.min_rise_mm)
        dz = np.maximum(z[i] - z[i + 1], 0.0)
        lim = rho[i + 1] - tan_t * dz * w[i]
        rho[i] = np.minimum(rho[i], np.maximum(lim, 0.0))
    ang = np.arctan2(local[..., 1], local[..., 0])
    local2 = np.stack([rho * np.cos(ang), rho * np.sin(ang), z], axis=-1)
    die_rows = tooth.origin + apply_linear(local2, tooth.axes.T)
    die_top = tooth.origin + np.array([0.0, 0.0, z[0].mean()]) @ tooth.axes
    # below the margin: the unprepared root surface down to the gingival line (4 rows)
    kb = np.arange(1, 5) / 4
    phi_b = phi_m[None, :] + kb[:, None] * (phi_g - phi_m)[None, :]
    below_rows = tooth.surface(np.broadcast_to(theta, phi_b.shape), phi_b)
    die = grid_to_mesh(np.concatenate([die_rows, below_rows]), top=die_top)
    die.normals, _ = vertex_normals(die.vertices, die.faces)

    margin = resample_polyline_spacing(margin_rows, params.margin_spacing_mm, min_points=16)
    d = np.diff(np.vstack([margin, margin[:2]]), axis=0)
    cos_turn = np.einsum("ij,ij->i", d[:-1], d[1:]) / (np.linalg.norm(d[:-1], axis=1) * np.linalg.norm(d[1:], axis=1))
    if np.min(cos_turn) < 0.5:  # a turn sharper than 60° between 0.3 mm steps: not a real margin
        raise ValueError(f"tooth {tooth.fdi}: the margin line has a spike (turn of "
                         f"{np.degrees(np.arccos(np.min(cos_turn))):.0f}°)")
    return Preparation(margin=margin, crown_gt=crown, die=die, margin_rows=margin_rows)
