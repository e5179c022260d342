"""Cases from the statistical shape model of ``../shared/data/teeth-ssm`` (never copied into the repo).

Data (see ``shared/data/README.md``): per FDI a mean crown of 1500 corresponding points placed in a
mean arch, 100 PCA modes (``eigVec`` 4500 × 100, flattened row-major ``x0 y0 z0 x1 …``) with variances
``eigVal``, per-tooth pose covariances (6 × 6) and a joint 28 × 28 scale covariance. Frame: x = patient
left, y = vertical (up), z = anterior; the upper and the lower arch are each centred on their own.

Tooth sampling: ``mean + Σ_i b_i sqrt(λ_i) v_i`` over the first ``n_modes`` (20) modes,
``b_i ~ N(0, 1)`` truncated to ±3. Pose: translation ``t`` and rotation vector ``ω`` drawn from the
tooth's pose covariance scaled by ``pose_scale`` (the matrices are read as ``[t (mm), ω (rad)]``:
their first three variances are 0.3–6.5, plausible only as mm², the last three 0.01–0.05, plausible as
rad², although the data README says "rotation vector, translation"), isotropic scale ``1 + ε`` with
``ε`` from the joint scale covariance, all about the tooth centroid.

Meshing: the by-FDI reference meshes (2,796 vertices) do not share the SSM's 1500-point
correspondence, so faces are built once per FDI from the mean shape: the convex hull of the point
directions seen from the centroid (a spherical triangulation, valid because crowns are nearly
star-shaped); triangles with an edge > 3× the median edge (those bridging the open cervical side) are
dropped. The faces are reused for every sample (correspondence). Each sampled crown is then turned into
a radial function (21 barycentric points per triangle binned on a 72 × 48 polar grid around the
occlusal axis, maximum radius per bin, holes filled, a root stump added below the cervical rim,
lightly smoothed; centre on the axis at 20 % of the crown height) so the rest is
shared with the procedural generator (``dentition.py``, ``prep.py``, ``synth.py``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import RectBivariateSpline
from scipy.ndimage import distance_transform_edt, gaussian_filter1d, median_filter
from scipy.spatial import ConvexHull

from crownsmith_train.data.case_io import Case, CaseError
from crownsmith_train.data.dentition import ALL_FDI, UP, Tooth, arch_order, is_upper
from crownsmith_train.data.synth import assemble_case
from crownsmith_train.geometry import apply_linear, rotation_matrix

F64 = NDArray[np.float64]

#: default location of the SSM, relative to the repository root
DEFAULT_SSM_DIR = Path(__file__).resolve().parents[3] / ".." / "shared" / "data" / "teeth-ssm"


class SsmMissing(CaseError):
    """The SSM data folder is absent or incomplete."""


def resolve_ssm_dir(path: str | Path | None = None) -> Path:
    """The SSM folder (``teeth-ssm``); raise :class:`SsmMissing` with a clear next step if absent."""
    p = Path(path) if path is not None else DEFAULT_SSM_DIR
    p = p.resolve()
    probe = p / "ssm" / "eigValVec" / "meanAlignedPG_36.npy"
    if not probe.is_file():
        raise SsmMissing(
            f"{p}: the teeth SSM is not there (expected {probe.relative_to(p)}); "
            "pass --ssm-dir /path/to/shared/data/teeth-ssm, or use --source procedural"
        )
    return p


@dataclass(frozen=True)
class ToothModel:
    """SSM of one FDI: mean ``(1500, 3)``, modes ``(4500, K)``, std devs ``(K,)``, faces ``(F, 3)``."""

    fdi: int
    mean: F64
    modes: F64
    std: F64
    faces: NDArray[np.int64]
    pose_cov: F64  # (6, 6): translation mm, rotation vector rad
    tangent: F64  # (3,) horizontal mesio-distal direction in the mean arch (toward the left side)


@dataclass(frozen=True)
class SsmData:
    folder: Path
    teeth: dict[int, ToothModel]
    scale_cov: F64  # (28, 28) in the order of ALL_FDI


def _faces_from_mean(mean: F64) -> NDArray[np.int64]:
    c = mean.mean(axis=0)
    d = mean - c
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    hull = ConvexHull(d)
    faces = hull.simplices.astype(np.int64)
    # orient outward (as seen from the centroid)
    n = np.cross(d[faces[:, 1]] - d[faces[:, 0]], d[faces[:, 2]] - d[faces[:, 0]])
    flip = np.einsum("ij,ij->i", n, d[faces].mean(axis=1)) < 0
    faces[flip] = faces[flip][:, [0, 2, 1]]
    e = np.linalg.norm(mean[faces] - mean[np.roll(faces, 1, axis=1)], axis=2).max(axis=1)
    return faces[e <= 3.0 * np.median(e)]


@lru_cache(maxsize=4)
def load_ssm(folder: str | Path | None = None, n_modes: int = 20) -> SsmData:
    """Load (and cache) the SSM: means, the first ``n_modes`` modes, pose and scale covariances, faces."""
    root = resolve_ssm_dir(folder)
    ev = root / "ssm" / "eigValVec"
    pose = np.load(root / "ssm" / "cpdGpParams" / "PoseCovMats.npy").astype(np.float64)
    scale = np.load(root / "ssm" / "cpdGpParams" / "ScaleCovMat.npy").astype(np.float64)
    means = {f: np.load(ev / f"meanAlignedPG_{f}.npy").astype(np.float64) for f in ALL_FDI}
    centroids = {f: m.mean(axis=0) for f, m in means.items()}
    teeth = {}
    for k, f in enumerate(ALL_FDI):
        vec = np.load(ev / f"eigVec_{f}.npy", mmap_mode="r")[:, :n_modes].astype(np.float64)
        val = np.load(ev / f"eigVal_{f}.npy")[:n_modes].astype(np.float64)
        order = arch_order(is_upper(f))
        i = order.index(f)
        prev_c = centroids[order[max(i - 1, 0)]]
        next_c = centroids[order[min(i + 1, len(order) - 1)]]
        t = next_c - prev_c
        t[1] = 0.0
        t /= np.linalg.norm(t)
        teeth[f] = ToothModel(f, means[f], vec, np.sqrt(np.maximum(val, 0.0)), _faces_from_mean(means[f]),
                              pose[k], t)
    return SsmData(root, teeth, scale)


def sample_shape(model: ToothModel, rng: np.random.Generator, truncate: float = 3.0,
                 shape_scale: float = 1.0) -> F64:
    """A plausible crown ``(1500, 3)`` mm: mean + Σ b_i σ_i v_i, b ~ N(0, 1) truncated to ±``truncate``."""
    b = np.clip(rng.standard_normal(model.std.size), -truncate, truncate) * shape_scale
    return model.mean + (model.modes @ (b * model.std)).reshape(-1, 3)


def _fill_nearest(values: F64, filled: NDArray[np.bool_]) -> F64:
    """Fill the empty cells of a ``(P, T)`` grid (periodic in T) with the nearest filled value."""
    t = values.shape[1]
    tiled_v = np.concatenate([values, values, values], axis=1)
    tiled_f = np.concatenate([filled, filled, filled], axis=1)
    _, (ii, jj) = distance_transform_edt(~tiled_f, return_indices=True)
    out = tiled_v[ii, jj]
    return out[:, t : 2 * t]


_BARY = np.array([[i, j, 5 - i - j] for i in range(6) for j in range(6 - i)], dtype=float) / 5.0  # (21, 3)


def radial_function(points: F64, faces: NDArray[np.int64], origin: F64, axes: F64, seed: int,
                    n_theta: int = 72, n_phi: int = 48, taper: float = 0.18, root_mm: float = 4.0,
                    sigma: float = 0.8, pole_arc_mm: float = 0.0):
    """Radial function of an open crown surface around ``origin`` in the frame ``axes`` (rows e1 e2 e3).

    ``seed`` is unused (the surface coverage is a deterministic barycentric grid); kept for API
    stability. Returns ``(radius(theta, phi), rim_h)``: a vectorised callable, and the height (along e3, relative
    to ``origin``) of the cervical rim per azimuth ``(n_theta,)``. Below the rim the surface continues
    as a root stump converging by ``taper`` (horizontal mm per vertical mm), ``root_mm`` deep.
    ``sigma`` (bins) is the Gaussian smoothing of the grid (0.8 for the SSM points; the detailed
    anatomical crowns use a finer grid and less smoothing, ``anatomical.py``). ``pole_arc_mm`` > 0
    additionally smooths each row along theta over at least that arc length (mm), which removes the
    noise of the tiny bins near the poles of a fine grid (0 = off, the SSM path).
    """
    # dense deterministic coverage of every triangle (a barycentric grid; area weighting is not needed
    # for a per-bin maximum)
    pts = np.concatenate([np.einsum("kj,fjd->fkd", _BARY, points[faces]).reshape(-1, 3), points])
    local = apply_linear(pts - origin, axes)
    r = np.linalg.norm(local, axis=1)
    phi = np.arccos(np.clip(local[:, 2] / np.maximum(r, 1e-12), -1, 1))
    theta = np.mod(np.arctan2(local[:, 1], local[:, 0]), 2 * np.pi)
    it = np.minimum((theta / (2 * np.pi) * n_theta).astype(int), n_theta - 1)
    ip = np.minimum((phi / np.pi * n_phi).astype(int), n_phi - 1)
    grid = np.full((n_phi, n_theta), -np.inf)
    np.maximum.at(grid, (ip, it), r)
    filled = np.isfinite(grid)
    # rim: per column the deepest filled row (no surface lies below the cervical opening), median
    # filtered along theta so that a sparsely sampled column does not make a streak
    rows = np.arange(n_phi)[:, None]
    last = np.where(filled, rows, -1).max(axis=0)
    rim = median_filter(last, size=7, mode="wrap")
    rim = np.clip(rim, n_phi // 3, n_phi - 2)
    crown = filled & (rows <= rim[None, :])
    grid = _fill_nearest(np.where(crown, grid, 0.0), crown)
    phi_c = (np.arange(n_phi) + 0.5) * (np.pi / n_phi)
    theta_c = (np.arange(n_theta) + 0.5) * (2 * np.pi / n_theta)
    phi_rim = phi_c[rim]
    r_rim = grid[rim, np.arange(n_theta)]
    rho_rim = r_rim * np.sin(phi_rim)
    z_rim = r_rim * np.cos(phi_rim)
    # root stump below the rim: wall rho(z) = rho_rim + taper (z - z_rim), flat bottom root_mm deeper
    below = rows > rim[None, :]
    sp, cp = np.sin(phi_c)[:, None], np.cos(phi_c)[:, None]
    wall = (rho_rim - taper * z_rim)[None, :] / np.maximum(sp - taper * cp, 1e-6)
    bottom = (-(z_rim - root_mm))[None, :] / np.maximum(-cp, 1e-6)
    stump = np.minimum(wall, np.where(cp < 0, bottom, np.inf))
    grid = np.where(below, stump, grid)
    # light smoothing: removes the noise of the per-bin maximum and the step at the rim
    grid = gaussian_filter1d(gaussian_filter1d(grid, sigma, axis=0, mode="nearest"), sigma, axis=1, mode="wrap")
    if pole_arc_mm > 0:
        dth = 2 * np.pi / n_theta
        for i in range(n_phi):
            bins = pole_arc_mm / max(float(np.mean(grid[i])) * np.sin(phi_c[i]) * dth, 1e-6)
            if bins > sigma:
                grid[i] = gaussian_filter1d(grid[i], min(bins, n_theta / 4), mode="wrap")
    # periodic padding in theta for the spline
    pad = 4
    th = np.concatenate([theta_c[-pad:] - 2 * np.pi, theta_c, theta_c[:pad] + 2 * np.pi])
    gg = np.concatenate([grid[:, -pad:], grid, grid[:, :pad]], axis=1)
    spline = RectBivariateSpline(phi_c, th, gg, kx=3, ky=3, s=0)
    # the bicubic spline sampled 4x finer once, then bilinear look-ups (much faster than spline.ev)
    n_pf, n_tf = 4 * n_phi, 4 * n_theta
    phi_f = np.linspace(phi_c[0], phi_c[-1], n_pf)
    theta_f = np.arange(n_tf) * (2 * np.pi / n_tf)
    fine = np.maximum(spline(phi_f, theta_f), 0.3)  # (n_pf, n_tf)
    dphi = phi_f[1] - phi_f[0]
    dth = 2 * np.pi / n_tf

    def radius(theta_q: F64, phi_q: F64) -> F64:
        theta_q, phi_q = np.broadcast_arrays(np.asarray(theta_q, float), np.asarray(phi_q, float))
        u = np.clip((phi_q - phi_f[0]) / dphi, 0.0, n_pf - 1.000001)
        v = np.mod(theta_q, 2 * np.pi) / dth
        i0 = u.astype(np.int64)
        j0 = np.minimum(v.astype(np.int64), n_tf - 1)
        fu, fv = u - i0, v - j0
        j1 = (j0 + 1) % n_tf
        a = fine[i0, j0] * (1 - fv) + fine[i0, j1] * fv
        b = fine[i0 + 1, j0] * (1 - fv) + fine[i0 + 1, j1] * fv
        return a * (1 - fu) + b * fu

    return radius, z_rim


def sample_jaw(data: SsmData, upper: bool, rng: np.random.Generator, pose_scale: float = 0.35,
               shape_scale: float = 1.0, lift: float = 0.0) -> list[Tooth]:
    """All 14 teeth of one jaw sampled from the SSM, as :class:`Tooth` (scanner = SSM frame)."""
    scale_eps = rng.multivariate_normal(np.zeros(len(ALL_FDI)), data.scale_cov, method="eigh")
    teeth = []
    sign = -1.0 if upper else 1.0
    for f in arch_order(upper):
        m = data.teeth[f]
        pts = sample_shape(m, rng, shape_scale=shape_scale)
        c = pts.mean(axis=0)
        pose = rng.multivariate_normal(np.zeros(6), m.pose_cov, method="eigh") * pose_scale
        rot = rotation_matrix(pose[3:])
        s = 1.0 + float(scale_eps[ALL_FDI.index(f)])
        pts = c + s * apply_linear(pts - c, rot) + pose[:3] + np.array([0.0, lift, 0.0])
        origin = pts.mean(axis=0)
        e3 = rot @ (sign * UP)
        e1 = rot @ m.tangent
        e1 = e1 - np.dot(e1, e3) * e3
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(e3, e1)
        axes = np.stack([e1, e2, e3])
        # the centroid of a crown surface sits high (the occlusal surface dominates); centre the radial
        # function at 20 % of the crown height instead, so the occlusal reduction has room
        hz = (pts - origin) @ e3
        origin = origin + (hz.min() + 0.2 * (hz.max() - hz.min())) * e3
        radius, z_rim = radial_function(pts, m.faces, origin, axes, seed=int(rng.integers(2**31)))
        h0 = sign * origin[1]
        local = apply_linear(pts - origin, axes)
        half_bl = float(0.5 * np.ptp(local[:, 1]))
        # gingiva: at the cervical rim of the SSM crown (its lower 30 % covered), scalloped like the
        # band; where the rim is higher the synthetic root stump shows (like a slight recession)
        theta_c = (np.arange(z_rim.size) + 0.5) * (2 * np.pi / z_rim.size)
        u_rim = np.abs(np.sin(theta_c)) * half_bl
        crest = h0 + float(np.percentile(z_rim + 1.2 * (u_rim / half_bl) ** 2, 30)) + 0.2
        teeth.append(Tooth(f, origin, axes, radius, cervical_h=crest, half_bl=half_bl, meta={"scale": s}))
    return teeth


def make_dentition(seed: int, ssm_dir: str | Path | None = None, pose_scale: float = 0.35) -> tuple[list[Tooth], list[Tooth]]:
    """Upper and lower SSM jaws (upper lifted 8 mm so that they do not overlap before the bite)."""
    data = load_ssm(ssm_dir)
    rng = np.random.default_rng(seed)
    upper = sample_jaw(data, True, rng, pose_scale, lift=8.0)
    lower = sample_jaw(data, False, rng, pose_scale)
    return upper, lower


def generate_case(fdi: int, seed: int, ssm_dir: str | Path | None = None, case_id: str | None = None,
                  crop_mm: float = 0.0, pose_scale: float = 0.35,
                  tooth_grid: tuple[int, int] = (48, 32)) -> Case:
    """A complete SSM-based case with tooth ``fdi`` prepared (deterministic in ``seed``).

    Raises:
        SsmMissing: when the SSM folder is absent.
    """
    if fdi not in ALL_FDI:
        raise ValueError(f"FDI {fdi} is not in the SSM (11–17, 21–27, 31–37, 41–47)")
    cid = case_id or f"ssm-{fdi}-{seed}"
    last_error: ValueError | None = None
    for attempt in range(4):  # a rare degenerate draw (e.g. a spiky margin) is redrawn, deterministically
        rng = np.random.default_rng([seed, fdi, 1, attempt])
        prov = (f"crownsmith SSM generator v1 (seed {seed}, tooth {fdi}, attempt {attempt}) from teeth-ssm "
                "(CHEN Yizhou 2023, MIT; statistical shape model of ~130 orthodontic patients); synthetic bite, "
                "gingiva and preparation")
        try:
            upper, lower = make_dentition(seed if attempt == 0 else seed * 7919 + attempt, ssm_dir, pose_scale)
            return assemble_case(upper, lower, fdi, rng, cid, prov, crop_mm=crop_mm, tooth_grid=tooth_grid)
        except ValueError as exc:
            last_error = exc
    assert last_error is not None
    raise last_error
