"""Anatomical crowns: the real, detailed crown meshes varied with the SSM without losing their detail.

Sources (read at run time from ``../shared/data``, never copied):

- ``0`` and ``1``: the closed crown meshes ``teeth-ssm/ref_mesh/<k>/byFDI/Ref_Mesh_Tag=<k>_FDI=<fdi>.obj``
  of the two reference dentitions (~3,000 vertices, 0.3–0.4 mm edges: cusps, marginal ridges and
  fissures are resolved);
- ``2`` (:data:`ARCH_EXAMPLE_SOURCE`): the 14 upper teeth of the labelled intraoral scan
  ``real-arch-example`` (Mesh_Labeler, MIT; per-face FDI labels), open crowns ending at the real
  gingiva, ~2,000–2,800 vertices each (:func:`arch_example_crown`). Upper teeth only: a dentition
  drawn from it takes its lower jaw from dentition 0.

**Training draws from dentition 0 and the arch scan only** (:data:`TRAIN_SOURCES`; by default from
dentition 0 alone, :data:`DEFAULT_SOURCES`, the data of models 2.0–2.3); dentition 1 is the real
held-out set (``heldout.py``). :func:`real_crown` refuses a source outside the allowed set it is
given, so the generator cannot leak the held-out teeth.

Per crown, once (:func:`register_crown`, cached per process):

1. similarity ICP of the FDI's SSM mean (1,500 points) onto the mesh's vertices and face centroids
   (20 closed-form Umeyama steps, the worst 10 % of pairs trimmed); the later steps use dense
   surface samples (vertices + 10 barycentric points per face);
2. the mesh is mapped into the mean's frame (inverse similarity: the SSM's size, the real shape);
3. SSM fit: the first ``fit_modes`` (40) mode weights by regularised least squares against the
   nearest mesh samples, alternated with the nearest-neighbour search;
4. non-rigid refinement: nearest-sample displacements smoothed over the 12-nearest-neighbour graph
   of the points (Gaussian weights, shrinking smoothing), then every point is snapped to its nearest
   mesh sample: 1,500 correspondences ``C`` on the detailed surface. The residual (distance before
   the snap) and the coverage (mesh → points) are kept in :class:`Registration`.

Faces whose centroid is more than ``cap_mm`` (0.8) from every registered point are dropped (on the
reference meshes none are: the SSM points cover their closed cervical side too). The cervical cap of a
closed reference crown is then removed by its normals (:func:`drop_cervical_cap`) unless
``keep_cap`` asks for the former construction (the data of models 2.0–2.3 and held-out set v1): kept,
it put the margin under a lingual shelf. An earlier attempt at this (2026-12-15) made 13 of 28
held-out margins degenerate; now 4 of the 28 held-out teeth are skipped (17, 31, 35, 37: spikes in
the margin, gingiva over the crown, a die that dips to the margin) and the dies rise above the
margin (``PREP_MIN_RISE_MM``).

Sampling (:func:`deform`): shape weights ``b ~ N(0, 1)`` truncated to ±3 on the first ``n_modes``
modes; the correspondences move by ``d = Σ (b_i − b_real,i) σ_i v_i`` (to the sampled SSM shape, the
real crown's residual detail kept), and the displacement of every mesh vertex is the normalised
Gaussian-weighted mean (σ = 1 mm, 16 nearest correspondences) of ``d``. The SSM modes are smooth at
the scale of millimetres, so the field is smooth and the sub-millimetre relief (fissures, cusp tips)
moves rigidly with its neighbourhood. This kernel interpolation is written here (a few lines on
``scipy.spatial.cKDTree``) rather than ``scipy.interpolate.RBFInterpolator`` because the sparse weights
are computed once per crown and reused for every sample (a sparse product per sample).
Pose and scale are drawn as in ``ssm.py`` (per-tooth pose covariance, joint scale covariance).

The deformed mesh becomes a :class:`~crownsmith_train.data.dentition.Tooth` through a fine radial
function (``ssm.radial_function`` at 180 × 120 bins, smoothing σ 0.35 bins and at least 0.12 mm of
arc near the poles, instead of 72 × 48 and σ 0.8), so dies, margins, gingiva, neighbours and the bite
are built by the shared code as before (:func:`generate_case`). :func:`real_jaw` gives the real teeth of
a dentition unvaried, in their own positions (the held-out set).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy import sparse
from scipy.ndimage import gaussian_filter
from scipy.spatial import cKDTree

from crownsmith_train.baseline import umeyama
from crownsmith_train.data.case_io import Case, CaseError
from crownsmith_train.data.dentition import ALL_FDI, UP, Tooth, arch_order, is_upper
from crownsmith_train.data.ssm import SsmData, ToothModel, load_ssm, radial_function, resolve_ssm_dir
from crownsmith_train.data.synth import assemble_case
from crownsmith_train.geometry import apply_linear, rotation_matrix

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

#: the upper teeth of the real intraoral scan ``real-arch-example`` (see :func:`arch_example_crown`)
ARCH_EXAMPLE_SOURCE = 2
#: sources the training generator may draw from (dentition 1 is the real held-out set)
TRAIN_SOURCES: tuple[int, ...] = (0, ARCH_EXAMPLE_SOURCE)
#: sources drawn when none are asked for: dentition 0 only (the data of models 2.0–2.3)
DEFAULT_SOURCES: tuple[int, ...] = (0,)
#: the dentition kept out of training entirely
HELDOUT_SOURCE = 1
#: the source of the lower jaw when a source has upper teeth only
LOWER_FALLBACK_SOURCE = 0
#: fine radial grid of the anatomical teeth (n_theta, n_phi) and its smoothing (bins)
RADIAL_GRID = (180, 120)
RADIAL_SIGMA = 0.35
#: minimum smoothing arc along theta near the poles (mm), see ``ssm.radial_function``
POLE_ARC_MM = 0.12
#: cervical cap of a closed reference crown (:func:`drop_cervical_cap`): faces whose normal has
#: ``n · e3`` below this, in the lowest ``CAP_LEVEL`` of the crown's height
CAP_COS_MAX = -0.5
CAP_LEVEL = 0.4
#: ``PrepParams.min_rise_mm`` of the dies of crowns without their caps (with the caps: 0, as before)
PREP_MIN_RISE_MM = 0.02


class LeakageError(CaseError):
    """A generator asked for a real crown that is not allowed in its data split."""


@dataclass(frozen=True)
class RealCrown:
    """One real crown mesh (mm, the dentition's own frame: x patient left, y up, z anterior)."""

    source: int
    fdi: int
    vertices: F64
    faces: I64
    path: Path


def crown_path(ssm_dir: Path, source: int, fdi: int) -> Path:
    return ssm_dir / "ref_mesh" / str(source) / "byFDI" / f"Ref_Mesh_Tag={source}_FDI={fdi}.obj"


def source_name(source: int) -> str:
    """The provenance name of a source: ``ref0``/``ref1`` (teeth-ssm dentitions), ``arch-example``."""
    return "arch-example" if source == ARCH_EXAMPLE_SOURCE else f"ref{source}"


def real_crown(source: int, fdi: int, ssm_dir: str | Path | None = None,
               allowed: tuple[int, ...] | None = None) -> RealCrown:
    """Read one real crown; ``allowed`` (when given) lists the sources this caller may use.

    Sources 0 and 1 are the teeth-ssm reference dentitions, :data:`ARCH_EXAMPLE_SOURCE` the upper
    teeth of ``real-arch-example`` (read from the folder beside ``teeth-ssm``).

    Raises:
        LeakageError: ``source`` not in ``allowed`` (e.g. the held-out dentition asked by training).
        CaseError: file missing or unreadable, or a lower tooth asked of the upper-only scan.
    """
    if allowed is not None and source not in allowed:
        raise LeakageError(f"real crown source {source} is not allowed here (allowed: {allowed}); "
                           f"dentition {HELDOUT_SOURCE} is the real held-out set and never enters training")
    root = resolve_ssm_dir(ssm_dir)
    if source == ARCH_EXAMPLE_SOURCE:
        return arch_example_crown(fdi, root)
    return _read_crown(str(root), source, fdi)


@lru_cache(maxsize=64)
def _read_crown(ssm_dir: str, source: int, fdi: int) -> RealCrown:
    import trimesh

    p = crown_path(Path(ssm_dir), source, fdi)
    if not p.is_file():
        raise CaseError(f"{p}: reference crown not found; check --ssm-dir (teeth-ssm with ref_mesh/)")
    m = trimesh.load(p, process=False, force="mesh")
    return RealCrown(source, fdi, np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64), p)


def arch_example_dir(ssm_dir: str | Path | None = None) -> Path:
    """``real-arch-example`` beside the teeth-ssm folder (both under ``../shared/data``)."""
    return resolve_ssm_dir(ssm_dir).parent / "real-arch-example"


@lru_cache(maxsize=2)
def _arch_example(ssm_dir: str) -> tuple[F64, I64, NDArray[np.int16], Path]:
    """The labelled upper-arch scan moved rigidly onto the SSM's mean arch: ``(V, F, face_fdi, path)``.

    The rigid transform is the least-squares fit (:func:`~crownsmith_train.baseline.umeyama`, no
    scale: the scan keeps its own size) of the 14 labelled teeth's vertex centroids onto the
    centroids of the SSM means of the same FDIs.
    """
    import trimesh

    folder = Path(ssm_dir).parent / "real-arch-example"
    mesh_path, label_path = folder / "Example_01.ply", folder / "Example_01_face_label_fdi.npy"
    for p in (mesh_path, label_path):
        if not p.is_file():
            raise CaseError(f"{p}: not found; the arch-example source needs ../shared/data/real-arch-example "
                            "beside teeth-ssm (or leave source 2 out of --sources)")
    m = trimesh.load(mesh_path, process=False, force="mesh")
    v = np.asarray(m.vertices, np.float64)
    f = np.asarray(m.faces, np.int64)
    labels = np.load(label_path)
    if labels.shape != (f.shape[0],):
        raise CaseError(f"{label_path}: {labels.shape[0]} labels for {f.shape[0]} faces of {mesh_path.name}; "
                        "expected one FDI label per face")
    data = load_ssm(ssm_dir)
    fdis = [t for t in arch_order(True) if np.any(labels == t)]
    if len(fdis) < 4:
        raise CaseError(f"{label_path}: only {len(fdis)} labelled upper teeth; at least 4 are needed to place "
                        "the scan on the SSM's arch")
    src = np.stack([v[np.unique(f[labels == t])].mean(axis=0) for t in fdis])
    dst = np.stack([data.teeth[t].mean.mean(axis=0) for t in fdis])
    _, rot, t = umeyama(src, dst, with_scale=False)
    return apply_linear(v, rot) + t, f, labels, mesh_path


def arch_example_crown(fdi: int, ssm_dir: str | Path | None = None) -> RealCrown:
    """Upper tooth ``fdi`` of ``real-arch-example`` (open: the crown above the real gingiva), mm, in
    the SSM frame; the largest connected piece of the faces labelled ``fdi``.

    Raises:
        CaseError: a lower tooth, a tooth without labelled faces, or the scan missing.
    """
    if not is_upper(fdi):
        raise CaseError(f"tooth {fdi}: the arch-example source has upper teeth only (11–17, 21–27)")
    v, f, labels, path = _arch_example(str(resolve_ssm_dir(ssm_dir)))
    faces = f[labels == fdi]
    if faces.shape[0] == 0:
        raise CaseError(f"{path}: no face is labelled {fdi}")
    faces = _largest_component(faces)
    used = np.unique(faces)
    remap = np.full(v.shape[0], -1, np.int64)
    remap[used] = np.arange(used.size)
    return RealCrown(ARCH_EXAMPLE_SOURCE, fdi, v[used], remap[faces], path)


def _largest_component(faces: I64) -> I64:
    """The faces of the largest edge-connected component (stray labelled islands dropped)."""
    from scipy.sparse.csgraph import connected_components

    n = faces.shape[0]
    # faces sharing a vertex are joined (enough for a labelled scan: islands share nothing)
    vert = faces.ravel()
    owner = np.repeat(np.arange(n), 3)
    order = np.argsort(vert, kind="stable")
    vs, os_ = vert[order], owner[order]
    same = vs[1:] == vs[:-1]
    g = sparse.coo_matrix((np.ones(int(same.sum())), (os_[:-1][same], os_[1:][same])), shape=(n, n))
    k, comp = connected_components(g, directed=False)
    if k == 1:
        return faces
    return faces[comp == np.bincount(comp).argmax()]


# ------------------------------------------------------------------------------------------ registration

_BARY3 = np.array([[i, j, 3 - i - j] for i in range(4) for j in range(4 - i)], dtype=float) / 3.0  # (10, 3)


def surface_samples(vertices: F64, faces: I64) -> F64:
    """Dense deterministic surface samples: vertices plus a 10-point barycentric grid per face."""
    return np.concatenate([vertices, np.einsum("kj,fjd->fkd", _BARY3, vertices[faces]).reshape(-1, 3)])


@dataclass(frozen=True)
class Registration:
    """A real crown registered to its FDI's SSM mean, everything in the mean's frame (mm).

    Attributes:
        vertices, faces: the crown mesh mapped into the mean frame, cervical cap removed.
        corr: ``(1500, 3)`` correspondences of the SSM points on the detailed surface.
        b_real: ``(n_modes,)`` SSM weights (units of σ) of ``corr``.
        weights: sparse ``(V, 1500)`` interpolation weights (rows sum to 1).
        similarity: ``(s, R, t)`` with ``mesh_own ≈ s R x_mean + t``.
        residual_mean_mm, residual_p95_mm, residual_max_mm: registered point → mesh distances before the snap.
        coverage_p95_mm: mesh (crown part) → registered points, 95th percentile.
    """

    fdi: int
    source: int
    vertices: F64
    faces: I64
    corr: F64
    b_real: F64
    weights: sparse.csr_matrix
    similarity: tuple[float, F64, F64]
    residual_mean_mm: float
    residual_p95_mm: float
    residual_max_mm: float
    coverage_p95_mm: float


def _similarity_icp(src: F64, tree: cKDTree, samples: F64, iters: int = 20) -> tuple[float, F64, F64]:
    s, rot, t = 1.0, np.eye(3), samples.mean(0) - src.mean(0)
    for _ in range(iters):
        x = s * apply_linear(src, rot) + t
        d, j = tree.query(x)
        keep = d <= np.quantile(d, 0.9)
        s, rot, t = umeyama(src[keep], samples[j[keep]], with_scale=True)
    return s, rot, t


def _knn_smoother(points: F64, k: int = 12) -> sparse.csr_matrix:
    d, j = cKDTree(points).query(points, k=k + 1)
    h = np.median(d[:, 1:]) * 1.5
    w = np.exp(-((d / h) ** 2))
    w /= w.sum(axis=1, keepdims=True)
    n = points.shape[0]
    return sparse.csr_matrix((w.ravel(), (np.repeat(np.arange(n), k + 1), j.ravel())), shape=(n, n))


def interpolation_weights(targets: F64, centres: F64, k: int = 16, sigma_mm: float = 1.0) -> sparse.csr_matrix:
    """Sparse ``(T, C)`` normalised Gaussian weights of the ``k`` nearest ``centres`` of each target."""
    d, j = cKDTree(centres).query(targets, k=k)
    w = np.exp(-0.5 * (d / sigma_mm) ** 2) + 1e-12
    w /= w.sum(axis=1, keepdims=True)
    n = targets.shape[0]
    return sparse.csr_matrix((w.ravel(), (np.repeat(np.arange(n), k), j.ravel())), shape=(n, centres.shape[0]))


def register_crown(model: ToothModel, crown: RealCrown, ssm_dir: str | Path | None = None, fit_modes: int = 40,
                   lam: float = 5.0, cap_mm: float = 0.8, drop_cap: bool = True) -> Registration:
    """Register ``crown`` to ``model`` (see the module docstring). Deterministic."""
    mean = model.mean
    # similarity on vertices + face centroids (enough for a rigid fit, 7x fewer than the dense samples)
    coarse = np.concatenate([crown.vertices, crown.vertices[crown.faces].mean(axis=1)])
    s, rot, t = _similarity_icp(mean, cKDTree(coarse), coarse)
    # mesh into the mean frame: x = R^T (p - t) / s
    verts = apply_linear(crown.vertices - t, rot.T) / s
    samples = surface_samples(verts, crown.faces)
    tree = cKDTree(samples)
    # SSM fit (the modes are orthonormal columns of eigVec; model.modes holds the first n_modes only,
    # so the fit reads the extra ones from disk)
    root = str(resolve_ssm_dir(ssm_dir))
    vec = _modes(root, model.fdi, fit_modes)
    std = _stds(root, model.fdi, fit_modes)
    a = vec * std  # (4500, K)
    ata = a.T @ a + lam * np.eye(fit_modes)
    x = mean.copy()
    for _ in range(8):
        _, j = tree.query(x)
        b = np.linalg.solve(ata, a.T @ (samples[j] - mean).ravel())
        x = mean + (a @ b).reshape(-1, 3)
    # non-rigid refinement with shrinking smoothing
    smoother = _knn_smoother(x)
    for n_smooth in (12, 8, 5, 3, 2, 1, 1, 1):
        _, j = tree.query(x)
        disp = samples[j] - x
        for _ in range(n_smooth):
            disp = smoother @ disp
        x = x + disp
    dist, j = tree.query(x)
    corr = samples[j]
    # faces far from every registered point
    cent = verts[crown.faces].mean(axis=1)
    dcap, _ = cKDTree(x).query(cent)
    faces = crown.faces[dcap <= cap_mm]
    if drop_cap and crown.source != ARCH_EXAMPLE_SOURCE:  # the closed reference meshes
        faces = drop_cervical_cap(verts, faces, -UP if is_upper(model.fdi) else UP)
    used = np.unique(faces)
    remap = np.full(verts.shape[0], -1, np.int64)
    remap[used] = np.arange(used.size)
    verts_c = verts[used]
    faces_c = remap[faces]
    cov, _ = cKDTree(x).query(surface_samples(verts_c, faces_c))
    k = model.std.size
    b_real = (model.modes.T @ (corr - mean).ravel()) / model.std[:k]
    return Registration(
        fdi=model.fdi, source=crown.source, vertices=verts_c, faces=faces_c, corr=corr, b_real=b_real,
        weights=interpolation_weights(verts_c, corr), similarity=(s, rot, t),
        residual_mean_mm=float(dist.mean()), residual_p95_mm=float(np.quantile(dist, 0.95)),
        residual_max_mm=float(dist.max()), coverage_p95_mm=float(np.quantile(cov, 0.95)),
    )


def drop_cervical_cap(verts: F64, faces: I64, e3: F64, level: float = CAP_LEVEL,
                      cos_max: float = CAP_COS_MAX) -> I64:
    """The faces of a closed crown mesh without its cervical cap (mean frame, ``e3`` occlusal).

    The cap is the flat cut that closes a reference crown where the gum was: faces facing away from
    the occlusal side (``n · e3 < cos_max``) in the lowest ``level`` of the crown's height. It is
    oblique on most teeth (up to ~30° on incisors: the cingulum side is cut higher than the labial
    side); kept, the radial function takes it for the crown wall and the margin of a lower gingiva
    lands on it, inside the crown, under a lingual shelf of up to 4 mm.
    """
    tri = verts[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    h = verts[np.unique(faces)] @ e3
    hc = tri.mean(axis=1) @ e3
    cap = (n @ e3 < cos_max) & (hc < h.min() + level * np.ptp(h))
    return faces[~cap]


@lru_cache(maxsize=64)
def _modes(ssm_dir: str, fdi: int, k: int) -> F64:
    ev = Path(ssm_dir) / "ssm" / "eigValVec"
    return np.load(ev / f"eigVec_{fdi}.npy", mmap_mode="r")[:, :k].astype(np.float64)


@lru_cache(maxsize=64)
def _stds(ssm_dir: str, fdi: int, k: int) -> F64:
    ev = Path(ssm_dir) / "ssm" / "eigValVec"
    return np.sqrt(np.maximum(np.load(ev / f"eigVal_{fdi}.npy")[:k].astype(np.float64), 0.0))


@lru_cache(maxsize=64)
def registration(source: int, fdi: int, ssm_dir: str | None = None,
                 allowed: tuple[int, ...] | None = TRAIN_SOURCES, keep_cap: bool = False) -> Registration:
    """The cached :func:`register_crown` of real crown ``(source, fdi)`` (leakage-checked).

    ``keep_cap`` keeps the cervical cap of a closed reference crown (the data of models 2.0–2.3 and
    of held-out set v1); by default it is dropped (:func:`drop_cervical_cap`).
    """
    data = load_ssm(ssm_dir)
    return register_crown(data.teeth[fdi], real_crown(source, fdi, ssm_dir, allowed), ssm_dir,
                          drop_cap=not keep_cap)


# ------------------------------------------------------------------------------------------ sampling


def deform(reg: Registration, model: ToothModel, rng: np.random.Generator, truncate: float = 3.0,
           shape_scale: float = 1.0) -> F64:
    """Vertices ``(V, 3)`` (mean frame, mm) of the detailed crown carried to a sampled SSM shape."""
    b = np.clip(rng.standard_normal(model.std.size), -truncate, truncate) * shape_scale
    d = (model.modes @ ((b - reg.b_real) * model.std)).reshape(-1, 3)
    return reg.vertices + reg.weights @ d


def tooth_from_mesh(fdi: int, verts: F64, faces: I64, e3: F64, e1: F64, meta: dict | None = None,
                    grid: tuple[int, int] = RADIAL_GRID, sigma: float = RADIAL_SIGMA) -> Tooth:
    """A :class:`Tooth` (fine radial function) of an open crown mesh with occlusal axis ``e3``.

    ``e1`` is projected orthogonal to ``e3``; the origin is on the crown's centroid at 20 % of its height
    along ``e3`` (as in ``ssm.sample_jaw``); the gingiva crest is derived from the cervical rim as there.
    """
    e3 = e3 / np.linalg.norm(e3)
    e1 = e1 - np.dot(e1, e3) * e3
    e1 /= np.linalg.norm(e1)
    axes = np.stack([e1, np.cross(e3, e1), e3])
    origin = verts.mean(axis=0)
    hz = (verts - origin) @ e3
    origin = origin + (hz.min() + 0.2 * (hz.max() - hz.min())) * e3
    radius, z_rim = radial_function(verts, faces, origin, axes, seed=0, n_theta=grid[0], n_phi=grid[1],
                                    sigma=sigma, pole_arc_mm=POLE_ARC_MM)
    sign = -1.0 if is_upper(fdi) else 1.0
    h0 = sign * origin[1]
    local = apply_linear(verts - origin, axes)
    half_bl = float(0.5 * np.ptp(local[:, 1]))
    theta_c = (np.arange(z_rim.size) + 0.5) * (2 * np.pi / z_rim.size)
    u_rim = np.abs(np.sin(theta_c)) * half_bl
    crest = h0 + float(np.percentile(z_rim + 1.2 * (u_rim / half_bl) ** 2, 30)) + 0.2
    return Tooth(fdi, origin, axes, radius, cervical_h=crest, half_bl=half_bl, meta=dict(meta or {}))


def sample_tooth_mesh(data: SsmData, fdi: int, rng: np.random.Generator, scale_eps: float,
                      pose_scale: float = 0.35, shape_scale: float = 1.0, source: int = 0,
                      allowed: tuple[int, ...] = TRAIN_SOURCES, ssm_dir: str | None = None,
                      keep_cap: bool = False) -> tuple[F64, I64, F64]:
    """One sampled detailed crown in the mean arch: ``(vertices, faces, rotation)`` (mm, SSM frame)."""
    m = data.teeth[fdi]
    reg = registration(source, fdi, ssm_dir, allowed, keep_cap)
    v = deform(reg, m, rng, shape_scale=shape_scale)
    c = v.mean(axis=0)
    pose = rng.multivariate_normal(np.zeros(6), m.pose_cov, method="eigh") * pose_scale
    rot = rotation_matrix(pose[3:])
    v = c + (1.0 + scale_eps) * apply_linear(v - c, rot) + pose[:3]
    return v, reg.faces, rot


def sample_jaw(data: SsmData, upper: bool, rng: np.random.Generator, pose_scale: float = 0.35,
               shape_scale: float = 1.0, lift: float = 0.0, source: int = 0,
               allowed: tuple[int, ...] = TRAIN_SOURCES, ssm_dir: str | None = None,
               keep_cap: bool = False) -> list[Tooth]:
    """All 14 teeth of one jaw: detailed crowns of ``source`` varied by the SSM (scanner = SSM frame)."""
    scale_eps = rng.multivariate_normal(np.zeros(len(ALL_FDI)), data.scale_cov, method="eigh")
    sign = -1.0 if upper else 1.0
    teeth = []
    for f in arch_order(upper):
        s_eps = float(scale_eps[ALL_FDI.index(f)])
        v, faces, rot = sample_tooth_mesh(data, f, rng, s_eps, pose_scale, shape_scale, source, allowed, ssm_dir,
                                          keep_cap)
        v = v + np.array([0.0, lift, 0.0])
        teeth.append(tooth_from_mesh(f, v, faces, rot @ (sign * UP), rot @ data.teeth[f].tangent,
                                     meta={"scale": 1.0 + s_eps, "source": source_name(source)}))
    return teeth


def make_dentition(seed: int, ssm_dir: str | Path | None = None, pose_scale: float = 0.35,
                   source: int = 0, allowed: tuple[int, ...] = TRAIN_SOURCES,
                   keep_cap: bool = False) -> tuple[list[Tooth], list[Tooth]]:
    """Upper and lower anatomical jaws (upper lifted 8 mm, as ``ssm.make_dentition``).

    The arch-example source has upper teeth only: its lower jaw comes from
    :data:`LOWER_FALLBACK_SOURCE` (dentition 0).
    """
    sd = None if ssm_dir is None else str(ssm_dir)
    data = load_ssm(sd)
    rng = np.random.default_rng(seed)
    lower_source = LOWER_FALLBACK_SOURCE if source == ARCH_EXAMPLE_SOURCE else source
    upper = sample_jaw(data, True, rng, pose_scale, lift=8.0, source=source, allowed=allowed, ssm_dir=sd,
                       keep_cap=keep_cap)
    lower = sample_jaw(data, False, rng, pose_scale, source=lower_source, allowed=allowed, ssm_dir=sd,
                       keep_cap=keep_cap)
    return upper, lower


def real_jaw(source: int, upper: bool, ssm_dir: str | None = None, lift: float = 0.0,
             allowed: tuple[int, ...] = (HELDOUT_SOURCE,), keep_cap: bool = False) -> list[Tooth]:
    """The 14 real crowns of one jaw of dentition ``source`` as they are (own positions, own sizes).

    The tooth frame comes from the registration's rotation (the mean's occlusal axis and arch
    tangent carried onto the real tooth).
    """
    data = load_ssm(ssm_dir)
    sign = -1.0 if upper else 1.0
    teeth = []
    for f in arch_order(upper):
        crown = real_crown(source, f, ssm_dir, allowed)
        reg = registration(source, f, ssm_dir, allowed, keep_cap)
        s, rot, t = reg.similarity
        verts = s * apply_linear(reg.vertices, rot) + t + np.array([0.0, lift, 0.0])  # own frame, cap removed
        teeth.append(tooth_from_mesh(f, verts, reg.faces, rot @ (sign * UP), rot @ data.teeth[f].tangent,
                                     meta={"source": source_name(source), "path": crown.path.name}))
    return teeth


# ------------------------------------------------------------------------------------------ detail check


def occlusal_relief_mm(points: F64, axes: F64, cell_mm: float = 0.25, sigma_mm: float = 1.5,
                       inset_mm: float = 1.0) -> float:
    """Cusp-scale occlusal relief of a crown surface (mm): a local check of this module.

    The top surface height ``h(x, y)`` along ``axes[2]`` (occlusal) on a ``cell_mm`` grid of the
    horizontal plane (``axes[0]``, ``axes[1]``), high-passed by subtracting its normalised Gaussian
    blur (σ = ``sigma_mm``), over the cells at least ``inset_mm`` inside the footprint; relief =
    95th − 5th percentile of that residual. A blob gives ~0, cusps with fissures ~1 mm.
    """
    local = apply_linear(points, axes)
    xy = np.floor((local[:, :2] - local[:, :2].min(0)) / cell_mm).astype(np.int64)
    dims = xy.max(0) + 1
    h = np.full(tuple(dims), -np.inf)
    np.maximum.at(h, (xy[:, 0], xy[:, 1]), local[:, 2])
    filled = np.isfinite(h)
    hz = np.where(filled, h, 0.0)
    s = sigma_mm / cell_mm
    num = gaussian_filter(hz, s, mode="constant")
    den = gaussian_filter(filled.astype(float), s, mode="constant")
    resid = hz - num / np.maximum(den, 1e-9)
    from scipy.ndimage import binary_erosion

    inner = binary_erosion(filled, iterations=max(int(round(inset_mm / cell_mm)), 1))
    # occlusal half only: cells whose top lies in the upper half of the crown height
    top = local[:, 2].max()
    low = local[:, 2].min()
    inner &= hz >= low + 0.5 * (top - low)
    if inner.sum() < 10:
        return 0.0
    r = resid[inner]
    return float(np.quantile(r, 0.95) - np.quantile(r, 0.05))


def tooth_crown_points(tooth: Tooth, n_theta: int = 360, n_phi: int = 120, phi_max: float = 0.55 * np.pi) -> F64:
    """Dense points of a :class:`Tooth`'s crown part (polar angle ≤ ``phi_max``)."""
    th = np.arange(n_theta) * (2 * np.pi / n_theta)
    ph = np.linspace(0.0, phi_max, n_phi)
    return tooth.surface(th[None, :], ph[:, None]).reshape(-1, 3)


# ------------------------------------------------------------------------------------------ cases

#: tooth meshes of the scan arches and ground-truth crown grid of anatomical cases (finer than the
#: SSM path's 48 × 32 and 128 × 40, so neighbours, antagonist and ground truth keep their relief)
TOOTH_GRID = (144, 96)
PREP_GRID = (256, 72)


def generate_case(fdi: int, seed: int, ssm_dir: str | Path | None = None, case_id: str | None = None,
                  crop_mm: float = 0.0, pose_scale: float = 0.35,
                  sources: tuple[int, ...] = DEFAULT_SOURCES, keep_cap: bool = False,
                  margin_above_mm: tuple[float, float] = (0.3, 0.8)) -> Case:
    """A complete training case with anatomical crowns and tooth ``fdi`` prepared (deterministic in ``seed``).

    The dentition is drawn from one of ``sources`` (default: dentition 0 only); any source outside
    :data:`TRAIN_SOURCES` raises :class:`LeakageError`. The arch-example source (upper teeth only)
    is drawn only for an upper ``fdi``: a lower tooth's own crown would come from dentition 0 anyway.
    ``keep_cap`` keeps the reference crowns' cervical caps (the data of models 2.0–2.3);
    ``margin_above_mm`` is the range of the margin's height above the gingiva line.
    """
    if fdi not in ALL_FDI:
        raise ValueError(f"FDI {fdi} is not in the SSM (11–17, 21–27, 31–37, 41–47)")
    bad = [s for s in sources if s not in TRAIN_SOURCES]
    if bad or not sources:
        raise LeakageError(f"training sources {sources}: only {TRAIN_SOURCES} may be used for training "
                           f"(dentition {HELDOUT_SOURCE} is the real held-out set)")
    cid = case_id or f"anat-{fdi}-{seed}"
    last_error: ValueError | None = None
    for attempt in range(4):  # a rare degenerate draw is redrawn, deterministically
        rng = np.random.default_rng([seed, fdi, 2, attempt])
        usable = tuple(s for s in sources if is_upper(fdi) or s != ARCH_EXAMPLE_SOURCE) or (LOWER_FALLBACK_SOURCE,)
        source = usable[int(rng.integers(len(usable)))]
        what = ("the upper teeth of the labelled intraoral scan real-arch-example (Mesh_Labeler, MIT) and the "
                "lower teeth of teeth-ssm reference dentition 0 (CHEN Yizhou 2023, MIT)"
                if source == ARCH_EXAMPLE_SOURCE else
                f"teeth-ssm reference dentition {source} (CHEN Yizhou 2023, MIT)")
        prov = (f"crownsmith anatomical generator v1 (seed {seed}, tooth {fdi}, attempt {attempt}): real crown "
                f"meshes of {what} varied by the SSM; synthetic bite, gingiva and preparation")
        try:
            upper, lower = make_dentition(seed if attempt == 0 else seed * 7919 + attempt, ssm_dir, pose_scale,
                                          source=source, allowed=TRAIN_SOURCES, keep_cap=keep_cap)
            case = assemble_case(upper, lower, fdi, rng, cid, prov, crop_mm=crop_mm, tooth_grid=TOOTH_GRID,
                                 prep_grid=PREP_GRID, min_rise_mm=0.0 if keep_cap else PREP_MIN_RISE_MM,
                                 margin_above_mm=margin_above_mm)
            case.extra["generator"]["shape_source"] = "anatomical"
            case.extra["generator"]["real_source"] = source_name(source)
            return case
        except ValueError as exc:
            if isinstance(exc, CaseError):
                raise
            last_error = exc
    assert last_error is not None
    raise last_error


def v1_tooth(model: ToothModel, e3: F64, e1: F64) -> Tooth:
    """The SSM mean as the model-1.1.0 generator builds a tooth (1,500 points, 72 × 48, σ 0.8), for
    comparison with the anatomical crowns."""
    pts = model.mean
    e3 = e3 / np.linalg.norm(e3)
    axes = np.stack([e1, np.cross(e3, e1), e3])
    origin = pts.mean(axis=0)
    hz = (pts - origin) @ e3
    origin = origin + (hz.min() + 0.2 * (hz.max() - hz.min())) * e3
    radius, _ = radial_function(pts, model.faces, origin, axes, seed=0)
    return Tooth(model.fdi, origin, axes, radius)


def detail_change_rms_mm(vertices: F64, displacement: F64, radius_mm: float = 1.5) -> float:
    """RMS (mm) of the part of a displacement field finer than ``radius_mm``: the field minus its
    Gaussian-weighted mean (σ = radius / 2) over the vertices within ``radius_mm``. Near 0 means the
    deformation moves every cusp and fissure with its neighbourhood (their shape is kept)."""
    tree = cKDTree(vertices)
    pairs = tree.query_ball_point(vertices, radius_mm)
    sm = np.empty_like(displacement)
    s2 = 2.0 * (0.5 * radius_mm) ** 2
    for i, nb in enumerate(pairs):
        nb = np.asarray(nb)
        w = np.exp(-np.sum((vertices[nb] - vertices[i]) ** 2, axis=1) / s2)
        sm[i] = w @ displacement[nb] / w.sum()
    return float(np.sqrt(np.mean(np.sum((displacement - sm) ** 2, axis=1))))


def detail_check(fdi: int, n: int = 5, seed: int = 0, ssm_dir: str | None = None) -> dict[str, float]:
    """Cusp-scale occlusal relief (mm, :func:`occlusal_relief_mm`) of: the source mesh of dentition 0
    (``source_mesh``), its radial tooth (``source_tooth``), ``n`` SSM-deformed teeth (``samples_mean``,
    ``samples_min``) and the model-1.1.0 SSM tooth (``v1_ssm_mean``), all in the mean frame; and of the
    displacement fields: their RMS size (``displacement_rms_mm``) and the largest RMS of their
    sub-1.5 mm part (``detail_change_rms_mm``, :func:`detail_change_rms_mm`)."""
    data = load_ssm(ssm_dir)
    m = data.teeth[fdi]
    reg = registration(0, fdi, ssm_dir)
    sign = -1.0 if is_upper(fdi) else 1.0
    e3, e1 = sign * UP, m.tangent
    axes = np.stack([e1, np.cross(e3, e1), e3])
    src = occlusal_relief_mm(surface_samples(reg.vertices, reg.faces), axes)
    src_t = tooth_from_mesh(fdi, reg.vertices, reg.faces, e3, e1)
    rel, hp, mag = [], [], []
    for k in range(n):
        rng = np.random.default_rng([seed, fdi, k])
        v = deform(reg, m, rng)
        hp.append(detail_change_rms_mm(reg.vertices, v - reg.vertices))
        mag.append(float(np.sqrt(np.mean(np.sum((v - reg.vertices) ** 2, axis=1)))))
        t = tooth_from_mesh(fdi, v, reg.faces, e3, e1)
        rel.append(occlusal_relief_mm(tooth_crown_points(t), t.axes))
    return {"source_mesh": src, "source_tooth": occlusal_relief_mm(tooth_crown_points(src_t), src_t.axes),
            "samples_mean": float(np.mean(rel)) if rel else float("nan"),
            "samples_min": float(np.min(rel)) if rel else float("nan"),
            "v1_ssm_mean": occlusal_relief_mm(tooth_crown_points(v1_tooth(m, e3, e1)), axes),
            "displacement_rms_mm": float(np.mean(mag)) if mag else float("nan"),
            "detail_change_rms_mm": float(np.max(hp)) if hp else float("nan")}
